"""The results file: one self-describing HDF5 file per ensemble (docs/model.md §6, §12.2).

The file is the labelled Dataset of :meth:`ghz_jax.ensemble.Ensemble.to_xarray`, written by
xarray with the h5netcdf engine: netCDF-4 conventions on plain HDF5, so
``xarray.open_dataset(path, engine="h5netcdf")`` (or :func:`open_results`) gives named
dimensions ``point, run, t, state, epoch, y, x`` with their coordinates, and plain h5py (or any
HDF5 tool) still reads every array by name:

* ``census (point, run, t, state)`` int32: ``M_σ(t)``, cells in each state;
* ``v_over_v0 (point, run, t)`` float64: ``M_3(t) / V0``;
* ``lattice (point, run, epoch, y, x)`` uint8 (4 = inert) and ``tc_age`` (same dims, −1 fill
  where σ ≠ 3), zlib-compressed in chunks of one (point, run, epoch) slab;
* ``active (y, x)`` uint8: the GHZ annulus mask;
* coordinates ``t`` (Myr), ``disk_age_gyr`` (on ``t``), ``state``, ``epoch`` (Myr), ``run``,
  ``x``/``y`` (kpc), ``label`` and ``tau_<element>``/``dtau_<element>`` on ``point``;
* file attributes ``format`` (``"ghz_jax-results-2"``), ``Conventions``, ``title``, ``source``,
  ``references``, ``config_toml`` and ``config_json`` (the full resolved configuration),
  ``seed``, ``versions_json``, ``metadata_json``, ``V0``, ``created_utc``.

Files are written to ``<path>.tmp``, flushed to disk (``os.fsync``) and moved into place with
``os.replace``, then the directory is synced, so ``path`` is either the complete new file or
untouched, even across a crash; an existing regular file at ``path`` is replaced. Files of the first format (``"ghz_jax-results-1"``,
one HDF5 group per snapshot) still load.
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

import h5py
import numpy as np
import xarray as xr

from ..ensemble import Ensemble
from ._config import point_labels, to_toml

FORMAT = Ensemble.FORMAT
#: The format of an atlas file (:mod:`ghz_jax.inference`; written with :func:`write_dataset`).
ATLAS_FORMAT = "ghz_jax-atlas-1"
#: The format of the files written before the labelled layout; :func:`load` still reads them.
FORMAT_1 = "ghz_jax-results-1"
_COMPRESSION = {"zlib": True, "complevel": 4, "shuffle": True}


def save(ensemble: Ensemble, path: str | os.PathLike, resolved_config_toml: str | None = None) -> Path:
    """Write ``ensemble`` to ``path`` atomically (docs/model.md §12.2); returns the path.

    The file is :meth:`Ensemble.to_xarray` (``labels``: :func:`point_labels` of the
    configuration) written with the h5netcdf engine, stamped with the current
    ``created_utc``. The census and ``v_over_v0`` are compressed in chunks of one run, the
    snapshots in chunks of one (point, run, epoch) slab.

    Args:
        ensemble: what to write.
        path: the results file; written to ``<path>.tmp`` first, which is removed on failure.
        resolved_config_toml: the configuration as TOML (default: ``ensemble.config`` through
            :func:`ghz_jax.io.to_toml`, or nothing when the ensemble has no configuration).

    Returns:
        ``path``, as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    if resolved_config_toml is None:
        resolved_config_toml = to_toml(ensemble.config) if ensemble.config else ""
    ds = ensemble.to_xarray(labels=point_labels(ensemble.config, ensemble.census.shape[0]))
    ds.attrs.update(config_toml=resolved_config_toml)
    return write_dataset(ds, path, scalars=("V0", "seed"))


def write_dataset(ds: xr.Dataset, path: str | os.PathLike, scalars=()) -> Path:
    """Write a labelled dataset to ``path`` atomically with the h5netcdf engine.

    Stamps ``created_utc``; compresses each data variable in chunks of one point / run /
    epoch slab. The file goes to ``<path>.tmp`` first, is ``fsync``-ed and renamed into place
    (the directory ``fsync``-ed too), so a crash leaves either the old file or the new one;
    the temporary is removed on failure.

    Args:
        ds: the dataset.
        path: the target file.
        scalars: global attributes written as HDF5 scalars (netCDF writes a number as a
            1-element array; plain h5py users get scalars).

    Returns:
        ``path``, as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    ds = ds.copy()
    ds.attrs["created_utc"] = _utc_now()
    tmp = path.with_name(path.name + ".tmp")
    try:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=_encoding(ds))
        if scalars:
            with h5py.File(tmp, "r+") as f:
                for name in scalars:
                    if name in f.attrs:
                        f.attrs[name] = f.attrs[name].item()
        _fsync(tmp)  # the bytes are on disk before the name points at them
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync(path.parent, directory=True)  # and the new name survives a crash too
    return path


def _fsync(path: Path, directory: bool = False) -> None:
    """``os.fsync`` a written file, or a directory after a rename in it (skipped where the
    platform cannot open a directory)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        if directory:
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


def _utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _encoding(ds: xr.Dataset) -> dict:
    """Chunks and compression: one run of the time series, one 2-D slab of a snapshot. Floats
    get no ``_FillValue`` (xarray would add NaN): every value of the file is a value."""
    out = {}
    for name, var in ds.variables.items():
        enc = {"_FillValue": None} if var.dtype.kind == "f" else {}
        if name in ds.data_vars and var.size > 0:  # HDF5 cannot chunk an empty axis
            chunks = tuple(1 if d in ("point", "run", "epoch") else var.sizes[d] for d in var.dims)
            enc.update(_COMPRESSION, chunksizes=chunks)
        if enc:
            out[name] = enc
    return out


def open_results(path: str | os.PathLike, **kwargs) -> xr.Dataset:
    """Open a results file as a labelled :class:`xarray.Dataset` (docs/model.md §12.2).

    The Dataset of :meth:`Ensemble.to_xarray`: for ``ens = load_results(path)``,
    ``ens.to_xarray(point_labels(ens.config, points))`` is identical to it. Arrays are read
    lazily. Values are not masked (``tc_age`` keeps −1 where σ ≠ 3, its ``_FillValue``
    attribute says so), so integers stay integers. Plain
    ``xarray.open_dataset(path, engine="h5netcdf")`` opens the same file with xarray's default
    decoding, which turns ``tc_age`` into floats with NaN where σ ≠ 3. A file of the first
    format is converted in memory.

    Args:
        path: a file written by :func:`save`.
        **kwargs: passed on to :func:`xarray.open_dataset` (e.g. ``chunks={}`` for dask);
            not used for a file of the first format.

    Returns:
        The Dataset; close it (or use it as a context manager) to release the file.

    Raises:
        ValueError: ``path`` is not a ghz_jax results file (the message names the file and
            the format found).
    """
    path = Path(path)
    if _check_format(path) == FORMAT_1:
        with h5py.File(path, "r") as f:
            ens = _load_format_1(f)
        return ens.to_xarray(labels=point_labels(ens.config, ens.census.shape[0]))
    options = {"engine": "h5netcdf", "mask_and_scale": False, "decode_times": False,
               "decode_timedelta": False, **kwargs}
    return xr.open_dataset(path, **options)


def _check_format(path: Path) -> str:
    """The ``format`` attribute of ``path``, a format this module reads, or ``ValueError``."""
    try:
        f = h5py.File(path, "r")
    except OSError:
        if path.is_file():
            raise ValueError(f"{path}: not a ghz_jax results file (not an HDF5 file)") from None
        raise
    with f:
        found = f.attrs.get("format")
    if isinstance(found, bytes):
        found = found.decode()
    if found not in (FORMAT, FORMAT_1):
        raise ValueError(
            f"{path}: not a ghz_jax results file (format attribute {found!r}, expected {FORMAT!r})"
        )
    return found


def load(path: str | os.PathLike) -> Ensemble:
    """Read a results file written by :func:`save` back into an :class:`Ensemble`.

    The arrays come back bitwise as written. ``metadata`` holds what the run recorded (seed,
    versions, timings) plus ``created_utc`` and ``config_toml``. Files of the first format
    (``"ghz_jax-results-1"``) load too. Raises ``ValueError`` on a file that is not a ghz_jax
    results file, naming the file and the format found."""
    path = Path(path)
    if _check_format(path) == FORMAT_1:
        with h5py.File(path, "r") as f:
            return _load_format_1(f)
    with open_results(path) as ds:
        return _from_dataset(ds)


def _from_dataset(ds: xr.Dataset) -> Ensemble:
    """The :class:`Ensemble` of a Dataset laid out by :meth:`Ensemble.to_xarray`."""
    snapshots = {}
    if "lattice" in ds:
        for i, epoch in enumerate(ds["epoch"].values):
            snapshots[int(epoch)] = {"lattice": ds["lattice"][:, :, i].values,
                                     "tc_age": ds["tc_age"][:, :, i].values}
    return _ensemble(ds["census"].values, snapshots, ds.attrs)


def _ensemble(census, snapshots, attrs) -> Ensemble:
    metadata = json.loads(attrs["metadata_json"])
    metadata.update(created_utc=str(attrs["created_utc"]), config_toml=str(attrs["config_toml"]))
    return Ensemble(census=census, snapshots=dict(sorted(snapshots.items())), V0=int(attrs["V0"]),
                    config=json.loads(attrs["config_json"]), metadata=metadata)


def _load_format_1(f: h5py.File) -> Ensemble:
    """An :class:`Ensemble` from a file of the first format: one group ``snapshots/t<epoch>``
    per snapshot, axes unnamed."""
    snapshots = {
        int(g.attrs["t_step"]): {"lattice": g["lattice"][...], "tc_age": g["tc_age"][...]}
        for g in f.get("snapshots", {}).values()
    }
    return _ensemble(f["census"][...], snapshots, f.attrs)


def merge(paths) -> Ensemble:
    """Join results files of disjoint blocks of runs of one ensemble (e.g. one per host of a
    ``ghz-jax run --distributed`` launch) into one :class:`Ensemble`, runs in order.

    The parts must share every configuration key except ``run.first_run``, ``run.runs`` and
    ``[output]``, and their runs must be contiguous. Run ``r`` always uses the key
    ``fold_in(PRNGKey(seed), r)``, so the merged ensemble equals the same runs done at once."""
    parts = sorted((load(p) for p in paths), key=lambda e: e.config["run"]["first_run"])
    if not parts:
        raise ValueError("merge: no results files given")

    def invariant(cfg):
        cfg = json.loads(json.dumps(cfg))
        cfg.pop("output", None)
        cfg["run"].pop("first_run")
        cfg["run"].pop("runs")
        cfg["run"].pop("memory_limit_gb", None)
        return cfg

    expect = parts[0].config["run"]["first_run"]
    for e, p in zip(parts, paths):
        if invariant(e.config) != invariant(parts[0].config):
            raise ValueError(f"merge: {p} was run with a different configuration")
        if e.config["run"]["first_run"] != expect:
            raise ValueError(f"merge: runs are not contiguous (expected first_run = {expect})")
        expect += e.config["run"]["runs"]
    config = json.loads(json.dumps(parts[0].config))
    config["run"]["runs"] = expect - config["run"]["first_run"]
    snapshots = {
        epoch: {k: np.concatenate([e.snapshots[epoch][k] for e in parts], axis=1) for k in d}
        for epoch, d in parts[0].snapshots.items()
    }
    metadata = dict(parts[0].metadata, runs=config["run"]["runs"], merged_from=[str(p) for p in paths])
    return Ensemble(np.concatenate([e.census for e in parts], axis=1), snapshots, parts[0].V0,
                    config, metadata)

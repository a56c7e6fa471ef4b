"""The results file: one self-describing HDF5 file per ensemble (docs/model.md §6, §12.2).

The file is the labelled Dataset of :meth:`ghz_jax.ensemble.Ensemble.to_xarray`, written by
xarray with the h5netcdf engine: netCDF-4 conventions on plain HDF5, so
``xarray.open_dataset(path, engine="h5netcdf")`` (or :func:`open_results`) gives named
dimensions ``point, run, t, state, epoch, y, x`` (and ``z`` on a 3-D slab, ``grid.layers`` ≥ 1)
with their coordinates, and plain h5py (or any HDF5 tool) still reads every array by name:

* ``census (point, run, t, state)`` int32: ``M_σ(t)``, cells in each state;
* ``v_over_v0 (point, run, t)`` float64: ``M_3(t) / V0``;
* ``lattice (point, run, epoch, y, x)`` uint8 (4 = inert) and ``tc_age`` (same dims, −1 fill
  where σ ≠ 3), zlib-compressed (level 1) in chunks of one (point, run, epoch) slab; on a 3-D slab
  ``(point, run, epoch, z, y, x)``, a chunk being the whole ``(z, y, x)`` box of one epoch; on
  the polar lattice (docs/model.md §19) ``(point, run, epoch, cell)``, with the coordinates
  ``ring``, ``r_kpc`` and ``azimuth0_turns`` on ``cell``;
* ``active (y, x)`` uint8: the GHZ annulus mask (on a slab that of every layer, all alike);
* on a colonizable disk (docs/model.md §16) also ``census_outer`` (as ``census``, the cells
  outside the GHZ), ``v_over_v_disk`` (as ``v_over_v0``, over the whole disk) and ``disk``
  (as ``active``);
* coordinates ``t`` (Myr), ``disk_age_gyr`` (on ``t``), ``state``, ``epoch`` (Myr), ``run``,
  ``x``/``y`` (kpc), on a slab ``z`` (kpc, the layer centres' heights above the mid-plane,
  CF ``axis = "Z"``, ``positive = "up"``), ``label`` and ``tau_<element>``/``dtau_<element>``
  on ``point``;
* file attributes ``format`` (``"ghz_jax-results-2"``), ``Conventions``, ``title``, ``source``,
  ``references``, ``config_toml`` and ``config_json`` (the full resolved configuration),
  ``seed``, ``versions_json``, ``metadata_json`` (wall time, memory estimate and, for a
  kernel that keeps them, ``kernel_counters``: e.g. the event kernel's ``dense_steps`` and
  ``refills``, ``[points][runs]``), ``V0``, ``created_utc``.

Files are built in memory, written to ``<path>.tmp``, flushed to disk (``os.fsync``) and moved
into place with ``os.replace``, then the directory is synced, so ``path`` is either the complete
new file or untouched, even across a crash; an existing regular file at ``path`` is replaced. A
write that fails (a full disk, a read-only or vanished directory) is one ``OSError`` naming the
file, with the previous file intact and no temporary left. Files of the first format
(``"ghz_jax-results-1"``, one HDF5 group per snapshot) still load.
"""

from __future__ import annotations

import datetime
import errno
import json
import os
from pathlib import Path

import h5py
import numpy as np
import xarray as xr

from ..ensemble import Ensemble, write_atomically
from ._chunks import netcdf_bytes
from ._config import point_labels, to_toml, with_added_keys

FORMAT = Ensemble.FORMAT
#: The format of an atlas file (:mod:`ghz_jax.inference`; written with :func:`write_dataset`).
ATLAS_FORMAT = "ghz_jax-atlas-1"
#: The format of the files written before the labelled layout; :func:`load` still reads them.
FORMAT_1 = "ghz_jax-results-1"
_COMPRESSION = {"zlib": True, "complevel": 4, "shuffle": True}
#: The snapshots (variables on ``epoch``) at level 1 without shuffle: the ``paper`` preset's
#: 1.3 GB deflate in 2.2 s instead of 4.9 s on two threads, into 85 MB instead of 76 MB (TC
#: ages shuffled compressed worse: their high bytes are mostly those of −1).
_SNAPSHOT_COMPRESSION = {"zlib": True, "complevel": 1, "shuffle": False}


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
    """Write a labelled dataset to ``path`` atomically with the h5netcdf engine
    (docs/model.md §12.2).

    Stamps ``created_utc``; compresses each data variable in chunks of one point / run /
    epoch slab. The file is built in memory and written by
    :func:`~ghz_jax.ensemble.write_atomically`: to ``<path>.tmp``, ``fsync``-ed
    and renamed into place (the directory ``fsync``-ed too), so a crash leaves either the old
    file or the new one. HDF5 never writes to the disk itself, so a failed write (a full disk,
    a file-size limit, a read-only or vanished directory) is one ``OSError`` naming ``path``,
    the previous file is untouched and the temporary removed.

    Args:
        ds: the dataset.
        path: the target file.
        scalars: global attributes written as HDF5 scalars (netCDF writes a number as a
            1-element array; plain h5py users get scalars).

    Returns:
        ``path``, as a :class:`~pathlib.Path`.

    Raises:
        OSError: the file could not be written (one line; see ``write_atomically``).
    """
    path = Path(path)
    ds = ds.copy()
    ds.attrs["created_utc"] = _utc_now()
    buf = netcdf_bytes(ds, _encoding(ds))
    if scalars:
        with h5py.File(buf, "r+") as f:
            for name in scalars:
                if name in f.attrs:
                    f.attrs[name] = f.attrs[name].item()
    what = {FORMAT: "the results file", ATLAS_FORMAT: "the atlas file"}.get(ds.attrs.get("format"), "the file")
    return write_atomically(path, buf.getbuffer(), what)


def _utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _encoding(ds: xr.Dataset) -> dict:
    """Chunks and compression: one run of the time series, one ``(y, x)`` or ``(z, y, x)``
    box of a snapshot (every dimension but point, run and epoch whole), the snapshots at
    zlib level 1 without shuffle, the rest at level 4 with shuffle. Floats
    get no ``_FillValue`` (xarray would add NaN): every value of the file is a value."""
    out = {}
    for name, var in ds.variables.items():
        enc = {"_FillValue": None} if var.dtype.kind == "f" else {}
        if name in ds.data_vars and var.size > 0:  # HDF5 cannot chunk an empty axis
            chunks = tuple(1 if d in ("point", "run", "epoch") else var.sizes[d] for d in var.dims)
            enc.update(_SNAPSHOT_COMPRESSION if "epoch" in var.dims else _COMPRESSION,
                       chunksizes=chunks)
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
    """The ``format`` attribute of ``path``, a format this module reads, or ``ValueError``;
    ``FileNotFoundError`` / ``IsADirectoryError`` (in plain words, naming it) where ``path`` is
    no file."""
    if not path.exists():
        raise FileNotFoundError(errno.ENOENT, "no such file", str(path))
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "a directory, not a results file", str(path))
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
    results file, naming the file and the format found, or one that has the format but is
    damaged (a part missing or unreadable, docs/model.md §12.2), naming the file and the part."""
    path = Path(path)
    found = _check_format(path)
    try:
        if found == FORMAT_1:
            with h5py.File(path, "r") as f:
                return _load_format_1(f)
        with open_results(path) as ds:
            return _from_dataset(ds)
    except (KeyError, ValueError, TypeError, OSError) as e:
        raise ValueError(f"{path}: a damaged ghz_jax results file ({_what_failed(e)}); write it "
                         "again with `ghz-jax run`") from e


def _what_failed(e: BaseException) -> str:
    """What part of a results file could not be read, in a few words, one line."""
    if isinstance(e, KeyError):
        text = str(e.args[0]) if e.args else ""
        if text.startswith("No variable named"):  # xarray's words: keep their first sentence
            return text.split(". ")[0].replace("No variable", "no variable")
        return f"no {text!r}"
    if isinstance(e, json.JSONDecodeError):
        return f"an attribute is not valid JSON: {e.msg}"
    return "; ".join(ln.strip() for ln in str(e).splitlines() if ln.strip()) or type(e).__name__


def _from_dataset(ds: xr.Dataset) -> Ensemble:
    """The :class:`Ensemble` of a Dataset laid out by :meth:`Ensemble.to_xarray`."""
    snapshots = {}
    if "lattice" in ds:
        for i, epoch in enumerate(ds["epoch"].values):
            snapshots[int(epoch)] = {"lattice": ds["lattice"][:, :, i].values,
                                     "tc_age": ds["tc_age"][:, :, i].values}
    outer = ds["census_outer"].values if "census_outer" in ds else None
    return _ensemble(ds["census"].values, snapshots, ds.attrs, outer)


def _ensemble(census, snapshots, attrs, census_outer=None) -> Ensemble:
    metadata = json.loads(attrs["metadata_json"])
    metadata.update(created_utc=str(attrs["created_utc"]), config_toml=str(attrs["config_toml"]))
    return Ensemble(census=census, snapshots=dict(sorted(snapshots.items())), V0=int(attrs["V0"]),
                    config=with_added_keys(json.loads(attrs["config_json"])), metadata=metadata,
                    census_outer=census_outer)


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
    ``fold_in(PRNGKey(seed), r)``, so the merged ensemble equals the same runs done at once.

    Raises:
        ValueError: no files, or a part that does not fit: the message names that part (the
            first in run order is the reference) and the keys that differ.
    """
    loaded = sorted(((load(p), p) for p in paths), key=lambda ep: ep[0].config["run"]["first_run"])
    if not loaded:
        raise ValueError("merge: no results files given")
    parts, paths = [e for e, _ in loaded], [p for _, p in loaded]  # both in run order

    def invariant(cfg):
        cfg = json.loads(json.dumps(cfg))
        cfg.pop("output", None)
        cfg["run"].pop("first_run")
        cfg["run"].pop("runs")
        cfg["run"].pop("memory_limit_gb", None)
        return cfg

    ref, expect = invariant(parts[0].config), parts[0].config["run"]["first_run"]
    for e, p in zip(parts, paths):
        if invariant(e.config) != ref:
            keys = _differences(invariant(e.config), ref)
            raise ValueError(f"merge: {p} was run with a different configuration from {paths[0]} "
                             f"({'; '.join(keys[:5])}{'; ...' if len(keys) > 5 else ''})")
        if e.config["run"]["first_run"] != expect:
            raise ValueError(f"merge: {p} has run.first_run = {e.config['run']['first_run']}, expected "
                             f"{expect}: the parts' runs are not contiguous")
        expect += e.config["run"]["runs"]
    config = json.loads(json.dumps(parts[0].config))
    config["run"]["runs"] = expect - config["run"]["first_run"]
    snapshots = {
        epoch: {k: np.concatenate([e.snapshots[epoch][k] for e in parts], axis=1) for k in d}
        for epoch, d in parts[0].snapshots.items()
    }
    metadata = dict(parts[0].metadata, runs=config["run"]["runs"], merged_from=[str(p) for p in paths])
    if all("kernel_counters" in e.metadata for e in parts):  # (points, runs) each, joined on runs
        metadata["kernel_counters"] = {
            k: np.concatenate([np.asarray(e.metadata["kernel_counters"][k]) for e in parts], 1).tolist()
            for k in parts[0].metadata["kernel_counters"]}
    outer = (None if parts[0].census_outer is None
             else np.concatenate([e.census_outer for e in parts], axis=1))
    return Ensemble(np.concatenate([e.census for e in parts], axis=1), snapshots, parts[0].V0,
                    config, metadata, outer)


def _differences(a, b, prefix: str = "") -> list[str]:
    """``key = value (not other)`` for each dotted key where configuration ``a`` differs from
    ``b``."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str)
                for d in _differences(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [] if a == b else [f"{prefix[:-1]} = {a!r}, not {b!r}"]

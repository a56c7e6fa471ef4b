"""The results file: one self-describing HDF5 file per ensemble (docs/model.md §6).

Readable with plain h5py (or any HDF5 tool) without ghz_jax:

* ``census`` ``(points, runs, t_now + 1, 4)`` int32: ``M_σ(t)``, cells in each state;
* ``v_over_v0`` ``(points, runs, t_now + 1)`` float64: ``M_3(t) / V0``;
* ``t_step`` ``(t_now + 1,)`` and ``disk_age_gyr`` ``(t_now + 1,)``: the time axis;
* ``snapshots/t<epoch>/lattice`` (uint8, 4 = inert) and ``snapshots/t<epoch>/tc_age``,
  ``(points, runs, n, n)``, gzip-compressed in chunks of one run;
* ``active`` ``(n, n)`` uint8: the GHZ annulus mask;
* file attributes ``format`` (``"ghz_jax-results-1"``), ``config_toml`` and ``config_json``
  (the full resolved configuration), ``seed``, ``versions_json``, ``metadata_json``, ``V0``,
  ``created_utc``; every dataset has a ``description`` (shape, units, meaning) and ``units``.

Files are written to ``<path>.tmp`` and moved into place with ``os.replace``, so ``path`` is
either the complete new file or untouched.
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

import h5py
import numpy as np

from ..ensemble import Ensemble, versions
from ..model import INERT, T_OFFSET_GYR, Geometry, disk_age_gyr
from ._config import to_toml

FORMAT = "ghz_jax-results-1"
_STATES = "sigma = 0 no life, 1 simple life, 2 complex life, 3 technological civilization (TC)"


def save(ensemble: Ensemble, path: str | os.PathLike, resolved_config_toml: str | None = None) -> Path:
    """Write ``ensemble`` to ``path`` atomically (docs/model.md §6); returns the path.

    ``resolved_config_toml``: the configuration as TOML (default: ``ensemble.config`` through
    :func:`ghz_jax.io.to_toml`, or nothing when the ensemble has no configuration)."""
    path = Path(path)
    if resolved_config_toml is None:
        resolved_config_toml = to_toml(ensemble.config) if ensemble.config else ""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            _write(f, ensemble, resolved_config_toml)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def _dataset(group, name, data, description, units, **kw):
    ds = group.create_dataset(name, data=data, **kw)
    ds.attrs["description"] = description
    ds.attrs["units"] = units
    return ds


def _write(f: h5py.File, ens: Ensemble, config_toml: str) -> None:
    P, R, T1, _ = ens.census.shape
    t_offset = ens.config.get("time", {}).get("t_offset_gyr", T_OFFSET_GYR)
    zip_ = {"compression": "gzip", "shuffle": True}
    f.attrs["format"] = FORMAT
    f.attrs["description"] = (
        "Ensemble of histories of the Vukotic & Cirkovic (2012) Galactic Habitable Zone "
        "probabilistic cellular automaton, written by ghz_jax (see docs/model.md). Axes: points of "
        "transition-tensor space (sweep), Monte Carlo runs, steps of 1 Myr."
    )
    f.attrs["config_toml"] = config_toml
    f.attrs["config_json"] = json.dumps(ens.config)
    f.attrs["seed"] = int(ens.metadata["seed"])
    f.attrs["versions_json"] = json.dumps(ens.metadata.get("versions") or versions())
    f.attrs["metadata_json"] = json.dumps(ens.metadata, default=str)
    f.attrs["V0"] = int(ens.V0)
    f.attrs["created_utc"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")

    _dataset(f, "census", ens.census.astype(np.int32),
             f"M_sigma(t): active cells in each state after t steps; shape (points, runs, "
             f"t_now + 1, 4), last axis {_STATES}; each row sums to V0. docs/model.md §6.",
             "cells", chunks=(1, 1, T1, 4), **zip_)
    _dataset(f, "v_over_v0", ens.v_over_v0.astype(np.float64),
             "V/V0(t) = M_3(t) / V0, the fraction of GHZ cells holding a TC; shape (points, runs, "
             "t_now + 1). docs/model.md §6.", "1", chunks=(1, 1, T1), **zip_)
    _dataset(f, "t_step", ens.t.astype(np.int32),
             "Step t = 0..t_now of each census row: Myr since the start (dt = 1 Myr). docs/model.md §1.",
             "Myr")
    _dataset(f, "disk_age_gyr", disk_age_gyr(ens.t, t_offset),
             f"Thin-disk age of each step, t*dt/1000 + t_offset_gyr (t_offset_gyr = {t_offset:g} "
             "Gyr: the early disk, too poor in metals for planets), for plot axes. docs/model.md §1.",
             "Gyr")
    active = _active_mask(ens)
    if active is not None:
        _dataset(f, "active", active.astype(np.uint8),
                 "1 for the cells of the GHZ annulus r_inner <= r < r_outer (r of the cell "
                 "centre), 0 outside; shape (n, n), row y, column x. V0 = its sum. docs/model.md §1.",
                 "1")
    for epoch in sorted(ens.snapshots):
        g = f.create_group(f"snapshots/t{epoch}")
        g.attrs["t_step"] = int(epoch)
        g.attrs["disk_age_gyr"] = float(disk_age_gyr(epoch, t_offset))
        snap = ens.snapshots[epoch]
        n = snap["lattice"].shape[-1]
        _dataset(g, "lattice", snap["lattice"].astype(np.uint8),
                 f"State of every cell after {epoch} steps; shape (points, runs, n, n), row y, "
                 f"column x; {_STATES}, 4 = inert cell outside the annulus. docs/model.md §1, §6.",
                 "state", chunks=(1, 1, n, n), **zip_)
        _dataset(g, "tc_age", snap["tc_age"],
                 f"TC age after {epoch} steps: steps since the cell last entered sigma = 3, -1 "
                 "where sigma != 3; shape (points, runs, n, n). docs/model.md §6.",
                 "Myr", chunks=(1, 1, n, n), **zip_)


def _active_mask(ens: Ensemble) -> np.ndarray | None:
    if "grid" in ens.config:
        return Geometry(**ens.config["grid"]).active
    if ens.snapshots:
        return next(iter(ens.snapshots.values()))["lattice"][0, 0] != INERT
    return None


def load(path: str | os.PathLike) -> Ensemble:
    """Read a results file written by :func:`save` back into an :class:`Ensemble`.

    ``metadata`` holds what the run recorded (seed, versions, timings) plus ``created_utc``
    and ``config_toml``. Raises ``ValueError`` on a file that is not a ghz_jax results file."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError:
        if path.is_file():
            raise ValueError(f"{path}: not a ghz_jax results file (not an HDF5 file)") from None
        raise
    with f:
        found = f.attrs.get("format")
        if found != FORMAT:
            raise ValueError(
                f"{path}: not a ghz_jax results file (format attribute {found!r}, expected {FORMAT!r})"
            )
        snapshots = {
            int(g.attrs["t_step"]): {"lattice": g["lattice"][...], "tc_age": g["tc_age"][...]}
            for g in f.get("snapshots", {}).values()
        }
        metadata = json.loads(f.attrs["metadata_json"])
        metadata.update(created_utc=f.attrs["created_utc"], config_toml=f.attrs["config_toml"])
        return Ensemble(
            census=f["census"][...],
            snapshots=dict(sorted(snapshots.items())),
            V0=int(f.attrs["V0"]),
            config=json.loads(f.attrs["config_json"]),
            metadata=metadata,
        )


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

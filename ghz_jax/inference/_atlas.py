"""The Fermi atlas (docs/model.md §14): which transition tensors are consistent with the
silence we observe, on the paper's own Galaxy.

A grid over the free log-timescales of a :class:`~ghz_jax.inference.ParameterSpace`; at every
point ``R`` full histories (the fast clock kernel recording how each TC arose), the same run
keys at every point (common random numbers), and per run the Fermi tests of
:class:`FermiTests`. Points are simulated one after another, so an atlas costs the sum of its
points' costs, not ``P`` times its busiest point's; a point's result depends only on its θ
and the run keys, so any split of the points over processes (:func:`atlas_points` with
``process_index``/``process_count``) merges (:func:`merge_atlas`) to the single-process atlas
bitwise. Finished points are kept in a work directory, so an interrupted atlas resumes point by
point.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import io
import itertools
import json
import os
import time
from pathlib import Path

import jax
import numpy as np
import xarray as xr
from tqdm.auto import tqdm

from ..analysis import (
    FermiTests,
    analyse_clusters,
    candidate_silence,
    candidates,
    fit_alpha_mle,
    hart_never_held,
    local_silence_at_sun,
    observer_silence,
    observers,
    silent_candidates,
)
from ..ensemble import (
    RunSpec,
    census_width,
    check_memory,
    chunk_bounds,
    lattice_counts,
    make_ensemble_fns,
    memory_estimate,
    run_keys,
    versions,
    write_atomically,
)
from ..io import ATLAS_FORMAT
from ..kernels import ClockKernel
from ..model import Galaxy, Resets, tc_age
from ._params import ParameterSpace

#: Per-run variables of a point, in the order they are stored.
RUN_VARIABLES = ("v_now", "v_max_window", "v_mean_window", "sun_silent", "n_observers",
                 "n_observers_silent", "n_observers_never_held", "n_candidates",
                 "n_candidates_silent", "n_candidates_never_held", "n_candidates_both", "joint",
                 "n_tc", "n_clusters",
                 "spanning", "alpha")
#: The global tests' variables over the whole colonizable disk, ``V/V_disk`` (docs/model.md
#: §16), stored beside :data:`RUN_VARIABLES` on a geometry with ``beyond_ghz``.
DISK_VARIABLES = ("v_now_disk", "v_max_window_disk", "v_mean_window_disk")


def run_variables(galaxy: Galaxy) -> tuple[str, ...]:
    """The per-run variables of an atlas of ``galaxy``: :data:`RUN_VARIABLES`, and
    :data:`DISK_VARIABLES` on a colonizable disk."""
    return RUN_VARIABLES + (DISK_VARIABLES if galaxy.geometry.beyond_ghz else ())


# ----------------------------------------------------------------------------- the grid
def axis_name(group: tuple[str, ...]) -> str:
    """The dimension name of a free parameter: ``("P_134", "P_234")`` → ``"tau_134_234"``."""
    return "tau_" + "_".join(name.removeprefix("P_") for name in group)


def grid_shape(space: ParameterSpace, shape) -> tuple[int, ...]:
    """``shape`` (an int, or one per axis) as a tuple of ``space.dim`` ints ≥ 1."""
    shape = tuple(int(n) for n in np.broadcast_to(shape, (space.dim,)))
    if any(n < 1 for n in shape):
        raise ValueError(f"shape = {shape}: every axis needs at least 1 point")
    return shape


def grid_axes(space: ParameterSpace, shape) -> list[np.ndarray]:
    """The θ values (log10 yr) of each axis: ``shape[a]`` points evenly on ``[lower, upper]``."""
    shape = grid_shape(space, shape)
    lo, hi = np.asarray(space.lower, np.float64), np.asarray(space.upper, np.float64)
    return [np.linspace(lo[a], hi[a], n) if n > 1 else np.array([(lo[a] + hi[a]) / 2])
            for a, n in enumerate(shape)]


def grid_points(space: ParameterSpace, shape) -> np.ndarray:
    """``(P, d)`` θ of every point, the last axis varying fastest (C order)."""
    return np.array(list(itertools.product(*grid_axes(space, shape))), np.float64).reshape(
        -1, space.dim)


def process_points(n_points: int, process_index: int, process_count: int) -> np.ndarray:
    """The point indices of one process of ``process_count``: every ``process_count``-th point
    from ``process_index`` on. Strided rather than contiguous, because the cost of a point
    follows its timescales: a contiguous block of the first axis (fast colonization, many TCs)
    took 1.6× the time of the other half of the R = 10 atlas."""
    if not (0 <= process_index < process_count):
        raise ValueError(f"process_index = {process_index}: must be in [0, {process_count})")
    return np.arange(process_index, n_points, process_count)


# ----------------------------------------------------------------------------- one point
def _pooled(num, den):
    """Ratio estimator ``Σ num / Σ den`` over runs and its standard error (NaN if Σ den = 0)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    R, total = num.shape[-1], den.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = num.sum(-1) / total
        resid = num - p[..., None] * den
        se = np.sqrt((resid**2).sum(-1) / max(R * (R - 1), 1)) / (total / R)
    return p, se


def _alpha(masses) -> float:
    """The mass index of one run's TC clusters (NaN with fewer than 2 clusters)."""
    return fit_alpha_mle(masses, s_min=1, n_boot=0).alpha if len(masses) >= 2 else float("nan")


def _global(v, T: int, tests: FermiTests, suffix: str = "") -> dict[str, float]:
    """The global tests' variables of one run's ``V/V0`` curve ``v`` ``(t_now + 1,)``."""
    window = v[max(0, T - int(tests.window_myr)):]
    return {"v_now" + suffix: v[-1], "v_max_window" + suffix: window.max(),
            "v_mean_window" + suffix: window.mean()}


def run_quantities(galaxy: Galaxy, tests: FermiTests, cells, census_t) -> dict[str, float]:
    """The per-run atlas variables (:func:`run_variables`) of one run at ``t_now``.

    On a colonizable disk the local tests and the clusters see the TCs of the whole disk, and
    the global tests are given twice: over the GHZ (``V/V0``) and over the disk (``*_disk``).

    Args:
        galaxy: the setting.
        tests: the Fermi tests.
        cells: one run's clock state at ``t_now`` with its record (``lattice``, ``entered``
            ``(n, n)``, ``record``).
        census_t: ``(t_now + 1, W)`` the run's census (the GHZ's, then the outer region's on
            a disk: W = 8).
    """
    geo, T = galaxy.geometry, galaxy.t_now
    v = np.asarray(census_t[:, 3], np.float64) / geo.V0
    disk = {}
    if geo.beyond_ghz:
        tcs = np.asarray(census_t[:, 3], np.float64) + census_t[:, 7]
        disk = _global(tcs / geo.n_active, T, tests, "_disk")
    lattice = np.asarray(cells.lattice)
    age = np.asarray(tc_age(cells, T))
    sun = local_silence_at_sun(lattice, age, geo, radius_kpc=tests.radius_kpc,
                               min_age_myr=tests.min_age_myr, r_sun_kpc=tests.r_sun_kpc,
                               azimuth_deg=tests.sun_azimuth_deg)
    obs = observers(lattice, cells.entered, cells.record, geo, T,
                    max_age_myr=tests.observer_max_age_myr,
                    min_sojourn_myr=tests.observer_min_sojourn_myr, r_sun_kpc=tests.r_sun_kpc)
    n_obs, n_silent = observer_silence(lattice, age, obs, geo, radius_kpc=tests.radius_kpc,
                                       min_age_myr=tests.min_age_myr)
    _, n_never = hart_never_held(cells.record, cells.entered, obs, T, window_myr=tests.hart_window_myr)
    cand = candidates(lattice, cells.entered, geo, T, min_sojourn_myr=tests.observer_min_sojourn_myr,
                      r_sun_kpc=tests.r_sun_kpc)
    n_cand, c_silent = candidate_silence(lattice, age, cand, geo, radius_kpc=tests.radius_kpc,
                                         min_age_myr=tests.min_age_myr)
    _, c_never = hart_never_held(cells.record, cells.entered, cand, T, window_myr=tests.hart_window_myr)
    quiet = silent_candidates(lattice, age, cand, geo, radius_kpc=tests.radius_kpc,
                              min_age_myr=tests.min_age_myr)
    _, c_both = hart_never_held(cells.record, cells.entered, quiet, T, window_myr=tests.hart_window_myr)
    joint = float(v[-1] < tests.threshold) * (int(c_both) / int(n_cand) if int(n_cand) else 0.0)
    clusters = analyse_clusters(lattice, geo.active, geo.cell_kpc, geo.r_inner_kpc, geo.r_outer_kpc)
    masses = np.array([c.mass for c in clusters], np.int64)
    return {**_global(v, T, tests), **disk,
            "sun_silent": float(bool(sun)), "n_observers": int(n_obs),
            "n_observers_silent": int(n_silent), "n_observers_never_held": int(n_never),
            "n_candidates": int(n_cand), "n_candidates_silent": int(c_silent),
            "n_candidates_never_held": int(c_never), "n_candidates_both": int(c_both),
            "joint": joint,
            "n_tc": int(census_t[-1, 3]), "n_clusters": len(clusters),
            "spanning": float(any(c.spanning for c in clusters)), "alpha": _alpha(masses)}


class PointSimulator:
    """The compiled programs of one atlas setting: ``sim(θ)`` simulates the point θ ``(d,)``
    (log10 yr) with the setting's run keys and returns its per-run variables
    (:func:`run_variables`, each ``(R,)``) and ``v_curve`` ``(t_now + 1,)``, the mean ``V/V0``.

    Compiles once; every later point, including the re-simulations of a posterior predictive
    check, reuses the programs."""

    def __init__(self, galaxy: Galaxy, resets: Resets, space: ParameterSpace, *, runs: int,
                 seed: int = 0, tests: FermiTests = FermiTests(), chunk_steps: int = 1000,
                 kernel: ClockKernel = ClockKernel(record=True)):
        if not (isinstance(kernel, ClockKernel) and kernel.record):
            raise ValueError(f"kernel = {kernel!r}: the atlas needs ClockKernel(record=True), which "
                             "records how each TC arose (docs/model.md §14.2)")
        if not (isinstance(runs, int) and runs >= 1):
            raise ValueError(f"runs = {runs!r}: must be an integer >= 1")
        self.galaxy, self.space, self.tests, self.chunk = galaxy, space, tests, chunk_steps
        self.keys = run_keys(RunSpec(runs=runs, seed=seed))
        self.init, self.advance = make_ensemble_fns(galaxy, resets, space.base, kernel, "auto")
        self.model = kernel.model(galaxy, resets, space.base)

    def history(self, theta) -> tuple[object, np.ndarray]:
        """``(final states (1, R, …), census (R, t_now + 1, W))`` of the point θ ``(d,)``
        (:func:`~ghz_jax.ensemble.census_width`: 8 on a colonizable disk)."""
        T = self.galaxy.t_now
        tensors = jax.tree.map(lambda x: x[None], self.space.to_tensor(np.asarray(theta)))
        states = self.init(self.keys, tensors)
        cen = np.zeros((self.keys.shape[0], T + 1, census_width(self.model)), np.int32)
        cen[:, 0] = lattice_counts(self.galaxy.geometry, self.model.cells_fn(states).lattice)[0]
        for a, b in chunk_bounds(T, self.chunk, ()):
            states, c = self.advance(states, self.keys, tensors, a, min(self.chunk, T), b - a)
            cen[:, a + 1:b + 1] = np.asarray(c)[0, :, : b - a]
        return states, cen

    def __call__(self, theta) -> dict[str, np.ndarray]:
        states, cen = self.history(theta)
        cells = self.model.cells_fn(states)
        per_run = [run_quantities(self.galaxy, self.tests, jax.tree.map(lambda x: x[0, r], cells), cen[r])
                   for r in range(cen.shape[0])]
        out = {k: np.array([q[k] for q in per_run]) for k in run_variables(self.galaxy)}
        out["v_curve"] = (cen[:, :, 3].mean(0) / self.galaxy.geometry.V0).astype(np.float32)
        return out


# ----------------------------------------------------------------------------- the work store
def fingerprint(galaxy: Galaxy, resets: Resets, space: ParameterSpace, shape, runs: int, seed: int,
                tests: FermiTests, config: dict | None = None) -> str:
    """SHA-256 of everything that determines an atlas's numbers (its points are matched on it)."""
    blob = json.dumps({
        "galaxy": repr(galaxy), "resets": repr(resets), "tensor": repr(space.base),
        "free": space.free, "lower": np.asarray(space.lower).tolist(),
        "upper": np.asarray(space.upper).tolist(), "shape": grid_shape(space, shape),
        "runs": runs, "seed": seed, "tests": dataclasses.asdict(tests), "config": config or {},
    }, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _point_path(work_dir: Path, index: int) -> Path:
    return work_dir / f"point{index:06d}.npz"


def _save_point(work_dir: Path, index: int, key: str, result: dict) -> None:
    """One finished point, atomically (a crash leaves the point absent, never half-written)."""
    buf = io.BytesIO()
    np.savez(buf, fingerprint=np.array(key), **result)
    for attempt in range(3):
        # Another process of a distributed atlas removes the directory once it has emptied
        # its own points into its part file (run_atlas): make it again and retry.
        work_dir.mkdir(parents=True, exist_ok=True)
        try:
            write_atomically(_point_path(work_dir, index), buf.getbuffer(), "the atlas point")
            return
        except OSError as e:
            if e.errno != errno.ENOENT or attempt == 2:
                raise


def _load_point(work_dir: Path, index: int, key: str) -> dict | None:
    """A finished point of this atlas, or ``None`` (absent, unreadable or of another atlas)."""
    path = _point_path(work_dir, index)
    if not path.exists():
        return None
    try:
        with np.load(path) as f:
            if str(f["fingerprint"]) != key:
                return None
            return {k: f[k] for k in f.files if k != "fingerprint"}
    except (OSError, ValueError, KeyError):
        return None


# ----------------------------------------------------------------------------- the atlas
def atlas_points(galaxy: Galaxy, resets: Resets, space: ParameterSpace, shape, *, runs: int,
                 seed: int = 0, tests: FermiTests = FermiTests(), chunk_steps: int = 1000,
                 work_dir: str | os.PathLike | None = None, process_index: int = 0,
                 process_count: int = 1, progress: bool = True,
                 memory_limit_bytes: int | None = None, config: dict | None = None,
                 kernel: ClockKernel = ClockKernel(record=True)) -> xr.Dataset:
    """Simulate this process's block of atlas points (docs/model.md §14.1).

    Args:
        galaxy, resets: the setting (e.g. the paper's Galaxy, with resets and onsets).
        space: the free log-timescales and their box; ``space.base`` gives every other element.
        shape: points per axis (an int for all axes).
        runs, seed: the Monte Carlo runs of every point (the same run keys at every point).
        tests: the Fermi tests.
        chunk_steps: steps per compiled chunk.
        work_dir: where finished points are kept (resume: points already there for the same
            atlas are loaded, not simulated); ``None`` keeps nothing.
        process_index, process_count: this process's block of the points.
        progress: a progress bar over points.
        memory_limit_bytes: refuse a point estimated to need more (default: available).
        config: the configuration to record (and match finished points against).
        kernel: the forward model: a :class:`~ghz_jax.kernels.ClockKernel` with ``record``.

    Returns:
        The flat dataset of this block (:func:`assemble_atlas` makes the labelled grid).
    """
    thetas = grid_points(space, shape)
    block = process_points(len(thetas), process_index, process_count)
    spec = RunSpec(runs=runs, seed=seed, kernel=kernel, snapshot_epochs=())
    check_memory(memory_estimate(galaxy, space.base, spec, resets), memory_limit_bytes)
    key = fingerprint(galaxy, resets, space, shape, runs, seed, tests, config)
    store = None if work_dir is None else Path(work_dir)
    if store is not None:
        store.mkdir(parents=True, exist_ok=True)
    sim, results, t0 = None, [], time.perf_counter()
    for index in tqdm(block, desc="ghz-jax atlas", unit="point", disable=not progress):
        result = None if store is None else _load_point(store, index, key)
        if result is None:
            sim = sim or PointSimulator(galaxy, resets, space, runs=runs, seed=seed, tests=tests,
                                        chunk_steps=chunk_steps, kernel=kernel)
            result = sim(thetas[index])
            if store is not None:
                _save_point(store, index, key, result)
        results.append(result)
    return _flat_dataset(block, thetas, results, space, shape, runs, seed, tests, key, config,
                         time.perf_counter() - t0, run_variables(galaxy))


def _flat_dataset(block, thetas, results, space, shape, runs, seed, tests, key, config, wall_s,
                  variables):
    data = {k: (("point", "run"), np.stack([r[k] for r in results]).reshape(len(block), runs))
            for k in variables}
    data["v_curve"] = (("point", "t"), np.stack([r["v_curve"] for r in results]).reshape(len(block), -1))
    ds = xr.Dataset(data, coords={"point": block, "run": np.arange(runs)})
    for a, group in enumerate(space.free):
        ds.coords["log10_" + axis_name(group)] = ("point", thetas[block, a])
    ds.attrs.update(format=ATLAS_FORMAT, fingerprint=key, seed=seed, runs=runs,
                    free=json.dumps(space.free), shape=json.dumps(grid_shape(space, shape)),
                    lower=json.dumps(np.asarray(space.lower).tolist()),
                    upper=json.dumps(np.asarray(space.upper).tolist()),
                    tests=json.dumps(dataclasses.asdict(tests)), config_json=json.dumps(config or {}),
                    versions=json.dumps(versions()), wall_s=wall_s)
    return ds

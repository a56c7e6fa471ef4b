"""The atlas as a labelled dataset (docs/model.md §14.3): the grid of points with named
parameter axes (coordinates τ in yr), each test's probability with its Monte Carlo standard
error, the consistent regions; merging the blocks of several processes; the atlas file."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import xarray as xr

from ..io import ATLAS_FORMAT, write_dataset
from ..analysis import FermiTests
from ._atlas import _pooled, axis_name

#: The tests whose probabilities make the atlas maps: (variable, what it is the probability of).
TESTS = {
    "p_global": "V/V0(t_now) < threshold",
    "p_global_window": "V/V0 < threshold over the whole window before t_now",
    "p_sun_silence": "no TC min_age older than us within radius of the Sun",
    "p_observer_silence": "the same silence, seen by a random observer like us",
    "p_hart": "an observer like us whose cell never held a TC in hart_window",
    "p_candidate_silence": "the silence, seen by a TC arising now where one like us could",
    "p_candidate_hart": "a cell where one like us could arise never held a TC in hart_window",
    "p_joint": "V/V0(t_now) < threshold, and a TC arising now like us sees the silence and an "
               "uncolonized past (the per-run product)",
}
#: The global tests over the whole colonizable disk (docs/model.md §16), on an atlas of a
#: geometry with ``beyond_ghz``.
DISK_TESTS = {
    "p_global_disk": "V/V_disk(t_now) < threshold, V_disk the colonizable disk's cells",
    "p_global_window_disk": "V/V_disk < threshold over the whole window before t_now",
}
#: The tests every point can answer (the observers' tests are NaN without observers); a point
#: is consistent with the silence when it is consistent with all of them. On a disk,
#: ``consistent_all_disk`` asks the same with the global tests over the disk.
ALL_TESTS = ("p_global", "p_global_window", "p_sun_silence", "p_candidate_silence", "p_candidate_hart")


def merge_atlas(parts) -> xr.Dataset:
    """One flat atlas from the blocks of several processes (or datasets/paths of them).

    Raises:
        ValueError: the parts come from different atlases, overlap, or leave points out.
    """
    parts = [open_atlas(p) if isinstance(p, (str, os.PathLike)) else p for p in parts]
    if not parts:
        raise ValueError("merge_atlas: no parts given")
    keys = {p.attrs["fingerprint"] for p in parts}
    if len(keys) != 1:
        raise ValueError(f"merge_atlas: the parts come from {len(keys)} different atlases")
    ds = xr.concat(parts, dim="point", combine_attrs="override").sortby("point")
    points = ds["point"].to_numpy()
    expected = int(np.prod(json.loads(ds.attrs["shape"])))
    if len(np.unique(points)) != len(points):
        raise ValueError("merge_atlas: the parts overlap (a point appears twice)")
    if not np.array_equal(points, np.arange(expected)):
        missing = sorted(set(range(expected)) - set(points.tolist()))
        raise ValueError(f"merge_atlas: {len(missing)} of {expected} points missing, e.g. {missing[:5]}")
    ds.attrs["wall_s"] = float(sum(float(p.attrs["wall_s"]) for p in parts))
    return ds


def _binomial(x):
    p = np.mean(x, -1)
    return p, np.sqrt(p * (1 - p) / x.shape[-1])


def _mean_se(x):
    """Mean and standard error over the last axis of the finite values (NaN where < 1 / < 2)."""
    ok = np.isfinite(x)
    n = ok.sum(-1)
    z = np.where(ok, x, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = z.sum(-1) / n
        var = (np.where(ok, x - m[..., None], 0.0) ** 2).sum(-1) / (n - 1)
        se = np.where(n > 1, np.sqrt(var / n), np.nan)
    return m, se


def summaries(flat: xr.Dataset) -> dict[str, np.ndarray]:
    """``(P,)`` per-point probabilities, means and standard errors of a flat atlas.

    Binary per-run tests give ``p = mean`` and the binomial ``√(p(1 − p)/R)`` (0 at p = 0 or 1:
    then the 95 % bound is ``1 − 0.05^{1/R}``, stated in the dataset); the observers' tests are
    pooled over runs (``Σ silent / Σ observers``, each observer counted once) with the ratio
    estimator's standard error, NaN where no run has an observer like us."""
    tests = FermiTests(**json.loads(flat.attrs["tests"]))
    v = {k: flat[k].to_numpy().astype(np.float64) for k in flat.data_vars if "run" in flat[k].dims}
    out = {}
    disk = "v_now_disk" in v
    for sfx in ("", "_disk") if disk else ("",):  # over the GHZ, and over a colonizable disk
        out[f"p_global{sfx}"], out[f"p_global{sfx}_se"] = _binomial(v[f"v_now{sfx}"] < tests.threshold)
        out[f"p_global_window{sfx}"], out[f"p_global_window{sfx}_se"] = _binomial(
            v[f"v_max_window{sfx}"] < tests.threshold)
    out["p_sun_silence"], out["p_sun_silence_se"] = _binomial(v["sun_silent"])
    out["p_observer_silence"], out["p_observer_silence_se"] = _pooled(v["n_observers_silent"], v["n_observers"])
    out["p_hart"], out["p_hart_se"] = _pooled(v["n_observers_never_held"], v["n_observers"])
    out["p_candidate_silence"], out["p_candidate_silence_se"] = _pooled(v["n_candidates_silent"], v["n_candidates"])
    out["p_candidate_hart"], out["p_candidate_hart_se"] = _pooled(v["n_candidates_never_held"], v["n_candidates"])
    out["p_spanning"], out["p_spanning_se"] = _binomial(v["spanning"])
    out["p_joint"], out["p_joint_se"] = _mean_se(v["joint"])
    means = ("v_now", "v_mean_window", "alpha", "n_observers", "n_candidates")
    for name in means + (("v_now_disk",) if disk else ()):
        out[f"{name}_mean"], out[f"{name}_mean_se"] = _mean_se(v[name])
    for t in {**TESTS, **(DISK_TESTS if disk else {})}:
        out["consistent_" + t.removeprefix("p_")] = np.nan_to_num(out[t], nan=-1.0) >= tests.level

    def all_of(names):
        return np.logical_and.reduce([out["consistent_" + t.removeprefix("p_")] for t in names])

    out["consistent_all"] = all_of(ALL_TESTS)
    if disk:
        out["consistent_all_disk"] = all_of(tuple(t + "_disk" if t.startswith("p_global") else t
                                                  for t in ALL_TESTS))
    return out


def assemble_atlas(flat: xr.Dataset) -> xr.Dataset:
    """The labelled atlas grid of a complete flat atlas (docs/model.md §14.3).

    Dimensions: one per free parameter, named by :func:`axis_name` (``tau_134_234``,
    ``tau_310`` …) with coordinate τ in yr (and ``log10_…`` in log10 yr), ``run`` and ``t``
    (steps, Myr). Per-run variables ``(…, run)``, per-point summaries ``(…)``, the mean
    ``V/V0`` curve ``v_curve`` ``(…, t)``."""
    shape = tuple(json.loads(flat.attrs["shape"]))
    free = [tuple(g) for g in json.loads(flat.attrs["free"])]
    if flat.sizes["point"] != int(np.prod(shape)):
        raise ValueError(f"assemble_atlas: {flat.sizes['point']} points, the grid has {int(np.prod(shape))}")
    dims = [axis_name(g) for g in free]
    logs = [np.unique(flat["log10_" + d].to_numpy()) for d in dims]
    coords = {}
    for d, lg, g in zip(dims, logs, free):
        coords[d] = (d, 10.0 ** lg, {"units": "yr", "long_name": f"τ[{'='.join(g)}]"})
        coords["log10_" + d] = (d, lg, {"units": "log10 yr"})
    coords["run"] = flat["run"].to_numpy()
    coords["t"] = ("t", np.arange(flat.sizes["t"]), {"units": "Myr", "long_name": "step"})
    data = {}
    for name, var in flat.data_vars.items():
        rest = [dm for dm in var.dims if dm != "point"]
        data[name] = (dims + rest, var.to_numpy().reshape(shape + var.shape[1:]))
    for name, value in summaries(flat).items():
        data[name] = (dims, np.asarray(value).reshape(shape))
    ds = xr.Dataset(data, coords=coords, attrs=dict(flat.attrs))
    for t, what in {**TESTS, **DISK_TESTS}.items():
        if t in ds:
            ds[t].attrs["long_name"] = f"P({what})"
    ds["v_now"].attrs.update(long_name="V/V0 at t_now", units="1")
    ds.attrs["zero_se_note"] = ("a binomial SE is 0 where p = 0 or 1; the 95 % bound there is "
                                f"1 - 0.05**(1/R) = {1 - 0.05 ** (1 / flat.sizes['run']):.3g}")
    return ds


def save_atlas(ds: xr.Dataset, path: str | os.PathLike) -> Path:
    """Write an atlas (flat or assembled) atomically with the h5netcdf engine."""
    return write_dataset(ds, path, scalars=("seed", "runs", "wall_s"))


def open_atlas(path: str | os.PathLike) -> xr.Dataset:
    """An atlas file, loaded into memory.

    Raises:
        ValueError: the file is not an atlas file.
    """
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        if ds.attrs.get("format") != ATLAS_FORMAT:
            raise ValueError(f"{path}: not a ghz_jax atlas file (format {ds.attrs.get('format')!r}, "
                             f"expected {ATLAS_FORMAT!r})")
        return ds.load()


#: Per test, the per-run variables whose sums over runs are its successes and trials (``None``:
#: the run count); a binary test's successes are the runs where its indicator holds.
_COUNTS = {
    "p_observer_silence": ("n_observers_silent", "n_observers"),
    "p_hart": ("n_observers_never_held", "n_observers"),
    "p_candidate_silence": ("n_candidates_silent", "n_candidates"),
    "p_candidate_hart": ("n_candidates_never_held", "n_candidates"),
    "p_joint": ("joint", None),
    "p_sun_silence": ("sun_silent", None),
    "p_spanning": ("spanning", None),
}


def atlas_counts(ds: xr.Dataset, test: str = "p_joint") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(θ (P, d) log10 yr, successes (P,), trials (P,))`` of one test of an assembled atlas,
    the data of :func:`~ghz_jax.inference.fit_emulator`; points without trials are left out.

    The successes of ``p_joint`` are sums of per-run fractions (a quasi-binomial count)."""
    tests = FermiTests(**json.loads(ds.attrs["tests"]))
    dims = list(ds["p_global"].dims)
    flat = ds.stack(point=dims)
    globals_ = {"p_global": "v_now", "p_global_window": "v_max_window",
                "p_global_disk": "v_now_disk", "p_global_window_disk": "v_max_window_disk"}
    if test in globals_ and globals_[test] in flat:
        v = flat[globals_[test]]
        k, n = (v < tests.threshold).sum("run"), xr.full_like(v.isel(run=0), ds.sizes["run"])
    elif test in _COUNTS:
        num, den = _COUNTS[test]
        k = flat[num].astype(float).sum("run")
        n = flat[den].sum("run") if den else xr.full_like(k, ds.sizes["run"])
    else:
        allowed = set(_COUNTS) | {t for t, name in globals_.items() if name in flat}
        raise ValueError(f"test = {test!r}: allowed {sorted(allowed)}")
    theta = np.stack([flat["log10_" + d].to_numpy() for d in dims], -1)
    k, n = k.transpose("point").to_numpy().astype(float), n.transpose("point").to_numpy().astype(float)
    keep = n > 0
    return theta[keep], k[keep], n[keep]

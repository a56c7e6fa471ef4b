"""The figures 3–11 of Vukotić & Ćirković (2012), redrawn from results files (docs/model.md §6, §8).

One function per figure, each returning a :class:`matplotlib.figure.Figure` (built without
pyplot, rendered by Agg), every one stating the lattice resolution (cells/kpc) and the run
count of the ensemble it shows:

=========  ==========================================================================
figure     content (paper's figure number)
=========  ==========================================================================
fig03      census ``M_σ(t)``: run mean and ±1σ spread against the thin-disk age (3)
fig04      map of the σ = 3 cells at the analysis epoch (default t = 9500), kpc (4)
fig05      one cluster with its polygon, the convex hull of its cell centres (5)
fig06      the filling-factor distribution at the analysis epoch (6)
fig07      the mass function ``N(>S)`` with the least-squares and the MLE fits (7)
fig08      the lengthscale distribution, the GHZ width ``R_out − R_inn`` marked (8)
fig09      ``α(t)`` of every run over the late snapshot epochs (9)
fig10      ``α(t)`` over the last Gyr every 100 Myr: run mean, errors and trend (10)
fig11      ``⟨V/V0⟩`` over the last 2 Gyr for several colonization timescales (11)
fig12      the P_230 × 10^0.5 sensitivity run against its fiducial baseline (§2 text)
fig13      spanning clusters and V/V0 against the colonization timescale (docs/model.md §8)
=========  ==========================================================================

:func:`analyse` does the cluster work of one tensor point once (labels, polygons, fits at the
analysis epoch; ``α`` at every snapshot epoch); the figure functions take its result.
:func:`write_figures` draws them all for a main results file and, when given, a sweep and a
sensitivity results file, as PNG and PDF (and small PNGs for a repository). The command line is
``ghz-jax figures RESULTS --out DIR [--sweep SWEEP] [--sensitivity SENS]``.

Polygons, filling factors, lengthscales and spans are those of :mod:`ghz_jax.clusters`: the
spanning test uses its default slack of 2 cells; the literal docs/model.md §6 rule
(``span_tol_kpc = 1e-9``) is reported beside it.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon
from matplotlib.ticker import NullFormatter

from ..analysis._clusters import _GAMMA_BOUNDS  # the MLE's search interval, marked on figure 9
from ..analysis import (
    Cluster,
    PowerLawFit,
    analyse_clusters,
    choose_s_min_ks,
    fit_alpha_lsq,
    fit_alpha_mle,
    label_clusters,
    mass_function,
)
from ..ensemble import Ensemble
from ..model import DT_MYR, T_OFFSET_GYR, UNITS, Geometry, disk_age_gyr
from ._census import STATE_COLORS, STATE_LABELS

__all__ = [
    "FIGURES",
    "PAPER",
    "Analysis",
    "analyse",
    "fig03_census",
    "fig04_map",
    "fig05_polygon",
    "fig06_filling",
    "fig07_mass_function",
    "fig08_lengthscale",
    "fig09_alpha_late_epochs",
    "fig10_alpha_last_gyr",
    "fig11_v_over_v0_sweep",
    "fig12_p230_sensitivity",
    "fig13_spanning_vs_tau",
    "geometry_of",
    "merge_sweeps",
    "setting_text",
    "sweep_taus_myr",
    "tau_of",
    "write_figures",
]

#: What the paper states (its section 2; docs/model.md §8).
PAPER = {
    "cells_per_kpc": 100.0,
    "runs": 10,
    "t_now": 10_000,
    "epoch": 9500,
    "alpha": 1.72,
    "alpha_err": 0.01,
    "filling_large": 0.5,
    "lengthscale_peak_kpc": 0.1,
    "tc_onset_step": 7000,
}
#: The literal spanning rule of docs/model.md §6 (no slack), reported beside the default.
LITERAL_SPAN_TOL_KPC = 1e-9
#: Figure names, in order, as written by :func:`write_figures`.
FIGURES = (
    "fig03_census", "fig04_map", "fig05_polygon", "fig06_filling", "fig07_mass_function",
    "fig08_lengthscale", "fig09_alpha_late_epochs", "fig10_alpha_last_gyr",
    "fig11_v_over_v0_sweep", "fig12_p230_sensitivity", "fig13_spanning_vs_tau",
)
NO_CLUSTERS = "no clusters of σ = 3"
_GAMMA_MAX = _GAMMA_BOUNDS[1]  # upper bound of the MLE's density exponent γ (α = γ − 1)
_MAP_COLORS = ("#e6e6e6", "#cce8c0", "#bcd4f0", "#d62728", "white")  # σ = 0..3, inert


# ----------------------------------------------------------------------------- helpers
def geometry_of(ens: Ensemble) -> Geometry:
    """The lattice geometry of an ensemble (from its configuration's ``[grid]``)."""
    grid = ens.config.get("grid")
    if grid:
        return Geometry(grid["cells_per_kpc"], grid["r_inner_kpc"], grid["r_outer_kpc"])
    if ens.snapshots:  # no configuration: the default radii, the box size from a snapshot
        n = next(iter(ens.snapshots.values()))["lattice"].shape[-1]
        return Geometry(n / (2 * Geometry().r_outer_kpc))
    raise ValueError("ensemble has neither a [grid] configuration nor snapshots")


def _t_offset(ens: Ensemble) -> float:
    return float(ens.config.get("time", {}).get("t_offset_gyr", T_OFFSET_GYR))


def setting_text(ens: Ensemble, extra: str = "") -> str:
    """``R = … cells/kpc (… pc cells), N runs, t_now = …`` and how it compares with the paper."""
    geo = geometry_of(ens)
    points, runs = ens.census.shape[:2]
    cell_pc = 1000.0 / geo.cells_per_kpc
    text = (f"R = {geo.cells_per_kpc:g} cells/kpc ({cell_pc:.3g}-pc cells), {runs} run"
            f"{'s' if runs != 1 else ''}, t_now = {ens.census.shape[2] - 1}, V0 = {ens.V0:,} cells")
    if points > 1:
        text += f", {points} tensor points"
    if extra:
        text += f"; {extra}"
    if (geo.cells_per_kpc, runs) != (PAPER["cells_per_kpc"], PAPER["runs"]):
        text += "\n[reduced run; paper: R = 100 cells/kpc, 10 runs]"
    return text


def _figure(title: str, ens: Ensemble, ncols: int = 1, size=(7.5, 4.6), extra: str = ""):
    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    fig.suptitle(f"{title}\n{setting_text(ens, extra)}", fontsize="medium")
    return fig, axes


def _empty(ax, text: str = NO_CLUSTERS) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center",
            fontsize="large", color="0.3")


def _legend(ax, **kw) -> None:
    """A legend, when there is anything labelled to put in it."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _age_xaxis(ax, ens: Ensemble) -> None:
    """Thin-disk age on the bottom axis, the step t on the top axis (docs/model.md §1)."""
    off = _t_offset(ens)
    ax.set_xlabel(f"thin-disk age [Gyr]  (t·dt/1000 + {off:g} Gyr)")
    top = ax.secondary_xaxis("top", functions=(lambda a: (a - off) * 1000.0 / DT_MYR,
                                               lambda t: t * DT_MYR / 1000.0 + off))
    top.set_xlabel("step t [Myr since start]", fontsize="small")
    top.tick_params(labelsize="small")


def _safe_fit(fn, *args, **kw) -> PowerLawFit | None:
    try:
        return fn(*args, **kw)
    except ValueError:
        return None


def _ks_candidates(masses: np.ndarray) -> np.ndarray:
    """Candidate ``s_min`` for the KS choice: masses leaving a tail of ≥ max(10, min(50, n/4))."""
    m = np.sort(masses)
    u = np.unique(m)
    if u.size < 2:
        return u[:0]
    tail = m.size - np.searchsorted(m, u)
    return u[tail >= max(10, min(50, m.size // 4))]


def _s_min_ks(masses: np.ndarray) -> int | None:
    cand = _ks_candidates(masses)
    if cand.size == 0:
        return None
    try:
        return choose_s_min_ks(masses, cand)
    except ValueError:
        return None


def sweep_taus_myr(ens: Ensemble) -> list[float] | None:
    """The swept timescale of each tensor point in Myr, or None when the file has no sweep."""
    sweep = ens.config.get("sweep", {})
    taus = sweep.get("tau") or []
    if not sweep.get("elements") or len(taus) != ens.census.shape[0]:
        return None
    unit = ens.config.get("tensor", {}).get("unit", "yr")
    return [float(t) * UNITS[unit] for t in taus]


def _late(ens: Ensemble, last_gyr: float) -> np.ndarray:
    return ens.t >= ens.t[-1] - last_gyr * 1000.0 / DT_MYR


def merge_sweeps(sweeps: Sequence[Ensemble]) -> Ensemble:
    """Several sweep results files of the same elements and settings (grid, time, runs, seeds,
    snapshot epochs, every other timescale) as one, tensor points ordered by the swept τ.

    A sweep run in batches (e.g. the slow short-τ points apart) is analysed as one."""
    sweeps = list(sweeps)
    if len(sweeps) == 1:
        return sweeps[0]
    if not sweeps:
        raise ValueError("merge_sweeps: need at least one ensemble")

    def rest(e: Ensemble) -> dict:
        cfg = {k: v for k, v in e.config.items() if k != "output"}
        cfg["sweep"] = {k: v for k, v in cfg.get("sweep", {}).items() if k != "tau"}
        cfg["run"] = {k: v for k, v in cfg.get("run", {}).items() if k != "memory_limit_gb"}
        return cfg

    first = sweeps[0]
    for a, e in enumerate(sweeps[1:], 1):
        if sweep_taus_myr(e) is None or rest(e) != rest(first) or e.census.shape[1:] != first.census.shape[1:] \
                or sorted(e.snapshots) != sorted(first.snapshots):
            raise ValueError(f"merge_sweeps: sweep file {a} differs from the first in more than sweep.tau")
    taus = [t for e in sweeps for t in e.config["sweep"]["tau"]]
    order = np.argsort(taus, kind="stable")
    census = np.concatenate([e.census for e in sweeps])[order]
    snaps = {ep: {k: np.concatenate([e.snapshots[ep][k] for e in sweeps])[order] for k in first.snapshots[ep]}
             for ep in first.snapshots}
    config = {**first.config, "sweep": {**first.config["sweep"], "tau": [taus[i] for i in order]}}
    walls = [e.metadata.get("stage_wall_s", e.metadata.get("wall_s")) for e in sweeps]
    metadata = {**first.metadata, "merged_from": len(sweeps),
                "stage_wall_s": sum(w for w in walls if w is not None), "points": len(taus)}
    return Ensemble(census, snaps, first.V0, config, metadata)


# ----------------------------------------------------------------------------- analysis
@dataclass
class Analysis:
    """The cluster analysis of one tensor point of an ensemble (docs/model.md §6).

    ``epoch``: the analysis epoch (the stored snapshot nearest the one asked for; None without
    snapshots). ``clusters``: per run, the :class:`~ghz_jax.clusters.Cluster` list at ``epoch``.
    ``s_min``: the KS-chosen lower end of the MLE fit, pooled over runs (None: too few
    clusters). ``fits``: pooled fits at ``epoch`` (``"lsq"`` from S = 1, ``"lsq_smin"`` and
    ``"mle"`` from ``s_min``, ``"mle_s1"`` from S = 1); ``run_fits``: the same per run.
    ``alpha_epochs``: every snapshot epoch; ``alpha_t[method]`` ``(runs, epochs)`` and
    ``alpha_t_err``; ``alpha_t_pooled[method]`` ``(epochs,)`` (nan where a fit fails)."""

    point: int
    geometry: Geometry
    runs: int
    epoch: int | None
    connectivity: int
    large_mass: int
    clusters: list[list[Cluster]] = field(default_factory=list)
    s_min: int | None = None
    fits: dict[str, PowerLawFit | None] = field(default_factory=dict)
    run_fits: dict[str, list[PowerLawFit | None]] = field(default_factory=dict)
    alpha_epochs: list[int] = field(default_factory=list)
    alpha_t: dict[str, np.ndarray] = field(default_factory=dict)
    alpha_t_err: dict[str, np.ndarray] = field(default_factory=dict)
    alpha_t_pooled: dict[str, np.ndarray] = field(default_factory=dict)

    def column(self, name: str, run: int | None = None) -> np.ndarray:
        """A cluster attribute (``mass``, ``filling``, ``lengthscale_kpc``, ``radial_span_kpc``,
        ``spanning``) at ``epoch``, pooled over runs or of one run."""
        runs = self.clusters if run is None else [self.clusters[run]]
        vals = [getattr(c, name) for cl in runs for c in cl]
        dtype = bool if name == "spanning" else (np.int64 if name == "mass" else float)
        return np.array(vals, dtype=dtype)

    def spanning_literal(self, run: int | None = None) -> np.ndarray:
        """The literal docs/model.md §6 spanning flags (no slack): radial span ≥ R_out − R_inn."""
        width = self.geometry.r_outer_kpc - self.geometry.r_inner_kpc
        return self.column("radial_span_kpc", run) >= width - LITERAL_SPAN_TOL_KPC

    @property
    def has_clusters(self) -> bool:
        return any(self.clusters)


def _nearest_epoch(ens: Ensemble, epoch: int) -> int | None:
    if not ens.snapshots:
        return None
    return min(ens.snapshots, key=lambda e: (abs(e - epoch), -e))


def analyse(ens: Ensemble, point: int = 0, epoch: int = PAPER["epoch"], connectivity: int = 8,
            large_mass: int = 100, n_boot: int = 200, alpha_epochs: bool = True,
            seed: int = 0) -> Analysis:
    """Cluster analysis of tensor point ``point`` (docs/model.md §6): polygons and mass-function fits
    at the snapshot nearest ``epoch``, and (``alpha_epochs``) ``α`` at every snapshot epoch.

    Fits (pooled over runs, and per run): least squares on the cumulative from S = 1
    (``"lsq"``) and from the KS ``s_min`` (``"lsq_smin"``); the discrete MLE from the KS
    ``s_min`` (``"mle"``, bootstrap error, ``n_boot`` resamples) and from S = 1 (``"mle_s1"``).
    The KS ``s_min`` of the analysis epoch is kept fixed over the epochs of ``α(t)``."""
    geo = geometry_of(ens)
    runs = ens.census.shape[1]
    an = Analysis(point, geo, runs, _nearest_epoch(ens, epoch), connectivity, large_mass)
    if an.epoch is None:
        return an
    active = geo.active
    lattice = ens.snapshots[an.epoch]["lattice"][point]
    an.clusters = [
        analyse_clusters(lattice[r], active, geo.cell_kpc, geo.r_inner_kpc, geo.r_outer_kpc,
                         connectivity=connectivity)
        for r in range(runs)
    ]
    pooled = an.column("mass")
    an.s_min = _s_min_ks(pooled)
    an.fits, an.run_fits = _fits(pooled, [an.column("mass", r) for r in range(runs)], an.s_min,
                                 n_boot, seed)
    if alpha_epochs:
        _alpha_over_epochs(ens, an, active, n_boot=min(n_boot, 100), seed=seed)
    return an


def _fits(pooled, per_run, s_min, n_boot, seed):
    s = 1 if s_min is None else s_min
    kinds = {
        "lsq": lambda m: _safe_fit(fit_alpha_lsq, m, 1),
        "lsq_smin": lambda m: _safe_fit(fit_alpha_lsq, m, s),
        "mle": lambda m: _safe_fit(fit_alpha_mle, m, s, n_boot=n_boot, seed=seed),
        "mle_s1": lambda m: _safe_fit(fit_alpha_mle, m, 1, n_boot=n_boot, seed=seed),
    }
    return ({k: f(pooled) for k, f in kinds.items()},
            {k: [f(m) for m in per_run] for k, f in kinds.items()})


def _alpha_over_epochs(ens, an: Analysis, active, n_boot: int, seed: int) -> None:
    epochs = sorted(ens.snapshots)
    s = 1 if an.s_min is None else an.s_min
    methods = {"mle": lambda m: _safe_fit(fit_alpha_mle, m, s, n_boot=n_boot, seed=seed),
               "lsq": lambda m: _safe_fit(fit_alpha_lsq, m, 1)}
    shape = (an.runs, len(epochs))
    an.alpha_epochs = epochs
    for k in methods:
        an.alpha_t[k] = np.full(shape, np.nan)
        an.alpha_t_err[k] = np.full(shape, np.nan)
        an.alpha_t_pooled[k] = np.full(len(epochs), np.nan)
        an.alpha_t_pooled[k + "_err"] = np.full(len(epochs), np.nan)
    for e, epoch in enumerate(epochs):
        lat = ens.snapshots[epoch]["lattice"][an.point]
        masses = []
        for r in range(an.runs):
            labels, n = label_clusters((lat[r] == 3) & active, an.connectivity)
            masses.append(np.bincount(labels.ravel(), minlength=n + 1)[1:])
        for k, fit in methods.items():
            for r, m in enumerate(masses):
                f = fit(m)
                if f is not None:
                    an.alpha_t[k][r, e], an.alpha_t_err[k][r, e] = f.alpha, f.alpha_err
            f = fit(np.concatenate(masses))
            if f is not None:
                an.alpha_t_pooled[k][e], an.alpha_t_pooled[k + "_err"][e] = f.alpha, f.alpha_err


# ----------------------------------------------------------------------------- figure 3
def fig03_census(ens: Ensemble, point: int = 0) -> Figure:
    """Figure 3: ``M_σ(t)``, the run mean (line) and ±1σ over runs (band), linear and log."""
    fig, (lin, log) = _figure("Fig. 3: census M_σ(t) of the four states", ens, 2, (11, 4.6))
    age = disk_age_gyr(ens.t, _t_offset(ens))
    counts = ens.census[point].astype(float)  # (runs, t, 4)
    onset = disk_age_gyr(PAPER["tc_onset_step"], _t_offset(ens))
    for ax in (lin, log):
        for s in range(4):
            mean, sd = counts[..., s].mean(0), counts[..., s].std(0)
            ax.plot(age, mean, color=STATE_COLORS[s], lw=1.4, label=STATE_LABELS[s])
            if counts.shape[0] > 1:
                ax.fill_between(age, np.maximum(mean - sd, 0.5 if ax is log else 0), mean + sd,
                                color=STATE_COLORS[s], alpha=0.3, lw=0)
        if ens.t[-1] >= PAPER["tc_onset_step"]:
            ax.axvline(onset, color="k", ls=":", lw=1)
            ax.text(onset, 0.98, " t = 7000\n (paper: TCs appear)", transform=ax.get_xaxis_transform(),
                    va="top", fontsize="x-small")
        ax.set_xlim(age[0], age[-1])
        _age_xaxis(ax, ens)
    lin.set_ylabel("cells in state σ,  M_σ(t)  [cells]")
    lin.set_ylim(0, None)
    log.set_yscale("log")
    log.set_ylim(0.5, ens.V0 * 1.5)
    log.set_ylabel("M_σ(t)  [cells, log scale]")
    lin.legend(title="run mean (band: ±1σ over runs)", fontsize="x-small", title_fontsize="x-small")
    return fig


# ----------------------------------------------------------------------------- figure 4
def _state_image():
    cmap = ListedColormap(_MAP_COLORS)
    norm = BoundaryNorm(np.arange(-0.5, 5.5), cmap.N)
    return cmap, norm


def _draw_ghz(ax, geo: Geometry) -> None:
    for r in (geo.r_inner_kpc, geo.r_outer_kpc):
        ax.add_patch(Circle((0, 0), r, fill=False, color="k", lw=0.7, ls="--"))


def fig04_map(ens: Ensemble, an: Analysis, run: int = 0) -> Figure:
    """Figure 4: the lattice of one run at the analysis epoch (σ = 3 in red), with a zoom on
    the largest cluster; axes in kpc."""
    title = "Fig. 4: technological civilizations (σ = 3, red) in the GHZ"
    if an.epoch is None:
        fig, (ax,) = _figure(title, ens)
        _empty(ax, "no snapshots in this results file")
        return fig
    fig, (full, zoom) = _figure(f"{title} at t = {an.epoch} (run {run})", ens, 2, (11, 5.6))
    geo = an.geometry
    lat = ens.snapshots[an.epoch]["lattice"][an.point, run]
    cmap, norm = _state_image()
    ext = geo.extent_kpc()
    for ax in (full, zoom):
        ax.imshow(lat, origin="lower", extent=ext, cmap=cmap, norm=norm, interpolation="nearest")
        _draw_ghz(ax, geo)
        ax.set_xlabel("x [kpc]")
        ax.set_ylabel("y [kpc]")
        ax.set_aspect("equal")
    full.set_title(f"whole GHZ ({geo.r_inner_kpc:g}–{geo.r_outer_kpc:g} kpc, dashed)", fontsize="small")
    n_tc = int(np.count_nonzero(lat == 3))
    handles = [Polygon([[0, 0]], color=c, label=l) for c, l in zip(_MAP_COLORS[:4], STATE_LABELS)]
    full.legend(handles=handles, fontsize="x-small", loc="center", title=f"{n_tc:,} TC cells",
                title_fontsize="x-small")
    clusters = an.clusters[run]
    if not clusters:
        _empty(zoom, f"{NO_CLUSTERS} at t = {an.epoch}")
        zoom.set_title("zoom", fontsize="small")
        return fig
    big = max(clusters, key=lambda c: c.mass)
    lo, hi = big.hull.min(0), big.hull.max(0)
    centre = (lo + hi) / 2
    half = max(0.4, 0.6 * float((hi - lo).max()))
    half = min(half, geo.r_outer_kpc)
    zoom.set_xlim(centre[0] - half, centre[0] + half)
    zoom.set_ylim(centre[1] - half, centre[1] + half)
    zoom.add_patch(Polygon(big.hull, closed=True, fill=False, color="k", lw=0.8))
    zoom.set_title(f"zoom on the largest cluster (S = {big.mass:,} cells, hull in black)",
                   fontsize="small")
    full.add_patch(Polygon([[centre[0] - half, centre[1] - half], [centre[0] + half, centre[1] - half],
                            [centre[0] + half, centre[1] + half], [centre[0] - half, centre[1] + half]],
                           closed=True, fill=False, color="k", lw=0.8))
    return fig


# ----------------------------------------------------------------------------- figure 5
def fig05_polygon(ens: Ensemble, an: Analysis, run: int = 0, which: str = "largest") -> Figure:
    """Figure 5: one cluster (``which`` = "largest" or "median-large": the median of the
    clusters of ≥ ``large_mass`` cells), its cells and its polygon (convex hull of the cell
    centres), with S, filling factor, lengthscale and radial span."""
    title = "Fig. 5: the polygonal representation of a σ = 3 cluster"
    fig, (ax,) = _figure(title, ens, 1, (7.2, 6.6))
    if an.epoch is None or not an.clusters[run]:
        _empty(ax, "no snapshots" if an.epoch is None else f"{NO_CLUSTERS} at t = {an.epoch}")
        return fig
    clusters = an.clusters[run]
    if which == "largest":
        c = max(clusters, key=lambda c: c.mass)
    else:
        large = sorted((c for c in clusters if c.mass >= an.large_mass), key=lambda c: c.mass)
        c = large[len(large) // 2] if large else max(clusters, key=lambda c: c.mass)
    geo = an.geometry
    lat = ens.snapshots[an.epoch]["lattice"][an.point, run]
    labels, _ = label_clusters((lat == 3) & geo.active, an.connectivity)
    img = lat.astype(float).copy()
    img[(lat == 3) & (labels != c.label)] = 5  # other TC cells
    img[labels == c.label] = 3
    cmap = ListedColormap(list(_MAP_COLORS) + ["#f5a3a3"])
    norm = BoundaryNorm(np.arange(-0.5, 6.5), cmap.N)
    ax.imshow(img, origin="lower", extent=geo.extent_kpc(), cmap=cmap, norm=norm,
              interpolation="nearest")
    hull = c.hull
    if len(hull) >= 3:
        ax.add_patch(Polygon(hull, closed=True, fill=False, color="k", lw=1.2, label="polygon (convex hull)"))
    ax.plot(hull[:, 0], hull[:, 1], "k.", ms=4)
    if len(hull) > 1:  # the lengthscale: the hull diameter
        d = np.hypot(*(hull[:, None, :] - hull[None, :, :]).transpose(2, 0, 1))
        i, j = np.unravel_index(np.argmax(d), d.shape)
        ax.plot(hull[[i, j], 0], hull[[i, j], 1], "k--", lw=1, label="lengthscale (hull diameter)")
    lo, hi = hull.min(0), hull.max(0)
    pad = max(0.15 * float((hi - lo).max()), 4 * geo.cell_kpc)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    _draw_ghz(ax, geo)
    ax.set_aspect("equal")
    ax.set_xlabel("x [kpc]")
    ax.set_ylabel("y [kpc]")
    info = (f"t = {an.epoch}, run {run}: S = {c.mass:,} cells\n"
            f"filling factor = {c.filling:.2f}\nlengthscale = {c.lengthscale_kpc:.3g} kpc\n"
            f"radial span = {c.radial_span_kpc:.3g} kpc"
            f" ({'spanning' if c.spanning else 'not spanning'} the {geo.r_outer_kpc - geo.r_inner_kpc:g}-kpc GHZ)")
    ax.text(0.02, 0.98, info, transform=ax.transAxes, va="top", fontsize="small",
            bbox=dict(fc="white", ec="0.6", alpha=0.85))
    ax.legend(loc="lower right", fontsize="x-small",
              handles=ax.get_legend_handles_labels()[0]
              + [Polygon([[0, 0]], color=_MAP_COLORS[3], label="this cluster"),
                 Polygon([[0, 0]], color="#f5a3a3", label="other σ = 3 cells")])
    return fig


# ----------------------------------------------------------------------------- figure 6
def _log_bin_stat(x, y, stat=np.median, per_decade=4):
    if x.size == 0:
        return np.array([]), np.array([])
    edges = 10 ** np.arange(0, np.log10(x.max()) + 1.0 / per_decade + 1e-9, 1.0 / per_decade)
    idx = np.digitize(x, edges)
    centres, vals = [], []
    for b in np.unique(idx):
        sel = idx == b
        if sel.sum() >= 3:
            centres.append(np.sqrt(edges[b - 1] * edges[min(b, edges.size - 1)]))
            vals.append(stat(y[sel]))
    return np.array(centres), np.array(vals)


def fig06_filling(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 6: filling factors (S / active cells in the polygon) of the σ = 3 clusters at the
    analysis epoch: against mass, and the distribution of the large clusters."""
    fig, (sc, hist) = _figure(f"Fig. 6: filling factors of σ = 3 clusters at t = {an.epoch}", ens, 2, (11, 4.6))
    mass, fill = an.column("mass"), an.column("filling")
    multi = mass >= 3  # one or two cells fill their polygon by construction
    if not multi.any():
        for ax in (sc, hist):
            _empty(ax, "no clusters of σ = 3 with ≥ 3 cells" if an.epoch is not None else "no snapshots")
        return fig
    sc.scatter(mass[multi], fill[multi], s=4, alpha=0.35, color="tab:red", lw=0, label="clusters (all runs)")
    xc, med = _log_bin_stat(mass[multi], fill[multi])
    sc.plot(xc, med, "k-o", ms=3, lw=1.2, label="median per mass bin")
    sc.axhline(PAPER["filling_large"], color="k", ls=":", lw=1)
    sc.text(1.05 * mass[multi].min(), PAPER["filling_large"] + 0.02, "paper: ≈ 50 % for large clusters",
            fontsize="x-small")
    sc.axvline(an.large_mass, color="0.5", ls="--", lw=0.8)
    sc.set_xscale("log")
    sc.set_ylim(0, 1.02)
    sc.set_xlabel("cluster mass S [cells]")
    sc.set_ylabel("filling factor  (S / active cells in polygon)")
    sc.legend(fontsize="x-small", loc="lower left")
    bins = np.linspace(0, 1, 21)
    hist.hist(fill[multi], bins=bins, color="0.75", label=f"S ≥ 3 ({multi.sum():,} clusters)")
    large = mass >= an.large_mass
    if large.sum() >= 10:
        hist.hist(fill[large], bins=bins, color="tab:red", alpha=0.8,
                  label=f"S ≥ {an.large_mass} ({large.sum():,}); median {np.median(fill[large]):.2f}")
    else:  # too few large clusters: the 10 largest of every run
        top = [c for cl in an.clusters for c in sorted(cl, key=lambda c: -c.mass)[:10]]
        f_top = np.array([c.filling for c in top])
        lo_m = min(c.mass for c in top)
        hist.hist(f_top, bins=bins, color="tab:red", alpha=0.8,
                  label=f"10 largest of each run (S ≥ {lo_m}; {large.sum()} reach S ≥ {an.large_mass}); "
                        f"median {np.median(f_top):.2f}")
    hist.axvline(PAPER["filling_large"], color="k", ls=":", lw=1, label="paper: ≈ 0.5")
    hist.set_yscale("log")
    hist.set_xlabel("filling factor")
    hist.set_ylabel("clusters per bin (all runs)")
    hist.legend(fontsize="x-small", loc="upper left")
    return fig


# ----------------------------------------------------------------------------- figure 7
def fig07_mass_function(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 7: ``N(>S)`` (as ``N(≥S)``) per run and pooled, with the least-squares fit from
    S = 1 and the discrete MLE from the KS ``s_min``; the paper's α = 1.72 for reference."""
    fig, (ax,) = _figure(f"Fig. 7: mass function of σ = 3 clusters at t = {an.epoch}", ens, 1, (7.5, 5.2))
    pooled = an.column("mass")
    if pooled.size == 0:
        _empty(ax, f"{NO_CLUSTERS} at t = {an.epoch}" if an.epoch is not None else "no snapshots")
        return fig
    runs = an.runs
    for r in range(runs):
        S, N = mass_function(an.column("mass", r))
        if S.size:
            ax.step(S, N, where="post", color="0.6", lw=0.7, label="single runs" if r == 0 else None)
    S, N = mass_function(pooled)
    ax.plot(S, N / runs, "ko", ms=2.5, label=f"all runs pooled, per run ({pooled.size:,} clusters)")
    lsq, mle = an.fits.get("lsq"), an.fits.get("mle")
    if lsq is not None:
        # log N_pooled = c − α log S: refit the intercept for the line.
        sel = S >= lsq.s_min
        c = np.mean(np.log(N[sel] / runs) + lsq.alpha * np.log(S[sel]))
        xs = np.array([lsq.s_min, S.max()], float)
        ax.plot(xs, np.exp(c) * xs ** -lsq.alpha, "b-", lw=1.3,
                label=f"least squares, S ≥ {lsq.s_min}: α = {lsq.alpha:.3f} ± {lsq.alpha_err:.3f}")
    if mle is not None:
        n0 = np.count_nonzero(pooled >= mle.s_min) / runs
        xs = np.array([mle.s_min, S.max()], float)
        ax.plot(xs, n0 * (xs / mle.s_min) ** -mle.alpha, "r-", lw=1.3,
                label=f"discrete MLE, S ≥ {mle.s_min} (KS): α = {mle.alpha:.3f} ± {mle.alpha_err:.3f}")
    xs = np.array([1.0, S.max()])
    ax.plot(xs, (N[0] / runs) * xs ** -PAPER["alpha"], "k:", lw=1, label="slope of the paper's α = 1.72")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cluster mass S [cells]")
    ax.set_ylabel("N(≥S)  [clusters per run]")
    ax.set_ylim(0.5 / runs, None)
    ax.legend(fontsize="x-small", loc="lower left")
    return fig


# ----------------------------------------------------------------------------- figure 8
def fig08_lengthscale(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 8: the lengthscales (polygon diameters) of the σ = 3 clusters at the analysis
    epoch; the GHZ width R_out − R_inn is the vertical line."""
    fig, (hist, sc) = _figure(f"Fig. 8: lengthscales of σ = 3 clusters at t = {an.epoch}", ens, 2, (11, 4.6))
    geo = an.geometry
    width = geo.r_outer_kpc - geo.r_inner_kpc
    L, mass = an.column("lengthscale_kpc"), an.column("mass")
    if L.size == 0:
        for ax in (hist, sc):
            _empty(ax, f"{NO_CLUSTERS} at t = {an.epoch}" if an.epoch is not None else "no snapshots")
        return fig
    multi = mass >= 2
    single = int((~multi).sum())
    lo = geo.cell_kpc
    edges = lo * 10 ** np.arange(0, np.log10(2 * geo.r_outer_kpc / lo) + 0.1, 0.1)
    if multi.any():
        hist.hist(L[multi], bins=edges, color="tab:red", alpha=0.8,
                  label=f"S ≥ 2 ({multi.sum():,} clusters, all runs)")
        counts, _ = np.histogram(L[multi], edges)
        peak = np.sqrt(edges[np.argmax(counts)] * edges[np.argmax(counts) + 1])
        hist.axvline(peak, color="tab:red", ls="-.", lw=0.8)
        hist.text(peak, 0.02, f" mode {peak:.3g} kpc", transform=hist.get_xaxis_transform(),
                  fontsize="x-small", color="tab:red", rotation=90, va="bottom")
    hist.axvline(width, color="k", lw=1.2, label=f"GHZ width R_out − R_inn = {width:g} kpc")
    hist.axvline(PAPER["lengthscale_peak_kpc"], color="k", ls=":", lw=1, label="paper's peak ≈ 0.1 kpc")
    hist.axvline(geo.cell_kpc, color="0.5", ls="--", lw=0.8, label=f"one cell = {geo.cell_kpc:.3g} kpc")
    hist.set_xscale("log")
    hist.set_yscale("log")
    hist.set_xlabel("lengthscale (polygon diameter) [kpc]")
    hist.set_ylabel("clusters per bin (0.1 dex)")
    hist.legend(fontsize="x-small", loc="upper right",
                title=f"+ {single:,} single-cell clusters (lengthscale 0, not shown)",
                title_fontsize="x-small")
    top = hist.secondary_xaxis("top", functions=(lambda x: x / geo.cell_kpc, lambda c: c * geo.cell_kpc))
    top.set_xlabel("lengthscale [cells]", fontsize="small")
    if multi.any():
        spanning = an.column("spanning")
        sc.scatter(L[multi], mass[multi], s=4, alpha=0.35, lw=0, color="tab:red", label="clusters")
        if spanning.any():
            sc.scatter(L[spanning], mass[spanning], s=30, facecolor="none", edgecolor="k",
                       label=f"spanning ({spanning.sum()})")
        sc.legend(fontsize="x-small", loc="upper left")
    sc.axvline(width, color="k", lw=1.2)
    sc.set_xscale("log")
    sc.set_yscale("log")
    for axis in (sc.xaxis, sc.yaxis):
        axis.set_minor_formatter(NullFormatter())
    sc.set_xlabel("lengthscale [kpc]")
    sc.set_ylabel("cluster mass S [cells]")
    return fig


# ----------------------------------------------------------------------------- figures 9–10
def _alpha_axes(ax, ens, an):
    ax.set_ylabel("mass index α  (N(>S) ∝ S^−α)")
    _age_xaxis(ax, ens)
    if an.epoch is not None and PAPER["epoch"] <= ens.t[-1]:
        age = disk_age_gyr(PAPER["epoch"], _t_offset(ens))
        ax.errorbar([age], [PAPER["alpha"]], [PAPER["alpha_err"]], fmt="k*", ms=9,
                    label="paper: α = 1.72 ± 0.01 at t = 9500")


def fig09_alpha_late_epochs(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 9: α of every run at every snapshot epoch (late epochs), MLE and least squares."""
    fig, (mle_ax, lsq_ax) = _figure("Fig. 9: mass index α(t) of σ = 3 clusters, every run", ens, 2, (11, 4.6))
    if not an.alpha_epochs:
        for ax in (mle_ax, lsq_ax):
            _empty(ax, "no snapshots")
        return fig
    age = disk_age_gyr(np.array(an.alpha_epochs), _t_offset(ens))
    for ax, k, what in ((mle_ax, "mle", f"discrete MLE, S ≥ {an.s_min or 1}"),
                        (lsq_ax, "lsq", "least squares on N(>S), S ≥ 1")):
        a = an.alpha_t[k]
        if np.all(np.isnan(a)):
            _empty(ax, NO_CLUSTERS + " at any epoch")
        for r in range(a.shape[0]):
            ax.plot(age, a[r], "-o", ms=2.5, lw=0.8, alpha=0.7, label=f"run {r}" if a.shape[0] <= 10 else None)
        ax.plot(age, an.alpha_t_pooled[k], "k-", lw=2, label="all runs pooled")
        if k == "mle":
            ax.axhline(_GAMMA_MAX - 1, color="0.5", ls=":", lw=0.8)
            ax.text(age[0], _GAMMA_MAX - 1, "MLE search bound (not power-law-like there)", fontsize="xx-small",
                    color="0.4", va="bottom")
        _alpha_axes(ax, ens, an)
        ax.set_title(what, fontsize="small")
        if age.size > 1:
            ax.set_xlim(age[0] - 0.02, age[-1] + 0.02)
        if np.all(np.isnan(a)):
            ax.set_ylim(0, 3)
        _legend(ax, fontsize="xx-small", ncol=2)
    return fig


def trend(x, y, yerr=None):
    """Weighted straight-line fit ``y = a + b x``: ``(b, b_err)`` (nan when < 3 points)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(y)
    if yerr is not None:
        yerr = np.asarray(yerr, float)
        ok &= np.isfinite(yerr) & (yerr > 0)
    if ok.sum() < 3:
        return float("nan"), float("nan")
    w = None if yerr is None else 1.0 / yerr[ok] ** 2
    coef, cov = np.polyfit(x[ok], y[ok], 1, w=None if w is None else np.sqrt(w), cov="unscaled" if w is not None else True)
    err = math.sqrt(cov[0, 0])
    if w is not None:  # scale by the reduced chi² when it exceeds 1 (errors underestimated)
        resid = y[ok] - np.polyval(coef, x[ok])
        chi2 = float(np.sum(resid**2 * w)) / max(ok.sum() - 2, 1)
        err *= math.sqrt(max(chi2, 1.0))
    return float(coef[0]), err


def alpha_last_gyr(an: Analysis, t_now: int, method: str = "mle"):
    """``(epochs, mean, err)`` of α over the last Gyr: the run mean and its standard error
    (run-to-run scatter / √runs, or the mean fit error when there is one run)."""
    if not an.alpha_epochs:
        return np.array([]), np.array([]), np.array([])
    ep = np.array(an.alpha_epochs)
    sel = ep >= t_now - 1000
    a = an.alpha_t[method][:, sel]
    n = np.sum(np.isfinite(a), 0)
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-nan columns: no clusters there
        mean = np.nanmean(a, 0)
        if a.shape[0] > 1:
            err = np.nanstd(a, 0, ddof=1) / np.sqrt(n)
        else:
            err = an.alpha_t_err[method][0, sel]
    err = np.where(n >= 1, err, np.nan)
    return ep[sel], mean, err


def fig10_alpha_last_gyr(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 10: α over the last Gyr every 100 Myr: run mean ± standard error, both fits, and
    the fitted linear trend (per Gyr)."""
    fig, (ax,) = _figure("Fig. 10: mass index α over the last Gyr (snapshots every 100 Myr)", ens, 1, (7.8, 5.0))
    t_now = int(ens.t[-1])
    any_drawn = False
    for k, color, what in (("mle", "tab:red", f"discrete MLE, S ≥ {an.s_min or 1}"),
                           ("lsq", "tab:blue", "least squares, S ≥ 1")):
        ep, mean, err = alpha_last_gyr(an, t_now, k)
        if ep.size == 0 or np.all(np.isnan(mean)):
            continue
        any_drawn = True
        age = disk_age_gyr(ep, _t_offset(ens))
        slope, slope_err = trend(ep / 1000.0, mean, err if an.runs > 1 else None)
        ax.errorbar(age, mean, err, fmt="o-", ms=4, capsize=2, color=color,
                    label=f"{what}: trend {slope:+.3f} ± {slope_err:.3f} per Gyr")
    if not any_drawn:
        _empty(ax, NO_CLUSTERS + " in the last Gyr" if an.alpha_epochs else "no snapshots")
    _alpha_axes(ax, ens, an)
    ax.set_title(f"run mean ± standard error over {an.runs} runs", fontsize="small")
    _legend(ax, fontsize="x-small")
    return fig


# ----------------------------------------------------------------------------- figures 11–13
def _tau_labels(ens: Ensemble) -> list[str]:
    taus = sweep_taus_myr(ens)
    if taus is None:
        return [f"point {p}" for p in range(ens.census.shape[0])]
    names = "/".join(ens.config["sweep"]["elements"])
    return [f"τ({names}) = {t:g} Myr" for t in taus]


def fig11_v_over_v0_sweep(sweep: Ensemble, main: Ensemble | None = None, last_gyr: float = 2.0) -> Figure:
    """Figure 11: ``⟨V/V0⟩(t)`` over the last ``last_gyr`` Gyr for each colonization timescale of
    a sweep (mean over runs, band ±1σ); the main ensemble's fiducial curve dashed when given."""
    fig, (ax,) = _figure(f"Fig. 11: ⟨V/V0⟩ over the last {last_gyr:g} Gyr for several colonization timescales",
                         sweep, 1, (10.0, 5.4))
    keep = _late(sweep, last_gyr)
    age = disk_age_gyr(sweep.t, _t_offset(sweep))[keep]
    v = sweep.v_over_v0[:, :, keep]
    for p, label in enumerate(_tau_labels(sweep)):
        mean, sd = v[p].mean(0), v[p].std(0)
        (line,) = ax.plot(age, mean, lw=1.5, label=f"{label}: {mean[-1]:.3g} today")
        if v.shape[1] > 1:
            ax.fill_between(age, np.maximum(mean - sd, 1e-7), mean + sd, color=line.get_color(), alpha=0.25, lw=0)
    if main is not None:
        km = _late(main, last_gyr)
        vm = main.v_over_v0[0][:, km].mean(0)
        gm = geometry_of(main)
        ax.plot(disk_age_gyr(main.t, _t_offset(main))[km], vm, "k--", lw=1.2,
                label=f"main ensemble, fiducial ({gm.cells_per_kpc:g} cells/kpc, {main.census.shape[1]} runs)")
    ax.set_yscale("log")
    means = v.mean(1)
    positive = means[means > 0]
    if positive.size:
        ax.set_ylim(max(0.5 * positive.min(), 1e-3 * positive.max()), 2 * positive.max())
    ax.set_ylabel("⟨V/V0⟩  (TC cells / GHZ cells)")
    _age_xaxis(ax, sweep)
    ax.set_xlim(age[0], age[-1])
    ax.legend(fontsize="x-small", title="mean over runs (band: ±1σ)", title_fontsize="x-small",
              loc="center left", bbox_to_anchor=(1.01, 0.5))
    return fig


def fig12_p230_sensitivity(sens: Ensemble, base: Ensemble, base_point: int = 0, sens_point: int = 0,
                           an_base: Analysis | None = None, an_sens: Analysis | None = None,
                           divisor: float = math.sqrt(10.0)) -> Figure:
    """P_230 × 10^0.5 (its τ divided by √10) against the fiducial baseline: ``V/V0(t)`` over the
    last 2 Gyr and the mass functions at the analysis epoch."""
    fig, (vax, max_) = _figure("P_230 × 10^0.5 sensitivity run against the fiducial tensor", sens, 2, (11, 4.6))
    t_b, t_s = tau_of(base, base_point, "P_230"), tau_of(sens, sens_point, "P_230")
    for ens, p, label, color in ((base, base_point, f"fiducial (τ_230 = {t_b:.3g} Myr)", "k"),
                                 (sens, sens_point, f"P_230 × 10^0.5 (τ_230 = {t_s:.3g} Myr)", "tab:orange")):
        keep = _late(ens, 2.0)
        v = ens.v_over_v0[p][:, keep]
        age = disk_age_gyr(ens.t, _t_offset(ens))[keep]
        vax.plot(age, v.mean(0), color=color, lw=1.5, label=f"{label}: {v.mean(0)[-1]:.3g} today")
        if v.shape[0] > 1:
            vax.fill_between(age, v.mean(0) - v.std(0), v.mean(0) + v.std(0), color=color, alpha=0.25, lw=0)
    vax.set_ylabel("⟨V/V0⟩  (TC cells / GHZ cells)")
    _age_xaxis(vax, sens)
    vax.legend(fontsize="x-small", title="mean over runs (band: ±1σ)", title_fontsize="x-small")
    drawn = False
    for an, label, color in ((an_base, "fiducial", "k"), (an_sens, "P_230 × 10^0.5", "tab:orange")):
        if an is None or not an.has_clusters:
            continue
        drawn = True
        S, N = mass_function(an.column("mass"))
        fit = an.fits.get("mle")
        txt = f", MLE α = {fit.alpha:.3f} ± {fit.alpha_err:.3f} (S ≥ {fit.s_min})" if fit else ""
        max_.step(S, N / an.runs, where="post", color=color, label=f"{label}{txt}")
    if not drawn:
        _empty(max_, NO_CLUSTERS + " (or no snapshots)")
    else:
        max_.set_xscale("log")
        max_.set_yscale("log")
        max_.legend(fontsize="x-small")
    max_.set_xlabel("cluster mass S [cells]")
    max_.set_ylabel("N(≥S)  [clusters per run]")
    epoch = an_sens.epoch if an_sens is not None else None
    max_.set_title(f"mass functions at t = {epoch}", fontsize="small")
    return fig


def spanning_by_point(sweep: Ensemble, analyses: Sequence[Analysis]) -> dict[str, np.ndarray]:
    """Per tensor point: the fraction of runs with a spanning cluster (default slack and
    literal), the largest radial span / GHZ width (run mean), and today's mean V/V0."""
    frac, frac_lit, span = [], [], []
    for an in analyses:
        width = an.geometry.r_outer_kpc - an.geometry.r_inner_kpc
        if an.epoch is None:
            frac.append(np.nan), frac_lit.append(np.nan), span.append(np.nan)
            continue
        frac.append(np.mean([bool(an.column("spanning", r).any()) for r in range(an.runs)]))
        frac_lit.append(np.mean([bool(an.spanning_literal(r).any()) for r in range(an.runs)]))
        span.append(np.mean([an.column("radial_span_kpc", r).max(initial=0.0) / width for r in range(an.runs)]))
    return {"spanning_fraction": np.array(frac), "spanning_fraction_literal": np.array(frac_lit),
            "max_span_over_width": np.array(span), "v_over_v0_now": sweep.v_over_v0[:, :, -1].mean(1)}


def fig13_spanning_vs_tau(sweep: Ensemble, analyses: Sequence[Analysis],
                          fiducial_tau_myr: float | None = 110.0) -> Figure:
    """Spanning clusters at the analysis epoch and today's ⟨V/V0⟩ against the colonization
    timescale (the tension of docs/model.md §8 targets 5 and 6)."""
    epoch = analyses[0].epoch if analyses else None
    fig, (ax,) = _figure(f"Spanning σ = 3 clusters at t = {epoch} and ⟨V/V0⟩ against τ_col", sweep, 1, (7.8, 5.0))
    taus = sweep_taus_myr(sweep) or list(range(sweep.census.shape[0]))
    d = spanning_by_point(sweep, analyses)
    if epoch is None:
        _empty(ax, "no snapshots in the sweep file")
    ax.plot(taus, d["spanning_fraction"], "ko-", label="runs with a spanning cluster (2-cell slack)")
    ax.plot(taus, d["spanning_fraction_literal"], "ks--", mfc="none", label="same, literal rule (no slack)")
    ax.plot(taus, d["max_span_over_width"], "^-", color="tab:purple", label="largest radial span / GHZ width (run mean)")
    ax.set_ylim(-0.05, 1.1)
    ax.set_xlabel("colonization timescale τ(P_134) = τ(P_234)  [Myr]")
    ax.set_ylabel("fraction of runs;  span / width")
    if fiducial_tau_myr is not None and min(taus) <= fiducial_tau_myr <= max(taus):
        ax.axvline(fiducial_tau_myr, color="0.5", ls=":", lw=1)
        ax.text(fiducial_tau_myr, 1.02, f" fiducial {fiducial_tau_myr:g} Myr", fontsize="x-small", color="0.4")
    right = ax.twinx()
    right.plot(taus, d["v_over_v0_now"], "D-", color="tab:red", label="⟨V/V0⟩ today (right axis)")
    right.set_yscale("log")
    right.set_ylabel("⟨V/V0⟩ at t_now", color="tab:red")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = right.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize="x-small", loc="center right")
    return fig


# ----------------------------------------------------------------------------- writing
def _save(fig: Figure, name: str, out: Path, small: Path | None, dpi: int, small_dpi: int,
          small_max_bytes: int) -> list[Path]:
    paths = []
    for ext in ("png", "pdf"):
        p = out / f"{name}.{ext}"
        fig.savefig(p, dpi=dpi)
        paths.append(p)
    if small is not None:
        p = small / f"{name}.png"
        d = small_dpi
        while True:
            fig.savefig(p, dpi=d)
            if p.stat().st_size < small_max_bytes or d <= 30:
                break
            d = int(d * 0.8)
        paths.append(p)
    return paths


def write_figures(main: Ensemble, out_dir: str | os.PathLike, sweep: Ensemble | None = None,
                  sensitivity: Ensemble | None = None, *, analysis: Analysis | None = None,
                  sweep_analyses: Sequence[Analysis] | None = None,
                  sensitivity_analyses: tuple[Analysis, Analysis] | None = None,
                  sensitivity_pairing: tuple[Ensemble, int, int] | None = None,
                  epoch: int = PAPER["epoch"], connectivity: int = 8, large_mass: int = 100,
                  n_boot: int = 200, dpi: int = 150, small_dir: str | os.PathLike | None = None,
                  small_dpi: int = 72, small_max_bytes: int = 300_000,
                  divisor: float = math.sqrt(10.0)) -> list[Path]:
    """Draw every figure as PNG and PDF into ``out_dir`` (and small PNGs into ``small_dir``,
    each under ``small_max_bytes``); returns the files written.

    ``main``: figures 3–10. ``sweep``: figures 11 and 13. ``sensitivity``: figure 12, against
    ``sensitivity_pairing = (baseline ensemble, baseline point, sensitivity point)`` — by
    default point 0 of a 2-point sensitivity file against its point 1, or the sweep's point at
    the fiducial τ (110 Myr) against a 1-point file. Analyses not given are computed."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    small = None if small_dir is None else Path(small_dir)
    if small is not None:
        small.mkdir(parents=True, exist_ok=True)
    kw = dict(epoch=epoch, connectivity=connectivity, large_mass=large_mass, n_boot=n_boot)
    an = analysis if analysis is not None else analyse(main, **kw)
    figs: dict[str, Figure] = {
        "fig03_census": fig03_census(main),
        "fig04_map": fig04_map(main, an),
        "fig05_polygon": fig05_polygon(main, an),
        "fig06_filling": fig06_filling(main, an),
        "fig07_mass_function": fig07_mass_function(main, an),
        "fig08_lengthscale": fig08_lengthscale(main, an),
        "fig09_alpha_late_epochs": fig09_alpha_late_epochs(main, an),
        "fig10_alpha_last_gyr": fig10_alpha_last_gyr(main, an),
    }
    if sweep is not None:
        figs["fig11_v_over_v0_sweep"] = fig11_v_over_v0_sweep(sweep, main)
        if sweep_analyses is None:
            sweep_analyses = [analyse(sweep, p, **kw, alpha_epochs=False)
                              for p in range(sweep.census.shape[0])]
        figs["fig13_spanning_vs_tau"] = fig13_spanning_vs_tau(sweep, sweep_analyses, _fiducial_tau(main, sweep))
    if sensitivity is not None:
        pairing = sensitivity_pairing or default_pairing(sensitivity, sweep)
        if pairing is not None:
            base, bp, sp = pairing
            if sensitivity_analyses is None:
                sensitivity_analyses = (analyse(base, bp, **kw, alpha_epochs=False),
                                        analyse(sensitivity, sp, **kw, alpha_epochs=False))
            figs["fig12_p230_sensitivity"] = fig12_p230_sensitivity(
                sensitivity, base, bp, sp, *sensitivity_analyses, divisor=divisor)
    paths = []
    for name in FIGURES:
        if name in figs:
            paths += _save(figs[name], name, out, small, dpi, small_dpi, small_max_bytes)
    return paths


def tau_of(ens: Ensemble, point: int, element: str) -> float | None:
    """The timescale τ (Myr) of ``element`` at tensor point ``point`` of an ensemble: the swept
    value when the file sweeps it, else its configured value."""
    tens = ens.config.get("tensor", {})
    sweep = ens.config.get("sweep", {})
    taus = sweep_taus_myr(ens)
    if taus is not None and element in sweep.get("elements", []):
        return taus[point]
    tau = tens.get("timescales", {}).get(element, [None])[0]
    return None if tau is None else float(tau) * UNITS[tens.get("unit", "yr")]


def _fiducial_tau(main: Ensemble, sweep: Ensemble) -> float | None:
    """The main ensemble's timescale (Myr) of the sweep's first element."""
    tens = main.config.get("tensor", {})
    element = (sweep.config.get("sweep", {}).get("elements") or [None])[0]
    tau = tens.get("timescales", {}).get(element, [None])[0]
    return None if tau is None else float(tau) * UNITS[tens.get("unit", "yr")]


def default_pairing(sens: Ensemble, sweep: Ensemble | None) -> tuple[Ensemble, int, int] | None:
    """``(baseline ensemble, baseline point, sensitivity point)`` of a sensitivity file: a
    2-point file (a sweep of P_230) pairs its own points 0 (fiducial) and 1; a 1-point file
    pairs with the sweep's point at the fiducial colonization timescale (same settings)."""
    if sens.census.shape[0] >= 2:
        return sens, 0, 1
    if sweep is None:
        return None
    taus = sweep_taus_myr(sweep)
    if taus is None:
        return None
    tens = sens.config.get("tensor", {})
    unit = UNITS[tens.get("unit", "yr")]
    element = sweep.config["sweep"]["elements"][0]
    fid = tens.get("timescales", {}).get(element, [None])[0]
    if fid is None:
        return None
    for p, t in enumerate(taus):
        if math.isclose(t, fid * unit, rel_tol=1e-9):
            if sweep.census.shape[1:] == sens.census.shape[1:]:
                return sweep, p, 0
    return None

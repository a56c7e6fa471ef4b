"""The analysis behind the figures and the claims of Vukotić & Ćirković (2012) (docs/model.md §6, §8).

:data:`PAPER` holds the numbers the paper states. The ensemble readers here take what the
figures and the reproduction table need from an :class:`~ghz_jax.ensemble.Ensemble` and its
recorded configuration beyond its geometry and time axis (``_readers``): the swept timescales
and the pairing of a sensitivity run with its fiducial baseline; :func:`merge_sweeps` joins the
batches of one sweep.

:func:`analyse` does the cluster work of one tensor point once and returns an
:class:`Analysis`: the cluster catalogue and the polygons at the analysis epoch (every
per-cluster number drawn or tabulated is a catalogue row), mass-function fits, and ``α`` at every
snapshot epoch (through :func:`~ghz_jax.analysis.alpha_over_epochs`). The statistics
(:func:`trend`, :func:`alpha_last_gyr`, :func:`spanning_by_point`, :func:`log_bin_stat`,
:func:`lengthscale_mode_kpc`) reduce an analysis to the numbers drawn and tabulated.

Polygons, filling factors, lengthscales and spans are those of
:func:`~ghz_jax.analysis.analyse_clusters`: the spanning test uses its default slack of 2 cells;
the literal docs/model.md §6 rule (:data:`LITERAL_SPAN_TOL_KPC`) is reported beside it.
Plain numpy: nothing here draws.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from ..ensemble import Ensemble
from ..model import UNITS, Geometry, PolarGeometry
from ._catalogue import point_catalogue
from ._polar_clusters import polar_masses, snapshot_clusters, snapshot_connectivity
from ._readers import geometry_of, step_myr_of, step_of
from ._clusters import (
    _GAMMA_BOUNDS,
    Cluster,
    PowerLawFit,
    alpha_over_epochs,
    choose_s_min_ks,
    fit_alpha_lsq,
    fit_alpha_mle,
)

__all__ = [
    "LITERAL_SPAN_TOL_KPC",
    "MLE_ALPHA_MAX",
    "PAPER",
    "Analysis",
    "alpha_last_gyr",
    "analyse",
    "configured_tau_myr",
    "default_pairing",
    "fiducial_tau_myr",
    "lengthscale_edges_kpc",
    "lengthscale_mode_kpc",
    "log_bin_stat",
    "merge_sweeps",
    "spanning_by_point",
    "sweep_taus_myr",
    "tau_of",
    "trend",
]

#: What the paper states (its section 2; docs/model.md §1, §8): the setting of its ensemble
#: (``cells_per_kpc``, ``runs``, ``t_now`` in steps), the analysis epoch (step), the mass
#: index ``alpha`` ± ``alpha_err`` there, the filling factor of large clusters, the peak of the
#: lengthscale distribution (kpc), the step at which TCs appear, the GHZ volume ``V0_R100``
#: (cells) at R = 100 cells/kpc, and the raise of P_230 of its sensitivity run (dex).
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
    "V0_R100": 2_010_660,
    "p230_raise_dex": 0.5,
}
#: The literal spanning rule of docs/model.md §6 (no slack), reported beside the default.
LITERAL_SPAN_TOL_KPC = 1e-9
#: The largest α the discrete MLE returns (its search bound on γ, less 1): an estimate there
#: means the masses are not power-law-like in the fit range.
MLE_ALPHA_MAX = _GAMMA_BOUNDS[1] - 1.0


# ----------------------------------------------------------------------------- ensemble readers
def sweep_taus_myr(ens: Ensemble) -> list[float] | None:
    """The swept timescale of each tensor point in Myr, or None when the file has no sweep."""
    sweep = ens.config.get("sweep", {})
    taus = sweep.get("tau") or []
    if not sweep.get("elements") or len(taus) != ens.census.shape[0]:
        return None
    unit = ens.config.get("tensor", {}).get("unit", "yr")
    return [float(t) * UNITS[unit] for t in taus]


def configured_tau_myr(ens: Ensemble, element: str | None) -> float | None:
    """The configured timescale τ (Myr) of ``element`` in ``[tensor.timescales]``, or None."""
    tens = ens.config.get("tensor", {})
    tau = tens.get("timescales", {}).get(element, [None])[0]
    return None if tau is None else float(tau) * UNITS[tens.get("unit", "yr")]


def tau_of(ens: Ensemble, point: int, element: str) -> float | None:
    """The timescale τ (Myr) of ``element`` at tensor point ``point`` of an ensemble.

    Args:
        ens: the ensemble.
        point: the tensor point.
        element: a tensor element, e.g. ``"P_230"``.

    Returns:
        The swept value when the file sweeps ``element``, else its configured value (Myr);
        None when neither is recorded.
    """
    taus = sweep_taus_myr(ens)
    if taus is not None and element in ens.config.get("sweep", {}).get("elements", []):
        return taus[point]
    return configured_tau_myr(ens, element)


def fiducial_tau_myr(main: Ensemble, sweep: Ensemble) -> float | None:
    """The main ensemble's timescale (Myr) of the sweep's first element."""
    element = (sweep.config.get("sweep", {}).get("elements") or [None])[0]
    return configured_tau_myr(main, element)


def default_pairing(sens: Ensemble, sweep: Ensemble | None) -> tuple[Ensemble, int, int] | None:
    """``(baseline ensemble, baseline point, sensitivity point)`` of a sensitivity file.

    The P_230 sensitivity run of docs/model.md §8.7 against its fiducial baseline.

    A 2-point file (a sweep of P_230) pairs its own points 0 (fiducial) and 1; a 1-point file
    pairs with the sweep's point at the fiducial colonization timescale (same settings). None
    when neither applies."""
    if sens.census.shape[0] >= 2:
        return sens, 0, 1
    taus = None if sweep is None else sweep_taus_myr(sweep)
    if taus is None:
        return None
    fid = configured_tau_myr(sens, sweep.config["sweep"]["elements"][0])
    if fid is None:
        return None
    for p, t in enumerate(taus):
        if math.isclose(t, fid, rel_tol=1e-9) and sweep.census.shape[1:] == sens.census.shape[1:]:
            return sweep, p, 0
    return None


def _sweep_settings(e: Ensemble) -> dict:
    """An ensemble's configuration less what may differ between the batches of one sweep."""
    cfg = {k: v for k, v in e.config.items() if k != "output"}
    cfg["sweep"] = {k: v for k, v in cfg.get("sweep", {}).items() if k != "tau"}
    cfg["run"] = {k: v for k, v in cfg.get("run", {}).items() if k != "memory_limit_gb"}
    return cfg


def merge_sweeps(sweeps: Sequence[Ensemble]) -> Ensemble:
    """Several sweep results files as one, tensor points ordered by the swept τ.

    The files must share the elements and every setting (grid, time, runs, seeds, snapshot
    epochs, every other timescale): a sweep run in batches (e.g. the slow short-τ points apart)
    is analysed as one. One file is returned as it is; a ``ValueError`` names a file that
    differs from the first in more than ``sweep.tau``."""
    sweeps = list(sweeps)
    if len(sweeps) == 1:
        return sweeps[0]
    if not sweeps:
        raise ValueError("merge_sweeps: need at least one ensemble")
    first = sweeps[0]
    for a, e in enumerate(sweeps[1:], 1):
        if sweep_taus_myr(e) is None or _sweep_settings(e) != _sweep_settings(first) \
                or e.census.shape[1:] != first.census.shape[1:] or sorted(e.snapshots) != sorted(first.snapshots):
            raise ValueError(f"merge_sweeps: sweep file {a} differs from the first in more than sweep.tau")
    taus = [t for e in sweeps for t in e.config["sweep"]["tau"]]
    order = np.argsort(taus, kind="stable")
    census = np.concatenate([e.census for e in sweeps])[order]
    outer = None if first.census_outer is None else np.concatenate([e.census_outer for e in sweeps])[order]
    snaps = {ep: {k: np.concatenate([e.snapshots[ep][k] for e in sweeps])[order] for k in first.snapshots[ep]}
             for ep in first.snapshots}
    config = {**first.config, "sweep": {**first.config["sweep"], "tau": [taus[i] for i in order]}}
    walls = [e.metadata.get("stage_wall_s", e.metadata.get("wall_s")) for e in sweeps]
    metadata = {**first.metadata, "merged_from": len(sweeps),
                "stage_wall_s": sum(w for w in walls if w is not None), "points": len(taus)}
    return Ensemble(census, snaps, first.V0, config, metadata, outer)


# ----------------------------------------------------------------------------- analysis
@dataclass
class Analysis:
    """The cluster analysis of one tensor point of an ensemble (docs/model.md §6).

    Built by :func:`~ghz_jax.analysis.analyse`.

    Attributes:
        point: the tensor point analysed.
        geometry: the ensemble's lattice geometry.
        runs: the number of runs.
        epoch: the analysis epoch (step, Myr): the stored snapshot nearest the one asked for;
            None without snapshots.
        connectivity: 8 (Moore) or 4 (von Neumann) clusters on the plane, 26 (Moore) or 6 (von
            Neumann) on a slab.
        large_mass: the mass (cells) from which a cluster counts as large.
        clusters: per run, the :class:`~ghz_jax.analysis.Cluster` list at ``epoch`` (their
            polygons are what the maps draw).
        catalogue: the cluster catalogue of this point at ``epoch``
            (:func:`~ghz_jax.analysis.point_catalogue`), one row per cluster of ``clusters``;
            :meth:`column` reads it, so every per-cluster number of the figures and the
            reproduction table comes from these rows. None without snapshots.
        s_min: the KS-chosen lower end of the MLE fit (cells), pooled over runs (None: too few
            clusters).
        fits: pooled fits at ``epoch``: ``"lsq"`` from S = 1, ``"lsq_smin"`` and ``"mle"``
            from ``s_min``, ``"mle_s1"`` from S = 1 (None where a fit fails).
        run_fits: the same, a list over runs for each kind.
        alpha_epochs: every snapshot epoch (steps).
        alpha_t: ``{method: (runs, epochs) float64 α}``, methods ``"mle"`` (from ``s_min``)
            and ``"lsq"`` (from S = 1); nan where a fit fails.
        alpha_t_err: the errors of ``alpha_t``, of the same shapes.
        alpha_t_pooled: ``{method: (epochs,) α}`` and ``{method + "_err": (epochs,) error}``
            of the runs pooled.
    """

    point: int
    geometry: Geometry
    runs: int
    epoch: int | None
    connectivity: int
    large_mass: int
    clusters: list[list[Cluster]] = field(default_factory=list)
    catalogue: xr.Dataset | None = None
    s_min: int | None = None
    fits: dict[str, PowerLawFit | None] = field(default_factory=dict)
    run_fits: dict[str, list[PowerLawFit | None]] = field(default_factory=dict)
    alpha_epochs: list[int] = field(default_factory=list)
    alpha_t: dict[str, np.ndarray] = field(default_factory=dict)
    alpha_t_err: dict[str, np.ndarray] = field(default_factory=dict)
    alpha_t_pooled: dict[str, np.ndarray] = field(default_factory=dict)

    def column(self, name: str, run: int | None = None) -> np.ndarray:
        """A column of the :attr:`catalogue`, pooled over runs or of one run (index, not id).

        ``name`` is ``mass`` (int64), ``filling``, ``lengthscale_kpc``, ``radial_span_kpc``,
        ``hull_area_kpc2``, ``x_kpc``, ``y_kpc`` (float64) or ``spanning`` (bool); empty
        without snapshots."""
        dtype = bool if name == "spanning" else (np.int64 if name == "mass" else float)
        if self.catalogue is None:
            return np.zeros(0, dtype)
        vals = self.catalogue[name].values
        if run is not None:
            vals = vals[self.catalogue["run"].values == self.catalogue.attrs["first_run"] + run]
        return vals.astype(dtype)

    def spanning_literal(self, run: int | None = None) -> np.ndarray:
        """The literal docs/model.md §6 spanning flags (no slack): radial span ≥ R_out − R_inn."""
        width = self.geometry.r_outer_kpc - self.geometry.r_inner_kpc
        return self.column("radial_span_kpc", run) >= width - LITERAL_SPAN_TOL_KPC

    def largest_per_run(self, n: int) -> list[Cluster]:
        """The ``n`` most massive clusters of every run at ``epoch``, run after run."""
        return [c for cl in self.clusters for c in sorted(cl, key=lambda c: -c.mass)[:n]]

    @property
    def has_clusters(self) -> bool:
        """Whether any run has a cluster at ``epoch``."""
        return any(self.clusters)


def _nearest_epoch(ens: Ensemble, epoch: int) -> int | None:
    """The stored snapshot epoch nearest ``epoch`` (the later of two), None without snapshots."""
    if not ens.snapshots:
        return None
    return min(ens.snapshots, key=lambda e: (abs(e - epoch), -e))


def analyse(ens: Ensemble, point: int = 0, epoch: int = PAPER["epoch"], connectivity: int | None = None,
            large_mass: int = 100, n_boot: int = 200, alpha_epochs: bool = True,
            seed: int = 0) -> Analysis:
    """Cluster analysis of one tensor point (docs/model.md §6).

    Polygons and mass-function fits at the snapshot nearest ``epoch``, and ``α`` at every
    snapshot epoch. On a 3-D slab (``grid.layers`` ≥ 1) the clusters are 3-D (26-connected by
    default) and their polygons polyhedra (:class:`~ghz_jax.analysis.Cluster`). Fits (pooled over runs, and per run): least squares on the cumulative from
    S = 1 (``"lsq"``) and from the KS ``s_min`` (``"lsq_smin"``); the discrete MLE from the KS
    ``s_min`` (``"mle"``, bootstrap error) and from S = 1 (``"mle_s1"``). The KS ``s_min`` of the
    analysis epoch is kept fixed over the epochs of ``α(t)``.

    Args:
        ens: the ensemble.
        point: the tensor point analysed.
        epoch: the analysis epoch asked for (step, Myr); the nearest stored snapshot is used.
        connectivity: 8 (Moore) or 4 (von Neumann) clusters on the plane, 26 or 6 on a slab;
            ``None`` (default): the model's neighbourhood, 8 or 26.
        large_mass: the mass (cells) from which a cluster counts as large (filling factors).
        n_boot: bootstrap resamples of the MLE error at ``epoch`` (at most 100 over the epochs).
        alpha_epochs: whether to fit ``α`` at every snapshot epoch as well.
        seed: seed of the bootstrap.

    Returns:
        The :class:`Analysis`; without snapshots, one with ``epoch = None`` and nothing else.
    """
    geo = geometry_of(ens)
    runs = ens.census.shape[1]
    connectivity = snapshot_connectivity(connectivity, geo)
    an = Analysis(point, geo, runs, _nearest_epoch(ens, epoch), connectivity, large_mass)
    if an.epoch is None:
        return an
    lattice = ens.snapshots[an.epoch]["lattice"][point]
    step, dt = step_of(ens, an.epoch), step_myr_of(ens)
    an.clusters = [snapshot_clusters(lattice[r], geo, step, dt, connectivity) for r in range(runs)]
    an.catalogue = point_catalogue(ens, point, an.epoch, an.clusters, connectivity)
    pooled = an.column("mass")
    an.s_min = _s_min_ks(pooled)
    an.fits, an.run_fits = _fits(pooled, [an.column("mass", r) for r in range(runs)], an.s_min,
                                 n_boot, seed)
    if alpha_epochs:
        _alpha_over_epochs(ens, an, n_boot=min(n_boot, 100), seed=seed)
    return an


def _safe_fit(fn: Callable, *args, **kw):
    """``fn(*args, **kw)``, or None where it raises a ValueError (too few clusters to fit)."""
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
    """The KS choice of ``s_min`` among :func:`_ks_candidates`, None when there is none."""
    cand = _ks_candidates(masses)
    if cand.size == 0:
        return None
    return _safe_fit(choose_s_min_ks, masses, cand)


def _fits(pooled: np.ndarray, per_run: list[np.ndarray], s_min: int | None, n_boot: int, seed: int):
    """The four fits of :func:`analyse` (None where one fails).

    Args:
        pooled: the masses of every run (cells), shape ``(clusters,)``.
        per_run: the masses of each run.
        s_min: the KS ``s_min`` (cells); None: 1.
        n_boot: bootstrap resamples of the MLE error.
        seed: seed of the bootstrap.

    Returns:
        ``({kind: fit of pooled}, {kind: [fit of each run]})``, kinds ``"lsq"``, ``"lsq_smin"``,
        ``"mle"``, ``"mle_s1"``.
    """
    s = 1 if s_min is None else s_min
    kinds = {
        "lsq": lambda m: _safe_fit(fit_alpha_lsq, m, 1),
        "lsq_smin": lambda m: _safe_fit(fit_alpha_lsq, m, s),
        "mle": lambda m: _safe_fit(fit_alpha_mle, m, s, n_boot=n_boot, seed=seed),
        "mle_s1": lambda m: _safe_fit(fit_alpha_mle, m, 1, n_boot=n_boot, seed=seed),
    }
    return ({k: f(pooled) for k, f in kinds.items()},
            {k: [f(m) for m in per_run] for k, f in kinds.items()})


def _alpha_over_epochs(ens: Ensemble, an: Analysis, n_boot: int, seed: int) -> None:
    """Fill ``an.alpha_*``: ``α`` of every run and of the runs pooled at every snapshot epoch.

    The fits are :func:`~ghz_jax.analysis.alpha_over_epochs`: the MLE from ``an.s_min`` and
    least squares from S = 1; a fit with too few clusters is nan.

    Args:
        ens: the ensemble of the analysis.
        an: the analysis, its ``s_min`` chosen.
        n_boot: bootstrap resamples of each MLE error.
        seed: seed of the bootstrap.
    """
    an.alpha_epochs = sorted(ens.snapshots)
    lattices = {ep: ens.snapshots[ep]["lattice"][an.point] for ep in an.alpha_epochs}  # (runs, [N_z,] ny, nx)

    masses_fn = None
    if isinstance(an.geometry, PolarGeometry):  # neighbours turn with the epoch (§19.3)
        def masses_fn(epoch, lattices):
            return polar_masses(lattices, an.geometry, step_of(ens, epoch), step_myr_of(ens))

    def series(snapshots: dict, method: str, s_min: int) -> tuple[np.ndarray, np.ndarray]:
        """``(α, α error)`` at every epoch, each ``(epochs,)``, of ``{epoch: lattice or stack}``."""
        fits = [f for _, f in alpha_over_epochs(
            snapshots, an.geometry.active, connectivity=an.connectivity, method=method, s_min=s_min,
            n_boot=n_boot, seed=seed, on_error="none", masses_fn=masses_fn)]
        return (np.array([np.nan if f is None else f.alpha for f in fits], float),
                np.array([np.nan if f is None else f.alpha_err for f in fits], float))

    for method, s_min in (("mle", 1 if an.s_min is None else an.s_min), ("lsq", 1)):
        per_run = [series({ep: lat[r] for ep, lat in lattices.items()}, method, s_min) for r in range(an.runs)]
        an.alpha_t[method] = np.array([a for a, _ in per_run]).reshape(an.runs, -1)
        an.alpha_t_err[method] = np.array([e for _, e in per_run]).reshape(an.runs, -1)
        an.alpha_t_pooled[method], an.alpha_t_pooled[method + "_err"] = series(lattices, method, s_min)


# ----------------------------------------------------------------------------- statistics
def trend(x, y, yerr=None) -> tuple[float, float]:
    """Weighted straight-line fit ``y = a + b x``.

    Args:
        x: abscissae, shape ``(n,)``.
        y: ordinates, shape ``(n,)``; non-finite values are left out.
        yerr: standard errors of ``y``, shape ``(n,)``, or None (unweighted); points whose
            error is not finite and positive are left out. The slope error is scaled by the
            reduced χ² when that exceeds 1.

    Returns:
        ``(b, b_err)``, in units of y per unit of x; nan when fewer than 3 points are left.
    """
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


def alpha_last_gyr(an: Analysis, t_now: int, method: str = "mle") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``α`` over the last Gyr: the run mean and its standard error at each snapshot epoch.

    Args:
        an: an analysis with ``α`` at every epoch (``analyse(..., alpha_epochs=True)``).
        t_now: the last step (Myr); the epochs ``≥ t_now − 1000`` are kept.
        method: ``"mle"`` or ``"lsq"``.

    Returns:
        ``(epochs, mean, err)``, each of shape ``(kept epochs,)``: the epochs (steps), the run
        mean of ``α`` and its standard error (run-to-run scatter / √runs, or the fit error when
        there is one run); nan where no run has a fit. Empty without epochs.
    """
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


def spanning_by_point(sweep: Ensemble, analyses: Sequence[Analysis]) -> dict[str, np.ndarray]:
    """Spanning clusters and today's V/V0 of each tensor point of a sweep.

    Returns ``spanning_fraction`` (runs with a spanning cluster, default slack),
    ``spanning_fraction_literal`` (the literal rule), ``max_span_over_width`` (the largest radial
    span / GHZ width, run mean; nan for a point without snapshots) and ``v_over_v0_now`` (mean
    over runs), each of shape ``(points,)``."""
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


def log_bin_stat(x, y, stat=np.median, per_decade: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A statistic of ``y`` in logarithmic bins of ``x`` (from 1, ``per_decade`` bins a decade).

    Args:
        x: positive abscissae, shape ``(n,)`` (e.g. cluster masses, cells).
        y: values, shape ``(n,)``.
        stat: the statistic of the ``y`` of a bin.
        per_decade: bins per decade of ``x``.

    Returns:
        ``(centres, values)``, each of shape ``(bins,)``: the geometric bin centres and the
        statistic, for the bins holding at least 3 points.
    """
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


def lengthscale_edges_kpc(geo: Geometry) -> np.ndarray:
    """Bin edges (kpc) of the lengthscale histogram: 0.1 dex from one cell to the box size."""
    lo = geo.cell_kpc
    return lo * 10 ** np.arange(0, np.log10(2 * geo.r_outer_kpc / lo) + 0.1, 0.1)


def lengthscale_mode_kpc(lengths: np.ndarray, geo: Geometry) -> float:
    """The mode (kpc) of lengthscales ``(n,)`` (kpc) on the grid of ``geo``.

    The geometric centre of the fullest bin of :func:`~ghz_jax.analysis.lengthscale_edges_kpc`."""
    edges = lengthscale_edges_kpc(geo)
    counts, _ = np.histogram(lengths, edges)
    k = int(np.argmax(counts))
    return float(np.sqrt(edges[k] * edges[k + 1]))

"""The figures 3–11 of Vukotić & Ćirković (2012), and two more, redrawn from results files.

The analysis they draw is docs/model.md §6; the claims they test are §8.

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
fig12      the P_230 × 10^0.5 sensitivity run vs its baseline (docs/model.md §8.7)
fig13      spanning clusters and V/V0 against the colonization timescale (docs/model.md §8)
=========  ==========================================================================

The figures only draw: the cluster work is :func:`ghz_jax.analysis.analyse`, whose
:class:`~ghz_jax.analysis.Analysis` the figure functions take, and the statistics they show
come from :mod:`ghz_jax.analysis` too. Every per-cluster value drawn (masses, filling factors,
lengthscales, spans) is a row of the analysis's cluster catalogue, which :func:`write_figures`
saves beside the figures (:data:`CATALOGUE_FILE`). :func:`write_figures` (exported as
:func:`~ghz_jax.plots.write_paper_figures`) draws them all for a main results
file and, when given, a sweep and a sensitivity results file, as PNG and PDF (and small PNGs
for a repository). The command line is
``ghz-jax figures RESULTS --out DIR [--sweep SWEEP] [--sensitivity SENS]``.

On a 3-D slab (``grid.layers`` ≥ 1) the maps (figures 4 and 5) show one layer, by default the
middle one, or the projection along ``z`` (``layer=``, :func:`~ghz_jax.plots.snapshot_map`),
named in their titles; clusters are 3-D, their polyhedra drawn as the footprint on the plane.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon
from matplotlib.ticker import NullFormatter

from ..analysis import (
    MLE_ALPHA_MAX,
    PAPER,
    Analysis,
    alpha_last_gyr,
    analyse,
    default_pairing,
    disk_age_of,
    disk_offset_gyr,
    fiducial_tau_myr,
    geometry_of,
    hull_footprint,
    label_clusters,
    label_polar_clusters,
    last_gyr_mask,
    lengthscale_edges_kpc,
    lengthscale_mode_kpc,
    log_bin_stat,
    mass_function,
    spanning_by_point,
    step_myr_of,
    step_of,
    sweep_taus_myr,
    tau_of,
    trend,
    write_catalogue,
)
from ..ensemble import Ensemble
from ..model import DT_MYR, Geometry, PolarGeometry
from ._census import BAND_LABEL, STATE_LABELS, draw_state_bands, ordered_colors
from ._maps import PROJECTION, snapshot_map

__all__ = [
    "CATALOGUE_FILE",
    "FIGURES",
    "NO_CLUSTERS",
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
    "setting_text",
    "write_figures",
]

#: Figure names, in order, as written by :func:`~ghz_jax.plots.write_paper_figures`.
FIGURES = (
    "fig03_census", "fig04_map", "fig05_polygon", "fig06_filling", "fig07_mass_function",
    "fig08_lengthscale", "fig09_alpha_late_epochs", "fig10_alpha_last_gyr",
    "fig11_v_over_v0_sweep", "fig12_p230_sensitivity", "fig13_spanning_vs_tau",
)
#: The file :func:`write_figures` saves the main analysis's cluster catalogue to, in its folder.
CATALOGUE_FILE = "clusters.nc"
NO_CLUSTERS = "no clusters of σ = 3"
# σ = 0..3 and inert: the hues of STATE_COLORS, σ = 0-2 lightened so that the TCs stand out.
_MAP_COLORS = ("#e6e6e6", "#cce8c0", "#bcd4f0", "#d62728", "white")
_RAISED = f"P_230 × 10^{PAPER['p230_raise_dex']:g}"  # the sensitivity run of figure 12


# ----------------------------------------------------------------------------- helpers
def setting_text(ens: Ensemble, extra: str = "") -> str:
    """``R = … cells/kpc (… pc cells), N runs, t_now = …`` and how it compares with the paper."""
    geo = geometry_of(ens)
    points, runs = ens.census.shape[:2]
    cell_pc = 1000.0 / geo.cells_per_kpc
    text = (f"R = {geo.cells_per_kpc:g} cells/kpc ({cell_pc:.3g}-pc cells), {runs} run"
            f"{'s' if runs != 1 else ''}, t_now = {ens.census.shape[2] - 1}, V0 = {ens.V0:,} cells")
    if geo.layers:
        text += f", 3-D slab of {geo.layers} layer{'s' if geo.layers != 1 else ''}"
    if points > 1:
        text += f", {points} tensor points"
    if extra:
        text += f"; {extra}"
    if (geo.cells_per_kpc, runs) != (PAPER["cells_per_kpc"], PAPER["runs"]):
        text += f"\n[reduced run; paper: R = {PAPER['cells_per_kpc']:g} cells/kpc, {PAPER['runs']} runs]"
    return text


def _figure(title: str, ens: Ensemble, ncols: int = 1, size=(7.5, 4.6), extra: str = ""):
    """A figure of one row of panels, titled with the ensemble's setting.

    Args:
        title: the first line of the title.
        ens: the ensemble shown (its setting, :func:`setting_text`, is the second line).
        ncols: the number of panels.
        size: the figure size, inches.
        extra: appended to the setting line.

    Returns:
        ``(figure, axes)``, the axes an array of shape ``(ncols,)``.
    """
    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    fig.suptitle(f"{title}\n{setting_text(ens, extra)}", fontsize="medium")
    return fig, axes


def _empty(ax, text: str = NO_CLUSTERS) -> None:
    """Say in the middle of an empty panel why it is empty."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center",
            fontsize="large", color="0.3")


def _no_clusters(an: Analysis) -> str:
    """What an empty panel of the analysis epoch says."""
    return f"{NO_CLUSTERS} at t = {an.epoch}" if an.epoch is not None else "no snapshots"


def _legend(ax, **kw) -> None:
    """A legend, when there is anything labelled to put in it."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _log_axes(ax) -> None:
    """Logarithmic x and y axes."""
    ax.set_xscale("log")
    ax.set_yscale("log")


def _age_xaxis(ax, ens: Ensemble) -> None:
    """Thin-disk age on the bottom axis, the step t on the top axis (docs/model.md §1)."""
    off = disk_offset_gyr(ens)
    ax.set_xlabel(f"thin-disk age [Gyr]  (t·dt/1000 + {off:g} Gyr)")
    top = ax.secondary_xaxis("top", functions=(lambda a: (a - off) * 1000.0 / DT_MYR,
                                               lambda t: t * DT_MYR / 1000.0 + off))
    top.set_xlabel("step t [Myr since start]", fontsize="small")
    top.tick_params(labelsize="small")


def _largest(an: Analysis, run: int):
    """The most massive cluster of a run at the analysis epoch."""
    return max(an.clusters[run], key=lambda c: c.mass)


# ----------------------------------------------------------------------------- figure 3
def fig03_census(ens: Ensemble, point: int = 0) -> Figure:
    """Figure 3: ``M_σ(t)``, the run mean (line) and ±1σ over runs (band), linear and log."""
    fig, (lin, log) = _figure("Fig. 3: census M_σ(t) of the four states", ens, 2, (11, 4.6))
    age = disk_age_of(ens, ens.t)
    onset_step = PAPER["tc_onset_step"]
    onset = disk_age_of(ens, onset_step)
    for ax in (lin, log):
        draw_state_bands(ax, age, ens.census[point], 0.5 if ax is log else 0.0, lw=1.4, alpha=0.3)
        if ens.t[-1] >= onset_step:
            ax.axvline(onset, color="k", ls=":", lw=1)
            ax.text(onset, 0.98, f" t = {onset_step}\n (paper: TCs appear)", transform=ax.get_xaxis_transform(),
                    va="top", fontsize="x-small")
        ax.set_xlim(age[0], age[-1])
        _age_xaxis(ax, ens)
    lin.set_ylabel("cells in state σ,  M_σ(t)  [cells]")
    lin.set_ylim(0, None)
    log.set_yscale("log")
    log.set_ylim(0.5, ens.V0 * 1.5)
    log.set_ylabel("M_σ(t)  [cells, log scale]")
    lin.legend(title=f"run mean ({BAND_LABEL})", fontsize="x-small", title_fontsize="x-small")
    return fig


# ----------------------------------------------------------------------------- figure 4
def _state_image():
    """The colour map and norm of a lattice map: σ = 0..3 and inert cells (4)."""
    cmap = ListedColormap(_MAP_COLORS)
    norm = BoundaryNorm(np.arange(-0.5, 5.5), cmap.N)
    return cmap, norm


def _draw_ghz(ax, geo: Geometry) -> None:
    """The inner and outer GHZ radii as dashed circles (kpc)."""
    for r in (geo.r_inner_kpc, geo.r_outer_kpc):
        ax.add_patch(Circle((0, 0), r, fill=False, color="k", lw=0.7, ls="--"))


def _kpc_axes(ax, geo: Geometry) -> None:
    """The GHZ circles, equal aspect and kpc labels of a map."""
    _draw_ghz(ax, geo)
    ax.set_aspect("equal")
    ax.set_xlabel("x [kpc]")
    ax.set_ylabel("y [kpc]")


def fig04_map(ens: Ensemble, an: Analysis, run: int = 0, layer: int | str | None = None) -> Figure:
    """Figure 4: the lattice of one run at the analysis epoch (σ = 3 in red).

    With a zoom on the largest cluster (on a slab: the footprint of its polyhedron).

    Args:
        ens: the ensemble of the analysis.
        an: its analysis.
        run: the run shown.
        layer: on a slab, the layer shown: None (the middle one), an index or
            ``"projection"`` (:func:`~ghz_jax.plots.snapshot_map`); None on the plane.

    Returns:
        The figure, axes in kpc; on a slab its title names the layer.

    Raises:
        ValueError: a bad ``layer`` (see :func:`~ghz_jax.plots.snapshot_map`).
    """
    title = "Fig. 4: technological civilizations (σ = 3, red) in the GHZ"
    if an.epoch is None:
        fig, (ax,) = _figure(title, ens)
        _empty(ax, "no snapshots in this results file")
        return fig
    geo = an.geometry
    cells = ens.snapshots[an.epoch]["lattice"][an.point, run]
    lat, what = snapshot_map(cells, geo, layer, step_of(ens, an.epoch), step_myr_of(ens))
    fig, (full, zoom) = _figure(f"{title} at t = {an.epoch} (run {run}{'; ' + what if what else ''})",
                                ens, 2, (11, 5.6))
    cmap, norm = _state_image()
    for ax in (full, zoom):
        ax.imshow(lat, origin="lower", extent=geo.extent_kpc(), cmap=cmap, norm=norm, interpolation="nearest")
        _kpc_axes(ax, geo)
    full.set_title(f"whole GHZ ({geo.r_inner_kpc:g}–{geo.r_outer_kpc:g} kpc, dashed)", fontsize="small")
    # Of the map (a slab's columns), or of the cells where the map is a picture of them.
    n_tc = int(np.count_nonzero((cells if isinstance(geo, PolarGeometry) else lat) == 3))
    handles = [Polygon([[0, 0]], color=c, label=l) for c, l in zip(_MAP_COLORS[:4], STATE_LABELS)]
    shown = "columns with a TC" if layer == PROJECTION else "TC cells"
    full.legend(handles=handles, fontsize="x-small", loc="center", title=f"{n_tc:,} {shown}",
                title_fontsize="x-small")
    if not an.clusters[run]:
        _empty(zoom, f"{NO_CLUSTERS} at t = {an.epoch}")
        zoom.set_title("zoom", fontsize="small")
        return fig
    big = _largest(an, run)
    footprint = hull_footprint(big.hull)
    lo, hi = footprint.min(0), footprint.max(0)
    centre = (lo + hi) / 2
    half = min(max(0.4, 0.6 * float((hi - lo).max())), geo.r_outer_kpc)
    zoom.set_xlim(centre[0] - half, centre[0] + half)
    zoom.set_ylim(centre[1] - half, centre[1] + half)
    zoom.add_patch(Polygon(footprint, closed=True, fill=False, color="k", lw=0.8))
    zoom.set_title(f"zoom on the largest cluster (S = {big.mass:,} cells, hull in black)",
                   fontsize="small")
    corners = centre + half * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
    full.add_patch(Polygon(corners, closed=True, fill=False, color="k", lw=0.8))
    return fig


# ----------------------------------------------------------------------------- figure 5
def _pick_cluster(an: Analysis, run: int, which: str):
    """The cluster figure 5 shows.

    Args:
        an: the analysis.
        run: the run.
        which: ``"largest"``, or ``"median-large"``: the median by mass of the run's clusters of
            ≥ ``an.large_mass`` cells (the largest when there is none).

    Returns:
        The :class:`~ghz_jax.analysis.Cluster`.
    """
    if which == "largest":
        return _largest(an, run)
    large = sorted((c for c in an.clusters[run] if c.mass >= an.large_mass), key=lambda c: c.mass)
    return large[len(large) // 2] if large else _largest(an, run)


def _cluster_image(ens: Ensemble, an: Analysis, run: int, label: int,
                   layer: int | str | None = None) -> tuple[np.ndarray, str]:
    """The lattice of a run at the analysis epoch, the other TC cells told from the cluster's.

    Args:
        ens: the ensemble of the analysis.
        an: its analysis.
        run: the run.
        label: the cluster's label (:func:`~ghz_jax.analysis.label_clusters`).
        layer: on a slab, the layer shown (:func:`~ghz_jax.plots.snapshot_map`); None on the
            plane.

    Returns:
        ``(image, what)``: the states σ as floats, shape ``(ny, nx)``, the TC cells outside the
        cluster set to 5 (in a projection a column holding any of the cluster's cells is the
        cluster's); the words naming the layer (``""`` on the plane).
    """
    geo = an.geometry
    lat = ens.snapshots[an.epoch]["lattice"][an.point, run]
    at = (step_of(ens, an.epoch), step_myr_of(ens))
    if isinstance(geo, PolarGeometry):
        labels, _ = label_polar_clusters(lat == 3, geo, *at)
    else:
        labels, _ = label_clusters((lat == 3) & geo.active, an.connectivity)
    shown, what = snapshot_map(lat, geo, layer, *at)
    img = shown.astype(float).copy()
    img[snapshot_map((lat == 3) & (labels != label), geo, layer, *at)[0]] = 5  # other TC cells
    img[snapshot_map(labels == label, geo, layer, *at)[0]] = 3
    return img, what


def _draw_hull(ax, hull: np.ndarray) -> None:
    """A cluster's polygon, its vertices and its lengthscale (the hull diameter); a slab's
    polyhedron ``(k, 3)`` as its footprint on the plane, its vertices and diameter projected."""
    footprint = hull_footprint(hull)
    if len(footprint) >= 3:
        what = "polygon (convex hull)" if hull.shape[1] == 2 else "footprint of the convex hull"
        ax.add_patch(Polygon(footprint, closed=True, fill=False, color="k", lw=1.2, label=what))
    ax.plot(hull[:, 0], hull[:, 1], "k.", ms=4)
    if len(hull) > 1:
        d = np.hypot.reduce(hull[:, None, :] - hull[None, :, :], axis=-1)
        i, j = np.unravel_index(np.argmax(d), d.shape)
        ax.plot(hull[[i, j], 0], hull[[i, j], 1], "k--", lw=1, label="lengthscale (hull diameter)")


def fig05_polygon(ens: Ensemble, an: Analysis, run: int = 0, which: str = "largest",
                  layer: int | str | None = None) -> Figure:
    """Figure 5: one cluster and its polygon (the convex hull of its cell centres).

    Args:
        ens: the ensemble of the analysis.
        an: its analysis.
        run: the run shown.
        which: ``"largest"``, or ``"median-large"``: the median of the clusters of
            ≥ ``an.large_mass`` cells.
        layer: on a slab, the layer of the map under the cluster: None (the middle one), an
            index or ``"projection"`` (:func:`~ghz_jax.plots.snapshot_map`); None on the plane.

    Returns:
        The figure: the cluster's cells and polygon (on a slab the footprint of its
        polyhedron), with S, filling factor, lengthscale (kpc) and radial span (kpc), and on a
        slab the heights of its layers and, in the title, the layer shown.

    Raises:
        ValueError: a bad ``layer`` (see :func:`~ghz_jax.plots.snapshot_map`).
    """
    title = "Fig. 5: the polygonal representation of a σ = 3 cluster"
    if an.epoch is None or not an.clusters[run]:
        fig, (ax,) = _figure(title, ens, 1, (7.2, 6.6))
        _empty(ax, _no_clusters(an))
        return fig
    c, geo = _pick_cluster(an, run, which), an.geometry
    image, what = _cluster_image(ens, an, run, c.label, layer)
    fig, (ax,) = _figure(f"{title}\n{what}" if what else title, ens, 1, (7.2, 6.6))
    cmap = ListedColormap(list(_MAP_COLORS) + ["#f5a3a3"])
    norm = BoundaryNorm(np.arange(-0.5, 6.5), cmap.N)
    ax.imshow(image, origin="lower", extent=geo.extent_kpc(), cmap=cmap, norm=norm, interpolation="nearest")
    _draw_hull(ax, c.hull)
    lo, hi = c.hull[:, :2].min(0), c.hull[:, :2].max(0)
    pad = max(0.15 * float((hi - lo).max()), 4 * geo.cell_kpc)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    _kpc_axes(ax, geo)
    info = (f"t = {an.epoch}, run {run}: S = {c.mass:,} cells\n"
            f"filling factor = {c.filling:.2f}\nlengthscale = {c.lengthscale_kpc:.3g} kpc\n"
            f"radial span = {c.radial_span_kpc:.3g} kpc"
            f" ({'spanning' if c.spanning else 'not spanning'} the {geo.r_outer_kpc - geo.r_inner_kpc:g}-kpc GHZ)")
    if c.hull.shape[1] == 3:
        info += f"\ncells at z = {c.hull[:, 2].min():+.3g} to {c.hull[:, 2].max():+.3g} kpc"
    ax.text(0.02, 0.98, info, transform=ax.transAxes, va="top", fontsize="small",
            bbox=dict(fc="white", ec="0.6", alpha=0.85))
    ax.legend(loc="lower right", fontsize="x-small",
              handles=ax.get_legend_handles_labels()[0]
              + [Polygon([[0, 0]], color=_MAP_COLORS[3], label="this cluster"),
                 Polygon([[0, 0]], color="#f5a3a3", label="other σ = 3 cells")])
    return fig


# ----------------------------------------------------------------------------- figure 6
def _filling_scatter(ax, an: Analysis) -> None:
    """Filling factor against mass of the clusters of ≥ 3 cells, the median per mass bin and
    the paper's value."""
    multi = an.column("mass") >= 3
    mass, fill = an.column("mass")[multi], an.column("filling")[multi]
    paper = PAPER["filling_large"]
    ax.scatter(mass, fill, s=4, alpha=0.35, color="tab:red", lw=0, label="clusters (all runs)")
    xc, med = log_bin_stat(mass, fill)
    ax.plot(xc, med, "k-o", ms=3, lw=1.2, label="median per mass bin")
    ax.axhline(paper, color="k", ls=":", lw=1, label=f"paper: ≈ {100 * paper:g} % for large clusters")
    ax.axvline(an.large_mass, color="0.5", ls="--", lw=0.8, label=f"large: S ≥ {an.large_mass}")
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("cluster mass S [cells]")
    ax.set_ylabel("filling factor  (S / active cells in polygon)")
    ax.legend(fontsize="x-small", loc="lower left")


def _filling_hist(ax, an: Analysis) -> None:
    """The filling factors of the clusters of ≥ 3 cells and of the large ones (or the 10
    largest of every run, when fewer than 10 are large)."""
    mass, fill = an.column("mass"), an.column("filling")
    multi = mass >= 3
    bins = np.linspace(0, 1, 21)
    ax.hist(fill[multi], bins=bins, color="0.75", label=f"S ≥ 3 ({multi.sum():,} clusters)")
    large = mass >= an.large_mass
    if large.sum() >= 10:
        ax.hist(fill[large], bins=bins, color="tab:red", alpha=0.8,
                label=f"S ≥ {an.large_mass} ({large.sum():,}); median {np.median(fill[large]):.2f}")
    else:
        top = an.largest_per_run(10)
        f_top = np.array([c.filling for c in top])
        lo_m = min(c.mass for c in top)
        ax.hist(f_top, bins=bins, color="tab:red", alpha=0.8,
                label=f"10 largest of each run (S ≥ {lo_m}; {large.sum()} reach S ≥ {an.large_mass}); "
                      f"median {np.median(f_top):.2f}")
    ax.axvline(PAPER["filling_large"], color="k", ls=":", lw=1, label=f"paper: ≈ {PAPER['filling_large']:g}")
    ax.set_yscale("log")
    ax.set_xlabel("filling factor")
    ax.set_ylabel("clusters per bin (all runs)")
    ax.legend(fontsize="x-small", loc="upper left")


def fig06_filling(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 6: filling factors of the σ = 3 clusters at the analysis epoch.

    The filling factor is S / active cells in the polygon; the panels show it against mass,
    and the distribution of the large clusters."""
    fig, (sc, hist) = _figure(f"Fig. 6: filling factors of σ = 3 clusters at t = {an.epoch}", ens, 2, (11, 4.6))
    if not (an.column("mass") >= 3).any():  # one or two cells fill their polygon by construction
        for ax in (sc, hist):
            _empty(ax, "no clusters of σ = 3 with ≥ 3 cells" if an.epoch is not None else "no snapshots")
        return fig
    _filling_scatter(sc, an)
    _filling_hist(hist, an)
    return fig


# ----------------------------------------------------------------------------- figure 7
def fig07_mass_function(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 7: the mass function ``N(>S)`` (as ``N(≥S)``), per run and pooled.

    With the least-squares fit from S = 1 and the discrete MLE from the KS ``s_min``; the
    paper's α for reference."""
    fig, (ax,) = _figure(f"Fig. 7: mass function of σ = 3 clusters at t = {an.epoch}", ens, 1, (7.5, 5.2))
    pooled = an.column("mass")
    if pooled.size == 0:
        _empty(ax, _no_clusters(an))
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
                label=f"least squares (the paper's), S ≥ {lsq.s_min}: α = {lsq.alpha:.3f} ± {lsq.alpha_err:.3f}")
    if mle is not None:
        n0 = np.count_nonzero(pooled >= mle.s_min) / runs
        xs = np.array([mle.s_min, S.max()], float)
        ax.plot(xs, n0 * (xs / mle.s_min) ** -mle.alpha, "r-", lw=1.3,
                label=f"discrete MLE (powerlaw), S ≥ {mle.s_min} (KS): α = {mle.alpha:.3f} ± {mle.alpha_err:.3f}")
    xs = np.array([1.0, S.max()])
    ax.plot(xs, (N[0] / runs) * xs ** -PAPER["alpha"], "k:", lw=1, label=f"slope of the paper's α = {PAPER['alpha']:g}")
    _log_axes(ax)
    ax.set_xlabel("cluster mass S [cells]")
    ax.set_ylabel("N(≥S)  [clusters per run]")
    ax.set_ylim(0.5 / runs, None)
    ax.legend(fontsize="x-small", loc="lower left")
    return fig


# ----------------------------------------------------------------------------- figure 8
def _lengthscale_hist(ax, an: Analysis) -> None:
    """The histogram of the lengthscales of the clusters of ≥ 2 cells, its mode, the GHZ width,
    the paper's peak and one cell marked."""
    L, multi = an.column("lengthscale_kpc"), an.column("mass") >= 2
    geo = an.geometry
    width = geo.r_outer_kpc - geo.r_inner_kpc
    if multi.any():
        ax.hist(L[multi], bins=lengthscale_edges_kpc(geo), color="tab:red", alpha=0.8,
                label=f"S ≥ 2 ({multi.sum():,} clusters, all runs)")
        peak = lengthscale_mode_kpc(L[multi], geo)
        ax.axvline(peak, color="tab:red", ls="-.", lw=0.8, label=f"mode = {peak:.3g} kpc")
    ax.axvline(width, color="k", lw=1.2, label=f"GHZ width R_out − R_inn = {width:g} kpc")
    ax.axvline(PAPER["lengthscale_peak_kpc"], color="k", ls=":", lw=1,
               label=f"paper's peak ≈ {PAPER['lengthscale_peak_kpc']:g} kpc")
    ax.axvline(geo.cell_kpc, color="0.5", ls="--", lw=0.8, label=f"one cell = {geo.cell_kpc:.3g} kpc")
    _log_axes(ax)
    ax.set_xlabel("lengthscale (polygon diameter) [kpc]")
    ax.set_ylabel("clusters per bin (0.1 dex)")
    ax.legend(fontsize="x-small", loc="upper right",
              title=f"+ {int((~multi).sum()):,} single-cell clusters (lengthscale 0, not shown)",
              title_fontsize="x-small")
    top = ax.secondary_xaxis("top", functions=(lambda x: x / geo.cell_kpc, lambda c: c * geo.cell_kpc))
    top.set_xlabel("lengthscale [cells]", fontsize="small")


def _lengthscale_scatter(ax, an: Analysis) -> None:
    """Mass against lengthscale, the spanning clusters circled, the GHZ width marked."""
    L, mass = an.column("lengthscale_kpc"), an.column("mass")
    multi = mass >= 2
    if multi.any():
        spanning = an.column("spanning")
        ax.scatter(L[multi], mass[multi], s=4, alpha=0.35, lw=0, color="tab:red", label="clusters")
        if spanning.any():
            ax.scatter(L[spanning], mass[spanning], s=30, facecolor="none", edgecolor="k",
                       label=f"spanning ({spanning.sum()})")
        ax.legend(fontsize="x-small", loc="upper left")
    ax.axvline(an.geometry.r_outer_kpc - an.geometry.r_inner_kpc, color="k", lw=1.2)
    _log_axes(ax)
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("lengthscale [kpc]")
    ax.set_ylabel("cluster mass S [cells]")


def fig08_lengthscale(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 8: the lengthscales (polygon diameters) of the σ = 3 clusters at the analysis epoch.

    The GHZ width R_out − R_inn is the vertical line."""
    fig, (hist, sc) = _figure(f"Fig. 8: lengthscales of σ = 3 clusters at t = {an.epoch}", ens, 2, (11, 4.6))
    if not an.has_clusters:
        for ax in (hist, sc):
            _empty(ax, _no_clusters(an))
        return fig
    _lengthscale_hist(hist, an)
    _lengthscale_scatter(sc, an)
    return fig


# ----------------------------------------------------------------------------- figures 9–10
def _alpha_axes(ax, ens: Ensemble, an: Analysis) -> None:
    """The axes of an α(t) panel, with the paper's α at its epoch when the history reaches it.

    Args:
        ax: the panel.
        ens: the ensemble (its time axis).
        an: its analysis (no paper point without an analysis epoch).
    """
    ax.set_ylabel("mass index α  (N(>S) ∝ S^−α)")
    _age_xaxis(ax, ens)
    if an.epoch is not None and PAPER["epoch"] <= ens.t[-1]:
        ax.errorbar([disk_age_of(ens, PAPER["epoch"])], [PAPER["alpha"]], [PAPER["alpha_err"]], fmt="k*", ms=9,
                    label=f"paper: α = {PAPER['alpha']:g} ± {PAPER['alpha_err']:g} at t = {PAPER['epoch']}")


def _alpha_panel(ax, ens: Ensemble, an: Analysis, method: str) -> None:
    """α of every run and of the runs pooled at every snapshot epoch, by one fit method.

    Args:
        ax: the panel.
        ens: the ensemble of the analysis.
        an: its analysis, with ``α`` at one or more epochs.
        method: ``"mle"`` or ``"lsq"``.
    """
    age = disk_age_of(ens, np.array(an.alpha_epochs))
    a = an.alpha_t[method]
    if np.all(np.isnan(a)):
        _empty(ax, NO_CLUSTERS + " at any epoch")
    for r in range(a.shape[0]):
        ax.plot(age, a[r], "-o", ms=2.5, lw=0.8, alpha=0.7, label=f"run {r}" if a.shape[0] <= 10 else None)
    ax.plot(age, an.alpha_t_pooled[method], "k-", lw=2, label="all runs pooled")
    if method == "mle":
        ax.axhline(MLE_ALPHA_MAX, color="0.5", ls=":", lw=0.8,
                   label="MLE search bound (not power-law-like there)")
    _alpha_axes(ax, ens, an)
    what = (f"discrete MLE (powerlaw), S ≥ {an.s_min or 1}" if method == "mle"
            else "least squares on N(>S) (the paper's estimator), S ≥ 1")
    ax.set_title(what, fontsize="small")
    if age.size > 1:
        ax.set_xlim(age[0] - 0.02, age[-1] + 0.02)
    if np.all(np.isnan(a)):
        ax.set_ylim(0, 3)
    # Below the panel: a legend of up to 13 entries inside it would cover the runs' points.
    _legend(ax, fontsize="x-small", ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.16))


def fig09_alpha_late_epochs(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 9: α of every run at every snapshot epoch (late epochs), MLE and least squares."""
    fig, (mle_ax, lsq_ax) = _figure("Fig. 9: mass index α(t) of σ = 3 clusters, every run", ens, 2, (11, 6.0))
    if not an.alpha_epochs:
        for ax in (mle_ax, lsq_ax):
            _empty(ax, "no snapshots")
        return fig
    _alpha_panel(mle_ax, ens, an, "mle")
    _alpha_panel(lsq_ax, ens, an, "lsq")
    return fig


def fig10_alpha_last_gyr(ens: Ensemble, an: Analysis) -> Figure:
    """Figure 10: α over the last Gyr every 100 Myr.

    The run mean ± standard error of both fits, and the fitted linear trend (per Gyr)."""
    fig, (ax,) = _figure("Fig. 10: mass index α over the last Gyr (snapshots every 100 Myr)", ens, 1, (7.8, 5.0))
    t_now = int(ens.t[-1])
    any_drawn = False
    for k, color, what in (("mle", "tab:red", f"discrete MLE (powerlaw), S ≥ {an.s_min or 1}"),
                           ("lsq", "tab:blue", "least squares (the paper's), S ≥ 1")):
        ep, mean, err = alpha_last_gyr(an, t_now, k)
        if ep.size == 0 or np.all(np.isnan(mean)):
            continue
        any_drawn = True
        slope, slope_err = trend(ep / 1000.0, mean, err if an.runs > 1 else None)
        ax.errorbar(disk_age_of(ens, ep), mean, err, fmt="o-", ms=4, capsize=2, color=color,
                    label=f"{what}: trend {slope:+.3f} ± {slope_err:.3f} per Gyr")
    if not any_drawn:
        _empty(ax, NO_CLUSTERS + " in the last Gyr" if an.alpha_epochs else "no snapshots")
    _alpha_axes(ax, ens, an)
    ax.set_title(f"run mean ± standard error over {an.runs} runs", fontsize="small")
    _legend(ax, fontsize="x-small")
    return fig


# ----------------------------------------------------------------------------- figures 11–13
def _tau_labels(ens: Ensemble) -> list[str]:
    """A legend label per tensor point: its swept τ (Myr), else its index."""
    taus = sweep_taus_myr(ens)
    if taus is None:
        return [f"point {p}" for p in range(ens.census.shape[0])]
    names = "/".join(ens.config["sweep"]["elements"])
    return [f"τ({names}) = {t:g} Myr" for t in taus]


def _v_band(ax, ens: Ensemble, point: int, last_gyr: float, label: str, color=None, floor: float = -np.inf):
    """``V/V0(t)`` of one tensor point over the last Gyr: the run mean and a ±1σ band.

    Args:
        ax: the panel.
        ens: the ensemble.
        point: its tensor point.
        last_gyr: how many of the last Gyr are drawn.
        label: the legend label (today's value is appended).
        color: the colour; None: the next of the axes' cycle.
        floor: the least lower edge of the band (above 0 on a log axis).

    Returns:
        The run mean of ``V/V0``, shape ``(steps drawn,)``.
    """
    keep = last_gyr_mask(ens, last_gyr)
    v = ens.v_over_v0[point][:, keep]
    age = disk_age_of(ens, ens.t)[keep]
    mean, sd = v.mean(0), v.std(0)
    (line,) = ax.plot(age, mean, color=color, lw=1.5, label=f"{label}: {mean[-1]:.3g} today")
    if v.shape[0] > 1:
        ax.fill_between(age, np.maximum(mean - sd, floor), mean + sd, color=line.get_color(), alpha=0.25, lw=0)
    return mean


def fig11_v_over_v0_sweep(sweep: Ensemble, main: Ensemble | None = None, last_gyr: float = 2.0) -> Figure:
    """Figure 11: ``⟨V/V0⟩(t)`` for each colonization timescale of a sweep.

    Args:
        sweep: the sweep ensemble.
        main: the main ensemble, whose fiducial curve is dashed; None: not drawn.
        last_gyr: how many of the last Gyr are drawn.

    Returns:
        The figure: the mean over runs with a ±1σ band per tensor point, log scale.
    """
    fig, (ax,) = _figure(f"Fig. 11: ⟨V/V0⟩ over the last {last_gyr:g} Gyr for several colonization timescales",
                         sweep, 1, (10.0, 5.4))
    keep = last_gyr_mask(sweep, last_gyr)
    age = disk_age_of(sweep, sweep.t)[keep]
    colors = ordered_colors(sweep.census.shape[0])
    for p, label in enumerate(_tau_labels(sweep)):
        _v_band(ax, sweep, p, last_gyr, label, color=colors[p], floor=1e-7)
    if main is not None:
        km = last_gyr_mask(main, last_gyr)
        gm = geometry_of(main)
        ax.plot(disk_age_of(main, main.t)[km], main.v_over_v0[0][:, km].mean(0), "k--", lw=1.2,
                label=f"main ensemble, fiducial ({gm.cells_per_kpc:g} cells/kpc, {main.census.shape[1]} runs)")
    ax.set_yscale("log")
    means = sweep.v_over_v0[:, :, keep].mean(1)
    positive = means[means > 0]
    if positive.size:
        ax.set_ylim(max(0.5 * positive.min(), 1e-3 * positive.max()), 2 * positive.max())
    ax.set_ylabel("⟨V/V0⟩  (TC cells / GHZ cells)")
    _age_xaxis(ax, sweep)
    ax.set_xlim(age[0], age[-1])
    ax.legend(fontsize="x-small", title=f"mean over runs ({BAND_LABEL})", title_fontsize="x-small",
              loc="center left", bbox_to_anchor=(1.01, 0.5))
    return fig


def _mass_functions(ax, analyses) -> None:
    """The pooled mass functions (per run) of ``(analysis, label, colour)`` triples, with their MLE."""
    drawn = False
    for an, label, color in analyses:
        if an is None or not an.has_clusters:
            continue
        drawn = True
        S, N = mass_function(an.column("mass"))
        fit = an.fits.get("mle")
        txt = f", MLE α = {fit.alpha:.3f} ± {fit.alpha_err:.3f} (S ≥ {fit.s_min})" if fit else ""
        ax.step(S, N / an.runs, where="post", color=color, label=f"{label}{txt}")
    if not drawn:
        _empty(ax, NO_CLUSTERS + " (or no snapshots)")
    else:
        _log_axes(ax)
        ax.legend(fontsize="x-small")
    ax.set_xlabel("cluster mass S [cells]")
    ax.set_ylabel("N(≥S)  [clusters per run]")


def fig12_p230_sensitivity(sens: Ensemble, base: Ensemble, base_point: int = 0, sens_point: int = 0,
                           an_base: Analysis | None = None, an_sens: Analysis | None = None) -> Figure:
    """The P_230 × 10^0.5 run (its τ divided by √10) against the fiducial baseline.

    Args:
        sens: the sensitivity ensemble.
        base: the ensemble holding the fiducial baseline (``sens`` itself for a 2-point file).
        base_point, sens_point: the tensor points of the baseline and of the raised P_230.
        an_base, an_sens: their analyses (None: no mass function drawn for it).

    Returns:
        The figure: ``V/V0(t)`` over the last 2 Gyr, and the mass functions at the analysis epoch.
    """
    fig, (vax, max_) = _figure(f"{_RAISED} sensitivity run against the fiducial tensor", sens, 2, (11, 4.6))
    t_b, t_s = tau_of(base, base_point, "P_230"), tau_of(sens, sens_point, "P_230")
    _v_band(vax, base, base_point, 2.0, f"fiducial (τ_230 = {t_b:.3g} Myr)", "k")
    _v_band(vax, sens, sens_point, 2.0, f"{_RAISED} (τ_230 = {t_s:.3g} Myr)", "tab:orange")
    vax.set_ylabel("⟨V/V0⟩  (TC cells / GHZ cells)")
    _age_xaxis(vax, sens)
    vax.legend(fontsize="x-small", title=f"mean over runs ({BAND_LABEL})", title_fontsize="x-small")
    _mass_functions(max_, ((an_base, "fiducial", "k"), (an_sens, _RAISED, "tab:orange")))
    epoch = an_sens.epoch if an_sens is not None else None
    max_.set_title(f"mass functions at t = {epoch}", fontsize="small")
    return fig


def fig13_spanning_vs_tau(sweep: Ensemble, analyses: Sequence[Analysis],
                          fiducial_tau_myr: float | None = 110.0) -> Figure:
    """Spanning clusters at the analysis epoch and today's ⟨V/V0⟩ against the colonization timescale.

    The expected tension between targets 8.5(c) and 8.6(a) of docs/model.md §8.

    Args:
        sweep: the sweep ensemble.
        analyses: the analysis of each of its tensor points.
        fiducial_tau_myr: the fiducial timescale (Myr), marked when in range; None: not marked.

    Returns:
        The figure: fractions of runs with a spanning cluster (both rules) and the largest span /
        GHZ width on the left axis, today's ⟨V/V0⟩ on the right, against τ (Myr).
    """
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
    """Write one figure as PNG and PDF, and a small PNG.

    Args:
        fig: the figure.
        name: the file name without its extension.
        out: the folder of the full-size files.
        small: the folder of the small PNG, or None for none.
        dpi: the resolution of the full-size PNG.
        small_dpi: the first resolution tried for the small PNG, lowered by 20 % until the file is
            under ``small_max_bytes`` (or down to 30 dpi).
        small_max_bytes: the size the small PNG should stay under, bytes.

    Returns:
        The files written.
    """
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


def _main_figures(main: Ensemble, an: Analysis, layer: int | str | None = None) -> dict[str, Figure]:
    """Figures 3–10, by name; the maps (4, 5) of a slab show ``layer``."""
    drawn = (fig06_filling, fig07_mass_function, fig08_lengthscale, fig09_alpha_late_epochs,
             fig10_alpha_last_gyr)
    return {"fig03_census": fig03_census(main), "fig04_map": fig04_map(main, an, layer=layer),
            "fig05_polygon": fig05_polygon(main, an, layer=layer), **{fn.__name__: fn(main, an) for fn in drawn}}


def _sensitivity_figure(sens: Ensemble, sweep: Ensemble | None, pairing, analyses, kw: dict) -> Figure | None:
    """Figure 12 of a sensitivity ensemble.

    Args:
        sens: the sensitivity ensemble.
        sweep: the sweep ensemble, or None.
        pairing: ``(baseline ensemble, baseline point, sensitivity point)``; None: the
            :func:`~ghz_jax.analysis.default_pairing`.
        analyses: ``(baseline, sensitivity)`` analyses; None: computed with ``kw``.
        kw: the settings of :func:`~ghz_jax.analysis.analyse`.

    Returns:
        The figure, or None when no baseline pairs with the file.
    """
    pairing = pairing or default_pairing(sens, sweep)
    if pairing is None:
        return None
    base, bp, sp = pairing
    if analyses is None:
        analyses = (analyse(base, bp, **kw, alpha_epochs=False), analyse(sens, sp, **kw, alpha_epochs=False))
    return fig12_p230_sensitivity(sens, base, bp, sp, *analyses)


def write_figures(main: Ensemble, out_dir: str | os.PathLike, sweep: Ensemble | None = None,
                  sensitivity: Ensemble | None = None, *, analysis: Analysis | None = None,
                  sweep_analyses: Sequence[Analysis] | None = None,
                  sensitivity_analyses: tuple[Analysis, Analysis] | None = None,
                  sensitivity_pairing: tuple[Ensemble, int, int] | None = None,
                  epoch: int = PAPER["epoch"], connectivity: int | None = None, large_mass: int = 100,
                  n_boot: int = 200, dpi: int = 150, small_dir: str | os.PathLike | None = None,
                  small_dpi: int = 150, small_max_bytes: int = 400_000,
                  layer: int | str | None = None) -> list[Path]:
    """Draw every figure as PNG and PDF into ``out_dir`` (and small PNGs into ``small_dir``).

    Analyses not given are computed with :func:`~ghz_jax.analysis.analyse`.

    Args:
        main: the main ensemble: figures 3–10.
        out_dir: where the full-size PNG and PDF files go (created).
        sweep: a colonization sweep: figures 11 and 13.
        sensitivity: the P_230 sensitivity ensemble: figure 12, against
            ``sensitivity_pairing = (baseline ensemble, baseline point, sensitivity point)``;
            by default point 0 of a 2-point sensitivity file against its point 1, or the sweep's
            point at the fiducial τ against a 1-point file.
        analysis, sweep_analyses, sensitivity_analyses: the analyses of ``main``, of every
            point of ``sweep``, and of the (baseline, sensitivity) points.
        sensitivity_pairing: see ``sensitivity``.
        epoch, connectivity, large_mass, n_boot: the settings of the analyses computed here
            (``connectivity`` None: the model's, 8 on the plane, 26 on a slab).
        dpi: resolution of the full-size PNGs.
        small_dir: where the small PNGs go (created), or None for none.
        small_dpi, small_max_bytes: their resolution (150 dpi, the least a journal takes for
            line art on screen), lowered by 20 % steps only for a file over the size.
        layer: on a slab, the layer the maps (figures 4, 5) show: None (the middle one), an
            index or ``"projection"`` (:func:`~ghz_jax.plots.snapshot_map`); None on the plane.

    Returns:
        The files written, figure by figure in the order of :data:`FIGURES`, then the cluster
        catalogue of ``main``'s analysis epoch, :data:`CATALOGUE_FILE` (when it has snapshots):
        the rows every per-cluster figure and number was drawn from.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    small = None if small_dir is None else Path(small_dir)
    if small is not None:
        small.mkdir(parents=True, exist_ok=True)
    kw = dict(epoch=epoch, connectivity=connectivity, large_mass=large_mass, n_boot=n_boot)
    an = analysis if analysis is not None else analyse(main, **kw)
    figs = _main_figures(main, an, layer)
    if sweep is not None:
        figs["fig11_v_over_v0_sweep"] = fig11_v_over_v0_sweep(sweep, main)
        if sweep_analyses is None:
            sweep_analyses = [analyse(sweep, p, **kw, alpha_epochs=False) for p in range(sweep.census.shape[0])]
        figs["fig13_spanning_vs_tau"] = fig13_spanning_vs_tau(sweep, sweep_analyses, fiducial_tau_myr(main, sweep))
    if sensitivity is not None:
        fig = _sensitivity_figure(sensitivity, sweep, sensitivity_pairing, sensitivity_analyses, kw)
        if fig is not None:
            figs["fig12_p230_sensitivity"] = fig
    paths = []
    for name in FIGURES:
        if name in figs:
            paths += _save(figs[name], name, out, small, dpi, small_dpi, small_max_bytes)
    if an.catalogue is not None:  # the rows figures 4-10 were drawn from
        paths.append(write_catalogue(an.catalogue, out / CATALOGUE_FILE))
    return paths

"""Figures of a Fermi atlas (docs/model.md §14.3): a map of each test's probability over the
first two parameter axes (the disk's global tests too, docs/model.md §16), with the consistent region's contour and, where the atlas carries
it, the optimistix boundary ``⟨V/V0⟩(t_now) = θ``.

Axes are log10 τ / yr. A third parameter axis gives one panel per value. Figures are built
with :class:`matplotlib.figure.Figure` (no pyplot state)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

#: What each map shows: variable → title.
MAPS = {
    "p_global": "P(V/V0 < θ at t_now)",
    "p_global_window": "P(V/V0 < θ over the window)",
    "p_sun_silence": "P(no older TC within ρ of the Sun)",
    "p_observer_silence": "P(silence | an observer like us)",
    "p_hart": "P(observer's cell never held a TC)",
    "p_candidate_silence": "P(silence | a TC arising now like us)",
    "p_candidate_hart": "P(such a cell never held a TC)",
    "p_joint": "P(V/V0 < θ, silence and no past TC for one like us)",
    "p_spanning": "P(a TC cluster spans the GHZ)",
    "p_global_disk": "P(V/V_disk < θ at t_now), the whole disk",
    "p_global_window_disk": "P(V/V_disk < θ over the window)",
    "v_now_mean": "⟨V/V0⟩ at t_now",
    "v_now_disk_mean": "⟨V/V_disk⟩ at t_now",
    "alpha_mean": "⟨α⟩ of TC clusters at t_now",
}
_PROBABILITIES = {k for k in MAPS if k.startswith("p_")}
#: The boundary traces an atlas may hold (docs/model.md §14.3), as drawn: (marker style, colour).
BOUNDARIES = {"boundary_bisection": ("o-", "tab:orange"), "boundary_newton": ("s--", "tab:red"),
              "boundary_safeguarded": ("^:", "tab:pink")}


def _axes_names(ds: xr.Dataset) -> list[str]:
    return [d for d in ds["p_global"].dims]


def _panels(ds: xr.Dataset):
    """``(title suffix, 2-D selection)`` per value of any axis beyond the first two."""
    dims = _axes_names(ds)
    if len(dims) <= 2:
        return [("", {})]
    extra = dims[2]
    return [(f", log10 τ = {lg:.2f}", {extra: i})
            for i, lg in enumerate(ds["log10_" + extra].to_numpy())]


def plot_atlas_map(ds: xr.Dataset, variable: str, ax, sel: dict | None = None):
    """One map of ``variable`` over the first two axes (log10 τ / yr) on ``ax``.

    Probabilities are drawn on [0, 1] with the contour ``p = level`` (the edge of the
    consistent region, solid) and ``p = 0.5`` (dashed); a boundary stored in the atlas
    (:data:`BOUNDARIES`: log10 τ of the first axis for each value of the second, NaN where
    there is no root) is drawn over it. Returns the mappable for a colour bar."""
    da = ds[variable].isel(sel or {})
    dims = _axes_names(ds)[:2]
    if len(dims) == 1:
        raise ValueError("plot_atlas_map: a 1-D atlas has no map; see plot_atlas_lines")
    x, y = (ds["log10_" + d].to_numpy() for d in dims)
    z = da.transpose(dims[1], dims[0]).to_numpy().astype(float)
    prob = variable in _PROBABILITIES
    mesh = ax.pcolormesh(x, y, z, shading="nearest", cmap="viridis",
                         vmin=0.0 if prob else None, vmax=1.0 if prob else None)
    if prob and z.shape[0] > 1 and z.shape[1] > 1 and np.isfinite(z).any():
        level = json.loads(ds.attrs["tests"])["level"]
        ax.contour(x, y, np.nan_to_num(z, nan=0.0), levels=[level], colors="white", linewidths=1.5)
        ax.contour(x, y, np.nan_to_num(z, nan=0.0), levels=[0.5], colors="white",
                   linewidths=1.0, linestyles="--")
    for name, (style, colour) in BOUNDARIES.items():
        if name in ds and not sel and np.isfinite(ds[name].to_numpy()).any():
            ax.plot(ds[name].to_numpy(), ds["boundary_log10_" + dims[1]].to_numpy(), style,
                    color=colour, ms=3, lw=1, label=name.removeprefix("boundary_"))
    ax.set_xlabel(f"log10 {ds[dims[0]].attrs.get('long_name', dims[0])} / yr")
    ax.set_ylabel(f"log10 {ds[dims[1]].attrs.get('long_name', dims[1])} / yr")
    return mesh


def _caption(ds: xr.Dataset) -> str:
    t = json.loads(ds.attrs["tests"])
    return (f"{ds.sizes['run']} runs per point; θ = {t['threshold']:g}, ρ = {t['radius_kpc']:g} kpc, "
            f"age ≥ {t['min_age_myr']:g} Myr; contours: p = {t['level']:g} (solid), 0.5 (dashed)")


def atlas_figure(ds: xr.Dataset, variable: str) -> Figure:
    """The figure of one variable: a map per panel (:func:`plot_atlas_map`) with a colour bar."""
    panels = _panels(ds)
    fig = Figure(figsize=(4.6 * len(panels) + 1.0, 4.2), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(panels), squeeze=False)[0])
    for ax, (suffix, sel) in zip(axes, panels):
        mesh = plot_atlas_map(ds, variable, ax, sel)
        ax.set_title(MAPS.get(variable, variable) + suffix, fontsize=10)
        if any(name in ds for name in BOUNDARIES) and not sel:
            ax.legend(fontsize=8, loc="lower right")
    fig.colorbar(mesh, ax=list(axes), shrink=0.9)
    fig.suptitle(_caption(ds), fontsize=8)
    return fig


def plot_atlas_lines(ds: xr.Dataset) -> Figure:
    """A 1-D atlas: every test's probability against log10 τ, with ±1 standard error."""
    dim = _axes_names(ds)[0]
    x = ds["log10_" + dim].to_numpy()
    fig = Figure(figsize=(7.0, 4.2), layout="constrained")
    ax = fig.subplots()
    for name in sorted(_PROBABILITIES & set(ds.data_vars)):
        ax.errorbar(x, ds[name].to_numpy(), yerr=ds[name + "_se"].to_numpy(), marker="o",
                    ms=3, capsize=2, label=MAPS[name])
    ax.set_xlabel(f"log10 {ds[dim].attrs.get('long_name', dim)} / yr")
    ax.set_ylabel("probability")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7)
    ax.set_title(_caption(ds), fontsize=8)
    return fig


def write_atlas_figures(ds: xr.Dataset, out_dir: str | os.PathLike, dpi: int = 150) -> list[Path]:
    """Write the atlas maps (``atlas_<variable>.png/.pdf``; a 1-D atlas, or one whose other
    axes hold one point each: ``atlas_lines``) to ``out_dir``; returns the files written."""
    if "p_global" not in ds:  # before anything is written
        raise ValueError("not an assembled ghz_jax atlas (no 'p_global' variable): draw the file "
                         "`ghz-jax atlas` or `ghz-jax merge` wrote")
    single = [d for d in _axes_names(ds) if ds.sizes[d] == 1]
    if len(single) < len(_axes_names(ds)):  # a one-point axis has no extent to map
        ds = ds.squeeze(single)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if len(_axes_names(ds)) == 1:
        figures = {"atlas_lines": plot_atlas_lines(ds)}
    else:
        figures = {f"atlas_{v}": atlas_figure(ds, v) for v in MAPS if v in ds}
    paths = []
    for name, fig in figures.items():
        for ext in ("png", "pdf"):
            paths.append(out / f"{name}.{ext}")
            fig.savefig(paths[-1], dpi=dpi)
    return paths

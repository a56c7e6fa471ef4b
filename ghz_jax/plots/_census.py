"""Figures of an ensemble: the census ``M_σ(t)`` and ``V/V0(t)`` (docs/model.md §6).

Time axes are the thin-disk age ``t·dt/1000 + t_offset_gyr`` in Gyr (docs/model.md §1), with
``t_offset_gyr`` from the ensemble's configuration (3.1 Gyr by default). Figures are built
with :class:`matplotlib.figure.Figure`, not pyplot, so no global backend or figure state is
touched (the files are rendered by Agg).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib import colormaps as cmaps
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ..analysis import disk_offset_gyr, last_gyr_mask
from ..ensemble import Ensemble
from ..io import point_labels
from ..model import disk_age_gyr

STATE_LABELS = ("σ = 0, no life", "σ = 1, simple life", "σ = 2, complex life", "σ = 3, TC")
#: One categorical colour per state, in every census, map and movie.
STATE_COLORS = ("0.5", "tab:green", "tab:blue", "tab:red")
#: The one band convention of every figure with runs: the run mean ± 1 standard deviation.
BAND_LABEL = "band: ±1σ over runs"


def ordered_colors(n: int) -> list:
    """``n`` colours of an ordered (sequential) colormap, for an ordered parameter such as a
    swept timescale (viridis, its too-light top end left out)."""
    return [cmaps["viridis"](x) for x in np.linspace(0.0, 0.85, max(n, 1))][:n]


def draw_state_bands(ax: Axes, age: np.ndarray, counts: np.ndarray, floor: float = 0.0,
                     lw: float = 1.5, alpha: float = 0.25) -> None:
    """Each state's run mean (line) and ±1σ band (:data:`BAND_LABEL`) on ``ax``.

    Args:
        ax: the axes.
        age: the time axis drawn, ``(t,)`` (Gyr).
        counts: the census of one point, ``(runs, t, 4)`` cells.
        floor: the least lower edge of a band (above 0 on a log axis).
        lw, alpha: the line width and the band opacity.
    """
    counts = np.asarray(counts, float)
    for s in range(4):
        mean, sd = counts[..., s].mean(0), counts[..., s].std(0)
        ax.plot(age, mean, color=STATE_COLORS[s], lw=lw, label=STATE_LABELS[s])
        if counts.shape[0] > 1:
            ax.fill_between(age, np.maximum(mean - sd, floor), mean + sd, color=STATE_COLORS[s],
                            alpha=alpha, lw=0)


def _new_axes(ax: Axes | None) -> Axes:
    return Figure(figsize=(7.5, 4.5), layout="constrained").subplots() if ax is None else ax


def _age_axis(ens: Ensemble, t_offset_gyr: float | None) -> tuple[np.ndarray, str]:
    if t_offset_gyr is None:
        t_offset_gyr = disk_offset_gyr(ens)
    label = f"thin-disk age [Gyr]  (t·dt/1000 + {t_offset_gyr:g} Gyr)"
    return disk_age_gyr(ens.t, t_offset_gyr), label


def _setting(ens: Ensemble) -> str:
    """Resolution, volume and run count, for titles."""
    points, runs = ens.census.shape[:2]
    grid = ens.config.get("grid")
    parts = [f"{grid['cells_per_kpc']:g} cells/kpc"] if grid else []
    parts += [f"V0 = {ens.V0:,} cells", f"{runs} run{'s' if runs != 1 else ''}"]
    if points > 1:
        parts.append(f"{points} tensor points")
    return ", ".join(parts)


def plot_census(ensemble: Ensemble, ax: Axes | None = None, t_offset_gyr: float | None = None,
                point: int = 0, log: bool = False) -> Axes:
    """``M_σ(t)`` of one tensor point: the mean over runs and its ±1σ band, per state.

    Args:
        ensemble: the ensemble; its census ``(points, runs, t_now + 1, 4)`` is drawn.
        ax: the axes to draw on, or None for a new figure's.
        t_offset_gyr: the thin-disk age (Gyr) at step 0; None: the ensemble's configured one.
        point: the tensor point drawn.
        log: a logarithmic count axis (from half a cell), for the rare states early on.

    Returns:
        The axes: cells in each state against the thin-disk age (Gyr).
    """
    ax = _new_axes(ax)
    age, xlabel = _age_axis(ensemble, t_offset_gyr)
    floor = 0.5 if log else 0.0
    draw_state_bands(ax, age, ensemble.census[point], floor)
    ax.set_xlabel(xlabel)
    ax.set_xlim(age[0], age[-1])
    if log:
        ax.set_yscale("log")
        ax.set_ylim(floor, 1.5 * ensemble.V0)
        ax.set_ylabel("cells in state σ,  M_σ  (log scale)")
    else:
        ax.set_ylim(0, None)
        ax.set_ylabel("cells in state σ,  M_σ")
    ax.legend(title=f"mean over runs ({BAND_LABEL})", fontsize="small", loc="best")
    title = f"Census M_σ(t): {_setting(ensemble)}"
    if ensemble.census.shape[0] > 1:
        title += f"\n{point_labels(ensemble.config, ensemble.census.shape[0])[point]}"
    ax.set_title(title, fontsize="medium")
    return ax


def plot_v_over_v0(ensemble: Ensemble, ax: Axes | None = None, last_gyr: float | None = None,
                   labels: list[str] | None = None, t_offset_gyr: float | None = None) -> Axes:
    """``V/V0(t)``: the mean over runs and a ±1σ band, one line per tensor point.

    Args:
        ensemble: the ensemble.
        ax: the axes to draw on, or None for a new figure's.
        last_gyr: restrict the axis to the last ``last_gyr`` Gyr (the paper shows the last 2);
            None: the whole history.
        labels: one legend label per tensor point; None: from the configuration.
        t_offset_gyr: the thin-disk age (Gyr) at step 0; None: the ensemble's configured one.

    Returns:
        The axes: ``V/V0`` (TC cells / GHZ cells) against the thin-disk age (Gyr).
    """
    ax = _new_axes(ax)
    age, xlabel = _age_axis(ensemble, t_offset_gyr)
    keep = slice(None)
    if last_gyr is not None:
        keep = last_gyr_mask(ensemble, last_gyr)
    labels = point_labels(ensemble.config, ensemble.census.shape[0]) if labels is None else labels
    v = ensemble.v_over_v0
    # A sweep is ordered (one swept timescale): an ordered colormap; other points: categorical.
    swept = bool(ensemble.config.get("sweep", {}).get("elements")) and v.shape[0] > 1
    colors = ordered_colors(v.shape[0]) if swept else [None] * v.shape[0]
    for p in range(v.shape[0]):
        mean, sd = v[p].mean(0)[keep], v[p].std(0)[keep]
        (line,) = ax.plot(age[keep], mean, lw=1.5, label=labels[p], color=colors[p])
        if v.shape[1] > 1:
            ax.fill_between(age[keep], mean - sd, mean + sd, color=line.get_color(), alpha=0.25, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("V/V0  (TC cells / GHZ cells)")
    ax.set_xlim(age[keep][0], age[keep][-1])
    ax.legend(title=f"mean over runs ({BAND_LABEL})", fontsize="small", loc="best")
    span = f", last {last_gyr:g} Gyr" if last_gyr is not None else ""
    ax.set_title(f"V/V0(t){span}: {_setting(ensemble)}", fontsize="medium")
    return ax


def _census_figure(ensemble: Ensemble, point: int) -> Figure:
    """The census of one point in two panels: linear and logarithmic counts."""
    fig = Figure(figsize=(13.0, 4.6), layout="constrained")
    lin, log = fig.subplots(1, 2)
    plot_census(ensemble, lin, point=point)
    plot_census(ensemble, log, point=point, log=True)
    log.get_legend().remove()
    fig.suptitle(lin.get_title(), fontsize="medium")
    lin.set_title("linear counts", fontsize="small")
    log.set_title("logarithmic counts", fontsize="small")
    return fig


def write_figures(ensemble: Ensemble, out_dir: str | os.PathLike) -> list[Path]:
    """Write the census and V/V0 figures to ``out_dir`` as PNG and PDF; returns the files written.

    One census figure per tensor point (``census.*``, or ``census_point<p>.*``; linear and log
    panels), and ``v_over_v0.*``, at 150 dpi."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    points = ensemble.census.shape[0]
    figures = {("census" if points == 1 else f"census_point{p}"): _census_figure(ensemble, p)
               for p in range(points)}
    figures["v_over_v0"] = plot_v_over_v0(ensemble).figure
    paths = []
    for name, fig in figures.items():
        for ext in ("png", "pdf"):
            paths.append(out / f"{name}.{ext}")
            fig.savefig(paths[-1], dpi=150)
    return paths

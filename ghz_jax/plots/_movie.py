"""A movie of the Galaxy: the lattice of one run over its snapshot epochs (docs/model.md §6).

One frame per stored snapshot epoch of one tensor point and run: the map of the cell states
σ = 0..3 and the inert cells (axes in kpc, the Galactic Centre at 0), with the thin-disk age
(Gyr) and the census ``M_σ`` of that epoch. GIFs are written by matplotlib's
:class:`~matplotlib.animation.PillowWriter` (Pillow comes with matplotlib); ``.mp4`` needs
ffmpeg (on the ``PATH``, or from the ``imageio-ffmpeg`` package). The figure is a
:class:`matplotlib.figure.Figure` rendered by Agg, so no pyplot state is touched.

On a 3-D slab (``grid.layers`` ≥ 1) the frames show one layer, by default the middle one, or
the projection along ``z`` (``layer=``, :func:`~ghz_jax.plots.snapshot_map`), named in the
frame's title.

The snapshots are those recorded by ``run.snapshot_epochs``; for the whole 10 Gyr every
100 Myr, run e.g. ``ghz-jax run --set 'run.snapshot_epochs=[0,100,...,10000]'`` (see
:data:`SNAPSHOT_HINT`).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
from matplotlib import animation, rc_context
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Patch

from ..analysis import disk_age_of, geometry_of, step_myr_of, step_of
from ..ensemble import Ensemble
from ._census import STATE_COLORS, STATE_LABELS
from ._maps import snapshot_map

__all__ = ["MOVIE_SUFFIXES", "SNAPSHOT_HINT", "movie_epochs", "write_movie"]

#: The movie formats, by file suffix.
MOVIE_SUFFIXES = (".gif", ".mp4")
#: How to record the snapshots of a movie of the whole 10 Gyr every 100 Myr.
SNAPSHOT_HINT = ("record the snapshots with run.snapshot_epochs, e.g. the whole 10 Gyr every "
                 "100 Myr of a quick run: ghz-jax run --set "
                 "\"run.snapshot_epochs=[$(seq -s, 0 100 10000)]\"")
_INERT_COLOR = "white"
_INERT_LABEL = "inert (outside the GHZ)"


def movie_epochs(ensemble: Ensemble) -> list[int]:
    """The snapshot epochs (steps, Myr) of an ensemble, ascending: one movie frame each."""
    return sorted(int(e) for e in ensemble.snapshots)


def _ffmpeg_path() -> str | None:
    """The ffmpeg executable: the one of ``imageio-ffmpeg`` if installed, else the PATH's."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return shutil.which("ffmpeg")
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:
        return shutil.which("ffmpeg")


def _writer(path: Path, fps: float):
    """The movie writer for ``path``'s suffix and the rc settings it needs."""
    suffix = path.suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps), {}
    if suffix == ".mp4":
        ffmpeg = _ffmpeg_path()
        if ffmpeg is None:
            raise ValueError(f"{path}: writing .mp4 needs ffmpeg (pip install imageio-ffmpeg, or "
                             "ffmpeg on the PATH); write a .gif instead")
        return animation.FFMpegWriter(fps=fps), {"animation.ffmpeg_path": ffmpeg}
    raise ValueError(f"{path}: unknown movie format {path.suffix!r}; use one of {', '.join(MOVIE_SUFFIXES)}")


def _check(ensemble: Ensemble, point: int, run: int, fps: float) -> None:
    """A ``ValueError`` for a movie that cannot be made (one line each)."""
    points, runs = ensemble.census.shape[:2]
    if not ensemble.snapshots:
        raise ValueError(f"no snapshots in this results file: {SNAPSHOT_HINT}")
    if not 0 <= point < points:
        raise ValueError(f"point {point} out of range: the file has {points} tensor point(s), 0..{points - 1}")
    if not 0 <= run < runs:
        raise ValueError(f"run {run} out of range: the file has {runs} run(s), indices 0..{runs - 1}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be finite and > 0, got {fps!r}")


def _census_text(ensemble: Ensemble, point: int, run: int, epoch: int) -> str:
    """The census ``M_σ`` of one run at ``epoch``, one line."""
    counts = ensemble.census[point, run, epoch]
    return "   ".join(f"M{s} = {int(c):,}" for s, c in enumerate(counts)) + f"   (V0 = {ensemble.V0:,} cells)"


def _frame_figure(ensemble: Ensemble, geo, point: int, run: int, dpi: float, layer: int | str | None):
    """The figure of a movie of ``ensemble`` (of geometry ``geo``), its updatable artists and
    the words naming the layer shown: ``(fig, image, title, census, what)`` (``what`` is ``""``
    on the plane)."""
    epoch = movie_epochs(ensemble)[0]
    first, what = snapshot_map(ensemble.snapshots[epoch]["lattice"][point, run], geo, layer,
                               step_of(ensemble, epoch), step_myr_of(ensemble))
    fig = Figure(figsize=(6.4, 7.0), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.12, 0.14, 0.8, 0.72))
    cmap = ListedColormap([*STATE_COLORS, _INERT_COLOR])
    norm = BoundaryNorm(np.arange(-0.5, 5.5), cmap.N)
    image = ax.imshow(first, origin="lower", extent=geo.extent_kpc(), cmap=cmap, norm=norm,
                      interpolation="nearest")
    for r in (geo.r_inner_kpc, geo.r_outer_kpc):
        ax.add_patch(Circle((0, 0), r, fill=False, color="k", lw=0.6, ls="--"))
    ax.set_aspect("equal")
    ax.set_xlabel("x [kpc]")
    ax.set_ylabel("y [kpc]")
    handles = [Patch(facecolor=c, edgecolor="0.3", label=lab)
               for c, lab in zip([*STATE_COLORS, _INERT_COLOR], [*STATE_LABELS, _INERT_LABEL])]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize="x-small", frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    title = fig.text(0.5, 0.955, "", ha="center", va="center", fontsize="medium")
    census = fig.text(0.5, 0.905, "", ha="center", va="center", fontsize="small")
    return fig, image, title, census, what


def write_movie(ensemble: Ensemble, path: str | os.PathLike, point: int = 0, run: int = 0,
                fps: float = 4.0, dpi: float = 100.0, layer: int | str | None = None) -> Path:
    """Write a movie of one run's lattice over the snapshot epochs (docs/model.md §6).

    One frame per snapshot epoch (:func:`movie_epochs`), ascending: the states of the cells
    (σ = 0..3 in :data:`~ghz_jax.plots.STATE_COLORS`, inert cells white, the GHZ radii
    dashed), axes in kpc, with the epoch (Myr), the thin-disk age (Gyr; the configuration's
    ``time.t_offset_gyr`` at step 0) and the census ``M_σ`` of that run at that epoch. The
    file is written to a temporary name beside ``path`` and moved into place, so ``path`` is
    either the complete movie or untouched.

    Args:
        ensemble: the ensemble; its snapshots ``lattice (points, runs, ny, nx)`` are drawn
            (``(points, runs, N_z, ny, nx)`` on a slab: one layer of them, see ``layer``).
        path: the movie file: ``.gif`` (Pillow) or ``.mp4`` (ffmpeg).
        point: the tensor point shown (index).
        run: the run shown (index 0..runs-1 in the file, not the run id).
        fps: frames per second (one frame per snapshot epoch).
        dpi: resolution of the frames (the figure is 6.4 × 7 inches).
        layer: on a slab, the layer shown: None (default, the middle one ``N_z // 2``), an
            index ``0..N_z-1`` or ``"projection"`` (:func:`~ghz_jax.plots.snapshot_map`); None
            on the plane.

    Returns:
        ``path``, as a :class:`~pathlib.Path`.

    Raises:
        ValueError: no snapshots, ``point``/``run`` out of range, a bad ``fps`` or ``layer``,
            an unknown suffix, or ``.mp4`` without ffmpeg (nothing is written then).
    """
    path = Path(path)
    _check(ensemble, point, run, fps)
    writer, rc = _writer(path, fps)
    geo = geometry_of(ensemble)
    fig, image, title, census, what = _frame_figure(ensemble, geo, point, run, dpi, layer)
    epochs = movie_epochs(ensemble)
    ages = np.atleast_1d(disk_age_of(ensemble, np.asarray(epochs)))
    label = f"point {point}, run {run}{'; ' + what if what else ''}"
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")
    try:
        with rc_context(rc), writer.saving(fig, str(tmp), dpi):
            for epoch, age in zip(epochs, ages):
                image.set_data(snapshot_map(ensemble.snapshots[epoch]["lattice"][point, run], geo, layer,
                                            step_of(ensemble, epoch), step_myr_of(ensemble))[0])
                title.set_text(f"t = {epoch} Myr, thin-disk age {float(age):.2f} Gyr  ({label})")
                census.set_text(_census_text(ensemble, point, run, epoch))
                writer.grab_frame()
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path

"""An atlas from a configuration (docs/model.md §14): the ``[atlas]`` section resolved into a
parameter space, a grid and the Fermi tests; the run that keeps finished points and writes
the atlas file (or, for one process of several, its part)."""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from ..analysis import FermiTests
from ..io import ConfigError, Resolved, to_toml
from ._atlas import _point_path, atlas_points
from ._atlas_data import assemble_atlas, save_atlas
from ._params import ParameterSpace


@dataclass(frozen=True)
class AtlasSetup:
    """A resolved atlas configuration.

    Attributes:
        resolved: the whole configuration (Galaxy, resets, base tensor, runs, seed).
        space: the free log-timescales and their box (log10 yr).
        shape: points per axis.
        tests: the Fermi tests.
        path: the atlas file.
        work_dir: where finished points are kept until the atlas file is saved.
    """

    resolved: Resolved
    space: ParameterSpace
    shape: tuple[int, ...]
    tests: FermiTests
    path: Path
    work_dir: Path

    @property
    def n_points(self) -> int:
        return math.prod(self.shape)


def _grid_problem(a: dict) -> tuple[str, str] | None:
    """The first ``(key, message)`` wrong with the grid keys of ``[atlas]``, or ``None``."""
    d = len(a["free"])
    if not 1 <= d <= 3:
        return "atlas.free", f"atlas.free = {a['free']}: give 1 to 3 free timescales"
    for key in ("lower", "upper", "points"):
        if len(a[key]) != d:
            return f"atlas.{key}", f"atlas.{key} = {a[key]}: needs {d} entries, one per atlas.free entry"
    for n in a["points"]:
        if not 1 <= n <= 1000:
            return "atlas.points", f"atlas.points = {a['points']}: each must be in [1, 1000]"
    return None


def atlas_setup(resolved: Resolved) -> AtlasSetup:
    """The :class:`AtlasSetup` of a resolved configuration's ``[atlas]`` section.

    Raises:
        ConfigError: naming the key: a grid that does not fit ``atlas.free``, a free element
            not in the tensor, bounds out of range, a test option out of range, a sweep
            (the atlas is its own sweep), a kernel other than the clock kernel, or a 3-D slab.
    """
    a = resolved.config["atlas"]
    problem = _grid_problem(a)
    if problem:
        raise ConfigError(*problem)
    if resolved.config["sweep"]["elements"]:
        raise ConfigError("sweep.elements", "an atlas is its own sweep: leave [sweep] empty")
    if resolved.galaxy.geometry.layers:
        raise ConfigError("grid.layers", f"grid.layers = {resolved.galaxy.geometry.layers}: the "
                          "atlas's local tests (the Sun, observers, Hart) are defined in the "
                          "plane; use grid.layers = 0 (docs/model.md §17)")
    if resolved.spec.kernel.name != "clock":
        raise ConfigError("run.kernel", f"run.kernel = {resolved.spec.kernel.name!r}: the atlas "
                          "needs \"clock\", whose record says how each TC arose")
    try:
        space = ParameterSpace(resolved.tensor, a["free"], a["lower"], a["upper"])
    except ValueError as e:
        key = "atlas.free" if "element" in str(e) or "twice" in str(e) else "atlas.lower"
        raise ConfigError(key, "; ".join(ln.strip() for ln in str(e).splitlines()[1:])) from e
    names = ("threshold", "window_myr", "radius_kpc", "min_age_myr", "observer_max_age_myr",
             "observer_min_sojourn_myr", "hart_window_myr", "r_sun_kpc", "sun_azimuth_deg", "level")
    try:
        tests = FermiTests(**{k: a[k] for k in names})
    except ValueError as e:
        bad = next((k for k in names if f"{k} =" in str(e)), "threshold")
        raise ConfigError(f"atlas.{bad}", str(e)) from e
    geo = resolved.galaxy.geometry
    if not geo.r_inner_kpc <= tests.r_sun_kpc < geo.r_outer_kpc:
        raise ConfigError("atlas.r_sun_kpc", f"atlas.r_sun_kpc = {tests.r_sun_kpc}: must lie in the "
                          f"GHZ annulus [{geo.r_inner_kpc}, {geo.r_outer_kpc}) kpc")
    path = Path(a["path"])
    work = Path(a["work_dir"]) if a["work_dir"] else path.with_name(path.name + ".points")
    for key, where in (("atlas.path", path.parent), ("atlas.work_dir", work.parent)):
        if not (where.is_dir() and os.access(where, os.W_OK)):
            raise ConfigError(key, f"{key}: the directory {str(where)!r} does not exist or is not writable")
    if path.is_dir():
        raise ConfigError("atlas.path", f"atlas.path = {str(path)!r} is a directory, not a file")
    return AtlasSetup(resolved, space, tuple(a["points"]), tests, path, work)


def part_path(path: Path, index: int, count: int) -> Path:
    """The part file of process ``index`` of ``count``: ``PATH.partIII-of-NNN.SUFFIX``."""
    return path.with_name(f"{path.stem}.part{index:03d}-of-{count:03d}{path.suffix}")


def run_atlas(setup: AtlasSetup, *, process_index: int = 0, process_count: int = 1,
              progress: bool = True) -> Path:
    """Simulate an atlas (or one process's block) and write it; returns the file written.

    One process writes the assembled atlas to ``setup.path``; process ``i`` of several writes
    its flat block to :func:`part_path` (join them with
    :func:`~ghz_jax.inference.merge_atlas`). Finished points stay in ``setup.work_dir`` until
    the file is durably saved, so a rerun after an interruption resumes point by point."""
    r = setup.resolved
    flat = atlas_points(r.galaxy, r.resets, setup.space, setup.shape, runs=r.spec.runs,
                        seed=r.spec.seed, tests=setup.tests, chunk_steps=r.spec.chunk_steps,
                        work_dir=setup.work_dir, process_index=process_index,
                        process_count=process_count, progress=progress,
                        memory_limit_bytes=r.memory_limit_bytes, config=r.result_config)
    flat.attrs["config_toml"] = to_toml(r.config)
    if process_count == 1:
        out = save_atlas(assemble_atlas(flat), setup.path)
        shutil.rmtree(setup.work_dir, ignore_errors=True)  # only once the atlas is in place
        return out
    out = save_atlas(flat, part_path(setup.path, process_index, process_count))
    for index in flat["point"].to_numpy():  # now durably in the part file
        _point_path(setup.work_dir, int(index)).unlink(missing_ok=True)
    try:
        setup.work_dir.rmdir()  # the last process to finish removes the emptied directory
    except OSError:
        pass
    return out


def atlas(galaxy, resets, space: ParameterSpace, shape, *, runs: int, seed: int = 0,
          tests: FermiTests = FermiTests(), **kwargs):
    """The labelled atlas of a grid (:func:`~ghz_jax.inference.atlas_points` in one process,
    then :func:`~ghz_jax.inference.assemble_atlas`); ``kwargs`` as ``atlas_points``."""
    return assemble_atlas(atlas_points(galaxy, resets, space, shape, runs=runs, seed=seed,
                                       tests=tests, **kwargs))

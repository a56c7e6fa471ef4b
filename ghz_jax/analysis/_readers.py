"""Readers of an ensemble's recorded setting: its lattice geometry and its time axis as disk age
(docs/model.md §1, §4). The lowest layer of the analysis: the catalogue and the paper's
analysis both read through these. Plain numpy."""

from __future__ import annotations

import numpy as np

from ..ensemble import Ensemble
from ..model import DT_MYR, T_OFFSET_GYR, Geometry, PolarGeometry, disk_age_gyr, make_geometry

__all__ = ["disk_age_of", "disk_offset_gyr", "geometry_of", "last_gyr_mask", "step_of", "step_myr_of"]


def geometry_of(ens: Ensemble) -> Geometry | PolarGeometry:
    """The lattice geometry of an ensemble (from its configuration's ``[grid]`` and
    ``[rotation]``; its ``layers`` from :attr:`~ghz_jax.ensemble.Ensemble.layers` where
    ``[grid]`` lacks the key)."""
    grid = ens.config.get("grid")
    if grid:
        return make_geometry({**grid, "layers": ens.layers}, ens.config.get("rotation"))
    if ens.snapshots:  # no configuration: the default radii, the box (and layers) from a snapshot
        n = next(iter(ens.snapshots.values()))["lattice"].shape[-1]
        return Geometry(n / (2 * Geometry().r_outer_kpc), layers=ens.layers)
    raise ValueError("ensemble has neither a [grid] configuration nor snapshots")


def disk_offset_gyr(ens: Ensemble) -> float:
    """The thin-disk age (Gyr) at step 0 of an ensemble (docs/model.md §1).

    Its ``time.t_offset_gyr``, else :data:`~ghz_jax.model.T_OFFSET_GYR`."""
    return float(ens.config.get("time", {}).get("t_offset_gyr", T_OFFSET_GYR))


def disk_age_of(ens: Ensemble, t) -> np.ndarray:
    """The thin-disk age (Gyr) of the steps ``t`` (Myr) of an ensemble (docs/model.md §1)."""
    return disk_age_gyr(t, disk_offset_gyr(ens))


def last_gyr_mask(ens: Ensemble, last_gyr: float) -> np.ndarray:
    """Bool mask over ``ens.t``, shape ``(t_now + 1,)``: the steps of the last ``last_gyr`` Gyr."""
    return ens.t >= ens.t[-1] - last_gyr * 1000.0 / DT_MYR


def step_myr_of(ens: Ensemble) -> float:
    """The automaton's step of an ensemble, Myr (``time.dt_myr``, default 1; docs/model.md §18)."""
    return float(ens.config.get("time", {}).get("dt_myr", 1.0))


def step_of(ens: Ensemble, epoch: int) -> int:
    """The step index of a snapshot epoch (Myr): ``epoch / dt_myr`` (the rotation of a polar
    lattice's neighbour rule at that epoch, docs/model.md §19)."""
    return int(round(epoch / step_myr_of(ens)))

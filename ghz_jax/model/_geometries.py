"""The lattice geometries by name: the Cartesian box (docs/model.md §1) and the polar rings of a
rotating Galaxy (§19), built from the ``[grid]`` and ``[rotation]`` settings."""

from __future__ import annotations

from collections.abc import Mapping

from ._errors import ParameterError, Problem
from ._galaxy import Geometry
from ._polar import PolarGeometry, RotationCurve

#: The lattices (``grid.lattice``).
LATTICES = ("cartesian", "polar")


def make_geometry(grid: Mapping, rotation: Mapping | None = None) -> Geometry | PolarGeometry:
    """The geometry of ``[grid]`` settings (their ``lattice``, default ``"cartesian"``) and,
    for the polar lattice, the ``[rotation]`` settings (default a flat 220 km/s curve).

    Raises a :class:`~ghz_jax.model.ParameterError` (kind ``"Geometry"``, or
    ``"RotationCurve"``) for a bad value, also for settings of the Cartesian box only
    (``beyond_ghz``, ``layers``) on the polar lattice."""
    grid = dict(grid)
    lattice = grid.pop("lattice", "cartesian")
    if lattice not in LATTICES:
        raise ParameterError("Geometry", [Problem("lattice", f"allowed {LATTICES}", lattice,
                                                  " | ".join(LATTICES))])
    if lattice == "cartesian":
        return Geometry(**grid)
    box_only = [k for k, off in (("beyond_ghz", False), ("layers", 0)) if grid.get(k, off) != off]
    if box_only:
        raise ParameterError("Geometry", [Problem(
            "lattice", f"the polar lattice is the 2-D GHZ annulus: {', '.join(box_only)} need "
            "the Cartesian lattice (docs/model.md §19)", lattice, '"cartesian" with ' + box_only[0])])
    return PolarGeometry(grid.get("cells_per_kpc", 100.0), grid.get("r_inner_kpc", 6.0),
                         grid.get("r_outer_kpc", 10.0), RotationCurve(**(rotation or {})))


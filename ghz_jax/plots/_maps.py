"""The 2-D map of a snapshot that the figures and the movie draw (docs/model.md §6, §17).

On the paper's plane a snapshot is its own map. A 3-D slab (``Geometry(layers=N_z)``) is shown
one layer at a time, by default the middle one (index ``N_z // 2``, the mid-plane ``z = 0`` for
odd ``N_z``), or as a projection along ``z``: each column shows the highest state of its cells,
so σ = 3 wherever any layer holds a TC, else the most advanced life present (inert columns are
inert in every layer, so stay inert). Plain numpy: nothing here draws.
"""

from __future__ import annotations

import numpy as np

from ..model import INERT, Geometry, PolarGeometry

__all__ = ["PROJECTION", "snapshot_map"]

#: The ``layer`` value of a projection along ``z`` of a slab's snapshot.
PROJECTION = "projection"


def _layer_index(layer, n_layers: int) -> int | str:
    """``layer`` (None, an index or :data:`PROJECTION`) checked against ``n_layers`` layers."""
    if layer is None:
        return n_layers // 2
    if isinstance(layer, str) and layer == PROJECTION:
        return PROJECTION
    if isinstance(layer, (int, np.integer)) and not isinstance(layer, bool) and 0 <= layer < n_layers:
        return int(layer)
    raise ValueError(f"layer must be None (the middle layer), an index 0..{n_layers - 1} or "
                     f"{PROJECTION!r}, got {layer!r}")


def snapshot_map(values: np.ndarray, geometry: Geometry, layer: int | str | None = None,
                 step: int = 0, dt_myr: float = 1.0) -> tuple[np.ndarray, str]:
    """The ``(ny, nx)`` map of one snapshot array and the words naming its layer.

    Args:
        values: ``(ny, nx)`` on the plane or ``(N_z, ny, nx)`` on a slab: a lattice of states σ
            (uint8, 4 = inert) or a bool mask of cells (e.g. a cluster's); ``(N,)`` on the
            polar lattice, drawn at the cells' positions of ``step`` (docs/model.md §19.3).
        geometry: the lattice's geometry (its layer heights name the layer shown).
        layer: on a slab, ``None`` (default) for the middle layer ``N_z // 2``, a layer index
            ``0..N_z-1``, or ``"projection"`` (:data:`PROJECTION`): the maximum over ``z`` of
            each column, i.e. σ = 3 where any of its cells holds a TC, else its highest state
            (for a mask: any of its cells). Must be ``None`` on the plane.
        step, dt_myr: on the polar lattice, the snapshot's step and the step's length (Myr):
            the rotation drawn (:func:`~ghz_jax.analysis.step_of`).

    Returns:
        ``(map, what)``: the ``(ny, nx)`` array (the plane's own, not a copy) and, on a slab,
        e.g. ``"layer 1 of 3 (z = +0 kpc, the mid-plane)"`` or ``"projection of the 3 layers
        (highest σ of each column)"``; ``""`` on the plane.

    Raises:
        ValueError: ``layer`` given for a plane, or not one of the values above.
    """
    values = np.asarray(values)
    if isinstance(geometry, PolarGeometry):
        if layer is not None:
            raise ValueError(f"layer={layer!r} applies to a 3-D slab; this snapshot is polar")
        fill = False if values.dtype == bool else INERT
        return np.append(values, np.asarray(fill, values.dtype))[geometry.raster_index(step, dt_myr)], ""
    if values.ndim == 2:
        if layer is not None:
            raise ValueError(f"layer={layer!r} applies to a 3-D slab; this snapshot is 2-D")
        return values, ""
    n_layers = values.shape[0]
    k = _layer_index(layer, n_layers)
    if k == PROJECTION:
        return values.max(axis=0), f"projection of the {n_layers} layers (highest σ of each column)"
    z = float(geometry.height_kpc[k])
    return values[k], f"layer {k} of {n_layers} (z = {z:+.3g} kpc{', the mid-plane' if z == 0 else ''})"

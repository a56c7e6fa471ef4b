"""Spatial weights of a channel's hazard, e.g. panspermia weighted by stellar density
(docs/model.md §15).

A weight ``w_e(x) ≥ 0`` of element ``e`` multiplies that element's per-step hazard in cell
``x``: ``w · hz`` for an intrinsic element, ``w · n_{k−1} · hz`` for a forced one. A weight is a
constant, the stellar surface density of an exponential disk relative to the solar radius,
``exp(−(r − r_sun)/L)``, or a radial table. The panspermia elements P_012, P_013 and P_014
(:data:`~ghz_jax.model.PANSPERMIA`) are weighted by the stellar density unless a weight is
given for them.

:func:`slot_weights` turns a :class:`Weights` into the per-slot planes the samplers multiply
by (:class:`SlotWeights`); the samplers take them from the :class:`~ghz_jax.model.Galaxy`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import ParameterError, Problem
from ._tensor import PANSPERMIA, parse_element

#: The named weight profile.
STELLAR_DENSITY = "stellar_density"


@dataclass(frozen=True)
class Weights:
    """Per-cell weights of elements' hazards (docs/model.md §15); bad values raise a
    :class:`~ghz_jax.model.ParameterError` (kind ``"Weights"``, param the element).

    Attributes:
        elements: ``((name, weight), ...)`` pairs (a mapping is accepted and sorted), where a
            weight is a number ``≥ 0`` (the same everywhere), ``"stellar_density"``, or a
            radial table ``((r_kpc, w), ...)`` of ≥ 2 rows with increasing radii, linearly
            interpolated and held constant beyond its ends.
        scale_length_kpc: ``L`` of the stellar density ``exp(−(r − r_sun)/L)``, kpc
            (default 2.6).
        r_sun_kpc: the radius where the stellar density weight is 1, kpc (default 8.0).
        outside_ghz: the factor on the weight of every biogenesis element (intrinsic from
            σ = 0, ``P_0j0``) in the active cells outside the GHZ, ``≥ 0`` (default 0: no life
            arises there by itself); acts only on a geometry with ``beyond_ghz``
            (docs/model.md §16).
    """

    elements: tuple = ()
    scale_length_kpc: float = 2.6
    r_sun_kpc: float = 8.0
    outside_ghz: float = 0.0

    def __post_init__(self):
        items = self.elements.items() if isinstance(self.elements, Mapping) else self.elements
        pairs = tuple(sorted((str(k), _frozen(v)) for k, v in items))
        object.__setattr__(self, "elements", pairs)
        problems = [p for name, w in pairs for p in _weight_problems(name, w)]
        for param, v in (("scale_length_kpc", self.scale_length_kpc), ("r_sun_kpc", self.r_sun_kpc)):
            if not (np.isfinite(v) and v > 0):
                problems.append(Problem(param, "must be finite and > 0 (kpc)", v, "finite, > 0"))
        if not (_is_number(self.outside_ghz) and np.isfinite(self.outside_ghz) and self.outside_ghz >= 0):
            problems.append(Problem("outside_ghz", "must be a finite number >= 0", self.outside_ghz,
                                    "finite, >= 0"))
        if problems:
            raise ParameterError("Weights", problems)

    def weight_of(self, name: str):
        """The weight of element ``name``: its own, the stellar density for a panspermia
        element, else ``None`` (unweighted)."""
        own = dict(self.elements).get(name)
        if own is None and name in PANSPERMIA:
            return STELLAR_DENSITY
        return own

    def field(self, name: str, radius_kpc) -> np.ndarray:
        """Float64 weight of element ``name`` at radii ``radius_kpc`` (kpc), any shape."""
        w, r = self.weight_of(name), np.asarray(radius_kpc, float)
        if w is None:
            return np.ones_like(r)
        if w == STELLAR_DENSITY:
            return np.exp(-(r - self.r_sun_kpc) / self.scale_length_kpc)
        if isinstance(w, tuple):
            table = np.asarray(w, float)
            return np.interp(r, table[:, 0], table[:, 1])
        return np.full_like(r, float(w))

    def _outside(self, name: str, geometry) -> bool:
        """Whether ``outside_ghz`` scales element ``name`` on ``geometry``."""
        return bool(geometry.beyond_ghz) and _biogenesis(name) and self.outside_ghz != 1

    def weighted(self, elements, geometry) -> list[str]:
        """The names in ``elements`` whose hazard carries a weight on ``geometry``: those with
        a weight of their own or of panspermia, and with ``beyond_ghz`` the biogenesis
        elements (unless ``outside_ghz`` is 1)."""
        return [e for e in elements if self.weight_of(e) is not None or self._outside(e, geometry)]

    def plane(self, name: str, geometry) -> np.ndarray:
        """Float64 weight of element ``name`` in every cell of ``geometry`` (of its shape; 1 on
        inert cells): :meth:`field` at the cell radii, times ``outside_ghz`` outside the GHZ
        for a biogenesis element on a disk; the stellar density of a slab also falls off with
        height as the slab's vertical profile (docs/model.md §17)."""
        w = self.field(name, geometry.radius_kpc)
        if geometry.layers and self.weight_of(name) == STELLAR_DENSITY:
            w = w * geometry.vertical_profile
        if self._outside(name, geometry):
            w = np.where(geometry.ghz, w, w * self.outside_ghz)
        return np.where(geometry.active, w, 1.0)

    def check(self, elements, timer: bool, beyond_ghz: bool = False) -> None:
        """Raise a :class:`~ghz_jax.model.ParameterError` (kind ``"Weights"``) for a weight of
        an element not in ``elements``, or, under a timer reading (``timer``), for an intrinsic
        element's weight that is not 0 or 1 (a number, or a table of 0s and 1s), and on a
        disk (``beyond_ghz``) for an ``outside_ghz`` other than 0 or 1 when a biogenesis
        element is present. Needs no lattice; :func:`slot_weights` also checks every cell (a
        table's ramp between 0 and 1)."""
        problems = [Problem(name, "has a weight but no timescale in the tensor (add it to "
                            "[tensor.timescales], or tensor.panspermia = true for P_012, P_013, "
                            "P_014)", name, ", ".join(elements), show_value=False)
                    for name, _ in self.elements if name not in elements]
        for name in elements:
            w = self.weight_of(name)
            values = np.asarray(w, float)[:, 1] if isinstance(w, tuple) else [w]
            if (timer and w is not None and parse_element(name)[2] == 0
                    and not all(v in (0, 1) for v in values)):
                problems.append(_timer_problem(name))
        if (timer and beyond_ghz and self.outside_ghz not in (0, 1)
                and any(_biogenesis(name) for name in elements)):
            problems.append(Problem("outside_ghz", "must be 0 or 1 under a timer reading "
                                    "(tensor.waiting): it weights the biogenesis elements, and a "
                                    "timer's law is not a hazard that a weight could scale",
                                    self.outside_ghz, "0 | 1"))
        if problems:
            raise ParameterError("Weights", problems)


def _timer_problem(name: str) -> Problem:
    return Problem(name, "an intrinsic element's weight must be 0 or 1 in every cell under a timer "
                   "reading (tensor.waiting)", None, "0 | 1", show_value=False)


def _biogenesis(name: str) -> bool:
    """Whether ``name`` is intrinsic and leaves σ = 0 (``P_0j0``): life arising by itself."""
    i, _, k = parse_element(name)
    return i == 0 and k == 0


def _frozen(w):
    """A weight as a hashable value: a table as a tuple of row tuples (values kept as given)."""
    if isinstance(w, (list, tuple, np.ndarray)):
        return tuple(tuple(np.asarray(row).tolist()) if np.ndim(row) else row for row in w)
    return w


def _is_number(x) -> bool:
    return isinstance(x, (int, float, np.number)) and not isinstance(x, bool)


def _weight_problems(name: str, w) -> list[Problem]:
    try:
        reset = parse_element(name)[2] == 5
    except ValueError:
        reset = True
    if reset:
        return [Problem(name, "is not the name of a transition element P_ijk (i, j in 0..3, "
                        "k in 0..4)", name, "P_ijk, k in 0..4")]
    if isinstance(w, str):
        ok = w == STELLAR_DENSITY
        return [] if ok else [Problem(name, f"unknown weight profile (allowed {STELLAR_DENSITY!r}, "
                                      "a number >= 0 or a table of [r_kpc, w] rows)", w,
                                      f"{STELLAR_DENSITY!r} | number >= 0 | table")]
    if isinstance(w, tuple):
        good = len(w) >= 2 and all(isinstance(row, tuple) and len(row) == 2
                                   and all(_is_number(x) for x in row) for row in w)
        table = np.asarray(w, float) if good else None
        if not good or not np.all(np.isfinite(table)):
            return [Problem(name, "a weight table needs >= 2 rows [r_kpc, w] of finite numbers",
                            w, "[[r_kpc, w], ...], >= 2 rows", show_value=False)]
        if np.any(np.diff(table[:, 0]) <= 0) or np.any(table[:, 1] < 0):
            return [Problem(name, "a weight table needs strictly increasing radii and weights >= 0",
                            w, "increasing r_kpc, w >= 0", show_value=False)]
        return []
    if not (_is_number(w) and np.isfinite(w) and w >= 0):
        return [Problem(name, "a weight must be a finite number >= 0, "
                        f"{STELLAR_DENSITY!r} or a table", w, "finite, >= 0")]
    return []


class SlotWeights(NamedTuple):
    """The weights of a setting's slots (:func:`slot_weights`).

    Attributes:
        row: ``(5, S)`` numpy int32 (static): the plane of ``fields`` that weights slot ``s``
            of state ``i``, −1 for an unweighted slot (weight 1).
        fields: ``(W, n, n)`` float32 weight planes, one per weighted element.
    """

    row: np.ndarray
    fields: jax.Array

    def planes(self, lattice) -> jax.Array:
        """``(S, n, n)`` float32 weight of each cell's slots in its current state (``lattice``:
        ``(n, n)`` states), by static selects as :func:`~ghz_jax.model.slot_multipliers`."""
        out = []
        for col in self.row.T:
            m = jnp.ones(lattice.shape, jnp.float32)
            for state, r in enumerate(col[:4]):
                if r >= 0:
                    m = jnp.where(lattice == state, self.fields[r], m)
            out.append(m)
        return jnp.stack(out)

    def at(self, state, cell) -> jax.Array:
        """``(..., S)`` float32 weights of the slots of ``state`` in cells ``cell`` (flat
        indices into ``n·n``; both int arrays of one shape), by gathers (few cells)."""
        r = jnp.asarray(self.row)[state]
        flat = self.fields.reshape(self.fields.shape[0], -1)
        return jnp.where(r >= 0, flat[jnp.maximum(r, 0), cell[..., None]], 1.0)


def slot_weights(weights: Weights, geometry, elements, layout, timer: bool) -> SlotWeights | None:
    """The :class:`SlotWeights` of a setting, or ``None`` when no element present is weighted.

    Args:
        weights: the :class:`Weights`.
        geometry: the :class:`~ghz_jax.model.Geometry` (its cell radii, GHZ and disk).
        elements: the tensor's element names.
        layout: its :class:`~ghz_jax.model.Layout`.
        timer: whether intrinsic elements follow a timer reading (docs/model.md §2a), under
            which an intrinsic element's weight must be 0 or 1 in every cell.

    Raises:
        ParameterError: (kind ``"Weights"``) for a weight of an element the tensor lacks, or
            an intrinsic weight other than 0 or 1 under a timer reading (``outside_ghz``
            included).
    """
    weights.check(elements, timer, geometry.beyond_ghz)
    names = weights.weighted(elements, geometry)
    if not names:  # before any lattice-sized array (docs/model.md §12.1)
        return None
    weighted = [elements.index(name) for name in names]
    fields = [weights.plane(name, geometry) for name in names]
    ramps = [elements[e] for e, w in zip(weighted, fields)
             if timer and parse_element(elements[e])[2] == 0 and not np.all((w == 0) | (w == 1))]
    if ramps:
        raise ParameterError("Weights", [_timer_problem(name) for name in ramps])
    plane = {e: p for p, e in enumerate(weighted)}
    row = np.vectorize(lambda e: plane.get(int(e), -1))(layout.element).astype(np.int32)
    return SlotWeights(row, jax.device_put(np.asarray(fields, np.float32)))

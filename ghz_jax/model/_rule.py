"""One synchronous step of the GHZ automaton, exact in distribution (docs/model.md §3, §10).

The step is split, CAX-style, into *perceive* (Moore neighbour counts of the states that force
a transition) and *update* (the competing-hazards rule). :func:`slot_hazards` is the single
statement of the rule's hazards; :func:`sample_exact` draws from it here, and every sampler of
:mod:`ghz_jax.kernels` (:class:`~ghz_jax.kernels.ExactKernel`,
:class:`~ghz_jax.kernels.RelaxedKernel`, and the building blocks of
:class:`~ghz_jax.kernels.ClockKernel`) reuses these functions.

Per cell, the channels leaving its current state ``i`` are laid out in *slots* (see
:class:`Layout`): slot ``s`` of state ``i`` is one element ``P_ijk`` with ``k`` in 0..4. Its
per-step hazard is ``h = hz`` (intrinsic, k = 0) or ``h = n_{k−1} · hz`` (forced, with
``n_{k−1}`` the number of Moore neighbours in state ``k − 1``), since
``−ln(1 − (1 − (1 − p)^n)) = n · (−ln(1 − p))``. ``hz`` is the per-cell hazard drawn from
``τ ± δτ`` when the cell entered ``i`` (spread ``"entry"``), or one value per run / the mean.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._galaxy import INERT, Geometry
from ._polar import PolarGeometry, polar_perceive, polar_tables
from ._tensor import N_STATES, TransitionTensor, draw_tau, hazard_from_tau, parse_element
from ._waiting import age_hazard, is_timer
from ._weights import SlotWeights, slot_weights

#: Rows of the slot tables: states 0..3 and the inert value.
_ROWS = N_STATES + 1


class Layout(NamedTuple):
    """Static channel layout derived from a tensor's elements (numpy, not traced).

    The slot tables of docs/model.md §10 ("Channel layout"). Rows are the states 0–3 and the
    inert value 4; ``S`` is the largest number of elements leaving one state (at least 1).

    Attributes:
        element: ``(5, S)`` int32; ``element[i, s]`` is the index into ``tensor.elements`` of
            slot ``s`` of state ``i`` (−1: none).
        target: ``(5, S)`` int32; the state slot ``s`` of state ``i`` leads to (``i`` itself
            for an empty slot).
        source: ``(5, S)`` int32; 0 for an intrinsic slot, ``1 + c`` for forcing by
            neighbours in state ``counted[c]``.
        counted: the neighbour states counted (those that force something), ascending.
    """

    element: np.ndarray
    target: np.ndarray
    source: np.ndarray
    counted: tuple[int, ...]

    @property
    def n_slots(self) -> int:
        """``S``, the number of slots per state."""
        return self.element.shape[1]

    @property
    def intrinsic(self) -> np.ndarray:
        """``(5, S)`` bool, the slots that hold an intrinsic (k = 0) element."""
        return (self.source == 0) & (self.element >= 0)


def layout(tensor: TransitionTensor) -> Layout:
    """The static :class:`~ghz_jax.model.Layout` of a tensor's element set.

    ``tensor`` may be a tensor or its :class:`~ghz_jax.model.TensorStructure`; each state's
    elements take its slots in the order of ``tensor.elements``."""
    ijk = [parse_element(n) for n in tensor.elements]
    counted = tuple(sorted({k - 1 for _, _, k in ijk if k > 0}))
    per_state = [[a for a, (i, _, _) in enumerate(ijk) if i == s] for s in range(N_STATES)]
    n_slots = max([len(p) for p in per_state] + [1])
    element = -np.ones((_ROWS, n_slots), np.int32)
    target = np.tile(np.arange(_ROWS, dtype=np.int32)[:, None], (1, n_slots))
    source = np.zeros((_ROWS, n_slots), np.int32)
    for s, elems in enumerate(per_state):
        for slot, a in enumerate(elems):
            _, j, k = ijk[a]
            element[s, slot], target[s, slot] = a, j
            source[s, slot] = 0 if k == 0 else 1 + counted.index(k - 1)
    return Layout(element, target, source, counted)


def setting_weights(galaxy, structure) -> SlotWeights | None:
    """The :class:`~ghz_jax.model.SlotWeights` of ``galaxy.weights`` for a tensor (or its
    :class:`~ghz_jax.model.TensorStructure`), ``None`` when no element of it is weighted
    (docs/model.md §15). Every sampler takes its weights from here."""
    return slot_weights(galaxy.weights, galaxy.geometry, tuple(structure.elements),
                        layout(structure), is_timer(structure.waiting))


# ----------------------------------------------------------------------------- perceive
def perceive(lattice: jax.Array, counted: tuple[int, ...]) -> jax.Array:
    """``(len(counted), *shape)`` uint8 Moore-neighbour counts of each state in ``counted``.

    ``lattice`` is ``(n, n)`` (8 neighbours) or a slab's ``(N_z, n, n)`` (26, docs/model.md
    §17). Inert cells never equal a live state and the box edge contributes zeros, so cells
    outside the annulus never count as neighbours (docs/model.md §1). The box sum is taken
    separably (rows, then columns, then layers) minus the centre, with zero-filled shifts
    rather than a padded copy (about twice as fast on CPU)."""
    out = [_box_sum((lattice == state).astype(jnp.uint8)) for state in counted]
    return jnp.stack(out) if out else jnp.zeros((0,) + lattice.shape, jnp.uint8)


def make_perceive(galaxy):
    """Factory: the setting's ``perceive_fn(lattice, counted, t) → counts`` at step ``t``.

    :func:`perceive` on the Cartesian lattice (``t`` unused); on the polar lattice the
    neighbours of the rotated positions of step ``t`` (docs/model.md §19.1)."""
    if isinstance(galaxy.geometry, PolarGeometry):
        pt = polar_tables(galaxy.geometry, galaxy.dt_myr)
        return lambda lattice, counted, t: polar_perceive(pt, lattice, counted, t)
    return lambda lattice, counted, t: perceive(lattice, counted)


def perceive_onehot(onehot: jax.Array, counted: tuple[int, ...]) -> jax.Array:
    """``(len(counted), n, n)`` float neighbour counts from a one-hot (or relaxed) lattice.

    ``onehot`` is ``(4, n, n)``, zero on inert cells: :func:`perceive` by the same box sum,
    differentiable, for the relaxed sampler of :class:`~ghz_jax.kernels.RelaxedKernel`."""
    out = [_box_sum(onehot[state]) for state in counted]
    return jnp.stack(out) if out else jnp.zeros((0,) + onehot.shape[1:], onehot.dtype)


def _box_sum(eq):
    """The Moore box sum minus the centre: 3 × 3 over the last two axes, and 3 × 3 × 3 with
    the layers of a slab (docs/model.md §17); the plane's sums in the plane's order."""
    box = eq
    for axis in range(eq.ndim - 1, -1, -1):
        box = _shift_sum(box, axis)
    return box - eq


def _shift_sum(a, axis: int):
    """``a`` plus its two zero-filled shifts by one cell along ``axis``."""
    edge = list(a.shape)
    edge[axis] = 1
    z = jnp.zeros(edge, a.dtype)
    head = jax.lax.slice_in_dim(a, 1, a.shape[axis], axis=axis)
    tail = jax.lax.slice_in_dim(a, 0, a.shape[axis] - 1, axis=axis)
    return a + jnp.concatenate([head, z], axis) + jnp.concatenate([z, tail], axis)


# ----------------------------------------------------------------------------- update rule
def slot_multipliers(lattice, counts, source, base: float = 1.0) -> jax.Array:
    """The multiplier of each slot's per-unit hazard (docs/model.md §3 step 2).

    ``base`` for intrinsic slots, the neighbour count ``n_{k−1}`` for forced ones. Built from
    static selects on the state rather than per-cell gathers, which are slow on CPU.

    Args:
        lattice: ``(n, n)`` uint8 states (4 = inert).
        counts: ``(len(counted), n, n)`` neighbour counts from :func:`perceive` (or
            :func:`perceive_onehot`).
        source: the static ``(5, S)`` table :attr:`Layout.source` (0: intrinsic, ``1 + c``:
            count ``c`` of ``counts``).
        base: the multiplier of intrinsic slots (and of slots of inert cells), default 1.

    Returns:
        ``(S, n, n)`` float32 multipliers.
    """
    out = []
    for col in np.asarray(source).T:
        m = jnp.full(lattice.shape, base, jnp.float32)
        for state, c in enumerate(col[:N_STATES]):
            if c > 0:
                m = jnp.where(lattice == state, counts[c - 1].astype(jnp.float32), m)
        out.append(m)
    return jnp.stack(out)


def slot_hazards(lattice, hz, counts, lay: Layout, habitable,
                 weights: SlotWeights | None = None) -> jax.Array:
    """Per-step hazards of each cell's channels (docs/model.md §3 steps 2–4, §15).

    The single statement of the rule's hazards: ``hz`` for an intrinsic slot, ``n_{k−1} · hz``
    for a forced one, each times the slot's weight in the cell, and 0 before the cell's onset.

    Args:
        lattice: ``(n, n)`` uint8 states (4 = inert).
        hz: ``(S, n, n)`` per-unit hazards of the current state's slots, per step (1 Myr);
            ``inf`` for a certain transition.
        counts: ``(len(lay.counted), n, n)`` neighbour counts from :func:`perceive`.
        lay: the tensor's :class:`Layout`.
        habitable: ``(n, n)`` bool, False before a cell's onset (docs/model.md §4).
        weights: the setting's :class:`~ghz_jax.model.SlotWeights` (:func:`setting_weights`),
            ``None`` for none.

    Returns:
        ``(S, n, n)`` float32 hazards per step, 0 for empty or switched-off slots.
    """
    mult = slot_multipliers(lattice, counts, lay.source)
    if weights is not None:
        mult = mult * weights.planes(lattice)
    # where, not a product: a certain transition has hz = inf, and inf * 0 would be NaN.
    return jnp.where((mult > 0) & habitable, hz * mult, 0.0)


def pick_slot(cum, w, axis: int):
    """Inverse CDF: the index of the interval of ``cum`` that holds ``w``.

    Every sampler picks slots and reset outcomes with this one function.

    Args:
        cum: cumulative weights along ``axis``.
        w: the values to place, of the shape of ``cum`` without ``axis``.
        axis: the axis of the weights.

    Returns:
        int32 indices, of the shape of ``w``: the number of entries of ``cum[:-1]`` that are
        ``<= w``, so the last interval absorbs the rest.
    """
    head = jax.lax.slice_in_dim(cum, 0, cum.shape[axis] - 1, axis=axis)
    return jnp.sum(head <= jnp.expand_dims(w, axis), axis=axis)


def below(w, total):
    """``w`` clamped below ``total`` (to the largest float under it).

    So rounding never picks a trailing slot of zero weight."""
    return jnp.minimum(w, jnp.nextafter(total, 0.0))


def sample_exact(u, h):
    """Competing hazards with one uniform per cell (docs/model.md §3 step 3).

    The cell leaves with probability ``1 − e^{−H}``, ``H = Σ h``, to slot ``s`` with
    probability ``h_s / H``: ``u < 1 − e^{−H}`` decides, and ``u`` rescaled to ``[0, H)``
    picks the slot. ``h``: ``(S, n, n)``. Returns ``(moved, slot)``, both ``(n, n)``."""
    cum = jnp.cumsum(h, axis=0)
    H = cum[-1]
    q = -jnp.expm1(-H)
    moved = u < q
    return moved, pick_slot(cum, below(u / jnp.where(q > 0, q, 1.0) * H, H), axis=0)


def categorical_from_rows(u, rows, index):
    """Draw ``j ~ rows[index]`` with uniforms ``u`` (inverse CDF, last column absorbs rounding).

    Args:
        u: uniforms in ``[0, 1)``, one per draw, e.g. ``(n, n)``.
        rows: ``(..., 5)`` probability rows, e.g. the ``(5, 5)`` :func:`reset_rows`.
        index: the row of each draw: a state (int) or an array broadcasting with ``u``.

    Returns:
        int32 target states, of the shape of ``u``.
    """
    return pick_slot(jnp.cumsum(rows, axis=-1)[index], u, axis=-1)


def reset_rows(tensor: TransitionTensor) -> jax.Array:
    """``(5, 5)`` float32 response to a hit, ``P[i, :, 5]`` with "stay" filled in.

    Inert stays inert (docs/model.md §3 step 1, §5)."""
    rows = jnp.zeros((_ROWS, _ROWS)).at[:N_STATES, :N_STATES].set(tensor.reset_matrix())
    return rows.at[INERT, INERT].set(1.0)


# ----------------------------------------------------------------------------- spreads
def sojourn_hazards(tensor: TransitionTensor, elem, u_cell=None, u_run=None) -> jax.Array:
    """Per-unit hazards of elements for a sojourn that starts now, by the tensor's spread.

    τ is drawn uniformly on ``[τ − δτ, τ + δτ]`` (clipped below at ``dt``) from ``u_cell``
    (spread ``"entry"``) or from the run's ``u_run`` (spread ``"run"``), or is the mean τ
    (``"none"``), docs/model.md §2. The one statement of the per-entry draw, used by every
    sampler.

    Args:
        tensor: the transition tensor (its timescales in Myr, spread and conversion).
        elem: int indices into ``tensor.elements``, any shape; −1 for none (hazard 0).
        u_cell: uniforms of the shape of ``elem`` (spread ``"entry"`` only).
        u_run: ``(n_elements,)`` uniforms of the run (spread ``"run"`` only).

    Returns:
        Float hazards per step (1 Myr) per unit of multiplier, of the shape of ``elem``.
    """
    e = jnp.maximum(elem, 0)
    tau = tensor.tau_myr[e]
    if tensor.spread == "entry":
        tau = draw_tau(tau, tensor.dtau_myr[e], u_cell)
    elif tensor.spread == "run":
        tau = draw_tau(tau, tensor.dtau_myr[e], u_run[e])
    return jnp.where(elem >= 0, hazard_from_tau(tau, tensor.conversion), 0.0)


def slot_elements(lay: Layout, lattice) -> jax.Array:
    """``(S, n, n)`` element index of each cell's slots in its current state (−1: none)."""
    return jnp.moveaxis(jnp.asarray(lay.element)[lattice.astype(jnp.int32)], -1, 0)


def timer_hazards(tensor: TransitionTensor, lay: Layout, lattice, age, hz) -> jax.Array:
    """``hz`` with the intrinsic slots' hazards replaced by their timers' (docs/model.md §2a).

    Under a timer reading (``tensor.waiting`` ``"uniform"`` or ``"gamma"``) an intrinsic slot's
    per-step hazard is ``H(a) = −ln(S(a + 1) / S(a))`` at the cell's clock age ``a``.

    Args:
        tensor: the transition tensor (its ``waiting``, τ and δτ of each element, Myr).
        lay: its :class:`Layout`.
        lattice: ``(n, n)`` uint8 states.
        age: ``(n, n)`` int32 clock ages, steps (Myr) since entry with the channels on.
        hz: ``(S, n, n)`` per-unit hazards of the current slots (the forced ones are kept).

    Returns:
        ``(S, n, n)`` float32 per-unit hazards per step.
    """
    intrinsic = jnp.asarray(lay.intrinsic)[lattice.astype(jnp.int32)]
    e = jnp.maximum(slot_elements(lay, lattice), 0)
    h = age_hazard(tensor.waiting, tensor.tau_myr[e], tensor.dtau_myr[e], age[None])
    return jnp.where(jnp.moveaxis(intrinsic, -1, 0), h, hz)


def entry_hazards(tensor: TransitionTensor, lay: Layout, lattice, u) -> jax.Array:
    """Per-unit hazards freshly drawn for cells entering their current state (spread ``"entry"``).

    Args:
        tensor: the transition tensor.
        lay: its :class:`Layout`.
        lattice: ``(n, n)`` uint8 states the cells have entered.
        u: ``(S, n, n)`` uniforms.

    Returns:
        ``(S, n, n)`` hazards per step (1 Myr) per unit of multiplier, 0 for empty slots.
    """
    return sojourn_hazards(tensor, slot_elements(lay, lattice), u_cell=u)


def table_hazards(tensor: TransitionTensor, lay: Layout, u_elements) -> jax.Array:
    """Per-unit hazard of each state's slots, shared by all cells of a run.

    Args:
        tensor: the transition tensor, spread ``"run"`` or ``"none"``.
        lay: its :class:`Layout`.
        u_elements: ``(n_elements,)`` uniforms of the run (spread ``"run"``); unused for
            ``"none"``, which gives the means.

    Returns:
        ``(5, S)`` hazards per step (1 Myr) per unit of multiplier, 0 for empty slots.
    """
    return sojourn_hazards(tensor, jnp.asarray(lay.element), u_run=u_elements)


def initial_lattice(geometry: Geometry) -> jax.Array:
    """``(n, n)`` uint8 lattice at t = 0: σ = 0 on active cells, ``INERT`` elsewhere.

    The initial state of docs/model.md §1."""
    return jnp.where(jnp.asarray(geometry.active), 0, INERT).astype(jnp.uint8)


def census(lattice) -> jax.Array:
    """``(4,)`` int32 counts ``M_σ`` of active cells in each state (docs/model.md §6)."""
    return jnp.stack([jnp.sum(lattice == s, dtype=jnp.int32) for s in range(N_STATES)])


def region_census(geometry: Geometry):
    """``(ghz_counts, outer_counts)``: functions ``lattice (n, n) → (4,)`` int32 ``M_σ`` of the
    GHZ and of the active cells outside it (docs/model.md §16). Without ``beyond_ghz`` every
    active cell is the GHZ's: :func:`census` and ``None``."""
    if not geometry.beyond_ghz:
        return census, None
    ghz, outer = jax.device_put(geometry.ghz), jax.device_put(geometry.outer)
    return (lambda lattice: census(jnp.where(ghz, lattice, INERT)),
            lambda lattice: census(jnp.where(outer, lattice, INERT)))


def tc_age(state, t) -> jax.Array:
    """``(n, n)`` int32 TC age at step ``t``, −1 where σ ≠ 3 (docs/model.md §6).

    The age is in steps (Myr) since the cell entered σ = 3; ``state`` has the fields
    ``lattice`` and ``entered``."""
    return jnp.where(state.lattice == 3, t - state.entered, -1)

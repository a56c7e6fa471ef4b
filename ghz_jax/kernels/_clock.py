"""The fast exact kernel: per-cell hazard clocks with random numbers drawn only at events.

Same distribution as the reference step of :class:`~ghz_jax.kernels.ExactKernel`
(docs/model.md §3; this construction is §10.2), by the standard construction of competing
hazards in continuous time with hazards constant within each 1-Myr step:

* **Intrinsic clock.** During a sojourn in state ``i`` the intrinsic hazard ``H_i`` of a cell is
  constant (its timescales are drawn on entry, §2). On entry at time ``t₀`` the kernel draws
  ``E ~ Exp(1)`` and schedules the event at continuous time
  ``t_int = max(t₀, t_hab) + E / H_i``, with its target ``j`` chosen ∝ ``h_ij``. The cell
  leaves in step ``floor(t_int)``; the per-step leaving probability is ``1 − e^{−H_i}`` as in
  the reference step, and no random number is needed in between.
* **Forced clock.** The forced hazard ``F(t) = Σ n_{k−1}(t) · h_ijk`` changes with the
  neighbours, so it is accumulated: ``r ← r − F(t)`` from ``r = Exp(1)``; the clock fires in the
  step where ``r`` crosses 0, to a forced channel ∝ its hazard in that step.
* **Both in one step.** The earlier crossing wins (intrinsic at ``t_int − t``, forced at
  ``r / F``), which is the competing-hazards split ``h_c / H`` of §3.
* **Resets.** A hit applies ``P[i, :, 5]`` and nothing else (§3 step 1). If the state stays,
  the step is excluded from the cell's clock time: ``r`` is not decremented and ``t_int``
  moves one step later (for a habitable cell), which is exact by memorylessness.
* **Timers.** Under a timer reading (``tensor.waiting``, §2a) each intrinsic channel draws its
  duration ``T`` on entry; the cell's intrinsic event is the earliest of them, placed within
  its step as the reference step's constant per-step hazard would place it
  (:func:`~ghz_jax.model.event_time`). A hit that keeps the state pauses the clock as above,
  which is the definition of the clock age there.

Per step the dense work is the Moore count, the forced-hazard update and two comparisons;
event cells (typically < 1 % of the lattice) are compacted into fixed-size buffers, processed
in rounds, and draw their uniforms from ``fold_in(step_key, cell index)`` so
that results do not depend on the buffer size or on the order of processing.

Every piece is a module-level function over a static :class:`ClockTables` (built once per
setting by :func:`clock_tables`), so each can be tested alone; :class:`ClockKernel` wires
them into a :class:`~ghz_jax.kernels.Model`. With ``ClockKernel(record=True)`` the event
rounds also keep a :class:`CellRecord` of how each cell's state arose (docs/model.md §7.1).
"""

from __future__ import annotations

from typing import Callable, ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..model import (
    INIT_ENTRY,
    INIT_ONSET,
    INIT_RUN_SPREAD,
    INIT_SOJOURN,
    N_STATES,
    STEP_HITS,
    STEP_SOJOURN,
    STEP_UNIFORM,
    Galaxy,
    Resets,
    SlotWeights,
    TensorStructure,
    TransitionTensor,
    below,
    categorical_from_rows,
    draw_duration,
    event_time,
    init_key,
    initial_lattice,
    is_timer,
    layout,
    make_hit_fn,
    make_hit_indices,
    PolarGeometry,
    PolarTables,
    perceive,
    pick_slot,
    polar_neighbours,
    polar_perceive,
    polar_tables,
    reset_rows,
    setting_weights,
    slot_multipliers,
    sojourn_hazards,
    step_key,
    stream,
)
from ._base import Kernel, Model
from ._compact import in_rounds, pack, select

#: Bits of the per-cell flag byte of a step: a reset hit (bit 6); the forcing-neighbour count
#: (bits 0–4, fast path: up to 26 neighbours in a slab).
HIT_BIT, COUNT_MASK = 64, 31

#: How a cell entered its current state (:attr:`CellRecord.how`, docs/model.md §7.1): never
#: changed since t = 0; an intrinsic channel (k = 0); a forced channel (k = 1..4); a reset hit.
ORIGIN_INITIAL, ORIGIN_INTRINSIC, ORIGIN_FORCED, ORIGIN_RESET = 0, 1, 2, 3
#: :attr:`CellRecord.tc_left` of a cell that never held a TC: a step long before any run.
NEVER = -(2**30)


class CellRecord(NamedTuple):
    """How each cell's current state arose (docs/model.md §7.1), kept with ``record=True``.

    Updated only when a cell changes state; it draws no random numbers, so the lattice and the
    clocks are bitwise those of a run without it. Steps follow the convention of
    :attr:`ClockState.entered`: a transition in step ``t`` happens at ``t + 1``.

    Attributes:
        how: ``(n, n)`` uint8 how the current state was entered: :data:`ORIGIN_INITIAL` (the
            state of t = 0, never changed), :data:`ORIGIN_INTRINSIC`, :data:`ORIGIN_FORCED`
            or :data:`ORIGIN_RESET` (a hit changed the state).
        came_from: ``(n, n)`` uint8 the state before the last change (the current state if
            never changed; 4 on inert cells).
        prev_entered: ``(n, n)`` int32 step at which that previous state had been entered, so
            the previous sojourn lasted ``entered − prev_entered`` steps (Myr); 0 if never
            changed.
        tc_left: ``(n, n)`` int32 the last step at which the cell left σ = 3; :data:`NEVER`
            if it never held a TC.
    """

    how: jax.Array
    came_from: jax.Array
    prev_entered: jax.Array
    tc_left: jax.Array


class ClockState(NamedTuple):
    """Per-run state of the clock kernel (a pytree).

    Attributes:
        lattice: ``(n, n)`` uint8 states, 4 = inert.
        t_int: ``(n, n)`` float32 continuous time (steps, Myr) of the scheduled intrinsic
            event (inf: none).
        j_int: ``(n, n)`` uint8 the scheduled intrinsic event's target state.
        r_f: ``(n, n)`` float32 remaining forced threshold (in neighbour-steps, ``E / h``, when
            every state has at most one forced slot).
        hz_f: ``(F, n, n)`` float32 per-unit hazards of the current state's forced slots;
            ``(0, n, n)`` when every state has at most one forced slot (the hazard is then in
            ``r_f`` and not needed per step).
        entered: ``(n, n)`` int32 step of the last entry.
        t_hab: ``(n, n)`` int32 onset step.
        census: ``(4,)`` int32 ``M_σ`` of the GHZ, kept up to date by the event rounds; on a
            colonizable disk ``(8,)``, the GHZ's then the outer region's (docs/model.md §16).
        u_run: ``(n_elements,)`` float32 the per-run spread uniforms (spread ``"run"``).
        record: the :class:`CellRecord` (``ClockKernel(record=True)``), or ``None`` (an
            empty pytree node: no leaves).
    """

    lattice: jax.Array
    t_int: jax.Array
    j_int: jax.Array
    r_f: jax.Array
    hz_f: jax.Array
    entered: jax.Array
    t_hab: jax.Array
    census: jax.Array
    u_run: jax.Array
    record: CellRecord | None = None


class ClockTables(NamedTuple):
    """Static tables of the clock kernel for one setting.

    Built by :func:`~ghz_jax.kernels.clock_tables`.

    Attributes:
        n: the box side, cells.
        shape: the lattice's shape, ``(n, n)`` or a slab's ``(N_z, n, n)``.
        N: the box's cells (also the sentinel index).
        S: slots per state.
        K: event cells per round.
        K_f: forcing cells per round.
        element: the layout's ``(5, S)`` int32 element table.
        target: the layout's ``(5, S)`` int32 target table.
        intrinsic: ``(5, S)`` bool, the intrinsic slots.
        f_slot: ``(5, F)`` int32, the layout slot of each forced slot.
        f_ok: ``(5, F)`` bool, whether the forced slot exists.
        f_count: ``(5, F)`` int32, the index into ``counted`` of its forcing state.
        f_source: ``(5, F)`` numpy int table of the forced slots in the form of
            :attr:`~ghz_jax.model.Layout.source`.
        counted: the forcing states.
        scaled: at most one forced slot per state (thresholds in neighbour-steps).
        sparse_forced: forcing by one state only (forced clocks advanced around the forcing
            cells).
        gate_onset: σ = 0 has a forced channel (gated by the onset).
        hit_indices: the correlated reset sampler (:func:`~ghz_jax.model.make_hit_indices`),
            or ``None``.
        hit_mask: the independent per-cell coin flips (:func:`~ghz_jax.model.make_hit_fn`),
            or ``None``.
        weights: the setting's :class:`~ghz_jax.model.SlotWeights` (docs/model.md §15), folded
            into each sojourn's hazards on entry; ``None`` for none.
        outer: ``(N,)`` bool, the active cells outside the GHZ on a colonizable disk
            (docs/model.md §16), whose transitions count in the second half of the census;
            ``None`` without one.
        polar: the neighbour tables of a polar lattice (docs/model.md §19), whose
            neighbours follow the rotation; ``None`` on the Cartesian lattice.
    """

    n: int
    shape: tuple[int, ...]
    N: int
    S: int
    K: int
    K_f: int
    element: jax.Array
    target: jax.Array
    intrinsic: jax.Array
    f_slot: jax.Array
    f_ok: jax.Array
    f_count: jax.Array
    f_source: np.ndarray
    counted: tuple[int, ...]
    scaled: bool
    sparse_forced: bool
    gate_onset: bool
    hit_indices: Callable | None
    hit_mask: Callable | None
    weights: SlotWeights | None
    outer: jax.Array | None
    polar: PolarTables | None = None


# ----------------------------------------------------------------------------- tables
def event_capacity(V0: int) -> int:
    """Buffer size of one round of event cells, a deterministic function of the lattice.

    ``max(512, 2^ceil(log2(V0/512)))``: ≈ 0.2 % of the active cells, a power of two ≥ 512
    (docs/model.md §10.2). Busier steps take extra rounds, and
    the last cells of a step go in rounds of a quarter of it."""
    return int(max(512, 2 ** int(np.ceil(np.log2(max(V0, 1) / 512)))))


def clock_tables(galaxy: Galaxy, resets: Resets, structure: TensorStructure,
                 capacity: int | None = None) -> ClockTables:
    """The static tables of a setting.

    Args:
        galaxy: the lattice, time axis and onsets (docs/model.md §1, §4).
        resets: the reset events (docs/model.md §5).
        structure: a tensor or its :class:`~ghz_jax.model.TensorStructure`.
        capacity: event cells per round (default :func:`~ghz_jax.kernels.event_capacity`;
            results do not depend on it). Forcing cells go in rounds of twice that.

    Returns:
        The :class:`~ghz_jax.kernels.ClockTables`.
    """
    lay = layout(structure)
    geo = galaxy.geometry
    K = event_capacity(galaxy.geometry.n_active) if capacity is None else capacity
    forced = _forced(lay)
    Fn = forced_slots(lay)
    f_slot = np.zeros((5, Fn), np.int32)  # main-layout slot of each forced slot
    f_ok = np.zeros((5, Fn), bool)
    for i, fs in enumerate(forced):
        f_slot[i, : len(fs)], f_ok[i, : len(fs)] = fs, True
    f_source = np.where(f_ok, np.take_along_axis(lay.source, f_slot, 1), 0)  # as Layout.source
    scaled = Fn == 1  # at most one forced slot per state: thresholds kept in neighbour-steps
    correlated = resets.correlated
    # device_put, not jnp.asarray: in JAX 0.10 the latter runs a small compiled program per
    # array, milliseconds of every process start.
    polar = polar_tables(geo, galaxy.dt_myr) if isinstance(geo, PolarGeometry) else None
    return ClockTables(
        n=0 if polar is not None else geo.n, shape=geo.shape, N=geo.n_cells, S=lay.n_slots, K=K,
        K_f=2 * K,  # forcing cells per round: TCs number up to a few % of the cells late on
        element=jax.device_put(lay.element), target=jax.device_put(lay.target),
        intrinsic=jax.device_put(lay.intrinsic),
        f_slot=jax.device_put(f_slot), f_ok=jax.device_put(f_ok),
        f_count=jax.device_put(np.maximum(f_source - 1, 0)), f_source=f_source,
        counted=lay.counted, scaled=scaled, sparse_forced=scaled and len(lay.counted) == 1,
        gate_onset=bool(f_ok[0].any()),  # only σ = 0 cells can be before their onset
        hit_indices=make_hit_indices(resets, galaxy) if correlated else None,
        hit_mask=None if correlated else make_hit_fn(resets, galaxy),
        weights=setting_weights(galaxy, structure),
        outer=jax.device_put(galaxy.geometry.outer.ravel()) if galaxy.geometry.beyond_ghz else None,
        polar=polar,
    )


def _forced(lay) -> list[np.ndarray]:
    """Per state (5), the layout slots of its forced channels."""
    return [np.flatnonzero((lay.source[i] > 0) & (lay.element[i] >= 0)) for i in range(5)]


def forced_slots(lay) -> int:
    """``F``: the most forced slots of any state, at least 1 (``hz_f`` holds ``F`` planes
    unless ``F = 1``)."""
    return max([len(f) for f in _forced(lay)] + [1])


# ----------------------------------------------------------------------------- clocks
def n_uniforms(tb: ClockTables, tensor: TransitionTensor) -> int:
    """Uniforms :func:`enter` takes per cell: ``3 + S``, and ``S`` more under a timer reading."""
    return 3 + tb.S * (2 if is_timer(tensor.waiting) else 1)


def earliest_timer(tb: ClockTables, tensor: TransitionTensor, state, u_dur, w, keys, on):
    """The first of the intrinsic timers of cells entering ``state`` (docs/model.md §2a).

    ``u_dur``, ``w``: (..., S) uniforms for the ``"uniform"`` durations and the positions in
    the step; ``keys``: (..., 2) per-cell keys for the ``"gamma"`` durations; ``on``: (..., S)
    bool, the slots whose weight is not 0 (§15). Returns the clock age of the event (steps,
    inf: none) and its target state."""
    e = jnp.maximum(tb.element[state], 0)
    tau = jnp.where(tb.intrinsic[state] & on, tensor.tau_myr[e], jnp.inf)
    dtau = tensor.dtau_myr[e]
    if tensor.waiting == "gamma":
        lead, S = tau.shape[:-1], tau.shape[-1]
        one = jax.vmap(lambda k, a, b: draw_duration("gamma", a, b, None, k))
        dur = one(keys.reshape(-1, keys.shape[-1]), tau.reshape(-1, S), dtau.reshape(-1, S))
        dur = dur.reshape(lead + (S,))
    else:
        dur = draw_duration(tensor.waiting, tau, dtau, u_dur, None)
    ev = event_time(tensor.waiting, tau, dtau, dur, w)
    slot = jnp.argmin(ev, axis=-1)
    return jnp.min(ev, axis=-1), jnp.take_along_axis(tb.target[state], slot[..., None], -1)[..., 0]


def enter(tb: ClockTables, tensor: TransitionTensor, state, cell, t_start, t_hab, u, u_run,
          keys=None):
    """Clocks of cells entering ``state`` at time ``t_start`` (vectorised over cells).

    ``cell``: the cells' flat indices (for their weights, §15), of the shape of ``state``.
    ``u``: (..., :func:`n_uniforms`) uniforms: E_int, intrinsic slot, E_f, then one per slot
    (the spread; a timer's ``"uniform"`` duration), then under a timer reading one per slot for
    the position in the step. ``keys``: (..., 2) per-cell keys, under ``waiting = "gamma"``.
    Returns ``t_int, j_int, r_f, hz_f`` (hz_f: (..., F))."""
    elem = tb.element[state]  # (..., S)
    h = sojourn_hazards(tensor, elem, u_cell=u[..., 3:3 + tb.S], u_run=u_run)
    on = True
    if tb.weights is not None:
        w = tb.weights.at(state, cell)
        # where, not a product: a certain transition has h = inf, and inf * 0 would be NaN.
        h, on = jnp.where(w > 0, h * w, 0.0), w > 0
    start = jnp.maximum(t_start, t_hab).astype(jnp.float32)
    if is_timer(tensor.waiting):
        age, j_int = earliest_timer(tb, tensor, state, u[..., 3:3 + tb.S], u[..., 3 + tb.S:], keys,
                                    on)
        t_int = start + age
    else:
        h_int = jnp.where(tb.intrinsic[state], h, 0.0)
        cum = jnp.cumsum(h_int, axis=-1)
        H = cum[..., -1]
        e_int = -jnp.log1p(-u[..., 0])
        t_int = jnp.where(H > 0, start + e_int / jnp.where(H > 0, H, 1.0), jnp.inf)
        slot = pick_slot(cum, below(u[..., 1] * H, H), axis=-1)
        j_int = jnp.take_along_axis(tb.target[state], slot[..., None], -1)[..., 0]
    hz_f = jnp.where(tb.f_ok[state], jnp.take_along_axis(h, tb.f_slot[state], -1), 0.0)
    # Strictly positive (also for a certain transition, h = inf), so that "r ≤ 0" alone
    # says a clock crossed.
    tiny = jnp.finfo(jnp.float32).tiny
    r_f = jnp.maximum(-jnp.log1p(-u[..., 2]), tiny)
    if tb.scaled:
        h_f = hz_f[..., 0]
        r_f = jnp.where(h_f > 0, jnp.maximum(r_f / jnp.where(h_f > 0, h_f, 1.0), tiny), jnp.inf)
    return t_int, j_int.astype(jnp.uint8), r_f, hz_f


def init_record(lattice) -> CellRecord:
    """The :class:`CellRecord` at t = 0 of the ``(n, n)`` uint8 initial ``lattice``."""
    zeros = jnp.zeros(lattice.shape, jnp.int32)
    return CellRecord(how=jnp.full(lattice.shape, ORIGIN_INITIAL, jnp.uint8), came_from=lattice,
                      prev_entered=zeros, tc_left=jnp.full(lattice.shape, NEVER, jnp.int32))


def init_clock(tb: ClockTables, galaxy: Galaxy, run_key, tensor: TransitionTensor,
               record: bool = False) -> ClockState:
    """A run's clock state at t = 0 (the keys of docs/model.md §11).

    With ``record`` the state carries the :class:`CellRecord` of t = 0 (no random numbers)."""
    k = init_key(run_key)
    shape = galaxy.geometry.shape
    lattice = initial_lattice(galaxy.geometry)
    t_hab = galaxy.onset_sampler()(stream(k, INIT_ONSET))
    u_run = jax.random.uniform(stream(k, INIT_RUN_SPREAD), (len(tensor.elements),))
    # Drawn flat, then reshaped: the same numbers (a key's bits follow the flat index), and
    # 1.5x faster on the CPU than with the small trailing axis (0.45 -> 0.31 s at R = 100).
    n_u = n_uniforms(tb, tensor)
    u = jax.random.uniform(stream(k, INIT_ENTRY), (tb.N * n_u,)).reshape(shape + (n_u,))
    keys, cells = None, jnp.arange(tb.N, dtype=jnp.int32)
    if tensor.waiting == "gamma":
        keys = jax.vmap(jax.random.fold_in, (None, 0))(stream(k, INIT_SOJOURN), cells)
        keys = keys.reshape(shape + keys.shape[-1:])
    cells = cells.reshape(shape)
    t_int, j_int, r_f, hz_f = enter(tb, tensor, lattice.astype(jnp.int32), cells, 0, t_hab, u,
                                    u_run, keys)
    hz_f = jnp.zeros((0,) + shape, jnp.float32) if tb.scaled else jnp.moveaxis(hz_f, -1, 0)
    # Known without counting (counting a constant lattice makes XLA constant-fold it slowly).
    geo = galaxy.geometry
    counts = jnp.array([geo.V0, 0, 0, 0] + ([geo.V_outer, 0, 0, 0] if geo.beyond_ghz else []),
                       jnp.int32)
    return ClockState(lattice, t_int, j_int, r_f, hz_f, jnp.zeros(shape, jnp.int32), t_hab,
                      counts, u_run, init_record(lattice) if record else None)


# ----------------------------------------------------------------------------- forced clocks
def moore_offsets(ndim: int) -> np.ndarray:
    """``(ndim, 3^ndim − 1)`` int offsets of the Moore neighbourhood (8 on the plane, 26 in a
    slab, docs/model.md §17), in row-major order."""
    grid = np.stack(np.meshgrid(*[(-1, 0, 1)] * ndim, indexing="ij"), -1).reshape(-1, ndim)
    return grid[np.any(grid != 0, axis=1)].T


def neighbours(tb: ClockTables, idx, t):
    """(K,) flat indices (sentinel N) → (MK,) their M Moore neighbours (sentinel N off the box;
    M = 8, or 26 in a slab), or on a polar lattice the M candidates of step ``t``
    (:func:`~ghz_jax.model.polar_neighbours`)."""
    if tb.polar is not None:
        return polar_neighbours(tb.polar, idx, t).ravel()
    n, N = tb.n, tb.N
    off = moore_offsets(len(tb.shape))
    M = off.shape[1]
    # Repeated by a gather, not a broadcast: a broadcast lets XLA fuse the whole of
    # `select` into every one of the 8K neighbour indices (≈ 1 ms more per step at R = 100).
    rep = idx[jnp.arange(M * idx.size, dtype=jnp.int32) // M].reshape(-1, M)
    row = rep // n if len(tb.shape) == 2 else rep // n % n
    y, x = row + jnp.asarray(off[-2]), rep % n + jnp.asarray(off[-1])
    inside = (rep < N) & (y >= 0) & (y < n) & (x >= 0) & (x < n)
    if len(tb.shape) == 2:
        return jnp.where(inside, y * n + x, N).ravel()
    z = rep // (n * n) + jnp.asarray(off[0])
    inside = inside & (z >= 0) & (z < tb.shape[0])
    return jnp.where(inside, (z * n + y) * n + x, N).ravel()


def gated(tb: ClockTables, F, lat, t_hab, t):
    """Forced hazard ``F`` with σ = 0 cells before their onset gated off (docs/model.md §3)."""
    return jnp.where((lat == 0) & (t < t_hab), 0.0, F) if tb.gate_onset else F


def forced_dense(tb: ClockTables, lat, rf, hzf, t_hab, t):
    """The forced update of every cell (the general path).

    Returns the counts (C, N) uint8 and the thresholds after this step's forced hazard."""
    if tb.polar is not None:
        counts = polar_perceive(tb.polar, lat, tb.counted, t)
    else:
        counts = perceive(lat.reshape(tb.shape), tb.counted).reshape(-1, tb.N)
    n_f = slot_multipliers(lat, counts, tb.f_source, base=0.0)  # (F, N)
    F = gated(tb, n_f[0] if tb.scaled else jnp.sum(hzf * n_f, axis=0), lat, t_hab, t)
    return counts, rf - F


def force_round(tb: ClockTables, first, size: int, src, lat, rf, aux, t_hab, t):
    """A round of forcing cells: ranks ``first .. first + size − 1`` of the packed ``src``.

    Each adds 1 to the forcing count (``aux``, bits 0–4) of each of its neighbours and advances
    their forced clocks by one neighbour-step (``r_f`` is in neighbour-steps; it is inf in
    states without a forced channel). Every decrement is the same 1, so the result does not
    depend on how the forcing cells are split into rounds."""
    nb = neighbours(tb, select(src, first, size, tb.N), t)
    aux = aux.at[nb].add(jnp.uint8(1), mode="drop")
    dec = jnp.float32(1.0)
    if tb.gate_onset:
        c = jnp.minimum(nb, tb.N - 1)
        dec = jnp.where((lat[c] == 0) & (t < t_hab[c]), 0.0, dec)
    return rf.at[nb].add(-dec, mode="drop"), aux


def forced_update(tb: ClockTables, lat, rf, hzf, t_hab, t):
    """This step's forced hazards for a batch (leading axis B of every array).

    Returns the thresholds after the step, the flag bytes and the counts (``None`` on the fast
    path, where the counts are in the flag bytes)."""
    B = lat.shape[0]
    if not tb.sparse_forced:
        counts, rf = jax.vmap(lambda *a: forced_dense(tb, *a, t))(lat, rf, hzf, t_hab)
        return rf, jnp.zeros((B, tb.N), jnp.uint8), counts
    # Cost grows with the number of forcing cells, not the lattice. (A lax.cond to a dense
    # update at high occupancy made every step 3x slower: it copies r_f.)
    src = jax.vmap(pack)(lat == tb.counted[0])

    def body(first, size, c):
        return jax.vmap(lambda *a: force_round(tb, first, size, *a, t))(src, lat, *c, t_hab)

    rf, aux = in_rounds(src[2][:, -1], tb.K_f, body, (rf, jnp.zeros((B, tb.N), jnp.uint8)))
    return rf, aux, None


def flag_events(tb: ClockTables, key, t_int, aux, rf, t):
    """Add this step's reset hits to ``aux`` (bit 6) and pack every cell with an event.

    An event is an intrinsic clock due, a hit, or a forced clock crossed (thresholds are > 0
    between events, so ``r ≤ 0`` says it crossed this step). One run; ``key`` is the step key."""
    k_hit = stream(key, STEP_HITS)
    if tb.hit_indices is not None:
        hi = tb.hit_indices(k_hit, t)
        aux = aux.at[hi].set(aux.at[hi].get(mode="fill", fill_value=0) | HIT_BIT, mode="drop")
    else:
        aux = aux | jnp.where(tb.hit_mask(k_hit, t).ravel(), HIT_BIT, 0).astype(jnp.uint8)
    return aux, pack((t_int.ravel() < t + 1) | (aux >= HIT_BIT) | (rf <= 0))


# ----------------------------------------------------------------------------- events
class Carry(NamedTuple):
    """The flat ``(N,)`` arrays of one run that the event rounds of a step update."""

    lat: jax.Array
    t_int: jax.Array
    j_int: jax.Array
    rf: jax.Array
    hzf: jax.Array  # (F, N), or (0, N) when thresholds are in neighbour-steps
    entered: jax.Array
    census: jax.Array  # (4,)
    rec: CellRecord | None = None  # flat (N,) fields, or None without a record


class StepInputs(NamedTuple):
    """What the event rounds of one run's step read but do not change.

    The packed event flags, the flag bytes, the start-of-step counts (``None`` on the fast
    path), the step key, the onset steps (N,) and the per-run spread uniforms."""

    packed: tuple
    aux: jax.Array
    counts: jax.Array | None
    key: jax.Array
    t_hab: jax.Array
    u_run: jax.Array


def forced_terms(tb: ClockTables, i, s0, inp: StepInputs, hzf, t):
    """(K, F) this step's forced hazard terms of the event cells ``i`` in states ``s0``.

    From the start-of-step counts (in neighbour-steps when ``tb.scaled``)."""
    a = inp.aux[i]
    per_state = (a & COUNT_MASK)[:, None] if inp.counts is None else inp.counts[:, i].T  # (K, C)
    n_k = jnp.where(tb.f_ok[s0], jnp.take_along_axis(per_state, tb.f_count[s0], -1), 0)
    n_k = n_k.astype(jnp.float32)
    if tb.gate_onset:
        n_k = jnp.where(((s0 == 0) & (t < inp.t_hab[i]))[:, None], 0.0, n_k)
    return n_k if tb.scaled else hzf[:, i].T * n_k


def record_round(rec: CellRecord | None, to, kind, s0, entered_before, t) -> CellRecord | None:
    """The flat record after a round's changes (docs/model.md §7.1).

    ``to``: (K,) flat indices of the cells that changed (sentinel N for the others); ``kind``:
    (K,) their :data:`ORIGIN_INTRINSIC` / ``FORCED`` / ``RESET``; ``s0``: (K,) int32 the
    states they left; ``entered_before``: (K,) int32 the steps they had entered them."""
    if rec is None:
        return None
    left_tc = jnp.where(s0 == 3, to, rec.tc_left.size)
    return CellRecord(
        how=rec.how.at[to].set(kind.astype(jnp.uint8), mode="drop"),
        came_from=rec.came_from.at[to].set(s0.astype(jnp.uint8), mode="drop"),
        prev_entered=rec.prev_entered.at[to].set(entered_before, mode="drop"),
        tc_left=rec.tc_left.at[left_tc].set(t + 1, mode="drop"),
    )


def cell_uniforms(tb: ClockTables, tensor: TransitionTensor, key, i):
    """The event cells' random numbers of a step: ``(K, 1 + n_uniforms)`` uniforms from
    ``fold_in(step stream, cell)``, and their ``(K, 2)`` sojourn keys under ``waiting =
    "gamma"`` (else ``None``), so that a cell's draws do not depend on its round."""
    k_cells = stream(key, STEP_UNIFORM)
    n_u = 1 + n_uniforms(tb, tensor)
    u = jax.vmap(lambda cell: jax.random.uniform(jax.random.fold_in(k_cells, cell), (n_u,)))(i)
    keys = None
    if tensor.waiting == "gamma":
        keys = jax.vmap(jax.random.fold_in, (None, 0))(stream(key, STEP_SOJOURN), i)
    return u, keys


def decide(tb: ClockTables, tensor: TransitionTensor, s0, hit, u0, phi_i, phi_f, terms, j_int):
    """The transitions of event cells in states ``s0`` (K,), docs/model.md §3.

    A hit applies the reset rows; otherwise the earlier crossing wins (intrinsic at ``phi_i``,
    forced at ``phi_f``, both in steps from the step's start, inf: none), which is the
    competing-hazards split ``h_c / H``, and a forced crossing picks its channel ∝ its hazard
    ``terms`` (K, F). ``u0``: one uniform per cell. Returns the new states (K,) int32 and how
    they arose (``ORIGIN_*``)."""
    cum = jnp.cumsum(terms, -1)
    fs = pick_slot(cum, below(u0 * cum[:, -1], cum[:, -1]), axis=-1)
    f_main = jnp.take_along_axis(tb.f_slot[s0], fs[:, None], -1)[:, 0]
    f_target = jnp.take_along_axis(tb.target[s0], f_main[:, None], -1)[:, 0]
    intrinsic = phi_i <= phi_f
    regular = jnp.where(intrinsic, j_int.astype(jnp.int32), f_target)
    new = jnp.where(hit, categorical_from_rows(u0, reset_rows(tensor), s0), regular)
    kind = jnp.where(hit, ORIGIN_RESET, jnp.where(intrinsic, ORIGIN_INTRINSIC, ORIGIN_FORCED))
    return new, kind


def census_delta(tb: ClockTables, i, s0, new, changed):
    """The census change ``(4,)`` (``(8,)`` on a colonizable disk: the GHZ's, then the outer
    region's) of the cells ``i`` that go from ``s0`` to ``new`` where ``changed``."""
    delta = (jax.nn.one_hot(new, N_STATES, dtype=jnp.int32)
             - jax.nn.one_hot(s0, N_STATES, dtype=jnp.int32))
    delta = jnp.where(changed[:, None], delta, 0)
    if tb.outer is not None:
        out = tb.outer[i][:, None]
        delta = jnp.concatenate([jnp.where(out, 0, delta), jnp.where(out, delta, 0)], -1)
    return jnp.sum(delta, 0)


def process_round(tb: ClockTables, first, size: int, c: Carry, inp: StepInputs,
                  tensor: TransitionTensor, t) -> Carry:
    """A round of event cells of one run (ranks ``first .. first + size − 1``).

    Applies each one's transition and redraws the clocks of cells that entered a new state
    (docs/model.md §10.2). Each cell is
    processed in exactly one round and only its own entries change, so reading the carried
    arrays gives start-of-step values (synchronous update); neighbour counts were taken
    before any round."""
    N = tb.N
    idx = select(inp.packed, first, size, N)
    ok = idx < N
    i = jnp.minimum(idx, N - 1)
    s0 = c.lat[i].astype(jnp.int32)
    u, keys = cell_uniforms(tb, tensor, inp.key, i)
    hit = (inp.aux[i] & HIT_BIT) > 0
    terms = forced_terms(tb, i, s0, inp, c.hzf, t)
    Fc = terms.sum(-1)
    t_int_c, r_before = c.t_int[i], c.rf[i] + Fc
    phi_i = jnp.where(t_int_c < t + 1, t_int_c - t, jnp.inf)
    phi_f = jnp.where(c.rf[i] <= 0, r_before / jnp.where(Fc > 0, Fc, 1.0), jnp.inf)
    new, kind = decide(tb, tensor, s0, hit, u[:, 0], phi_i, phi_f, terms, c.j_int[i])
    changed = ok & (new != s0)
    t_hab_c = inp.t_hab[i]
    t_int_e, j_int_e, r_f_e, hz_f_e = enter(tb, tensor, new, i, t + 1, t_hab_c, u[:, 1:],
                                            inp.u_run, keys)
    # A hit cell that keeps its state has this step excluded from its clocks: the
    # forced threshold is restored and the intrinsic event (if running) moves one later.
    skipped = t_int_c + jnp.where(t >= t_hab_c, 1.0, 0.0)
    to, any_ = jnp.where(changed, idx, N), jnp.where(ok, idx, N)
    return Carry(
        lat=c.lat.at[to].set(new.astype(jnp.uint8), mode="drop"),
        t_int=c.t_int.at[any_].set(jnp.where(changed, t_int_e, skipped), mode="drop"),
        j_int=c.j_int.at[to].set(j_int_e, mode="drop"),
        rf=c.rf.at[any_].set(jnp.where(changed, r_f_e, r_before), mode="drop"),
        hzf=c.hzf if tb.scaled else c.hzf.at[:, to].set(hz_f_e.T, mode="drop"),
        entered=c.entered.at[to].set(t + 1, mode="drop"),
        census=c.census + census_delta(tb, i, s0, new, changed),
        rec=record_round(c.rec, to, kind, s0, c.entered[i], t),
    )


# ----------------------------------------------------------------------------- one step
def batch_step(tb: ClockTables, st: ClockState, t, run_keys, tensor: TransitionTensor) -> ClockState:
    """One step for a batch of runs.

    Every leaf of ``st``, ``run_keys`` and ``tensor`` has the batch as its leading axis.

    The sparse forced update and the event processing are loops over rounds of a fixed
    buffer. They are written per run and vmapped *inside* a loop whose trip count is the
    largest over the batch: a while loop under vmap would instead select over every carried
    lattice-sized array at every round (measured 20x slower with 4 runs)."""
    B, N = run_keys.shape[0], tb.N
    keys = jax.vmap(lambda k: step_key(k, t))(run_keys)
    lat, t_hab = st.lattice.reshape(B, N), st.t_hab.reshape(B, N)
    hzf = st.hz_f.reshape(B, st.hz_f.shape[1], N)
    r_f, aux, counts = forced_update(tb, lat, st.r_f.reshape(B, N), hzf, t_hab, t)
    aux, packed = jax.vmap(lambda *a: flag_events(tb, *a, t))(keys, st.t_int, aux, r_f)
    inputs = StepInputs(packed, aux, counts, keys, t_hab, st.u_run)
    flat = jax.tree.map(lambda x: x.reshape(B, N), st.record)
    carry = Carry(lat, st.t_int.reshape(B, N), st.j_int.reshape(B, N), r_f, hzf,
                  st.entered.reshape(B, N), st.census, flat)
    axes = StepInputs(0, 0, None if counts is None else 0, 0, 0, 0)

    def one_round(first, size, c):
        return jax.vmap(lambda c_, i_, tens_: process_round(tb, first, size, c_, i_, tens_, t),
                        (0, axes, 0))(c, inputs, tensor)

    c = in_rounds(packed[2][:, -1], tb.K, one_round, carry)
    full = st.lattice.shape
    return ClockState(
        c.lat.reshape(full), c.t_int.reshape(full), c.j_int.reshape(full), c.rf.reshape(full),
        c.hzf.reshape(st.hz_f.shape), c.entered.reshape(full), st.t_hab, c.census, st.u_run,
        jax.tree.map(lambda x: x.reshape(full), c.rec),
    )


class ClockKernel(Kernel):
    """The fast exact kernel (module docstring; docs/model.md §10.2), the default.

    Attributes:
        capacity: event cells per round of the event buffer (default:
            :func:`~ghz_jax.kernels.event_capacity` of the lattice, ≈ 0.2 % of its cells;
            forcing cells go in rounds of twice that). Results are bitwise independent of it;
            a small capacity only makes a step take more rounds.
        record: carry a :class:`CellRecord` in the state (``ClockState.record``): how each
            cell entered its state, the state and entry step before that, and when it last
            left σ = 3 (docs/model.md §7.1), for the observers of
            :func:`~ghz_jax.analysis.observers`. It draws no random numbers: the lattice,
            census and entry steps are bitwise those of ``record=False``. 10 bytes per cell.
    """

    capacity: int | None = eqx.field(static=True, default=None)
    record: bool = eqx.field(static=True, default=False)

    name: ClassVar[str] = "clock"
    state_type: ClassVar[type] = ClockState

    def __check_init__(self):
        if self.capacity is not None and not (isinstance(self.capacity, int) and self.capacity >= 1):
            raise ValueError(f"ClockKernel.capacity = {self.capacity!r}: must be None or an integer >= 1")
        if not isinstance(self.record, bool):
            raise TypeError(f"ClockKernel.record = {self.record!r}: must be True or False")

    def step_model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        tb = clock_tables(galaxy, resets, structure, self.capacity)

        def step_fn(st: ClockState, t, run_key, tensor: TransitionTensor) -> ClockState:
            one = jax.tree.map(lambda x: x[None], (st, run_key, tensor))
            return jax.tree.map(lambda x: x[0], batch_step(tb, one[0], t, one[1], one[2]))

        def census_fn(state: ClockState):
            return state.census[:N_STATES]

        outer_fn = None if tb.outer is None else lambda state: state.census[N_STATES:]
        return Model(
            init_fn=lambda run_key, tensor: init_clock(tb, galaxy, run_key, tensor, self.record),
            step_fn=step_fn,
            batch_step_fn=lambda st, t, run_keys, tensor: batch_step(tb, st, t, run_keys, tensor),
            census_fn=census_fn, counts_fn=census_fn, cells_fn=lambda state: state,
            layout=layout(structure), outer_counts_fn=outer_fn,
        )

    def result_key(self) -> str:
        # A checkpoint of a run with a record holds a state of another shape.
        return f"{self.name}+record" if self.record else self.name

    def bytes_per_cell(self, structure: TensorStructure) -> tuple[int, int]:
        # lattice, t_int, j_int, r_f, hz_f (F float32 planes, none when every state has at
        # most one forced slot), entered, t_hab; step temporaries: flags, words.
        # The record: how, came_from (uint8), prev_entered, tc_left (int32).
        F = forced_slots(layout(structure))
        hz_f = 0 if F == 1 else 4 * F
        return 1 + 4 + 1 + 4 + hz_f + 4 + 4 + (10 if self.record else 0), 8


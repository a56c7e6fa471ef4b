"""The event kernel: work per step follows the events, not the lattice (docs/model.md §10.4).

It samples the clocks of the clock kernel (§10.2), drawn from the same random numbers, and
changes only how a step finds its events and advances the forced clocks:

* **A calendar of events.** Every cell's next event step ``floor(min(t_int, t_f))`` goes into
  a timing wheel over the next ``B`` steps (:mod:`~ghz_jax.kernels._calendar`); a step reads
  its own bucket. Later events wait for the wheel's refill, one dense pass every ``B`` steps.
* **Forced clocks driven by changes.** With one forcing state (TCs), a cell's forced hazard
  is ``n · h``, constant between changes of its count ``n`` of forcing neighbours. The kernel
  keeps the threshold ``r`` left at step ``t_c`` (in neighbour-steps, ``E / h`` on entry), so
  the forced event falls at ``t_f = t_c + r / n``. When a neighbour enters or leaves the
  forcing state at ``t + 1``, the cell's clock is consumed to then (``r ← r − n (t + 1 −
  t_c)``, ``t_c ← t + 1``), its count changes and it is rescheduled: nothing is decremented
  per step. By memorylessness this is the clock kernel's law.
* **Sparse resets and census.** Reset hits are the listed cells of the step (deduplicated
  through ``hit_pos``); the census moves with each transition; the dense lattice is only read
  at snapshots.
* **Fixed buffers that drop nothing silently.** A bucket that overflows is marked lost, and
  its step is found by a dense scan of the lattice instead (counted in
  :attr:`EventState.overflow`); the events of every step, hence the results, are bitwise
  independent of every capacity.

A step has two passes over its event cells (the bucket's newest entries, or the dense scan,
and the hit cells). The first decides every transition from start-of-step values (the
synchronous update of §3) with the clock kernel's :func:`~ghz_jax.kernels._clock.decide`; the
second applies the changes of the forcing count to the neighbours and reschedules every cell
it touched. Settings beyond one forcing state without an onset gate, on the Cartesian lattice
with correlated resets, are refused with an error naming what to use instead.
"""

from __future__ import annotations

import functools
import warnings
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax

from ..model import (
    STEP_HITS,
    Galaxy,
    ParameterError,
    PolarGeometry,
    Problem,
    Resets,
    TensorStructure,
    TransitionTensor,
    layout,
    step_key,
    stream,
)
from ._base import Kernel, Model
from ._calendar import (
    NO_EVENT,
    Calendar,
    due,
    empty_calendar,
    in_window,
    refill,
    schedule,
    unscheduled,
)
from ._clock import (
    CellRecord,
    ClockTables,
    cell_uniforms,
    census_delta,
    clock_tables,
    decide,
    event_capacity,
    enter,
    init_clock,
    neighbours,
    record_round,
)
from ._compact import in_rounds, pack, select
from ._native import forcing_change as native_forcing_change
from ._native import forcing_change_available

#: Bit of :attr:`EventState.prev` that marks a cell processed in the step's first pass.
PENDING = 128
#: Lattice cells per chunk of the wheel's refill.
CHUNK = 1 << 18


class EventState(NamedTuple):
    """Per-run state of the event kernel (a pytree). Lattice-shaped fields are ``(n, n)``
    (a slab's ``(N_z, n, n)``).

    Attributes:
        lattice: uint8 states, 4 = inert.
        clock: ``(n, n, 4)`` uint32, each cell's clock as one 16-byte record (a neighbour's
            update then reads and writes one cache line, not four): the bits of ``t_int``,
            float32 continuous time (steps, Myr) of the scheduled intrinsic event (inf: none);
            the bits of ``r_f``, float32 forced threshold left at step ``t_c``, in
            neighbour-steps (inf: the state has no forced channel); ``t_c``, the step from
            which ``r_f`` runs; ``n_f``, the forcing neighbours (TCs) now. The properties of
            the same names read them out.
        j_int: uint8 the target state of the intrinsic event.
        prev: uint8 the state before this step's first pass (bit :data:`PENDING` set until the
            second pass), scratch of one step.
        entered: int32 step of the last entry.
        t_hab: int32 onset step.
        slot: int32 the flat wheel position of the cell's newest calendar entry, or for a
            cell not in the calendar ``−1 −`` its event step
            (:func:`~ghz_jax.kernels._calendar.unscheduled`).
        hit_pos: int32 scratch of one step: a hit cell's position in the step's hit list.
        census: ``(4,)`` int32 ``M_σ`` of the GHZ (``(8,)`` on a colonizable disk).
        u_run: ``(n_elements,)`` float32 the per-run spread uniforms.
        calendar: the :class:`~ghz_jax.kernels._calendar.Calendar`.
        overflow: ``(2,)`` int32 steps whose events a lost bucket made the kernel find by a
            dense scan, and refills of the wheel.
        record: the :class:`~ghz_jax.kernels.CellRecord` (``record=True``) or ``None``.
    """

    lattice: jax.Array
    clock: jax.Array
    j_int: jax.Array
    prev: jax.Array
    entered: jax.Array
    t_hab: jax.Array
    slot: jax.Array
    hit_pos: jax.Array
    census: jax.Array
    u_run: jax.Array
    calendar: Calendar
    overflow: jax.Array
    record: CellRecord | None = None

    t_int = property(lambda self: unpack(self.clock)[0])
    r_f = property(lambda self: unpack(self.clock)[1])
    t_c = property(lambda self: unpack(self.clock)[2])
    n_f = property(lambda self: unpack(self.clock)[3].astype(jnp.uint8))


class Flat(NamedTuple):
    """The ``(N,)`` arrays of one run that a step updates, its calendar, and which entries of
    the step's bucket the first pass took (the second pass must visit the same ones, while
    rescheduling changes which entries are newest)."""

    lat: jax.Array
    clock: jax.Array  # (N, 4) uint32: EventState.clock
    j_int: jax.Array
    prev: jax.Array
    entered: jax.Array
    slot: jax.Array
    census: jax.Array
    cal: Calendar
    rec: CellRecord | None
    row: jax.Array  # (C,) bool: the step's bucket entries the first pass decided


class Step(NamedTuple):
    """What the passes of one step read: the step, its key, the onsets (N,), the spread
    uniforms, the hit list (H,) with each cell's position in it (N,), the cells of its first
    occurrences in list order (H,) (padded with N) and their number, and whether the step's
    bucket was lost."""

    t: jax.Array
    key: jax.Array
    t_hab: jax.Array
    u_run: jax.Array
    hits: jax.Array
    hit_pos: jax.Array
    hit_cells: jax.Array
    n_hits: jax.Array
    lost: jax.Array


# ----------------------------------------------------------------------------- clocks
def unpack(rows):
    """``(t_int, r_f, t_c, n_f)`` (float32, float32, int32, uint32) of clock records
    ``(..., 4)`` uint32 (:attr:`EventState.clock`)."""
    f32 = lambda x: lax.bitcast_convert_type(x, jnp.float32)  # noqa: E731
    return f32(rows[..., 0]), f32(rows[..., 1]), rows[..., 2].astype(jnp.int32), rows[..., 3]


def records(t_int, r_f, t_c, n_f):
    """Clock records ``(..., 4)`` uint32 of the four fields (:func:`unpack` inverted)."""
    u32 = lambda x: lax.bitcast_convert_type(x, jnp.uint32)  # noqa: E731
    return jnp.stack([u32(t_int), u32(r_f), t_c.astype(jnp.uint32), n_f.astype(jnp.uint32)], -1)


def event_steps(t_int, r_f, t_c, n_f):
    """The step of each cell's next event, ``floor(min(t_int, t_c + r_f / n_f))`` int32
    (:data:`~ghz_jax.kernels._calendar.NO_EVENT`: none)."""
    n = n_f.astype(jnp.float32)
    t_f = jnp.where(n > 0, t_c.astype(jnp.float32) + r_f / jnp.where(n > 0, n, 1.0), jnp.inf)
    ev = jnp.minimum(t_int, t_f)
    return jnp.where(ev < NO_EVENT, jnp.floor(ev), NO_EVENT).astype(jnp.int32)


def cell_steps(f: Flat, cells):
    """:func:`event_steps` of the cells (clamped indices) ``cells``."""
    return event_steps(*unpack(f.clock[cells]))


def is_hit(s: Step, cells):
    """(K,) bool: the cells (clamped indices) are in the step's hit list."""
    H = s.hits.size
    if H == 0:
        return jnp.zeros(cells.shape, bool)
    return s.hits[jnp.minimum(s.hit_pos[cells], H - 1)] == cells


def decide_round(tb: ClockTables, tensor: TransitionTensor, f: Flat, s: Step, idx, ok, hit) -> Flat:
    """The first pass over event cells ``idx`` (K,) (``ok``: real and newest): each one's
    transition from start-of-step values, with the clocks of an entered state redrawn, or,
    for a hit that keeps the state, this step excluded from its clocks (docs/model.md §10.2)."""
    N, t = tb.N, s.t
    i = jnp.minimum(idx, N - 1)
    s0 = f.lat[i].astype(jnp.int32)
    u, keys = cell_uniforms(tb, tensor, s.key, i)
    t_int_c, r_f_c, t_c, n_c = unpack(f.clock[i])
    n = n_c.astype(jnp.float32)
    r_now = r_f_c - n * (t - t_c).astype(jnp.float32)  # threshold left at t
    t_f = jnp.where(n > 0, t + r_now / jnp.where(n > 0, n, 1.0), jnp.inf)
    phi_i = jnp.where(t_int_c < t + 1, t_int_c - t, jnp.inf)
    phi_f = jnp.where(t_f < t + 1, t_f - t, jnp.inf)
    new, kind = decide(tb, tensor, s0, hit, u[:, 0], phi_i, phi_f, n[:, None], f.j_int[i])
    changed = ok & (new != s0)
    t_hab_c = s.t_hab[i]
    t_int_e, j_int_e, r_f_e, _ = enter(tb, tensor, new, i, t + 1, t_hab_c, u[:, 1:], s.u_run, keys)
    skipped = t_int_c + jnp.where(t >= t_hab_c, 1.0, 0.0)
    kept = jnp.maximum(r_now, jnp.finfo(jnp.float32).tiny)
    to, any_ = jnp.where(changed, idx, N), jnp.where(ok, idx, N)
    # max(t_c, t + 1) = t + 1: an update that depends on the read, so that XLA orders the two
    # and updates in place (an independent one made it copy the array every round).
    rows = records(jnp.where(changed, t_int_e, skipped), jnp.where(changed, r_f_e, kept),
                   jnp.maximum(t_c, t + 1), n_c)
    return f._replace(
        lat=f.lat.at[to].set(new.astype(jnp.uint8), mode="drop"),
        clock=f.clock.at[any_].set(rows, mode="drop"),
        j_int=f.j_int.at[to].set(j_int_e, mode="drop"),
        prev=f.prev.at[any_].set((s0 | PENDING).astype(jnp.uint8), mode="drop"),
        entered=f.entered.at[to].set(t + 1, mode="drop"),
        census=f.census + census_delta(tb, i, s0, new, changed),
        rec=record_round(f.rec, to, kind, s0, f.entered[i], t),
    )


def forcing_change(tb: ClockTables, f: Flat, s: Step, src, d, native: bool) -> Flat:
    """Cells ``src`` (k,) (sentinel N) entered (``d = 1``) or left (``d = −1``) the forcing
    state at ``t + 1``: each neighbour's forced clock is consumed to ``t + 1`` at its old
    count, the count changes, and the neighbour is rescheduled; ``native``: by the C++
    handler of :mod:`~ghz_jax.kernels._native`, one neighbour after another (bitwise the
    same clocks; the calendar's entries may come in another order)."""
    N, t = tb.N, s.t
    nb = neighbours(tb, src, t)
    if native:
        cal = f.cal
        clock, slot, cells, fill, lost = native_forcing_change(
            f.clock, f.slot, cal.cells, cal.fill, cal.lost, nb, d, t, cal.end)
        return f._replace(clock=clock, slot=slot, cal=Calendar(cells, fill, lost, cal.end))
    M = nb.size // src.size
    j = jnp.minimum(nb, N - 1)
    t_int_j, r_f_j, t_c_j, n_j = unpack(f.clock[j])
    spent = n_j.astype(jnp.float32) * (t + 1 - t_c_j).astype(jnp.float32)
    r = jnp.maximum(r_f_j - spent, jnp.finfo(jnp.float32).tiny)
    # Updates that depend on the reads (max(t_c, t + 1) = t + 1), so that XLA orders them
    # after the reads and updates in place instead of copying. Every copy of a repeated
    # neighbour writes the same record at its old count, then the counts are added.
    t_c = jnp.maximum(t_c_j, t + 1)
    before = event_steps(t_int_j, r_f_j, t_c_j, n_j)
    clock = f.clock.at[nb].set(records(t_int_j, r, t_c, n_j), mode="drop")
    clock = clock.at[nb, 3].add(jnp.repeat(d, M).astype(jnp.uint32), mode="drop")
    f = f._replace(clock=clock)
    # A repeated neighbour's count is read back, once all of the round's changes are in.
    after = event_steps(t_int_j, r, t_c, f.clock[j, 3])
    # A neighbour whose event stays in its step (its intrinsic clock comes first) keeps its
    # entry: rescheduling it would only leave a stale entry behind.
    cal, slot = schedule(f.cal, f.slot, jnp.where(after != before, nb, N), after, N)
    return f._replace(cal=cal, slot=slot)


def settle_round(tb: ClockTables, f: Flat, s: Step, idx, ok, native: bool) -> Flat:
    """The second pass over the cells ``idx`` (K,) decided in the first (``ok``): those that
    entered or left the forcing state (compacted, few) change their neighbours' forced clocks
    (:func:`forcing_change`, ``native`` or not); then every cell of the round is rescheduled."""
    N, K = tb.N, idx.size
    i = jnp.minimum(idx, N - 1)
    if tb.counted:
        was = (f.prev[i] & (PENDING - 1)) == tb.counted[0]
        d = (f.lat[i] == tb.counted[0]).astype(jnp.int32) - was.astype(jnp.int32)
        changes = pack(ok & (d != 0))

        def changed(first, k, f):
            e = select(changes, first, k, K)
            e_ = jnp.minimum(e, K - 1)
            return forcing_change(tb, f, s, jnp.where(e < K, idx[e_], N), d[e_], native)

        f = in_rounds(changes[2][-1:], max(K // 8, 1), changed, f, 1)
    cells = jnp.where(ok, idx, N)
    f = f._replace(prev=f.prev.at[cells].set(f.prev[i] & (PENDING - 1), mode="drop"))
    cal, slot = schedule(f.cal, f.slot, cells, cell_steps(f, i), N)
    return f._replace(cal=cal, slot=slot)


# ----------------------------------------------------------------------------- one step
def over_events(tb: ClockTables, s: Step, f: Flat, body, first_pass: bool) -> Flat:
    """``body(f, idx, ok, hit)`` over the step's event cells in rounds of ``tb.K``: the newest
    entries of its bucket, its hit cells, and, if the bucket was lost, every cell of the
    lattice (flagged where due). One loop with one body, so the program stays small."""
    N, t, K, H = tb.N, s.t, tb.K, s.hits.size
    fill = jnp.where(s.lost, 0, f.cal.fill[t % f.cal.fill.size])
    n_cal = (fill + K - 1) // K
    n_hit = (s.n_hits + K - 1) // K if H else 0
    n_scan = jnp.where(s.lost, -(-N // K), 0)
    lane = jnp.arange(K, dtype=jnp.int32)

    def scanned(f, scan):
        c = jnp.clip(scan, 0, N - 1)
        mine = cell_steps(f, c) <= t if first_pass else (f.prev[c] & PENDING) > 0
        return c, (scan < N) & mine & ~is_hit(s, c)

    def one(r, f):
        src = jnp.where(r < n_cal, 0, jnp.where(r < n_cal + n_hit, 1, 2))
        pos = r * K + lane
        cal_cells, newest = due(f.cal, f.slot, t, r * K, K)
        hit_cells = jnp.full((K,), N, jnp.int32)
        if H:
            hit_cells = s.hit_cells[jnp.clip((r - n_cal) * K + lane, 0, H - 1)]
        if first_pass:
            ok_cal = newest & ~is_hit(s, cal_cells)
            f = f._replace(row=f.row.at[jnp.where(src == 0, pos, f.row.size)].set(ok_cal, mode="drop"))
        else:
            ok_cal = f.row[jnp.minimum(pos, f.row.size - 1)] & (pos < fill)
        # Only a lost bucket's step scans the lattice: the scan's reads are skipped otherwise.
        c, ok_scan = lax.cond(src == 2, scanned, lambda f, scan: (lane, jnp.zeros((K,), bool)),
                              f, (r - n_cal - n_hit) * K + lane)
        cells = jnp.where(src == 0, cal_cells, jnp.where(src == 1, hit_cells, c))
        ok = jnp.where(src == 0, ok_cal, jnp.where(src == 1, hit_cells < N, ok_scan))
        return body(f, cells, ok, (src == 1) & ok)

    return lax.fori_loop(0, n_cal + n_hit + n_scan, one, f)


def event_step(tb: ClockTables, st: EventState, t, run_key, tensor: TransitionTensor,
               native: bool = False) -> EventState:
    """One step of one run (module docstring); ``native``: forcing changes by the C++ handler
    (:func:`forcing_change`)."""
    N = tb.N
    flat = lambda x: x.reshape(N)  # noqa: E731
    f = Flat(flat(st.lattice), st.clock.reshape(N, 4), flat(st.j_int), flat(st.prev),
             flat(st.entered), flat(st.slot), st.census,
             st.calendar, jax.tree.map(flat, st.record), jnp.zeros(st.calendar.cells.shape[1:], bool))
    # The window moves on once every B steps.
    needed = ~in_window(f.cal, t)
    cal, slot = refill(f.cal, f.slot, t, needed, N, tb.K, CHUNK)
    f = f._replace(cal=cal, slot=slot)
    key = step_key(run_key, t)
    if tb.hit_indices is not None:
        hits = tb.hit_indices(stream(key, STEP_HITS), t)
    else:
        hits = jnp.zeros((0,), jnp.int32)
    H = hits.size
    hit_pos = flat(st.hit_pos).at[hits].set(jnp.arange(H, dtype=jnp.int32), mode="drop")
    first = (hits < N) & (hit_pos[jnp.minimum(hits, N - 1)] == jnp.arange(H, dtype=jnp.int32))
    rank = jnp.cumsum(first, dtype=jnp.int32) - 1
    hit_cells = jnp.full((H,), N, jnp.int32).at[jnp.where(first, rank, H)].set(hits, mode="drop")
    lost = f.cal.lost[t % f.cal.fill.size]
    s = Step(t, key, flat(st.t_hab), st.u_run, hits, hit_pos, hit_cells, jnp.sum(first), lost)
    f = over_events(tb, s, f, lambda f, i, ok, hit: decide_round(tb, tensor, f, s, i, ok, hit), True)
    f = over_events(tb, s, f, lambda f, i, ok, hit: settle_round(tb, f, s, i, ok, native), False)
    full = lambda x: x.reshape(st.lattice.shape)  # noqa: E731
    return EventState(
        full(f.lat), f.clock.reshape(st.clock.shape), full(f.j_int), full(f.prev), full(f.entered),
        st.t_hab, full(f.slot), full(hit_pos), f.census, st.u_run,
        f.cal, st.overflow + jnp.stack([lost, needed]).astype(jnp.int32),
        jax.tree.map(full, f.rec))


def init_event(tb: ClockTables, galaxy: Galaxy, run_key, tensor: TransitionTensor, B: int, C: int,
               record: bool) -> EventState:
    """A run's state at t = 0: the clock kernel's (the same draws), no TCs yet (so every
    forcing count is 0) and an empty calendar."""
    c = init_clock(tb, galaxy, run_key, tensor, record)
    shape = c.lattice.shape
    zeros = jnp.zeros(shape, jnp.int32)
    slot = unscheduled(event_steps(c.t_int, c.r_f, zeros, zeros))
    return EventState(c.lattice, records(c.t_int, c.r_f, zeros, zeros), c.j_int,
                      c.lattice, c.entered, c.t_hab, slot, zeros,
                      c.census, c.u_run, empty_calendar(B, C), jnp.zeros((2,), jnp.int32),
                      c.record)


def supported(galaxy: Galaxy, resets: Resets, tb: ClockTables) -> None:
    """Raise a ``ParameterError`` naming ``run.kernel`` for a setting the event kernel does
    not run (docs/model.md §10.4)."""
    why = None
    if isinstance(galaxy.geometry, PolarGeometry):
        why = "the polar lattice (its neighbours change every step)"
    elif not resets.correlated:
        why = "independent per-cell resets (resets.correlated = false)"
    elif not (tb.scaled and len(tb.counted) <= 1) or tb.gate_onset:
        why = ("forcing by more than one state, several forced channels per state, or forcing "
               "of sigma = 0 (P_0j4: gated by the onset)")
    if why is not None:
        raise ParameterError("RunSpec", Problem(
            "kernel", f"the event kernel does not run {why}; use the 'clock' kernel "
            "(docs/model.md §10.4)", "event", "'clock'"), namespace="run.")


def use_native(native: bool | None) -> bool:
    """Whether the forcing changes run natively (:attr:`EventKernel.native`)."""
    if native is False:
        return False
    ok, why = forcing_change_available()
    if not ok and native:
        raise RuntimeError(f"EventKernel.native = True: the native forcing change is "
                           f"unavailable: {why}")
    if not ok and jax.default_backend() == "cpu":  # an accelerator has no native path to miss
        _warn_once(why)
    return ok


@functools.cache
def _warn_once(why: str) -> None:
    warnings.warn(f"the event kernel's forcing changes run in XLA (1.2-1.4x slower, the same "
                  f"results): the native handler is unavailable: {why}", stacklevel=3)


class EventKernel(Kernel):
    """The event-driven kernel (module docstring; docs/model.md §10.4).

    Attributes:
        capacity: event cells per round (default a quarter of
            :func:`~ghz_jax.kernels.event_capacity` ``E`` of the lattice, and at least 512
            where ``E`` is larger: 128 at R = 25, 512 at R = 50, 1024 at R = 100; at R = 50,
            late in the history, 256 was 1.2x slower). Results are bitwise independent of it.
        horizon: ``B``, the steps the calendar covers; the lattice is scanned once per
            ``horizon`` steps. Results are bitwise independent of it.
        bucket: ``C``, entries per step of the calendar (default ``32 × capacity``). A step
            with more is found by a dense scan instead (counted in
            :attr:`EventState.overflow`); results are bitwise independent of it.
        record: carry a :class:`~ghz_jax.kernels.CellRecord` (as
            :class:`~ghz_jax.kernels.ClockKernel`'s ``record``).
        native: run the forcing changes by the C++ handler of
            :mod:`~ghz_jax.kernels._native` (built on first use; one run at R = 100 1.25x
            faster over its history, the ``paper`` preset 1.35x): ``True`` requires it (an error says why it is unavailable), ``False``
            runs them in XLA, ``None`` (default) takes it where it is available and otherwise
            warns once and runs XLA's. Results are bitwise the same either way.
    """

    capacity: int | None = eqx.field(static=True, default=None)
    horizon: int = eqx.field(static=True, default=32)
    bucket: int | None = eqx.field(static=True, default=None)
    record: bool = eqx.field(static=True, default=False)
    native: bool | None = eqx.field(static=True, default=None)

    name: ClassVar[str] = "event"
    state_type: ClassVar[type] = EventState

    def __check_init__(self):
        for field, low in (("capacity", 1), ("horizon", 1), ("bucket", 1)):
            v = getattr(self, field)
            if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v >= low):
                raise ValueError(f"EventKernel.{field} = {v!r}: must be an integer >= {low}"
                                 + (" or None" if field != "horizon" else ""))
        if not isinstance(self.record, bool):
            raise TypeError(f"EventKernel.record = {self.record!r}: must be True or False")
        if self.native is not None and not isinstance(self.native, bool):
            raise TypeError(f"EventKernel.native = {self.native!r}: must be True, False or None")

    def step_model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        E = event_capacity(galaxy.geometry.n_active)
        K = self.capacity or (E // 4 if E <= 512 else max(E // 4, 512))
        tb = clock_tables(galaxy, resets, structure, K)
        supported(galaxy, resets, tb)
        B, C = self.horizon, 32 * K if self.bucket is None else self.bucket
        native = bool(tb.counted) and use_native(self.native)

        def step_fn(st, t, run_key, tensor):
            return event_step(tb, st, t, run_key, tensor, native)

        def census_fn(state):
            return state.census[:4]

        return Model(
            init_fn=lambda run_key, tensor: init_event(tb, galaxy, run_key, tensor, B, C, self.record),
            step_fn=step_fn, batch_step_fn=jax.vmap(step_fn, in_axes=(0, None, 0, 0)),
            census_fn=census_fn, counts_fn=census_fn, cells_fn=lambda state: state,
            layout=layout(structure),
            outer_counts_fn=None if tb.outer is None else lambda state: state.census[4:],
            counters_fn=lambda states: {"dense_steps": states.overflow[..., 0],
                                        "refills": states.overflow[..., 1]},
        )

    def result_key(self) -> str:
        return f"{self.name}+record" if self.record else self.name

    def bytes_per_cell(self, structure: TensorStructure) -> tuple[int, int]:
        # lattice, clock (t_int, r_f, t_c, n_f: 16), j_int, prev, entered, t_hab, slot,
        # hit_pos; the record 10 more. Temporaries: the refill's event steps and flags, once
        # per B steps.
        return 35 + (10 if self.record else 0), 5


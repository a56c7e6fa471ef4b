"""A timing wheel of event steps (docs/model.md §10.4): the event kernel's calendar.

The wheel covers the steps ``[end − B, end)``, one bucket of ``C`` cell indices per step
(bucket ``s mod B`` holds step ``s``). :func:`schedule` enters cells with their event steps:
those inside the window go into their bucket, later ones wait for the next :func:`refill`,
which scans the lattice's ``slot`` array (an ``(N,)`` int32 beside the wheel), chunk by chunk,
once per ``B`` steps. A cell's slot is either the wheel position of its newest entry (≥ 0), so
a rescheduled cell leaves a stale entry behind instead of being searched for, and :func:`due`
skips it; or, for a cell not in the wheel, its event step ``s`` as ``−1 − s``
(:func:`unscheduled`), so that the refill reads 4 bytes per cell, not the cell's clock.

Buckets have a fixed capacity. An entry that does not fit is dropped and its bucket marked
``lost``; the step of a lost bucket must then find its events by a dense scan of the lattice,
so nothing is dropped silently and the events of every step are the
same, whatever ``B`` and ``C``."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._compact import in_rounds, pack, select

#: An event step beyond every history: no event scheduled.
NO_EVENT = 2**30


class Calendar(NamedTuple):
    """The timing wheel of one run (a pytree).

    Attributes:
        cells: ``(B, C)`` int32 cell indices, bucket ``s mod B`` holding the cells whose event
            falls in step ``s``; entries past ``fill`` are unused.
        fill: ``(B,)`` int32 entries used per bucket (at most ``C``).
        lost: ``(B,)`` bool, an entry did not fit in the bucket since the last refill.
        end: ``()`` int32 the first step after the window.
    """

    cells: jax.Array
    fill: jax.Array
    lost: jax.Array
    end: jax.Array


def empty_calendar(B: int, C: int) -> Calendar:
    """A wheel of ``B`` buckets of ``C`` entries whose window holds no step (the first step
    refills it)."""
    return Calendar(jnp.zeros((B, C), jnp.int32), jnp.zeros((B,), jnp.int32),
                    jnp.zeros((B,), bool), jnp.int32(-1))


def unscheduled(steps):
    """The ``slot`` of cells not in the wheel whose event steps are ``steps`` int32
    (:data:`NO_EVENT`: none): ``−1 − steps``."""
    return -1 - steps


def in_window(cal: Calendar, t):
    """Whether step ``t`` lies in the wheel's window ``[end − B, end)``."""
    return (t >= cal.end - cal.fill.size) & (t < cal.end)


def schedule(cal: Calendar, slot, cells, steps, N: int):
    """Enter ``cells`` (m,) int32 (sentinel ``N``: none) with their event ``steps`` (m,) int32
    (:data:`NO_EVENT`: none) into the wheel; steps must not precede the window.

    Every cell leaves its previous entry (its ``slot`` becomes :func:`unscheduled`); those whose step falls in
    the window (usually few: most new events fall beyond it) are compacted and take the next
    free entries of their buckets, in rounds of ``m / 8`` (of ``m``: 1.3x slower late in the
    history at R = 100). Returns ``(calendar, slot)``."""
    m = cells.size
    ok = (cells < N) & (steps < cal.end)
    slot = slot.at[cells].set(unscheduled(steps), mode="drop")
    packed = pack(ok)

    def body(first, k, carry):
        e = select(packed, first, k, m)
        e_ = jnp.minimum(e, m - 1)
        return _insert(*carry, jnp.where(e < m, cells[e_], N), steps[e_], N)

    return in_rounds(packed[2][-1:], max(m // 8, 1), body, (cal, slot), 1)


def _insert(cal: Calendar, slot, cells, steps, N: int):
    """:func:`schedule` of (k,) cells all in the window (sentinel ``N``: none): each takes
    its bucket's next free entry, in index order among the cells of the bucket.

    The ranks within buckets come from one sort of the keys ``bucket · k + index`` (a
    one-hot ``(k, B)`` scan did ``B`` times the work and was the kernel's largest cost late
    in the history, at R = 100)."""
    B, C = cal.cells.shape
    k = cells.size
    ok = cells < N
    b = jnp.where(ok, steps % B, B)  # B: no bucket, sorted last
    iota = jnp.arange(k, dtype=jnp.int32)
    if (B + 1) * k < 2**31:
        key = jnp.sort(b * k + iota)
        sb, order = key // k, key % k
    else:  # keys would overflow int32: a (slower) stable sort of two operands
        sb, order = jax.lax.sort((b, iota), num_keys=1, is_stable=True)
    count = jnp.zeros((B + 1,), jnp.int32).at[b].add(1)
    start = jnp.cumsum(count) - count  # of each bucket's run in the sorted keys
    rank = jnp.zeros((k,), jnp.int32).at[order].set(iota - start[sb])
    pos = cal.fill[jnp.minimum(b, B - 1)] + rank
    fits = ok & (pos < C)
    where = jnp.where(fits, b * C + pos, B * C)
    flat = cal.cells.reshape(-1).at[where].set(cells, mode="drop")
    fill = cal.fill + count[:B]
    cal = Calendar(flat.reshape(B, C), jnp.minimum(fill, C), cal.lost | (fill > C), cal.end)
    return cal, slot.at[jnp.where(fits, cells, N)].set(where, mode="drop")


def refill(cal: Calendar, slot, t, needed, N: int, size: int, chunk: int):
    """If ``needed``, the wheel of the window ``[t, t + B)``: every cell's event step, read from
    its ``slot`` (all are :func:`unscheduled` once the old window has passed), one chunk of
    ``chunk`` cells at a time, the cells in the window entered in rounds of ``size``. Returns
    ``(calendar, slot)``.

    Chunks keep the temporaries small. A loop over them that runs no chunk when not
    ``needed`` costs nothing then (a ``lax.cond`` would copy ``slot``; a loop that runs the
    refill zero times or once lets XLA hoist the scan out of it, to run every step)."""
    B = cal.fill.size
    empty = Calendar(cal.cells, jnp.where(needed, 0, cal.fill), cal.lost & ~needed,
                     jnp.where(needed, t + B, cal.end).astype(jnp.int32))

    def steps(slot, c):  # unscheduled is its own inverse
        return jnp.where(slot[c] < 0, unscheduled(slot[c]), NO_EVENT)

    # Each read is of the carried slot (one of an earlier version would make XLA copy it); a
    # round's inserts change the slots of the cells of earlier rounds only.
    def part(g, carry):
        packed = due_in_chunk(lambda c: steps(carry[1], c) < t + B, g * chunk, chunk, N)

        def body(first, k, carry):
            local = select(packed, first, k, chunk)
            idx = jnp.where(local < chunk, g * chunk + local, N)
            return _insert(*carry, idx, steps(carry[1], jnp.minimum(idx, N - 1)), N)

        return in_rounds(packed[2][-1:], size, body, carry, 1)

    return jax.lax.fori_loop(0, jnp.where(needed, -(-N // chunk), 0), part, (empty, slot))


def due(cal: Calendar, slot, t, first, size: int):
    """Entries ``first .. first + size − 1`` of step ``t``'s bucket: ``(cells, newest)``,
    both (size,), ``newest`` false for unused and stale entries."""
    B, C = cal.cells.shape
    b = t % B
    pos = first + jnp.arange(size, dtype=jnp.int32)
    cells = jax.lax.dynamic_index_in_dim(cal.cells, b, keepdims=False)[jnp.minimum(pos, C - 1)]
    newest = (pos < cal.fill[b]) & (slot[cells] == b * C + pos)
    return cells, newest


def due_in_chunk(flags_fn, start, G: int, N: int):
    """The flagged cells of the lattice chunk ``start .. start + G − 1`` packed for
    :func:`~ghz_jax.kernels._compact.select`: ``flags_fn`` maps (G,) cell indices (clamped to
    the lattice) to (G,) bool."""
    idx = start + jnp.arange(G, dtype=jnp.int32)
    return pack((idx < N) & flags_fn(jnp.minimum(idx, N - 1)))

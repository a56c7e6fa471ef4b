"""The fast exact kernel: per-cell hazard clocks with random numbers drawn only at events.

Same distribution as the reference step of :mod:`ghz_jax.step` (docs/model.md §3), by the
standard construction of competing hazards in continuous time with hazards constant within
each 1-Myr step:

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

Per step the dense work is the Moore count, the forced-hazard update and two comparisons;
event cells (typically < 1 % of the lattice) are compacted into fixed-size buffers, processed
in rounds, and draw their uniforms from ``fold_in(step_key, cell index)`` so
that results do not depend on the buffer size or on the order of processing.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..model import (
    INERT,
    Galaxy,
    Resets,
    TransitionTensor,
    categorical_from_rows,
    draw_tau,
    hazard_from_tau,
    layout,
    make_hit_fn,
    make_hit_indices,
    perceive,
    reset_rows,
    slot_multipliers,
)
from ._exact import Model

N_STATES = 4


class ClockState(NamedTuple):
    """Per-run state of the clock kernel (a pytree).

    ``lattice`` (n, n) uint8; ``t_int`` (n, n) float32 continuous time of the scheduled
    intrinsic event (inf: none); ``j_int`` (n, n) uint8 its target; ``r_f`` (n, n) float32
    remaining forced threshold; ``hz_f`` (F, n, n) float32 per-unit hazards of the current
    state's forced slots (shape (0, n, n) when every state has at most one forced slot: then
    ``r_f`` is kept in neighbour-steps, ``E / h``, and the hazard is not needed per step);
    ``entered`` (n, n) int32 step of the last entry; ``t_hab`` (n, n) int32 onset step;
    ``census`` (4,) int32; ``u_run`` (n_elements,) the per-run spread uniforms (``"run"``)."""

    lattice: jax.Array
    t_int: jax.Array
    j_int: jax.Array
    r_f: jax.Array
    hz_f: jax.Array
    entered: jax.Array
    t_hab: jax.Array
    census: jax.Array
    u_run: jax.Array


def pack(flags: jax.Array):
    """Bit-pack flat flags into 32-bit words; returns ``(words, popcounts, cumulative)``."""
    n = flags.size
    W = -(-n // 32)
    bits = jnp.pad(flags.ravel(), (0, W * 32 - n)).reshape(W, 32).astype(jnp.uint32)
    words = jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=1, dtype=jnp.uint32)
    pc = lax.population_count(words).astype(jnp.int32)
    return words, pc, jnp.cumsum(pc)


def select(packed, first, size: int, n: int):
    """Flat indices of the set flags of rank ``first .. first + size − 1`` (0-based, index
    order) from :func:`pack`, padded with ``n`` (the number of flags).

    A binary search over the cumulative popcount, then over the bits of one word: far cheaper
    on CPU than ``jnp.nonzero`` over the whole lattice."""
    words, pc, cum = packed
    q = first + jnp.arange(1, size + 1, dtype=jnp.int32)  # 1-based ranks wanted
    w = jnp.minimum(jnp.searchsorted(cum, q, side="left"), words.size - 1)
    rank = q - (cum[w] - pc[w])
    word, pos = words[w], jnp.zeros_like(q)
    for width in (16, 8, 4, 2, 1):
        low = lax.population_count(word & jnp.uint32((1 << width) - 1)).astype(jnp.int32)
        up = rank > low
        rank = jnp.where(up, rank - low, rank)
        word = jnp.where(up, word >> width, word)
        pos = jnp.where(up, pos + width, pos)
    return jnp.where(q <= cum[-1], w * 32 + pos, n)


def event_capacity(V0: int) -> int:
    """Buffer size of one round of event cells: a deterministic function of the lattice
    (≈ 0.2 % of the active cells, a power of two ≥ 512). Busier steps take extra rounds, and
    the last cells of a step go in rounds of a quarter of it."""
    return int(max(512, 2 ** int(np.ceil(np.log2(max(V0, 1) / 512)))))


def make_clock_model(galaxy: Galaxy, resets: Resets, tensor: TransitionTensor) -> Model:
    """Factory for the hazard-clock kernel; same interface and keys as
    :func:`ghz_jax.step.make_model` (``init_fn``, ``step_fn``, ``census_fn``)."""
    lay = layout(tensor)
    geo = galaxy.geometry
    n = geo.n
    N = n * n
    shape = geo.shape
    active = jnp.asarray(geo.active)
    onset = galaxy.onset_sampler()
    S = lay.n_slots
    spread = tensor.spread
    K = event_capacity(geo.V0)
    K_f = 2 * K  # forcing cells per round: TCs number up to a few % of the cells late on

    intrinsic = (lay.source == 0) & (lay.element >= 0)  # (5, S)
    forced_slots = [np.flatnonzero((lay.source[i] > 0) & (lay.element[i] >= 0)) for i in range(5)]
    Fn = max([len(f) for f in forced_slots] + [1])
    # With at most one forced slot per state the threshold is kept in neighbour-steps.
    scaled = Fn == 1
    f_slot = np.zeros((5, Fn), np.int32)  # main-layout slot of each forced slot
    f_ok = np.zeros((5, Fn), bool)
    for i, fs in enumerate(forced_slots):
        f_slot[i, : len(fs)], f_ok[i, : len(fs)] = fs, True
    f_source = np.where(f_ok, np.take_along_axis(lay.source, f_slot, 1), 0)  # as Layout.source
    gate_onset = bool(f_ok[0].any())  # only σ = 0 cells can be before their onset
    tables = {
        "element": jnp.asarray(lay.element), "target": jnp.asarray(lay.target),
        "intrinsic": jnp.asarray(intrinsic), "f_slot": jnp.asarray(f_slot),
        "f_ok": jnp.asarray(f_ok), "f_source": jnp.asarray(np.maximum(f_source - 1, 0)),
    }
    if resets.correlated:
        hit_indices, hit_mask = make_hit_indices(resets, galaxy), None
    else:
        hit_indices, hit_mask = None, make_hit_fn(resets, galaxy)

    def unit_hazards(tensor, elem, u_cell, u_run):
        """Per-unit hazards of elements ``elem`` (−1: none → 0) for a new sojourn."""
        e = jnp.maximum(elem, 0)
        tau = tensor.tau_myr[e]
        if spread == "entry":
            tau = draw_tau(tau, tensor.dtau_myr[e], u_cell)
        elif spread == "run":
            tau = draw_tau(tau, tensor.dtau_myr[e], u_run[e])
        return jnp.where(elem >= 0, hazard_from_tau(tau, tensor.conversion), 0.0)

    def enter(tensor, state, t_start, t_hab, u, u_run):
        """Clocks of cells entering ``state`` at time ``t_start`` (vectorised over cells).

        ``u``: (..., 3 + S) uniforms: E_int, intrinsic slot, E_f, then one per slot.
        Returns ``t_int, j_int, r_f, hz_f`` (hz_f: (..., F))."""
        elem = tables["element"][state]  # (..., S)
        h = unit_hazards(tensor, elem, u[..., 3:], u_run)
        h_int = jnp.where(tables["intrinsic"][state], h, 0.0)
        cum = jnp.cumsum(h_int, axis=-1)
        H = cum[..., -1]
        e_int = -jnp.log1p(-u[..., 0])
        start = jnp.maximum(t_start, t_hab).astype(jnp.float32)
        t_int = jnp.where(H > 0, start + e_int / jnp.where(H > 0, H, 1.0), jnp.inf)
        w = jnp.minimum(u[..., 1] * H, jnp.nextafter(H, 0.0))
        slot = jnp.sum(cum[..., :-1] <= w[..., None], axis=-1)
        j_int = jnp.take_along_axis(tables["target"][state], slot[..., None], -1)[..., 0]
        hz_f = jnp.where(
            tables["f_ok"][state], jnp.take_along_axis(h, tables["f_slot"][state], -1), 0.0
        )
        # Strictly positive (also for a certain transition, h = inf), so that "r ≤ 0" alone
        # says a clock crossed.
        tiny = jnp.finfo(jnp.float32).tiny
        r_f = jnp.maximum(-jnp.log1p(-u[..., 2]), tiny)
        if scaled:
            h_f = hz_f[..., 0]
            r_f = jnp.where(h_f > 0, jnp.maximum(r_f / jnp.where(h_f > 0, h_f, 1.0), tiny), jnp.inf)
        return t_int, j_int.astype(jnp.uint8), r_f, hz_f

    def init_fn(run_key, tensor: TransitionTensor) -> ClockState:
        k = jax.random.fold_in(run_key, 0)
        lattice = jnp.where(active, 0, INERT).astype(jnp.uint8)
        t_hab = onset(jax.random.fold_in(k, 3))
        u_run = jax.random.uniform(jax.random.fold_in(k, 2), (len(tensor.elements),))
        u = jax.random.uniform(jax.random.fold_in(k, 1), shape + (3 + S,))
        t_int, j_int, r_f, hz_f = enter(tensor, lattice.astype(jnp.int32), 0, t_hab, u, u_run)
        hz_f = jnp.zeros((0,) + shape, jnp.float32) if scaled else jnp.moveaxis(hz_f, -1, 0)
        # Known without counting (counting a constant lattice makes XLA constant-fold it slowly).
        counts = jnp.array([geo.V0, 0, 0, 0], jnp.int32)
        return ClockState(
            lattice, t_int, j_int, r_f, hz_f, jnp.zeros(shape, jnp.int32), t_hab, counts, u_run
        )

    # Fast path: forcing only by neighbours in one state (the paper's colonization by TCs)
    # and at most one forced slot per state. Then the forced clocks are advanced around the
    # (few) forcing cells only, and counts are kept in the low bits of a per-cell flag byte.
    sparse_forced = scaled and len(lay.counted) == 1
    dy, dx = (jnp.asarray(v) for v in np.array(
        [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)]).T)

    def neighbours(idx):
        """(K,) flat indices (sentinel N) → (8K,) their Moore neighbours in the box."""
        # Repeated by a gather, not a broadcast: a broadcast lets XLA fuse the whole of
        # `select` into every one of the 8K neighbour indices (≈ 1 ms more per step at R = 100).
        rep = idx[jnp.arange(8 * idx.size, dtype=jnp.int32) // 8].reshape(-1, 8)
        y, x = rep // n + dy, rep % n + dx
        inside = (rep < N) & (y >= 0) & (y < n) & (x >= 0) & (x < n)
        return jnp.where(inside, y * n + x, N).ravel()

    def gated(F, lat, t_hab, t):
        return jnp.where((lat == 0) & (t < t_hab), 0.0, F) if gate_onset else F

    def forced_dense(lat, rf, hzf, t_hab, t):
        """Every cell: counts (C, N) uint8, thresholds after this step's forced hazard."""
        counts = perceive(lat.reshape(shape), lay.counted).reshape(-1, N)
        n_f = slot_multipliers(lat, counts, f_source, base=0.0)  # (F, N)
        F = gated(n_f[0] if scaled else jnp.sum(hzf * n_f, axis=0), lat, t_hab, t)
        return counts, rf - F

    # The sparse forced update and the event processing are loops over rounds of a fixed
    # buffer. They are written per run and vmapped *inside* a loop whose trip count is the
    # largest over the batch: a while loop under vmap would instead select over every carried
    # lattice-sized array at every round (measured 20x slower with 4 runs).
    def force_round(first, size, src, lat, rf, aux, t_hab, t):
        """A round of forcing cells (ranks ``first .. first + size − 1``): each adds 1 to the
        forcing count (``aux``, bits 0–3) of each of its neighbours and advances their forced
        clocks by one neighbour-step (``r_f`` is in neighbour-steps; it is inf in states without
        a forced channel). Every decrement is the same 1, so the result does not depend on how
        the forcing cells are split into rounds."""
        nb = neighbours(select(src, first, size, N))
        aux = aux.at[nb].add(jnp.uint8(1), mode="drop")
        dec = jnp.float32(1.0)
        if gate_onset:
            c = jnp.minimum(nb, N - 1)
            dec = jnp.where((lat[c] == 0) & (t < t_hab[c]), 0.0, dec)
        return rf.at[nb].add(-dec, mode="drop"), aux

    def flag_events(key, st, aux, rf, t):
        """Add this step's reset hits to ``aux`` (bit 6) and pack every cell with an event: an
        intrinsic clock due, a hit, or a forced clock crossed (thresholds are > 0 between
        events, so ``r ≤ 0`` says it crossed this step)."""
        k_hit = jax.random.fold_in(key, 0)
        if hit_indices is not None:
            hi = hit_indices(k_hit, t)
            aux = aux.at[hi].set(aux.at[hi].get(mode="fill", fill_value=0) | 64, mode="drop")
        else:
            aux = aux | jnp.where(hit_mask(k_hit, t).ravel(), 64, 0).astype(jnp.uint8)
        return aux, pack((st.t_int.ravel() < t + 1) | (aux >= 64) | (rf <= 0))

    def process(first, size, flat, packed, aux, counts, key, st, tensor, t):
        """A round of event cells of one run (ranks ``first .. first + size − 1``): apply each
        one's transition and redraw the clocks of cells that entered a new state. Each cell is
        processed in exactly one round and only its own entries change, so reading the carried
        arrays gives start-of-step values (synchronous update); neighbour counts were taken
        before any round."""
        lat, t_int, j_int, rf, hzf, entered, cen = flat
        idx = select(packed, first, size, N)
        ok = idx < N
        i = jnp.minimum(idx, N - 1)
        s0 = lat[i].astype(jnp.int32)
        k_cells = jax.random.fold_in(key, 1)
        u = jax.vmap(lambda c: jax.random.uniform(jax.random.fold_in(k_cells, c), (4 + S,)))(i)
        a = aux[i]
        hit = (a & 64) > 0
        # This step's forced terms of the event cells, from the start-of-step counts.
        per_state = (a & 15)[:, None] if counts is None else counts[:, i].T  # (K, C)
        src = tables["f_source"][s0]  # (K, F)
        n_k = jnp.where(
            tables["f_ok"][s0], jnp.take_along_axis(per_state, src, -1), 0
        ).astype(jnp.float32)
        t_hab_c = st.t_hab.ravel()[i]
        if gate_onset:
            n_k = jnp.where(((s0 == 0) & (t < t_hab_c))[:, None], 0.0, n_k)
        terms = n_k if scaled else hzf[:, i].T * n_k
        Fc = terms.sum(-1)
        t_int_c, r_now = t_int[i], rf[i]
        r_before = r_now + Fc
        fire_i = t_int_c < t + 1
        fire_f = r_now <= 0
        # The earlier crossing wins: the competing-hazards split h_c / H (§3).
        phi_i = jnp.where(fire_i, t_int_c - t, jnp.inf)
        phi_f = jnp.where(fire_f, r_before / jnp.where(Fc > 0, Fc, 1.0), jnp.inf)
        cum = jnp.cumsum(terms, -1)
        w = jnp.minimum(u[:, 0] * cum[:, -1], jnp.nextafter(cum[:, -1], 0.0))
        fs = jnp.sum(cum[:, :-1] <= w[:, None], -1)
        f_main = jnp.take_along_axis(tables["f_slot"][s0], fs[:, None], -1)[:, 0]
        f_target = jnp.take_along_axis(tables["target"][s0], f_main[:, None], -1)[:, 0]
        regular = jnp.where(phi_i <= phi_f, j_int[i].astype(jnp.int32), f_target)
        new = jnp.where(hit, categorical_from_rows(u[:, 0], reset_rows(tensor), s0), regular)
        changed = ok & (new != s0)
        t_int_e, j_int_e, r_f_e, hz_f_e = enter(tensor, new, t + 1, t_hab_c, u[:, 1:], st.u_run)
        # A hit cell that keeps its state has this step excluded from its clocks: the
        # forced threshold is restored and the intrinsic event (if running) moves one later.
        skipped = t_int_c + jnp.where(t >= t_hab_c, 1.0, 0.0)
        to, any_ = jnp.where(changed, idx, N), jnp.where(ok, idx, N)
        delta = (jax.nn.one_hot(new, N_STATES, dtype=jnp.int32)
                 - jax.nn.one_hot(s0, N_STATES, dtype=jnp.int32))
        lat = lat.at[to].set(new.astype(jnp.uint8), mode="drop")
        t_int = t_int.at[any_].set(jnp.where(changed, t_int_e, skipped), mode="drop")
        j_int = j_int.at[to].set(j_int_e, mode="drop")
        rf = rf.at[any_].set(jnp.where(changed, r_f_e, r_before), mode="drop")
        if not scaled:
            hzf = hzf.at[:, to].set(hz_f_e.T, mode="drop")
        entered = entered.at[to].set(t + 1, mode="drop")
        return lat, t_int, j_int, rf, hzf, entered, cen + jnp.sum(jnp.where(changed[:, None], delta, 0), 0)

    def in_rounds(total, big, body, carry):
        """``body(first, size, carry)`` over the ranks ``[0, max(total))`` (``total``: (B,) event
        or forcing cells per member): rounds of ``big`` while a full one is left, then rounds of
        ``big / 4``. A round costs in proportion to its buffer, so a step pays for fewer than
        ``big / 4`` empty slots (one size for every step was up to 1.4x slower, at R = 100)."""
        most, small = jnp.max(total), max(big // 4, 1)
        n_big = most // big
        carry = lax.fori_loop(0, n_big, lambda r, c: body(r * big, big, c), carry)
        n_small = (most - n_big * big + small - 1) // small
        return lax.fori_loop(0, n_small, lambda r, c: body(n_big * big + r * small, small, c), carry)

    def batch_step_fn(st: ClockState, t, run_keys, tensor: TransitionTensor) -> ClockState:
        """One step for a batch of runs (leading axis of every leaf of ``st``, ``run_keys``
        and ``tensor``)."""
        B = run_keys.shape[0]
        keys = jax.vmap(lambda k: jax.random.fold_in(jax.random.fold_in(k, 1), t))(run_keys)
        lat, t_hab = st.lattice.reshape(B, N), st.t_hab.reshape(B, N)
        hzf = st.hz_f.reshape(B, st.hz_f.shape[1], N)
        # aux per cell: bit 6 hit, bits 0–3 forcing-neighbour count (fast path).
        if sparse_forced:
            # Cost grows with the number of forcing cells, not the lattice. (A lax.cond to a
            # dense update at high occupancy made every step 3x slower: it copies r_f.)
            src = jax.vmap(pack)(lat == lay.counted[0])
            n_src = src[2][:, -1]
            r_f, aux = in_rounds(n_src, K_f, lambda first, size, c: jax.vmap(
                lambda *a: force_round(first, size, *a, t))(src, lat, *c, t_hab),
                (st.r_f.reshape(B, N), jnp.zeros((B, N), jnp.uint8)))
            counts = None
        else:
            counts, r_f = jax.vmap(forced_dense, (0, 0, 0, 0, None))(lat, st.r_f.reshape(B, N), hzf, t_hab, t)
            aux = jnp.zeros((B, N), jnp.uint8)
        aux, packed = jax.vmap(flag_events, (0, 0, 0, 0, None))(keys, st, aux, r_f, t)
        flat = (lat, st.t_int.reshape(B, N), st.j_int.reshape(B, N), r_f, hzf,
                st.entered.reshape(B, N), st.census)

        def one_round(first, size, f):
            return jax.vmap(
                lambda f_, p_, a_, c_, k_, s_, tens_: process(first, size, f_, p_, a_, c_, k_, s_, tens_, t),
                (0, 0, 0, None if counts is None else 0, 0, 0, 0),
            )(f, packed, aux, counts, keys, st, tensor)

        flat = in_rounds(packed[2][:, -1], K, one_round, flat)
        lat, t_int, j_int, rf, hzf, entered, cen = flat
        full = (B,) + shape
        return ClockState(
            lat.reshape(full), t_int.reshape(full), j_int.reshape(full), rf.reshape(full),
            hzf.reshape(st.hz_f.shape), entered.reshape(full), st.t_hab, cen, st.u_run,
        )

    def step_fn(st: ClockState, t, run_key, tensor: TransitionTensor) -> ClockState:
        one = jax.tree.map(lambda x: x[None], (st, run_key, tensor))
        return jax.tree.map(lambda x: x[0], batch_step_fn(one[0], t, one[1], one[2]))

    return Model(init_fn, step_fn, lambda state: state.census, lay, batch_step_fn)

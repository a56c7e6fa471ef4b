"""A differentiable (relaxed) step of the GHZ automaton: straight-through Gumbel-softmax.

Implements docs/model.md §3 (one step: resets, competing hazards, onset) with another sampler
of the same rule (docs/model.md §10.3): the hazards come from
:func:`~ghz_jax.model.slot_hazards`, exactly as in the exact step, and only the draw differs.
§2 spreads (``"none"``, ``"run"``, ``"entry"``), §4 onset and §5 resets are those of
:class:`~ghz_jax.kernels.ExactKernel`, whose initial state this module reuses.

Per cell and state ``i`` the categories are ``c = 0`` (stay) and ``c = 1..S`` (the slots of
``i``), with log-probabilities ``−H`` and ``log(1 − e^{−H}) + log(h_s/H)`` (§3 step 3).

* ``mode="st"`` (default, straight-through): the forward sample is the exact step's own
  draw (:func:`~ghz_jax.model.sample_exact` on the same uniform), so with the same run key the
  hard lattice is *bit-identical* to :class:`~ghz_jax.kernels.ExactKernel`'s. The backward pass
  uses ``softmax((logits + G)/T)`` with Gumbel noise ``G`` drawn *conditionally on the
  forward category* (top-down Gumbel sampling, Maddison et al. 2014), so ``(hard, soft)``
  has the joint law of the usual Gumbel-max / Gumbel-softmax pair and the gradient is the
  standard straight-through Gumbel-softmax estimator, ``hard + soft − stop_gradient(soft)``.
* ``mode="soft"``: the forward pass carries ``softmax((logits + G)/T)`` itself, with
  unconditional Gumbels (so it is a smooth function of the parameters at fixed keys). The
  bookkeeping lattice follows the Gumbel-max category ``argmax(logits + G)``.

The carried lattice value is ``x``, ``(4, n, n)`` float (one-hot in ``"st"``, relaxed in
``"soft"``, zero on inert cells); neighbour counts are the box sums of its channels
(:func:`~ghz_jax.model.perceive_onehot`), so colonization is differentiable. The update is
linear in ``x``: ``x' = Σ_i x_i · A_i(y_i)``, where branch ``i`` is the step a cell *in state
i* would take with the same uniforms and ``A_i`` maps its categories to target states. The
occupied branch gives the forward value; the others carry the derivative of "had the cell
been in state i", without which a gradient would stop at the first transition of a chain
such as 0 → 1 → 2 → 3. In ``"st"`` the off-state branches enter with ``x_i = 0``, so only
their hard draws matter and the relaxed sample is computed once, for the occupied state.

Gradients: reset hits, reset outcomes and onset steps are fixed given the key (no gradient);
spread ``"run"`` is reparameterized (τ = τ̄ + δτ(2u − 1)); spread ``"entry"`` keeps the
exact per-cell draws for the occupied state (reparameterized the same way) and gives the
other branches a fresh draw each step (they are counterfactual and hold no drawn τ).

Keys follow :class:`~ghz_jax.kernels.ExactKernel` (docs/model.md §11): step ``t`` uses
``key = fold_in(fold_in(run_key, 1), t)`` with ``fold_in(key, 0)`` hits, ``1`` the per-cell
uniform, ``2`` entry redraws, and adds ``3`` (Gumbel uniforms) and ``4`` (counterfactual entry
draws). The uniforms are ``jax.random.uniform``'s bits, computed by an unrolled Threefry
(:func:`uniform`: about 4× faster on a CPU, where jax's own is a rolled loop).

``RelaxedKernel(fused=True)`` (:func:`_fused_step`) computes the ``"st"`` estimator in one
fused pass: the same forward values, the relaxed sample only under differentiation (a custom
JVP), selects instead of per-branch dense weights; its Gumbel uniforms (stream ``3``) are
``S + 1`` per cell, both words of each Threefry output (:func:`uniform_planes`).
:func:`reattach_hazards` serves warm starts (``rollout(..., grad_from=t)``).
"""

from __future__ import annotations

import functools
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import (
    DT_MYR,
    INERT,
    N_STATES,
    STEP_COUNTERFACTUAL,
    STEP_ENTRY,
    STEP_GUMBEL,
    STEP_HITS,
    STEP_UNIFORM,
    Galaxy,
    Layout,
    ParameterError,
    PolarGeometry,
    Problem,
    Resets,
    SlotWeights,
    TensorStructure,
    TransitionTensor,
    below,
    categorical_from_rows,
    draw_tau,
    entry_hazards,
    hazard_from_tau,
    layout,
    make_hit_fn,
    perceive_onehot,
    region_census,
    reset_rows,
    sample_exact,
    setting_weights,
    slot_hazards,
    sojourn_hazards,
    step_key,
    stream,
)
from ._base import Kernel, Model
from ._exact import CellState, ExactKernel, init_cells, unit_hazards

#: Default Gumbel-softmax temperature; see experiments/inference_results.md for the bias and
#: cosine similarity of the gradient against the exact one at several temperatures.
DEFAULT_TEMPERATURE = 0.25
MODES = ("st", "soft")


class RelaxedState(NamedTuple):
    """Per-run state of the relaxed automaton (a pytree).

    ``cell``: the exact step's :class:`~ghz_jax.kernels.CellState` (hard lattice, hazards,
    entry steps, onset), so :func:`ghz_jax.model.tc_age` applies to ``state.cell``.
    ``x``: ``(4, n, n)`` float32 lattice value carrying gradients (one-hot of
    ``cell.lattice`` in mode ``"st"``; zero on inert cells)."""

    cell: CellState
    x: jax.Array


# ----------------------------------------------------------------------------- random numbers
_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))


def _threefry2x32(k1, k2, x1, x2):
    """jax's Threefry-2x32 hash (20 rounds), written out as plain integer operations.

    The same arithmetic as ``jax._src.random.threefry2x32``, whose CPU lowering is a rolled
    five-iteration loop that materializes every intermediate array; unrolled, XLA fuses the
    whole hash into one elementwise loop (about 4× faster on a CPU, bit for bit the same)."""
    ks = (k1, k2, k1 ^ k2 ^ np.uint32(0x1BD11BDA))
    x0, x1 = x1 + ks[0], x2 + ks[1]
    for r in range(5):
        for d in _ROTATIONS[r % 2]:
            x0 = x0 + x1
            x1 = x0 ^ ((x1 << np.uint32(d)) | (x1 >> np.uint32(32 - d)))
        x0 = x0 + ks[(r + 1) % 3]
        x1 = x1 + ks[(r + 2) % 3] + np.uint32(r + 1)
    return x0, x1


def _fast_uniform_applies(key, shape) -> bool:
    """Whether :func:`uniform` can reproduce ``jax.random.uniform`` itself: a raw ``(2,)``
    uint32 key of the default Threefry implementation, in its partitionable layout."""
    key = jnp.asarray(key)
    return (key.dtype == jnp.uint32 and key.shape == (2,) and int(np.prod(shape)) < 2**32
            and str(jax.config.jax_default_prng_impl) == "threefry2x32"
            and bool(jax.config.jax_threefry_partitionable))


def _words(key, shape: tuple[int, ...]):
    """The two 32-bit output words of Threefry-2x32 of each element's flat index (jax's
    partitionable counter layout), ``shape`` each."""
    key = jnp.asarray(key)
    idx = jax.lax.iota(jnp.uint32, int(np.prod(shape))).reshape(shape)
    return _threefry2x32(key[0], key[1], jnp.zeros_like(idx), idx)


def _to_unit(bits, minval: float = 0.0):
    """uint32 bits → float32 in ``[minval, 1)``, as ``jax.random.uniform`` makes them."""
    bits = (bits >> np.uint32(9)) | np.uint32(0x3F800000)
    floats = jax.lax.bitcast_convert_type(bits, jnp.float32) - jnp.float32(1.0)
    lo, hi = jnp.float32(minval), jnp.float32(1.0)
    return jax.lax.max(lo, floats * (hi - lo) + lo)


def uniform(key, shape: tuple[int, ...], minval: float = 0.0) -> jax.Array:
    """``jax.random.uniform(key, shape, float32, minval, 1.0)``, bit for bit, faster on a CPU.

    The bits are Threefry-2x32 of the flat element index (jax's partitionable layout, the
    default), by :func:`_threefry2x32`; they become floats exactly as ``jax.random.uniform``
    makes them. Falls back to ``jax.random.uniform`` for any other key type or PRNG setting."""
    if not _fast_uniform_applies(key, shape):
        return jax.random.uniform(key, shape, minval=minval)
    b0, b1 = _words(key, shape)
    return _to_unit(b0 ^ b1, minval)


def uniform_planes(key, n: int, shape: tuple[int, ...], minval: float = 0.0) -> jax.Array:
    """``(n,) + shape`` independent uniforms in ``[minval, 1)`` from ``⌈n/2⌉`` Threefry-2x32
    evaluations per cell, both 32-bit output words of each (``jax.random.uniform`` combines
    the two words into one number, so this is half its cost; the values differ from it)."""
    m = -(-n // 2)
    if not _fast_uniform_applies(key, (m,) + shape):
        return jax.random.uniform(key, (n,) + shape, minval=minval)
    b0, b1 = _words(key, (m,) + shape)
    return _to_unit(jnp.concatenate([b0, b1])[:n], minval)


# ----------------------------------------------------------------------------- CPU helpers
def _cells(a, nd: int):
    """``(S,)`` per-slot values as ``(S, 1, …)``, broadcasting against ``nd`` cell axes."""
    return jnp.reshape(a, a.shape + (1,) * nd)


def _select(index, table, default):
    """``table[index]`` for a small static table, by selects (a gather from a tiny table costs
    more than the whole elementwise step on a CPU); ``default`` where no entry matches."""
    out = default
    for j, value in enumerate(table.tolist() if isinstance(table, np.ndarray) else table):
        out = jnp.where(index == j, value, out)
    return out


def _materialized(t, fn):
    """``fn()``, computed once and stored.

    XLA on a CPU fuses cheap elementwise producers into every consumer, so a hash or a draw
    read by several fusions is recomputed in each (and ``optimization_barrier`` is removed
    before fusion). The branches of a conditional are a boundary it does not fuse across;
    both branches are ``fn``, so the (unbatched) predicate does not matter."""
    return jax.lax.cond(t >= 0, fn, fn)


# ----------------------------------------------------------------------------- the sampler
def category_logits(h: jax.Array) -> jax.Array:
    """``(S + 1, ...)`` log-probabilities of (stay, slot 1..S) from slot hazards ``h``.

    ``h`` is ``(S, ...)`` (docs/model.md §3 step 3); zero-hazard slots get ``−inf``.
    Gradient-safe at ``h = 0`` (the double-``where`` keeps ``log 0`` out of the backward
    pass)."""
    H = h.sum(0)
    pos_H = H > 0
    H_safe = jnp.where(pos_H, H, 1.0)
    pos = h > 0
    h_safe = jnp.where(pos, h, 1.0)
    log_q = jnp.log(-jnp.expm1(-H_safe))
    slots = jnp.where(pos, log_q + jnp.log(h_safe) - jnp.log(H_safe), -jnp.inf)
    return jnp.concatenate([-H[None], slots], 0)


def gumbel(v: jax.Array) -> jax.Array:
    """Standard Gumbel variates from uniforms ``v`` in (0, 1)."""
    return -jnp.log(-jnp.log(v))


def conditional_perturbed(logits: jax.Array, k: jax.Array, v: jax.Array) -> jax.Array:
    """Perturbed logits ``logits + G`` with ``G`` Gumbel noise conditioned on ``argmax = k``.

    Top-down sampling (Maddison et al. 2014): the maximum is ``Gumbel(logsumexp)``, every
    other category a Gumbel truncated below it. The noise is constant for autodiff, so the
    result differentiates as ``logits + G`` with ``G`` fixed.

    Args:
        logits: ``(C, ...)`` float log-probabilities, ``−inf`` for impossible categories.
        k: ``(...)`` int, the category the perturbed maximum must fall on.
        v: ``(C + 1, ...)`` uniforms in (0, 1).

    Returns:
        ``(C, ...)`` perturbed logits, ``−inf`` where ``logits`` is.
    """
    valid = logits > -jnp.inf
    lg = jax.lax.stop_gradient(jnp.where(valid, logits, 0.0))
    top = jax.nn.logsumexp(jax.lax.stop_gradient(logits), axis=0) + gumbel(v[0])
    others = -jnp.logaddexp(-top, -(lg + gumbel(v[1:])))
    chosen = jnp.arange(logits.shape[0]).reshape((-1,) + (1,) * k.ndim) == k
    noise = jnp.where(valid, jnp.where(chosen, top, others) - lg, 0.0)
    return jnp.where(valid, logits + noise, -jnp.inf)


def sample_categories(h, u, v, temperature, mode: str = "st"):
    """One relaxed categorical draw per cell from slot hazards (docs/model.md §3 step 3, §10.3).

    Args:
        h: ``(S, ...)`` slot hazards per step (:func:`~ghz_jax.model.slot_hazards`).
        u: ``(...)`` the exact step's uniform (used by ``"st"``).
        v: ``(S + 2, ...)`` Gumbel uniforms in (0, 1).
        temperature: the Gumbel-softmax temperature ``T`` (may be traced).
        mode: ``"st"`` (straight-through, default) or ``"soft"``.

    Returns:
        ``(k, y)``: ``k`` ``(...)`` int32 hard category (0 stay, ``1 + s`` slot ``s``); ``y``
        ``(S + 1, ...)`` float weights: ``one_hot(k)`` in value with the relaxed sample's
        gradient (``"st"``), or the relaxed sample itself (``"soft"``).

    Raises:
        ValueError: an unknown ``mode``.
    """
    logits = category_logits(h)
    C = logits.shape[0]
    if mode == "st":
        moved, slot = sample_exact(u, jax.lax.stop_gradient(h))  # the hard draw has no gradient
        k = jnp.where(moved, 1 + slot, 0).astype(jnp.int32)
        soft = jax.nn.softmax(conditional_perturbed(logits, k, v) / temperature, axis=0)
        hard = jax.nn.one_hot(k, C, axis=0, dtype=soft.dtype)
        return k, hard + (soft - jax.lax.stop_gradient(soft))  # exactly one_hot(k) in value
    if mode == "soft":
        pert = logits + gumbel(v[:C])
        return jnp.argmax(pert, 0).astype(jnp.int32), jax.nn.softmax(pert / temperature, axis=0)
    raise ValueError(f"mode={mode!r}: allowed {MODES}")


# ----------------------------------------------------------------------------- the model
def branch_targets(lay: Layout) -> np.ndarray:
    """``(5, S + 1)`` static target state of each category (stay, slots) of each row.

    Rows are the states 0–3 and the inert value; stay leads to the row itself."""
    stay = np.arange(lay.target.shape[0], dtype=np.int32)[:, None]
    return np.concatenate([stay, lay.target], 1)


class _Draws(NamedTuple):
    """The random numbers and fixed inputs of one relaxed step (all ``(…, n, n)``)."""

    u: jax.Array  # the exact step's uniform
    v: jax.Array  # (S + 2, n, n) Gumbel uniforms
    hit: jax.Array  # bool, a reset hit this step
    habitable: jax.Array  # bool, past the onset
    u_cf: jax.Array | None  # (S, n, n) counterfactual entry draws (spread "entry")
    weights: SlotWeights | None  # the setting's slot weights (docs/model.md §15)


def _branch(i: int, cell: CellState, counts, draws: _Draws, tensor, lay: Layout, mode: str,
            temperature, dtype):
    """The step a cell *in state i* would take with this step's draws: ``(4, n, n)`` weights
    of the target states and the hard target."""
    shape = cell.lattice.shape
    targets = branch_targets(lay)
    lattice_i = jnp.full(shape, i, jnp.uint8)
    if tensor.spread == "entry":
        hz = jnp.where(cell.lattice == i, cell.hz, entry_hazards(tensor, lay, lattice_i, draws.u_cf))
    else:
        hz = unit_hazards(cell._replace(lattice=lattice_i), tensor.spread)
    h = slot_hazards(lattice_i, hz, counts, lay, draws.habitable, draws.weights)
    # A hit applies P[i, :, 5] and nothing else (§3 step 1), with the step's u.
    r = categorical_from_rows(draws.u, reset_rows(tensor), i)
    if mode == "st":
        moved, slot = sample_exact(draws.u, jax.lax.stop_gradient(h))
        hard = jnp.where(draws.hit, r, jnp.asarray(targets[i])[jnp.where(moved, 1 + slot, 0)])
        return jax.nn.one_hot(hard, N_STATES, axis=0, dtype=dtype), hard
    k, y = sample_categories(h, draws.u, draws.v, temperature, "soft")
    w = jnp.stack([
        jnp.where(draws.hit, (r == j).astype(dtype), y[targets[i] == j].sum(0))
        for j in range(N_STATES)
    ])
    return w, jnp.where(draws.hit, r, jnp.asarray(targets[i])[k])


def _straight_through(cell: CellState, counts, draws: _Draws, tensor, lay: Layout, temperature):
    """``(4, n, n)`` zero in value, carrying the occupied state's relaxed-sample gradient (the
    other branches enter with ``x_i = 0``, so it is added once)."""
    targets = branch_targets(lay)
    h = slot_hazards(cell.lattice, unit_hazards(cell, tensor.spread), counts, lay, draws.habitable,
                     draws.weights)
    _, y = sample_categories(h, draws.u, draws.v, temperature, "st")
    dy = jnp.where(draws.hit, 0.0, y - jax.lax.stop_gradient(y))
    to = jnp.moveaxis(jnp.asarray(targets)[cell.lattice.astype(jnp.int32)], -1, 0)
    return sum(dy[c] * jax.nn.one_hot(to[c], N_STATES, axis=0) for c in range(lay.n_slots + 1))


def _entry_hazards(tensor: TransitionTensor, lay: Layout, lattice, u) -> jax.Array:
    """:func:`~ghz_jax.model.entry_hazards` (bit for bit, derivatives included), with the
    per-state element tables applied by selects instead of gathers."""
    lat, nd = lattice.astype(jnp.int32)[None], lattice.ndim
    rows = [np.maximum(row, 0) for row in lay.element]  # (S,) element of each slot, per state
    tau = _select(lat, [_cells(tensor.tau_myr[r], nd) for r in rows], tensor.tau_myr[0])
    dtau = _select(lat, [_cells(tensor.dtau_myr[r], nd) for r in rows], tensor.dtau_myr[0])
    live = _select(lat, [_cells(row >= 0, nd) for row in lay.element], False)
    return jnp.where(live, hazard_from_tau(draw_tau(tau, dtau, u), tensor.conversion), 0.0)


def _settle(state: CellState, new, t, key, tensor: TransitionTensor, lay: Layout) -> CellState:
    """:func:`~ghz_jax.kernels._exact.settle` (entry steps, spread-``"entry"`` redraws from the
    step's ``STEP_ENTRY`` stream), bit for bit: the redraws by :func:`uniform` and
    :func:`_entry_hazards`."""
    changed = new != state.lattice
    entered = jnp.where(changed, t + 1, state.entered)
    hz = state.hz
    if tensor.spread == "entry":
        u_s = _materialized(t, lambda: uniform(stream(key, STEP_ENTRY), hz.shape))
        hz = jnp.where(changed[None], _entry_hazards(tensor, lay, new, u_s), hz)
    return CellState(new, hz, entered, state.t_hab)


# ----------------------------------------------------------------------------- the fused step
def _draw(u, h):
    """:func:`~ghz_jax.model.sample_exact` (bit for bit), with a cumulative sum of up to two
    slots written out instead of XLA's reduce-window."""
    if h.shape[0] > 2:
        return sample_exact(u, h)
    cum = [h[0]] if h.shape[0] == 1 else [h[0], h[0] + h[1]]
    H = cum[-1]
    q = -jnp.expm1(-H)
    w = below(u / jnp.where(q > 0, q, 1.0) * H, H)
    slot = (cum[0] <= w).astype(jnp.int32) if len(cum) == 2 else jnp.zeros(u.shape, jnp.int32)
    return u < q, slot


def _soft_tangent(h, dh, k, v, inv_t, power):
    """``S + 1`` planes (stay, slots): the tangent of the relaxed sample
    ``softmax((logits(h) + G)/T)`` at fixed noise ``G``, the Gumbels conditioned on the
    category ``k`` (the default ``"st"`` mode's estimator, :func:`sample_categories`).

    The sample by the exponential race: with category probabilities ``p_c`` (stay
    ``e^{−H}``, slot ``s`` ``(1 − e^{−H}) h_s/H``) and exponential variates ``E = −ln v``, the
    winner ``k`` arrives at ``E₀`` and every other category at ``E₀ + E_c/p_c`` (``v[0]`` the
    winner's, ``v[1 + j]`` the ``j``-th other category's), so ``soft_c ∝ r_c^{1/T}`` with
    ``r_c = E₀ p_c/(E₀ p_c + E_c)`` and ``r_k = 1``: two logarithms and no exponential at an
    integer ``1/T = power``. Its tangent is ``soft ⊙ (dℓ − ⟨soft, dℓ⟩)/T`` with the
    log-probabilities' ``dℓ_stay = −dH`` and ``dℓ_s = dh_s/h_s + (1/(e^H − 1) − 1/H) dH``
    (the bracket by its series below ``H = 10⁻²``)."""
    S = h.shape[0]
    H, dH = sum(h[s] for s in range(S)), sum(dh[s] for s in range(S))
    q = -jnp.expm1(-H)
    p0, pos, finite = 1.0 - q, H > 0, jnp.isfinite(H)
    inv_h = 1.0 / jnp.where(pos, H, 1.0)
    scale = jnp.where(pos & finite, q * inv_h, 0.0)
    probs = [p0] + [jnp.where(finite, h[s] * scale, (h[s] == jnp.inf).astype(h.dtype))
                    for s in range(S)]
    e0 = -jnp.log(v[0])
    w = []  # r^{1/T} of the j-th category other than k
    for j in range(S):
        a = e0 * _select(k, [probs[j if j < c else j + 1] for c in range(S + 1)], probs[j + 1])
        r = a / (a - jnp.log(v[1 + j]))
        w.append(jax.lax.integer_pow(r, power) if power else jnp.exp(jnp.log(r) * inv_t))
    inv_total = 1.0 / (1.0 + sum(w))
    soft = [inv_total * jnp.where(k == c, 1.0, _select(k, [w[c - (c > kk)] if c != kk else 0.0
                                                           for kk in range(S + 1)], 0.0))
            for c in range(S + 1)]
    small = H < 1e-2
    bracket = jnp.where(small, -0.5 + H / 12.0, p0 / jnp.where(small, 1.0, q) - inv_h) * dH
    live = [h[s] > 0 for s in range(S)]
    dl = [-dH] + [jnp.where(live[s], dh[s] / jnp.where(live[s], h[s], 1.0) + bracket, 0.0)
                  for s in range(S)]
    mean = sum(sc * dc for sc, dc in zip(soft, dl))
    return tuple(sc * (dc - mean) * inv_t for sc, dc in zip(soft, dl))


@functools.partial(jax.custom_jvp, nondiff_argnums=(5,))
def _soft_delta(t, h, k, v, inv_t, power):
    """``S + 1`` planes of zeros (stay, slots) whose tangent is the straight-through
    estimator's (:func:`_soft_tangent`; the default ``"st"`` mode's
    ``soft − stop_gradient(soft)``). The relaxed sample is computed only under
    differentiation (and :func:`_materialized`, by the step ``t``); ``v``, ``k`` and the
    temperature get no derivative. (Sums over the categories are written out: XLA's
    reductions over a short leading axis are slow on a CPU.)"""
    del t, v, inv_t, power
    zero = jnp.where(k >= 0, 0.0, 0.0).astype(h.dtype)  # batched as k is, under vmap
    return (zero,) * (h.shape[0] + 1)


@_soft_delta.defjvp
def _soft_delta_jvp(power, primals, tangents):
    t, h, k, v, inv_t = primals
    ds = _materialized(t, lambda: _soft_tangent(h, tangents[1], k, v, inv_t, power))
    return _soft_delta(t, h, k, v, inv_t, power), ds


def _inverse_power(temperature) -> int | None:
    """``1/T`` when the temperature is a static number whose inverse is an integer 1–16."""
    if isinstance(temperature, (int, float)) and temperature > 0:
        inv = 1.0 / temperature
        if abs(inv - round(inv)) < 1e-12 and 1 <= round(inv) <= 16:
            return round(inv)
    return None


def _reset_draws(u, tensor):
    """The response to a hit of a cell in each state 0–3 (:func:`categorical_from_rows` with
    the step's ``u``, bit for bit), the comparisons written out."""
    cum = jnp.cumsum(reset_rows(tensor), axis=-1)
    return [sum((cum[i, j] <= u).astype(jnp.int32) for j in range(cum.shape[1] - 1))
            for i in range(N_STATES)]


def _branch_hards(i: int, cell: CellState, counts, u, u_cf, hit, habitable, tensor,
                  lay: Layout, reset, weights: SlotWeights | None):
    """The hard target a cell *in state i* would take this step (the default mode's branch
    ``i``, bit for bit): its counterfactual hazards (spread ``"entry"``: a fresh draw from
    ``u_cf``), the step's ``u``, a hit's reset row, and the slots' weights."""
    elem = lay.element[i]
    if tensor.spread == "entry":
        hz = sojourn_hazards(tensor, _cells(jnp.asarray(elem), cell.lattice.ndim), u_cell=u_cf)
    else:
        hz = _cells(jax.lax.stop_gradient(cell.hz)[i], cell.lattice.ndim)
    counts = jax.lax.stop_gradient(counts)
    h = []
    for s in range(lay.n_slots):
        src = int(lay.source[i, s])
        mult = 1.0 if src == 0 else counts[src - 1].astype(jnp.float32)
        if weights is not None and weights.row[i, s] >= 0:
            mult = mult * weights.fields[weights.row[i, s]]
        h.append(jnp.where((mult > 0) & habitable, jax.lax.stop_gradient(hz[s]) * mult, 0.0))
    moved, slot = _draw(u, jnp.stack(jnp.broadcast_arrays(*h)))
    return jnp.where(hit, reset, jnp.where(moved, _select(slot, lay.target[i], i), i))


def _occupied_step(cell: CellState, h, u, hit, tensor, lay: Layout):
    """The exact step of the occupied state (no derivatives), int8 planes: ``(new, k, to,
    resets)``: the new lattice (bit for bit), the category (0 stay, ``1 + s`` slot ``s``), the
    ``S + 1`` target states of the categories, and the response to a hit in each state 0–3."""
    lat = cell.lattice.astype(jnp.int32)
    moved, slot = _draw(u, h)
    target = lat
    for i in range(N_STATES):
        target = jnp.where(lat == i, _select(slot, lay.target[i], i), target)
    resets = _reset_draws(u, tensor)
    new = jnp.where(hit, _select(lat, resets, INERT), jnp.where(moved, target, lat))
    k = jnp.where(moved, 1 + slot, 0)
    to = [lat] + [_select(lat, lay.target[:, s], INERT) for s in range(lay.n_slots)]
    return tuple(a.astype(jnp.int8) for a in (new, k)) + tuple(
        tuple(a.astype(jnp.int8) for a in group) for group in (to, resets))


def _fused_step(cell: CellState, x, t, key, tensor, lay: Layout, hit_fn, temperature, weights):
    """One step of :class:`RelaxedKernel` ``(mode="st", fused=True)``: ``(cell, x)``.

    The forward lattice is the exact step's (bit for bit, as in the default ``"st"`` mode);
    ``x`` is its one-hot, and its tangent is the default mode's: the branches' hard targets
    carry ``dx_i``, and the occupied state's relaxed sample (:func:`_soft_delta`) adds its
    derivative. The random numbers are the default mode's but for the Gumbel uniforms:
    ``S + 1`` per cell (the winner's and one per other category) by :func:`uniform_planes`,
    instead of ``S + 2`` by :func:`uniform`, so the gradient has the default's law but not its
    value key by key. Selects replace the dense per-branch weights and table gathers, each
    plane read by several fusions is stored once (:func:`_materialized`), and the relaxed
    sample is computed only under differentiation."""
    shape, S = cell.lattice.shape, lay.n_slots
    counts = perceive_onehot(x, lay.counted)
    hit, habitable = hit_fn(stream(key, STEP_HITS), t), t >= cell.t_hab
    h = slot_hazards(cell.lattice, unit_hazards(cell, tensor.spread), counts, lay, habitable,
                     weights)
    entry = tensor.spread == "entry"
    u, u_cf = _materialized(t, lambda: (
        uniform(stream(key, STEP_UNIFORM), shape),
        uniform(stream(key, STEP_COUNTERFACTUAL), (S,) + shape) if entry else None))
    sg = jax.lax.stop_gradient
    new, k, to, resets = _materialized(t, lambda: _occupied_step(sg(cell), sg(h), u, hit,
                                                                  sg(tensor), lay))
    hards = _materialized(t, lambda: tuple(
        _branch_hards(i, sg(cell), sg(counts), u, u_cf, hit, habitable, sg(tensor), lay,
                      resets[i], weights).astype(jnp.int8) for i in range(N_STATES)))
    lat = cell.lattice.astype(jnp.int8)
    hards = [jnp.where(lat == i, new, hards[i]) for i in range(N_STATES)]
    v = _materialized(t, lambda: uniform_planes(stream(key, STEP_GUMBEL), S + 1, shape, 1e-12))
    ds = _soft_delta(t, h, k, v, 1.0 / temperature, _inverse_power(temperature))
    ds = [jnp.where(hit, 0.0, d) for d in ds]
    x_new = []
    for j in range(N_STATES):
        xj = (new == j).astype(x.dtype)
        for i in range(N_STATES):
            xj = xj + jnp.where(hards[i] == j, x[i] - sg(x[i]), 0.0)
        for c in range(S + 1):
            xj = xj + jnp.where(to[c] == j, ds[c], 0.0)
        x_new.append(xj)
    return _settle(cell, new.astype(jnp.uint8), t, key, tensor, lay), jnp.stack(x_new)


# ----------------------------------------------------------------------------- warm starts
def _reattached(hz, elem, tensor: TransitionTensor):
    """``hz`` (per-unit hazards of elements ``elem``, −1: none) in value, with the derivative
    with respect to ``tensor`` it would have had, had its timescales been drawn from this
    ``tensor`` with the same uniforms: the uniform of each draw is read back from the value,
    ``τ' = τ + δτ (2u − 1)`` (docs/model.md §2), so the derivative is that of
    ``hazard(τ + δτ (2u − 1))`` at fixed ``u`` (zero where the draw was clipped at dt)."""
    sg = jax.lax.stop_gradient
    e = jnp.maximum(elem, 0)
    tau, dtau = tensor.tau_myr[e], tensor.dtau_myr[e]
    rate = sg(hz) if tensor.conversion == "exp" else -jnp.expm1(-sg(hz))
    drawn = DT_MYR / jnp.where(rate > 0, rate, 1.0)  # τ' (the hazard is dt/τ' or its log)
    drawing = tensor.spread != "none"  # "none": the mean, never clipped
    spread = (sg(dtau) > 0) & drawing
    w = jnp.where(spread, (drawn - sg(tau)) / jnp.where(spread, sg(dtau), 1.0), 0.0)
    clipped = (drawn <= DT_MYR) & drawing
    live = hazard_from_tau(jnp.where(clipped, DT_MYR, tau + dtau * w), tensor.conversion)
    keep = (elem >= 0) & (rate > 0) & jnp.isfinite(live) & ~clipped
    return sg(hz) + jnp.where(keep, live - sg(live), 0.0)


def reattach_hazards(cell: CellState, tensor: TransitionTensor) -> CellState:
    """``cell`` with its sojourn hazards ``hz`` (bit for bit) differentiable in ``tensor``
    again (:func:`_reattached`), for a history whose earlier steps ran without derivatives
    (``rollout(..., grad_from=t)``): the timescales drawn before ``t`` still depend on
    ``tensor``. Per cell (spread ``"entry"``) or per run (the ``(5, S)`` table)."""
    lay = layout(tensor)
    if tensor.spread == "entry":
        lat = cell.lattice.astype(jnp.int32)[None]
        elem = _select(lat, [_cells(row, cell.lattice.ndim) for row in lay.element], -1)
    else:
        elem = jnp.asarray(lay.element)
    return cell._replace(hz=_reattached(cell.hz, elem, tensor))


class RelaxedKernel(Kernel):
    """The differentiable relaxed sampler (module docstring; docs/model.md §10.3).

    Its ``census_fn`` is the differentiable ``Σ x`` (float32); ``counts_fn`` counts the hard
    lattice.

    Attributes:
        mode: ``"st"`` (default; straight-through, the forward lattice bit-identical to
            :class:`~ghz_jax.kernels.ExactKernel`'s with the same keys) or ``"soft"``.
        temperature: the Gumbel-softmax temperature ``T`` (default 0.25), a pytree leaf so
            that it may be traced.
        fused: ``mode="st"`` only. False (default): the dense program that evaluates every
            branch's weights and the relaxed sample for every cell. True: the same estimator
            in one fused pass (:func:`_fused_step`; docs/model.md §10.3): the forward lattice
            and ``x`` are bit for bit the default's (the exact step's), the relaxed sample is
            computed only under differentiation, and the gradient has the default's law, with
            its own Gumbel draws (about 7× cheaper forward, 4× cheaper with one tangent, on a
            CPU at R = 25: benchmarks/relaxed_cost.py). No derivative with respect to the
            temperature.
    """

    mode: str = eqx.field(static=True, default="st")
    temperature: float | jax.Array = DEFAULT_TEMPERATURE
    fused: bool = eqx.field(static=True, default=False)

    name: ClassVar[str] = "relaxed"
    state_type: ClassVar[type] = RelaxedState

    def __check_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode={self.mode!r}: allowed {MODES}")
        if self.fused and self.mode != "st":
            raise ValueError(f"fused=True needs mode='st' (got mode={self.mode!r})")

    def step_model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        if structure.waiting != "memoryless":
            # The relaxation is of the competing-hazards step with per-entry hazards; a timer's
            # hazard depends on the cell's age, which the relaxed state does not carry.
            raise ParameterError("TransitionTensor", Problem(
                "waiting", f"waiting = {structure.waiting!r} is not supported by the relaxed "
                "kernel, which relaxes memoryless hazards only; use waiting 'memoryless', or "
                "the 'exact' or 'clock' kernel for a timer reading (docs/model.md §2a, §10.3)",
                structure.waiting, "'memoryless' with the relaxed kernel"))
        if isinstance(galaxy.geometry, PolarGeometry):
            # Its perceive is a box sum over the Cartesian lattice (docs/model.md §13.1).
            raise ParameterError("Geometry", Problem(
                "lattice", "the relaxed kernel runs on the Cartesian lattice only; use the 'exact' "
                "or 'clock' kernel on the polar lattice (docs/model.md §19)", "polar", "'cartesian'"))
        lay = layout(structure)
        shape = galaxy.geometry.shape
        hit_fn = make_hit_fn(resets, galaxy)
        S = lay.n_slots
        mode, temperature, fused = self.mode, self.temperature, self.fused
        slot_w = setting_weights(galaxy, structure)
        ghz_counts, outer_counts = region_census(galaxy.geometry)
        # Σ x over the GHZ: the whole box, whose inert cells hold x = 0, without a disk.
        ghz = jax.device_put(galaxy.geometry.ghz) if galaxy.geometry.beyond_ghz else None

        def init_fn(run_key, tensor: TransitionTensor) -> RelaxedState:
            cell = init_cells(galaxy, lay, run_key, tensor)
            x = jax.nn.one_hot(cell.lattice, N_STATES, axis=0, dtype=jnp.float32)  # INERT → 0
            return RelaxedState(cell, x)

        def step_fn(state: RelaxedState, t, run_key, tensor: TransitionTensor) -> RelaxedState:
            key = step_key(run_key, t)
            cell, x = state
            if fused:
                return RelaxedState(*_fused_step(cell, x, t, key, tensor, lay, hit_fn, temperature,
                                                 slot_w))
            counts = perceive_onehot(x, lay.counted)
            u_cf = None
            if tensor.spread == "entry":
                u_cf = uniform(stream(key, STEP_COUNTERFACTUAL), (S,) + shape)
            draws = _Draws(
                u=uniform(stream(key, STEP_UNIFORM), shape),
                v=uniform(stream(key, STEP_GUMBEL), (S + 2,) + shape, 1e-12),
                hit=hit_fn(stream(key, STEP_HITS), t), habitable=t >= cell.t_hab, u_cf=u_cf,
                weights=slot_w)
            weights, hard = zip(*(_branch(i, cell, counts, draws, tensor, lay, mode, temperature,
                                          x.dtype) for i in range(N_STATES)))
            x_new = sum(x[i] * weights[i] for i in range(N_STATES))
            if mode == "st":
                x_new = x_new + _straight_through(cell, counts, draws, tensor, lay, temperature)
            hard = jnp.stack(hard + (jnp.full(shape, INERT, jnp.int32),))
            new = jnp.take_along_axis(hard, cell.lattice[None].astype(jnp.int32), 0)[0]
            return RelaxedState(_settle(cell, new.astype(jnp.uint8), t, key, tensor, lay), x_new)

        return Model(init_fn, step_fn, jax.vmap(step_fn, (0, None, 0, 0)),
                     census_fn=lambda state: (state.x if ghz is None else state.x * ghz).sum(
                         tuple(range(1, state.x.ndim))),
                     counts_fn=lambda state: ghz_counts(state.cell.lattice),
                     cells_fn=lambda state: state.cell, layout=lay,
                     outer_counts_fn=None if outer_counts is None
                     else lambda state: outer_counts(state.cell.lattice))

    def reattach(self, state: RelaxedState, tensor: TransitionTensor) -> RelaxedState:
        """The ``reattach`` of :func:`~ghz_jax.kernels.rollout` (``grad_from``): ``state``
        unchanged in value, its sojourn hazards differentiable in ``tensor`` again
        (:func:`reattach_hazards`); ``x`` keeps the (zero) derivative it had. With steps of
        ``dt = 1/k`` Myr (docs/model.md §18) pass ``tensor.in_steps(k)``, as the state reads it."""
        return RelaxedState(reattach_hazards(state.cell, tensor), state.x)

    def result_key(self) -> str:
        return f"{self.name}-{self.mode}"  # the hard lattice does not depend on the temperature

    def bytes_per_cell(self, structure: TensorStructure) -> tuple[int, int]:
        # The reference state plus x (4 float32); a dense step that evaluates all four
        # branches: about 4 times the reference step's temporaries and their Gumbels. The
        # fused step stores its uniforms (1 + S, and S + 1 Gumbels) and int8 targets.
        state, temp = ExactKernel().bytes_per_cell(structure)
        n_slots = layout(structure).n_slots
        if self.fused:
            return state + 16, temp + 4 * (2 * n_slots + 2) + 12 + 2 * n_slots
        return state + 16, 4 * temp + 4 * (n_slots + 2)


def make_relaxed_model(galaxy: Galaxy, resets: Resets, structure: TensorStructure, *,
                       mode: str = "st", temperature: float = DEFAULT_TEMPERATURE,
                       fused: bool = False) -> Model:
    """:class:`~ghz_jax.kernels.RelaxedKernel`'s run functions for a setting.

    Args:
        galaxy: the lattice, time axis and onsets (docs/model.md §1, §4).
        resets: the reset events (docs/model.md §5).
        structure: a tensor or its :class:`~ghz_jax.model.TensorStructure`.
        mode: ``"st"`` (default) or ``"soft"``.
        temperature: the Gumbel-softmax temperature (default 0.25).
        fused: the fused straight-through step (``mode="st"`` only; see
            :class:`~ghz_jax.kernels.RelaxedKernel`).

    Returns:
        The :class:`~ghz_jax.kernels.Model`.
    """
    return RelaxedKernel(mode, temperature, fused).model(galaxy, resets, structure)

"""A differentiable (relaxed) step of the GHZ automaton: straight-through Gumbel-softmax.

Implements docs/model.md §3 (one step: resets, competing hazards, onset) with a second sampler for
the same rule: the hazards come from :func:`ghz_jax.step.slot_hazards`, exactly as in the
exact step, and only the draw differs. §2 spreads (``"none"``, ``"run"``, ``"entry"``), §4
onset and §5 resets are those of :func:`ghz_jax.step.make_model`, whose ``init_fn`` this
module reuses.

Per cell and state ``i`` the categories are ``c = 0`` (stay) and ``c = 1..S`` (the slots of
``i``), with log-probabilities ``−H`` and ``log(1 − e^{−H}) + log(h_s/H)`` (§3 step 3).

* ``mode="st"`` (default, straight-through): the forward sample is the exact step's own
  draw (:func:`ghz_jax.step.sample_exact` on the same uniform), so with the same run key the
  hard lattice is *bit-identical* to :func:`ghz_jax.step.make_model`'s. The backward pass
  uses ``softmax((logits + G)/T)`` with Gumbel noise ``G`` drawn *conditionally on the
  forward category* (top-down Gumbel sampling, Maddison et al. 2014), so ``(hard, soft)``
  has the joint law of the usual Gumbel-max / Gumbel-softmax pair and the gradient is the
  standard straight-through Gumbel-softmax estimator, ``hard + soft − stop_gradient(soft)``.
* ``mode="soft"``: the forward pass carries ``softmax((logits + G)/T)`` itself, with
  unconditional Gumbels (so it is a smooth function of the parameters at fixed keys). The
  bookkeeping lattice follows the Gumbel-max category ``argmax(logits + G)``.

The carried lattice value is ``x``, ``(4, n, n)`` float (one-hot in ``"st"``, relaxed in
``"soft"``, zero on inert cells); neighbour counts are the box sums of its channels
(:func:`ghz_jax.step.perceive_onehot`), so colonization is differentiable. The update is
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

Keys follow :func:`ghz_jax.step.make_model`: step ``t`` uses ``key = fold_in(fold_in(run_key,
1), t)`` with ``fold_in(key, 0)`` hits, ``1`` the per-cell uniform, ``2`` entry redraws, and
adds ``3`` (Gumbel uniforms) and ``4`` (counterfactual entry draws).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model import (
    INERT,
    N_STATES,
    Galaxy,
    Layout,
    Resets,
    TransitionTensor,
    categorical_from_rows,
    entry_hazards,
    make_hit_fn,
    perceive_onehot,
    reset_rows,
    sample_exact,
    slot_hazards,
)
from ._exact import CellState, Model, make_model, unit_hazards

#: Default Gumbel-softmax temperature; see experiments/inference_results.md for the bias and
#: cosine similarity of the gradient against the exact one at several temperatures.
DEFAULT_TEMPERATURE = 0.25
MODES = ("st", "soft")


class RelaxedState(NamedTuple):
    """Per-run state of the relaxed automaton (a pytree).

    ``cell``: the exact step's :class:`~ghz_jax.step.CellState` (hard lattice, hazards,
    entry steps, onset), so :func:`ghz_jax.step.tc_age` applies to ``state.cell``.
    ``x``: ``(4, n, n)`` float32 lattice value carrying gradients (one-hot of
    ``cell.lattice`` in mode ``"st"``; zero on inert cells)."""

    cell: CellState
    x: jax.Array


# ----------------------------------------------------------------------------- the sampler
def category_logits(h: jax.Array) -> jax.Array:
    """``(S + 1, ...)`` log-probabilities of (stay, slot 1..S) from slot hazards ``h``
    ``(S, ...)`` (docs/model.md §3 step 3); zero-hazard slots get ``−inf``. Gradient-safe at
    ``h = 0`` (the double-``where`` keeps ``log 0`` out of the backward pass)."""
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
    """Perturbed logits ``logits + G`` with ``G`` Gumbel noise conditioned on
    ``argmax(logits + G) = k`` (top-down sampling): the maximum is ``Gumbel(logsumexp)``,
    every other category a Gumbel truncated below it. ``logits``: ``(C, ...)``; ``k``:
    ``(...)`` int; ``v``: ``(C + 1, ...)`` uniforms. The noise is constant for autodiff, so
    the result differentiates as ``logits + G`` with ``G`` fixed."""
    valid = logits > -jnp.inf
    lg = jax.lax.stop_gradient(jnp.where(valid, logits, 0.0))
    top = jax.nn.logsumexp(jax.lax.stop_gradient(logits), axis=0) + gumbel(v[0])
    others = -jnp.logaddexp(-top, -(lg + gumbel(v[1:])))
    chosen = jnp.arange(logits.shape[0]).reshape((-1,) + (1,) * k.ndim) == k
    noise = jnp.where(valid, jnp.where(chosen, top, others) - lg, 0.0)
    return jnp.where(valid, logits + noise, -jnp.inf)


def sample_categories(h, u, v, temperature, mode: str = "st"):
    """One relaxed categorical draw per cell from slot hazards ``h`` ``(S, ...)``.

    ``u``: ``(...)`` the exact step's uniform; ``v``: ``(S + 2, ...)`` Gumbel uniforms.
    Returns ``(k, y)``: ``k`` ``(...)`` int32 hard category (0 stay, ``1 + s`` slot ``s``),
    ``y`` ``(S + 1, ...)`` float weights: ``one_hot(k)`` in value with the relaxed sample's
    gradient (``"st"``), or the relaxed sample itself (``"soft"``)."""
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
    """``(5, S + 1)`` static target state of each category (stay, slots) of each state and of
    the inert value (stay → itself)."""
    stay = np.arange(lay.target.shape[0], dtype=np.int32)[:, None]
    return np.concatenate([stay, lay.target], 1)


def make_relaxed_model(
    galaxy: Galaxy,
    resets: Resets,
    tensor: TransitionTensor,
    *,
    mode: str = "st",
    temperature: float = DEFAULT_TEMPERATURE,
) -> Model:
    """Factory for the relaxed step; the same contract and keys as
    :func:`ghz_jax.step.make_model`.

    ``step_fn(state, t, run_key, tensor, temperature=temperature) → state`` (the temperature
    may be traced); ``census_fn(state) → (4,)`` float32 ``Σ x`` (differentiable ``M_σ``).
    ``tensor`` fixes the static layout and spread; the one passed to ``init_fn``/``step_fn``
    may be traced, batched and differentiated."""
    if mode not in MODES:
        raise ValueError(f"mode={mode!r}: allowed {MODES}")
    exact = make_model(galaxy, resets, tensor)
    lay = exact.layout
    shape = galaxy.geometry.shape
    hit_fn = make_hit_fn(resets, galaxy)
    spread = tensor.spread
    S = lay.n_slots
    targets = branch_targets(lay)
    # leads_to[i][j]: the categories of state i whose target is state j (static).
    leads_to = [[np.flatnonzero(targets[i] == j) for j in range(N_STATES)] for i in range(N_STATES)]

    def init_fn(run_key, tensor: TransitionTensor) -> RelaxedState:
        cell = exact.init_fn(run_key, tensor)
        x = jax.nn.one_hot(cell.lattice, N_STATES, axis=0, dtype=jnp.float32)  # INERT → 0
        return RelaxedState(cell, x)

    def step_fn(state: RelaxedState, t, run_key, tensor: TransitionTensor,
                temperature=temperature) -> RelaxedState:
        key = jax.random.fold_in(jax.random.fold_in(run_key, 1), t)
        cell, x = state
        counts = perceive_onehot(x, lay.counted)
        habitable = t >= cell.t_hab
        u = jax.random.uniform(jax.random.fold_in(key, 1), shape)
        v = jax.random.uniform(jax.random.fold_in(key, 3), (S + 2,) + shape, minval=1e-12)
        hit = hit_fn(jax.random.fold_in(key, 0), t)
        rows = reset_rows(tensor)
        if spread == "entry":
            u_cf = jax.random.uniform(jax.random.fold_in(key, 4), (S,) + shape)

        def branch(i: int):
            """The step a cell in state ``i`` would take: ``(4, n, n)`` weights, hard state."""
            lattice_i = jnp.full(shape, i, jnp.uint8)
            if spread == "entry":
                hz = jnp.where(cell.lattice == i, cell.hz, entry_hazards(tensor, lay, lattice_i, u_cf))
            else:
                hz = unit_hazards(cell._replace(lattice=lattice_i), spread)
            h = slot_hazards(lattice_i, hz, counts, lay, habitable)
            # A hit applies P[i, :, 5] and nothing else (§3 step 1), with the step's u.
            r = categorical_from_rows(u, rows, i)
            if mode == "st":
                moved, slot = sample_exact(u, jax.lax.stop_gradient(h))
                hard_i = jnp.where(hit, r, jnp.asarray(targets[i])[jnp.where(moved, 1 + slot, 0)])
                return jax.nn.one_hot(hard_i, N_STATES, axis=0, dtype=x.dtype), hard_i
            k, y = sample_categories(h, u, v, temperature, "soft")
            w = jnp.stack([
                jnp.where(hit, (r == j).astype(x.dtype), y[leads_to[i][j]].sum(0))
                for j in range(N_STATES)
            ])
            return w, jnp.where(hit, r, jnp.asarray(targets[i])[k])

        weights, hard = zip(*(branch(i) for i in range(N_STATES)))
        x_new = sum(x[i] * weights[i] for i in range(N_STATES))
        if mode == "st":
            # Only the occupied state's relaxed sample reaches the gradient (the other branches
            # enter with x_i = 0): add it once, zero in value.
            h = slot_hazards(cell.lattice, unit_hazards(cell, spread), counts, lay, habitable)
            _, y = sample_categories(h, u, v, temperature, "st")
            dy = jnp.where(hit, 0.0, y - jax.lax.stop_gradient(y))
            to = jnp.moveaxis(jnp.asarray(targets)[cell.lattice.astype(jnp.int32)], -1, 0)
            x_new = x_new + sum(dy[c] * jax.nn.one_hot(to[c], N_STATES, axis=0) for c in range(S + 1))
        hard = jnp.stack(hard + (jnp.full(shape, INERT, jnp.int32),))
        new = jnp.take_along_axis(hard, cell.lattice[None].astype(jnp.int32), 0)[0].astype(jnp.uint8)
        changed = new != cell.lattice
        entered = jnp.where(changed, t + 1, cell.entered)
        hz = cell.hz
        if spread == "entry":
            u_s = jax.random.uniform(jax.random.fold_in(key, 2), (S,) + shape)
            hz = jnp.where(changed[None], entry_hazards(tensor, lay, new, u_s), hz)
        return RelaxedState(CellState(new, hz, entered, cell.t_hab), x_new)

    return Model(init_fn=init_fn, step_fn=step_fn, census_fn=lambda state: state.x.sum((1, 2)),
                 layout=lay, batch_step_fn=jax.vmap(step_fn, (0, None, 0, 0)))


# ----------------------------------------------------------------------------- histories
def rollout(model: Model, tensor: TransitionTensor, run_key, n_steps: int, *, state=None,
            t0: int = 0, chunk: int | None = None, **step_kwargs):
    """One history of ``n_steps`` steps from ``state`` (default ``model.init_fn``) at step
    ``t0``. Returns ``(final state, census (n_steps + 1, 4) float32)``, row ``t`` the census
    after ``t`` steps.

    ``chunk``: if given, the steps run as a scan over chunks of ``chunk`` steps, each under
    ``jax.checkpoint``, so reverse-mode memory holds one state per chunk plus one chunk's
    residuals (choose ``chunk ≈ √n_steps``); forward mode needs no checkpointing.
    ``step_kwargs`` go to ``model.step_fn`` (e.g. ``temperature``)."""
    if state is None:
        state = model.init_fn(run_key, tensor)

    def body(s, t):
        s = model.step_fn(s, t, run_key, tensor, **step_kwargs)
        return s, model.census_fn(s).astype(jnp.float32)

    def run(s, t_start, length):
        return jax.lax.scan(body, s, t_start + jnp.arange(length))

    first = model.census_fn(state).astype(jnp.float32)[None]
    if chunk is None or chunk >= n_steps:
        state, cen = run(state, t0, n_steps)
        return state, jnp.concatenate([first, cen])
    n_chunks, rest = divmod(n_steps, chunk)
    chunk_fn = jax.checkpoint(lambda s, t_start: run(s, t_start, chunk))
    state, cen = jax.lax.scan(chunk_fn, state, t0 + chunk * jnp.arange(n_chunks))
    parts = [first, cen.reshape(-1, N_STATES)]
    if rest:
        state, tail = run(state, t0 + n_chunks * chunk, rest)
        parts.append(tail)
    return state, jnp.concatenate(parts)

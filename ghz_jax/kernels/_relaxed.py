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
draws).
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model import (
    INERT,
    N_STATES,
    STEP_COUNTERFACTUAL,
    STEP_GUMBEL,
    STEP_HITS,
    STEP_UNIFORM,
    Galaxy,
    Layout,
    Resets,
    TensorStructure,
    TransitionTensor,
    categorical_from_rows,
    census,
    entry_hazards,
    layout,
    make_hit_fn,
    perceive_onehot,
    reset_rows,
    sample_exact,
    slot_hazards,
    step_key,
    stream,
)
from ._base import Kernel, Model
from ._exact import CellState, ExactKernel, init_cells, settle, unit_hazards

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
    h = slot_hazards(lattice_i, hz, counts, lay, draws.habitable)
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
    h = slot_hazards(cell.lattice, unit_hazards(cell, tensor.spread), counts, lay, draws.habitable)
    _, y = sample_categories(h, draws.u, draws.v, temperature, "st")
    dy = jnp.where(draws.hit, 0.0, y - jax.lax.stop_gradient(y))
    to = jnp.moveaxis(jnp.asarray(targets)[cell.lattice.astype(jnp.int32)], -1, 0)
    return sum(dy[c] * jax.nn.one_hot(to[c], N_STATES, axis=0) for c in range(lay.n_slots + 1))


class RelaxedKernel(Kernel):
    """The differentiable relaxed sampler (module docstring; docs/model.md §10.3).

    Its ``census_fn`` is the differentiable ``Σ x`` (float32); ``counts_fn`` counts the hard
    lattice.

    Attributes:
        mode: ``"st"`` (default; straight-through, the forward lattice bit-identical to
            :class:`~ghz_jax.kernels.ExactKernel`'s with the same keys) or ``"soft"``.
        temperature: the Gumbel-softmax temperature ``T`` (default 0.25), a pytree leaf so
            that it may be traced.
    """

    mode: str = eqx.field(static=True, default="st")
    temperature: float | jax.Array = DEFAULT_TEMPERATURE

    name: ClassVar[str] = "relaxed"
    state_type: ClassVar[type] = RelaxedState

    def __check_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode={self.mode!r}: allowed {MODES}")

    def model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        lay = layout(structure)
        shape = galaxy.geometry.shape
        hit_fn = make_hit_fn(resets, galaxy)
        S = lay.n_slots
        mode, temperature = self.mode, self.temperature

        def init_fn(run_key, tensor: TransitionTensor) -> RelaxedState:
            cell = init_cells(galaxy, lay, run_key, tensor)
            x = jax.nn.one_hot(cell.lattice, N_STATES, axis=0, dtype=jnp.float32)  # INERT → 0
            return RelaxedState(cell, x)

        def step_fn(state: RelaxedState, t, run_key, tensor: TransitionTensor) -> RelaxedState:
            key = step_key(run_key, t)
            cell, x = state
            counts = perceive_onehot(x, lay.counted)
            u_cf = None
            if tensor.spread == "entry":
                u_cf = jax.random.uniform(stream(key, STEP_COUNTERFACTUAL), (S,) + shape)
            draws = _Draws(
                u=jax.random.uniform(stream(key, STEP_UNIFORM), shape),
                v=jax.random.uniform(stream(key, STEP_GUMBEL), (S + 2,) + shape, minval=1e-12),
                hit=hit_fn(stream(key, STEP_HITS), t), habitable=t >= cell.t_hab, u_cf=u_cf)
            weights, hard = zip(*(_branch(i, cell, counts, draws, tensor, lay, mode, temperature,
                                          x.dtype) for i in range(N_STATES)))
            x_new = sum(x[i] * weights[i] for i in range(N_STATES))
            if mode == "st":
                x_new = x_new + _straight_through(cell, counts, draws, tensor, lay, temperature)
            hard = jnp.stack(hard + (jnp.full(shape, INERT, jnp.int32),))
            new = jnp.take_along_axis(hard, cell.lattice[None].astype(jnp.int32), 0)[0]
            return RelaxedState(settle(cell, new.astype(jnp.uint8), t, key, tensor, lay), x_new)

        return Model(init_fn, step_fn, jax.vmap(step_fn, (0, None, 0, 0)),
                     census_fn=lambda state: state.x.sum((1, 2)),
                     counts_fn=lambda state: census(state.cell.lattice),
                     cells_fn=lambda state: state.cell, layout=lay)

    def result_key(self) -> str:
        return f"{self.name}-{self.mode}"  # the hard lattice does not depend on the temperature

    def bytes_per_cell(self, n_slots: int, spread: str) -> tuple[int, int]:
        # The reference state plus x (4 float32); a dense step that evaluates all four
        # branches: about 4 times the reference step's temporaries and their Gumbels.
        state, temp = ExactKernel().bytes_per_cell(n_slots, spread)
        return state + 16, 4 * temp + 4 * (n_slots + 2)


def make_relaxed_model(galaxy: Galaxy, resets: Resets, structure: TensorStructure, *,
                       mode: str = "st", temperature: float = DEFAULT_TEMPERATURE) -> Model:
    """:class:`~ghz_jax.kernels.RelaxedKernel`'s run functions for a setting.

    Args:
        galaxy: the lattice, time axis and onsets (docs/model.md §1, §4).
        resets: the reset events (docs/model.md §5).
        structure: a tensor or its :class:`~ghz_jax.model.TensorStructure`.
        mode: ``"st"`` (default) or ``"soft"``.
        temperature: the Gumbel-softmax temperature (default 0.25).

    Returns:
        The :class:`~ghz_jax.kernels.Model`.
    """
    return RelaxedKernel(mode, temperature).model(galaxy, resets, structure)

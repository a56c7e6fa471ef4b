"""The reference kernel: one uniform per cell per step (docs/model.md §3)."""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..model import (
    INERT,
    Galaxy,
    Layout,
    Resets,
    TransitionTensor,
    categorical_from_rows,
    census,
    entry_hazards,
    layout,
    make_hit_fn,
    perceive,
    reset_rows,
    sample_exact,
    slot_hazards,
    table_hazards,
)

# ----------------------------------------------------------------------------- the model
class CellState(NamedTuple):
    """Per-run automaton state (a pytree; docs/model.md §1–4).

    ``lattice``: ``(n, n)`` uint8, σ in 0..3, ``INERT`` outside the annulus.
    ``hz``: spread ``"entry"``: ``(S, n, n)`` float32 per-cell per-unit hazards; otherwise the
    ``(5, S)`` per-run table. ``entered``: ``(n, n)`` int32 step at which the cell last
    entered its state (TC age = t − entered). ``t_hab``: ``(n, n)`` int32 onset step."""

    lattice: jax.Array
    hz: jax.Array
    entered: jax.Array
    t_hab: jax.Array


class Model(NamedTuple):
    """Pure functions of one run (jax-md style), shared by every kernel.

    ``init_fn(run_key, tensor) → state``; ``step_fn(state, t, run_key, tensor) → state``
    advances from step t to t + 1; ``census_fn(state) → (4,)`` int32 ``M_σ``;
    ``batch_step_fn(states, t, run_keys, tensors)`` is ``step_fn`` over a leading batch axis
    (``vmap`` for the reference step; a kernel with data-dependent loops vmaps their bodies
    inside loops over the batch's largest trip count). Every state has ``lattice`` and
    ``entered`` fields (so :func:`tc_age` applies to all)."""

    init_fn: Callable
    step_fn: Callable
    census_fn: Callable
    layout: Layout
    batch_step_fn: Callable


def unit_hazards(state: CellState, spread: str) -> jax.Array:
    """``(S, n, n)`` per-unit hazards of every cell's current slots."""
    if spread == "entry":
        return state.hz
    return jnp.moveaxis(state.hz[state.lattice.astype(jnp.int32)], -1, 0)


def make_model(galaxy: Galaxy, resets: Resets, tensor: TransitionTensor) -> Model:
    """Factory for the exact step (docs/model.md §3). ``tensor`` fixes the static layout only; the
    tensor actually used is an argument of ``init_fn``/``step_fn`` so it can be traced,
    batched and differentiated.

    Keys: ``run_key = fold_in(fold_in(PRNGKey(seed), run))``; the init draws use
    ``fold_in(run_key, 0)``, step ``t`` uses ``fold_in(fold_in(run_key, 1), t)``, so a run is
    reproducible, chunkable and independent of batching."""
    lay = layout(tensor)
    geo = galaxy.geometry
    active = jnp.asarray(geo.active)
    onset = galaxy.onset_sampler()
    hit_fn = make_hit_fn(resets, galaxy)
    spread = tensor.spread
    S = lay.n_slots

    def init_fn(run_key, tensor: TransitionTensor) -> CellState:
        k = jax.random.fold_in(run_key, 0)
        lattice = jnp.where(active, 0, INERT).astype(jnp.uint8)
        if spread == "entry":
            u = jax.random.uniform(jax.random.fold_in(k, 1), (S,) + geo.shape)
            hz = entry_hazards(tensor, lay, lattice, u)
        else:
            u = jax.random.uniform(jax.random.fold_in(k, 2), (len(tensor.elements),))
            hz = table_hazards(tensor, lay, u)
        t_hab = onset(jax.random.fold_in(k, 3))
        return CellState(lattice, hz, jnp.zeros(geo.shape, jnp.int32), t_hab)

    def step_fn(state: CellState, t, run_key, tensor: TransitionTensor) -> CellState:
        key = jax.random.fold_in(jax.random.fold_in(run_key, 1), t)
        lattice = state.lattice
        counts = perceive(lattice, lay.counted)
        h = slot_hazards(lattice, unit_hazards(state, spread), counts, lay, t >= state.t_hab)
        u = jax.random.uniform(jax.random.fold_in(key, 1), geo.shape)
        moved, slot = sample_exact(u, h)
        idx = lattice.astype(jnp.int32)
        target = jnp.take_along_axis(jnp.asarray(lay.target)[idx], slot[..., None], -1)[..., 0]
        new = jnp.where(moved, target, idx)
        # A hit applies P[i, :, 5] and nothing else (§3 step 1); u is free to reuse there.
        rows = reset_rows(tensor)
        hit = hit_fn(jax.random.fold_in(key, 0), t)
        new = jnp.where(hit, categorical_from_rows(u, rows, idx), new).astype(jnp.uint8)
        changed = new != lattice
        entered = jnp.where(changed, t + 1, state.entered)
        hz = state.hz
        if spread == "entry":
            u_s = jax.random.uniform(jax.random.fold_in(key, 2), (S,) + geo.shape)
            hz = jnp.where(changed[None], entry_hazards(tensor, lay, new, u_s), hz)
        return CellState(new, hz, entered, state.t_hab)

    return Model(init_fn, step_fn, lambda state: census(state.lattice), lay,
                 jax.vmap(step_fn, (0, None, 0, 0)))



"""The reference kernel: one uniform per cell per step (docs/model.md §3, §10)."""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp

from ..model import (
    INIT_ENTRY,
    INIT_ONSET,
    INIT_RUN_SPREAD,
    STEP_ENTRY,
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
    init_key,
    initial_lattice,
    layout,
    make_hit_fn,
    perceive,
    reset_rows,
    sample_exact,
    slot_hazards,
    step_key,
    stream,
    table_hazards,
)
from ._base import Kernel, Model


class CellState(NamedTuple):
    """Per-run state of the reference kernel (a pytree; docs/model.md §1–4).

    ``lattice``: ``(n, n)`` uint8, σ in 0..3, ``INERT`` outside the annulus.
    ``hz``: spread ``"entry"``: ``(S, n, n)`` float32 per-cell per-unit hazards; otherwise the
    ``(5, S)`` per-run table. ``entered``: ``(n, n)`` int32 step at which the cell last
    entered its state (TC age = t − entered). ``t_hab``: ``(n, n)`` int32 onset step."""

    lattice: jax.Array
    hz: jax.Array
    entered: jax.Array
    t_hab: jax.Array


def unit_hazards(state: CellState, spread: str) -> jax.Array:
    """``(S, n, n)`` per-unit hazards of every cell's current slots."""
    if spread == "entry":
        return state.hz
    return jnp.moveaxis(state.hz[state.lattice.astype(jnp.int32)], -1, 0)


def init_cells(galaxy: Galaxy, lay: Layout, run_key, tensor: TransitionTensor) -> CellState:
    """The reference kernel's state at t = 0: every active cell in σ = 0 with its first
    sojourn's hazards and its onset step drawn (docs/model.md §4, §11)."""
    geo = galaxy.geometry
    k = init_key(run_key)
    lattice = initial_lattice(geo)
    if tensor.spread == "entry":
        u = jax.random.uniform(stream(k, INIT_ENTRY), (lay.n_slots,) + geo.shape)
        hz = entry_hazards(tensor, lay, lattice, u)
    else:
        u = jax.random.uniform(stream(k, INIT_RUN_SPREAD), (len(tensor.elements),))
        hz = table_hazards(tensor, lay, u)
    t_hab = galaxy.onset_sampler()(stream(k, INIT_ONSET))
    return CellState(lattice, hz, jnp.zeros(geo.shape, jnp.int32), t_hab)


def settle(state: CellState, new, t, key, tensor: TransitionTensor, lay: Layout) -> CellState:
    """The state after step ``t`` given the new lattice: cells that changed state record
    their entry step ``t + 1`` and (spread ``"entry"``) draw their new sojourn's hazards."""
    changed = new != state.lattice
    entered = jnp.where(changed, t + 1, state.entered)
    hz = state.hz
    if tensor.spread == "entry":
        u_s = jax.random.uniform(stream(key, STEP_ENTRY), hz.shape)
        hz = jnp.where(changed[None], entry_hazards(tensor, lay, new, u_s), hz)
    return CellState(new, hz, entered, state.t_hab)


class ExactKernel(Kernel):
    """The reference step: one uniform per cell per step picks stay or a channel from the
    competing hazards (docs/model.md §3, §10). Dense; the definition the other kernels are
    tested against."""

    name: ClassVar[str] = "exact"
    state_type: ClassVar[type] = CellState

    def model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        lay = layout(structure)
        geo = galaxy.geometry
        hit_fn = make_hit_fn(resets, galaxy)
        spread = structure.spread

        def init_fn(run_key, tensor: TransitionTensor) -> CellState:
            return init_cells(galaxy, lay, run_key, tensor)

        def step_fn(state: CellState, t, run_key, tensor: TransitionTensor) -> CellState:
            key = step_key(run_key, t)
            lattice = state.lattice
            counts = perceive(lattice, lay.counted)
            h = slot_hazards(lattice, unit_hazards(state, spread), counts, lay, t >= state.t_hab)
            u = jax.random.uniform(stream(key, STEP_UNIFORM), geo.shape)
            moved, slot = sample_exact(u, h)
            idx = lattice.astype(jnp.int32)
            target = jnp.take_along_axis(jnp.asarray(lay.target)[idx], slot[..., None], -1)[..., 0]
            new = jnp.where(moved, target, idx)
            # A hit applies P[i, :, 5] and nothing else (§3 step 1); u is free to reuse there.
            hit = hit_fn(stream(key, STEP_HITS), t)
            new = jnp.where(hit, categorical_from_rows(u, reset_rows(tensor), idx), new)
            return settle(state, new.astype(jnp.uint8), t, key, tensor, lay)

        def counts_fn(state: CellState):
            return census(state.lattice)

        return Model(init_fn, step_fn, jax.vmap(step_fn, (0, None, 0, 0)), counts_fn, counts_fn,
                     lambda state: state, lay)

    def bytes_per_cell(self, n_slots: int, spread: str) -> tuple[int, int]:
        # lattice, entered, t_hab, per-cell hazards; step temporaries: uniforms, hazards,
        # cumulative hazards, counts (an unfused bound).
        state = 1 + 4 + 4 + (4 * n_slots if spread == "entry" else 0)
        return state, 4 * (1 + n_slots) + 8 * n_slots + 16


def make_model(galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
    """:class:`ExactKernel`'s run functions (the reference step) for a setting."""
    return ExactKernel().model(galaxy, resets, structure)

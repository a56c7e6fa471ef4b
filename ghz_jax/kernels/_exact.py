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
    entry_hazards,
    init_key,
    initial_lattice,
    is_timer,
    layout,
    make_hit_fn,
    make_perceive,
    region_census,
    reset_rows,
    sample_exact,
    setting_weights,
    slot_hazards,
    step_key,
    stream,
    table_hazards,
    timer_hazards,
)
from ._base import Kernel, Model


class CellState(NamedTuple):
    """Per-run state of the reference kernel (a pytree; docs/model.md §1–4).

    Attributes:
        lattice: ``(n, n)`` uint8, σ in 0..3, ``INERT`` (4) outside the annulus.
        hz: per-unit hazards per step: under spread ``"entry"`` ``(S, n, n)`` float32, each
            cell's own; otherwise the ``(5, S)`` float32 per-run table.
        entered: ``(n, n)`` int32 step at which the cell last entered its state (TC age
            = t − entered).
        t_hab: ``(n, n)`` int32 onset step (``t_now + 1``: never habitable).
        age: under a timer reading (``tensor.waiting`` ``"uniform"`` or ``"gamma"``,
            docs/model.md §2a) ``(n, n)`` int32 clock age, the steps since entry in which the
            cell's channels were on (after onset, not hit); ``None`` (no leaves) otherwise.
    """

    lattice: jax.Array
    hz: jax.Array
    entered: jax.Array
    t_hab: jax.Array
    age: jax.Array | None = None


def unit_hazards(state: CellState, spread: str) -> jax.Array:
    """``(S, n, n)`` float32 per-unit hazards of every cell's current slots.

    Read from the state's ``hz`` under the tensor's ``spread``."""
    if spread == "entry":
        return state.hz
    return jnp.moveaxis(state.hz[state.lattice.astype(jnp.int32)], -1, 0)


def init_cells(galaxy: Galaxy, lay: Layout, run_key, tensor: TransitionTensor) -> CellState:
    """The reference kernel's state at t = 0 (docs/model.md §1, §4, §11).

    Every active cell is in σ = 0 with its first sojourn's hazards and its onset step drawn.

    Args:
        galaxy: the setting (geometry, onsets).
        lay: the tensor's :class:`~ghz_jax.model.Layout`.
        run_key: the run's ``(2,)`` uint32 key; the draws use ``init_key(run_key)``.
        tensor: the transition tensor.

    Returns:
        The :class:`CellState` at t = 0.
    """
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
    age = jnp.zeros(geo.shape, jnp.int32) if is_timer(tensor.waiting) else None
    return CellState(lattice, hz, jnp.zeros(geo.shape, jnp.int32), t_hab, age)


def settle(state: CellState, new, t, key, tensor: TransitionTensor, lay: Layout,
           running=None) -> CellState:
    """The state after step ``t`` given the new lattice (docs/model.md §3 step 5).

    Cells that changed state record their entry step ``t + 1`` and (spread ``"entry"``) draw
    their new sojourn's hazards; under a timer reading their clock age restarts at 0 and the
    others' advances where ``running``.

    Args:
        state: the state before the step.
        new: ``(n, n)`` uint8 lattice after the step.
        t: the step (may be traced).
        key: the step's key (:func:`~ghz_jax.model.step_key`); the redraws use its
            ``STEP_ENTRY`` sub-stream.
        tensor: the transition tensor.
        lay: its :class:`~ghz_jax.model.Layout`.
        running: ``(n, n)`` bool, the cells whose clock ran in this step (habitable and not
            hit); used under a timer reading only.

    Returns:
        The :class:`CellState` after the step.
    """
    changed = new != state.lattice
    entered = jnp.where(changed, t + 1, state.entered)
    hz = state.hz
    if tensor.spread == "entry":
        u_s = jax.random.uniform(stream(key, STEP_ENTRY), hz.shape)
        hz = jnp.where(changed[None], entry_hazards(tensor, lay, new, u_s), hz)
    age = state.age
    if age is not None:
        age = jnp.where(changed, 0, age + running.astype(jnp.int32))
    return CellState(new, hz, entered, state.t_hab, age)


class ExactKernel(Kernel):
    """The reference step (docs/model.md §3, §10.1), ``run.kernel = "exact"``.

    One uniform per cell per step picks stay or a channel from the competing hazards. Dense;
    the definition the other kernels are tested against. Under a timer reading
    (docs/model.md §2a) an intrinsic slot's hazard is its timer's at the cell's clock age. No
    options."""

    name: ClassVar[str] = "exact"
    state_type: ClassVar[type] = CellState

    def step_model(self, galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
        lay = layout(structure)
        geo = galaxy.geometry
        hit_fn = make_hit_fn(resets, galaxy)
        perceive = make_perceive(galaxy)
        spread = structure.spread
        weights = setting_weights(galaxy, structure)

        def init_fn(run_key, tensor: TransitionTensor) -> CellState:
            return init_cells(galaxy, lay, run_key, tensor)

        def step_fn(state: CellState, t, run_key, tensor: TransitionTensor) -> CellState:
            key = step_key(run_key, t)
            lattice = state.lattice
            counts = perceive(lattice, lay.counted, t)
            habitable = t >= state.t_hab
            hz = unit_hazards(state, spread)
            if state.age is not None:
                hz = timer_hazards(tensor, lay, lattice, state.age, hz)
            h = slot_hazards(lattice, hz, counts, lay, habitable, weights)
            u = jax.random.uniform(stream(key, STEP_UNIFORM), geo.shape)
            moved, slot = sample_exact(u, h)
            idx = lattice.astype(jnp.int32)
            target = jnp.take_along_axis(jnp.asarray(lay.target)[idx], slot[..., None], -1)[..., 0]
            new = jnp.where(moved, target, idx)
            # A hit applies P[i, :, 5] and nothing else (§3 step 1); u is free to reuse there.
            hit = hit_fn(stream(key, STEP_HITS), t)
            new = jnp.where(hit, categorical_from_rows(u, reset_rows(tensor), idx), new)
            return settle(state, new.astype(jnp.uint8), t, key, tensor, lay, habitable & ~hit)

        ghz_counts, outer_counts = region_census(geo)

        def counts_fn(state: CellState):
            return ghz_counts(state.lattice)

        outer_fn = None if outer_counts is None else lambda state: outer_counts(state.lattice)
        return Model(init_fn, step_fn, jax.vmap(step_fn, (0, None, 0, 0)), counts_fn, counts_fn,
                     lambda state: state, lay, outer_fn)

    def bytes_per_cell(self, structure: TensorStructure) -> tuple[int, int]:
        # lattice, entered, t_hab, per-cell hazards, a timer's clock age; step temporaries:
        # uniforms, hazards, cumulative hazards, counts (an unfused bound).
        n_slots = layout(structure).n_slots
        state = (1 + 4 + 4 + (4 * n_slots if structure.spread == "entry" else 0)
                 + (4 if is_timer(structure.waiting) else 0))
        return state, 4 * (1 + n_slots) + 8 * n_slots + 16


def make_model(galaxy: Galaxy, resets: Resets, structure: TensorStructure) -> Model:
    """:class:`~ghz_jax.kernels.ExactKernel`'s run functions (the reference step) for a setting.

    Args:
        galaxy: the lattice, time axis and onsets (docs/model.md §1, §4).
        resets: the reset events (docs/model.md §5).
        structure: a tensor or its :class:`~ghz_jax.model.TensorStructure`.

    Returns:
        The :class:`~ghz_jax.kernels.Model`.
    """
    return ExactKernel().model(galaxy, resets, structure)

"""Validation of the relaxed gradients (docs/model.md §9, §10.3): the exact expected census of
a tiny lattice from its joint Markov chain, and the cost of one gradient through a long
horizon."""

from __future__ import annotations

import itertools
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..kernels import (
    DEFAULT_TEMPERATURE,
    CellState,
    unit_hazards,
)
from ..model import (
    INERT,
    Galaxy,
    Resets,
    layout,
    perceive,
    slot_hazards,
    table_hazards,
)
from ._history import keys_for, mean_v_over_v0_fn
from ._params import ParameterSpace


# ----------------------------------------------------------------------------- validation
def joint_chain_census(galaxy: Galaxy, space: ParameterSpace, theta, n_steps: int,
                       max_states: int = 4096) -> jax.Array:
    """``(n_steps + 1, 4)`` exact expected census ``E[M_σ(t)]`` of a tiny lattice from its
    joint Markov chain, differentiable in θ (autodiff through the chain's matrix powers).

    The chain's states are all ``4^V0`` configurations of the active cells; its one-step
    matrix is the product over cells of the competing-hazards distribution of
    :func:`ghz_jax.model.slot_hazards` (docs/model.md §3, forced colonization by TC neighbours
    included). Valid without resets, with ``spread="none"`` and immediate onset (§9)."""
    geo = galaxy.geometry
    tensor = space.to_tensor(theta)
    if (space.base.spread != "none" or space.base.waiting != "memoryless"
            or galaxy.habitability.onset != "immediate" or geo.beyond_ghz):
        raise ValueError("joint_chain_census: needs spread='none', waiting='memoryless', "
                         "Habitability(onset='immediate') and a geometry without beyond_ghz")
    V = geo.V0
    if 4**V > max_states:
        raise ValueError(f"4^V0 = {4**V} states exceeds max_states = {max_states}")
    lay = layout(space.base)
    configs = np.array(list(itertools.product(range(4), repeat=V)), np.uint8)
    N = len(configs)
    lattices = np.full((N, geo.n_cells), INERT, np.uint8)
    lattices[:, geo.active_index] = configs
    lattices = jnp.asarray(lattices.reshape((N,) + geo.shape))
    table = table_hazards(tensor, lay, None)

    def cell_rows(lat):
        """``(V, 4)`` next-state distribution of each active cell given the configuration."""
        h = slot_hazards(lat, unit_hazards(CellState(lat, table, None, None), "none"),
                         perceive(lat, lay.counted), lay, jnp.ones(geo.shape, bool))
        H = h.sum(0)
        move = jnp.where(H > 0, -jnp.expm1(-H) / jnp.where(H > 0, H, 1.0), 0.0) * h
        target = jnp.moveaxis(jnp.asarray(lay.target)[lat.astype(jnp.int32)], -1, 0)
        rows = jnp.exp(-H)[..., None] * jax.nn.one_hot(lat, 4)
        rows = rows + jnp.sum(move[..., None] * jax.nn.one_hot(target, 4), 0)
        return rows.reshape(-1, 4)[geo.active_index]

    per_cell = jax.vmap(cell_rows)(lattices)  # (N, V, 4)
    Q = per_cell[:, 0]
    for c in range(1, V):  # configurations enumerate cells in product order
        Q = (Q[:, :, None] * per_cell[:, c][:, None, :]).reshape(N, -1)
    counts = jax.nn.one_hot(jnp.asarray(configs), 4).sum(1)  # (N, 4)
    p0 = jnp.zeros(N).at[0].set(1.0)  # every cell in σ = 0

    def body(p, _):
        p = p @ Q
        return p, p @ counts

    _, cen = jax.lax.scan(body, p0, None, length=n_steps)
    return jnp.concatenate([(p0 @ counts)[None], cen])


def gradient_cost(galaxy: Galaxy, resets: Resets, space: ParameterSpace, *, method: str,
                  runs: int = 1, seed: int = 0, chunk: int | None = None,
                  temperature: float = DEFAULT_TEMPERATURE) -> dict:
    """Time and memory of one gradient ``d mean V/V0(t_now) / dθ`` through ``t_now`` steps of
    the relaxed model. ``method``: ``"forward"`` (``jax.jacfwd``: memory independent of the
    horizon) or ``"reverse"`` (``jax.grad`` with ``chunk``-step ``jax.checkpoint`` chunks; no
    checkpointing if ``chunk`` is None). Returns the gradient, compile and run seconds, XLA's
    temporary-buffer estimate and the process's peak resident memory (``ru_maxrss``, which
    includes everything run before in this process; measure in a fresh process)."""
    keys = keys_for(seed, runs)
    f = mean_v_over_v0_fn(galaxy, resets, space, keys, kernel="relaxed", temperature=temperature,
                          chunk=chunk if method == "reverse" else None)
    if method == "forward":
        g = jax.jacfwd(f)
    elif method == "reverse":
        g = jax.grad(f)
    else:
        raise ValueError(f"method={method!r}: allowed ('forward', 'reverse')")
    theta = space.from_tensor()
    t0 = time.perf_counter()
    compiled = jax.jit(g).lower(theta).compile()
    t1 = time.perf_counter()
    grad = jax.block_until_ready(compiled(theta))
    t2 = time.perf_counter()
    mem = compiled.memory_analysis()
    return {
        "method": method, "chunk": chunk, "t_now": galaxy.t_now, "V0": galaxy.geometry.V0,
        "runs": runs, "grad": np.asarray(grad), "compile_s": t1 - t0, "run_s": t2 - t1,
        "xla_temp_bytes": int(getattr(mem, "temp_size_in_bytes", -1)) if mem is not None else -1,
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }

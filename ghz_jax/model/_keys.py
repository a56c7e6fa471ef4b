"""The key schedule shared by every sampler (docs/model.md §11).

Run ``r`` of an ensemble with seed ``s`` uses ``run_key = fold_in(PRNGKey(s), r)``. Its
initial draws come from :func:`init_key` and step ``t``'s from :func:`step_key`, each split
into named sub-streams by ``fold_in(key, SUB_STREAM)``. Keys depend only on (seed, run, t),
never on batching, chunking, devices or the order of processing, so a run is reproducible,
chunkable and resumable, and every tensor point of a batch sees the same random numbers."""

from __future__ import annotations

import jax
import numpy as np

#: Sub-streams of :func:`init_key`: per-cell entry draws, per-run spread draws, onset steps,
#: the timers' gamma durations (docs/model.md §2a).
INIT_ENTRY, INIT_RUN_SPREAD, INIT_ONSET, INIT_SOJOURN = 1, 2, 3, 4
#: Sub-streams of :func:`step_key`: reset hits, the per-cell uniforms (keyed further by cell
#: index in the clock kernel), entry redraws, and the relaxed kernel's Gumbel and
#: counterfactual-entry uniforms, the timers' gamma durations (keyed further by cell index).
STEP_HITS, STEP_UNIFORM, STEP_ENTRY, STEP_GUMBEL, STEP_COUNTERFACTUAL, STEP_SOJOURN = 0, 1, 2, 3, 4, 5


def run_keys(seed: int, first_run: int, runs: int) -> jax.Array:
    """The keys of a block of runs: ``fold_in(PRNGKey(seed), first_run + r)`` (docs/model.md §11).

    Args:
        seed: the base seed (``run.seed``).
        first_run: the id of the first run of the block (``run.first_run``).
        runs: the number of runs.

    Returns:
        ``(runs, 2)`` uint32 keys, row ``r`` that of run ``first_run + r`` for
        ``r = 0 … runs − 1``.
    """
    ids = np.arange(first_run, first_run + runs, dtype=np.int32)
    return _fold_runs(jax.random.PRNGKey(seed), ids)


#: ``fold_in`` of one key with each id, as one program (eager, it was one per operation: tens
#: of milliseconds at every start of a process).
_fold_runs = jax.jit(jax.vmap(jax.random.fold_in, in_axes=(None, 0)))


def init_key(run_key: jax.Array) -> jax.Array:
    """The key of a run's initial draws, ``fold_in(run_key, 0)``."""
    return jax.random.fold_in(run_key, 0)


def step_key(run_key: jax.Array, t) -> jax.Array:
    """The key of step ``t`` (from ``t`` to ``t + 1``), ``fold_in(fold_in(run_key, 1), t)``."""
    return jax.random.fold_in(jax.random.fold_in(run_key, 1), t)


def stream(key: jax.Array, sub: int) -> jax.Array:
    """Sub-stream ``sub`` of an init or step key (one of the constants above)."""
    return jax.random.fold_in(key, sub)

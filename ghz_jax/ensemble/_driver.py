"""Ensembles of GHZ histories: a JAX loop over 1-Myr steps, ``vmap`` over Monte Carlo runs
and over points of transition-tensor space, in chunks with progress and checkpoints.

The steps of a chunk run in ``lax.fori_loop`` with a traced step count, not ``lax.scan``,
whose length is static: a scan would compile one program per chunk length (the chunks that
end at snapshot epochs are shorter), and each compile cost tens of seconds at the paper's
resolution. The step function and its results are the same either way (golden hashes).

docs/model.md §1 (time), §6 (outputs: census ``M_σ(t)`` at every step, ``V/V0``, lattice and TC-age
snapshots only at requested epochs). The result's census has shape
``(points, runs, t_now + 1, 4)``; index ``t`` is the state after ``t`` steps.
"""

from __future__ import annotations

import functools
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ..kernels import ClockKernel, Kernel, Model
from ..model import INERT, Galaxy, Resets, TensorStructure, TransitionTensor, census, tc_age
from ._checkpoint import _check_state, _fingerprint, _load_checkpoint, _save_checkpoint, _setting
from ._compile_cache import StoredProgram
from ._devices import _run_axis, resolve_batching, run_mesh
from ._ensemble import Ensemble, versions
from ._memory import check_memory, empty_small_pages, memory_estimate, release_freed
from ._programs import DEFAULT_PROGRAMS, ProgramCache, Programs
from ._slots import gather, slot_layout, take, take_points, take_runs
from ._spec import RunSpec, as_batch, n_points, run_keys


def chunk_bounds(t_now: int, chunk: int, epochs) -> list[tuple[int, int]]:
    """Chunk ``[a, b)`` boundaries: every ``chunk`` steps and at every snapshot epoch.

    Progress, checkpoints and snapshots happen between chunks (docs/model.md §12.1); the result
    does not depend on where the cuts fall.

    Args:
        t_now: the last step (steps of 1 Myr).
        chunk: steps per chunk (``run.chunk_steps``).
        epochs: the snapshot epochs (steps); those inside ``(0, t_now)`` are cuts too.

    Returns:
        The ``(a, b)`` pairs, ascending, covering ``[0, t_now)`` without gaps.
    """
    cuts = sorted(set(range(0, t_now, chunk)) | {e for e in epochs if 0 < e < t_now} | {t_now})
    return list(zip(cuts[:-1], cuts[1:]))


def _steps(step, counts, state, t0, n, length: int):
    """``n`` steps (traced, ``n ≤ length``) from step ``t0``: ``(state, census (length, …, 4))``
    with rows ``n …`` left zero. A loop with a traced trip count rather than a scan of static
    length, so that every chunk length runs the same compiled program."""

    def body(i, carry):
        s, cen = carry
        s = step(s, t0 + i)
        return s, cen.at[i].set(counts(s))

    cen = jnp.zeros((length,) + jax.eval_shape(counts, state).shape, jnp.int32)
    return jax.lax.fori_loop(0, n, body, (state, cen))


def recorded_counts(model: Model):
    """``state → (W,)`` int32: what a chunk records of a member at every step, the GHZ's census
    (W = 4), and on a colonizable disk the outer region's after it (W = 8, docs/model.md §16)."""
    if model.outer_counts_fn is None:
        return model.counts_fn
    return lambda s: jnp.concatenate([model.counts_fn(s), model.outer_counts_fn(s)])


def census_width(model: Model) -> int:
    """``W`` of :func:`recorded_counts`."""
    return 4 if model.outer_counts_fn is None else 8


def _vectorised(model: Model):
    """The members of a batch advanced as one vectorised program."""

    def advance(flat, keys, tensors, t0, n, length):
        flat, cen = _steps(lambda s, t: model.batch_step_fn(s, t, keys, tensors),
                           jax.vmap(recorded_counts(model)), flat, t0, n, length)
        return flat, jnp.moveaxis(cen, 0, 1)

    return advance


def _one_by_one(model: Model):
    """The members of a batch advanced one after another, updating the stacked state in place
    (``lax.map`` would keep a second copy of every member's state)."""

    def advance(flat, keys, tensors, t0, n, length):
        def member(m, carry):
            flat, cen = carry
            pick = lambda x: jax.lax.dynamic_index_in_dim(x, m, keepdims=False)  # noqa: E731
            key, tens = pick(keys), jax.tree.map(pick, tensors)
            s, c = _steps(lambda s, t: model.step_fn(s, t, key, tens), recorded_counts(model),
                          jax.tree.map(pick, flat), t0, n, length)
            put = lambda x, y: jax.lax.dynamic_update_index_in_dim(x, y, m, 0)  # noqa: E731
            return jax.tree.map(put, flat, s), put(cen, c)

        cen = jnp.zeros((keys.shape[0], length, census_width(model)), jnp.int32)
        return jax.lax.fori_loop(0, keys.shape[0], member, (flat, cen))

    return advance


def _sharded(init_all, advance_all, mesh: jax.sharding.Mesh):
    """``init_all`` and ``advance_all`` with the run axis split over ``mesh`` by ``shard_map``."""
    from jax.sharding import PartitionSpec as Spec

    runs, states, whole = Spec("runs"), Spec(None, "runs"), Spec()
    # No collectives anywhere, so the per-device programs need no varying-axis typing
    # (which the kernels' fresh loop carries would otherwise have to declare).
    smap = functools.partial(jax.shard_map, mesh=mesh, check_vma=False)

    def advance(states_, keys, tensors, t0, length, n):
        local = lambda s, k, te, t, n_: advance_all(s, k, te, t, length, n_)  # noqa: E731
        return smap(local, in_specs=(states, runs, whole, whole, whole),
                    out_specs=(states, states))(states_, keys, tensors, t0, n)

    return smap(init_all, in_specs=(runs, whole), out_specs=states), advance


def make_ensemble_fns(galaxy: Galaxy, resets: Resets, structure: TensorStructure,
                      kernel: Kernel = ClockKernel(), batching: str = "auto",
                      mesh: jax.sharding.Mesh | None = None):
    """``(init, advance)``: the jitted programs of an ensemble over (points, runs).

    Every point of a batch reuses the run keys (common random numbers, docs/model.md §11).
    Each call builds new programs; a :class:`~ghz_jax.ensemble.ProgramCache` keeps them for
    reuse.

    Args:
        galaxy: the lattice, time axis and habitability onsets (docs/model.md §1, §4).
        resets: the reset events (docs/model.md §5).
        structure: a tensor or its :class:`~ghz_jax.model.TensorStructure` (element set,
            spread, conversion); the programs take the tensor values as an argument.
        kernel: the sampler (:class:`~ghz_jax.kernels.Kernel`, default
            :class:`~ghz_jax.kernels.ClockKernel`).
        batching: ``"auto"``, ``"map"`` or ``"vmap"``; see :class:`~ghz_jax.ensemble.RunSpec`.
        mesh: from :func:`~ghz_jax.ensemble.run_mesh`, or ``None`` for one device. The run
            axis of keys and states is split over its devices with ``shard_map``, each device
            advancing its own runs (a per-device loop over members cannot be expressed by
            sharding annotations alone).

    Returns:
        ``(init, advance)``: ``init(keys, tensors) → states``, with ``keys`` ``(R, 2)`` run
        keys and ``tensors`` a batch of ``P`` points, every state leaf ``(P, R, ...)``;
        ``advance(states, keys, tensors, t0, length, n=length) → (states, census)``: ``n``
        steps from ``t0``, census ``(P, R, length, W)`` int32 after steps ``t0 … t0 + n − 1``
        (rows from ``n`` on are zero; ``W`` of :func:`census_width`). ``length`` is static (the buffer), ``t0`` and ``n``
        are not, so every chunk of at most ``length`` steps runs one compiled program;
        ``states`` is donated.
    """
    model = kernel.model(galaxy, resets, structure)
    advance_members = (_vectorised if resolve_batching(batching) == "vmap" else _one_by_one)(model)

    def advance_all(states, keys, tensors, t0, length, n):
        # (points, runs) flattened into one batch: every point reuses the run keys (common
        # random numbers) and each member carries its point's tensor.
        P, R = tensors.tau_myr.shape[0], keys.shape[0]
        flat = jax.tree.map(lambda x: x.reshape((P * R,) + x.shape[2:]), states)
        member_keys = jnp.tile(keys, (P, 1))
        member_tensors = jax.tree.map(lambda x: jnp.repeat(x, R, axis=0), tensors)
        flat, cen = advance_members(flat, member_keys, member_tensors, t0, n, length)
        unflat = jax.tree.map(lambda x: x.reshape((P, R) + x.shape[1:]), flat)
        return unflat, cen.reshape(P, R, length, census_width(model))

    def init_all(keys, tensors):
        # One run at a time: the initial draws are the largest temporaries of a run.
        return jax.lax.map(lambda tens: jax.lax.map(lambda k: model.init_fn(k, tens), keys), tensors)

    if mesh is not None:
        init_all, advance_all = _sharded(init_all, advance_all, mesh)
    compiled = jax.jit(advance_all, static_argnums=4, donate_argnums=0)

    def setting() -> str:  # all the two programs close over
        devices = None if mesh is None else [mesh.axis_names, mesh.devices.shape,
                                             [d.id for d in mesh.devices.flat]]
        static = getattr(structure, "structure", structure)  # a tensor's static part
        return json.dumps([_setting(galaxy, resets), repr(static), repr(kernel),
                           advance_members.__qualname__, devices])

    stored = StoredProgram(compiled, "advance", setting, static_argnums=(4,))

    def advance(states, keys, tensors, t0, length, n=None):
        return stored(states, keys, tensors, jnp.int32(t0), length,
                      jnp.int32(length if n is None else n))

    advance.compiled = compiled  # the one jitted program behind every call (inspectable)
    advance.stored = stored  # and its executables kept between processes
    return StoredProgram(jax.jit(init_all), "init", setting), advance


# Host-side readings of the (P, R) batch, each one program (eager, each operation was one).
_census_all = jax.jit(jax.vmap(jax.vmap(census)))  # (P, R, n, n) → (P, R, 4)


@jax.jit
def _region_counts_all(lattice, masks):
    """``(P, R, n, n)`` lattice, ``(G, n, n)`` bool masks → ``(P, R, 4·G)``: the census of each
    masked region in turn. One program per shape, however many settings call it."""
    return jnp.concatenate([_census_all(jnp.where(m, lattice, INERT)) for m in masks], -1)


def lattice_counts(geometry, lattice) -> np.ndarray:
    """``(P, R, W)`` the census of a ``(P, R, n, n)`` lattice as :func:`recorded_counts`
    records it (the GHZ's, then the outer region's on a colonizable disk)."""
    if not geometry.beyond_ghz:
        return np.asarray(_census_all(lattice))
    return np.asarray(_region_counts_all(lattice, np.stack([geometry.ghz, geometry.outer])))
# (P, R, n, n) in the snapshot's dtype: a cast on the host made a fresh array per run and epoch.
_tc_age = jax.jit(lambda cells, t, dtype: tc_age(cells, t).astype(dtype), static_argnums=2)


def _snapshot(model: Model, states, t: int, age_dtype) -> dict[str, np.ndarray]:
    cells = model.cells_fn(states)  # attribute access: applies to the (P, R) batch as it is
    return {"lattice": np.asarray(cells.lattice),
            "tc_age": np.asarray(_tc_age(cells, t, np.dtype(age_dtype)))}


def _programs(galaxy, resets, batch, spec: RunSpec, mesh, cache: ProgramCache) -> Programs:
    batching = resolve_batching(spec.batching)
    key = (galaxy, resets, batch.structure, spec.kernel, batching, mesh)

    def build():
        init, advance = make_ensemble_fns(galaxy, resets, batch.structure, spec.kernel, batching, mesh)
        return Programs(init, advance, spec.kernel.model(galaxy, resets, batch.structure))

    return cache.get(key, build)


def _place(states, mesh):
    """A slot's states on the mesh: the run axis split, as ``advance`` returns them
    (``P(None, "runs")``), an empty leaf replicated (JAX's reading of it). An equal sharding
    spelled otherwise is another jit signature: a second trace and compile for chunk 2."""
    if mesh is None:
        return states
    whole = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    return jax.tree.map(lambda x: jax.device_put(x, _run_axis(mesh, 2, 1) if x.size else whole), states)


def _place_keys(keys, mesh):
    """A slot's ``(r, 2)`` run keys on the mesh, split as its states are."""
    return keys if mesh is None else jax.device_put(keys, _run_axis(mesh, keys.ndim, 0))


def _snapshot_store(epochs: list, P: int, R: int):
    """``slices(b, like)``: epoch ``b``'s ``(points, runs, ...)`` slices of one ``(points, runs,
    epochs, ...)`` array per variable over the sorted ``epochs``, made at first use as
    ``like``'s leaves ``(p, r, ...)``, in ordinary pages (:func:`empty_small_pages`). Each
    epoch's snapshot is written into them once and the results take the arrays whole:
    stacking them afresh (1.3 GB at the paper preset) took 3.7 s, mostly in the page faults
    of new memory."""
    store = {}

    def slices(b: int, like: dict) -> dict:
        if not store:
            for k, v in like.items():
                store[k] = empty_small_pages((P, R, len(epochs)) + np.shape(v)[2:], v.dtype)
        i = epochs.index(b)
        return {k: a[:, :, i] for k, a in store.items()}

    return slices


def _take_snapshot(progs: Programs, slots, layout, b: int, T: int, slices) -> dict:
    """Epoch ``b``'s snapshot of every slot, gathered into its ``slices``; the slots'
    temporaries are handed back before the next chunk's."""
    values = [_snapshot(progs.model, s, b, _age_dtype(T)) for s in slots]
    snap = gather(values, layout, slices(b, values[0]))
    del values
    release_freed()
    return snap


def _start(progs: Programs, layout, keys, batch, slot_keys, slot_tensors, spec: RunSpec,
           galaxy: Galaxy, mesh, checkpoint, fingerprint, slices):
    """``(slots, t_done, census, snapshots)`` at the start, the state of every slot of
    ``layout`` (``slot_keys`` and ``slot_tensors`` its keys and points): a checkpoint's (proved:
    checksum and the model's invariants, else refused), or t = 0's. Snapshots are written into
    ``slices`` (:func:`_snapshot_store`)."""
    T = galaxy.t_now
    if checkpoint is not None and Path(checkpoint).exists():
        template = jax.eval_shape(progs.init, keys, batch)
        states, t_done, cen, snaps = _load_checkpoint(checkpoint, fingerprint, template,
                                                      census_width(progs.model))
        _check_state(checkpoint, progs.model.cells_fn(states).lattice, t_done, cen, snaps,
                     galaxy.geometry, spec.snapshot_epochs)
        slots = [take(states, layout, s) for s in layout]
        del states
        for b, snap in snaps.items():
            snaps[b] = slices(b, snap)
            for k, v in snaps[b].items():
                v[...] = snap[k]
    else:
        slots = [progs.init(k, tens) for k, tens in zip(slot_keys, slot_tensors)]
        t_done, snaps = 0, {}
        cen = np.zeros((n_points(batch), spec.runs, T + 1, census_width(progs.model)), np.int32)
    slots = [_place(s, mesh) for s in slots]
    if t_done == 0:
        cen[:, :, 0] = gather([lattice_counts(galaxy.geometry, progs.model.cells_fn(s).lattice)
                               for s in slots], layout)
        if 0 in spec.snapshot_epochs:
            snaps[0] = _take_snapshot(progs, slots, layout, 0, T, slices)
    return slots, t_done, cen, snaps


def _chunk(progs: Programs, layout, slots, slot_keys, slot_tensors, cen, a: int, b: int, length: int):
    """Steps ``a`` to ``b`` of every slot, each call dispatched before any result is read (the
    devices work on while the host waits); their census rows go into ``cen``."""
    out = [progs.advance(s, k, tens, a, length, b - a) for s, k, tens in zip(slots, slot_keys, slot_tensors)]
    for s, (_, c) in zip(layout, out):
        cen[s.points[:, None], s.runs[None, :], a + 1:b + 1] = np.asarray(c)[:, :, : b - a]
    return [state for state, _ in out]


def _restart_rate(bar, desc: str) -> None:
    """Start a progress bar's rate and ETA afresh from its current count."""
    n = bar.n
    bar.reset(total=bar.total)
    bar.initial = bar.n = bar.last_print_n = n
    bar.set_description(desc)


def _age_dtype(t_now: int):
    return np.int16 if t_now < 2**15 else np.int32


def simulate(
    galaxy: Galaxy,
    tensor: TransitionTensor,
    resets: Resets = Resets(),
    spec: RunSpec = RunSpec(),
    *,
    checkpoint: str | os.PathLike | None = None,
    keep_checkpoint: bool = False,
    progress: bool = True,
    memory_limit_bytes: int | None = None,
    config: dict | None = None,
    programs: ProgramCache | None = None,
) -> Ensemble:
    """Run an ensemble of histories (docs/model.md §1–6, §11–12).

    Args:
        galaxy: the lattice, time axis and habitability onsets (docs/model.md §1, §4).
        resets: the reset events (docs/model.md §5).
        tensor: one :class:`~ghz_jax.model.TransitionTensor` or a batch from
            :func:`~ghz_jax.model.stack` (leading "points" axis); every point uses the same
            run keys (common random numbers across points).
        spec: runs, seed, chunking, snapshot epochs and the kernel.
        checkpoint: optional path; the state is saved there atomically after every chunk,
            and an existing checkpoint of the same configuration is resumed (bitwise equal to
            an uninterrupted run). A checkpoint carries a checksum and is checked against the
            model's invariants on resume: a damaged one, or a file that is not a checkpoint, is
            refused (``ParameterError``), never resumed. It is removed when the run completes,
            unless ``keep_checkpoint``.
        keep_checkpoint: keep the checkpoint when the run completes, holding the final state
            (resuming from it then returns the result without stepping), so that the caller can
            remove it only once the results are durably saved (``ghz-jax run`` does).
        progress: show a progress bar (steps, steps/s, ETA) between chunks.
        memory_limit_bytes: refuse runs estimated to need more (default: available memory).
        config: the resolved configuration to record (and to match a checkpoint against).
        programs: the cache of compiled programs (default :data:`DEFAULT_PROGRAMS`).

    Returns:
        :class:`~ghz_jax.ensemble.Ensemble` with census ``(points, runs, t_now + 1, 4)``
        int32 (``points`` is 1 for a single tensor) and snapshots at ``spec.snapshot_epochs``.

    Raises:
        ParameterError: a snapshot epoch outside ``[0, t_now]``, or a checkpoint written by
            another configuration, damaged, inconsistent or not a checkpoint at all (kind
            ``"Checkpoint"``; the file is left alone).
        MemoryError: the run is estimated to need more than ``memory_limit_bytes``.
    """
    spec.validate_for(galaxy)
    batch = as_batch(tensor)
    est = memory_estimate(galaxy, batch, spec, resets)
    check_memory(est, memory_limit_bytes)
    config = dict(config or {})
    fingerprint = _fingerprint(galaxy, batch, resets, spec, config)
    mesh = run_mesh(spec.runs)
    progs = _programs(galaxy, resets, batch, spec, mesh, DEFAULT_PROGRAMS if programs is None else programs)
    keys = run_keys(spec)
    layout = slot_layout(n_points(batch), spec.runs, 1 if mesh is None else mesh.devices.size,
                         resolve_batching(spec.batching) == "map")
    slot_keys = [_place_keys(take_runs(keys, s), mesh) for s in layout]
    slot_tensors = [take_points(batch, s) for s in layout]
    T = galaxy.t_now
    t_start = time.perf_counter()
    slices = _snapshot_store(sorted(set(spec.snapshot_epochs)), n_points(batch), spec.runs)
    slots, t_done, cen, snaps = _start(progs, layout, keys, batch, slot_keys, slot_tensors, spec, galaxy,
                                       mesh, checkpoint, fingerprint, slices)
    # The first chunk includes compiling (or loading from JAX's compilation cache): say so, and
    # start the rate afterwards, so that the ETA is that of the steps alone.
    bar = tqdm(total=T, initial=t_done, unit="step", disable=not progress,
               desc="ghz-jax (compiling)", smoothing=0.3)
    compiling = True
    try:
        for a, b in chunk_bounds(T, spec.chunk_steps, spec.snapshot_epochs):
            if b <= t_done:
                continue
            a = max(a, t_done)  # a checkpoint may sit inside a chunk of another size
            slots = _chunk(progs, layout, slots, slot_keys, slot_tensors, cen, a, b, min(spec.chunk_steps, T))
            if b in spec.snapshot_epochs:
                snaps[b] = _take_snapshot(progs, slots, layout, b, T, slices)
            t_done = b
            if checkpoint is not None and (b < T or keep_checkpoint):
                _save_checkpoint(checkpoint, fingerprint, gather(slots, layout), t_done, cen, snaps)
            bar.update(b - a)
            if compiling:
                _restart_rate(bar, "ghz-jax")
                compiling = False
    finally:
        bar.close()
    if checkpoint is not None and not keep_checkpoint:
        Path(checkpoint).unlink(missing_ok=True)
    metadata = {"seed": spec.seed, "versions": versions(), "wall_s": time.perf_counter() - t_start,
                "memory_estimate_bytes": est, "points": n_points(batch), "runs": spec.runs,
                "first_run": spec.first_run}
    if progs.model.counters_fn is not None:  # e.g. the event kernel's dense-path steps
        counters = gather([progs.model.counters_fn(s) for s in slots], layout)
        metadata["kernel_counters"] = {k: v.tolist() for k, v in counters.items()}  # (points, runs)
    del slots  # the state is freed before the caller writes its results (phase 3 of _memory)
    release_freed()
    if progs.model.outer_counts_fn is not None:  # a disk: the GHZ's census, the outer region's
        cen, outer = np.ascontiguousarray(cen[..., :4]), np.ascontiguousarray(cen[..., 4:])
    else:
        outer = None
    return Ensemble(cen, snaps, galaxy.geometry.V0, config, metadata, outer)

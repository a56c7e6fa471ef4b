"""Ensembles of GHZ histories: ``lax.scan`` over 1-Myr steps, ``vmap`` over Monte Carlo runs
and over points of transition-tensor space, in chunks with progress and checkpoints.

MODEL.md §1 (time), §6 (outputs: census ``M_σ(t)`` at every step, ``V/V0``, lattice and TC-age
snapshots only at requested epochs). The result's census has shape
``(points, runs, t_now + 1, 4)``; index ``t`` is the state after ``t`` steps.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from . import tensor as tensor_mod
from .galaxy import Galaxy
from .resets import Resets
from .clock import ClockState, make_clock_model
from .step import CellState, census, make_model, tc_age
from .tensor import TransitionTensor

DEFAULT_EPOCHS = tuple(range(9000, 10001, 100))
KERNELS = {"clock": make_clock_model, "exact": make_model}
BATCHING = ("auto", "map", "vmap")


@dataclass(frozen=True)
class RunSpec:
    """How to run an ensemble (not the physics).

    ``runs``: Monte Carlo runs per tensor point (1–100 000). ``seed``: base seed; run ``r``
    uses ``fold_in(PRNGKey(seed), first_run + r)``. ``first_run``: id of the first run (to
    split one ensemble over hosts). ``chunk_steps``: steps per compiled ``scan`` chunk (progress,
    checkpoints and snapshots happen between chunks; the result does not depend on it).
    ``snapshot_epochs``: steps at which the full lattice and TC ages are kept.
    ``kernel``: ``"clock"`` (default, the fast hazard-clock kernel of :mod:`ghz_jax.clock`)
    or ``"exact"`` (the reference step of :mod:`ghz_jax.step`); both are exact in
    distribution but draw different random numbers.
    ``batching``: how the members (points × runs) on one device are advanced: ``"map"``
    one after another, ``"vmap"`` as one vectorised program, ``"auto"`` (default) ``"map"`` on
    CPU and ``"vmap"`` on accelerators. The result is bitwise the same either way; see
    :func:`resolve_batching` for why it matters for speed.
    """

    runs: int = 10
    seed: int = 0
    first_run: int = 0
    chunk_steps: int = 500
    snapshot_epochs: tuple[int, ...] = DEFAULT_EPOCHS
    kernel: str = "clock"
    batching: str = "auto"

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise ValueError(f"run.kernel = {self.kernel!r}: allowed {tuple(KERNELS)}")
        if self.batching not in BATCHING:
            raise ValueError(f"run.batching = {self.batching!r}: allowed {BATCHING}")
        checks = [
            ("runs", self.runs, 1, 100_000),
            ("seed", self.seed, 0, 2**31 - 1),
            ("first_run", self.first_run, 0, 2**31 - 1),
            ("chunk_steps", self.chunk_steps, 1, 1_000_000),
        ]
        for name, v, lo, hi in checks:
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and lo <= v <= hi):
                raise ValueError(f"run.{name} = {v!r}: must be an integer in [{lo}, {hi}]")
        object.__setattr__(self, "snapshot_epochs", tuple(sorted(set(int(e) for e in self.snapshot_epochs))))

    def validate_for(self, galaxy: Galaxy):
        bad = [e for e in self.snapshot_epochs if not 0 <= e <= galaxy.t_now]
        if bad:
            raise ValueError(f"run.snapshot_epochs {bad}: must lie in [0, t_now = {galaxy.t_now}]")


@dataclass
class Ensemble:
    """Results of :func:`simulate` (or :func:`ghz_jax.results.load`).

    ``census``: ``(points, runs, t_now + 1, 4)`` int32 ``M_σ(t)``. ``snapshots``:
    ``{epoch: {"lattice": (points, runs, n, n) uint8, "tc_age": (points, runs, n, n) int}}``
    (σ = 4 marks inert cells; TC age −1 where σ ≠ 3). ``V0``: active cells. ``config``:
    the full resolved configuration (a dict), ``metadata``: seed, versions, timings."""

    census: np.ndarray
    snapshots: dict[int, dict[str, np.ndarray]]
    V0: int
    config: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)

    @property
    def v_over_v0(self) -> np.ndarray:
        """``(points, runs, t_now + 1)`` ``V/V0(t) = M_3(t) / V0`` (MODEL.md §6)."""
        return self.census[..., 3] / self.V0

    @property
    def t(self) -> np.ndarray:
        """Steps ``0..t_now`` (Myr since the start)."""
        return np.arange(self.census.shape[2])


def versions() -> dict[str, str]:
    """Versions of the packages that determine a result."""
    import importlib.metadata as md

    out = {}
    for name in ("ghz_jax", "jax", "jaxlib", "numpy", "scipy", "h5py", "equinox"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    out["jax_backend"] = jax.default_backend()
    out["prng_impl"] = str(jax.config.jax_default_prng_impl)
    return out


def n_points(tensor: TransitionTensor) -> int | None:
    """Points in a batched tensor (leading axis), or ``None`` for a single tensor."""
    return None if jnp.ndim(tensor.tau_myr) == 1 else int(jnp.shape(tensor.tau_myr)[0])


def as_batch(tensor: TransitionTensor) -> TransitionTensor:
    return tensor_mod.stack([tensor]) if n_points(tensor) is None else tensor


def memory_estimate(galaxy: Galaxy, tensor: TransitionTensor, spec: RunSpec) -> dict[str, int]:
    """Bytes a run needs, by part (checked before any work starts)."""
    from .step import layout

    box = galaxy.geometry.n ** 2
    S = layout(tensor).n_slots
    P, R = n_points(tensor) or 1, spec.runs
    # Members whose step temporaries are alive at once: the whole batch under vmap, else one
    # per device (plus the slice of the stacked state it works on).
    mesh = run_mesh(R)
    devices = 1 if mesh is None else mesh.devices.size
    vectorised = resolve_batching(spec.batching) == "vmap"
    at_once = P * R if vectorised else devices
    if spec.kernel == "clock":
        # lattice, t_int, j_int, r_f, (hz_f), entered, t_hab; step temporaries: flags, words.
        per_cell, temp_cell = 1 + 4 + 1 + 4 + 4 + 4 + 4, 8
    else:
        per_cell = 1 + 4 + 4 + (4 * S if tensor.spread == "entry" else 0)
        # Step temporaries: uniforms, hazards, cumulative hazards, counts (unfused bound).
        temp_cell = 4 * (1 + S) + 8 * S + 16
    # Initialisation runs one run at a time; its draws and hazards (measured ≈ 150 B/cell).
    init_cell = 40 * (3 + S)
    age_bytes = 2 if galaxy.t_now < 2**15 else 4
    parts = {
        "state": P * R * box * per_cell,  # chunks donate their input state
        "step_temporaries": at_once * box * (temp_cell + (0 if vectorised else per_cell)),
        "initialisation": devices * box * init_cell,
        "compiler": 400 * 2**20,  # XLA's own working set, measured at every lattice size
        "census": P * R * (galaxy.t_now + 1) * 4 * 4,
        "snapshots": len(spec.snapshot_epochs) * P * R * box * (1 + age_bytes),
    }
    parts["total"] = sum(parts.values())
    return parts


def available_memory() -> int:
    """Bytes of memory available now (``MemAvailable``), or 8 GiB if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 8 * 2**30


def _check_memory(est: dict[str, int], limit: int | None):
    limit = available_memory() if limit is None else limit
    if est["total"] > limit:
        parts = ", ".join(f"{k} {v / 2**30:.2f} GiB" for k, v in est.items() if k != "total")
        raise MemoryError(
            f"this run needs about {est['total'] / 2**30:.2f} GiB ({parts}) but "
            f"{limit / 2**30:.2f} GiB is available: reduce run.runs, the number of tensor "
            "points, grid.cells_per_kpc or run.snapshot_epochs"
        )


def chunk_bounds(t_now: int, chunk: int, epochs) -> list[tuple[int, int]]:
    """Chunk ``[a, b)`` boundaries: every ``chunk`` steps and at every snapshot epoch."""
    cuts = sorted(set(range(0, t_now, chunk)) | {e for e in epochs if 0 < e < t_now} | {t_now})
    return list(zip(cuts[:-1], cuts[1:]))


def run_mesh(runs: int) -> jax.sharding.Mesh | None:
    """Mesh that splits the Monte Carlo run axis over the local devices, or ``None`` on one.

    Uses the largest device count that divides ``runs``. Runs never interact, so the result is
    the same on any number of devices (tested with 4 forced host devices). On a CPU, JAX shows
    one device unless told otherwise: ``jax.config.update("jax_num_cpu_devices", n)`` before
    the first computation (``ghz-jax run`` does this, one device per core) makes the cores run
    separate runs at once."""
    devices = jax.local_devices()
    d = max(k for k in range(1, len(devices) + 1) if runs % k == 0)
    return None if d == 1 else jax.sharding.Mesh(np.array(devices[:d]), ("runs",))


def resolve_batching(batching: str, backend: str | None = None) -> str:
    """``"map"`` or ``"vmap"`` for ``RunSpec.batching`` on ``backend`` (default: JAX's).

    The clock kernel's event loops run, under ``vmap``, to the largest trip count in the batch,
    so a vectorised batch costs as much per member as its busiest member (points of tensor
    space with different activity differed by 2.6× at R = 25). On a CPU, a vectorised batch
    is no faster per member than one member alone (measured at R = 100), so ``"auto"``
    advances them one after another there; an accelerator needs the batch to fill it."""
    if batching != "auto":
        return batching
    return "map" if (backend or jax.default_backend()) == "cpu" else "vmap"


def _run_axis(mesh, ndim: int, axis: int) -> jax.sharding.NamedSharding:
    spec = [None] * ndim
    spec[axis] = "runs"
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(*spec))


def process_share(spec: RunSpec, process_index: int, process_count: int) -> RunSpec:
    """The block of runs of one process of a multi-host ensemble (``jax.distributed``):
    ``runs / process_count`` consecutive runs starting at ``first_run + index · share``.
    Runs never interact, so hosts need no collectives; :func:`ghz_jax.results.merge` joins
    their results files."""
    if spec.runs % process_count:
        raise ValueError(
            f"run.runs = {spec.runs}: must be a multiple of the {process_count} processes"
        )
    share = spec.runs // process_count
    return dataclasses.replace(spec, runs=share, first_run=spec.first_run + process_index * share)


def run_keys(spec: RunSpec) -> jax.Array:
    """``(runs, 2)`` per-run keys ``fold_in(PRNGKey(seed), first_run + r)``."""
    base = jax.random.PRNGKey(spec.seed)
    ids = spec.first_run + jnp.arange(spec.runs)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(ids)


def make_ensemble_fns(galaxy: Galaxy, resets: Resets, tensor: TransitionTensor, kernel: str = "clock",
                      batching: str = "auto", mesh: jax.sharding.Mesh | None = None):
    """``(init, advance)``: jitted over (points, runs).

    ``init(keys, tensors) → states``; ``advance(states, keys, tensors, t0, length) →
    (states, census (P, R, length, 4))``; ``length`` is static. ``batching``: see
    :class:`RunSpec`. ``mesh`` (:func:`run_mesh`): the run axis of keys and states is split
    over its devices with ``shard_map``, each device advancing its own runs (a per-device loop
    over members cannot be expressed by sharding annotations alone). Cached on the setting,
    the tensor's static structure, the batching and the mesh, so repeated ensembles reuse
    their compiled code."""
    return _ensemble_fns(galaxy, resets, tensor.elements, tensor.spread, tensor.conversion,
                         kernel, resolve_batching(batching), mesh)


@functools.lru_cache(maxsize=16)
def _ensemble_fns(galaxy, resets, elements, spread, conversion, kernel, batching, mesh):
    template = TransitionTensor(
        elements, jnp.ones(len(elements)), jnp.zeros(len(elements)), jnp.zeros((4, 4)),
        spread, conversion,
    )
    model = KERNELS[kernel](galaxy, resets, template)

    def vectorised(flat, keys, tensors, ts):
        def body(s, t):
            s = model.batch_step_fn(s, t, keys, tensors)
            return s, jax.vmap(model.census_fn)(s)

        flat, cen = jax.lax.scan(body, flat, ts)
        return flat, jnp.moveaxis(cen, 0, 1)

    def one_by_one(flat, keys, tensors, ts):
        # A loop over members updating the stacked state in place (lax.map would keep a second
        # copy of every member's state).
        def member(m, carry):
            flat, cen = carry
            pick = lambda x: jax.lax.dynamic_index_in_dim(x, m, keepdims=False)  # noqa: E731
            key, tens = pick(keys), jax.tree.map(pick, tensors)

            def body(s, t):
                s = model.step_fn(s, t, key, tens)
                return s, model.census_fn(s)

            s, c = jax.lax.scan(body, jax.tree.map(pick, flat), ts)
            put = lambda x, y: jax.lax.dynamic_update_index_in_dim(x, y, m, 0)  # noqa: E731
            return jax.tree.map(put, flat, s), put(cen, c)

        cen = jnp.zeros((keys.shape[0], ts.shape[0], 4), jnp.int32)
        return jax.lax.fori_loop(0, keys.shape[0], member, (flat, cen))

    advance_members = vectorised if batching == "vmap" else one_by_one

    def advance_all(states, keys, tensors, t0, length):
        # (points, runs) flattened into one batch: every point reuses the run keys (common
        # random numbers) and each member carries its point's tensor.
        P, R = tensors.tau_myr.shape[0], keys.shape[0]
        flat = jax.tree.map(lambda x: x.reshape((P * R,) + x.shape[2:]), states)
        member_keys = jnp.tile(keys, (P, 1))
        member_tensors = jax.tree.map(lambda x: jnp.repeat(x, R, axis=0), tensors)
        flat, cen = advance_members(flat, member_keys, member_tensors, t0 + jnp.arange(length))
        unflat = jax.tree.map(lambda x: x.reshape((P, R) + x.shape[1:]), flat)
        return unflat, cen.reshape(P, R, length, 4)

    def init_all(keys, tensors):
        # One run at a time: the initial draws are the largest temporaries of a run.
        return jax.lax.map(lambda tens: jax.lax.map(lambda k: model.init_fn(k, tens), keys), tensors)

    if mesh is not None:
        from jax.sharding import PartitionSpec as Spec

        runs, states, whole = Spec("runs"), Spec(None, "runs"), Spec()
        # No collectives anywhere, so the per-device programs need no varying-axis typing
        # (which the kernels' fresh loop carries would otherwise have to declare).
        smap = functools.partial(jax.shard_map, mesh=mesh, check_vma=False)
        init_all = smap(init_all, in_specs=(runs, whole), out_specs=states)
        local_advance = advance_all

        def advance_all(states_, keys, tensors, t0, length):
            return smap(functools.partial(local_advance, length=length),
                        in_specs=(states, runs, whole, whole), out_specs=(states, states),
                        )(states_, keys, tensors, t0)

    init = jax.jit(init_all)
    advance = jax.jit(advance_all, static_argnums=4, donate_argnums=0)
    return init, advance


def _snapshot(states: CellState, t: int, age_dtype) -> dict[str, np.ndarray]:
    return {
        "lattice": np.asarray(states.lattice),
        "tc_age": np.asarray(jax.vmap(jax.vmap(tc_age, (0, None)), (0, None))(states, t)).astype(age_dtype),
    }


def simulate(
    galaxy: Galaxy,
    tensor: TransitionTensor,
    resets: Resets = Resets(),
    spec: RunSpec = RunSpec(),
    *,
    checkpoint: str | os.PathLike | None = None,
    progress: bool = True,
    memory_limit_bytes: int | None = None,
    config: dict | None = None,
) -> Ensemble:
    """Run an ensemble of histories (MODEL.md §1–6).

    Args:
        galaxy, resets: the astrophysical setting.
        tensor: one :class:`TransitionTensor` or a batch from :func:`ghz_jax.tensor.stack`
            (leading "points" axis); every point uses the same run keys (common random
            numbers across points).
        spec: runs, seed, chunking and snapshot epochs.
        checkpoint: optional path; the state is saved there atomically after every chunk,
            and an existing checkpoint of the same configuration is resumed (bitwise equal to
            an uninterrupted run). It is removed when the run completes.
        progress: show a progress bar (steps, steps/s, ETA) between chunks.
        memory_limit_bytes: refuse runs estimated to need more (default: available memory).
        config: the resolved configuration to record (and to match a checkpoint against).

    Returns:
        :class:`Ensemble` with census ``(points, runs, t_now + 1, 4)``.
    """
    spec.validate_for(galaxy)
    batch = as_batch(tensor)
    est = memory_estimate(galaxy, batch, spec)
    _check_memory(est, memory_limit_bytes)
    config = dict(config or {})
    fingerprint = _fingerprint(galaxy, batch, resets, spec, config)
    age_dtype = np.int16 if galaxy.t_now < 2**15 else np.int32

    mesh = run_mesh(spec.runs)
    init, advance = make_ensemble_fns(galaxy, resets, batch, spec.kernel, spec.batching, mesh)
    keys = run_keys(spec)
    if mesh is not None:
        keys = jax.device_put(keys, _run_axis(mesh, keys.ndim, 0))
    P = n_points(batch)
    T = galaxy.t_now
    cen = np.zeros((P, spec.runs, T + 1, 4), np.int32)
    snaps: dict[int, dict[str, np.ndarray]] = {}
    t_done = 0
    t_start = time.perf_counter()
    if checkpoint is not None and Path(checkpoint).exists():
        states, t_done, cen, snaps = _load_checkpoint(checkpoint, fingerprint)
    else:
        states = init(keys, batch)
    if mesh is not None:
        # Every leaf is (points, runs, ...): split the run axis (a resumed state arrives whole).
        states = jax.tree.map(lambda x: jax.device_put(x, _run_axis(mesh, x.ndim, 1)), states)
    if t_done == 0:
        cen[:, :, 0] = np.asarray(jax.vmap(jax.vmap(census))(states.lattice))
        if 0 in spec.snapshot_epochs:
            snaps[0] = _snapshot(states, 0, age_dtype)

    bar = tqdm(total=T, initial=t_done, unit="step", disable=not progress, desc="ghz-jax", smoothing=0.3)
    try:
        for a, b in chunk_bounds(T, spec.chunk_steps, spec.snapshot_epochs):
            if b <= t_done:
                continue
            a = max(a, t_done)  # a checkpoint may sit inside a chunk of another size
            states, c = advance(states, keys, batch, a, b - a)
            cen[:, :, a + 1:b + 1] = np.asarray(c)
            if b in spec.snapshot_epochs:
                snaps[b] = _snapshot(states, b, age_dtype)
            t_done = b
            if checkpoint is not None and b < T:
                _save_checkpoint(checkpoint, fingerprint, states, t_done, cen, snaps)
            bar.update(b - a)
    finally:
        bar.close()
    if checkpoint is not None:
        Path(checkpoint).unlink(missing_ok=True)
    metadata = {
        "seed": spec.seed,
        "versions": versions(),
        "wall_s": time.perf_counter() - t_start,
        "memory_estimate_bytes": est,
        "points": P,
        "runs": spec.runs,
        "first_run": spec.first_run,
    }
    return Ensemble(cen, snaps, galaxy.geometry.V0, config, metadata)


# ----------------------------------------------------------------------------- checkpoints
def _fingerprint(galaxy, tensor, resets, spec, config) -> str:
    """A string that changes whenever anything that determines the result changes."""
    import json

    t = jax.tree.map(lambda x: np.asarray(x).tolist(), tensor)
    return json.dumps(
        {
            "galaxy": repr(galaxy.geometry), "t_now": galaxy.t_now,
            "sfr": galaxy.sfr.value.tolist(), "amr": galaxy.amr.value.tolist(),
            "habitability": repr(galaxy.habitability), "resets": repr(resets),
            "tensor": [t.elements, t.tau_myr, t.dtau_myr, t.reset, t.spread, t.conversion],
            "runs": spec.runs, "seed": spec.seed, "first_run": spec.first_run, "kernel": spec.kernel,
            "epochs": spec.snapshot_epochs, "config": config,
        },
        sort_keys=True,
        default=str,
    )


def _save_checkpoint(path, fingerprint, states: CellState, t_done, cen, snaps):
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["fingerprint"] = fingerprint
        f.attrs["t_done"] = t_done
        for name, leaf in states._asdict().items():
            f.create_dataset(f"state/{name}", data=np.asarray(leaf), compression="lzf")
        f.create_dataset("census", data=cen[:, :, : t_done + 1], compression="lzf")
        for epoch, d in snaps.items():
            for name, arr in d.items():
                f.create_dataset(f"snapshots/{epoch}/{name}", data=arr, compression="lzf")
    os.replace(tmp, path)


def _load_checkpoint(path, fingerprint):
    with h5py.File(path, "r") as f:
        if f.attrs["fingerprint"] != fingerprint:
            raise ValueError(
                f"checkpoint {path} was written by a different configuration; remove it or "
                "run with the configuration that wrote it"
            )
        t_done = int(f.attrs["t_done"])
        cls = ClockState if "state/census" in f else CellState
        states = cls(**{k: jnp.asarray(f[f"state/{k}"][...]) for k in cls._fields})
        part = f["census"][...]
        snaps = {
            int(e): {k: g[k][...] for k in g} for e, g in f.get("snapshots", {}).items()
        }
    import json

    T = json.loads(fingerprint)["t_now"]
    cen = np.zeros(part.shape[:2] + (T + 1, 4), np.int32)
    cen[:, :, : t_done + 1] = part
    return states, t_done, cen, snaps

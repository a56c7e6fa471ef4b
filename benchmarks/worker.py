"""One configuration, measured inside a fresh process (so that peak memory and compilation
are its own): :func:`measure` returns a dict of plain numbers.

The model is the exact fiducial one: ``ghz_jax.fiducial()`` (spread "entry"), ``Resets()``
and ``Galaxy(Geometry(cells_per_kpc=R))`` with habitability onset from the PFR (docs/model.md §1–5).
"""

from __future__ import annotations

import os
import platform
import resource
import time
from pathlib import Path

import numpy as np

from .plan import RELAXED, Config

#: A configuration runs only if this multiple of its estimated footprint fits in the available
#: memory: the measured peak (XLA's compiler and the init temporaries included) was up to
#: ~4× ``ghz_jax.memory_estimate`` on 2 cores, and an out-of-memory kill on a shared machine
#: may hit another process.
MEMORY_FACTOR = 4


def proc_status_mib(field: str) -> float | None:
    """``VmHWM`` (peak resident set) or ``VmRSS`` of this process from /proc/self/status, MiB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    if field == "VmHWM":  # ru_maxrss is in KiB on Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return None


def machine_info() -> dict:
    """Device, library versions, PRNG and CPUs, as seen by a child process."""
    import importlib.metadata as md

    import jax

    return {
        "devices": [str(d) for d in jax.devices()],
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "jaxlib": md.version("jaxlib"),
        "numpy": np.__version__,
        "prng_impl": str(jax.config.jax_default_prng_impl),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
    }


def tensor_points(points: int):
    """``points`` fiducial tensors with ``τ(P_230)`` spread over 0.5 dex below 600 Myr (the
    paper's variation, docs/model.md §8.7), stacked; one point is the fiducial tensor itself."""
    from ghz_jax import fiducial, stack

    fid = fiducial()
    tau, dtau = (float(x) for x in fid.timescale("P_230"))
    scale = np.logspace(0.0, -0.5, points) if points > 1 else np.ones(1)
    return stack([fid.replace(unit="Myr", P_230=(tau * s, dtau)) for s in scale])


def measure(cfg: Config, cache_dir: str) -> dict:
    """Measure ``cfg``; ``cache_dir`` holds warmed single-run states shared between the
    processes of one benchmark run (see :func:`_warm_state`). ``base_rss_mib`` is taken once
    the libraries are imported, so ``peak − base`` is the configuration's own memory
    (its arrays, and XLA's compilation and executables)."""
    import jax

    if cfg.devices > 1:  # before the backend starts, as ghz-jax run does
        jax.config.update("jax_num_cpu_devices", cfg.devices)
    import ghz_jax  # noqa: F401

    base = proc_status_mib("VmRSS")
    if cfg.kernel == "numpy":
        out = _measure_numpy(cfg)
    elif cfg.kernel in RELAXED:
        out = _measure_relaxed(cfg)
    else:
        out = _measure_jax(cfg, Path(cache_dir))
    out.update(base_rss_mib=base, peak_rss_mib=proc_status_mib("VmHWM"))
    return out


def _available_bytes() -> int:
    from ghz_jax.ensemble import available_memory

    return available_memory()


def _summary(cfg: Config, V0: int, block_s: list[float]) -> dict:
    """Median block time → time per (batched) step and active-cell updates per second."""
    med = float(np.median(block_s))
    return {
        "V0": V0,
        "block_s": block_s,
        "step_s": med / cfg.steps,
        "updates_per_s": V0 * cfg.points * cfg.runs * cfg.steps / med,
        "spread": (max(block_s) - min(block_s)) / med,
    }


def _time_blocks(run_block, state, cfg: Config):
    """``run_block(state, t_start) → state`` once (its one-time costs stay out of the timing),
    then ``cfg.repeats`` timed blocks, each continuing from the last: ``(first_s, [block_s])``."""
    t = time.perf_counter()
    state = run_block(state, cfg.t0)
    first_s = time.perf_counter() - t
    times = []
    for rep in range(cfg.repeats):
        t = time.perf_counter()
        state = run_block(state, cfg.t0 + (rep + 1) * cfg.steps)
        times.append(time.perf_counter() - t)
    return first_s, times


# --------------------------------------------------------------------------- ghz_jax kernels
def _measure_jax(cfg: Config, cache_dir: Path) -> dict:
    import jax
    import jax.numpy as jnp

    from ghz_jax import Galaxy, Geometry, Resets, RunSpec, memory_estimate
    from ghz_jax.ensemble import make_ensemble_fns, run_keys, run_mesh
    from ghz_jax.kernels import as_kernel

    galaxy = Galaxy(Geometry(cells_per_kpc=cfg.cells_per_kpc))
    tensors = tensor_points(cfg.points)
    spec = RunSpec(runs=cfg.runs, seed=cfg.seed, snapshot_epochs=())
    need = memory_estimate(galaxy, tensors, spec)["total"]
    if MEMORY_FACTOR * need > _available_bytes():
        return {"skipped": f"needs ~{MEMORY_FACTOR * need / 2**30:.1f} GiB (4 x ghz_jax.memory_estimate)"}
    mesh = run_mesh(cfg.runs)
    if cfg.devices > 1 and mesh is None:
        return {"skipped": f"{cfg.runs} runs cannot be split over {cfg.devices} devices"}
    init, advance = make_ensemble_fns(galaxy, Resets(), tensors.structure, as_kernel(cfg.kernel), mesh=mesh)
    keys = run_keys(spec)

    t = time.perf_counter()
    states = jax.block_until_ready(init(keys, tensors))
    init_s = time.perf_counter() - t
    init_hwm = proc_status_mib("VmHWM")
    # Compilation alone (lowering + XLA), ahead of time: the timed calls reuse this executable.
    t = time.perf_counter()
    steps = jnp.int32(cfg.steps)
    exe = advance.compiled.lower(states, keys, tensors, jnp.int32(0), cfg.steps, steps).compile()
    compile_s = time.perf_counter() - t

    def block(s, k, tn, t0):
        return exe(s, k, tn, jnp.int32(t0), steps)

    warm_s = 0.0
    if cfg.t0 > 0:
        t = time.perf_counter()
        treedef = jax.tree.structure(states)
        del states  # only one batch state alive at a time, so the peak is the step's own
        states = _warm_state(cfg, treedef, keys, tensors, block, advance, init, cache_dir)
        warm_s = time.perf_counter() - t

    def run_block(states, t_start):
        return jax.block_until_ready(block(states, keys, tensors, t_start))[0]

    first_s, times = _time_blocks(run_block, states, cfg)
    stats = jax.devices()[0].memory_stats() or {}
    peak_dev = stats.get("peak_bytes_in_use")
    return {
        **_summary(cfg, galaxy.geometry.V0, times),
        "init_s": init_s, "compile_s": compile_s, "warm_s": warm_s, "first_block_s": first_s,
        "init_peak_rss_mib": init_hwm, "memory_estimate_mib": need / 2**20,
        "device_peak_mib": None if peak_dev is None else peak_dev / 2**20,
    }


def _warm_state(cfg, treedef, keys, tensors, block, advance, init, cache_dir: Path):
    """The state at ``t0``: one run of the first tensor point advanced from t = 0 by the
    kernel itself, tiled over ``(points, runs)``. The single-run state is cached in
    ``cache_dir`` so that every batch of one (kernel, R, t0, seed) shares one warm-up; the
    tiled runs use their own keys from ``t0`` on, so they diverge at once."""
    import jax
    import jax.numpy as jnp

    path = cache_dir / f"{cfg.kernel}_R{cfg.cells_per_kpc}_t{cfg.t0}_seed{cfg.seed}.npz"
    if path.exists():
        with np.load(path) as f:
            leaves = [f[f"leaf{i}"] for i in range(len(f.files))]
    else:
        if (cfg.points, cfg.runs) == (1, 1):  # the compiled block already has this shape
            one, k1, t1, step = init(keys, tensors), keys, tensors, block
        else:
            k1, t1 = keys[:1], jax.tree.map(lambda x: x[:1], tensors)
            one = init(k1, t1)

            def step(s, k, tn, t):
                return advance(s, k, tn, t, cfg.steps)
        for t in range(0, cfg.t0, cfg.steps):
            one, _ = step(one, k1, t1, t)
        leaves = [np.asarray(x) for x in jax.tree.leaves(one)]
        np.savez(path, **{f"leaf{i}": x for i, x in enumerate(leaves)})
    batch = (cfg.points, cfg.runs)
    return jax.tree.unflatten(
        treedef, [jnp.array(np.broadcast_to(x, batch + x.shape[2:])) for x in leaves]
    )


# --------------------------------------------------------------------------- relaxed step
def relaxed_block(model, template, keys, steps: int):
    """``block(states, tau, t0) → (states, census)``: ``steps`` steps of a batch of runs with
    the element timescales ``tau`` (Myr) as the traced input, for forward and jvp timings."""
    import jax
    import jax.numpy as jnp

    def block(states, tau, t0):
        tens = template.__class__(template.elements, tau, template.dtau_myr, template.reset,
                                  template.spread, template.conversion)

        def body(s, t):
            s = jax.vmap(model.step_fn, (0, None, 0, None))(s, t, keys, tens)
            return s, jax.vmap(model.census_fn)(s)

        return jax.lax.scan(body, states, t0 + jnp.arange(steps))

    return block


def _measure_relaxed(cfg: Config) -> dict:
    """The relaxed step (mode "st", the default temperature) on the fiducial model, one run per
    key, vmapped: ``relaxed`` times the forward pass, ``relaxed_jvp`` the forward pass with one
    forward-mode tangent (d/d log τ of every element), which is what one gradient component
    costs (experiments/inference_results.md). Dense programs: timed from t = ``cfg.t0``."""
    import jax
    import jax.numpy as jnp

    from ghz_jax import Galaxy, Geometry, Resets, RunSpec
    from ghz_jax.kernels import make_relaxed_model
    from ghz_jax.ensemble import run_keys

    if cfg.points != 1:
        return {"skipped": "the relaxed benchmark has one tensor point"}
    galaxy = Galaxy(Geometry(cells_per_kpc=cfg.cells_per_kpc))
    tensor = tensor_points(1)
    template = jax.tree.map(lambda x: x[0], tensor)
    model = make_relaxed_model(galaxy, Resets(), template)
    keys = run_keys(RunSpec(runs=cfg.runs, seed=cfg.seed))

    block = relaxed_block(model, template, keys, cfg.steps)

    if cfg.kernel == "relaxed":
        fn = block
    else:
        def fn(states, tau, t0):
            # Tangent τ: the derivative with respect to log τ of every element at once.
            return jax.jvp(lambda tt: block(states, tt, t0), (tau,), (tau,))

    t = time.perf_counter()
    states = jax.block_until_ready(jax.jit(jax.vmap(model.init_fn, (0, None)))(keys, template))
    init_s = time.perf_counter() - t
    init_hwm = proc_status_mib("VmHWM")
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(states, template.tau_myr, cfg.t0).compile()
    compile_s = time.perf_counter() - t

    def run_block(states, t_start):
        out = jax.block_until_ready(compiled(states, template.tau_myr, t_start))
        return out[0] if cfg.kernel == "relaxed" else out[0][0]

    first_s, times = _time_blocks(run_block, states, cfg)
    return {
        **_summary(cfg, galaxy.geometry.V0, times),
        "init_s": init_s, "compile_s": compile_s, "warm_s": 0.0, "first_block_s": first_s,
        "init_peak_rss_mib": init_hwm, "memory_estimate_mib": None, "device_peak_mib": None,
    }


# --------------------------------------------------------------------------- NumPy baseline
def _measure_numpy(cfg: Config) -> dict:
    from ghz_jax import Galaxy, Geometry, Resets, fiducial

    from .numpy_reference import NumpyModel

    galaxy = Galaxy(Geometry(cells_per_kpc=cfg.cells_per_kpc))
    tensor = fiducial()
    # hz and h (E planes of float32) plus about a dozen transient (n, n) arrays.
    need = galaxy.geometry.n ** 2 * (8 * len(tensor.elements) + 48)
    if MEMORY_FACTOR * need > _available_bytes():
        return {"skipped": f"needs ~{MEMORY_FACTOR * need / 2**30:.1f} GiB"}
    model = NumpyModel(galaxy, Resets(), tensor)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(cfg.seed)))

    t = time.perf_counter()
    st = model.init(rng)
    init_s = time.perf_counter() - t
    init_hwm = proc_status_mib("VmHWM")
    t = time.perf_counter()
    for step in range(cfg.t0):
        model.step(st, step, rng)
    warm_s = time.perf_counter() - t

    def run_block(t_start):
        # Like ghz_jax's advance, a block also returns the census of every step (docs/model.md §6).
        census = np.empty((cfg.steps, 4), np.int64)
        for a in range(cfg.steps):
            model.step(st, t_start + a, rng)
            census[a] = model.census(st)
        return census

    first_s, times = _time_blocks(lambda _, t_start: run_block(t_start), None, cfg)
    return {
        **_summary(cfg, galaxy.geometry.V0, times),
        "init_s": init_s, "compile_s": None, "warm_s": warm_s, "first_block_s": first_s,
        "init_peak_rss_mib": init_hwm, "memory_estimate_mib": need / 2**20, "device_peak_mib": None,
    }

"""The cost per step over the whole history (docs/model.md §10.4): the clock and event kernels
advanced through all ``t_now`` steps of one run of the fiducial model, timed block by block,
beside the NumPy baseline's cost per step measured in the same run.

    python -m benchmarks.history_cost                         # R = 25, 50, 100, 200
    python -m benchmarks.history_cost --sizes 25 --block 2000 --json /tmp/h.json

A block's time divided by its steps is the kernel's cost per step at that epoch; the number
of TCs at the block's end stands for the events (TC births and deaths change the forced
clocks of their neighbours, the event kernel's largest cost late in the history). Every
(kernel, R) runs in its own freshly spawned process, one after another, so that memory
peaks and compilations are their own; the block program is compiled ahead of time
(``compile_s``). The NumPy baseline (``benchmarks/numpy_reference.py``) is dense, so its cost
per step does not depend on the lattice contents: it is the median of a few short blocks
from t = 0 (``python -m benchmarks``'s own measurement, :func:`benchmarks.worker.measure`).
The model is ``python -m benchmarks``'s: ``fiducial()``, ``Resets()`` and
``Galaxy(Geometry(cells_per_kpc=R))``, seed 0, one run."""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

from . import worker
from .__main__ import isolated
from .plan import Config

#: Kernels whose whole history is timed.
HISTORY_KERNELS = ("clock", "event")


def history(kernel: str, R: int, t_now: int, block: int) -> dict:
    """One run of ``kernel`` at ``R`` through ``t_now`` steps in blocks of ``block`` steps
    (run inside a fresh process)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import ghz_jax as gj
    from ghz_jax.ensemble import make_ensemble_fns, run_keys
    from ghz_jax.kernels import as_kernel

    base = worker.proc_status_mib("VmRSS")
    galaxy = gj.Galaxy(gj.Geometry(cells_per_kpc=R), t_now=t_now)
    tensors = gj.stack([gj.fiducial()])
    keys = run_keys(gj.RunSpec(runs=1, seed=0, snapshot_epochs=()))
    init, advance = make_ensemble_fns(galaxy, gj.Resets(), tensors.structure, as_kernel(kernel), mesh=None)
    state = jax.block_until_ready(init(keys, tensors))
    t = time.perf_counter()
    exe = advance.compiled.lower(state, keys, tensors, jnp.int32(0), block, jnp.int32(block)).compile()
    compile_s = time.perf_counter() - t
    ms, tcs, total_s, starts = [], [], 0.0, list(range(0, t_now, block))
    for t0 in starts:
        n = min(block, t_now - t0)
        t = time.perf_counter()
        state, census = jax.block_until_ready(exe(state, keys, tensors, jnp.int32(t0), jnp.int32(n)))
        dt = time.perf_counter() - t
        total_s += dt
        ms.append(dt / n * 1e3)
        tcs.append(int(np.asarray(census)[..., n - 1, 3].flat[0]))  # census (points, runs, block, 4)
    return {"kernel": kernel, "R": R, "V0": galaxy.geometry.V0, "block": block, "starts": starts,
            "ms_per_step": ms, "tcs_at_block_end": tcs, "total_s": total_s,
            "compile_s": compile_s, "base_rss_mib": base, "peak_rss_mib": worker.proc_status_mib("VmHWM")}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.history_cost", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=lambda s: [int(x) for x in s.split(",")], default=[25, 50, 100, 200],
                   help="comma-separated R (cells per kpc), default 25,50,100,200")
    p.add_argument("--kernels", type=lambda s: s.split(","), default=list(HISTORY_KERNELS),
                   help=f"comma-separated subset of {HISTORY_KERNELS}")
    p.add_argument("--t-now", type=int, default=10_000, help="steps of the history (default 10000)")
    p.add_argument("--block", type=int, default=1000, help="steps per timed block (default 1000)")
    p.add_argument("--numpy-steps", type=int, default=3,
                   help="steps per block of the NumPy baseline (5 blocks, median; default 3; 0: skip it)")
    p.add_argument("--json", default=os.path.join(tempfile.gettempdir(), "ghz_jax_history_cost.json"),
                   help="output file (default: in the temporary directory; the committed figures "
                   "are benchmarks/history_cost.json)")
    args = p.parse_args(argv)
    bad = [k for k in args.kernels if k not in HISTORY_KERNELS]
    if bad:
        p.error(f"--kernels {','.join(bad)}: allowed {HISTORY_KERNELS}")
    for name in ("t_now", "block"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} {getattr(args, name)}: must be >= 1")
    if args.numpy_steps < 0:
        p.error(f"--numpy-steps {args.numpy_steps}: must be >= 0")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    out = {"machine": isolated(worker.machine_info), "args": vars(args), "numpy": {}, "runs": []}
    for R in args.sizes:
        if args.numpy_steps:
            cfg = Config("numpy", R, 1, 1, 0, args.numpy_steps, 5)
            out["numpy"][str(R)] = isolated(worker.measure, cfg, tempfile.gettempdir())
            print(f"numpy  R={R}: {out['numpy'][str(R)].get('step_s', float('nan')) * 1e3:.1f} ms/step", flush=True)
        for kernel in args.kernels:
            res = isolated(history, kernel, R, args.t_now, args.block)
            out["runs"].append(res)
            print(f"{kernel:6s} R={R}: {res['total_s']:.1f} s for {args.t_now} steps (compile "
                  f"{res['compile_s']:.1f} s); ms/step by block: "
                  + " ".join(f"{m:.2f}" for m in res["ms_per_step"]), flush=True)
            # After every configuration (a killed run keeps the rest), atomically.
            with open(args.json + ".tmp", "w") as f:
                json.dump(out, f, indent=1)
            os.replace(args.json + ".tmp", args.json)
    return out


if __name__ == "__main__":
    main()

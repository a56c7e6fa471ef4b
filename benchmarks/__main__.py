"""``python -m benchmarks``: time the ghz_jax kernels and the NumPy baseline (README.md).

Every configuration runs in its own freshly spawned process, one after another, so that its
peak memory (VmHWM) and its compilation are its own and measurements never overlap.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context

from . import report, worker
from .plan import FULL, KERNELS, QUICK, plan

#: The raw numbers BENCHMARKS.md cites (committed): where a full-plan run writes by default.
COMMITTED_JSON = "benchmarks/results.json"
#: Where a ``--quick`` run writes by default: outside the repository, so that a quick check
#: never overwrites the committed numbers (issue #13 D16).
QUICK_JSON = os.path.join(tempfile.gettempdir(), "ghz_jax_benchmarks_quick.json")
#: Where ``--device`` writes: the figures of a lent accelerator, beside the CPU's.
DEVICE_JSON = "benchmarks/results_device.json"


def default_json(quick: bool) -> str:
    """The output file when ``--json`` is not given: :data:`QUICK_JSON` for a ``--quick`` run,
    :data:`COMMITTED_JSON` otherwise (naming it with ``--json`` is the way to overwrite the
    committed numbers with a quick run's)."""
    return QUICK_JSON if quick else COMMITTED_JSON


def isolated(fn, *args):
    """``fn(*args)`` in a fresh spawned process (not forked: no JAX state is inherited)."""
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks",
        description="Time the ghz_jax kernels and the NumPy baseline (benchmarks/README.md).")
    p.add_argument("--quick", action="store_true",
                   help="R = 25 and 50, few batches, short blocks (under two minutes)")
    p.add_argument("--json", help=f"output file (default {COMMITTED_JSON}, the committed numbers; "
                   f"with --quick {QUICK_JSON}, so that a quick check never overwrites them)")
    p.add_argument("--sizes", type=lambda s: [int(x) for x in s.split(",")],
                   help="comma-separated R (cells per kpc) to keep from the plan, e.g. 25,50")
    p.add_argument("--kernels", type=lambda s: s.split(","), default=list(KERNELS),
                   help="comma-separated subset of %(default)s")
    p.add_argument("--t0", type=int, help="epoch the clock kernel's state is advanced to before "
                   "timing (default 3000, quick 1000)")
    p.add_argument("--dense-t0", type=int, default=0, help="the same for the exact and NumPy "
                   "kernels, whose cost does not depend on the lattice contents (default 0)")
    p.add_argument("--steps", type=int, help="steps per timed block (default 20, quick 10)")
    p.add_argument("--repeats", type=int, default=5, help="timed blocks, median reported (>= 5)")
    p.add_argument("--single", action="store_true", help="one run of one tensor point only")
    p.add_argument("--device", action="store_true",
                   help="the prepared one-call measurement for a lent accelerator: every kernel at "
                        "R = 25, 50, 100, 200 (one run, and the batches of the plan), written to "
                        f"{DEVICE_JSON}")
    args = p.parse_args(argv)
    if args.device:
        args.kernels, args.sizes = list(KERNELS), [25, 50, 100, 200]
        args.json = args.json or DEVICE_JSON
    args.json = args.json or default_json(args.quick)
    args.t0 = args.t0 if args.t0 is not None else (1000 if args.quick else 3000)
    args.steps = args.steps or (10 if args.quick else 20)
    known = sorted((QUICK if args.quick else FULL)["clock"])
    if args.sizes and set(args.sizes) - set(known):
        p.error(f"--sizes: this plan has R in {known}")
    bad = [k for k in args.kernels if k not in KERNELS]
    if bad:
        p.error(f"--kernels: unknown {bad}; allowed {list(KERNELS)}")
    if args.repeats < 5:
        p.error("--repeats must be >= 5")
    for name in ("t0", "dense_t0"):
        if getattr(args, name) < 0 or getattr(args, name) % args.steps:
            p.error(f"--{name.replace('_', '-')} must be a non-negative multiple of --steps ({args.steps})")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    configs = plan(quick=args.quick, sizes=args.sizes, kernels=args.kernels, t0=args.t0,
                   dense_t0=args.dense_t0, steps=args.steps, repeats=args.repeats, single=args.single)
    load_before = os.getloadavg()
    machine = isolated(worker.machine_info)
    print(f"devices {machine['devices']}, jax {machine['jax']}, {len(configs)} configurations", flush=True)
    rows = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ghz_bench_") as cache:
        for a, cfg in enumerate(configs, 1):
            print(f"[{a}/{len(configs)}] {cfg.label()} t0={cfg.t0} ... ", end="", flush=True)
            t = time.perf_counter()
            try:
                out = isolated(worker.measure, cfg, cache)
            except BrokenProcessPool:
                out = {"error": "worker process died (out of memory?)"}
            except Exception as e:  # a failed configuration must not lose the others
                out = {"error": f"{type(e).__name__}: {e}"}
            rows.append({**cfg.to_dict(), **out})
            if "step_s" in out:
                done = f"{1e3 * out['step_s']:.2f} ms/step"
            else:
                done = out.get("skipped") or out["error"]
            print(f"{done} ({time.perf_counter() - t:.0f} s)", flush=True)
    machine.update(load_before=load_before, load_after=os.getloadavg(),
                   total_s=time.perf_counter() - start)
    report.add_ratios(rows)
    print()
    print(report.header(machine))
    print(report.table(rows))
    settings = {k: v for k, v in vars(args).items() if k != "json"}
    report.write_json(args.json, machine, settings, rows)
    print(f"\nwritten {args.json} ({machine['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What a sweep of tensor points costs against the sum of its points run alone (docs/model.md
§14.1): the atlas's points one after another, and, for contrast, the points as one vectorised
batch (``run.batching = "vmap"``), whose event loops run to the busiest member's trip count.

    python -m benchmarks.sweep_cost                      # R = 10, 8 points, 4 runs, 2000 steps
    python -m benchmarks.sweep_cost --steps 10000 --json benchmarks/sweep_cost.json

The points span the colonization timescale τ_134 = τ_234 from 10^7 to 10^9 yr (the atlas's
first axis, where activity differs most) at the Table-2 TC lifetime; the Galaxy is the quick
preset's (Table 2, resets, planet-formation onset). Every timing is the median of
``--repeats`` repeats after one warm-up call (compiling), in one process, on JAX's CPU
device(s)."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import jax

import ghz_jax as gj
from ghz_jax import inference as inf
from ghz_jax.model import stack


def _median_s(fn, repeats: int) -> float:
    fn()  # compile (or load) first
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def measure(args) -> dict:
    cfg = gj.io.apply_overrides(gj.io.preset_config("quick"), [
        f"grid.cells_per_kpc={args.R}", f"time.t_now={args.steps}", "run.snapshot_epochs=[]"])
    r = gj.resolve(cfg)
    space = inf.ParameterSpace(r.tensor, ["P_134=P_234"], 7.0, 9.0)
    thetas = inf.grid_points(space, args.points)
    spec = gj.RunSpec(runs=args.runs, seed=1, snapshot_epochs=())
    progs = gj.ProgramCache()

    def single(theta):
        return lambda: gj.simulate(r.galaxy, space.to_tensor(theta), r.resets, spec, progress=False,
                                   programs=progs)

    singles = [_median_s(single(th), args.repeats) for th in thetas]
    # The atlas's own loop (atlas_points builds one PointSimulator per atlas, compiling once).
    sim = inf.PointSimulator(r.galaxy, r.resets, space, runs=args.runs, seed=1)
    sweep = _median_s(lambda: [sim(th) for th in thetas], args.repeats)
    batch = stack([space.to_tensor(th) for th in thetas])
    vspec = gj.RunSpec(runs=args.runs, seed=1, snapshot_epochs=(), batching="vmap")
    vmapped = _median_s(lambda: gj.simulate(r.galaxy, batch, r.resets, vspec, progress=False,
                                            programs=progs), args.repeats)
    return {"R": args.R, "V0": r.galaxy.geometry.V0, "steps": args.steps, "runs": args.runs,
            "points": args.points, "log10_tau_col": thetas[:, 0].tolist(), "single_s": singles,
            "sum_single_s": sum(singles), "atlas_sweep_s": sweep, "vmapped_sweep_s": vmapped,
            "atlas_over_sum": sweep / sum(singles), "vmapped_over_sum": vmapped / sum(singles),
            "devices": [str(d) for d in jax.devices()], "repeats": args.repeats,
            "load_average": [round(x, 2) for x in os.getloadavg()]}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.sweep_cost", description=__doc__.split("\n\n")[0])
    p.add_argument("--R", type=float, default=10.0, help="cells per kpc (default: %(default)s)")
    p.add_argument("--steps", type=int, default=2000, help="t_now, steps (default: %(default)s)")
    p.add_argument("--runs", type=int, default=4, help="runs per point (default: %(default)s)")
    p.add_argument("--points", type=int, default=8, help="tensor points (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (default: %(default)s)")
    p.add_argument("--json", default="benchmarks/sweep_cost.json", help="output (default: %(default)s)")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    out = measure(args)
    with open(args.json, "w") as f:
        json.dump(out, f, indent=1)
    print(f"R = {out['R']:g} (V0 = {out['V0']}), {out['points']} points x {out['runs']} runs x "
          f"{out['steps']} steps, median of {out['repeats']}:")
    print("  single points (s): " + ", ".join(f"{s:.2f}" for s in out["single_s"]))
    print(f"  sum {out['sum_single_s']:.2f} s; atlas sweep {out['atlas_sweep_s']:.2f} s "
          f"({out['atlas_over_sum']:.2f}x the sum); vmapped batch {out['vmapped_sweep_s']:.2f} s "
          f"({out['vmapped_over_sum']:.2f}x)")
    return out


if __name__ == "__main__":
    main()

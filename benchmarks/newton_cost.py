"""What one Newton step of the Fermi boundary costs (docs/model.md §10.3, §13): the whole
10-Gyr history of the R = 10 atlas's runs on the fused relaxed kernel, forward only, with one
forward-mode tangent along the colonization timescale, and with that tangent started later
(warm starts, ``inference.quiet_until``): at the last epoch before the runs' first TC (the same
derivative) and at the last epoch where no run holds more than ``--tc-fraction`` of V0 in TCs
(a derivative bias, reported against the full history's).

    python -m benchmarks.newton_cost                         # R = 10, 4 runs, one point
    python -m benchmarks.newton_cost --json benchmarks/newton_cost.json

The setting is experiments/atlas/atlas_R10.toml's (Table 2, resets, planet-formation onset),
at the point (log10 τ_col, log10 τ_310) of ``--theta`` (default on the boundary at
τ_310 = 10^6.91 yr); ⟨V/V0⟩(t_now) over the runs of the atlas's seed, as
``inference.trace_boundary`` evaluates it. Each variant is compiled first (the compile time is
reported apart), then timed in ``--repeats`` rounds that run every variant in turn, in one
process; the median is reported."""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _timed(fns: dict, repeats: int) -> dict:
    """``{name: (compile_and_first_s, [times])}``: each function called once (compiling it),
    then ``repeats`` rounds that call every function in turn, so that a change of the machine's
    load falls on all of them alike."""
    import jax

    out = {}
    for name, fn in fns.items():
        t = time.perf_counter()
        jax.block_until_ready(fn())
        out[name] = (time.perf_counter() - t, [])
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn())
            out[name][1].append(time.perf_counter() - t)
    return out


def measure(args) -> dict:
    import jax
    import jax.numpy as jnp

    import ghz_jax as gj
    from ghz_jax import inference as inf

    cfg = gj.io.merge(gj.io.preset_config("quick"), gj.io.load_toml(ROOT / "experiments/atlas/atlas_R10.toml"))
    setup = inf.atlas_setup(gj.resolve(cfg))  # as `ghz-jax atlas` reads it
    r, space = setup.resolved, setup.space  # θ = (log10 τ_col, log10 τ_310), yr
    keys = inf.keys_for(args.seed, args.runs)
    theta = jnp.asarray(args.theta, jnp.float32)
    one = jnp.asarray([1.0, 0.0], jnp.float32)  # d/d log10 τ_col at fixed τ_310
    kernel = gj.RelaxedKernel(fused=True)
    # The epochs of the warm starts, from the census of this point's own forward pass.
    census = jax.jit(inf.history_fn(r.galaxy, r.resets, space, kernel=kernel))(theta, keys)[1]
    starts = {k: inf.quiet_epoch(census, r.galaxy.geometry.V0, k) for k in args.tc_fraction}
    print("warm starts (TC fraction: last epoch): " + ", ".join(f"{k:g}: {g}" for k, g in starts.items()))
    out = {"quiet_until": {str(k): v for k, v in starts.items()}}
    variants = [("forward", False, None), ("tangent", True, None)]
    variants += [(f"tangent_warm_{k:g}", True, g) for k, g in starts.items()]
    fns = {}
    for name, tangent, grad_from in variants:
        f = inf.mean_v_over_v0_fn(r.galaxy, r.resets, space, keys, kernel=kernel, grad_from=grad_from)
        fns[name] = functools.partial(jax.jit((lambda th, f=f: jax.jvp(f, (th,), (one,))) if tangent else f),
                                      theta)
    for (name, tangent, _), (compile_s, times) in zip(variants, _timed(fns, args.repeats).values()):
        value = fns[name]()
        out[name] = {"compile_and_first_s": compile_s, "times_s": times,
                     "median_s": statistics.median(times),
                     "v_over_v0": float(value[0] if tangent else value),
                     "derivative": float(value[1]) if tangent else None}
        print(f"{name}: {out[name]['median_s']:.1f} s", flush=True)
    for name, _, _ in variants[1:]:
        out[name]["extra"] = out[name]["median_s"] / out["forward"]["median_s"] - 1.0
        out[name]["derivative_bias"] = out[name]["derivative"] / out["tangent"]["derivative"] - 1.0
    return out


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.newton_cost", description=__doc__.splitlines()[0])
    p.add_argument("--theta", type=lambda s: [float(x) for x in s.split(",")], default=[7.65, 6.909],
                   help="log10 tau_col, log10 tau_310 in yr (default %(default)s)")
    p.add_argument("--runs", type=int, default=4)
    p.add_argument("--seed", type=int, default=2012, help="the atlas's seed (default %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="timed evaluations, median reported")
    p.add_argument("--tc-fraction", type=lambda s: [float(x) for x in s.split(",")], default=[0.0, 1e-3],
                   help="warm starts: from the last epoch with at most this fraction of V0 in TCs in "
                   "every run (0: before the first TC, the same derivative; default %(default)s)")
    p.add_argument("--json", help="write the numbers here")
    args = p.parse_args(argv)
    if len(args.theta) != 2 or args.runs < 1 or args.repeats < 1:
        p.error("--theta needs two values; --runs and --repeats >= 1")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    load = os.getloadavg()
    out = {"settings": vars(args), "load_before": load, **measure(args), "load_after": os.getloadavg()}
    for name, v in out.items():
        if name.startswith("tangent"):
            print(f"{name}: one tangent adds +{100 * v['extra']:.0f} %, derivative "
                  f"{v['derivative']:.5g} ({100 * v['derivative_bias']:+.2f} % from the full history's)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()

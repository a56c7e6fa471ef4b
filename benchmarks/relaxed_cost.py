"""``python -m benchmarks.relaxed_cost``: the cost of the relaxed (differentiable) step against
the clock kernel, in one process (the protocol of benchmarks/README.md, but every variant in
this one process, so that their ratios are measured under the same conditions).

The model is the benchmark's exact fiducial one (``ghz_jax.fiducial()``, spread "entry",
``Resets()``, PFR onset; :mod:`benchmarks.worker`), one run. Measured at each R, in this order
and in this one process (so that the ratios compare like with like on a shared machine):

* ``clock``: :class:`~ghz_jax.kernels.ClockKernel` through the ensemble driver's compiled
  block, from its own state advanced to ``--t0`` (default 3000; its cost grows with the epoch);
* ``exact``: :class:`~ghz_jax.kernels.ExactKernel`, the same way, from ``--dense-t0``;
* ``relaxed`` / ``relaxed_jvp``: ``RelaxedKernel()`` (mode "st", the default), its forward
  pass and the forward pass with one forward-mode tangent (``jax.jvp``, d/d log τ of every
  element at once, as :mod:`benchmarks.worker` times it), from ``--dense-t0``;
* ``fused`` / ``fused_jvp``: the same with ``RelaxedKernel(fused=True)``;
* ``fused_jvp_col``: the fused step with the tangent of a Newton step of the Fermi boundary
  (docs/model.md §13): d/d log τ of the colonization elements (``P_134``, ``P_234``) only.

Each is compiled ahead of time and run once untimed; then ``--repeats`` (≥ 5) rounds time one
block of ``--steps`` (≥ 20) steps of every variant in turn (interleaved, so that a shared
machine's changing load affects all alike), each ``block_until_ready``; the median block is
reported, per step. The JSON (``--out``) holds the machine, the settings, every row (all block times) and
the ratios against the clock kernel at the same R.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from .plan import Config
from .worker import _summary, machine_info, relaxed_block, tensor_points

VARIANTS = ("clock", "exact", "relaxed", "relaxed_jvp", "fused", "fused_jvp", "fused_jvp_col")
#: The elements of the ``_col`` tangent: colonization (the Fermi boundary's τ_col).
COLONIZATION = ("P_134", "P_234", "P_034")


def _load() -> float:
    return os.getloadavg()[0]


def _driver_block(kernel, galaxy, tensors, cfg: Config):
    """``(run_block, state)`` of a forward-only kernel through the ensemble driver, its state
    advanced by the kernel itself to ``cfg.t0``; plus the compile seconds."""
    import jax
    import jax.numpy as jnp

    from ghz_jax import Resets, RunSpec
    from ghz_jax.ensemble import make_ensemble_fns, run_keys

    init, advance = make_ensemble_fns(galaxy, Resets(), tensors.structure, kernel, mesh=None)
    keys = run_keys(RunSpec(runs=1, seed=cfg.seed, snapshot_epochs=()))
    states = jax.block_until_ready(init(keys, tensors))
    t = time.perf_counter()
    n = jnp.int32(cfg.steps)
    exe = advance.compiled.lower(states, keys, tensors, jnp.int32(0), cfg.steps, n).compile()
    compile_s = time.perf_counter() - t

    def run_block(s, t_start):
        return jax.block_until_ready(exe(s, keys, tensors, jnp.int32(t_start), n)[0])

    for t_start in range(0, cfg.t0, cfg.steps):
        states = run_block(states, t_start)
    return run_block, states, compile_s


def _relaxed_block(kernel, galaxy, tensors, cfg: Config, jvp: bool, only=None):
    """The same for a relaxed kernel, as :func:`benchmarks.worker._measure_relaxed` builds it:
    one run, vmapped, the tangent (with ``jvp``) d/d log τ of every element (of the elements
    ``only``, if given); from the kernel's own state at ``cfg.t0`` (advanced by its forward
    pass)."""
    import jax
    import jax.numpy as jnp

    from ghz_jax import Resets, RunSpec
    from ghz_jax.ensemble import run_keys

    template = jax.tree.map(lambda x: x[0], tensors)
    model = kernel.model(galaxy, Resets(), template)
    keys = run_keys(RunSpec(runs=1, seed=cfg.seed, snapshot_epochs=()))

    block = relaxed_block(model, template, keys, cfg.steps)

    mask = jnp.asarray([only is None or e in only for e in template.elements], jnp.float32)

    def with_tangent(states, tau, t0):
        return jax.jvp(lambda tt: block(states, tt, t0), (tau,), (tau * mask,))

    states = jax.block_until_ready(jax.jit(jax.vmap(model.init_fn, (0, None)))(keys, template))
    t = time.perf_counter()
    exe = jax.jit(with_tangent if jvp else block).lower(states, template.tau_myr, 0).compile()
    compile_s = time.perf_counter() - t
    forward = exe if not jvp or not cfg.t0 else jax.jit(block).lower(states, template.tau_myr, 0).compile()
    for t_start in range(0, cfg.t0, cfg.steps):
        states = forward(states, template.tau_myr, t_start)[0]

    def run_block(s, t_start):
        out = jax.block_until_ready(exe(s, template.tau_myr, t_start))
        return out[0][0] if jvp else out[0]

    return run_block, states, compile_s


def prepare(name: str, R: int, args) -> dict:
    """One variant (of :data:`VARIANTS`) at ``R`` cells per kpc, compiled and at its start
    epoch: its ``Config``, ``run_block(state, t_start) → state`` and state."""
    from ghz_jax import Galaxy, Geometry
    from ghz_jax.kernels import ClockKernel, ExactKernel, RelaxedKernel

    galaxy = Galaxy(Geometry(cells_per_kpc=R))
    tensors = tensor_points(1)
    t0 = args.t0 if name == "clock" else args.dense_t0
    cfg = Config(name, R, 1, 1, t0, args.steps, args.repeats, args.seed)
    t = time.perf_counter()
    if name in ("clock", "exact"):
        kernel = ClockKernel() if name == "clock" else ExactKernel()
        run_block, state, compile_s = _driver_block(kernel, galaxy, tensors, cfg)
    else:
        kernel = RelaxedKernel(fused=name.startswith("fused"))
        run_block, state, compile_s = _relaxed_block(
            kernel, galaxy, tensors, cfg, jvp="_jvp" in name,
            only=COLONIZATION if "_col" in name else None)
    return {"name": name, "cfg": cfg, "V0": galaxy.geometry.V0, "run_block": run_block,
            "state": state, "compile_s": compile_s, "setup_s": time.perf_counter() - t}


def measure(variants: list[dict]) -> list[dict]:
    """Time prepared variants: one untimed block each, then ``repeats`` rounds in which every
    variant runs one timed block (interleaved, so that a change in the machine's load affects
    every variant alike); each block continues from the last."""
    def block(v, rep):
        t = time.perf_counter()
        v["state"] = v["run_block"](v["state"], v["cfg"].t0 + rep * v["cfg"].steps)
        return time.perf_counter() - t

    first = [block(v, 0) for v in variants]
    times = [[] for _ in variants]
    for rep in range(1, variants[0]["cfg"].repeats + 1):
        for v, ts in zip(variants, times):
            ts.append(block(v, rep))
    return [{"name": v["name"], **v["cfg"].to_dict(), **_summary(v["cfg"], v["V0"], ts),
             "compile_s": v["compile_s"], "setup_s": v["setup_s"], "first_block_s": f}
            for v, ts, f in zip(variants, times, first)]


def ratios(rows: list[dict]) -> dict:
    """Per R: each variant's time per step over the clock kernel's, and the tangent's extra
    cost over its own forward pass; with the issue's targets (forward ≤ 10× clock, one
    tangent ≤ +50 %)."""
    out = {}
    for R in sorted({r["cells_per_kpc"] for r in rows}):
        ms = {r["name"]: 1e3 * r["step_s"] for r in rows if r["cells_per_kpc"] == R}
        entry = {f"{k}_ms_per_step": v for k, v in ms.items()}
        if "clock" in ms:
            entry.update({f"{k}_over_clock": v / ms["clock"] for k, v in ms.items() if k != "clock"})
        for base, jvp in (("relaxed", "relaxed_jvp"), ("fused", "fused_jvp"), ("fused", "fused_jvp_col")):
            if base in ms and jvp in ms:
                entry[f"{jvp}_extra"] = ms[jvp] / ms[base] - 1.0
        if "fused_over_clock" in entry and "fused_jvp_extra" in entry:
            entry["target_forward_within_10x_clock"] = bool(entry["fused_over_clock"] <= 10.0)
            entry["target_tangent_adds_at_most_50pct"] = bool(entry["fused_jvp_extra"] <= 0.5)
        out[str(R)] = entry
    return out


def table(rows: list[dict], summary: dict) -> str:
    lines = [(f"{'variant':>12} {'R':>4} {'V0':>9} {'t0':>5} {'ms/step':>9} {'x clock':>8} "
              f"{'+-%':>5} {'compile s':>9}")]
    for r in rows:
        x = summary[str(r["cells_per_kpc"])].get(f"{r['name']}_over_clock")
        lines.append(f"{r['name']:>12} {r['cells_per_kpc']:>4} {r['V0']:>9,} {r['t0']:>5} "
                     f"{1e3 * r['step_s']:>9.2f} {'' if x is None else f'{x:8.2f}':>8} "
                     f"{100 * r['spread']:>5.0f} {r['compile_s']:>9.1f}")
    for R, s in summary.items():
        extra = [f"{j} +{100 * s[f'{j}_extra']:.0f} %" for j in ("relaxed_jvp", "fused_jvp", "fused_jvp_col")
                 if f"{j}_extra" in s]
        lines.append(f"R = {R}: " + ", ".join(extra))
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.relaxed_cost", description=__doc__.split("\n")[0])
    p.add_argument("--out", default="benchmarks/relaxed_cost.json", help="JSON file (default %(default)s)")
    p.add_argument("--sizes", type=lambda s: [int(x) for x in s.split(",")], default=[25],
                   help="comma-separated R (cells per kpc), default 25")
    p.add_argument("--variants", type=lambda s: s.split(","), default=list(VARIANTS),
                   help="comma-separated subset of %(default)s")
    p.add_argument("--t0", type=int, default=3000, help="the clock kernel's start epoch (default 3000)")
    p.add_argument("--dense-t0", type=int, default=0, help="the other kernels' start epoch (default 0)")
    p.add_argument("--steps", type=int, default=20, help="steps per timed block (>= 20)")
    p.add_argument("--repeats", type=int, default=5, help="timed blocks, median reported (>= 5)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.steps < 20 or args.repeats < 5:
        p.error("--steps must be >= 20 and --repeats >= 5")
    if set(args.variants) - set(VARIANTS):
        p.error(f"--variants: allowed {VARIANTS}")
    for name in ("t0", "dense_t0"):
        if getattr(args, name) < 0 or getattr(args, name) % args.steps:
            p.error(f"--{name.replace('_', '-')} must be a non-negative multiple of --steps")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    start, load0 = time.perf_counter(), _load()
    rows = []
    for R in args.sizes:
        prepared = []
        for name in [v for v in VARIANTS if v in args.variants]:
            prepared.append(prepare(name, R, args))
            print(f"{name} R={R}: compiled in {prepared[-1]['compile_s']:.1f} s", flush=True)
        rows += measure(prepared)
        del prepared
    summary = ratios(rows)
    machine = {**machine_info(), "load_1min_before": load0, "load_1min_after": _load(),
               "total_s": time.perf_counter() - start}
    print(f"devices {machine['devices']}, jax {machine['jax']}, {machine['cpu_count']} CPUs, "
          f"load {load0:.2f} -> {machine['load_1min_after']:.2f}, {machine['total_s']:.0f} s")
    print(table(rows, summary))
    result = {"machine": machine, "settings": vars(args), "results": rows, "ratios": summary,
              "note": "compare ratios only within one file; the 1-minute load averages show "
                      "how busy the machine was (other processes share the CPUs)"}
    Path(args.out).write_text(json.dumps(result, indent=1, default=float) + "\n")
    return result


if __name__ == "__main__":
    main()

"""What the 3-D slab costs against the plane (docs/model.md §17), at one resolution.

    python -m benchmarks.slab_cost                          # R = 25, 45 layers, whole history
    python -m benchmarks.slab_cost --json benchmarks/slab_cost.json

For the plane and for a slab of ``--layers`` layers (the full thin disk, ±3 scale heights, at
R = 25 by default), on the paper's Galaxy with the fiducial Table-2 tensor and the default
resets: the clock kernel's whole history of one run (``simulate``, t = 0..t_now, one snapshot
at t_now; the wall time includes compilation, a few seconds), and the reference step
(``exact``, a dense program whose cost does not depend on the epoch) per step, the median of
``--repeats`` blocks of ``--block`` steps from t = 0. Each configuration runs in its own
spawned process, one after another, so that its peak RSS (VmHWM) is its own; beside it the
configuration's ``memory_estimate``."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

from .__main__ import isolated
from .worker import machine_info, proc_status_mib


def _galaxy(R: float, layers: int, t_now: int, curve: str | None = None):
    """The paper's Galaxy at ``R``: the box (with ``layers``), or with a rotation ``curve``
    the polar lattice (docs/model.md §19)."""
    import ghz_jax as gj
    from ghz_jax.model import PolarGeometry, RotationCurve

    geometry = gj.Geometry(R, layers=layers) if curve is None else PolarGeometry(R, rotation=RotationCurve(curve))
    return gj.Galaxy(geometry, t_now=t_now)


def history(R: float, layers: int, t_now: int, curve: str | None = None) -> dict:
    """The clock kernel's whole history of one run: wall time (compilation included), V/V0 and
    the census at t_now, the memory estimate and the peak RSS."""
    import ghz_jax as gj
    from ghz_jax.ensemble import memory_estimate

    galaxy, tensor = _galaxy(R, layers, t_now, curve), gj.fiducial()
    spec = gj.RunSpec(runs=1, seed=0, chunk_steps=500, snapshot_epochs=(t_now,))
    t0 = time.perf_counter()
    ens = gj.simulate(galaxy, tensor, gj.Resets(), spec, progress=False)
    wall = time.perf_counter() - t0
    return {"kernel": "clock", "R": R, "layers": layers, "rotation": curve, "V0": galaxy.geometry.V0,
            "t_now": t_now, "wall_s": wall, "ms_per_step": 1e3 * wall / t_now,
            "v_over_v0_now": float(ens.v_over_v0[0, 0, -1]),
            "census_now": ens.census[0, 0, -1].tolist(),
            "memory_estimate_mib": memory_estimate(galaxy, tensor, spec)["total"] / 2**20,
            "peak_rss_mib": proc_status_mib("VmHWM")}


def dense_steps(R: float, layers: int, block: int, repeats: int, curve: str | None = None) -> dict:
    """The reference step's time per step, median of ``repeats`` blocks of ``block`` steps."""
    import jax
    import jax.numpy as jnp

    import ghz_jax as gj
    from ghz_jax.kernels import make_model

    galaxy, tensor = _galaxy(R, layers, 10_000, curve), gj.fiducial()
    model = make_model(galaxy, gj.Resets(), tensor)  # the reference step
    key = jax.random.PRNGKey(0)

    @jax.jit
    def run(state, t0):
        return jax.lax.fori_loop(t0, t0 + block, lambda t, s: model.step_fn(s, t, key, tensor), state)

    state = jax.block_until_ready(run(model.init_fn(key, tensor), jnp.int32(0)))  # compiles
    times = []
    for rep in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(run(state, jnp.int32((rep + 1) * block)))
        times.append(time.perf_counter() - t0)
    return {"kernel": "exact", "R": R, "layers": layers, "rotation": curve, "V0": galaxy.geometry.V0,
            "ms_per_step": 1e3 * statistics.median(times) / block, "blocks_s": times,
            "peak_rss_mib": proc_status_mib("VmHWM")}


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.slab_cost", description=__doc__.splitlines()[0])
    p.add_argument("--R", type=float, default=25.0, help="cells per kpc (default %(default)s)")
    p.add_argument("--layers", type=int, default=45, help="layers of the slab (default %(default)s)")
    p.add_argument("--t-now", type=int, default=10_000, help="steps of the history (default %(default)s)")
    add_timing_args(p, block=10, repeats=5)
    args = p.parse_args(argv)
    if args.layers < 1 or args.repeats < 3 or args.block < 1 or args.t_now < 1:
        p.error("--layers, --block and --t-now must be >= 1, --repeats >= 3")
    return args


def add_timing_args(p: argparse.ArgumentParser, block: int, repeats: int) -> None:
    """``--block``, ``--repeats`` (the exact step's timed blocks) and ``--json``."""
    p.add_argument("--block", type=int, default=block, help="steps per timed block of the exact step")
    p.add_argument("--repeats", type=int, default=repeats, help="timed blocks, median reported (>= 3)")
    p.add_argument("--json", help="write the numbers here")


def main(argv=None) -> dict:
    args = parse_args(argv)
    load_before = os.getloadavg()
    machine = isolated(machine_info)
    rows = []
    for layers in (0, args.layers):
        for fn, extra in ((history, (args.t_now,)), (dense_steps, (args.block, args.repeats))):
            row = isolated(fn, args.R, layers, *extra)
            rows.append(row)
            print(f"{row['kernel']:5s} R={args.R:g} layers={layers:3d}: {row['ms_per_step']:9.2f} ms/step, "
                  f"peak {row['peak_rss_mib']:.0f} MiB", flush=True)
    plane, slab = {r["kernel"]: r for r in rows[:2]}, {r["kernel"]: r for r in rows[2:]}
    ratios = {k: slab[k]["ms_per_step"] / plane[k]["ms_per_step"] for k in plane}
    out = report(args, machine, load_before, rows, slab_over_plane=ratios,
                 cells_ratio=slab["clock"]["V0"] / plane["clock"]["V0"])
    print(f"slab / plane per step: {ratios} (cells x{out['cells_ratio']:.0f})")
    return out


def report(args, machine: dict, load_before, rows: list[dict], **extra) -> dict:
    """The benchmark's record (machine and load, settings, rows, ``extra``), written to
    ``args.json`` when given."""
    out = {"machine": {**machine, "load_before": load_before, "load_after": os.getloadavg()},
           "settings": vars(args), "rows": rows, **extra}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)

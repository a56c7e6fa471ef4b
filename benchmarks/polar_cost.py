"""What the polar lattice of a rotating Galaxy costs against the box (docs/model.md §19).

    python -m benchmarks.polar_cost                       # R = 25 and 100
    python -m benchmarks.polar_cost --json benchmarks/polar_cost.json

At each resolution, on the paper's Galaxy with the fiducial Table-2 tensor and the default
resets: the clock kernel's history of one run (``simulate``, t = 0..t_now, compilation
included) on the Cartesian box, on the polar lattice without rotation and with the flat
220 km/s curve; and the reference step per step (median of ``--repeats`` blocks of ``--block``
steps from t = 0) on the box and on the rotating polar lattice. Each in its own spawned
process, one after another (``benchmarks.slab_cost``'s measurements)."""

from __future__ import annotations

import argparse
import os
import sys

from .__main__ import isolated
from .slab_cost import add_timing_args, dense_steps, history, report
from .worker import machine_info

#: ``(label, rotation curve)``: the box (None), the polar lattice fixed and rotating.
LATTICES = (("box", None), ("polar, no rotation", "none"), ("polar, flat 220 km/s", "flat"))


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.polar_cost", description=__doc__.splitlines()[0])
    p.add_argument("--R", type=float, nargs="+", default=[25.0, 100.0], help="cells per kpc")
    p.add_argument("--t-now", type=int, nargs="+", default=[10_000, 2000],
                   help="steps of the history at each R (default %(default)s)")
    add_timing_args(p, block=5, repeats=3)
    args = p.parse_args(argv)
    if len(args.t_now) != len(args.R) or min(args.t_now) < 1 or args.repeats < 3 or args.block < 1:
        p.error("one --t-now >= 1 per --R, --block >= 1, --repeats >= 3")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    load_before = os.getloadavg()
    machine = isolated(machine_info)
    rows = []
    for R, t_now in zip(args.R, args.t_now):
        for label, curve in LATTICES:
            jobs = [(history, (t_now, curve))]
            if curve != "none":
                jobs.append((dense_steps, (args.block, args.repeats, curve)))
            for fn, extra in jobs:
                row = {**isolated(fn, R, 0, *extra), "lattice": label}
                rows.append(row)
                print(f"{row['kernel']:5s} R={R:g} {label:22s}: {row['ms_per_step']:9.2f} ms/step, "
                      f"V0 = {row['V0']}, peak {row['peak_rss_mib']:.0f} MiB", flush=True)
    return report(args, machine, load_before, rows)


if __name__ == "__main__":
    sys.exit(0 if main() else 1)

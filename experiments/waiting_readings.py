#!/usr/bin/env python
"""The paper's claims under each waiting-time reading of τ ± δτ (docs/model.md §2a).

For each reading (``memoryless``, ``uniform``, ``gamma``) this runs the main stage of
``experiments/reproduce_paper.py`` (the fiducial Table 2 tensor, snapshots over the last 2 Gyr)
with ``tensor.waiting`` set, at the resolution and run count given, and evaluates every claim
of the reproduction table. ``--stages main,sweep,sensitivity`` also runs, under each reading,
the colonization-timescale sweep (the alt-τ rows and the τ_col at which every run spans) and the
P_230 sensitivity run (row 7, paired with the sweep's fiducial point). It writes one table,
claim × reading, with our value and the verdict of each (the verdict rules of
experiments/REPRODUCTION.md), to ``OUT/readings_table.md`` and, with ``--update-md``, into
experiments/REPRODUCTION.md between its readings markers.

Each reading's files go to ``OUT/<reading>/``: ``main.h5``, ``sweep*.h5`` (several files are
batches of one sweep, merged), ``sensitivity.h5``, ``numbers.json``. A stage whose file exists
is not rerun, and a reading whose ``numbers.json`` already holds every stage asked for is not
analysed again (``--rerun`` forces both); each stage checkpoints to ``OUT/<reading>/checkpoints``
after every chunk, so an interrupted call resumes where it stopped::

    python experiments/waiting_readings.py --out results/waiting_R100 --set run.runs=4 \\
        --stages main,sweep,sensitivity --update-md experiments/REPRODUCTION.md

The table is made from a store of numbers, one JSON file per reading (``--store``, by default
the committed ``experiments/readings/<reading>.json``): the numbers of each call are joined
into it (:func:`reproduce_paper.merge_numbers`: a stage replaces the stored one, sweep points
are joined by τ_col), so the readings can be run stage by stage and batch by batch, in separate
sessions, without keeping the results files. ``--add READING=NUMBERS.json`` joins the numbers
of a ``reproduce_paper.py`` call (e.g. one sweep batch, analysed without a main ensemble);
``--stages ''`` runs nothing and only remakes the table from the store::

    python experiments/waiting_readings.py --stages '' --add gamma=results/g30/numbers.json \\
        --update-md experiments/REPRODUCTION.md

``--atlas READING=FILE.nc`` (repeatable) adds the joint search over (τ_col, τ_310): for each
reading's Fermi atlas (``ghz-jax atlas ... --set tensor.waiting=READING``), the points of the
grid where each claim the atlas measures holds, and where they hold together.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:  # run from a checkout without installing the package
    sys.path.insert(0, str(ROOT))

import reproduce_paper as rp  # noqa: E402

from ghz_jax.model import WAITING_MODES  # noqa: E402


def _markers(name: str) -> tuple[str, str]:
    """The markers of a generated block of a markdown file."""
    return f"<!-- BEGIN {name}", f"<!-- END {name} -->"


BEGIN, END = _markers("READINGS TABLE")
#: The claim rows of the reproduction table that the readings are compared on (its ids).
CLAIMS = ("1", "2a", "2b", "3-lsq", "3-mle", "3-mle_s1", "3-trend", "4", "5a", "5b", "5c-default",
          "6a", "6b", "7", "5c+6a")
#: The claims a Fermi atlas point is judged on (:func:`_atlas_claims`), in table order.
ATLAS_CLAIMS = ("2a", "3", "5c", "6a", "6b")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--readings", default=",".join(WAITING_MODES),
                   help="comma-separated readings (default: %(default)s)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="a configuration override of every run, e.g. grid.cells_per_kpc=25")
    p.add_argument("--stages", default="main",
                   help="stages of experiments/reproduce_paper.py run under each reading, from "
                   f"{','.join(rp.STAGES)} (default: %(default)s)")
    p.add_argument("--sweep-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="an override of the sweep only, e.g. 'sweep.tau=[2e7, 3e7, 5e7, 1.1e8]'")
    p.add_argument("--out", default=str(ROOT / "results" / "waiting_readings"), metavar="DIR")
    p.add_argument("--rerun", action="store_true", help="rerun readings whose numbers exist")
    p.add_argument("--store", default=str(HERE / "readings"), metavar="DIR",
                   help="the numbers of each reading, joined over calls (<reading>.json; "
                   "default: %(default)s)")
    p.add_argument("--add", action="append", default=[], metavar="READING=NUMBERS.json",
                   help="join these numbers of reproduce_paper.py into the reading's store (repeatable)")
    p.add_argument("--update-md", metavar="PATH", help="splice the table into this markdown file")
    p.add_argument("--atlas", action="append", default=[], metavar="READING=FILE.nc",
                   help="a reading's Fermi atlas for the joint search (repeatable)")
    p.add_argument("--joint-only", action="store_true",
                   help="only the joint search of the --atlas files (no runs), written to "
                   "OUT/joint_search.md and, with --update-md, into the block 'JOINT SEARCH'")
    p.add_argument("--figure", metavar="PATH.png", help="with --atlas: draw the joint search's maps here")
    p.add_argument("--block", metavar="NAME",
                   help="with --update-md: the markers '<!-- BEGIN NAME' ... '<!-- END NAME -->' "
                   "to write between (default: 'READINGS TABLE'; 'JOINT SEARCH' with --joint-only)")
    return p


def _atlas_claims(ds) -> dict:
    """The claims an atlas point is judged on (docs/model.md §8; the reproduction table's
    rules): name -> (claim, whether it holds, a bool array over the grid of run means)."""
    import numpy as np

    t = ds["t"].values
    t_now = int(t[-1])
    v = ds["v_curve"].values  # (τ_col, τ_310, t) run-mean V/V0
    significant = np.where((v >= 1e-3).any(-1), t[np.argmax(v >= 1e-3, axis=-1)], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = v[..., -1] / v[..., t_now - 2000]
    return {
        "2a": ("TCs significant (V/V0 ≥ 0.1 %) at t = 7000 ± 1000", np.abs(significant - 7000) <= 1000),
        "5c": ("a spanning cluster in every run at t_now", ds["p_spanning"].values >= 1.0),
        "6a": ("V/V0 ≪ 1 (≤ 0.2) at t_now", ds["v_now_mean"].values <= 0.2),
        "6b": ("V/V0 rises slowly: ratio to 2 Gyr earlier in (1, 2]", (ratio > 1) & (ratio <= 2)),
        "3": ("α (MLE, S ≥ 1, run mean) within 0.25 of 1.72",
              np.abs(ds["alpha_mean"].values - 1.72) <= 0.25),
    }


def joint_search(atlases: dict[str, str]) -> str:
    """The markdown table of the joint search: per reading, the grid points where each claim
    holds and where all hold together (docs/model.md §8)."""
    import numpy as np
    import xarray as xr

    lines = ["| reading | grid | " + " | ".join(ATLAS_CLAIMS) + " | all together |",
             "|---|---|---|---|---|---|---|---|"]
    notes, legend = [], []
    for reading, path in atlases.items():
        ds = xr.open_dataset(path, engine="h5netcdf")
        claims = _atlas_claims(ds)
        legend = legend or [f"- {k}: {v[0]}" for k, v in claims.items()]
        shape = ds["v_now_mean"].shape
        axes = [ds["log10_" + d].values for d in ds["v_now_mean"].dims]
        R = json.loads(ds.attrs["config_json"])["grid"]["cells_per_kpc"]
        grid = f"{shape[0]} × {shape[1]} points, R = {R:g}, {int(ds.attrs['runs'])} runs"
        held = np.stack([claims[k][1] for k in ATLAS_CLAIMS])
        cells = [f"{int(h.sum())}" for h in held]
        together = held.all(0)
        most = held.sum(0).max()
        lines.append(f"| {reading} | {grid} | " + " | ".join(cells) + f" | {int(together.sum())} |")
        names = ATLAS_CLAIMS
        never = [f"{a} & {b}" for x, a in enumerate(names) for y, b in enumerate(names)
                 if x < y and not (held[x] & held[y]).any()]
        span = held[2]
        if span.any():
            v, a = ds["v_now_mean"].values[span], ds["alpha_mean"].values[span]
            notes.append(f"- `{reading}`: where every run spans (5c, {int(span.sum())} points), V/V0 "
                         f"at t_now is {v.min():.3g}–{v.max():.3g} and α (MLE, S ≥ 1) "
                         f"{np.nanmin(a):.3g}–{np.nanmax(a):.3g}.")
        notes.append(f"- `{reading}`: pairs of claims that hold at no grid point together: "
                     + (", ".join(never) if never else "none") + ".")
        groups: dict[str, list[str]] = {}  # the tied points, by the set of claims they meet
        for ix in np.argwhere(held.sum(0) == most):
            met = " & ".join(k for j, k in enumerate(names) if held[j][tuple(ix)])
            groups.setdefault(met, []).append(
                "(" + ", ".join(f"{a[i]:.2f}" for a, i in zip(axes, ix)) + f"; V/V0 "
                f"{ds['v_now_mean'].values[tuple(ix)]:.2g})")
        notes.append(f"- `{reading}`: most claims ({int(most)} of 5) at, as (log10 "
                     f"{', log10 '.join(ds['v_now_mean'].dims)} / yr; V/V0 at t_now): " + "; ".join(
                         f"{met} at {len(pts)} point(s) {', '.join(pts)}" for met, pts in groups.items()) + ".")
    return "\n".join(["Grid points where each claim holds:", "", *lines, "", *notes, "",
                       "Claims:", *legend])


def joint_figure(atlases: dict[str, str], path: Path) -> Path:
    """The joint search as maps, one panel per reading: at each grid point the number of the
    five atlas claims that hold (colour) and which (label)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import xarray as xr

    names = ATLAS_CLAIMS
    fig, axes = plt.subplots(1, len(atlases), figsize=(4.6 * len(atlases), 4.4), squeeze=False,
                             constrained_layout=True)
    for ax, (reading, file) in zip(axes[0], atlases.items()):
        ds = xr.open_dataset(file, engine="h5netcdf")
        claims = _atlas_claims(ds)
        held = np.stack([claims[k][1] for k in names])
        dims = ds["v_now_mean"].dims
        x, y = (ds["log10_" + d].values for d in dims)
        im = ax.pcolormesh(x, y, held.sum(0).T, cmap="viridis", vmin=0, vmax=5, shading="nearest")
        for i, xi in enumerate(x):
            for j, yj in enumerate(y):
                met = [k for n, k in enumerate(names) if held[n, i, j]]
                ax.text(xi, yj, "\n".join(met) or "–", ha="center", va="center", fontsize=6,
                        color="white" if held[:, i, j].sum() < 3 else "black")
        R = json.loads(ds.attrs["config_json"])["grid"]["cells_per_kpc"]
        ax.set(title=f"{reading}: R = {R:g}, {int(ds.attrs['runs'])} runs per point",
               xlabel=f"log10 {dims[0]} / yr", ylabel=f"log10 {dims[1]} / yr")
    fig.colorbar(im, ax=axes[0].tolist(), label="claims that hold (of 2a, 3, 5c, 6a, 6b)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def _stage_files(out: Path, stages: set[str]) -> dict[str, list[Path]]:
    """The results files already in ``out`` of each stage asked for (sweep batches: ``sweep*.h5``)."""
    found = {"main": [out / "main.h5"], "sweep": sorted(out.glob("sweep*.h5")),
             "sensitivity": [out / "sensitivity.h5"]}
    return {s: [f for f in found[s] if f.exists()] for s in stages}


def run_reading(reading: str, args, out: Path) -> dict:
    """The reproduction numbers of one reading (:func:`run_variant` with ``tensor.waiting``)."""
    return run_variant(reading, [f"tensor.waiting={reading}"], args, out)


def run_variant(name: str, overrides: list[str], args, out: Path) -> dict:
    """The reproduction numbers of one variant of the configuration (``overrides`` after
    ``args.set``): the stages missing from ``out`` are run, then every stage asked for is
    analysed (or the numbers read back from ``out/numbers.json``)."""
    stages = {s.strip() for s in args.stages.split(",") if s.strip()}
    numbers = out / "numbers.json"
    files = {} if args.rerun else _stage_files(out, stages)
    if numbers.exists() and not args.rerun and all(files.values()):
        held = json.loads(numbers.read_text())
        if all(held.get(s) for s in stages):
            rp.log(f"{name}: reusing {numbers}")
            return held
    argv = ["--out", str(out), "--numbers", str(numbers), "--figures-dir", "", "--no-progress",
            "--stages", ",".join(sorted(stages)), "--checkpoint-dir", str(out / "checkpoints")]
    flags = {"main": "--results", "sweep": "--sweep-results", "sensitivity": "--sensitivity-results"}
    argv += [x for stage, paths in files.items() for p in paths for x in (flags[stage], str(p))]
    argv += [x for s in [*args.set, *overrides] for x in ("--set", s)]
    argv += [x for s in args.sweep_set for x in ("--sweep-set", s)]
    t0 = time.perf_counter()
    status = rp.main(argv)
    if status != 0:
        raise SystemExit(f"{name}: reproduce_paper.py exited with {status}")
    rp.log(f"{name}: done in {time.perf_counter() - t0:.0f} s")
    return json.loads(numbers.read_text())


def stored_numbers(store: Path, reading: str) -> dict | None:
    """The stored numbers of ``reading`` (``store/<reading>.json``), or None."""
    path = store / f"{reading}.json"
    return json.loads(path.read_text()) if path.exists() else None


def store_numbers(store: Path, reading: str, fresh: dict) -> None:
    """Join ``fresh`` into the stored numbers of ``reading`` (:func:`reproduce_paper.merge_numbers`),
    written atomically."""
    path = store / f"{reading}.json"
    rp.write_numbers(path, rp.merge_numbers(stored_numbers(store, reading), fresh),
                     f"the stored numbers of {reading}")
    rp.log(f"{reading}: joined into {path}")


def _cell(row: dict | None) -> str:
    if row is None:  # the stage behind the row was not run under this reading
        return "not run"
    return f"{row['ours']} — **{row['verdict']}**"


def readings_table(results: dict[str, dict], script: str = "experiments/waiting_readings.py") -> str:
    """The markdown table claim × reading (or variant), with the settings and wall time of
    each; ``script`` is named in its first line."""
    readings = list(results)
    rows = {r: {row["id"]: row for row in (nb or {}).get("table_rows", [])} for r, nb in results.items()}
    ids = [i for i in CLAIMS if any(i in r for r in rows.values())]
    ids += sorted({i for r in rows.values() for i in r if i.startswith("alt-τ")},
                  key=lambda i: float(re.sub(r"[^0-9.]", "", i)))
    lines = ["| # | claim | paper | " + " | ".join(readings) + " |",
             "|---|---|---|" + "---|" * len(readings)]
    for i in ids:
        ref = next(rows[r][i] for r in readings if i in rows[r])
        claim = ref["claim"].replace("|", "/")
        cells = [_cell(rows[r].get(i)).replace("|", "/") for r in readings]
        lines.append(f"| {i} | {claim} | {ref['paper']} | " + " | ".join(cells) + " |")
    settings = [f"- `{r}`: " + (rp.settings_line(nb).strip("_").split(". † =")[0] + "." if nb
                                else "nothing run") for r, nb in results.items()]
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return "\n".join([f"_Generated {stamp} by {script}._", "", *settings, "",
                      *lines])


def splice(path: Path, table: str, begin: str = BEGIN, end_mark: str = END,
           script: str = "experiments/waiting_readings.py") -> None:
    """Replace the text between the markers ``begin`` … ``end_mark`` of ``path`` (appended if
    absent)."""
    text = path.read_text()
    block = f"{begin} ({script}) -->\n{table}\n{end_mark}"
    if begin in text:
        start, end = text.index(begin), text.index(end_mark) + len(end_mark)
        text = text[:start] + block + text[end:]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(text)


def parse_names(text: str, allowed, flag: str) -> list[str]:
    """The comma-separated names of ``text``; exits naming ``flag`` on one not in ``allowed``."""
    names = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in names if v not in allowed]
    if bad:
        raise SystemExit(f"{flag}: unknown {bad}; allowed {', '.join(allowed)}")
    return names


def main(argv: list[str] | None = None) -> int:
    """Run (or reuse) every reading, then write the table; returns the exit status."""
    args = _parser().parse_args(argv)
    readings = parse_names(args.readings, WAITING_MODES, "--readings")
    out = Path(args.out)
    atlases = dict(item.split("=", 1) for item in args.atlas)
    if args.joint_only:
        if not args.atlas:
            raise SystemExit("--joint-only needs at least one --atlas READING=FILE.nc")
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        table = f"_Generated {stamp} by experiments/waiting_readings.py --joint-only._\n\n" + \
            joint_search(atlases)
        out.mkdir(parents=True, exist_ok=True)
        (out / "joint_search.md").write_text(table + "\n")
        if args.figure:
            joint_figure(atlases, Path(args.figure))
        if args.update_md:
            splice(Path(args.update_md), table, *_markers(args.block or "JOINT SEARCH"))
        print(table)
        return 0
    store = Path(args.store)
    for item in args.add:
        reading, _, path = item.partition("=")
        parse_names(reading, WAITING_MODES, "--add")
        store_numbers(store, reading, json.loads(Path(path).read_text()))
    if args.stages.strip():
        for r in readings:
            store_numbers(store, r, run_reading(r, args, out / r))
    results = {r: stored_numbers(store, r) for r in readings}
    table = readings_table(results)
    out.mkdir(parents=True, exist_ok=True)
    if atlases:
        table += "\n\n" + joint_search(atlases)
    (out / "readings_table.md").write_text(table + "\n")
    rp.log(f"wrote {out / 'readings_table.md'}")
    if args.update_md:
        splice(Path(args.update_md), table, *_markers(args.block or "READINGS TABLE"))
        rp.log(f"updated the readings table in {args.update_md}")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())

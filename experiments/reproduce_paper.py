#!/usr/bin/env python
"""Reproduce Vukotić & Ćirković (2012): figures 3–11 and the claims of docs/model.md §8.

Three stages, each saved with :func:`ghz_jax.io.save_results` so the figures and the numbers can
be redone from the files (``--results``, ``--sweep-results``, ``--sensitivity-results``):

(a) ``main``: the paper's ensemble, one tensor point (the fiducial Table 2 timescales), with
    snapshots over the last 2 Gyr: figures 3–10;
(b) ``sweep``: the colonization timescale τ(P_134) = τ(P_234) over several values, one batch of
    tensor points in one ``simulate`` call: figure 11 and the spanning-vs-τ rows;
(c) ``sensitivity``: P_230 × 10^0.5 (its τ divided by √10), paired with the sweep's fiducial
    point (same resolution, runs and seeds) or with a fiducial point run beside it.

Then it writes every figure (PNG + PDF, full size, into ``--out``), small PNGs for the
repository (``--figures-dir``), the machine-readable numbers (``--numbers``) and the markdown
rows of the reproduction table (printed, written to ``OUT/reproduction_table.md`` and, with
``--update-md``, spliced into experiments/REPRODUCTION.md between its markers).

The paper's full run (R = 100 cells/kpc, 10 runs; hours on a 2-core CPU)::

    python experiments/reproduce_paper.py --out results/reproduce_paper_full \\
        --checkpoint-dir results/reproduce_paper_full/checkpoints --update-md experiments/REPRODUCTION.md

A reduced run (the committed figures and numbers: see experiments/REPRODUCTION.md for the exact
commands, which ran the stages as separate processes and the sweep in two batches)::

    python experiments/reproduce_paper.py --out results/reproduce_paper \\
        --main-set grid.cells_per_kpc=50 --main-set run.runs=4 \\
        --sweep-set grid.cells_per_kpc=25 --sweep-set run.runs=3 \\
        --update-md experiments/REPRODUCTION.md

Redo only the figures and numbers from saved files::

    python experiments/reproduce_paper.py --out results/reproduce_paper \\
        --results results/reproduce_paper/main.h5 \\
        --sweep-results results/reproduce_paper/sweep.h5 \\
        --sensitivity-results results/reproduce_paper/sensitivity.h5
"""

from __future__ import annotations

import argparse
import copy
import datetime
import json
import math
import shlex
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:  # run from a checkout without installing the package
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from ghz_jax import analysis as gan  # noqa: E402
from ghz_jax import io as gio  # noqa: E402
from ghz_jax.analysis import PAPER  # noqa: E402
from ghz_jax.ensemble import write_atomically  # noqa: E402
from ghz_jax.model import Geometry  # noqa: E402

DEFAULT_TOML = HERE / "reproduce_paper.toml"
DEFAULT_OUT = ROOT / "results" / "reproduce_paper"
DEFAULT_FIGDIR = HERE / "figures"
DEFAULT_NUMBERS = HERE / "reproduction_numbers.json"
STAGES = ("main", "sweep", "sensitivity")
FULL_RUN_COMMAND = (
    "python experiments/reproduce_paper.py --out results/reproduce_paper_full "
    "--checkpoint-dir results/reproduce_paper_full/checkpoints --update-md experiments/REPRODUCTION.md"
)


def log(msg: str) -> None:
    """Print a time-stamped progress line."""
    stamp = datetime.datetime.now().strftime("%H:%M:%S")
    print(f"[reproduce_paper {stamp}] {msg}", flush=True)


# ----------------------------------------------------------------------------- configuration
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="reproduce_paper.py",
        description="Reproduce the figures 3-11 and the claims of Vukotic & Cirkovic (2012).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Then it writes", 1)[0].split("\n\n", 1)[1],
    )
    p.add_argument("--config", default=str(DEFAULT_TOML), metavar="FILE.toml",
                   help="experiment configuration (default: %(default)s)")
    p.add_argument("--preset", choices=list(gio.PRESETS),
                   help="base ghz_jax preset of every stage (default: the TOML's, 'paper')")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="ghz_jax override for every stage (repeatable)")
    p.add_argument("--main-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override for the main ensemble only")
    p.add_argument("--sweep-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override for the colonization sweep only")
    p.add_argument("--sens-set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override for the P_230 sensitivity run only")
    p.add_argument("--results", metavar="PATH", help="reuse this main results file (skip stage a)")
    p.add_argument("--sweep-results", metavar="PATH", action="append", default=[],
                   help="reuse this sweep results file (skip b); repeatable: batches of one sweep "
                   "(same settings, other tau) are merged")
    p.add_argument("--sensitivity-results", metavar="PATH",
                   help="reuse this sensitivity results file (skip c)")
    p.add_argument("--stages", default=",".join(STAGES),
                   help="stages to simulate when no results file is given (default: %(default)s)")
    p.add_argument("--no-analysis", action="store_true",
                   help="only simulate and save (no figures, numbers or table)")
    p.add_argument("--out", default=str(DEFAULT_OUT), metavar="DIR",
                   help="results files, full-size figures (PNG+PDF) and the table (default: %(default)s)")
    p.add_argument("--figures-dir", default=str(DEFAULT_FIGDIR), metavar="DIR",
                   help="small PNGs for the repository; '' = none (default: %(default)s)")
    p.add_argument("--numbers", default=str(DEFAULT_NUMBERS), metavar="PATH",
                   help="machine-readable numbers (JSON); '' = none (default: %(default)s)")
    p.add_argument("--dpi", type=int, default=150, help="resolution of the full-size PNGs (default: %(default)s)")
    p.add_argument("--update-md", metavar="PATH",
                   help="splice the table rows into this markdown file between its markers")
    p.add_argument("--checkpoint-dir", metavar="DIR",
                   help="save each stage's state there after every chunk (<stage>.ckpt.h5); rerun "
                   "the same command to resume an interrupted stage")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def experiment_config(path: str | Path) -> dict:
    """The experiment TOML with its defaults filled in."""
    exp = gio.load_toml(path) if path else {}
    out = {
        "preset": exp.get("preset", "paper"),
        "main": {"config": exp.get("main", {}).get("config", {})},
        "sweep": {"config": exp.get("sweep", {}).get("config", {})},
        "sensitivity": {
            "config": exp.get("sensitivity", {}).get("config", {}),
            "p230_divisor": float(exp.get("sensitivity", {}).get("p230_divisor", 10 ** PAPER["p230_raise_dex"])),
            "follow_sweep": bool(exp.get("sensitivity", {}).get("follow_sweep", True)),
        },
        # connectivity None: the model's Moore neighbourhood (8, or 26 on a slab, docs/model.md §17).
        "analysis": {"epoch": PAPER["epoch"], "connectivity": None, "large_mass": 100, "n_boot": 200,
                     **exp.get("analysis", {})},
    }
    return out


def stage_configs(exp: dict, args) -> dict[str, dict]:
    """The layered (unresolved) ghz_jax configuration of each stage."""
    preset = args.preset or exp["preset"]
    base = gio.preset_config(preset)

    def layered(stage: str, own: list[str]) -> dict:
        cfg = gio.merge(base, exp[stage]["config"])
        return gio.apply_overrides(cfg, [*args.set, *own])

    main = layered("main", args.main_set)
    sweep = layered("sweep", args.sweep_set)
    sens = exp["sensitivity"]
    if sens["follow_sweep"]:
        # The sweep's configuration less its sweep ([sensitivity.config] is not used), then
        # the stage's own overrides.
        scfg = copy.deepcopy(sweep)
        scfg.pop("sweep", None)
        scfg = gio.apply_overrides(scfg, args.sens_set)
    else:
        scfg = layered("sensitivity", args.sens_set)
    for cfg in (main, sweep, scfg):
        cfg.setdefault("output", {})
        if args.no_progress:
            cfg["output"]["progress"] = False
    return {"main": main, "sweep": sweep, "sensitivity": scfg}


def sensitivity_plan(sens_cfg: dict, sweep_resolved, divisor: float):
    """The sensitivity configuration to run, and whether the sweep holds its fiducial baseline.

    When the sweep holds the paired baseline only the raised-P_230 point is run; else the run is
    a 2-point batch, P_230 = [τ, τ/divisor].

    Args:
        sens_cfg: the stage's layered (unresolved) configuration.
        sweep_resolved: the resolved sweep configuration (:func:`ghz_jax.io.resolve`), or None.
        divisor: what P_230's τ is divided by (its δτ is kept).

    Returns:
        ``(config, baseline_in_sweep)``.
    """
    filled = gio.resolve(sens_cfg).config  # every key, Table 2 in the configured unit
    tau, dtau = filled["tensor"]["timescales"]["P_230"]
    raised = float(f"{tau / divisor:.12g}")
    baseline = sweep_resolved is not None and _sweep_holds_baseline(filled, sweep_resolved.config)
    cfg = copy.deepcopy(sens_cfg)
    if baseline:
        cfg.setdefault("tensor", {}).setdefault("timescales", {})["P_230"] = [raised, dtau]
        cfg.pop("sweep", None)
    else:
        cfg["sweep"] = {"elements": ["P_230"], "tau": [tau, raised]}
    return cfg, baseline


# What must agree between the sensitivity run and the sweep for the sweep's fiducial point to be
# its paired baseline: everything that determines a history, P_230 aside.
def _sweep_holds_baseline(sens: dict, sweep: dict) -> bool:
    same = all(sens[s] == sweep[s] for s in ("grid", "time", "habitability", "resets"))
    keys = ("runs", "seed", "first_run", "kernel", "snapshot_epochs")
    same &= all(sens["run"][k] == sweep["run"][k] for k in keys)
    ts, tw = sens["tensor"], sweep["tensor"]
    same &= all(ts[k] == tw[k] for k in ("unit", "spread", "conversion", "resets"))
    elements = sweep["sweep"]["elements"]
    others = {k: v for k, v in tw["timescales"].items() if k not in elements}
    same &= others == {k: v for k, v in ts["timescales"].items() if k not in elements}
    fid = [ts["timescales"][e][0] for e in elements]
    same &= len(set(fid)) == 1 and any(math.isclose(t, fid[0]) for t in sweep["sweep"]["tau"])
    return bool(same)


def run_stage(name: str, cfg: dict, path: Path, checkpoint: Path | None = None):
    """Simulate one stage and save it.

    Args:
        name: the stage, for the log and the results' metadata.
        cfg: its layered configuration.
        path: the results file written.
        checkpoint: a checkpoint file to save to after every chunk and resume from, or None.

    Returns:
        The :class:`~ghz_jax.ensemble.Ensemble`, its wall time (s) in ``metadata["stage_wall_s"]``.
    """
    from ghz_jax.ensemble import n_points, simulate

    resolved = gio.resolve(cfg)
    geo, spec = resolved.galaxy.geometry, resolved.spec
    points = n_points(resolved.tensor) or 1
    log(f"stage {name}: {points} tensor point(s) x {spec.runs} runs x {resolved.galaxy.t_now} steps "
        f"at {geo.cells_per_kpc:g} cells/kpc ({' x '.join(map(str, geo.shape))} lattice, V0 = {geo.V0}), "
        f"{len(spec.snapshot_epochs)} snapshot epochs -> {path}")
    t0 = time.perf_counter()
    if checkpoint is not None and checkpoint.exists():
        log(f"stage {name}: resuming from the checkpoint {checkpoint}")
    # The checkpoint outlives the run until the results are saved: a failed save loses nothing.
    ens = simulate(resolved.galaxy, resolved.tensor, resolved.resets, spec,
                   checkpoint=checkpoint, keep_checkpoint=checkpoint is not None,
                   progress=resolved.output["progress"],
                   memory_limit_bytes=resolved.memory_limit_bytes, config=resolved.result_config)
    wall = time.perf_counter() - t0
    ens.config = resolved.config
    ens.metadata["stage"] = name
    ens.metadata["stage_wall_s"] = wall
    gio.save_results(ens, path, gio.to_toml(resolved.config, header=f"reproduce_paper.py stage {name}"))
    if checkpoint is not None:
        checkpoint.unlink(missing_ok=True)
    v = ens.v_over_v0[:, :, -1]
    log(f"stage {name}: done in {wall:.0f} s ({wall / 60:.1f} min); final V/V0 per point "
        + ", ".join(f"{m:.4g}" for m in v.mean(1)) + f"; saved {path}")
    return ens


# ----------------------------------------------------------------------------- numbers
def _ms(x) -> dict:
    """Mean, standard deviation over runs (ddof 1) and the values, of a per-run quantity."""
    x = np.asarray(x, float)
    ok = x[np.isfinite(x)]
    return {
        "mean": float(ok.mean()) if ok.size else None,
        "sd": float(ok.std(ddof=1)) if ok.size > 1 else None,
        "per_run": [None if not np.isfinite(v) else float(v) for v in x],
    }


def _fit(f) -> dict | None:
    if f is None:
        return None
    return {"alpha": f.alpha, "alpha_err": f.alpha_err, "s_min": f.s_min, "s_max": f.s_max,
            "n_used": f.n_used, "method": f.method}


def _first_time(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def _setting(ens) -> dict:
    geo = gan.geometry_of(ens)
    return {
        "cells_per_kpc": geo.cells_per_kpc, "cell_pc": 1000.0 / geo.cells_per_kpc,
        "runs": int(ens.census.shape[1]), "points": int(ens.census.shape[0]),
        "t_now": int(ens.census.shape[2] - 1), "V0": int(ens.V0),
        "seed": ens.config.get("run", {}).get("seed"),
        "snapshot_epochs": sorted(int(e) for e in ens.snapshots),
        "wall_s": ens.metadata.get("stage_wall_s", ens.metadata.get("wall_s")),
    }


def census_numbers(ens, point: int = 0, epoch: int = PAPER["epoch"]) -> dict:
    """Claims 1, 2 (census) and 6 (V/V0) of docs/model.md §8 for one tensor point.

    Args:
        ens: the ensemble.
        point: the tensor point.
        epoch: the step (Myr) at which V/V0 is reported besides t_now, when in the history.

    Returns:
        The numbers: shares of each state, onset times (steps), V/V0 now and 2 Gyr ago, its slope
        per Gyr; per-run quantities as ``{"mean", "sd", "per_run"}``.
    """
    c = ens.census[point].astype(float)  # (runs, t, 4)
    V0, T = ens.V0, c.shape[1] - 1
    runs = c.shape[0]
    living = c[:, -1, 1:].sum(-1)
    out = {
        "share_now": {f"sigma{s}": _ms(c[:, -1, s] / V0) for s in range(4)},
        "sigma1_share_of_living_now": _ms(c[:, -1, 1] / np.maximum(living, 1)),
        "dominant_state_now": [int(np.argmax(c[r, -1])) for r in range(runs)],
    }
    out["sigma1_dominant_all_runs"] = all(d == 1 for d in out["dominant_state_now"])
    m1 = c[..., 1].mean(0)
    out["sigma1_t_at_10_50_90pct_of_final"] = [_first_time(m1 >= q * m1[-1]) for q in (0.1, 0.5, 0.9)]
    m3 = c[..., 3]
    mean3 = m3.mean(0)
    out["tc_onset_t_0p1pct"] = _first_time(mean3 >= 1e-3 * V0)
    out["tc_onset_t_10pct_of_max"] = _first_time(mean3 >= 0.1 * mean3.max()) if mean3.max() > 0 else None
    out["tc_onset_t_0p1pct_per_run"] = _ms([_first_time(m3[r] >= 1e-3 * V0) or np.nan for r in range(runs)])
    # Non-monotonic rise: 100-Myr samples of each run's M_3 after the onset.
    onset = out["tc_onset_t_0p1pct"]
    if onset is not None and T - onset >= 300:
        samples = m3[:, onset::100]
        d = np.diff(samples, axis=1)
        out["tc_fraction_of_100myr_steps_decreasing"] = _ms((d < 0).mean(1))
        peak_so_far = np.maximum.accumulate(samples, axis=1)
        out["tc_max_drawdown_after_onset"] = _ms((1 - samples / np.maximum(peak_so_far, 1)).max(1))
        out["tc_rose_overall"] = bool(np.all(samples[:, -1] > samples[:, 0]))
    v = ens.v_over_v0[point]
    out["v_over_v0_now"] = _ms(v[:, -1])
    back = max(T - 2000, 0)
    out["v_over_v0_2gyr_ago"] = _ms(v[:, back])
    out["v_over_v0_ratio_now_over_2gyr_ago"] = _ms(v[:, -1] / np.where(v[:, back] > 0, v[:, back], np.nan))
    t = np.arange(back, T + 1) / 1000.0
    out["v_over_v0_slope_last_2gyr_per_gyr"] = _ms([np.polyfit(t, v[r, back:], 1)[0] for r in range(runs)])
    if 0 <= epoch <= T:
        out["v_over_v0_at_epoch"] = _ms(v[:, epoch])
    return out


def cluster_numbers(an) -> dict:
    """Claims 3, 4 and 5 of docs/model.md §8 from an analysis (one tensor point)."""
    out = {"epoch": an.epoch, "connectivity": an.connectivity, "large_mass_cells": an.large_mass}
    if an.epoch is None:
        return out
    for part in (_mass_numbers, _filling_numbers, _lengthscale_numbers, _spanning_numbers, _alpha_trends):
        out.update(part(an))
    return out


def _mass_numbers(an) -> dict:
    """Cluster counts, masses and the mass-function fits at the analysis epoch (claim 3)."""
    runs = range(an.runs)
    return {
        "clusters_per_run": _ms([len(an.clusters[r]) for r in runs]),
        "tc_cells_per_run": _ms([an.column("mass", r).sum() for r in runs]),
        "largest_mass_per_run": _ms([an.column("mass", r).max(initial=0) for r in runs]),
        "s_min_ks": an.s_min,
        "alpha_pooled": {k: _fit(f) for k, f in an.fits.items()},
        "alpha_per_run": {k: _ms([np.nan if f is None else f.alpha for f in fs]) for k, fs in an.run_fits.items()},
    }


def _filling_numbers(an) -> dict:
    """Filling factors of the large clusters, of the 10 largest of each run (the fallback when few
    clusters reach large_mass) and of the largest of each run (claim 4)."""
    mass, fill = an.column("mass"), an.column("filling")
    large = mass >= an.large_mass
    top = [c.filling for c in an.largest_per_run(10)]
    top_mass = [c.mass for c in an.largest_per_run(10)]
    return {
        "filling_large": {
            "n": int(large.sum()),
            "median": float(np.median(fill[large])) if large.any() else None,
            "q25_q75": [float(q) for q in np.quantile(fill[large], [0.25, 0.75])] if large.any() else None,
            "mass_weighted_mean": float(np.average(fill[large], weights=mass[large])) if large.any() else None,
        },
        "filling_top10_per_run": {
            "n": len(top), "median": float(np.median(top)) if top else None,
            "q25_q75": [float(q) for q in np.quantile(top, [0.25, 0.75])] if top else None,
            "mass_range": [int(min(top_mass)), int(max(top_mass))] if top_mass else None,
        },
        "filling_largest_per_run": _ms([
            max(cl, key=lambda c: c.mass).filling if cl else np.nan for cl in an.clusters]),
    }


def _lengthscale_numbers(an) -> dict:
    """The lengthscale mode (0.1-dex bins, clusters of ≥ 2 cells) and its reading in linear
    0.1-kpc bins, and the clusters as long as the GHZ is wide (claim 5)."""
    geo = an.geometry
    width = geo.r_outer_kpc - geo.r_inner_kpc
    L, mass = an.column("lengthscale_kpc"), an.column("mass")
    multi = mass >= 2
    out = {}
    if multi.any():
        mode = gan.lengthscale_mode_kpc(L[multi], geo)
        out["lengthscale_mode_kpc"] = mode
        out["lengthscale_mode_cells"] = mode / geo.cell_kpc
        out["lengthscale_mode_kpc_at_R100_same_cells"] = mode / geo.cell_kpc / PAPER["cells_per_kpc"]
        out["lengthscale_median_kpc_S_ge_2"] = float(np.median(L[multi]))
    if L.size:  # the other reading of "peak near 0.1 kpc": linear bins of 0.1 kpc
        lin_edges = np.arange(0.0, L.max() + 0.1 + 1e-12, 0.1)
        lin_counts, _ = np.histogram(L, lin_edges)
        peak = int(np.argmax(lin_counts))
        out["lengthscale_linear_0p1kpc_bins"] = {
            "counts_first_bins": [int(x) for x in lin_counts[:6]],
            "fraction_first_bin": float(lin_counts[0] / L.size),
            "first_bin_is_peak": bool(peak == 0),
            "peak_bin_kpc": [float(lin_edges[peak]), float(lin_edges[peak + 1])],
        }
    runs = range(an.runs)
    out["single_cell_clusters_fraction"] = float(np.mean(mass == 1)) if mass.size else None
    out["ghz_width_kpc"] = width
    out["clusters_lengthscale_ge_width_per_run"] = _ms(
        [np.count_nonzero(an.column("lengthscale_kpc", r) >= width) for r in runs])
    out["fraction_clusters_lengthscale_ge_width"] = float(np.mean(L >= width)) if L.size else None
    out["max_lengthscale_kpc_per_run"] = _ms([an.column("lengthscale_kpc", r).max(initial=0) for r in runs])
    return out


def _spanning_numbers(an) -> dict:
    """Runs with a spanning cluster, by the default (2-cell slack) and the literal rule (claim 5)."""
    runs = range(an.runs)
    width = an.geometry.r_outer_kpc - an.geometry.r_inner_kpc
    default = [bool(an.column("spanning", r).any()) for r in runs]
    literal = [bool(an.spanning_literal(r).any()) for r in runs]
    return {
        "spanning_default_per_run": default,
        "spanning_literal_per_run": literal,
        "spanning_default_fraction_of_runs": float(np.mean(default)),
        "spanning_literal_fraction_of_runs": float(np.mean(literal)),
        "max_radial_span_over_width_per_run": _ms(
            [an.column("radial_span_kpc", r).max(initial=0) / width for r in runs]),
        "spanning_slack_cells": 2,
    }


def _alpha_trends(an) -> dict:
    """α(t) over the last Gyr and its linear trend per Gyr, both fits (claim 3, second half)."""
    if not an.alpha_epochs:
        return {}
    T = max(an.alpha_epochs)
    trends = {}
    for k in ("mle", "lsq"):
        ep, mean, err = gan.alpha_last_gyr(an, T, k)
        slope, slope_err = gan.trend(ep / 1000.0, mean, err if an.runs > 1 else None)
        trends[k] = {"epochs": [int(e) for e in ep],
                     "alpha_mean": [None if not np.isfinite(a) else float(a) for a in mean],
                     "alpha_err": [None if not np.isfinite(a) else float(a) for a in err],
                     "slope_per_gyr": slope, "slope_err_per_gyr": slope_err}
    return {"alpha_last_gyr": trends}


def numbers(main, sweep, sens, analyses: dict, exp: dict, timings: dict, args) -> dict:
    """Everything the reproduction table is made of (machine-readable).

    Args:
        main, sweep, sens: the three ensembles (each may be None).
        analyses: ``{"main": Analysis, "sweep": [Analysis per point], "sensitivity": (baseline,
            raised), "pairing": (baseline ensemble, baseline point, sensitivity point)}``, the
            entries of absent ensembles left out.
        exp: the experiment configuration (:func:`experiment_config`).
        timings: wall time of each stage simulated by this call, s.
        args: the parsed command line (unused; kept for callers).

    Returns:
        The numbers, JSON-ready (no numpy scalars, non-finite values as None).
    """
    a = exp["analysis"]
    out: dict = {
        "generated_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": "python " + " ".join(shlex.quote(x) for x in sys.argv) if argv_is_cli() else None,
        "full_run_command": FULL_RUN_COMMAND,
        "paper": dict(PAPER),
        "analysis": dict(a),
        "timings_s": {k: round(v, 1) for k, v in timings.items()},
        "V0_at_R100": int(Geometry(PAPER["cells_per_kpc"]).V0),
        "main": None, "sweep": None, "sensitivity": None, "resolution_check": None,
    }
    if main is not None and sweep is not None:
        out["fiducial_tau_col_myr"] = gan.fiducial_tau_myr(main, sweep)
    if main is not None:
        out["main"] = {"setting": _setting(main), "census": census_numbers(main, 0, a["epoch"]),
                       "clusters": cluster_numbers(analyses["main"])}
    if sweep is not None:
        out["sweep"] = _sweep_numbers(sweep, analyses["sweep"], a["epoch"])
    if sens is not None and analyses.get("sensitivity") is not None:
        out["sensitivity"] = _sensitivity_numbers(sens, sweep, analyses, exp["sensitivity"]["p230_divisor"])
    if main is not None and sweep is not None and out["sweep"]["points"]:
        out["resolution_check"] = _resolution_check(out, gan.fiducial_tau_myr(main, sweep))
    return _jsonable(out)


def _sweep_point(sweep, p: int, an, tau_myr: float | None, epoch: int) -> dict:
    """The numbers of one tensor point of the sweep (one row of the table's alternatives).

    Args:
        sweep: the sweep ensemble.
        p: the tensor point.
        an: its analysis.
        tau_myr: its swept τ (Myr), or None.
        epoch: as for :func:`census_numbers`.

    Returns:
        V/V0, spanning, α, filling and lengthscale numbers of the point.
    """
    cn = census_numbers(sweep, p, epoch)
    cl = cluster_numbers(an)
    return {
        "tau_col_myr": tau_myr,
        "v_over_v0_now": cn["v_over_v0_now"],
        "v_over_v0_ratio_now_over_2gyr_ago": cn["v_over_v0_ratio_now_over_2gyr_ago"],
        "tc_onset_t_0p1pct": cn["tc_onset_t_0p1pct"],
        "spanning_default_fraction_of_runs": cl.get("spanning_default_fraction_of_runs"),
        "spanning_literal_fraction_of_runs": cl.get("spanning_literal_fraction_of_runs"),
        "max_radial_span_over_width": cl.get("max_radial_span_over_width_per_run"),
        "alpha_mle_pooled": _get(cl, "alpha_pooled", "mle"),
        "alpha_lsq_pooled": _get(cl, "alpha_pooled", "lsq"),
        "filling_large_median": _get(cl, "filling_large", "median"),
        "filling_large_n": _get(cl, "filling_large", "n"),
        "filling_top10_median": _get(cl, "filling_top10_per_run", "median"),
        "runs": an.runs,
        "lengthscale_mode_kpc": cl.get("lengthscale_mode_kpc"),
        "lengthscale_mode_cells": cl.get("lengthscale_mode_cells"),
    }


def _sweep_numbers(sweep, analyses: list, epoch: int) -> dict:
    """The colonization sweep: its setting, every point, and the largest τ where every run spans.

    Args:
        sweep: the sweep ensemble.
        analyses: the analysis of each tensor point.
        epoch: as for :func:`census_numbers`.

    Returns:
        ``{"setting", "elements", "epoch", "points", "largest_tau_with_spanning_in_every_run_myr"}``.
    """
    taus = gan.sweep_taus_myr(sweep)
    points = [_sweep_point(sweep, p, analyses[p], None if taus is None else taus[p], epoch)
              for p in range(sweep.census.shape[0])]
    return {"setting": _setting(sweep), "elements": sweep.config["sweep"]["elements"],
            "epoch": analyses[0].epoch if analyses else None,
            "points": points,
            "largest_tau_with_spanning_in_every_run_myr": _largest_spanning_tau(points)}


def _largest_spanning_tau(points: list[dict]) -> float | None:
    """The largest swept τ_col (Myr) at which every run spans, or None."""
    spanning_all = [q["tau_col_myr"] for q in points
                    if q["spanning_default_fraction_of_runs"] == 1.0 and q["tau_col_myr"] is not None]
    return max(spanning_all) if spanning_all else None


#: The settings two sweeps must share to be joined point by point (:func:`merge_numbers`).
SWEEP_JOIN_KEYS = ("cells_per_kpc", "runs", "seed", "t_now")


def _batches(sw: dict) -> list[dict]:
    """The simulate calls behind a sweep's numbers: ``[{"taus", "wall_s", "generated_utc"}]``
    (one batch for the numbers of one call)."""
    return sw.get("batches") or [{"taus": [q["tau_col_myr"] for q in sw["points"]],
                                  "wall_s": sw["setting"].get("wall_s"), "generated_utc": None}]


def _merge_sweep(held: dict | None, fresh: dict, fresh_utc: str) -> dict:
    """``held``'s sweep points joined with ``fresh``'s by τ_col, a fresh point replacing the held
    one at its τ; the wall time is that of the batches whose points are kept."""
    fresh_batches = [{**b, "generated_utc": b["generated_utc"] or fresh_utc} for b in _batches(fresh)]
    if held is None:
        return {**fresh, "batches": fresh_batches}
    differ = [k for k in SWEEP_JOIN_KEYS if held["setting"][k] != fresh["setting"][k]]
    differ += [k for k in ("elements", "epoch") if held[k] != fresh[k]]
    taus = [q["tau_col_myr"] for q in [*held["points"], *fresh["points"]]]
    if differ or None in taus:
        raise ValueError("merge_numbers: the two sweeps cannot be joined point by point: "
                         + (f"they differ in {', '.join(differ)}" if differ else "a point has no swept τ"))
    new = set(q["tau_col_myr"] for q in fresh["points"])
    points = sorted([q for q in held["points"] if q["tau_col_myr"] not in new] + fresh["points"],
                    key=lambda q: q["tau_col_myr"])
    kept = [{**b, "taus": [t for t in b["taus"] if t not in new]} for b in _batches(held)]
    batches = [b for b in kept if b["taus"]] + fresh_batches
    walls = [b["wall_s"] for b in batches]
    setting = {**fresh["setting"], "points": len(points),
               "wall_s": None if None in walls else sum(walls)}
    return {**fresh, "setting": setting, "points": points, "batches": batches,
            "largest_tau_with_spanning_in_every_run_myr": _largest_spanning_tau(points)}


def write_numbers(path, nb: dict, what: str) -> None:
    """Write numbers as JSON to ``path`` (its folder made), atomically; ``what`` names the file
    in an error."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_atomically(path, (json.dumps(nb, indent=1, ensure_ascii=False) + "\n").encode(), what)


def merge_numbers(held: dict | None, fresh: dict) -> dict:
    """The numbers ``held`` updated with ``fresh``, those of a later call (:func:`numbers`).

    A stage ``fresh`` holds replaces ``held``'s (main, sensitivity); sweep points are joined by
    τ_col, a fresh point replacing the held one at its τ, so a sweep can be run batch by batch
    in separate calls, even separate sessions, without its results files. The rows are rebuilt.

    Args:
        held: the numbers so far, or None.
        fresh: the numbers of one call.

    Returns:
        The joined numbers, with ``table_rows`` and ``commands`` (every call's command line).

    Raises:
        ValueError: the two sweeps differ in resolution, runs, seed, t_now, swept elements or
            cluster epoch, or a point has no swept τ.
    """
    held = copy.deepcopy(held) if held is not None else {}
    out = {**dict.fromkeys(STAGES), **held,
           **{k: v for k, v in copy.deepcopy(fresh).items() if v is not None}}
    if fresh.get("sweep"):
        out["sweep"] = _merge_sweep(held.get("sweep"), out["sweep"], fresh["generated_utc"])
    commands = held.get("commands", [held["command"]] if held.get("command") else [])
    out["commands"] = commands + [c for c in [fresh.get("command")] if c and c not in commands]
    out["resolution_check"] = (_resolution_check(out, out.get("fiducial_tau_col_myr"))
                               if out["main"] and out["sweep"] else None)
    out["table_rows"] = table_rows(out)
    return out


def _get(d: dict | None, *keys):
    """``d[k0][k1]…``, None where a level is missing or None."""
    for k in keys:
        d = None if d is None else d.get(k)
    return d


def _sensitivity_numbers(sens, sweep, analyses: dict, divisor: float) -> dict:
    """The P_230 sensitivity run against its paired fiducial baseline (claim 7).

    Args:
        sens: the sensitivity ensemble.
        sweep: the sweep ensemble (None without one): the baseline when it holds it.
        analyses: as for :func:`numbers`, with ``"pairing"`` and ``"sensitivity"``.
        divisor: the factor P_230's τ was divided by.

    Returns:
        The baseline and raised numbers side by side.
    """
    base, bp, sp = analyses["pairing"]
    an_b, an_s = analyses["sensitivity"]
    vb, vs = base.v_over_v0[bp][:, -1], sens.v_over_v0[sp][:, -1]
    cb, cs = cluster_numbers(an_b), cluster_numbers(an_s)

    def pair(*keys) -> dict:
        return {"baseline": _get(cb, *keys), "raised": _get(cs, *keys)}

    return {
        "setting": _setting(sens), "p230_divisor": divisor,
        "tau_230_myr": {"baseline": gan.tau_of(base, bp, "P_230"), "raised": gan.tau_of(sens, sp, "P_230")},
        "baseline": "sweep point %d (paired seeds)" % bp if base is sweep else "point 0 of the same batch",
        "v_over_v0_now": {"baseline": _ms(vb), "raised": _ms(vs)},
        "v_over_v0_paired_ratio": _ms(vs / np.where(vb > 0, vb, np.nan)),
        "alpha_mle": pair("alpha_pooled", "mle"),
        "alpha_lsq": pair("alpha_pooled", "lsq"),
        "filling_large_median": pair("filling_large", "median"),
        "filling_top10_median": pair("filling_top10_per_run", "median"),
        "lengthscale_mode_kpc": pair("lengthscale_mode_kpc"),
        "spanning_default_fraction_of_runs": pair("spanning_default_fraction_of_runs"),
        "tc_onset_t_0p1pct": {"baseline": census_numbers(base, bp)["tc_onset_t_0p1pct"],
                              "raised": census_numbers(sens, sp)["tc_onset_t_0p1pct"]},
    }


def _resolution_check(nb: dict, fid_tau: float | None) -> dict | None:
    """The main ensemble against the sweep's fiducial point at another resolution, or None when
    the sweep has no point at the fiducial τ or runs at the main ensemble's resolution."""
    fid = [q for q in nb["sweep"]["points"] if q["tau_col_myr"] is not None
           and fid_tau is not None and math.isclose(q["tau_col_myr"], fid_tau)]
    if not fid or nb["sweep"]["setting"]["cells_per_kpc"] == nb["main"]["setting"]["cells_per_kpc"]:
        return None
    m, s = nb["main"], fid[0]
    return {
        "R_main": m["setting"]["cells_per_kpc"], "R_sweep": nb["sweep"]["setting"]["cells_per_kpc"],
        "v_over_v0_now": {"main": m["census"]["v_over_v0_now"]["mean"], "sweep": s["v_over_v0_now"]["mean"]},
        "alpha_mle": {"main": _get(m["clusters"], "alpha_pooled", "mle"), "sweep": s["alpha_mle_pooled"]},
        "lengthscale_mode_cells": {"main": m["clusters"].get("lengthscale_mode_cells"),
                                   "sweep": s["lengthscale_mode_cells"]},
        "lengthscale_mode_kpc": {"main": m["clusters"].get("lengthscale_mode_kpc"),
                                 "sweep": s["lengthscale_mode_kpc"]},
        "spanning_default_fraction_of_runs": {
            "main": m["clusters"].get("spanning_default_fraction_of_runs"),
            "sweep": s["spanning_default_fraction_of_runs"]},
    }


def argv_is_cli() -> bool:
    """Whether this file runs as the command (not imported, e.g. by the tests)."""
    return Path(sys.argv[0]).name == Path(__file__).name


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# ----------------------------------------------------------------------------- table
def _pm(d, digits=3, scale=1.0) -> str:
    """``mean ± sd`` of a per-run quantity, or ``n/a``.

    Args:
        d: a :func:`_ms` dict, or None.
        digits: significant digits.
        scale: both are multiplied by it (100: percent).

    Returns:
        The text.
    """
    if not d or d.get("mean") is None:
        return "n/a"
    m = d["mean"] * scale
    s = "" if d.get("sd") is None else f" ± {d['sd'] * scale:.{digits}g}"
    return f"{m:.{digits}g}{s}"


def _f(x, digits=3) -> str:
    return "n/a" if x is None else f"{x:.{digits}g}"


def _a(fit) -> str:
    if not fit:
        return "n/a"
    return f"{fit['alpha']:.3f} ± {fit['alpha_err']:.3f} (S ≥ {fit['s_min']})"


def _spaced(n: int) -> str:
    """An integer with its thousands set apart by spaces (``2 010 660``)."""
    return f"{n:,}".replace(",", " ")


def _sci(x: float) -> str:
    """A small number in short scientific notation (``1e-9``)."""
    mantissa, exponent = f"{x:.0e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _row(id_, claim, paper, ours, how, verdict, refresh=True) -> dict:
    """One row of the table.

    Args:
        id_: its id (``"3-mle"``).
        claim: the paper's claim.
        paper: what the paper states.
        ours: what this reproduction measures.
        how: how it is measured and judged.
        verdict: ``agrees``, ``in tension``, ``differs``, ``n/a`` or ``—``.
        refresh: whether a reduced run's value is to be refreshed by the full run (set
            by :func:`table_rows` from the stage's setting).

    Returns:
        ``{id, claim, paper, ours, how, verdict, refresh}``.
    """
    return {"id": id_, "claim": claim, "paper": paper, "ours": ours, "how": how, "verdict": verdict,
            "refresh": refresh}


#: The least runs of a stage at full resolution (R = 100): the paper's 10 for the main ensemble,
#: 4 for the sweep and the sensitivity run (the fidelity issue's bar for their final rows).
FULL_RUNS = {"main": PAPER["runs"], "sweep": 4, "sensitivity": 4}


def _reduced(nb: dict, *stages: str) -> bool:
    """Whether any of ``stages`` ran below full resolution (R < 100 or fewer runs than
    :data:`FULL_RUNS`): its rows are marked † (to refresh with the full run)."""
    for k in stages:
        st = nb[k]["setting"]
        if st["cells_per_kpc"] < PAPER["cells_per_kpc"] or st["runs"] < FULL_RUNS[k]:
            return True
    return False


def _marked(rows: list[dict], reduced: bool) -> list[dict]:
    return [{**r, "refresh": reduced} for r in rows]


def table_rows(nb: dict) -> list[dict]:
    """One row per claim: ``{id, claim, paper, ours, how, verdict, refresh}``."""
    m, sw, se = nb.get("main"), nb.get("sweep"), nb.get("sensitivity")
    rows = _rows_volume(nb)
    if m:
        for group in (_rows_census, _rows_alpha, _rows_filling, _rows_lengthscale, _rows_spanning,
                      _rows_v_over_v0):
            rows += _marked(group(m), _reduced(nb, "main"))
    if se:
        rows += _marked(_rows_sensitivity(se), _reduced(nb, "sensitivity"))
    if m and sw:
        rows += _marked(_rows_targets(nb), _reduced(nb, "main", "sweep"))
    if sw:
        rows += _marked(_rows_sweep(nb), _reduced(nb, "sweep"))
    if nb.get("resolution_check"):
        rows += _marked(_rows_resolution(nb["resolution_check"]), _reduced(nb, "main", "sweep"))
    return rows


def _rows_volume(nb: dict) -> list[dict]:
    """The GHZ volume V0 at the paper's resolution (docs/model.md §1)."""
    v0 = PAPER["V0_R100"]
    return [_row("V0", f"GHZ volume V0 at R = {PAPER['cells_per_kpc']:g} cells/kpc",
                 f"{_spaced(v0)} cells (docs/model.md §1)",
                 f"{nb['V0_at_R100']:,} cells", "count of cell centres with 6 ≤ r < 10 kpc on the 2000² box",
                 "agrees" if nb["V0_at_R100"] == v0 else "differs", refresh=False)]


def _rows_census(m: dict) -> list[dict]:
    """The ensemble's setting, and claims 1 and 2: the census M_σ(t)."""
    st, c = m["setting"], m["census"]
    R, runs = PAPER["cells_per_kpc"], PAPER["runs"]
    rows = [_row("setting", f"ensemble: R = {R:g} cells/kpc, {runs} runs, t_now = {_spaced(PAPER['t_now'])}",
                 f"R = {R:g}, {runs} runs",
                 f"R = {st['cells_per_kpc']:g}, {st['runs']} runs, t_now = {st['t_now']}",
                 f"main ensemble of this table (reduced run unless R = {R:g}, {runs} runs)",
                 "agrees" if (st["cells_per_kpc"], st["runs"]) == (R, runs) else "differs (reduced run)")]
    t10, t50, t90 = c["sigma1_t_at_10_50_90pct_of_final"]
    rows.append(_row(
        "1", "M_σ(t) strongly nonlinear, σ = 1 dominant at late times", "qualitative (Fig. 3)",
        f"M_1/V0 = {_pm(c['share_now']['sigma1'])} at t_now; σ = 1 the most populous state in "
        f"{sum(d == 1 for d in c['dominant_state_now'])}/{st['runs']} runs; ⟨M_1⟩ reaches 10/50/90 % "
        f"of its final value at t = {t10}/{t50}/{t90}",
        "census at t_now (mean ± sd over runs); times from the run-mean M_1(t)",
        "agrees" if c["sigma1_dominant_all_runs"] else "differs"))
    onset, paper_onset = c["tc_onset_t_0p1pct"], PAPER["tc_onset_step"]
    verdict = "n/a" if onset is None else ("agrees" if abs(onset - paper_onset) <= 500 else
                                          "in tension" if abs(onset - paper_onset) <= 1000 else "differs")
    before = (PAPER["t_now"] - paper_onset) / 1000
    rows.append(_row(
        "2a", f"σ = 3 appears in significant number at t ≈ {paper_onset}",
        f"t ≈ {paper_onset} (≈ {before:g} Gyr before now)",
        f"⟨M_3⟩ ≥ 0.1 % of V0 first at t = {onset} (per run {_pm(c['tc_onset_t_0p1pct_per_run'], 4)}); "
        f"≥ 10 % of its maximum at t = {c['tc_onset_t_10pct_of_max']}",
        "first step where the run-mean census crosses the threshold; agrees if within ±500 steps "
        f"of {paper_onset}, in tension within ±1000", verdict))
    if "tc_fraction_of_100myr_steps_decreasing" in c:
        dec = c["tc_fraction_of_100myr_steps_decreasing"]
        non_mono = dec["mean"] is not None and min(v for v in dec["per_run"] if v is not None) > 0
        rows.append(_row(
            "2b", "after that the σ = 3 count rises non-monotonically", "qualitative (Fig. 3)",
            f"{_pm(dec, 2, 100)} % of 100-Myr steps after onset decrease; largest drawdown "
            f"{_pm(c['tc_max_drawdown_after_onset'], 2, 100)} %; overall rise: {c['tc_rose_overall']}",
            "each run's M_3 sampled every 100 Myr from the onset (2a) to t_now",
            "agrees" if non_mono and c["tc_rose_overall"] else "differs"))
    return rows


_ALPHA_FITS = (("lsq", "least squares on N(>S)"), ("mle", "discrete MLE, KS s_min"),
               ("lsq_smin", "least squares, S ≥ KS s_min"), ("mle_s1", "discrete MLE, S ≥ 1"))


def _paper_alpha() -> str:
    return f"{PAPER['alpha']:g} ± {PAPER['alpha_err']:g}"


def _rows_alpha(m: dict) -> list[dict]:
    """Claim 3: α at the analysis epoch by each fit, the fits together, and α's trend."""
    st, cl = m["setting"], m["clusters"]
    alpha, alpha_err = PAPER["alpha"], PAPER["alpha_err"]
    ap = cl.get("alpha_pooled") or {}
    alphas = [f for f in ap.values() if f]
    rows = []
    if alphas:
        for key, name in _ALPHA_FITS:
            f = ap.get(key)
            if not f:
                continue
            per = cl["alpha_per_run"].get(key, {})
            err = math.hypot(max(f["alpha_err"], (per.get("sd") or 0) / math.sqrt(st["runs"])), alpha_err)
            z = abs(f["alpha"] - alpha) / err
            verdict = "agrees" if z <= 2 else "in tension" if z <= 4 else "differs"
            rows.append(_row(
                f"3-{key}", f"α = {_paper_alpha()} at t = {PAPER['epoch']} ({name})", _paper_alpha(),
                f"{_a(f)}; per run {_pm(per, 3)}",
                f"clusters of all runs pooled at t = {cl['epoch']}; error = max(fit error, run sd/√runs) "
                f"⊕ {alpha_err:g}; {z:.1f}σ from {alpha:g}", verdict))
        rows.append(_row_alpha_range(alphas))
    tr = (cl.get("alpha_last_gyr") or {}).get("mle")
    if tr and tr["slope_per_gyr"] is not None:
        s, e = tr["slope_per_gyr"], tr["slope_err_per_gyr"] or float("nan")
        lsq_tr = cl["alpha_last_gyr"]["lsq"]
        verdict = ("agrees" if s > 2 * e else "in tension" if s > -2 * e else "differs")
        rows.append(_row(
            "3-trend", "weak rise of α over the last Gyr", "weak rise, within errors (Fig. 10)",
            f"MLE: {s:+.3f} ± {e:.3f} per Gyr; least squares: {_f(lsq_tr['slope_per_gyr'])} ± "
            f"{_f(lsq_tr['slope_err_per_gyr'])} per Gyr",
            "straight line through the run-mean α at t_now − 1000 … t_now every 100 Myr "
            "(weights: standard error over runs); agrees if > 2σ above 0, in tension if within ±2σ",
            verdict))
    return rows


def _row_alpha_range(alphas: list[dict]) -> dict:
    """Claim 3 by the envelope of every fit ± 2 errors: the systematic error of α."""
    alpha, alpha_err = PAPER["alpha"], PAPER["alpha_err"]
    lo = min(f["alpha"] - 2 * f["alpha_err"] for f in alphas)
    hi = max(f["alpha"] + 2 * f["alpha_err"] for f in alphas)
    inside = [abs(f["alpha"] - alpha) <= 2 * math.hypot(f["alpha_err"], alpha_err) for f in alphas]
    verdict = ("agrees" if all(inside) else "in tension" if any(inside) else
               f"differs ({alpha:g} only between fits)" if lo <= alpha <= hi else "differs")
    return _row("3-range", f"α = {alpha:g}: the four fits together", _paper_alpha(),
                f"{lo:.2f} … {hi:.2f} (envelope of the fits ± 2 errors); {sum(inside)} of {len(alphas)} fits "
                f"within 2σ of {alpha:g}",
                "the spread over fit method and range is the systematic error of α; agrees if every fit "
                "agrees, in tension if some do", verdict)


def _iqr(d: dict) -> str:
    return ", ".join(f"{q:.2f}" for q in d["q25_q75"]) if d.get("q25_q75") else "n/a"


def _rows_filling(m: dict) -> list[dict]:
    """Claim 4: large clusters fill about half of their polygons."""
    cl = m["clusters"]
    fl = cl.get("filling_large") or {}
    top = cl.get("filling_top10_per_run") or {}
    use_top = fl.get("n", 0) < 10
    med = top.get("median") if use_top else fl.get("median")
    paper = PAPER["filling_large"]
    agree, tension = (paper - 0.1, paper + 0.1), (paper - 0.2, paper + 0.2)
    verdict = "n/a" if med is None else ("agrees" if agree[0] <= med <= agree[1] else
                                        "in tension" if tension[0] <= med <= tension[1] else "differs")
    large = cl["large_mass_cells"]
    ours = (f"S ≥ {large}: median {_f(fl.get('median'), 2)} (IQR {_iqr(fl)}) of "
            f"{fl.get('n', 0)} clusters; 10 largest of each run (S = {top.get('mass_range')}): median "
            f"{_f(top.get('median'), 2)} (IQR {_iqr(top)}); largest cluster of each run "
            f"{_pm(cl.get('filling_largest_per_run'), 2)}")
    return [_row("4", f"large clusters fill ≈ {100 * paper:g} % of their polygons", f"≈ {paper:g} (Fig. 6)", ours,
                 f"S / active cells inside or on the convex hull of the cell centres, t = {cl['epoch']}; verdict on "
                 + (f"the 10 largest clusters of each run (fewer than 10 reach S ≥ {large})" if use_top
                    else f"the clusters of S ≥ {large}")
                 + f": agrees if the median is in [{agree[0]:g}, {agree[1]:g}], in tension in "
                 f"[{tension[0]:g}, {tension[1]:g}]", verdict)]


def _rows_lengthscale(m: dict) -> list[dict]:
    """Claim 5, first half: lengthscales peak near 0.1 kpc, and clusters as long as the GHZ is
    wide are marginal."""
    cl = m["clusters"]
    peak = PAPER["lengthscale_peak_kpc"]
    mode = cl.get("lengthscale_mode_kpc")
    verdict = "n/a" if mode is None else ("agrees" if peak / 2 <= mode <= 2 * peak else
                                         "in tension" if peak / 3 <= mode <= 3 * peak else "differs")
    rows = [_row("5a", f"cluster lengthscales peak near {peak:g} kpc", f"≈ {peak:g} kpc (Fig. 8)",
                 f"mode {_f(mode)} kpc = {_f(cl.get('lengthscale_mode_cells'))} cells (the same cell count is "
                 f"{_f(cl.get('lengthscale_mode_kpc_at_R100_same_cells'))} kpc at R = {PAPER['cells_per_kpc']:g}); "
                 f"median {_f(cl.get('lengthscale_median_kpc_S_ge_2'))} kpc; "
                 f"{_f(100 * (cl.get('single_cell_clusters_fraction') or 0), 3)} % "
                 "of clusters are single cells (lengthscale 0)",
                 "mode of the 0.1-dex histogram of hull diameters, clusters of ≥ 2 cells; agrees if within "
                 f"a factor 2 of {peak:g} kpc, in tension within a factor 3", verdict)]
    lin = cl.get("lengthscale_linear_0p1kpc_bins")
    if lin:
        rows.append(_row(
            "5a-lin", f"lengthscale peak near {peak:g} kpc, read as linear 0.1-kpc bins", f"≈ {peak:g} kpc (Fig. 8)",
            f"peak bin {lin['peak_bin_kpc'][0]:.1f}–{lin['peak_bin_kpc'][1]:.1f} kpc, holding "
            f"{100 * lin['fraction_first_bin']:.3g} % of all clusters in 0–0.1 kpc; counts of the first bins "
            f"{lin['counts_first_bins']}",
            "histogram of all clusters' lengthscales in 0.1-kpc bins (the paper's binning is not stated); "
            "agrees if the 0–0.1 kpc bin is the peak", "agrees" if lin["first_bin_is_peak"] else "differs"))
    big = cl.get("clusters_lengthscale_ge_width_per_run")
    rows.append(_row(
        "5b", "clusters as large as the GHZ width are marginal", "marginal (Fig. 8)",
        f"{_pm(big, 3)} clusters per run with lengthscale ≥ {cl.get('ghz_width_kpc'):g} kpc "
        f"({_f(100 * (cl.get('fraction_clusters_lengthscale_ge_width') or 0), 2)} % of clusters); "
        f"largest lengthscale {_pm(cl.get('max_lengthscale_kpc_per_run'), 3)} kpc",
        f"hull diameter ≥ R_out − R_inn, t = {PAPER['epoch']}; agrees if ≤ 5 per run (0 included)",
        "agrees" if big and big["mean"] is not None and big["mean"] <= 5 else "differs"))
    return rows


def _rows_spanning(m: dict) -> list[dict]:
    """Claim 5, second half: every run has a spanning cluster, by either spanning rule."""
    st, cl = m["setting"], m["clusters"]
    tol = _sci(gan.LITERAL_SPAN_TOL_KPC)
    rows = []
    for key, rule in (("default", "2-cell slack (clusters.py default)"), ("literal", f"literal rule, span_tol = {tol} kpc")):
        frac = cl.get(f"spanning_{key}_fraction_of_runs")
        verdict = "n/a" if frac is None else ("agrees" if frac == 1 else "in tension" if frac > 0 else "differs")
        rows.append(_row(
            f"5c-{key}", f"each run has ≥ 1 spanning cluster at t = {PAPER['epoch']} ({rule})", "every run (Fig. 6 text)",
            f"{_f(100 * frac if frac is not None else None, 3)} % of {st['runs']} runs; largest radial span / "
            f"GHZ width per run {_pm(cl.get('max_radial_span_over_width_per_run'), 2)}",
            "a cluster spans if max r − min r of its cell centres ≥ R_out − R_inn − slack "
            f"(slack = 2 cells, or {tol} kpc for the literal rule)", verdict))
    return rows


def _rows_v_over_v0(m: dict) -> list[dict]:
    """Claim 6: ⟨V/V0⟩ ≪ 1, rising slowly over the last 2 Gyr."""
    c = m["census"]
    v = c["v_over_v0_now"]
    verdict = "n/a" if v["mean"] is None else ("agrees" if v["mean"] <= 0.2 else
                                              "in tension" if v["mean"] <= 0.5 else "differs")
    rows = [_row("6a", "⟨V/V0⟩ ≪ 1", "≪ 1 (Fig. 11)", f"{_pm(v, 3)} at t_now",
                 "M_3 / V0 at t_now, mean ± sd over runs; ≪ 1 read as ≤ 0.2", verdict)]
    ratio = c["v_over_v0_ratio_now_over_2gyr_ago"]
    slope = c["v_over_v0_slope_last_2gyr_per_gyr"]
    r_ = ratio["mean"]
    verdict = "n/a" if r_ is None else ("agrees" if 1.0 < r_ <= 2.0 and slope["mean"] > 0 else
                                       "in tension" if 0.9 <= r_ <= 3.0 else "differs")
    rows.append(_row("6b", "⟨V/V0⟩ rises slowly over the last 2 Gyr", "slow rise (Fig. 11)",
                     f"V/V0(t_now) / V/V0(t_now − 2000) = {_pm(ratio, 3)}; slope {_pm(slope, 2)} per Gyr",
                     "per run; agrees if the ratio is in (1, 2] and the slope > 0", verdict))
    return rows


def _rows_sensitivity(se: dict) -> list[dict]:
    """Claim 7: raising P_230 by about half an order of magnitude changes little."""
    r = se["v_over_v0_paired_ratio"]
    ab, ar = se["alpha_mle"]["baseline"], se["alpha_mle"]["raised"]
    da = None if not (ab and ar) else ar["alpha"] - ab["alpha"]
    ok_v = r["mean"] is not None and abs(r["mean"] - 1) <= 0.25
    ok_a = da is None or abs(da) <= 0.1
    mid_v = r["mean"] is not None and abs(r["mean"] - 1) <= 0.5
    verdict = "agrees" if ok_v and ok_a else "in tension" if mid_v else "differs"
    sset = se["setting"]

    def vs(key: str, fmt) -> str:
        return f"{fmt(se[key]['raised'])} vs {fmt(se[key]['baseline'])}"

    return [_row(
        "7", f"clustering and V/V0 change little when P_230 is raised by ~{PAPER['p230_raise_dex']:g} dex",
        "little change (§2 text)",
        f"V/V0 ratio (raised / fiducial, paired runs) {_pm(r, 3)}: {vs('v_over_v0_now', lambda d: _pm(d, 3))}; "
        f"MLE α {_a(ar)} vs {_a(ab)}; least-squares α {vs('alpha_lsq', _a)}; filling of the 10 largest "
        f"clusters per run {vs('filling_top10_median', lambda x: _f(x, 2))}; "
        f"spanning runs {vs('spanning_default_fraction_of_runs', _f)}",
        f"τ_230 = {_f(se['tau_230_myr']['baseline'])} → {_f(se['tau_230_myr']['raised'])} Myr (δτ kept) "
        f"at R = {sset['cells_per_kpc']:g}, "
        f"{sset['runs']} runs, baseline {se['baseline']}; agrees if V/V0 changes ≤ 25 % and α ≤ 0.1",
        verdict)]


def _rows_targets(nb: dict) -> list[dict]:
    """Targets 5 and 6 together: spanning in every run while V/V0 ≪ 1, at the fiducial τ_col and
    along the sweep."""
    m, sw = nb["main"], nb["sweep"]
    cl, c = m["clusters"], m["census"]
    span_all = cl.get("spanning_default_fraction_of_runs") == 1.0
    small = (c["v_over_v0_now"]["mean"] or 1) <= 0.2
    tau_span = sw["largest_tau_with_spanning_in_every_run_myr"]
    at = [q for q in sw["points"] if q["tau_col_myr"] == tau_span]
    v_at = at[0]["v_over_v0_now"] if at else None
    R = sw["setting"]["cells_per_kpc"]
    sweep_part = (f"every sweep run spans for τ_col ≤ {_f(tau_span)} Myr (R = {R:g}), where V/V0 = {_pm(v_at, 3)}"
                  if tau_span is not None else
                  f"no swept τ_col ({', '.join(_f(q['tau_col_myr']) for q in sw['points'])} Myr, "
                  f"R = {R:g}) gives a spanning cluster in every run")
    return [_row(
        "5c+6a", f"targets 5 and 6 together at the fiducial τ_col = {_f(nb.get('fiducial_tau_col_myr'))} Myr",
        "spanning in every run and V/V0 ≪ 1",
        f"fiducial: spanning in {_f(100 * (cl.get('spanning_default_fraction_of_runs') or 0), 3)} % of runs, "
        f"V/V0 = {_pm(c['v_over_v0_now'], 3)}; " + sweep_part,
        "rows 5c-default and 6a of the main ensemble; the sweep (below) for the τ_col where all runs span",
        "agrees" if span_all and small else "in tension")]


def _rows_sweep(nb: dict) -> list[dict]:
    """One row per swept colonization timescale: alternatives, not defaults."""
    sw = nb["sweep"]
    ss = sw["setting"]
    rows = []
    for q in sw["points"]:
        filling = (f"{_f(q['filling_large_median'], 2)} (S ≥ {nb['analysis']['large_mass']})"
                   if (q["filling_large_n"] or 0) >= 10 else f"{_f(q['filling_top10_median'], 2)} (10 largest per run)")
        rows.append(_row(
            f"alt-τ{_f(q['tau_col_myr'])}", f"alternative, not a default: τ(P_134) = τ(P_234) = {_f(q['tau_col_myr'])} Myr",
            "(the paper ran several τ in Fig. 11)",
            f"V/V0 = {_pm(q['v_over_v0_now'], 3)}; ratio to 2 Gyr ago {_pm(q['v_over_v0_ratio_now_over_2gyr_ago'], 3)}; "
            f"spanning in {_runs(q['spanning_default_fraction_of_runs'], q['runs'])} runs (literal rule "
            f"{_runs(q['spanning_literal_fraction_of_runs'], q['runs'])}), largest span / width "
            f"{_pm(q['max_radial_span_over_width'], 2)}; MLE α {_a(q['alpha_mle_pooled'])}, least-squares α "
            f"{_a(q['alpha_lsq_pooled'])}; filling {filling}; lengthscale mode {_f(q['lengthscale_mode_kpc'])} kpc",
            f"sweep at R = {ss['cells_per_kpc']:g}, {ss['runs']} runs; clusters at t = {sw.get('epoch')}",
            "—"))
    return rows


def _rows_resolution(rc: dict) -> list[dict]:
    """The main ensemble against the sweep's fiducial point: not a paper claim."""
    def both(key: str) -> str:
        return f"{_f(rc[key]['main'])} vs {_f(rc[key]['sweep'])}"

    return [_row(
        "res", "resolution dependence (not a paper claim)", "—",
        f"fiducial V/V0: {_f(rc['v_over_v0_now']['main'])} at R = {rc['R_main']:g} vs "
        f"{_f(rc['v_over_v0_now']['sweep'])} at R = {rc['R_sweep']:g}; lengthscale mode "
        f"{both('lengthscale_mode_cells')} cells ({both('lengthscale_mode_kpc')} kpc); "
        f"spanning runs {both('spanning_default_fraction_of_runs')}",
        "main ensemble against the sweep's fiducial point", "—")]


def _runs(frac, runs) -> str:
    return "n/a" if frac is None or runs is None else f"{round(frac * runs)}/{runs}"


def markdown_table(rows: list[dict]) -> str:
    """The rows of :func:`table_rows` as a markdown table (``†``: to refresh with the full run)."""
    def esc(s) -> str:
        return str(s).replace("|", "\\|").replace("\n", " ")

    lines = ["| # | claim | paper | ours (± sd over runs or fit error) | how measured | verdict |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        mark = " †" if r["refresh"] else ""
        lines.append(f"| {esc(r['id'])} | {esc(r['claim'])} | {esc(r['paper'])} | {esc(r['ours'])} | "
                     f"{esc(r['how'])} | **{esc(r['verdict'])}**{mark} |")
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- BEGIN GENERATED TABLE (experiments/reproduce_paper.py) -->", "<!-- END GENERATED TABLE -->"


def splice_markdown(path: Path, table: str, settings: str) -> None:
    """Put ``settings`` and ``table`` between the markers of a markdown file.

    Args:
        path: the markdown file (created, or given markers at its end, when it lacks them).
        table: the markdown table (:func:`markdown_table`).
        settings: the line above it (:func:`settings_line`).
    """
    text = path.read_text() if path.exists() else f"{BEGIN}\n{END}\n"
    if BEGIN not in text or END not in text:
        text += f"\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(f"{head}{BEGIN}\n{settings}\n\n{table}{END}{tail}")


def settings_line(nb: dict) -> str:
    """The line above the table: when, and from which ensembles, it was generated."""
    parts = []
    for k in ("main", "sweep", "sensitivity"):
        st = (nb.get(k) or {}).get("setting")
        if st:
            wall = st.get("wall_s")
            parts.append(f"{k}: R = {st['cells_per_kpc']:g} cells/kpc, {st['runs']} runs × {st['points']} "
                         f"tensor point(s), t_now = {st['t_now']}, V0 = {st['V0']:,}"
                         + (f", {wall / 60:.1f} min" if wall else ""))
    return ("_Generated " + nb["generated_utc"] + " from: " + "; ".join(parts)
            + ". † = from a reduced run (R < 100, or fewer than 10 main / 4 sweep and "
            "sensitivity runs): refresh with the full run._")


# ----------------------------------------------------------------------------- report
def analyse_all(main_ens, sweep_ens, sens_ens, kw: dict) -> dict:
    """The analyses of :func:`numbers` and of the figures.

    Args:
        main_ens: the main ensemble.
        sweep_ens: the sweep ensemble, or None.
        sens_ens: the sensitivity ensemble, or None.
        kw: the settings of :func:`ghz_jax.analysis.analyse`.

    Returns:
        ``{"main": Analysis, "sweep": [Analysis per point, no α(t)], "sensitivity": (baseline,
        raised), "pairing": (baseline ensemble, baseline point, sensitivity point)}``, the
        entries of absent ensembles (or of a sensitivity file with no baseline) left out.
    """
    analyses: dict = {}
    if main_ens is not None:
        t0 = time.perf_counter()
        analyses["main"] = gan.analyse(main_ens, 0, **kw)
        log(f"analysed the main ensemble in {time.perf_counter() - t0:.0f} s")
    if sweep_ens is not None:
        analyses["sweep"] = [gan.analyse(sweep_ens, p, **kw, alpha_epochs=False)
                             for p in range(sweep_ens.census.shape[0])]
    if sens_ens is None:
        return analyses
    pairing = gan.default_pairing(sens_ens, sweep_ens)
    if pairing is None:
        log("sensitivity: no fiducial baseline found (neither a 2-point file nor a matching sweep point)")
        return analyses
    base, bp, sp = pairing
    an_b = (analyses["sweep"][bp] if base is sweep_ens and "sweep" in analyses
            else gan.analyse(base, bp, **kw, alpha_epochs=False))
    analyses["sensitivity"] = (an_b, gan.analyse(sens_ens, sp, **kw, alpha_epochs=False))
    analyses["pairing"] = pairing
    return analyses


def report(args, exp, main_ens, sweep_ens, sens_ens, timings, t_start) -> int:
    """Analyse the ensembles, write every figure, the numbers and the table.

    Args:
        args: the parsed command line.
        exp: the experiment configuration (:func:`experiment_config`).
        main_ens, sweep_ens, sens_ens: the three ensembles (each may be None).
        timings: wall time of each stage simulated by this call, s.
        t_start: :func:`time.perf_counter` at the start of the call.

    Returns:
        The exit status: 0, or 1 without any ensemble. Without a main ensemble there are no
        figures, and the numbers and rows are those of the other stages (for
        :func:`merge_numbers`).
    """
    from ghz_jax import plots  # matplotlib is loaded only when drawing

    a = exp["analysis"]
    conn = a["connectivity"]
    kw = dict(epoch=int(a["epoch"]), connectivity=None if conn is None else int(conn),
              large_mass=int(a["large_mass"]), n_boot=int(a["n_boot"]))
    if main_ens is None and sweep_ens is None and sens_ens is None:
        log("no ensemble: nothing to analyse")
        return 1
    analyses = analyse_all(main_ens, sweep_ens, sens_ens, kw)
    out = Path(args.out)
    if main_ens is None:
        log("no main ensemble: no figures; the numbers and rows of the other stages")
    else:
        small = Path(args.figures_dir) if args.figures_dir else None
        paths = plots.write_paper_figures(
            main_ens, out / "figures", sweep_ens, sens_ens, analysis=analyses["main"],
            sweep_analyses=analyses.get("sweep"), sensitivity_analyses=analyses.get("sensitivity"),
            sensitivity_pairing=analyses.get("pairing"), small_dir=small, dpi=args.dpi, **kw)
        log(f"wrote {len(paths)} figure files to {out / 'figures'}" + (f" and {small}" if small else ""))
    nb = numbers(main_ens, sweep_ens, sens_ens, analyses, exp, timings, args)
    nb["timings_s"]["total_this_call"] = round(time.perf_counter() - t_start, 1)
    rows = table_rows(nb)
    nb["table_rows"] = rows
    if args.numbers:
        write_numbers(args.numbers, nb, "the numbers")
        log(f"wrote {args.numbers}")
    table = markdown_table(rows)
    settings = settings_line(nb)
    (out / "reproduction_table.md").write_text(settings + "\n\n" + table)
    if args.update_md:
        splice_markdown(Path(args.update_md), table, settings)
        log(f"updated the table in {args.update_md}")
    print(settings + "\n\n" + table)
    log(f"done in {time.perf_counter() - t_start:.0f} s")
    return 0


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    """Run the stages not given as results files, then :func:`report`; returns the exit status."""
    args = _parser().parse_args(argv)
    exp = experiment_config(args.config)
    cfgs = stage_configs(exp, args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = {s.strip() for s in args.stages.split(",") if s.strip()}
    bad = stages - set(STAGES)
    if bad:
        raise SystemExit(f"--stages: unknown {sorted(bad)}; allowed {', '.join(STAGES)}")
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    def obtain(name: str, given, cfg: dict | None):
        """A stage's ensemble.

        Args:
            name: the stage.
            given: its results file(s) from the command line (several sweep files are merged).
            cfg: its configuration, simulated when no file is given and the stage is asked for.

        Returns:
            The ensemble, or None for a stage skipped.
        """
        if given:
            files = [given] if isinstance(given, str) else list(given)
            log(f"stage {name}: reusing {', '.join(files)}")
            loaded = [gio.load_results(f) for f in files]
            return gan.merge_sweeps(loaded)
        if name not in stages or cfg is None:
            log(f"stage {name}: skipped (not in --stages and no results file)")
            return None
        t0 = time.perf_counter()
        ckpt = None
        if args.checkpoint_dir:
            Path(args.checkpoint_dir).mkdir(parents=True, exist_ok=True)
            ckpt = Path(args.checkpoint_dir) / f"{name}.ckpt.h5"
        ens = run_stage(name, cfg, out / f"{name}.h5", ckpt)
        timings[name] = time.perf_counter() - t0
        return ens

    main_ens = obtain("main", args.results, cfgs["main"])
    sweep_ens = obtain("sweep", args.sweep_results, cfgs["sweep"])
    sens_cfg = None
    if not args.sensitivity_results and "sensitivity" in stages:
        sweep_resolved = gio.resolve(sweep_ens.config) if sweep_ens is not None else None
        sens_cfg, paired = sensitivity_plan(cfgs["sensitivity"], sweep_resolved,
                                            exp["sensitivity"]["p230_divisor"])
        log("stage sensitivity: baseline = " + ("the sweep's fiducial point (paired seeds)" if paired
            else "a fiducial point run in the same batch"))
    sens_ens = obtain("sensitivity", args.sensitivity_results, sens_cfg)

    if args.no_analysis:
        log(f"done (no analysis) in {time.perf_counter() - t_start:.0f} s")
        return 0
    return report(args, exp, main_ens, sweep_ens, sens_ens, timings, t_start)




if __name__ == "__main__":
    sys.exit(main())

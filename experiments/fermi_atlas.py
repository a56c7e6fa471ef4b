"""The analysis of experiments/fermi_atlas.md from the atlas files of experiments/atlas/.

    ghz-jax atlas experiments/atlas/atlas_R10.toml      # (or --distributed, then ghz-jax merge)
    ghz-jax atlas experiments/atlas/atlas_R10_3d.toml
    ghz-jax atlas experiments/atlas/atlas_R25.toml
    python experiments/fermi_atlas.py figures            # maps of every atlas
    python experiments/fermi_atlas.py boundary --R 10    # optimistix boundary over the R = 10 atlas
    python experiments/fermi_atlas.py root-spread --R 10 --along 2,3,5,6   # its Monte Carlo spread
    python experiments/fermi_atlas.py posterior          # emulator, emcee, predictive check

Each step writes its numbers into experiments/atlas/fermi_atlas_numbers.json (a key per step)
and its figures into experiments/figures/atlas/.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import ghz_jax as gj
from ghz_jax import inference as inf
from ghz_jax.analysis import FermiTests
from ghz_jax.plots import write_atlas_figures

HERE = Path(__file__).resolve().parent
ATLAS = HERE / "atlas"
FIGURES = HERE / "figures" / "atlas"
NUMBERS = ATLAS / "fermi_atlas_numbers.json"


def _record(key: str, value) -> None:
    numbers = json.loads(NUMBERS.read_text()) if NUMBERS.exists() else {}
    numbers[key] = value
    NUMBERS.write_text(json.dumps(numbers, indent=1, default=float) + "\n")


def _setting(ds):
    """Galaxy, resets, space and tests of an atlas file, from its recorded configuration."""
    import tomllib

    r = gj.resolve(tomllib.loads(ds.attrs["config_toml"]))
    free = [tuple(g) for g in json.loads(ds.attrs["free"])]
    space = inf.ParameterSpace(r.tensor, free, json.loads(ds.attrs["lower"]), json.loads(ds.attrs["upper"]))
    return r, space, FermiTests(**json.loads(ds.attrs["tests"]))


def _consistent(ds) -> dict:
    """The consistent points of each test, as lists of log10 τ tuples, and their counts."""
    out = {}
    dims = list(ds["p_global"].dims)
    for name in [v for v in ds.data_vars if v.startswith("consistent_")]:
        flag = ds[name].stack(point=dims)
        pts = flag.where(flag, drop=True)
        out[name] = {"n": int(flag.sum()), "of": int(flag.size),
                     "points": [[round(float(pts["log10_" + d][i]), 3) for d in dims]
                                for i in range(pts.sizes["point"])]}
    return out


def figures(args) -> None:
    """Maps of every atlas file, with the boundary traces recorded for its R (an R = 10
    atlas rebuilt by ``ghz-jax atlas`` gets them back from fermi_atlas_numbers.json)."""
    for path in sorted(ATLAS.glob("atlas_R*.nc")):
        ds, R = inf.open_atlas(path), path.stem.removeprefix("atlas_R")
        if R.isdigit() and any(key.startswith(f"boundary_R{R}_") for key in json.loads(NUMBERS.read_text())):
            ds = _with_boundaries(ds, int(R))
            inf.save_atlas(ds, path)
        written = write_atlas_figures(ds, FIGURES / path.stem)
        _record(f"consistent_{path.stem}", _consistent(ds))
        _record(f"wall_{path.stem}", {"sum_of_process_wall_s": float(ds.attrs["wall_s"])})
        print(path.name, len(written), "files")


def _with_boundaries(ds, R: int):
    """``ds`` with every boundary trace recorded for ``R`` in fermi_atlas_numbers.json as its
    boundary variables (the records are the source; a later record of a τ_310 overrides an
    earlier one): bisection's roots, plain Newton's (``boundary_newton``) and the safeguarded
    Newton's (``boundary_safeguarded``); NaN where a method found no root or was not run."""
    records = [rec for key, rec in json.loads(NUMBERS.read_text()).items()
               if key.startswith(f"boundary_R{R}_")]
    along = np.unique(np.round(np.concatenate([rec["log10_tau_310"] for rec in records]), 9))
    roots = {name: np.full(along.size, np.nan) for name in ("bisection", "newton", "safeguarded")}
    for rec in records:
        at = np.searchsorted(along, np.round(rec["log10_tau_310"], 9))
        ok = rec.get("newton_ok") or [None] * len(at)
        found = {"bisection": rec["bisection"],
                 "safeguarded" if rec.get("safeguard") else "newton":
                     [v if good else None for v, good in zip(rec["newton"], ok)]}
        for name, values in found.items():
            values = np.array([np.nan if v is None else v for v in values], float)
            keep = np.isfinite(values) | (name == "bisection")  # a bisection rerun may find none
            roots[name][at[keep]] = values[keep]
    ds = ds.drop_vars([v for v in ds.data_vars if v.startswith("boundary_")])
    return ds.assign({f"boundary_{name}": ("boundary", v) for name, v in roots.items()}
                     | {"boundary_log10_tau_310": ("boundary", along)})


def _start_points(args):
    """``(ds, r, space, tests, along, theta0)`` of a boundary trace: from the atlas file, or,
    where it is absent (the ``.nc`` files are not committed), from the atlas's TOML with the
    starting points interpolated from that atlas when it was built (recorded in
    fermi_atlas_numbers.json); then only ``--safeguard`` or ``--no-newton`` traces, which
    write nothing to the atlas file, can run."""
    path = ATLAS / f"atlas_R{args.R}.nc"
    if path.exists():
        ds = inf.open_atlas(path)
        r, space, tests = _setting(ds)
        pick = slice(None, None, args.every) if args.along is None else [int(i) for i in args.along.split(",")]
        along = np.asarray(ds["log10_tau_310"].to_numpy()[pick], np.float64)
        # Newton starts where the atlas's mean V/V0 crosses the threshold (interpolated in log10 τ_col).
        v = ds["v_now_mean"].transpose("tau_134_234", "tau_310").to_numpy()[:, pick]
        x = ds["log10_tau_134_234"].to_numpy()
        theta0 = [np.interp(np.log(tests.threshold), np.log(np.maximum(v[::-1, j], 1e-9)), x[::-1])
                  for j in range(v.shape[1])]
        return ds, r, space, tests, along, theta0
    if not (args.safeguard or args.no_newton) or args.along is None:
        raise SystemExit(f"{path} is absent: rebuild it (ghz-jax atlas {path.with_suffix('.toml')}), "
                         "or trace --along given indices with --safeguard or --no-newton")
    # As `ghz-jax atlas` reads it: the quick preset, then the file.
    cfg = gj.io.merge(gj.io.preset_config("quick"), gj.io.load_toml(path.with_suffix(".toml")))
    setup = inf.atlas_setup(gj.resolve(cfg))
    a = setup.resolved.config["atlas"]
    grid = np.linspace(a["lower"][1], a["upper"][1], a["points"][1])
    along = grid[[int(i) for i in args.along.split(",")]]
    recorded = {}
    for key, rec in json.loads(NUMBERS.read_text()).items():
        if key.startswith(f"boundary_R{args.R}_"):
            recorded.update(zip(np.round(rec["log10_tau_310"], 9), rec["atlas_interpolated"]))
    theta0 = [recorded[np.round(a, 9)] for a in along]
    return None, setup.resolved, setup.space, setup.tests, along, theta0


def boundary(args) -> None:
    ds, r, space, tests, along, theta0 = _start_points(args)
    path = ATLAS / f"atlas_R{args.R}.nc"
    keys = inf.keys_for(args.seed, args.runs)
    t0 = time.perf_counter()
    trace = inf.trace_boundary(r.galaxy, r.resets, space, along, threshold=tests.threshold, keys=keys,
                               theta0=theta0, newton=not args.no_newton, ytol=args.ytol, ftol=args.ftol,
                               newton_kernel=gj.RelaxedKernel(fused=True), safeguard=args.safeguard,
                               warm_start=args.warm_start)
    wall = time.perf_counter() - t0
    name = "_bisection" if args.no_newton else "_safeguarded" if args.safeguard else "_newton"
    _record(args.record or f"boundary_R{args.R}" + name, {
        "log10_tau_310": along.tolist(), "newton": trace.newton.tolist(),
        "bisection": trace.bisection.tolist(), "atlas_interpolated": list(map(float, theta0)),
        "newton_steps": [None if r_ is None else r_.steps for r_ in trace.newton_roots],
        "newton_ok": [None if r_ is None else r_.ok for r_ in trace.newton_roots],
        "newton_last_iterate": [None if r_ is None else r_.theta for r_ in trace.newton_roots],
        "bisection_steps": [None if r_ is None else r_.steps for r_ in trace.bisection_roots],
        "wall_s_each": trace.wall_s.tolist(), "wall_s": wall, "runs": args.runs, "seed": args.seed,
        "ytol": args.ytol, "ftol": args.ftol, "safeguard": args.safeguard,
        "newton_kernel": "RelaxedKernel(fused=True)",
        "bisection_kernel": "ClockKernel()"})
    if ds is not None:  # the maps draw every recorded trace
        ds = _with_boundaries(ds, args.R)
        inf.save_atlas(ds, path)
        write_atlas_figures(ds, FIGURES / path.stem)
    print(trace.newton, trace.bisection, wall)


def root_spread(args) -> None:
    """The Monte Carlo spread of a 4-run boundary root: at each recorded bisection root, the
    clock kernel's ⟨V/V0⟩(t_now) over ``--seeds`` sets of ``--runs`` runs (seeds 0, 1, …), and
    its slope in log10 τ_col from seed ``--seed`` at the root ± ``--delta`` dex; the root's
    standard deviation is the objective's over the slope's magnitude."""
    _, r, space, tests, along, _ = _start_points(argparse.Namespace(**{**vars(args), "no_newton": True}))
    roots = {}
    for key, rec in json.loads(NUMBERS.read_text()).items():
        if key.startswith(f"boundary_R{args.R}_"):
            roots.update((round(a, 9), b) for a, b in zip(rec["log10_tau_310"], rec["bisection"])
                         if b is not None and np.isfinite(b))
    out, t0 = [], time.perf_counter()
    for value in along:
        root = roots[round(float(value), 9)]
        hist = inf.history_fn(r.galaxy, r.resets, inf.slice_space(space, float(value)), kernel="clock")

        def v(theta, seed):  # ⟨V/V0⟩(t_now) over the runs of a seed
            return float(np.mean(hist(np.array([theta]), inf.keys_for(seed, args.runs))[1][:, -1, 3])
                         / r.galaxy.geometry.V0)

        sims = [v(root, s) for s in range(args.seeds)]
        ends = [v(root + d, args.seed) for d in (-args.delta, args.delta)]
        slope = (ends[1] - ends[0]) / (2 * args.delta)
        out.append({"log10_tau_310": float(value), "root": root, "v_by_seed": sims,
                    "v_sd": float(np.std(sims, ddof=1)), "slope_per_dex": slope,
                    "root_sd_dex": float(np.std(sims, ddof=1) / abs(slope))})
        print(out[-1], flush=True)
    _record(args.record or f"root_spread_R{args.R}", {"points": out, "runs": args.runs, "seeds": args.seeds,
                                                       "delta_dex": args.delta, "wall_s": time.perf_counter() - t0})


def posterior(args) -> None:
    ds = inf.open_atlas(ATLAS / "atlas_R10_3d.nc")
    r, space, tests = _setting(ds)
    theta, k, n = inf.atlas_counts(ds, "p_joint")
    emu, report = inf.fit_emulator(theta, k, n, space.lower, space.upper, degree=args.degree, max_steps=10000)
    t0 = time.perf_counter()
    post = inf.emulator_posterior(inf.emulator_log_prob([emu], space), space, chains=4, n_walkers=32,
                                  n_steps=args.steps, backend_path=ATLAS / "posterior_chain.h5", seed=0)
    mcmc_s = time.perf_counter() - t0
    sim = inf.PointSimulator(r.galaxy, r.resets, space, runs=args.runs, seed=99, tests=tests)
    draws = post.samples[np.random.default_rng(1).choice(len(post.samples), args.draws, replace=False)]
    t0 = time.perf_counter()
    check = inf.predictive_check(lambda th: (np.array([sim(th)["joint"].sum()]), np.array([float(args.runs)])),
                                 draws, [emu])
    ppc_s = time.perf_counter() - t0
    q = np.percentile(post.samples, [2.5, 16, 50, 84, 97.5], axis=0)
    _record("posterior", {
        "names": list(space.names), "prior": "uniform on the box", "lower": np.asarray(space.lower).tolist(),
        "upper": np.asarray(space.upper).tolist(), "likelihood": "emulated p_joint",
        "fit": {k_: (v_.tolist() if hasattr(v_, "tolist") else v_) for k_, v_ in vars(report).items()
                if k_ != "pearson_residuals"},
        "quantiles_2.5_16_50_84_97.5": q.tolist(), "mean": post.mean.tolist(), "std": post.std.tolist(),
        "r_hat": post.r_hat.tolist(), "ess_bulk": post.ess_bulk.tolist(), "tau_ratio": post.tau_ratio.tolist(),
        "autocorr_time": post.autocorr_time.tolist(), "acceptance": post.acceptance.tolist(),
        "converged": bool(post.converged), "n_steps": post.n_steps, "burn": post.burn, "mcmc_s": mcmc_s,
        "ppc": {"draws": draws.tolist(), "successes": check.successes[:, 0].tolist(),
                "predicted": check.predicted[:, 0].tolist(), "z": check.z[:, 0].tolist(),
                "mean_z": check.mean_z.tolist(), "frac_outliers": check.frac_outliers.tolist(),
                "p_value": check.p_value.tolist(), "runs": args.runs, "seed": 99, "wall_s": ppc_s}})
    _corner(post, space, draws)
    print(q, post.r_hat, post.tau_ratio, check.mean_z, check.p_value)


def _corner(post, space, draws) -> None:
    import corner

    fig = corner.corner(post.samples, labels=list(space.names), quantiles=[0.16, 0.5, 0.84],
                        show_titles=True, range=list(zip(np.asarray(space.lower), np.asarray(space.upper))))
    fig.axes[0].figure.savefig(FIGURES / "posterior_corner.png", dpi=120)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="step", required=True)
    sub.add_parser("figures").set_defaults(func=figures)
    b = sub.add_parser("boundary")
    b.add_argument("--R", type=int, default=10)
    b.add_argument("--every", type=int, default=2, help="every n-th tau_310 of the atlas")
    b.add_argument("--runs", type=int, default=4)
    b.add_argument("--seed", type=int, default=2012)
    b.add_argument("--no-newton", action="store_true")
    b.add_argument("--safeguard", action="store_true",
                   help="Newton steps inside the bisection bracket (SafeguardedNewton)")
    b.add_argument("--warm-start", type=float, default=None, metavar="TC_FRACTION",
                   help="Newton's tangents from the last epoch where no run holds more TCs than "
                   "this fraction of V0 (0: before the first TC, the same derivative; "
                   "inference.quiet_until); default: from t = 0")
    b.add_argument("--ytol", type=float, default=2e-2, help="bracket / step tolerance, dex")
    b.add_argument("--ftol", type=float, default=1.0,
                   help="relative residual tolerance (1: stop on ytol alone; the Monte Carlo "
                   "objective is a staircase)")
    b.add_argument("--along", default=None, help="comma-separated indices of the tau_310 axis")
    b.add_argument("--record", default=None, help="key of fermi_atlas_numbers.json to write "
                   "(default boundary_R<R>_<bisection|newton|safeguarded>)")
    b.set_defaults(func=boundary)
    m = sub.add_parser("root-spread")
    m.add_argument("--R", type=int, default=10)
    m.add_argument("--along", required=True, help="comma-separated indices of the tau_310 axis")
    m.add_argument("--runs", type=int, default=4)
    m.add_argument("--seeds", type=int, default=8, help="independent sets of --runs runs")
    m.add_argument("--seed", type=int, default=2012, help="the seed of the slope (the atlas's)")
    m.add_argument("--delta", type=float, default=0.05, help="half-width of the slope, dex")
    m.add_argument("--record", default=None, help="key of fermi_atlas_numbers.json (default root_spread_R<R>)")
    m.set_defaults(func=root_spread, safeguard=False, every=None)
    q = sub.add_parser("posterior")
    q.add_argument("--degree", type=int, default=3)
    q.add_argument("--steps", type=int, default=4000)
    q.add_argument("--draws", type=int, default=20)
    q.add_argument("--runs", type=int, default=4)
    q.set_defaults(func=posterior)
    args = p.parse_args(argv)
    FIGURES.mkdir(parents=True, exist_ok=True)
    args.func(args)


if __name__ == "__main__":
    main()

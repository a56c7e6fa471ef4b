"""The ``ghz-jax`` command line (the model: docs/model.md; the configuration: :mod:`ghz_jax.io`).

* ``ghz-jax config`` prints the complete resolved configuration as documented TOML;
* ``ghz-jax run`` simulates an ensemble and writes one results file (:mod:`ghz_jax.io`);
* ``ghz-jax run --distributed`` runs one host's block of a multi-host ensemble, and
  ``ghz-jax merge PARTS --out PATH`` joins the parts (docs/model.md §12.1);
* ``ghz-jax atlas [CONFIG.toml]`` computes the Fermi atlas of the ``[atlas]`` grid and writes
  an atlas file (docs/model.md §14); ``--distributed`` splits its points over processes;
* ``ghz-jax plot RESULTS --out DIR`` draws the census and V/V0 figures (docs/model.md §6), or
  the maps of an atlas file;
* ``ghz-jax figures RESULTS --out DIR [--sweep SWEEP] [--sensitivity SENS]`` redraws the
  paper's figures 3–11 (:mod:`ghz_jax.plots`);
* ``ghz-jax movie RESULTS --out galaxy.gif`` animates one run's lattice over its snapshot
  epochs (:func:`ghz_jax.plots.write_movie`);
* ``ghz-jax catalogue RESULTS [--out clusters.nc]`` writes every TC cluster of every snapshot
  as a netCDF table (:func:`ghz_jax.analysis.cluster_catalogue`).

A configuration is layered: the preset (default ``quick``), then ``--config FILE.toml``, then
each ``--set section.key=value``. Any configuration, input or output problem ends the command
with exit status 2 and one line on stderr, before anything is written; anything else is a bug
and ends it with a traceback (exit status 1).
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
from contextlib import contextmanager
from pathlib import Path

from . import io
from .ensemble import n_points, process_share, resume_notice, simulate, use_compilation_cache
from .io import ConfigError
from .model import ParameterError


EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
#: How long a process of a distributed atlas waits for the others before exiting, s (7 days).
_ATLAS_SHUTDOWN_S = 7 * 24 * 3600


class _InputError(Exception):
    """A file or option named on the command line cannot be used (exit status 2)."""


@contextmanager
def _reading(*what):
    """Reading files named on the command line (``what``: their paths, or how they were given):
    a file that cannot be read, is not a results file or does not fit the others is an input
    error naming it, not a bug. A message that already names one of them is kept as it is (so
    that it blames the file it names, not all of them); any other gets the names in front."""
    try:
        yield
    except (OSError, ValueError) as e:
        text, names = _one_line(e), [str(w) for w in what]
        raise _InputError(text if any(n in text for n in names) else f"{' '.join(names)}: {text}") from e


def _one_line(e: BaseException) -> str:
    """An error's message in one line (the lines of a several-problem message joined by ';')."""
    if isinstance(e, ParameterError):
        return "; ".join(e.lines())
    return "; ".join(ln.strip() for ln in str(e).splitlines() if ln.strip()) or type(e).__name__


def _say(message: str) -> None:
    """Print ``message`` on stderr on a line of its own: a progress bar that an interrupt left
    open (tqdm ends its line only when closed, and a Ctrl-C inside its first drawing leaves it
    unclosed) is closed first, so the message does not join its line."""
    from tqdm import tqdm

    for bar in list(getattr(tqdm, "_instances", ())):
        if getattr(bar, "disable", True):
            continue
        try:
            bar.close()
        except (AttributeError, ValueError, OSError):  # a bar interrupted while being built: end its line
            bar.disable = True
            print(file=sys.stderr)
    print(message, file=sys.stderr)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ghz-jax",
        description="Galactic Habitable Zone probabilistic cellular automaton "
        "(Vukotic & Cirkovic 2012) in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"ghz-jax {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    layers = argparse.ArgumentParser(add_help=False)
    layers.add_argument("--preset", choices=list(io.PRESETS), default=io.DEFAULT_PRESET,
                        help="base configuration (default: %(default)s; 'paper' is docs/model.md at "
                        "the paper's resolution and run count)")
    layers.add_argument("--config", metavar="FILE.toml",
                        help="TOML configuration layered over the preset (see `ghz-jax config`)")
    layers.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one key, value in TOML syntax (repeatable), e.g. "
                        "--set run.runs=20 --set run.snapshot_epochs=[9500]")

    p = sub.add_parser("config", parents=[layers], help="print the resolved configuration as TOML",
                       description="Print the complete resolved configuration as TOML, a comment "
                       "above every key; save it, edit it and run it with --config.")
    p.set_defaults(func=_config)

    p = sub.add_parser("run", parents=[layers], help="simulate an ensemble, write a results file",
                       description="Simulate an ensemble of histories and write one HDF5 results "
                       "file (census, V/V0, snapshots, configuration, seed, versions).")
    p.add_argument("--out", metavar="PATH", help="results file (output.path; default ghz_results.h5): "
                   "an existing regular file is replaced atomically; a directory, device or FIFO is refused")
    p.add_argument("--checkpoint", metavar="PATH", help="save the state after every chunk; rerun the same "
                   "command to resume (a damaged or foreign checkpoint is refused); removed once the "
                   "results are saved; a regular file, as for --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not keep compiled programs on disk (default: keep them in "
                   "$GHZ_JAX_CACHE_DIR or ~/.cache/ghz_jax/jax, so a second run starts fast; "
                   "results are the same either way)")
    p.add_argument("--cpu-devices", type=int, default=0, metavar="N",
                   help="JAX CPU devices, each advancing its own runs at the same time (default 0: "
                   "one per available core; ignored on a GPU, when XLA_FLAGS sets a host device "
                   "count, or once JAX has started in this process)")
    _add_distributed(p, "runs")
    p.set_defaults(func=_run)

    _add_atlas_command(sub, layers)

    p = sub.add_parser("merge", help="join the results (or atlas) files of a multi-host launch",
                       description="Join results files of disjoint blocks of runs (the parts of a "
                       "`ghz-jax run --distributed` launch) into one results file, or the parts of a "
                       "`ghz-jax atlas --distributed` launch into one atlas file.")
    p.add_argument("parts", nargs="+", metavar="PART")
    p.add_argument("--out", required=True, metavar="PATH", help="merged results file")
    p.set_defaults(func=_merge)

    _add_figure_commands(sub)
    return _add_output_commands(parser, sub)


# How to record a movie's frames (the same text as ghz_jax.plots.SNAPSHOT_HINT, kept here so
# that building the parser does not import matplotlib).
_SNAPSHOT_HINT = ("record the snapshots with run.snapshot_epochs, e.g. the whole 10 Gyr every "
                  "100 Myr of a quick run: ghz-jax run --set "
                  "\"run.snapshot_epochs=[$(seq -s, 0 100 10000)]\"")


def _add_distributed(p, what: str) -> None:
    p.add_argument("--distributed", action="store_true",
                   help="one process of a multi-host launch: jax.distributed.initialize(), then "
                   f"this process does its block of {what} and writes PATH.partIII-of-NNN; join "
                   "the parts with `ghz-jax merge`")
    p.add_argument("--coordinator", metavar="HOST:PORT",
                   help="with --distributed: the coordinator address (default: auto-detected)")
    p.add_argument("--num-processes", type=int, help="with --distributed: number of processes")
    p.add_argument("--process-id", type=int, help="with --distributed: this process's index")


def _add_atlas_command(sub, layers) -> None:
    p = sub.add_parser("atlas", parents=[layers], help="the Fermi atlas: which timescales fit the silence",
                       description="Simulate a grid of free log-timescales ([atlas] section, see "
                       "`ghz-jax config`) with run.runs runs per point on the configured Galaxy, "
                       "evaluate the Fermi tests of docs/model.md §14 and write a labelled atlas file "
                       "(netCDF-4/HDF5, opens in xarray). Finished points are kept in atlas.work_dir: "
                       "rerun the same command to resume an interrupted atlas.")
    p.add_argument("config_file", nargs="?", metavar="CONFIG.toml",
                   help="TOML configuration (the same as --config)")
    p.add_argument("--out", metavar="PATH", help="atlas file (atlas.path; default ghz_atlas.nc)")
    p.add_argument("--figures", metavar="DIR", help="also draw the atlas maps into DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not keep compiled programs on disk (as for `ghz-jax run`)")
    _add_distributed(p, "atlas points")
    p.set_defaults(func=_atlas)


def _add_figure_commands(sub) -> None:
    """The ``plot`` and ``figures`` subcommands."""
    p = sub.add_parser("plot", help="draw the census and V/V0 figures of a results file",
                       description="Draw the census and V/V0 figures (PNG and PDF).")
    p.add_argument("results", metavar="RESULTS", help="results file written by `ghz-jax run`")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the figures")
    p.set_defaults(func=_plot)

    p = sub.add_parser("figures", help="redraw the paper's figures 3-11 from results files",
                       description="Redraw the figures of Vukotic & Cirkovic (2012) (PNG and PDF): "
                       "figures 3-10 from a main results file, figure 11 (and the spanning-vs-tau "
                       "figure) from a colonization sweep, the P_230 sensitivity figure from its file. "
                       "The cluster catalogue that the per-cluster figures were drawn from (the main "
                       "file at the analysis epoch) is saved as DIR/clusters.nc. "
                       "See ghz_jax.plots and experiments/reproduce_paper.py.")
    p.add_argument("results", metavar="RESULTS", help="main results file (one tensor point, snapshots)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the figures")
    p.add_argument("--sweep", metavar="SWEEP_RESULTS", action="append", default=[],
                   help="results file of a colonization-timescale sweep (repeatable: batches of one "
                   "sweep are merged)")
    p.add_argument("--sensitivity", metavar="SENS_RESULTS", help="results file of the P_230 x 10^0.5 run")
    p.add_argument("--epoch", type=int, default=9500,
                   help="snapshot epoch of figures 4-8, nearest stored one (default: %(default)s)")
    p.add_argument("--dpi", type=int, default=150, help="PNG resolution (default: %(default)s)")
    p.add_argument("--n-boot", type=int, default=200,
                   help="bootstrap resamples of the MLE alpha errors (default: %(default)s)")
    p.set_defaults(func=_figures)


def _add_output_commands(parser: argparse.ArgumentParser, sub) -> argparse.ArgumentParser:
    """Add the ``movie`` and ``catalogue`` subcommands to ``sub``, the subparsers of ``parser``
    (kept apart from :func:`_parser` for its length); returns ``parser``."""
    p = sub.add_parser("movie", help="animate one run's lattice over the snapshot epochs (GIF/MP4)",
                       description="Animate the lattice of one tensor point and run over the saved "
                       "snapshot epochs, one frame per epoch, with the thin-disk age (Gyr) and the "
                       "census M_sigma on each frame. .gif needs nothing more; .mp4 needs ffmpeg "
                       "(pip install imageio-ffmpeg). The frames are the snapshots of the run: "
                       f"{_SNAPSHOT_HINT}.")
    p.add_argument("results", metavar="RESULTS", help="results file written by `ghz-jax run`")
    p.add_argument("--out", required=True, metavar="PATH", help="movie file, .gif or .mp4")
    p.add_argument("--point", type=int, default=0, help="tensor point shown, index (default: %(default)s)")
    p.add_argument("--run", type=int, default=0,
                   help="run shown, index 0..runs-1 in the file (default: %(default)s)")
    p.add_argument("--fps", type=float, default=4.0, help="frames (epochs) per second (default: %(default)s)")
    p.add_argument("--dpi", type=int, default=100, help="frame resolution (default: %(default)s)")
    p.set_defaults(func=_movie)

    p = sub.add_parser("catalogue", help="write every TC cluster of every snapshot as a table",
                       description="Catalogue the TC clusters of every tensor point, run and snapshot "
                       "epoch (size, hull area, filling factor, lengthscale, radial span, centroid; "
                       "docs/model.md §6) into a netCDF-4/HDF5 file with a 'cluster' dimension, "
                       "readable with xarray.open_dataset(path, engine='h5netcdf').")
    p.add_argument("results", metavar="RESULTS", help="results file written by `ghz-jax run`")
    p.add_argument("--out", metavar="PATH",
                   help="catalogue file (default: RESULTS with the suffix .clusters.nc, beside it)")
    p.add_argument("--connectivity", type=int, choices=(4, 8, 6, 26), default=None,
                   help="cluster neighbourhood: 4 or 8 on the plane, 6 or 26 on a 3-D slab "
                        "(default: the model's Moore neighbourhood, 8 or 26)")
    p.add_argument("--min-mass", type=int, default=1, metavar="CELLS",
                   help="smallest cluster catalogued, cells (default: %(default)s)")
    p.set_defaults(func=_catalogue)
    return parser


def _version() -> str:
    import importlib.metadata as md

    try:
        return md.version("ghz_jax")
    except md.PackageNotFoundError:  # run from a source tree that is not installed
        return "unknown (not installed)"


def _layered(args) -> dict:
    cfg = io.preset_config(args.preset)
    if args.config:
        cfg = io.merge(cfg, io.load_toml(args.config))
    return io.apply_overrides(cfg, args.set)


def _config(args) -> int:
    resolved = io.resolve(_layered(args))
    source = f"preset {args.preset!r}" + (f", {args.config}" if args.config else "")
    source += "".join(f", --set {s}" for s in args.set)
    print(io.to_toml(resolved.config, header=f"Resolved from: {source}."), end="")
    return 0


def _use_cpu_devices(n: int):
    """Show JAX ``n`` CPU devices (0: one per available core), so that the runs are split over
    the cores (:func:`ghz_jax.ensemble.run_mesh`): on 2 cores two runs at once gave 1.4× the
    throughput of one (BENCHMARKS.md). Only possible before JAX starts a backend."""
    import jax

    if n < 0:
        raise _InputError(f"--cpu-devices = {n}: must be >= 0 (0: one per available core)")
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    try:
        jax.config.update("jax_num_cpu_devices", n or len(os.sched_getaffinity(0)))
    except RuntimeError:  # JAX is already running in this process (main() called from Python)
        pass


def _run(args) -> int:
    _use_cpu_devices(args.cpu_devices)  # before anything touches a JAX backend
    if not args.no_compile_cache:
        use_compilation_cache()
    flags = {"path": args.out, "checkpoint": args.checkpoint, "progress": False if args.no_progress else None}
    cfg = io.merge(_layered(args), {"output": {k: v for k, v in flags.items() if v is not None}})
    if args.distributed:  # before anything touches a JAX backend
        import jax

        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    resolved = io.resolve(cfg)
    if args.distributed:
        resolved = _process_share(resolved)
    # The memory check first, from the configuration alone: a run too large is refused in one
    # line before any lattice-sized array exists (simulate checks again; it costs milliseconds).
    from .ensemble import check_memory, memory_estimate

    check_memory(memory_estimate(resolved.galaxy, resolved.tensor, resolved.spec, resolved.resets),
                 resolved.memory_limit_bytes)
    out, geo = resolved.output, resolved.galaxy.geometry  # geo.V0 is counted row by row
    points = n_points(resolved.tensor) or 1
    print(f"ghz-jax: {points} tensor point(s) x {resolved.spec.runs} runs, {_steps(resolved.galaxy)}, "
          f"{_box(geo)} lattice (V0 = {geo.V0} cells{_outer(geo)}) -> {out['path']}",
          file=sys.stderr)
    checkpoint = Path(out["checkpoint"]) if out["checkpoint"] else None

    def resuming(path, t_done):  # only once the checkpoint has passed every check
        print(f"ghz-jax: resuming from the checkpoint {path} (t = {t_done} of {resolved.galaxy.t_now})",
              file=sys.stderr)

    try:
        with resume_notice(resuming):
            ensemble = simulate(
                resolved.galaxy, resolved.tensor, resolved.resets, resolved.spec,
                checkpoint=out["checkpoint"], keep_checkpoint=True, progress=out["progress"],
                memory_limit_bytes=resolved.memory_limit_bytes, config=resolved.result_config,
            )
    except KeyboardInterrupt:
        if checkpoint is None:
            hint = "nothing was written; use --checkpoint PATH to make a long run resumable"
        elif checkpoint.exists():
            hint = f"the checkpoint {checkpoint} keeps the completed chunks: rerun the same command to resume"
        else:
            hint = f"no chunk had completed, so there is no checkpoint {checkpoint} yet"
        _say(f"ghz-jax: interrupted; {hint}")
        return EXIT_INTERRUPTED
    ensemble.config = resolved.config  # the record keeps the [output] section too
    try:
        io.save_results(ensemble, out["path"], io.to_toml(resolved.config))
    except OSError as e:
        if checkpoint is None:
            raise
        raise OSError(f"{_one_line(e)}; the checkpoint {checkpoint} keeps the completed run: "
                      "rerun the same command to write the results") from e
    if checkpoint is not None:  # only once the results are durably in place
        checkpoint.unlink(missing_ok=True)
    print(f"wrote {out['path']}")
    labels = io.point_labels(resolved.config, points)
    finals = [("V/V0", ensemble.v_over_v0)] + (
        [("V/V_disk", ensemble.v_over_v_disk)] if ensemble.census_outer is not None else [])
    for name, values in finals:
        for label, v in zip(labels, values[:, :, -1]):
            print(f"final {name} (t = {resolved.galaxy.t_now}, {label}): {v.mean():.4g} ± "
                  f"{v.std():.2g} (mean ± std over {v.size} runs)")
    return 0


def _steps(galaxy) -> str:
    if galaxy.substeps == 1:
        return f"{galaxy.t_now} steps"
    return f"{galaxy.t_now} Myr in {galaxy.n_steps} steps of {galaxy.dt_myr:g} Myr"


def _box(geo) -> str:
    """The box's cells per axis, e.g. ``500 x 500`` or a slab's ``45 x 500 x 500``; on the
    polar lattice its rings and cells, e.g. ``40-ring polar (20106 cells)``."""
    if getattr(geo, "lattice", "cartesian") == "polar":
        return f"{geo.n_rings}-ring polar ({geo.n_cells} cells)"
    return " x ".join(map(str, geo.shape))


def _outer(geo) -> str:
    """``", V_outer = …"`` on a colonizable disk (docs/model.md §16), else nothing."""
    return f", V_outer = {geo.V_outer} beyond the GHZ" if geo.beyond_ghz else ""


def _process_share(resolved):
    """This process's block of runs and its part file (the runs are independent)."""
    import jax

    index, count = jax.process_index(), jax.process_count()
    try:
        spec = process_share(resolved.spec, index, count)
    except ValueError as e:  # the runs do not split evenly over the processes
        raise ConfigError("run.runs", _one_line(e)) from e
    config = copy.deepcopy(resolved.config)
    config["run"].update(runs=spec.runs, first_run=spec.first_run)
    path = Path(resolved.output["path"])
    config["output"]["path"] = str(path.with_name(f"{path.stem}.part{index:03d}-of-{count:03d}{path.suffix}"))
    return io.resolve(config)


def _atlas(args) -> int:
    from .inference import atlas_setup, run_atlas

    if args.config_file:
        if args.config:
            raise _InputError("give the configuration once: CONFIG.toml or --config, not both")
        args.config = args.config_file
    if not args.no_compile_cache:
        use_compilation_cache()
    cfg = _layered(args)
    if args.out:
        cfg = io.merge(cfg, {"atlas": {"path": args.out}})
    index, count = 0, 1
    if args.distributed:  # before anything touches a JAX backend
        import jax

        # Points differ in cost, so one process may finish long before another: it then waits
        # at JAX's shutdown barrier, whose default 5-min timeout killed the slower process of
        # the first R = 10 atlas (its finished points survived in the work directory).
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id,
                                   shutdown_timeout_seconds=_ATLAS_SHUTDOWN_S)
        index, count = jax.process_index(), jax.process_count()
    setup = atlas_setup(io.resolve(cfg))
    r, geo = setup.resolved, setup.resolved.galaxy.geometry
    print(f"ghz-jax atlas: {setup.n_points} points ({' x '.join(map(str, setup.shape))}) x "
          f"{r.spec.runs} runs, {r.galaxy.t_now} steps, {_box(geo)} lattice (V0 = {geo.V0}{_outer(geo)}); "
          f"finished points kept in {setup.work_dir}", file=sys.stderr)
    try:
        path = run_atlas(setup, process_index=index, process_count=count,
                         progress=not args.no_progress and r.output["progress"])
    except KeyboardInterrupt:
        print(f"ghz-jax: interrupted; the finished points are in {setup.work_dir}: rerun the same "
              "command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"wrote {path}")
    if args.figures and count == 1:
        _atlas_figures(path, args.figures)
    return 0


def _atlas_figures(path, out_dir) -> None:
    from .inference import open_atlas
    from .plots import write_atlas_figures

    for p in write_atlas_figures(open_atlas(path), out_dir):
        print(p)


def _is_atlas(path) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("format") == io.ATLAS_FORMAT
    except OSError:
        return False


def _merge(args) -> int:
    if _is_atlas(args.parts[0]):
        from .inference import assemble_atlas, merge_atlas, save_atlas

        with _reading(*args.parts):
            merged = merge_atlas(args.parts)
        save_atlas(assemble_atlas(merged), args.out)
        print(f"wrote {args.out} ({merged.sizes['point']} points from {len(args.parts)} parts)")
        return 0
    with _reading(*args.parts):
        merged = io.merge_results(args.parts)
    io.save_results(merged, args.out, io.to_toml(merged.config))
    print(f"wrote {args.out} ({merged.census.shape[1]} runs from {len(args.parts)} parts)")
    return 0


def _plot(args) -> int:
    from .plots import write_census_figures as write_figures  # matplotlib is loaded only by the command that draws

    if _is_atlas(args.results):
        with _reading(args.results):
            _atlas_figures(args.results, args.out)
        return 0
    with _reading(args.results):
        ens = io.load_results(args.results)
    for path in write_figures(ens, args.out):
        print(path)
    return 0


def _figures(args) -> int:
    from .plots import merge_sweeps, write_paper_figures as write_figures  # matplotlib is loaded only here

    with _reading(args.results):
        main = io.load_results(args.results)
    sweeps = []
    for p in args.sweep:
        with _reading(p):
            sweeps.append(io.load_results(p))
    with _reading("--sweep " + " --sweep ".join(args.sweep)):
        sweep = merge_sweeps(sweeps) if sweeps else None
    sens = None
    if args.sensitivity:
        with _reading(args.sensitivity):
            sens = io.load_results(args.sensitivity)
    for path in write_figures(main, args.out, sweep, sens, epoch=args.epoch, dpi=args.dpi,
                              n_boot=args.n_boot):
        print(path)
    return 0


def _movie(args) -> int:
    from .plots import write_movie  # matplotlib is loaded only by the command that draws

    with _reading(args.results):
        ens = io.load_results(args.results)
    try:
        path = write_movie(ens, args.out, point=args.point, run=args.run, fps=args.fps, dpi=args.dpi)
    except ValueError as e:  # no snapshots, an index out of range, an unknown format, no ffmpeg
        raise _InputError(f"{args.results}: {_one_line(e)}") from e
    print(f"wrote {path} ({len(ens.snapshots)} frames, point {args.point}, run {args.run})")
    return 0


def _catalogue(args) -> int:
    from .analysis import cluster_catalogue, write_catalogue

    with _reading(args.results):
        ens = io.load_results(args.results)
        catalogue = cluster_catalogue(ens, connectivity=args.connectivity, min_mass=args.min_mass)
    out = Path(args.out) if args.out else Path(args.results).with_suffix(".clusters.nc")
    catalogue.attrs["source_results"] = str(args.results)
    write_catalogue(catalogue, out)
    print(f"wrote {out} ({catalogue.sizes['cluster']} clusters, {len(ens.snapshots)} epochs)")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the ``ghz-jax`` command line; returns the exit status.

    Exit status 2 with one line ``ghz-jax: error: ...`` on stderr for bad input: a
    configuration error (:class:`~ghz_jax.io.ConfigError`), bad model values
    (:class:`~ghz_jax.model.ParameterError`), a run too large for the memory
    (``MemoryError``), a file that cannot be read or written (``OSError``) or a named file that
    is not what it should be; 130 when interrupted. Any other exception is a bug: it
    propagates, with its traceback (exit status 1 from the console script).
    """
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, or a usage error argparse has already reported
        return int(e.code or 0)
    try:
        return args.func(args)
    except (ConfigError, ParameterError, _InputError, MemoryError, OSError) as e:
        _say(f"ghz-jax: error: {_one_line(e)}")
        return EXIT_ERROR
    except KeyboardInterrupt:
        _say("ghz-jax: interrupted")
        return EXIT_INTERRUPTED


def console() -> int:
    """The ``ghz-jax`` console script: :func:`main`, then a quick exit. The process ends right
    after, so the collector's final passes over every object JAX and its libraries made are
    skipped (``gc.freeze``): they took 0.3-0.5 s of a 5-s second ``quick`` run, and at exit
    nothing is left to collect (the results file is closed and ``fsync``-ed)."""
    import gc

    status = main()
    gc.freeze()
    return status


if __name__ == "__main__":
    sys.exit(console())

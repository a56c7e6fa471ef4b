"""The bad-input corpus (issue #13): what the command line refuses, and how.

Every case is a bad configuration file (``--config``), a bad ``--set`` override, a bad input
table (``habitability.sfr_csv`` / ``amr_csv``, docs/model.md §4) or a damaged or foreign file
given where a results file (``plot``, ``merge``, ``figures``, ``movie``, ``catalogue``) or a
checkpoint (``run --checkpoint``) is expected (docs/model.md §12). Each must end the command with
exit status 2 and one line on stderr, ``ghz-jax: error: ...``, that names the offending key or
file, with nothing on stdout and nothing written (the working directory is the test's
``tmp_path``, so an output written by default would show too). ``ghz-jax run`` may print its
banner line before it reads a checkpoint; the error line is then the last and only error line.

The commands run in-process (:func:`ghz_jax.cli.main`); every case is refused before any
simulation starts, so the corpus is fast.
"""

from __future__ import annotations

import shutil
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

from ghz_jax import cli
from ghz_jax import io as gio
from ghz_jax.ensemble import Ensemble, versions
from ghz_jax.model import INERT

#: The tiny run every ``run`` case would be if its input were good (as tests/test_cli.py).
TINY = {"grid.cells_per_kpc": "2", "time.t_now": "50", "run.runs": "2",
        "run.snapshot_epochs": "[25,50]", "run.chunk_steps": "25"}
FLAGS = ["--no-progress", "--no-compile-cache"]


@dataclass(frozen=True)
class Case:
    """One bad input: how to make it under ``tmp`` and what the error line must name.

    Attributes:
        id: the test id.
        kind: ``"toml"``, ``"set"``, ``"csv"``, ``"results"`` or ``"checkpoint"``.
        names: strings the error line must contain; ``@TMP`` stands for the test's directory
            and ``@BAD`` for the bad file.
        toml: the configuration file's text (``kind == "toml"``), ``None`` for a missing file.
        sets: ``--set`` overrides.
        table: ``(curve, content)`` of a CSV table: curve ``"sfr"`` or ``"amr"``, content text,
            bytes, ``None`` (missing) or ``"<dir>"`` (a directory).
        command: for a results file or checkpoint: ``"plot"``, ``"merge"``, ``"figures"``,
            ``"sweep"`` (``figures --sweep``), ``"sensitivity"``, ``"movie"``, ``"catalogue"``
            or ``"checkpoint"``; for an override, ``"run"`` (the default, also for the other
            kinds) or ``"atlas"``.
        make: for a results file or checkpoint: the name of the bad file's maker in
            :data:`MAKERS`.
        outputs: whether ``run`` gets ``--out`` (not for the ``[output]`` keys, which it would
            override).
    """

    id: str
    kind: str
    names: tuple[str, ...]
    toml: str | None = None
    sets: tuple[str, ...] = ()
    table: tuple[str, str | bytes | None] | None = None
    command: str = ""
    make: str = ""
    outputs: bool = True


def toml(id: str, text: str | None, *names: str, outputs: bool = True) -> Case:
    return Case(id, "toml", names or ("@TMP/c.toml",), toml=text, outputs=outputs)


def override(id: str, *sets: str, names: tuple[str, ...], command: str = "run") -> Case:
    return Case(id, "set", names, sets=sets, command=command)


def table(id: str, curve: str, content, *why: str) -> Case:
    return Case(id, "csv", (f"habitability.{curve}_csv", "@TMP/t.csv", *why), table=(curve, content))


def results(id: str, command: str, make: str, *why: str) -> Case:
    kind = "checkpoint" if command == "checkpoint" else "results"
    return Case(id, kind, ("@BAD", *why), command=command, make=make)


SFR_HEAD = "# provenance\nage_gyr,sfr\n"
AMR_HEAD = "# provenance\nage_gyr,feh\n"
SWEEP = '[sweep]\nelements = ["P_134"]\n'

CASES = [
    # ------------------------------------------------------------------ configuration files
    toml("missing-file", None, "config file @TMP/c.toml", "cannot read"),
    toml("not-toml", "[run\nruns = 2\n", "config file @TMP/c.toml", "not valid TOML"),
    toml("binary", "\udcff\udcfe binary", "config file @TMP/c.toml"),
    toml("unknown-section", "[nope]\nx = 1\n", "nope", "unknown section"),
    toml("unknown-key", "[grid]\ncells = 3\n", "grid.cells", "unknown key"),
    toml("section-is-a-value", "grid = 3\n", "grid", "expected a table"),
    toml("runs-float", "[run]\nruns = 2.5\n", "run.runs", "integer"),
    toml("runs-bool", "[run]\nruns = true\n", "run.runs"),
    toml("seed-negative", "[run]\nseed = -1\n", "run.seed"),
    toml("kernel-unknown", '[run]\nkernel = "fast"\n', "run.kernel"),
    toml("batching-unknown", '[run]\nbatching = "loop"\n', "run.batching"),
    toml("chunk-steps-zero", "[run]\nchunk_steps = 0\n", "run.chunk_steps"),
    toml("memory-negative", "[run]\nmemory_limit_gb = -1.0\n", "run.memory_limit_gb"),
    toml("epochs-negative", "[run]\nsnapshot_epochs = [-1]\n", "run.snapshot_epochs"),
    toml("epochs-not-a-list", '[run]\nsnapshot_epochs = "9500"\n', "run.snapshot_epochs"),
    toml("cells-string", '[grid]\ncells_per_kpc = "ten"\n', "grid.cells_per_kpc"),
    toml("inner-beyond-outer", "[grid]\nr_inner_kpc = 12.0\n", "grid.r_inner_kpc"),
    toml("inner-negative", "[grid]\nr_inner_kpc = -1.0\n", "grid.r_inner_kpc"),
    toml("outer-inf", "[grid]\nr_outer_kpc = inf\n", "grid.r_outer_kpc"),
    toml("t-now-zero", "[time]\nt_now = 0\n", "time.t_now"),
    toml("t-offset-nan", "[time]\nt_offset_gyr = nan\n", "time.t_offset_gyr"),
    toml("f-hab-above-1", "[habitability]\nf_hab = 1.5\n", "habitability.f_hab"),
    toml("radial-unknown", '[habitability]\nradial = "gaussian"\n', "habitability.radial"),
    toml("scale-length-zero", "[habitability]\nscale_length_kpc = 0.0\n", "habitability.scale_length_kpc"),
    toml("onset-unknown", '[habitability]\nonset = "later"\n', "habitability.onset"),
    toml("sn-rate-negative", "[resets]\nsn_rate = -1e-4\n", "resets.sn_rate"),
    toml("grb-rate-nan", "[resets]\ngrb_rate = nan\n", "resets.grb_rate"),
    toml("correlated-string", '[resets]\ncorrelated = "yes"\n', "resets.correlated"),
    toml("unit-unknown", '[tensor]\nunit = "kyr"\n', "tensor.unit"),
    toml("spread-unknown", '[tensor]\nspread = "always"\n', "tensor.spread"),
    toml("conversion-unknown", '[tensor]\nconversion = "log"\n', "tensor.conversion"),
    toml("waiting-unknown", '[tensor]\nwaiting = "timer"\n', "tensor.waiting"),
    toml("waiting-gamma-narrow", '[tensor]\nwaiting = "gamma"\n[tensor.timescales]\nP_120 = [3e9, 1e7]\n',
         "tensor.timescales.P_120"),
    toml("reset-preset-unknown", '[tensor]\nresets = "all"\n', "tensor.resets"),
    toml("resets-a-number", "[tensor]\nresets = 3\n", "tensor.resets"),
    toml("reset-p-above-1", "[tensor.resets]\nP_105 = 1.5\n", "tensor.resets.P_105"),
    toml("reset-row-sum", "[tensor.resets]\nP_105 = 0.7\nP_125 = 0.7\n", "tensor.resets"),
    toml("reset-not-k5", "[tensor.resets]\nP_104 = 0.5\n", "tensor.resets.P_104"),
    toml("timescale-3-list", "[tensor.timescales]\nP_134 = [1e8, 1e7, 1e6]\n", "tensor.timescales.P_134"),
    toml("timescale-string", '[tensor.timescales]\nP_134 = "1e8"\n', "tensor.timescales.P_134"),
    toml("timescale-table", "[tensor.timescales]\nP_134 = {tau = 1e8}\n", "tensor.timescales.P_134"),
    toml("timescale-sub-step", "[tensor.timescales]\nP_230 = 600.0\n", "tensor.timescales.P_230", "below the step"),
    toml("timescale-diagonal", "[tensor.timescales]\nP_110 = 5e8\n", "tensor.timescales.P_110"),
    toml("timescale-k5", "[tensor.timescales]\nP_135 = 5e8\n", "tensor.timescales.P_135"),
    toml("timescale-bad-name", "[tensor.timescales]\nQ_134 = 5e8\n", "tensor.timescales.Q_134"),
    toml("dtau-negative", "[tensor.timescales]\nP_310 = [2e7, -1.0]\n", "tensor.timescales.P_310"),
    toml("dtau-inf", "[tensor.timescales]\nP_310 = [2e7, inf]\n", "tensor.timescales.P_310"),
    toml("dtau-float32-overflow", "[tensor.timescales]\nP_010 = [1e9, 1e300]\n", "tensor.timescales.P_010",
         "overflows float32"),
    toml("tau-float32-overflow", "[tensor.timescales]\nP_010 = 1e300\n", "tensor.timescales.P_010",
         "overflows float32"),
    toml("timescales-a-list", "[tensor]\ntimescales = [1, 2]\n", "tensor.timescales"),
    toml("sweep-without-tau", SWEEP, "sweep.elements", "sweep.tau"),
    toml("sweep-unknown-element", '[sweep]\nelements = ["P_034"]\ntau = [5e7]\n', "sweep.elements"),
    toml("sweep-element-twice", '[sweep]\nelements = ["P_134", "P_134"]\ntau = [5e7]\n', "sweep.elements"),
    toml("sweep-tau-sub-step", SWEEP + "tau = [500.0]\n", "sweep.tau", "below the step"),
    toml("sweep-tau-negative", SWEEP + "tau = [-1.0]\n", "sweep.tau"),
    toml("sweep-tau-float32-overflow", SWEEP + "tau = [1e300]\n", "sweep.tau", "overflows float32"),
    toml("output-missing-dir", '[output]\npath = "@TMP/no/r.h5"\n', "output.path", outputs=False),
    toml("output-empty", '[output]\npath = ""\n', "output.path", outputs=False),
    toml("checkpoint-is-output", '[output]\npath = "@TMP/r.h5"\ncheckpoint = "@TMP/r.h5"\n',
         "output.checkpoint", outputs=False),
    toml("progress-number", '[output]\npath = "@TMP/r.h5"\nprogress = 2\n', "output.progress", outputs=False),
    toml("atlas-points-not-a-list", "[atlas]\npoints = 3\n", "atlas.points"),
    # ------------------------------------------------------------------ --set overrides
    override("set-no-equals", "grid", names=("--set 'grid'",)),
    override("set-no-key", "=3", names=("--set '=3'",)),
    override("set-unknown-section", "nope.x=1", names=("nope",)),
    override("set-unknown-key", "grid.nope=1", names=("grid.nope",)),
    override("set-into-a-value", "grid.cells_per_kpc.x=1", names=("grid.cells_per_kpc",)),
    override("set-runs-zero", "run.runs=0", names=("run.runs",)),
    override("set-runs-too-many", "run.runs=100001", names=("run.runs",)),
    override("set-seed-too-large", "run.seed=2147483648", names=("run.seed",)),
    override("set-first-run-negative", "run.first_run=-1", names=("run.first_run",)),
    override("set-chunk-steps-too-large", "run.chunk_steps=1000001", names=("run.chunk_steps",)),
    override("set-t-now-too-large", "time.t_now=1000001", names=("time.t_now",)),
    override("set-t-now-float", "time.t_now=2.5", names=("time.t_now",)),
    override("set-box-too-small", "grid.cells_per_kpc=0.05", names=("grid.cells_per_kpc",)),
    override("set-cells-nan", "grid.cells_per_kpc=nan", names=("grid.cells_per_kpc",)),
    override("set-f-hab-negative", "habitability.f_hab=-0.1", names=("habitability.f_hab",)),
    override("set-epochs-float", "run.snapshot_epochs=[25, 25.5]", names=("run.snapshot_epochs",)),
    override("set-kernel-unknown", "run.kernel=bogus", names=("run.kernel",)),
    override("set-memory-inf", "run.memory_limit_gb=inf", names=("run.memory_limit_gb",)),
    override("set-timescales-a-number", "tensor.timescales=5", names=("tensor.timescales",)),
    override("set-tau-nan", "tensor.timescales.P_234=nan", names=("tensor.timescales.P_234",)),
    override("set-tau-sub-step", "tensor.timescales.P_010=[1e-300, 0]", names=("tensor.timescales.P_010",)),
    override("set-tau-sub-step-gyr", "tensor.unit=Gyr", "tensor.timescales.P_010=1e-4",
             names=("tensor.timescales.P_010", "Gyr")),
    override("set-tau-float32-overflow", "tensor.timescales.P_120=1e45",
             names=("tensor.timescales.P_120", "overflows float32")),
    override("set-dtau-float32-overflow", "tensor.timescales.P_120=[3e9, 1e300]",
             names=("tensor.timescales.P_120", "overflows float32")),
    override("set-reset-negative", "tensor.resets.P_105=-0.5", names=("tensor.resets.P_105",)),
    override("set-sweep-tau-alone", "sweep.tau=[5e7]", names=("sweep.elements", "sweep.tau")),
    override("set-sweep-tau-float32-overflow", "sweep.elements=['P_134']", "sweep.tau=[1e45]",
             names=("sweep.tau", "overflows float32")),
    override("atlas-lower-too-short", "atlas.lower=[7.0]", names=("atlas.lower",), command="atlas"),
    override("atlas-points-zero", "atlas.points=[0, 3]", names=("atlas.points",), command="atlas"),
    override("atlas-threshold-zero", "atlas.threshold=0.0", names=("atlas.threshold",), command="atlas"),
    override("atlas-bounds-crossed", "atlas.upper=[6.5, 8.5]", names=("atlas.lower",), command="atlas"),
    override("atlas-tied-twice", "atlas.free=['P_134=P_134', 'P_310']", names=("atlas.free",),
             command="atlas"),
    override("atlas-sun-outside", "atlas.r_sun_kpc=20.0", names=("atlas.r_sun_kpc",), command="atlas"),
    override("atlas-no-work-dir", "atlas.work_dir=@TMP/no/points", names=("atlas.work_dir",),
             command="atlas"),
    # ------------------------------------------------------------------ CSV tables
    table("sfr-missing", "sfr", None, "cannot read"),
    table("sfr-directory", "sfr", "<dir>", "cannot read"),
    table("sfr-binary", "sfr", b"\xff\xfe\x00binary", "not a text file"),
    table("sfr-empty", "sfr", "", "header"),
    table("sfr-comments-only", "sfr", "# provenance\n# more\n", "header"),
    table("sfr-bad-header", "sfr", "age,sfr\n0,1\n1,1\n", "header"),
    table("sfr-header-only", "sfr", SFR_HEAD, "2 rows"),
    table("sfr-one-row", "sfr", SFR_HEAD + "0,1\n", "2 rows"),
    table("sfr-three-columns", "sfr", SFR_HEAD + "0,1\n1,2,3\n", "data row 2"),
    table("sfr-not-a-number", "sfr", SFR_HEAD + "0,1\n1,abc\n", "data row 2"),
    table("sfr-nan", "sfr", SFR_HEAD + "0,1\n1,nan\n", "not finite"),
    table("sfr-age-inf", "sfr", SFR_HEAD + "0,1\ninf,1\n", "not finite"),
    table("sfr-age-negative", "sfr", SFR_HEAD + "-1,1\n1,1\n", ">= 0"),
    table("sfr-ages-decreasing", "sfr", SFR_HEAD + "0,1\n5,1\n3,1\n", "increasing"),
    table("sfr-age-twice", "sfr", SFR_HEAD + "0,1\n1,1\n1,2\n", "increasing"),
    table("sfr-negative", "sfr", SFR_HEAD + "0,1\n1,-1\n", ">= 0"),
    table("sfr-zero-today", "sfr", SFR_HEAD + "0,0\n1,1\n20,1\n", "SFR at lookback age 0"),
    table("sfr-sum-overflows", "sfr", SFR_HEAD + "0,1e308\n20,1e308\n", "sums to inf"),
    table("sfr-ratio-overflows-float32", "sfr", SFR_HEAD + "0,1e-300\n0.01,1\n20,1\n", "float32"),
    table("amr-missing", "amr", None, "cannot read"),
    table("amr-three-columns", "amr", AMR_HEAD + "0,0\n1,0,0\n", "data row 2"),
    table("amr-nan", "amr", AMR_HEAD + "0,0\n1,nan\n", "not finite"),
    table("amr-no-planets", "amr", AMR_HEAD + "0,-2\n20,-2\n", "planet formation rate"),
    # ------------------------------------------------------------------ results files
    results("plot-text", "plot", "text", "not a ghz_jax results file"),
    results("plot-empty", "plot", "empty", "not a ghz_jax results file"),
    results("plot-truncated", "plot", "truncated", "not a ghz_jax results file"),
    results("plot-no-format", "plot", "no_format", "format attribute None"),
    results("plot-foreign-format", "plot", "foreign", "'netcdf-other'"),
    results("plot-checkpoint", "plot", "checkpoint", "'ghz_jax-checkpoint-3'"),
    results("plot-hollow", "plot", "hollow", "damaged", "census"),
    results("plot-no-census", "plot", "no_census", "damaged", "census"),
    results("plot-no-config", "plot", "no_config", "damaged", "config_json"),
    results("plot-config-not-json", "plot", "bad_json", "damaged", "JSON"),
    results("plot-hollow-atlas", "plot", "hollow_atlas", "p_global"),
    results("plot-directory", "plot", "directory"),
    results("plot-missing", "plot", "missing"),
    results("merge-text", "merge", "text", "not a ghz_jax results file"),
    results("merge-foreign-format", "merge", "foreign", "'netcdf-other'"),
    results("merge-hollow", "merge", "hollow", "damaged"),
    results("merge-missing", "merge", "missing"),
    results("figures-truncated", "figures", "truncated", "not a ghz_jax results file"),
    results("figures-sweep-no-config", "sweep", "no_config", "damaged"),
    results("figures-sensitivity-foreign", "sensitivity", "foreign", "'netcdf-other'"),
    results("movie-no-census", "movie", "no_census", "damaged"),
    results("catalogue-text", "catalogue", "text", "not a ghz_jax results file"),
    results("catalogue-hollow", "catalogue", "hollow", "damaged"),
    # ------------------------------------------------------------------ checkpoints
    results("checkpoint-empty", "checkpoint", "empty", "cannot be read"),
    results("checkpoint-no-format", "checkpoint", "no_format", "not a ghz_jax checkpoint"),
    results("checkpoint-foreign-format", "checkpoint", "foreign", "not a ghz_jax checkpoint"),
    results("checkpoint-hollow-atlas", "checkpoint", "hollow_atlas", "not a ghz_jax checkpoint"),
    results("checkpoint-no-fingerprint", "checkpoint", "checkpoint", "not a ghz_jax checkpoint"),
    results("checkpoint-other-config", "checkpoint", "other_checkpoint", "different configuration"),
]


# ----------------------------------------------------------------------------- bad files
def _copy(good: Path, bad: Path, edit) -> None:
    shutil.copy(good, bad)
    with h5py.File(bad, "r+") as f:
        edit(f)


def _attrs(bad: Path, **attrs) -> None:
    with h5py.File(bad, "w") as f:
        f.attrs.update(attrs)


#: Makers of the bad results files and checkpoints: ``(good results file, bad path) → None``.
MAKERS = {
    "text": lambda good, bad: bad.write_text("not a results file\n"),
    "empty": lambda good, bad: bad.write_bytes(b""),
    "truncated": lambda good, bad: bad.write_bytes(good.read_bytes()[: good.stat().st_size // 2]),
    "no_format": lambda good, bad: _attrs(bad),
    "foreign": lambda good, bad: _attrs(bad, format="netcdf-other"),
    "checkpoint": lambda good, bad: _attrs(bad, format="ghz_jax-checkpoint-3"),
    "other_checkpoint": lambda good, bad: _attrs(bad, format="ghz_jax-checkpoint-3", fingerprint="{}",
                                                 sha256="0" * 64, t_done=0),
    "hollow": lambda good, bad: _attrs(bad, format=gio.FORMAT),
    "hollow_atlas": lambda good, bad: _attrs(bad, format=gio.ATLAS_FORMAT),
    "no_census": lambda good, bad: _copy(good, bad, lambda f: f.__delitem__("census")),
    "no_config": lambda good, bad: _copy(good, bad, lambda f: f.attrs.__delitem__("config_json")),
    "bad_json": lambda good, bad: _copy(good, bad, lambda f: f.attrs.__setitem__("config_json", "{")),
    "directory": lambda good, bad: bad.mkdir(),
    "missing": lambda good, bad: None,
}


@pytest.fixture(scope="module")
def good_results(tmp_path_factory) -> Path:
    """A good results file of the tiny configuration (synthetic: no simulation)."""
    resolved = gio.resolve(gio.apply_overrides({}, [f"{k}={v}" for k, v in TINY.items()]))
    geometry = resolved.galaxy.geometry
    rng = np.random.default_rng(0)
    census = rng.multinomial(geometry.V0, [0.4, 0.3, 0.2, 0.1], size=(1, 2, 51)).astype(np.int32)
    lattice = np.where(geometry.active, rng.integers(0, 4, (1, 2) + geometry.shape), INERT).astype(np.uint8)
    tc_age = np.where(lattice == 3, 1, -1).astype(np.int16)
    snapshots = {e: {"lattice": lattice, "tc_age": tc_age} for e in (25, 50)}
    ensemble = Ensemble(census, snapshots, geometry.V0, resolved.config, {"seed": 0, "versions": versions()})
    return gio.save_results(ensemble, tmp_path_factory.mktemp("good") / "good.h5")


def _argv(case: Case, tmp: Path, good: Path) -> list[str]:
    """Make the case's bad input under ``tmp``; the command line that is given it."""
    if case.kind in ("results", "checkpoint"):
        bad = tmp / "bad.h5"
        MAKERS[case.make](good, bad)
        out = {"plot": ["--out", str(tmp / "figs")], "figures": ["--out", str(tmp / "figs")],
               "movie": ["--out", str(tmp / "m.gif")], "catalogue": [], "merge": ["--out", str(tmp / "m.h5")]}
        return {
            "plot": ["plot", str(bad), *out["plot"]],
            "merge": ["merge", str(good), str(bad), *out["merge"]],
            "figures": ["figures", str(bad), *out["figures"]],
            "sweep": ["figures", str(good), "--sweep", str(bad), *out["figures"]],
            "sensitivity": ["figures", str(good), "--sensitivity", str(bad), *out["figures"]],
            "movie": ["movie", str(bad), *out["movie"]],
            "catalogue": ["catalogue", str(bad)],
            "checkpoint": ["run", *_sets(TINY), "--out", str(tmp / "r.h5"), "--checkpoint", str(bad), *FLAGS],
        }[case.command]
    sets = [s.replace("@TMP", str(tmp)) for s in case.sets]
    touched: set[str] = {s.partition("=")[0] for s in sets}
    argv = ["run" if case.command in ("", "run") else case.command]
    if case.kind == "toml":
        path = tmp / "c.toml"
        if case.toml is not None:
            text = case.toml.replace("@TMP", str(tmp))
            path.write_bytes(text.encode("utf-8", "surrogateescape"))
            touched |= {".".join(filter(None, (section, line.split("=")[0].strip())))
                        for section, line in _lines(text)}
        argv += ["--config", str(path)]
    if case.kind == "csv":
        curve, content = case.table
        path = tmp / "t.csv"
        if content == "<dir>":
            path.mkdir()
        elif isinstance(content, bytes):
            path.write_bytes(content)
        elif content is not None:
            path.write_text(content)
        argv += ["--set", f"habitability.{curve}_csv={path}"]
    argv += _sets({k: v for k, v in TINY.items()
                   if not any(k == t or k.startswith(t + ".") for t in touched)})
    argv += [a for s in sets for a in ("--set", s)]
    if case.outputs:
        argv += ["--out", str(tmp / ("a.nc" if case.command == "atlas" else "r.h5"))]
    # --no-progress would override output.progress
    return argv + [f for f in FLAGS if f != "--no-progress" or "output.progress" not in touched]


def _sets(values: dict) -> list[str]:
    return [a for k, v in values.items() for a in ("--set", f"{k}={v}")]


def _lines(text: str):
    """``(section, line)`` of each ``key = value`` line of a TOML text."""
    section = ""
    for line in text.splitlines():
        if line.startswith("["):
            section = line.strip("[]")
        elif "=" in line:
            yield section, line


def _files(tmp: Path) -> dict[str, tuple]:
    """Every path under ``tmp`` with its size and modification time (what writing changes)."""
    return {str(p.relative_to(tmp)): (p.is_dir(), p.lstat().st_size, p.lstat().st_mtime_ns)
            for p in sorted(tmp.rglob("*"))}


def test_the_corpus_covers_every_kind():
    kinds = Counter(c.kind for c in CASES)
    assert len(CASES) >= 60 and len({c.id for c in CASES}) == len(CASES)
    assert set(kinds) == {"toml", "set", "csv", "results", "checkpoint"}


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_a_bad_input_exits_2_with_one_line_naming_it(case, tmp_path, capsys, monkeypatch, good_results):
    monkeypatch.chdir(tmp_path)  # a default output (ghz_results.h5, RESULTS.clusters.nc) would land here
    argv = _argv(case, tmp_path, good_results)
    before = _files(tmp_path)
    code = cli.main(argv)
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert code == 2, err
    assert out == "" and "Traceback" not in err
    errors = [ln for ln in lines if ln.startswith("ghz-jax: error: ")]
    assert len(errors) == 1 and errors[0] == lines[-1], err
    if case.kind != "checkpoint":  # run's banner comes before a checkpoint is read
        assert len(lines) == 1, err
    for name in case.names:
        name = name.replace("@TMP", str(tmp_path)).replace("@BAD", str(tmp_path / "bad.h5"))
        assert name in lines[-1], (name, lines[-1])
    assert _files(tmp_path) == before, "the refused command wrote something"

"""The ghz-jax command line (ghz_jax.cli): config, run, plot, errors, checkpoints."""

import contextlib
import io
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest

from ghz_jax import cli
from ghz_jax.ensemble import _driver as simulation
from ghz_jax import io as gio
from ghz_jax import io as config

SETS = ["grid.cells_per_kpc=2", "time.t_now=50", "run.runs=2", "run.snapshot_epochs=[25,50]",
        "run.chunk_steps=25"]
TINY = [a for s in SETS for a in ("--set", s)]


def run_cli(capsys, *argv):
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny `ghz-jax run` with a checkpoint, in a fresh working directory, default --out:
    ``(exit code, working directory, stdout, stderr)``."""
    cwd = tmp_path_factory.mktemp("run")
    mp = pytest.MonkeyPatch()
    mp.chdir(cwd)
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = cli.main(["run", *TINY, "--checkpoint", "ck.h5", "--no-progress"])
    finally:
        mp.undo()
    return code, cwd, out.getvalue(), err.getvalue()


# ----------------------------------------------------------------------------- config
def test_config_prints_toml_that_resolves_to_itself(capsys):
    code, out, err = run_cli(capsys, "config")
    assert code == 0 and err == ""
    assert config.resolve(tomllib.loads(out)).config == config.default_config("quick")
    keys = [ln for ln in out.splitlines() if ln and not ln.startswith(("#", "["))]
    lines = out.splitlines()
    assert all(lines[lines.index(k) - 1].startswith("# ") for k in keys)


def test_config_presets_and_overrides(capsys):
    code, out, _ = run_cli(capsys, "config", "--preset", "paper")
    cfg = tomllib.loads(out)
    assert code == 0
    assert (cfg["grid"]["cells_per_kpc"], cfg["run"]["runs"], cfg["time"]["t_now"]) == (100, 10, 10_000)
    code, out, _ = run_cli(capsys, "config", "--preset", "paper", "--set", "run.runs=3")
    assert tomllib.loads(out)["run"]["runs"] == 3


def test_config_file_layers_over_the_preset(capsys, tmp_path):
    path = tmp_path / "my.toml"
    path.write_text("[run]\nruns = 7\n[tensor.timescales]\nP_034 = [1.1e8, 1e7]\n")
    code, out, _ = run_cli(capsys, "config", "--config", str(path), "--set", "run.seed=4")
    cfg = tomllib.loads(out)
    assert code == 0
    assert (cfg["run"]["runs"], cfg["run"]["seed"], cfg["grid"]["cells_per_kpc"]) == (7, 4, 10)
    assert cfg["tensor"]["timescales"]["P_034"] == [1.1e8, 1e7]
    assert cfg["tensor"]["timescales"]["P_010"] == [1e9, 1e9]


def test_console_script_prints_the_config():
    exe = shutil.which("ghz-jax")
    if exe is None:
        pytest.skip("the ghz-jax console script is not installed (pip install -e .)")
    proc = subprocess.run([exe, "config"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert tomllib.loads(proc.stdout) == config.default_config("quick")


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("bad, key", [
    ("grid.nope=1", "grid.nope"),
    ("run.runs=0", "run.runs"),
    ("grid.cells_per_kpc=-1", "grid.cells_per_kpc"),
    ("tensor.timescales.P_120=[-1,0]", "tensor.timescales.P_120"),
    ("tensor.spread=bogus", "tensor.spread"),
    ("run.snapshot_epochs=[9500]", "run.snapshot_epochs"),
])
def test_bad_values_exit_2_with_one_line_and_no_output(capsys, tmp_path, bad, key):
    out = tmp_path / "r.h5"
    code, stdout, err = run_cli(capsys, "run", *TINY, "--set", bad, "--out", str(out), "--no-progress")
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("ghz-jax: error: ") and key in err
    assert "Traceback" not in err and stdout == ""
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("content", [None, "[run\nruns = 2\n", b"\xff\xfe binary"])
def test_unreadable_config_file_exits_2(capsys, tmp_path, content):
    path = tmp_path / "c.toml"
    if isinstance(content, str):
        path.write_text(content)
    elif content is not None:
        path.write_bytes(content)
    code, _, err = run_cli(capsys, "run", "--config", str(path), "--out", str(tmp_path / "r.h5"))
    assert code == 2 and err.count("\n") == 1
    assert f"config file {path}" in err
    assert not (tmp_path / "r.h5").exists()


def test_malformed_csv_exits_2(capsys, tmp_path):
    csv = tmp_path / "sfr.csv"
    csv.write_text("# provenance\nage_gyr,sfr\n0,1\n1,2,3\n")
    code, _, err = run_cli(capsys, "run", *TINY, "--set", f"habitability.sfr_csv={csv}",
                           "--out", str(tmp_path / "r.h5"))
    assert code == 2 and err.count("\n") == 1
    assert "habitability.sfr_csv" in err and "data row 2" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sfr.csv"]


def test_plot_of_a_file_that_is_not_results_exits_2(capsys, tmp_path):
    bad = tmp_path / "x.h5"
    bad.write_text("nope")
    code, _, err = run_cli(capsys, "plot", str(bad), "--out", str(tmp_path / "figs"))
    assert code == 2 and "not a ghz_jax results file" in err and err.count("\n") == 1
    code, _, err = run_cli(capsys, "plot", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "figs"))
    assert code == 2 and err.startswith("ghz-jax: error: ") and "missing.h5" in err and err.count("\n") == 1


def test_a_run_too_large_for_the_memory_exits_2(capsys, tmp_path, monkeypatch):
    def too_large(*args, **kwargs):  # what the memory check raises (ghz_jax.ensemble._memory)
        raise MemoryError("this run needs about 9.00 GiB (...) but 1.00 GiB is available: reduce run.runs")

    monkeypatch.setattr(cli, "simulate", too_large)
    code, stdout, err = run_cli(capsys, "run", *TINY, "--out", str(tmp_path / "r.h5"))
    assert code == 2 and stdout == "" and "Traceback" not in err
    errors = [ln for ln in err.splitlines() if ln.startswith("ghz-jax: error: ")]
    assert errors == [err.splitlines()[-1]] and "this run needs about 9.00 GiB" in errors[0]
    assert list(tmp_path.iterdir()) == []


def test_negative_cpu_devices_exits_2(capsys, tmp_path):
    code, _, err = run_cli(capsys, "run", *TINY, "--cpu-devices", "-1", "--out", str(tmp_path / "r.h5"))
    assert code == 2 and err == "ghz-jax: error: --cpu-devices = -1: must be >= 0 (0: one per available core)\n"


# ----------------------------------------------------------------------------- bugs
@pytest.mark.parametrize("exc", [RuntimeError("boom"), ValueError("a shape bug deep inside"),
                                 TypeError("wrong type")])
def test_an_unexpected_exception_in_a_command_propagates(capsys, monkeypatch, tmp_path, exc):
    """A bug (anything but bad input) is not reported as bad input: no exit status 2, no
    one-line message; the exception escapes main() with its traceback."""

    def broken(*args, **kwargs):
        raise exc

    monkeypatch.setattr(cli, "simulate", broken)
    with pytest.raises(type(exc), match=str(exc)):
        cli.main(["run", *TINY, "--out", str(tmp_path / "r.h5"), "--no-progress"])
    assert "ghz-jax: error" not in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


BUGGY = '''
import sys
from ghz_jax import cli


def broken(*args, **kwargs):
    raise ValueError("a shape bug deep inside")


cli.io.resolve = broken
sys.exit(cli.main(["config"]))
'''


def test_a_bug_exits_1_with_a_traceback():
    root = Path(cli.__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", BUGGY], capture_output=True, text=True, timeout=300, cwd=root)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback (most recent call last)" in proc.stderr
    assert "ValueError: a shape bug deep inside" in proc.stderr and "ghz-jax: error" not in proc.stderr


# ----------------------------------------------------------------------------- run and plot
def test_run_writes_a_complete_results_file(tiny_run, capsys):
    code, cwd, _, _ = tiny_run
    assert code == 0
    path = cwd / "ghz_results.h5"  # the default output path, in the working directory
    assert sorted(p.name for p in cwd.iterdir()) == ["ghz_results.h5"]  # checkpoint removed
    with h5py.File(path, "r") as f:
        census = f["census"][...]
        assert census.shape == (1, 2, 51, 4)
        np.testing.assert_array_equal(census.sum(-1), f.attrs["V0"])
        assert f.attrs["V0"] == 816
        cfg = tomllib.loads(f.attrs["config_toml"])
        assert cfg["time"]["t_now"] == 50 and cfg["output"]["checkpoint"] == "ck.h5"
        assert f.attrs["seed"] == 0
        assert "jax" in f.attrs["versions_json"]
        assert list(f["epoch"][...]) == [25, 50] and f["lattice"].shape == (1, 2, 2, 40, 40)
    ens = gio.load_results(path)
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(ens.census, f["census"][...])
        np.testing.assert_array_equal(ens.snapshots[50]["lattice"], f["lattice"][:, :, 1])
    assert ens.config == config.resolve(tomllib.loads(ens.metadata["config_toml"])).config


def test_a_panspermia_run_records_its_weights_and_reruns_from_its_own_config(capsys, tmp_path):
    """``--set tensor.panspermia=true`` with a weight table: the results file's configuration
    carries both, and rerunning from it gives the same census bit for bit."""
    sets = [*TINY, "--set", "tensor.panspermia=true", "--set",
            "weights.elements.P_013=[[6.0, 2.0], [10.0, 0.5]]", "--no-progress", "--no-compile-cache"]
    first, again = tmp_path / "a.h5", tmp_path / "b.h5"
    assert run_cli(capsys, "run", *sets, "--out", str(first))[0] == 0
    ens = gio.load_results(first)
    cfg = tomllib.loads(ens.metadata["config_toml"])
    assert cfg["tensor"]["panspermia"] is True and cfg["tensor"]["timescales"]["P_012"] == [1e9, 0.0]
    assert cfg["weights"]["elements"]["P_013"] == [[6.0, 2.0], [10.0, 0.5]]
    (tmp_path / "again.toml").write_text(ens.metadata["config_toml"])
    code = run_cli(capsys, "run", "--config", str(tmp_path / "again.toml"), "--out", str(again),
                   "--no-progress", "--no-compile-cache")[0]
    assert code == 0
    np.testing.assert_array_equal(gio.load_results(again).census, ens.census)


def test_a_disk_run_reports_both_volumes_and_reruns_from_its_own_config(capsys, tmp_path):
    """``--set grid.beyond_ghz=true`` (docs/model.md §16): the command names the outer cells
    and prints V/V_disk beside V/V0; its file's configuration reruns to the same censuses."""
    sets = [*TINY, "--set", "grid.beyond_ghz=true", "--no-progress", "--no-compile-cache"]
    first, again = tmp_path / "a.h5", tmp_path / "b.h5"
    code, stdout, stderr = run_cli(capsys, "run", *sets, "--out", str(first))
    assert code == 0 and "60 x 60 lattice (V0 = 816 cells, V_outer = 1960 beyond the GHZ)" in stderr
    assert [ln.split(" (")[0] for ln in stdout.splitlines()[1:]] == ["final V/V0", "final V/V_disk"]
    ens = gio.load_results(first)
    (tmp_path / "again.toml").write_text(ens.metadata["config_toml"])
    assert run_cli(capsys, "run", "--config", str(tmp_path / "again.toml"), "--out", str(again),
                   "--no-progress", "--no-compile-cache")[0] == 0
    rerun = gio.load_results(again)
    np.testing.assert_array_equal(rerun.census, ens.census)
    np.testing.assert_array_equal(rerun.census_outer, ens.census_outer)


def test_run_prints_where_it_wrote_and_a_summary(tiny_run):
    code, _, stdout, stderr = tiny_run
    assert code == 0
    lines = stdout.splitlines()
    assert lines[0] == "wrote ghz_results.h5"
    assert lines[1].startswith("final V/V0 (t = 50, fiducial (Table 2)): 0 ± 0 (mean ± std over 2 runs)")
    assert len(lines) == 2
    assert "1 tensor point(s) x 2 runs, 50 steps, 40 x 40 lattice (V0 = 816 cells)" in stderr


def test_plot_writes_png_and_pdf(tiny_run, capsys, tmp_path):
    cwd = tiny_run[1]
    code, stdout, _ = run_cli(capsys, "plot", str(cwd / "ghz_results.h5"), "--out", str(tmp_path / "figs"))
    assert code == 0
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == ["census.pdf", "census.png", "v_over_v0.pdf", "v_over_v0.png"]
    assert stdout.split() == [str(tmp_path / "figs" / n) for n in
                              ("census.png", "census.pdf", "v_over_v0.png", "v_over_v0.pdf")]
    assert (tmp_path / "figs" / "census.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "figs" / "census.pdf").read_bytes()[:4] == b"%PDF"


def test_interrupted_sweep_resumes_from_its_checkpoint(tiny_run, capsys, tmp_path, monkeypatch):
    """Ctrl-C after the first chunk keeps the checkpoint (exit 130, no results file); the same
    command then resumes and completes, one tensor point per sweep.tau."""
    argv = ["run", *TINY, "--set", "sweep.elements=['P_010']", "--set", "sweep.tau=[1e9, 1e7]",
            "--out", str(tmp_path / "sweep.h5"), "--checkpoint", str(tmp_path / "ck.h5"), "--no-progress"]
    save = simulation._save_checkpoint

    def save_then_interrupt(*args, **kwargs):
        save(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(simulation, "_save_checkpoint", save_then_interrupt)
    code, _, err = run_cli(capsys, *argv)
    assert code == 130
    assert "interrupted" in err and str(tmp_path / "ck.h5") in err and "resume" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.h5"]

    monkeypatch.setattr(simulation, "_save_checkpoint", save)
    code, stdout, err = run_cli(capsys, *argv)
    assert code == 0 and f"resuming from the checkpoint {tmp_path / 'ck.h5'}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.h5"]
    assert stdout.count("final V/V0") == 2 and "τ_010 = 10 Myr" in stdout
    ens = gio.load_results(tmp_path / "sweep.h5")
    assert ens.census.shape == (2, 2, 51, 4)
    # Point 0 is the fiducial tensor: with common random numbers it is the tiny run exactly.
    np.testing.assert_array_equal(ens.census[0], gio.load_results(tiny_run[1] / "ghz_results.h5").census[0])
    assert ens.census[1, :, -1, 0].sum() < ens.census[0, :, -1, 0].sum()  # faster biogenesis


def test_interrupt_without_checkpoint_says_so(capsys, tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "simulate", interrupted)
    code, _, err = run_cli(capsys, "run", *TINY, "--out", str(tmp_path / "r.h5"))
    assert code == 130 and "nothing was written" in err and "--checkpoint" in err
    assert list(tmp_path.iterdir()) == []


def test_version(capsys):
    import importlib.metadata as md

    code, out, _ = run_cli(capsys, "--version")
    assert code == 0 and out.strip() == f"ghz-jax {md.version('ghz_jax')}"


# ----------------------------------------------------------------------------- reliability (issue #13)
def _one_error(err):
    """The single ``ghz-jax: error: ...`` line of a refused command (it is the last line)."""
    errors = [ln for ln in err.splitlines() if ln.startswith("ghz-jax: error: ")]
    assert len(errors) == 1 and errors[0] == err.splitlines()[-1] and "Traceback" not in err
    return errors[0]


def _failed_save(capsys, tmp_path, monkeypatch):
    """A run whose final results write fails (OSError): exit 2, the checkpoint kept. Returns
    ``(argv, checkpoint)``."""
    ck = tmp_path / "ck.h5"
    argv = ["run", *TINY, "--out", str(tmp_path / "r.h5"), "--checkpoint", str(ck), "--no-progress"]

    def disk_full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as m:
        m.setattr(gio, "save_results", disk_full)
        code, stdout, err = run_cli(capsys, *argv)
    assert code == 2 and stdout == ""
    line = _one_error(err)
    assert "No space left on device" in line and str(ck) in line and "rerun" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.h5"]  # the checkpoint survives
    return argv, ck


def test_checkpoint_survives_a_failed_results_write_and_resumes(tiny_run, capsys, tmp_path, monkeypatch):
    argv, ck = _failed_save(capsys, tmp_path, monkeypatch)
    code, stdout, err = run_cli(capsys, *argv)
    assert code == 0 and f"resuming from the checkpoint {ck}" in err and stdout.startswith("wrote ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5"]  # removed after the save
    ens = gio.load_results(tmp_path / "r.h5")
    ref = gio.load_results(tiny_run[1] / "ghz_results.h5")
    np.testing.assert_array_equal(ens.census, ref.census)
    for e in ref.snapshots:
        np.testing.assert_array_equal(ens.snapshots[e]["lattice"], ref.snapshots[e]["lattice"])


@pytest.mark.parametrize("name", ["state/lattice", "state/entered", "census"])
def test_a_flipped_byte_in_the_checkpoint_is_refused(capsys, tmp_path, monkeypatch, name):
    argv, ck = _failed_save(capsys, tmp_path, monkeypatch)
    with h5py.File(ck, "r+") as f:
        a = f[name][...]
        raw = a.reshape(-1).view(np.uint8).copy()
        raw[raw.size // 3] ^= 0x04
        f[name][...] = raw.view(a.dtype).reshape(a.shape)
    before = ck.read_bytes()
    code, stdout, err = run_cli(capsys, *argv)
    assert code == 2 and stdout == ""
    line = _one_error(err)
    assert str(ck) in line and "checksum" in line and "remove" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.h5"] and ck.read_bytes() == before


@pytest.mark.parametrize("how", ["truncated", "garbage", "results"])
def test_a_damaged_or_foreign_checkpoint_exits_2(tiny_run, capsys, tmp_path, how):
    ck = tmp_path / "ck.h5"
    results = (tiny_run[1] / "ghz_results.h5").read_bytes()
    ck.write_bytes({"truncated": results[:1000], "garbage": b"not a checkpoint\n" * 50,
                    "results": results}[how])
    code, stdout, err = run_cli(capsys, "run", *TINY, "--out", str(tmp_path / "r.h5"),
                                "--checkpoint", str(ck), "--no-progress")
    assert code == 2 and stdout == ""
    line = _one_error(err)
    assert str(ck) in line and "remove" in line
    assert ("not a ghz_jax checkpoint" if how == "results" else "cannot be read") in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.h5"]


@pytest.mark.parametrize("flag", ["--out", "--checkpoint"])
@pytest.mark.parametrize("kind", ["null", "fifo", "dir"])
def test_a_target_that_is_not_a_regular_file_is_refused(capsys, tmp_path, flag, kind):
    import os

    if kind == "null":
        target = "/dev/null"
    elif kind == "fifo":
        target = str(tmp_path / "pipe")
        os.mkfifo(target)
    else:
        target = str(tmp_path / "d")
        os.mkdir(target)
    other = {"--out": ["--checkpoint", str(tmp_path / "ck.h5")], "--checkpoint": ["--out", str(tmp_path / "r.h5")]}
    code, stdout, err = run_cli(capsys, "run", *TINY, flag, target, *other[flag], "--no-progress")
    assert code == 2 and stdout == "" and err.count("\n") == 1
    assert target in err and ("not a regular file" in err or "is a directory" in err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ({"null": [], "fifo": ["pipe"], "dir": ["d"]}[kind])


def test_resume_with_a_different_chunk_steps_is_bitwise_identical(tiny_run, capsys, tmp_path, monkeypatch):
    ck = tmp_path / "ck.h5"
    argv = ["run", *TINY, "--out", str(tmp_path / "r.h5"), "--checkpoint", str(ck), "--no-progress"]
    save = simulation._save_checkpoint

    def save_then_interrupt(*args, **kwargs):
        save(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(simulation, "_save_checkpoint", save_then_interrupt)
    code, _, _ = run_cli(capsys, *argv)  # stops after the first chunk (t = 25)
    assert code == 130 and ck.exists()
    monkeypatch.setattr(simulation, "_save_checkpoint", save)
    code, _, err = run_cli(capsys, *argv, "--set", "run.chunk_steps=10", "--set", "run.batching=vmap")
    assert code == 0 and "resuming" in err and not ck.exists()
    with h5py.File(tmp_path / "r.h5", "r") as a, h5py.File(tiny_run[1] / "ghz_results.h5", "r") as b:
        for name in ("census", "lattice", "tc_age"):
            np.testing.assert_array_equal(a[name][...], b[name][...])


# ----------------------------------------------------------------------------- issue #13 D8, D16, cosmetics
def _part(ens, path, **run):
    """``ens`` saved to ``path`` as a part of a distributed launch: its ``[run]`` keys updated."""
    import copy

    ens = copy.deepcopy(ens)
    ens.config["run"].update(run)
    return gio.save_results(ens, path)


def test_merge_names_the_part_that_differs(tiny_run, capsys, tmp_path):
    """D8: ``merge partB.h5 good.h5`` blamed good.h5 for partB's seed (the parts sorted by run,
    zipped with the paths as given). The message names partB, and what differs."""
    ens = gio.load_results(tiny_run[1] / "ghz_results.h5")  # runs 0-1, seed 0
    good = _part(ens, tmp_path / "good.h5")
    part_b = _part(ens, tmp_path / "partB.h5", first_run=2, seed=1)
    for order in ([part_b, good], [good, part_b]):
        code, stdout, err = run_cli(capsys, "merge", *map(str, order), "--out", str(tmp_path / "m.h5"))
        assert code == 2 and stdout == ""
        assert _one_error(err) == (f"ghz-jax: error: merge: {part_b} was run with a different configuration "
                                   f"from {good} (run.seed = 1, not 0)")
    assert not (tmp_path / "m.h5").exists()
    far = _part(ens, tmp_path / "far.h5", first_run=5)
    code, _, err = run_cli(capsys, "merge", str(far), str(good), "--out", str(tmp_path / "m.h5"))
    assert code == 2 and f"merge: {far} has run.first_run = 5, expected 2" in _one_error(err)
    # Parts given out of order merge in run order.
    part_b = _part(ens, tmp_path / "partB.h5", first_run=2)
    code, stdout, _ = run_cli(capsys, "merge", str(part_b), str(good), "--out", str(tmp_path / "m.h5"))
    assert code == 0 and stdout == f"wrote {tmp_path / 'm.h5'} (4 runs from 2 parts)\n"
    merged = gio.load_results(tmp_path / "m.h5")
    np.testing.assert_array_equal(merged.census, np.concatenate([ens.census, ens.census], axis=1))
    assert merged.metadata["merged_from"] == [str(good), str(part_b)]


def test_a_quick_benchmark_does_not_overwrite_the_committed_numbers():
    """D16: ``python -m benchmarks --quick`` wrote benchmarks/results.json, the raw numbers
    BENCHMARKS.md cites. Its default is now outside the repository; the full plan's is
    unchanged, and --json still names any file."""
    from benchmarks.__main__ import COMMITTED_JSON, default_json, parse_args

    root = Path(cli.__file__).resolve().parents[1]
    committed = {p.resolve() for p in (root / "benchmarks").glob("*.json")}
    assert (root / COMMITTED_JSON).resolve() in committed
    quick = Path(parse_args(["--quick"]).json).resolve()
    assert quick == Path(default_json(True)).resolve() and root not in quick.parents
    assert quick not in committed
    assert parse_args([]).json == default_json(False) == COMMITTED_JSON
    assert parse_args(["--quick", "--json", "/tmp/b.json"]).json == "/tmp/b.json"
    assert parse_args(["--quick", "--json", COMMITTED_JSON]).json == COMMITTED_JSON  # asked for


def test_the_history_benchmark_times_every_block_and_refuses_bad_options(capsys):
    """``python -m benchmarks.history_cost``: one run through the whole history in blocks
    (here a 40 × 40 box, 30 steps in blocks of 20: a short last block), and a clear error
    naming each bad option."""
    from benchmarks import history_cost as hc

    out = hc.history("event", 2, 30, 20)
    assert out["starts"] == [0, 20] and len(out["ms_per_step"]) == len(out["tcs_at_block_end"]) == 2
    assert out["total_s"] > 0 and out["compile_s"] > 0 and out["V0"] > 0
    root = Path(cli.__file__).resolve().parents[1]
    assert root not in Path(hc.parse_args([]).json).resolve().parents
    for bad, what in ((["--kernels", "clock,exact"], "--kernels exact"), (["--block", "0"], "--block 0"),
                      (["--t-now", "-1"], "--t-now -1"), (["--numpy-steps", "-2"], "--numpy-steps -2")):
        with pytest.raises(SystemExit):
            hc.parse_args(bad)
        assert what in capsys.readouterr().err


@pytest.mark.parametrize("how", ["truncated", "results"])
def test_no_resuming_message_before_a_refusal(tiny_run, capsys, tmp_path, how):
    """Cosmetic (#13): "resuming from the checkpoint" was printed before the checkpoint was
    refused; it is printed only once a checkpoint is accepted."""
    ck = tmp_path / "ck.h5"
    results = (tiny_run[1] / "ghz_results.h5").read_bytes()
    ck.write_bytes(results[:1000] if how == "truncated" else results)
    code, _, err = run_cli(capsys, "run", *TINY, "--out", str(tmp_path / "r.h5"), "--checkpoint", str(ck),
                           "--no-progress")
    assert code == 2 and str(ck) in _one_error(err) and "resuming from" not in err


def test_an_interrupt_while_the_progress_bar_starts_keeps_messages_apart(capsys, tmp_path, monkeypatch):
    """Cosmetic (#13): a Ctrl-C while the progress bar drew itself for the first time left its
    line open (tqdm ends it only when closed), and the "interrupted" message joined it."""

    class InterruptedBar(simulation.tqdm):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)  # drawn, never closed
            raise KeyboardInterrupt

    monkeypatch.setattr(simulation, "tqdm", InterruptedBar)
    ck = tmp_path / "ck.h5"
    code, _, err = run_cli(capsys, "run", *TINY, "--out", str(tmp_path / "r.h5"), "--checkpoint", str(ck))
    assert code == 130 and "ghz-jax (compiling)" in err
    lines = err.split("\n")  # the bar redraws itself with "\r" within its line
    assert lines[-2:] == [f"ghz-jax: interrupted; no chunk had completed, so there is no checkpoint {ck} yet", ""]
    assert all(ln.count("ghz-jax:") <= 1 for ln in lines)
    assert list(tmp_path.iterdir()) == []

"""Faults (issue #13: D3 and the fault-injection tests): a ``ghz-jax run --checkpoint`` killed
(SIGKILL) at random points resumes to bitwise-identical results; a full disk, a file-size limit,
a read-only or a vanished directory end the command with exit 2 and one line, no traceback, no
crash, no temporary file left, the previous file intact (docs/model.md §12.1, §12.2).

Killed runs need processes of their own. They are forked from one "zygote" process that has
imported ghz_jax once (not JAX's backends: those start in each child), so a kill costs a
child's tracing and steps, not a fresh interpreter's imports. Everything else runs in this
process. One uninterrupted run (in this process) is the reference of every comparison. The
default suite runs the exact kernel (a killed child spends most of its life tracing, and the
exact kernel traces in half the time), the slow tests the default clock kernel."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import random
import select
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest

from ghz_jax import cli
from ghz_jax.ensemble import _checkpoint as ckpt
from ghz_jax.ensemble import _driver as driver

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the killed runs are forked processes")

ROOT = Path(__file__).resolve().parents[1]
T = 50
CHUNK = 2
SETS = ["grid.cells_per_kpc=2", f"time.t_now={T}", "run.runs=2", "run.snapshot_epochs=[10,30,50]",
        f"run.chunk_steps={CHUNK}"]
# The default suite runs the exact kernel (its programs trace in half the clock kernel's time,
# and a killed child spends most of its life tracing); the slow tests run the default clock
# kernel. The checkpoint and resume logic is the same for both.
ARGS = [a for s in [*SETS, 'run.kernel="exact"'] for a in ("--set", s)]
CLOCK_ARGS = [a for s in [*SETS, 'run.kernel="clock"'] for a in ("--set", s)]
ARRAYS = ("census", "v_over_v0", "lattice", "tc_age", "active")

# The zygote: reads one job (JSON) a line, forks a child that runs cli.main(job["argv"]) in
# job["cwd"] (stdout, stderr to files; optionally under a file-size limit, SIGXFSZ ignored so
# that a write past it fails with EFBIG), kills it with SIGKILL where job["kill"] says (at a
# time, or after it has written a number of checkpoints, plus a delay), reaps it and answers
# with its exit status. It kills only its own unreaped child, so no pid can have been reused.
ZYGOTE = r'''
import json, os, resource, signal, sys, time

from ghz_jax import cli
import ghz_jax.ensemble._driver, ghz_jax.io  # noqa: F401  (the heavy imports, shared by every child)
from jax._src import xla_bridge

assert not xla_bridge._backends, "a JAX backend started before the fork"


def stamp(path):
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def child(job):
    os.chdir(job["cwd"])
    for fd, name in ((1, "stdout"), (2, "stderr")):
        out = os.open(job[name], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(out, fd)
        os.close(out)
    if job.get("fsize"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (job["fsize"], resource.RLIM_INFINITY))
    code = 99
    try:
        code = cli.main(job["argv"])
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def run(job):
    sys.stdout.flush()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:
        child(job)
    kill = job.get("kill") or {}
    watch = os.path.join(job["cwd"], kill["watch"]) if "after" in kill else None
    last, seen, first = (stamp(watch) if watch else None), 0, None
    deadline = t0 + kill["at"] if "at" in kill else None
    killed = False
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        now = time.monotonic()
        if watch is not None and deadline is None:
            s = stamp(watch)
            if s is not None and s != last:
                seen, last, first = seen + 1, s, first or now - t0
                if seen >= kill["after"]:
                    deadline = now + kill.get("delay", 0.0)
        if deadline is not None and now >= deadline and not killed:
            os.kill(pid, signal.SIGKILL)
            killed = True
        time.sleep(0.001)
    return {"status": os.waitstatus_to_exitcode(status), "killed": killed, "seen": seen,
            "first_s": first, "wall_s": time.monotonic() - t0}


print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    print(json.dumps(run(json.loads(line))), flush=True)
'''


class Zygote:
    """The zygote process (see ``ZYGOTE``)."""

    def __init__(self, timeout: float = 300.0):
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1",  # no BLAS threads in the forking process
                   PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        self.log = tempfile.TemporaryFile("w+")  # noqa: SIM115  (its stderr; a pipe could fill and block it)
        self.proc = subprocess.Popen([sys.executable, "-c", ZYGOTE], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.log, text=True, cwd=ROOT, env=env)
        self.ready, self.timeout = False, timeout  # it imports while this process works on

    def _wait_ready(self) -> None:
        if not self.ready:
            assert self._answer(self.timeout) == {"ready": True}
            self.ready = True

    def _answer(self, timeout: float) -> dict:
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        line = self.proc.stdout.readline() if ready else ""
        if not line:
            self.proc.kill()
            self.log.seek(0)
            pytest.fail(f"the zygote did not answer: {self.log.read()[-3000:]}")
        return json.loads(line)

    def run(self, argv, cwd: Path, kill: dict | None = None, fsize: int | None = None,
            timeout: float = 300.0) -> dict:
        """Run ``ghz-jax argv`` in a child in ``cwd``: its exit status (``-9``: killed), whether
        it was killed, checkpoints seen, wall time, stdout and stderr."""
        self._wait_ready()
        out, err = cwd / ".stdout", cwd / ".stderr"
        job = {"argv": [str(a) for a in argv], "cwd": str(cwd), "stdout": str(out), "stderr": str(err),
               "kill": kill, "fsize": fsize}
        self.proc.stdin.write(json.dumps(job) + "\n")
        self.proc.stdin.flush()
        answer = self._answer(timeout)
        answer.update(stdout=out.read_text(), stderr=err.read_text())
        out.unlink()
        err.unlink()
        return answer

    def close(self) -> None:
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


@pytest.fixture(scope="module")
def zygote():
    z = Zygote()
    yield z
    z.close()


def _cli(*argv) -> tuple[int, str, str]:
    """``ghz-jax argv`` in this process: ``(exit status, stdout, stderr)``."""
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {name: f[name][...] for name in ARRAYS}


def _assert_bitwise(path: Path, reference: dict[str, np.ndarray]) -> None:
    got = _arrays(path)
    for name in ARRAYS:
        assert got[name].dtype == reference[name].dtype and got[name].shape == reference[name].shape, name
        assert got[name].tobytes() == reference[name].tobytes(), f"{name} differs from the uninterrupted run"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run (``ARGS``), with a checkpoint: ``{"arrays": its results' arrays,
    "size": the results file's, "checkpoint_sizes": {t_done: bytes}, "final": a copy of the
    checkpoint of t_now}`` (a run resumed from it goes straight to writing the results)."""
    return _reference(tmp_path_factory.mktemp("reference"), ARGS)


@pytest.fixture(scope="module")
def reference_clock(tmp_path_factory):
    """The same for ``CLOCK_ARGS``."""
    return _reference(tmp_path_factory.mktemp("reference_clock"), CLOCK_ARGS)


def _reference(d: Path, args: list) -> dict:
    sizes = {}
    save = driver._save_checkpoint

    def recording(path, fingerprint, states, t_done, *rest):
        save(path, fingerprint, states, t_done, *rest)
        sizes[t_done] = Path(path).stat().st_size
        if t_done == T:
            shutil.copy(path, d / "final.h5")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(driver, "_save_checkpoint", recording)
        code, _, err = _cli("run", *args, "--out", d / "r.h5", "--checkpoint", d / "ck.h5", "--no-progress")
    assert code == 0, err
    assert sorted(sizes) == list(range(CHUNK, T + 1, CHUNK))
    return {"arrays": _arrays(d / "r.h5"), "size": (d / "r.h5").stat().st_size, "checkpoint_sizes": sizes,
            "final": d / "final.h5", "args": args}


def _names(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir())


def _refused_cleanly(code: int, err: str) -> str:
    """Exit 2 with one ``ghz-jax: error:`` line, the last, no traceback: that line."""
    assert code == 2, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    errors = [ln for ln in err.splitlines() if ln.startswith("ghz-jax: error: ")]
    assert len(errors) == 1 and errors[0] == err.splitlines()[-1], err
    return errors[0]


# ----------------------------------------------------------------------------- kills
def _t_done(ck: Path) -> int:
    with h5py.File(ck, "r") as f:
        return int(f.attrs["t_done"])


def _kill_plan(rng: random.Random, d: Path, kills_left: int, startup_s: float) -> dict:
    """Where to kill the next child: mostly after a random number of the checkpoints it still
    has to write (spread so that the run survives the kills still to come; for the last kill
    sometimes the last checkpoint, at t_now, so that the kill lands in the results write or
    after it), plus a random delay (into a chunk or a checkpoint write); one time in five at a
    random time of its start-up instead (``startup_s``: its measured length)."""
    if rng.random() < 0.2:
        return {"at": rng.uniform(0.0, startup_s)}
    left = (T - (_t_done(d / "ck.h5") if (d / "ck.h5").exists() else 0)) // CHUNK
    after = left if kills_left == 1 and rng.random() < 0.3 else rng.randint(1, max(1, left // kills_left))
    return {"watch": "ck.h5", "after": after, "delay": rng.uniform(0.0, 0.03)}


def _kill_and_resume(zygote, reference, d: Path, seed: int, kills: int) -> dict:
    """Kill one run ``kills`` times at seeded random points, rerunning it after each kill,
    then complete it in this process; every results file must equal the uninterrupted run's
    bitwise. A child that finishes before its kill lands is checked too, and the run starts
    afresh. Returns the counts."""
    rng = random.Random(seed)
    argv = ["run", *reference["args"], "--out", d / "r.h5", "--checkpoint", d / "ck.h5", "--no-progress",
            "--cpu-devices", "1"]
    got, startup = {"kills": 0, "finished_first": 0}, 2.0
    for _ in range(3 * kills):
        if got["kills"] == kills:
            break
        res = zygote.run(argv, d, kill=_kill_plan(rng, d, kills - got["kills"], startup))
        startup = res["first_s"] or startup
        assert res["status"] in (0, -9), res
        if res["status"] == 0:  # it finished before the kill landed: a complete run
            got["finished_first"] += 1
            assert _names(d) == ["r.h5"]
            _assert_bitwise(d / "r.h5", reference["arrays"])
            (d / "r.h5").unlink()
            continue
        got["kills"] += 1
        assert set(_names(d)) <= {"ck.h5", "ck.h5.tmp", "r.h5", "r.h5.tmp"}, _names(d)
        if (d / "r.h5").exists():  # killed after the rename: the name points at a complete file
            _assert_bitwise(d / "r.h5", reference["arrays"])
    code, _, err = _cli(*argv)
    assert code == 0, err
    assert _names(d) == ["r.h5"]  # no checkpoint, no temporary left
    _assert_bitwise(d / "r.h5", reference["arrays"])
    return got


@pytest.mark.parametrize("seed", range(2))
def test_killed_runs_resume_to_bitwise_identical_results(zygote, reference, tmp_path, seed):
    """Five SIGKILLs of one run at seeded random points, each time rerun (2 runs: 10 kills),
    then the same command completes it: bitwise the uninterrupted run's census, V/V0 and
    snapshots."""
    got = _kill_and_resume(zygote, reference, tmp_path, seed, kills=5)
    print(f"seed {seed}: {got}")
    assert got["kills"] == 5


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(100, 108))
def test_many_kills_resume_to_bitwise_identical_results(zygote, reference_clock, tmp_path, seed):
    """As above, the default (clock) kernel, eight kills per run (8 runs: 64 kills)."""
    got = _kill_and_resume(zygote, reference_clock, tmp_path, seed, kills=8)
    print(f"seed {seed}: {got}")
    assert got["kills"] >= 1


# ----------------------------------------------------------------------------- helpers of the write faults
def _valid_checkpoint(ck: Path) -> int:
    """``t_done`` of a checkpoint whose checksum holds (what a resume checks first)."""
    with h5py.File(ck, "r") as f:
        t_done, fingerprint = int(f.attrs["t_done"]), f.attrs["fingerprint"]
        assert ckpt._checksum(ckpt._read_all(f), t_done, fingerprint) == f.attrs["sha256"]
    return t_done


def _dirs(tmp_path: Path, checkpoint: Path | None = None) -> tuple[Path, Path, list]:
    """Separate directories for the results (holding a previous results file) and the
    checkpoint (holding a copy of ``checkpoint``, if given), and the run's argv."""
    out, cks = tmp_path / "out", tmp_path / "ck"
    out.mkdir()
    cks.mkdir()
    (out / "r.h5").write_bytes(PREVIOUS)
    if checkpoint is not None:
        shutil.copy(checkpoint, cks / "ck.h5")
    return out, cks, ["run", *ARGS, "--out", out / "r.h5", "--checkpoint", cks / "ck.h5", "--no-progress"]


def _fault_target(tmp_path: Path, reference: dict, which: str):
    """``(out, cks, argv, directory, target, what)`` of a fault on the results file (the run
    resumes from the reference's final checkpoint) or on the checkpoint (a fresh run)."""
    if which == "results":
        out, cks, argv = _dirs(tmp_path, reference["final"])
        return out, cks, argv, out, out / "r.h5", "the results file"
    out, cks, argv = _dirs(tmp_path)
    return out, cks, argv, cks, cks / "ck.h5", "the checkpoint"


PREVIOUS = b"the previous results\n"


def _after_checkpoint(monkeypatch, t_done: int, action) -> None:
    """Call ``action()`` once the checkpoint of ``t_done`` is written."""
    save = driver._save_checkpoint

    def save_then(path, fingerprint, states, t, *rest):
        save(path, fingerprint, states, t, *rest)
        if t == t_done:
            action()

    monkeypatch.setattr(driver, "_save_checkpoint", save_then)


def _after_resume(monkeypatch, action) -> None:
    """Call ``action()`` once a checkpoint is accepted (after the command's own checks of its
    paths: the fault comes during the run)."""
    check = driver._check_state

    def check_then(*args, **kwargs):
        check(*args, **kwargs)
        action()

    monkeypatch.setattr(driver, "_check_state", check_then)


def _completes(argv, reference, out: Path, cks: Path, resumes_at: int | None) -> None:
    """The same command, rerun, completes: bitwise the uninterrupted run, nothing else left."""
    code, _, err = _cli(*argv)
    assert code == 0, err
    assert ("resuming from the checkpoint" in err) == (resumes_at is not None)
    if resumes_at is not None:
        assert f"(t = {resumes_at} of {T})" in err
    assert _names(out) == ["r.h5"] and _names(cks) == []
    _assert_bitwise(out / "r.h5", reference["arrays"])


def _results_hint(cks: Path) -> str:
    return f"; the checkpoint {cks / 'ck.h5'} keeps the completed run: rerun the same command to write the results"


# ----------------------------------------------------------------------------- file-size limit
def test_a_file_size_limit_on_the_results_file(zygote, reference, tmp_path):
    """D3: writing past RLIMIT_FSIZE (EFBIG, as on a full disk) crashed in h5py's clean-up
    (SIGSEGV after ~120 lines of "Exception ignored"), leaving the temporary behind. In a
    child process, resuming the final checkpoint, so that it goes straight to the write."""
    out, cks, argv = _dirs(tmp_path, reference["final"])
    res = zygote.run([*argv, "--cpu-devices", "1"], tmp_path, fsize=reference["size"] // 2)
    line = _refused_cleanly(res["status"], res["stderr"])
    assert line == (f"ghz-jax: error: cannot write the results file {out / 'r.h5'}: File too large; "
                    f"the previous file is unchanged{_results_hint(cks)}")
    assert _names(out) == ["r.h5"] and (out / "r.h5").read_bytes() == PREVIOUS and res["stdout"] == ""
    assert _names(cks) == ["ck.h5"] and _valid_checkpoint(cks / "ck.h5") == T


def test_a_file_size_limit_on_the_checkpoint(zygote, reference, tmp_path):
    """D3 for the checkpoint: the write that passes the limit fails, the previous checkpoint
    stays (its checksum holds) and resumes to the uninterrupted run's results."""
    sizes = reference["checkpoint_sizes"]
    limit = max(s for t, s in sizes.items() if t < 30)  # the snapshot of t = 30 makes it larger
    assert sizes[30] > limit
    out, cks, argv = _dirs(tmp_path)
    res = zygote.run([*argv, "--cpu-devices", "1"], tmp_path, fsize=limit)
    line = _refused_cleanly(res["status"], res["stderr"])
    assert line == (f"ghz-jax: error: cannot write the checkpoint {cks / 'ck.h5'}: File too large; the "
                    "previous file is unchanged: rerun the same command to resume from it")
    assert _names(cks) == ["ck.h5"] and _valid_checkpoint(cks / "ck.h5") == 28
    assert (out / "r.h5").read_bytes() == PREVIOUS
    _completes(argv, reference, out, cks, resumes_at=28)


# ----------------------------------------------------------------------------- full disk
def _full_disk(monkeypatch, name: str, after: int = 0) -> dict:
    """Writes of files named ``name.tmp`` fail with ENOSPC, past the first ``after``, having
    put half their bytes on the disk; returns what the target held then (``"before"``)."""
    write, seen, state = ckpt._write_file, [], {}

    def full(tmp, data):
        if tmp.name == name + ".tmp":
            seen.append(tmp)
            if len(seen) > after:
                target = tmp.with_name(name)
                state["before"] = target.read_bytes() if target.exists() else None
                with open(tmp, "wb") as f:
                    f.write(data[: len(data) // 2])
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
        write(tmp, data)

    monkeypatch.setattr(ckpt, "_write_file", full)
    return state


def test_a_full_disk_while_writing_the_results(reference, tmp_path, monkeypatch):
    out, cks, argv = _dirs(tmp_path, reference["final"])
    with monkeypatch.context() as m:
        state = _full_disk(m, "r.h5")
        code, stdout, err = _cli(*argv)
    line = _refused_cleanly(code, err)
    assert line == (f"ghz-jax: error: cannot write the results file {out / 'r.h5'}: No space left on device; "
                    f"the previous file is unchanged{_results_hint(cks)}")
    assert stdout == "" and state["before"] == PREVIOUS
    assert _names(out) == ["r.h5"] and (out / "r.h5").read_bytes() == PREVIOUS
    assert _names(cks) == ["ck.h5"]
    _completes(argv, reference, out, cks, resumes_at=T)


def test_a_full_disk_while_writing_a_checkpoint(reference, tmp_path, monkeypatch):
    out, cks, argv = _dirs(tmp_path)
    with monkeypatch.context() as m:
        state = _full_disk(m, "ck.h5", after=2)
        code, _, err = _cli(*argv)
    line = _refused_cleanly(code, err)
    assert line == (f"ghz-jax: error: cannot write the checkpoint {cks / 'ck.h5'}: No space left on device; "
                    "the previous file is unchanged: rerun the same command to resume from it")
    assert _names(cks) == ["ck.h5"] and (cks / "ck.h5").read_bytes() == state["before"]
    assert (out / "r.h5").read_bytes() == PREVIOUS
    _completes(argv, reference, out, cks, resumes_at=2 * CHUNK)


# ----------------------------------------------------------------------------- read-only, vanished
def _writable(d: Path) -> bool:
    try:
        (d / ".probe").touch()
    except OSError:
        return False
    (d / ".probe").unlink()
    return True


def _read_only(d: Path):
    """Make directory ``d`` read-only (mode 0o555; where that does not bind, as for root,
    ``chattr +i``); returns the undo, or None where neither works."""
    mode = d.stat().st_mode
    d.chmod(0o555)
    if not _writable(d):
        return lambda: d.chmod(mode)
    d.chmod(mode)
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(d)], capture_output=True, check=False).returncode == 0:
        if not _writable(d):
            return lambda: subprocess.run(["chattr", "-i", str(d)], check=True)
        subprocess.run(["chattr", "-i", str(d)], check=True)
    return None


class _ReadOnly:
    """Directories made read-only by a test, made writable again by :meth:`undo`."""

    def __init__(self):
        self.undos = []

    def make(self, d: Path) -> None:
        self.undos.append(_read_only(d))

    def undo(self) -> None:
        while self.undos:
            self.undos.pop()()


@pytest.fixture
def read_only(tmp_path):
    """A :class:`_ReadOnly` (undone at the end); skips where this user cannot make a directory
    read-only."""
    probe = tmp_path / "probe"
    probe.mkdir()
    undo = _read_only(probe)
    if undo is None:
        pytest.skip("cannot make a directory read-only here (root, and no chattr)")
    undo()
    probe.rmdir()
    ro = _ReadOnly()
    yield ro
    ro.undo()


@pytest.mark.parametrize("which", ["results", "checkpoint"])
def test_a_read_only_directory(reference, tmp_path, monkeypatch, read_only, which):
    """The results' directory turns read-only during the run, before the results are written,
    or the checkpoint's after the first chunk: exit 2, one line, the previous file intact
    (the results one completed once writable again)."""
    out, cks, argv, d, target, what = _fault_target(tmp_path, reference, which)
    state = {}

    def lock():
        state["before"] = target.read_bytes()
        read_only.make(d)

    with monkeypatch.context() as m:
        if which == "results":
            _after_resume(m, lock)
        else:
            _after_checkpoint(m, CHUNK, lock)
        code, stdout, err = _cli(*argv)
    line = _refused_cleanly(code, err)
    assert line.startswith(f"ghz-jax: error: cannot write {what} {target}: ") and stdout == ""
    assert "Permission denied" in line or "Operation not permitted" in line
    assert "the previous file is unchanged" in line
    assert _names(d) == [target.name] and target.read_bytes() == state["before"]
    read_only.undo()
    if which == "results":
        assert line.endswith(_results_hint(cks))
        _completes(argv, reference, out, cks, resumes_at=T)
    else:
        assert _valid_checkpoint(target) == CHUNK


@pytest.mark.parametrize("which", ["results", "checkpoint"])
def test_a_vanished_directory(reference, tmp_path, monkeypatch, which):
    """The results' directory is removed during the run, before the results are written, or
    the checkpoint's after the first chunk: exit 2 and one line that says so (the results one
    completed once the directory is back)."""
    out, cks, argv, d, target, what = _fault_target(tmp_path, reference, which)
    with monkeypatch.context() as m:
        if which == "results":
            _after_resume(m, lambda: shutil.rmtree(d))
        else:
            _after_checkpoint(m, CHUNK, lambda: shutil.rmtree(d))
        code, stdout, err = _cli(*argv)
    line = _refused_cleanly(code, err)
    assert line.startswith(f"ghz-jax: error: cannot write {what} {target}: No such file or directory "
                           f"(its directory {d} does not exist); nothing was written") and stdout == ""
    assert not d.exists()
    if which == "results":
        assert line.endswith(_results_hint(cks))
        d.mkdir()
        _completes(argv, reference, out, cks, resumes_at=T)


# ----------------------------------------------------------------------------- damaged checkpoints
def _interrupted(d: Path, monkeypatch, args=ARGS) -> tuple[list, Path]:
    """A run stopped (Ctrl-C) after its first chunk, in ``d``: ``(argv, checkpoint)``."""
    ck = d / "ck.h5"
    argv = ["run", *args, "--out", d / "r.h5", "--checkpoint", ck, "--no-progress"]

    def stop():
        raise KeyboardInterrupt

    with monkeypatch.context() as m:
        _after_checkpoint(m, CHUNK, stop)
        assert _cli(*argv)[0] == 130
    return argv, ck


def test_a_checkpoint_with_an_altered_attribute_is_refused(tmp_path, monkeypatch):
    """tests/ensemble/test_checkpoint.py flips bytes of every array; the attributes are covered
    too: another (valid) ``t_done`` or checksum is refused, never resumed, the file left alone."""
    argv, ck = _interrupted(tmp_path, monkeypatch)
    good = ck.read_bytes()
    for attr, value in [("t_done", 2 * CHUNK), ("t_done", 0), ("sha256", "0" * 64)]:
        ck.write_bytes(good)
        with h5py.File(ck, "r+") as f:
            f.attrs[attr] = value
        before = ck.read_bytes()
        code, _, err = _cli(*argv)
        line = _refused_cleanly(code, err)
        assert str(ck) in line and "checksum" in line and "resuming from" not in err, (attr, value)
        assert ck.read_bytes() == before and _names(tmp_path) == ["ck.h5"]


@pytest.mark.slow
def test_a_checkpoint_with_a_random_byte_flipped_never_resumes_wrongly(zygote, reference_clock, tmp_path,
                                                                      monkeypatch):
    """A byte flipped anywhere in the file (30 seeded places, each in a child process, so that
    a crash inside HDF5 would show as a signal): refused with one line, or, where the byte is
    one HDF5 does not use, resumed to bitwise the uninterrupted run's results."""
    src = tmp_path / "src"
    src.mkdir()
    _, ck = _interrupted(src, monkeypatch, CLOCK_ARGS)
    good = ck.read_bytes()
    rng = random.Random(13)
    outcomes = {"refused": 0, "resumed": 0}
    for i in range(30):
        d = tmp_path / f"flip{i}"
        d.mkdir()
        data = bytearray(good)
        data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        (d / "ck.h5").write_bytes(bytes(data))
        res = zygote.run(["run", *CLOCK_ARGS, "--out", "r.h5", "--checkpoint", "ck.h5", "--no-progress",
                          "--cpu-devices", "1"], d)
        if res["status"] == 0:
            outcomes["resumed"] += 1
            _assert_bitwise(d / "r.h5", reference_clock["arrays"])
        else:
            line = _refused_cleanly(res["status"], res["stderr"])
            assert "ck.h5" in line and "remove" in line
            assert (d / "ck.h5").read_bytes() == bytes(data)
            outcomes["refused"] += 1
    print(outcomes)
    assert outcomes["refused"] > 0

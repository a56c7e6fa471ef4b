"""Results are identical whatever the device count (issue: scale-out over devices).

The run axis is sharded over the local devices (``ghz_jax.ensemble.run_mesh``, ``shard_map``); runs
never interact, so four forced CPU host devices must reproduce the single-device census and
snapshots bitwise. Each configuration runs in a fresh interpreter because the device count is
fixed when JAX starts.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

SCRIPT = r"""
import json, sys
import jax, numpy as np
from ghz_jax import Galaxy, Geometry, Resets, RunSpec, TransitionTensor, simulate, stack
from ghz_jax.ensemble import ProgramCache, run_mesh
fast = dict(P_010=(30, 30), P_120=(60, 10), P_230=(40, 10), P_310=(10, 5), P_134=(5, 1), P_234=(3, 1))
t = TransitionTensor.from_timescales(fast, unit="Myr")
tensors = stack([t, t.replace(unit="Myr", P_134=(8.0, 1.0), P_234=(8.0, 1.0))])
g = Galaxy(Geometry(cells_per_kpc=3), t_now=80)
kernel = sys.argv[2]
programs = ProgramCache()
e = simulate(g, tensors, Resets(3e-3, 3e-3, 0.5),
             RunSpec(runs=4, chunk_steps=40, snapshot_epochs=(80,), kernel=kernel), progress=False,
             programs=programs)
np.savez(sys.argv[1], census=e.census, lattice=e.snapshots[80]["lattice"], tc_age=e.snapshots[80]["tc_age"])
(entry,) = programs._entries.values()
print(json.dumps({"devices": jax.device_count(), "sharded": run_mesh(4) is not None,
                  "advance_programs": entry.advance.compiled._cache_size()}))
"""


def _run(tmp_path, n_devices, kernel):
    out = tmp_path / f"d{n_devices}_{kernel}.npz"
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n_devices}"
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(out), kernel], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    # Two chunks, one compiled program: the state enters chunk 1 sharded as chunk 1 returns it.
    assert info == {"devices": n_devices, "sharded": n_devices > 1, "advance_programs": 1}
    return np.load(out)


@pytest.mark.parametrize("kernel", ["clock", pytest.param("exact", marks=pytest.mark.slow)])
def test_results_identical_on_one_and_four_devices(tmp_path, kernel):
    one, four = _run(tmp_path, 1, kernel), _run(tmp_path, 4, kernel)
    for name in ("census", "lattice", "tc_age"):
        assert np.array_equal(one[name], four[name]), name
    assert one["census"].shape == (2, 4, 81, 4)


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_distributed_run_merges_to_the_single_process_run(tmp_path):
    """``ghz-jax run --distributed`` on two local processes (coordinator on loopback), then
    ``ghz-jax merge``: the same census and snapshots as one process running all the runs."""
    from ghz_jax import load_results as load

    common = ["--set", "grid.cells_per_kpc=2", "--set", "time.t_now=40", "--set", "run.runs=4",
              "--set", "run.snapshot_epochs=[40]", "--no-progress"]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    cli = [sys.executable, "-m", "ghz_jax.cli", "run"]
    full = subprocess.run(cli + common + ["--out", str(tmp_path / "full.h5")], env=env,
                          capture_output=True, text=True, timeout=600)
    assert full.returncode == 0, full.stderr[-2000:]
    address = f"127.0.0.1:{_free_port()}"
    procs = [
        subprocess.Popen(cli + common + ["--out", str(tmp_path / "mh.h5"), "--distributed",
                                         "--coordinator", address, "--num-processes", "2",
                                         "--process-id", str(i)],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    parts = [str(tmp_path / f"mh.part00{i}-of-002.h5") for i in range(2)]
    merged = subprocess.run([sys.executable, "-m", "ghz_jax.cli", "merge", *parts, "--out",
                             str(tmp_path / "merged.h5")], env=env, capture_output=True, text=True)
    assert merged.returncode == 0, merged.stderr
    a, b = load(tmp_path / "full.h5"), load(tmp_path / "merged.h5")
    assert np.array_equal(a.census, b.census)
    assert np.array_equal(a.snapshots[40]["lattice"], b.snapshots[40]["lattice"])
    assert b.config["run"]["runs"] == 4 and b.config["run"]["first_run"] == 0

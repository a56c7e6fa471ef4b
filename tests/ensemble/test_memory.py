"""The memory estimate and the refusals before any large allocation (issue #13: D2, D6, D10;
docs/model.md §5, §12.1).

The estimate is computed from the configuration alone: the lattice side and ``V0`` without the
``(n, n)`` arrays, the reset buffers from the sampler's own formulas. Bad sizes and rates are
refused in one line naming the key, before anything lattice-sized exists."""

import json
import os
import subprocess
import sys
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_cli import TINY, _one_error, run_cli

from ghz_jax import Galaxy, Geometry, Resets, RunSpec, cli
from ghz_jax import io as gio
from ghz_jax.ensemble import check_memory, memory_estimate
from ghz_jax.ensemble._memory import empty_small_pages
from ghz_jax.ensemble._spec import as_batch
from ghz_jax.model import layout
from ghz_jax.model._galaxy import MAX_SIDE, _active_per_row
from ghz_jax.model._resets import (
    disc_offsets,
    disc_size,
    hit_buffer_sizes,
    make_hit_indices,
)

ROOT = Path(cli.__file__).resolve().parents[1]
#: The run of issue #13 D2 (a 40 000 × 40 000 box), with epochs inside its 300 steps so that it
#: reaches the memory check.
D2 = ["--set", "grid.cells_per_kpc=2000", "--set", "time.t_now=300", "--set", "run.runs=2",
      "--set", "run.snapshot_epochs=[300]"]
LATTICE_ARRAYS = ("radius_kpc", "active", "ghz", "active_index")
TENSOR = gio.resolve({}).tensor  # the paper's Table 2 tensor


def _estimate(R, runs=2, resets=None, **geometry):
    galaxy = Galaxy(Geometry(R, **geometry), t_now=300)
    spec = RunSpec(runs=runs, snapshot_epochs=(300,))
    return galaxy, memory_estimate(galaxy, as_batch(TENSOR), spec, resets)


# --------------------------------------------------------------------------- sizes without arrays
@pytest.mark.parametrize("R, r_in, r_out", [
    (0.15, 6.0, 10.0), (2.0, 6.0, 10.0), (5.0, 6.0, 10.0), (7.3, 6.0, 10.0), (10.0, 6.0, 10.0),
    (25.0, 6.0, 10.0), (33.3, 6.0, 10.0), (50.0, 6.0, 10.0), (100.0, 6.0, 10.0),
    (10.0, 0.0, 10.0), (4.0, 1.25, 2.5),
    # Cell centres exactly on an edge (odd boxes with integer coordinates; 3-4-5 triangles).
    (1.0, 5.0, 7.5), (1.0, 2.0, 5.5), (2.0, 2.5, 6.25),
])
def test_v0_counted_row_by_row_is_the_masks_count(R, r_in, r_out):
    geo = Geometry(R, r_in, r_out)
    v0 = geo.V0
    assert not any(a in geo.__dict__ for a in LATTICE_ARRAYS)  # no (n, n) array was built
    mask = Geometry(R, r_in, r_out).active
    assert v0 == int(mask.sum())
    np.testing.assert_array_equal(_active_per_row(geo, r_in, r_out), mask.sum(1))


@pytest.mark.parametrize("R, disk", [(7.3, (2.0, 15.0)), (25.0, (0.0, 12.5)), (25.0, (2.0, 15.0)), (10.0, (6.0, 10.0))])
def test_a_disks_counts_are_its_masks(R, disk):
    geo = Geometry(R, 6.0, 10.0, beyond_ghz=True, disk_inner_kpc=disk[0], disk_outer_kpc=disk[1])
    v0, n_active = geo.V0, geo.n_active
    assert not any(a in geo.__dict__ for a in LATTICE_ARRAYS)
    assert (v0, n_active) == (int(geo.ghz.sum()), int(geo.active.sum()))
    assert geo.V_outer == int(geo.outer.sum()) and not np.any(geo.outer & geo.ghz)
    if geo.n % 2 == Geometry(R).n % 2:  # then the cell centres are those of the GHZ's box
        assert v0 == Geometry(R).V0


@pytest.mark.parametrize("R", [5, 10, 25, 50, 100])
def test_the_estimates_n_and_v0_are_the_geometrys(R):
    galaxy, est = _estimate(R)
    geo = galaxy.geometry
    assert not any(a in geo.__dict__ for a in LATTICE_ARRAYS)
    reference = Geometry(R)
    n, V0 = reference.n, int(reference.active.sum())
    assert est["tables"] == 15 * n * n + 4 * V0  # the part that holds V0
    per_cell, _ = RunSpec().kernel.bytes_per_cell(TENSOR)
    assert est["state"] == 2 * n * n * per_cell
    assert est["total"] == sum(v for k, v in est.items() if k != "total")


def test_an_impossible_size_is_estimated_in_milliseconds_without_arrays():
    tracemalloc.start()
    try:
        galaxy, est = _estimate(2000)  # the 40 000-cell box of D2
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert galaxy.geometry.n == 40_000 and est["total"] > 100 * 2**30
    assert peak < 50 * 2**20  # a lattice-sized array would be >= 1.5 GiB
    assert not any(a in galaxy.geometry.__dict__ for a in LATTICE_ARRAYS)


def test_hit_buffer_sizes_are_the_samplers():
    radii = [0, 0.5, 0.93, 1, 2.5, 9.3, 10, 46.5, 100.3] + [np.sqrt(k) for k in range(200)]
    assert [disc_size(r) for r in radii] == [int(disc_offsets(r).sum()) for r in radii]
    for R, resets in [(10, Resets()), (25, Resets(sn_rate=100.0)), (25, Resets(grb_radius_kpc=10.0)),
                      (25, Resets(sn_rate=0.0)), (25, Resets(grb_rate=0.0, sn_rate=3e-3))]:
        galaxy = Galaxy(Geometry(R), t_now=300)
        cap_sn, cap_grb, footprint = hit_buffer_sizes(resets, galaxy)
        assert footprint == disc_offsets(resets.grb_radius_kpc * R).sum()
        assert cap_sn + cap_grb * footprint == make_hit_indices(resets, galaxy).capacity


def test_reset_buffers_and_footprints_enter_the_estimate_and_the_refusal_names_them():
    _, base = _estimate(50, runs=1)
    _, sn = _estimate(50, runs=1, resets=Resets(sn_rate=100.0))
    _, grb = _estimate(50, runs=1, resets=Resets(grb_radius_kpc=10.0))
    assert sn["reset_buffers"] > 50 * base["reset_buffers"] and sn["reset_buffers"] > 2**30
    assert grb["grb_footprints"] > 2**25 and grb["reset_buffers"] > 2**27
    with pytest.raises(MemoryError, match="reduce resets.sn_rate.*largest part, reset_buffers"):
        check_memory(sn, 2**30)
    with pytest.raises(MemoryError, match=r"^this run needs about .* GiB \(.*\) but 0\.50 GiB is available"):
        check_memory(base, 2**29)


# --------------------------------------------------------------------------- refusals (CLI)
@pytest.mark.parametrize("bad, key, allowed", [
    ("resets.sn_rate=1e9", "resets.sn_rate", "[0, 100]"),  # D6: was a 77 TB RESOURCE_EXHAUSTED
    ("resets.grb_rate=101", "resets.grb_rate", "[0, 100]"),
    ("resets.grb_radius_kpc=1e4", "resets.grb_radius_kpc", "[0, 10]"),  # D6: numpy's 26.8 GiB
    ("grid.cells_per_kpc=3000", "grid.cells_per_kpc", str(MAX_SIDE)),  # n * n beyond int32
])
def test_bounds_are_refused_in_one_line_naming_the_key(capsys, tmp_path, bad, key, allowed):
    code, stdout, err = run_cli(capsys, "run", *TINY, "--set", bad, "--out", str(tmp_path / "r.h5"),
                                "--no-progress", "--no-compile-cache")
    assert code == 2 and stdout == "" and err.count("\n") == 1
    line = _one_error(err)
    assert line.startswith(f"ghz-jax: error: {key} = ") and allowed in line
    assert list(tmp_path.iterdir()) == []


def test_the_bounds_themselves_are_allowed():
    r = gio.resolve(gio.apply_overrides({}, ["resets.sn_rate=100", "resets.grb_rate=100",
                                             "resets.grb_radius_kpc=10", "grid.cells_per_kpc=2317"]))
    assert (r.resets.sn_rate, r.resets.grb_radius_kpc, r.galaxy.geometry.n) == (100.0, 10.0, MAX_SIDE)


def test_an_impossible_size_is_refused_before_the_banner(capsys, tmp_path):
    tracemalloc.start()
    try:
        code, stdout, err = run_cli(capsys, "run", *D2, "--out", str(tmp_path / "r.h5"),
                                    "--no-progress", "--no-compile-cache")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert code == 2 and stdout == "" and err.count("\n") == 1  # no banner before the error
    line = _one_error(err)
    assert line.startswith("ghz-jax: error: this run needs about ") and "reduce grid.cells_per_kpc" in line
    assert peak < 50 * 2**20 and list(tmp_path.iterdir()) == []


def test_an_impossible_size_is_refused_under_a_2_gib_address_space(tmp_path):
    """D2 in its own process, limited to 2 GiB of address space: JAX and the modules take about
    0.8 GiB of it, the smallest lattice-sized array of that box 1.5 GiB (its radii 12 GiB), so
    the refusal proves that none was allocated (a failed allocation would not read so)."""
    # The child limits itself before it imports anything (no preexec_fn: this process runs
    # JAX's threads, and forking them into Python code may deadlock).
    limited = ("import resource, runpy, sys; resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30)); "
               "sys.argv[0] = 'ghz-jax'; runpy.run_module('ghz_jax.cli', run_name='__main__')")
    env = {**os.environ, "MALLOC_ARENA_MAX": "2", "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(
        [sys.executable, "-c", limited, "run", *D2, "--out", str(tmp_path / "r.h5"),
         "--no-progress", "--no-compile-cache", "--cpu-devices", "2"],
        check=False, capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stdout == "" and proc.stderr.count("\n") == 1
    assert proc.stderr.startswith("ghz-jax: error: this run needs about ")
    assert "reduce grid.cells_per_kpc" in proc.stderr and "Unable to allocate" not in proc.stderr
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- against the measured peak
def _peak_rss_and_estimate(tmp_path, *sets):
    """Run ``ghz-jax run`` (a cold compile) in a child process: ``(peak RSS, estimate)`` bytes,
    the estimate as the run recorded it in its results file."""
    out = tmp_path / "r.h5"
    argv = [sys.executable, "-m", "ghz_jax.cli", "run", *sets, "--out", str(out), "--no-progress",
            "--no-compile-cache"]
    with open(tmp_path / "log.txt", "w") as log:
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT,
                                env={**os.environ, "JAX_PLATFORMS": "cpu"})
        _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    assert proc.returncode == 0, (tmp_path / "log.txt").read_text()[-2000:]
    with h5py.File(out, "r") as f:
        est = json.loads(f.attrs["metadata_json"])["memory_estimate_bytes"]
    return usage.ru_maxrss * 1024, est["total"]


@pytest.mark.slow
@pytest.mark.parametrize("R", [5, 25])
def test_the_estimate_is_within_20_percent_of_the_peak_rss(tmp_path, R):
    """BENCHMARKS.md, "Memory estimate against measured peak RSS" (about 30 s per size)."""
    rss, est = _peak_rss_and_estimate(
        tmp_path, "--set", f"grid.cells_per_kpc={R}", "--set", "time.t_now=300",
        "--set", "run.snapshot_epochs=[300]")
    assert abs(est - rss) <= 0.2 * rss, (est / 2**20, rss / 2**20)


@pytest.mark.parametrize("shape, dtype", [((2, 3, 4, 5), np.int16), ((0, 7), np.uint8), ((), np.float32)])
def test_an_array_in_small_pages_is_an_ordinary_writable_array(shape, dtype):
    """The snapshot store (``empty_small_pages``): any shape and dtype, writable, and the base
    of its views, so that the results take its epoch slices whole (``Ensemble.to_xarray``)."""
    a = empty_small_pages(shape, dtype)
    assert a.shape == shape and a.dtype == dtype and a.flags.writeable and a.flags.c_contiguous
    a[...] = 3
    assert np.all(a == 3)
    if a.ndim > 2:
        assert a[:, :, 1].base is a

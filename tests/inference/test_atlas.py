"""The Fermi atlas (docs/model.md §14): a point equals an independent run with the same keys,
any split of the points merges to the single-process atlas bitwise, finished points resume,
the probabilities and their standard errors, configuration errors, the command line."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

from ghz_jax import ClockKernel, Galaxy, Geometry, Habitability, RunSpec, TransitionTensor, simulate
from ghz_jax import inference as inf
from ghz_jax.analysis import FermiTests
from ghz_jax.inference import ParameterSpace
from helpers import NO_RESETS

#: Shortened timescales (Myr): life, complex life and TCs within tens of steps.
TAUS_MYR = {"P_010": 10.0, "P_120": 10.0, "P_230": 20.0, "P_134": 10.0, "P_234": 10.0, "P_310": 10.0}
#: Tests scaled to the short history: observers after 5 Myr of complex life, Hart over 20 Myr,
#: a silent sphere of 1 kpc (2 cells at R = 2).
TESTS = FermiTests(threshold=0.2, window_myr=20.0, radius_kpc=1.0, observer_min_sojourn_myr=5.0,
                   hart_window_myr=20.0)
T_NOW = 60


def setting():
    galaxy = Galaxy(Geometry(cells_per_kpc=2.0), t_now=T_NOW, habitability=Habitability(onset="immediate"))
    base = TransitionTensor.from_timescales(TAUS_MYR, unit="Myr")
    space = ParameterSpace(base, ["P_134=P_234", "P_310"], lower=[6.5, 6.5], upper=[7.5, 7.5])
    return galaxy, space


def small_atlas(**kw):
    galaxy, space = setting()
    return inf.atlas_points(galaxy, NO_RESETS, space, (2, 3), runs=3, seed=5, tests=TESTS,
                            chunk_steps=25, progress=False, **kw)


@pytest.fixture(scope="module")
def flat():
    return small_atlas()


def test_a_point_equals_an_independent_run_with_the_same_keys(flat):
    galaxy, space = setting()
    thetas = inf.grid_points(space, (2, 3))
    p = 4
    ens = simulate(galaxy, space.to_tensor(thetas[p]), NO_RESETS,
                   RunSpec(runs=3, seed=5, kernel=ClockKernel(), snapshot_epochs=(T_NOW,)), progress=False)
    v = ens.census[0, :, -1, 3] / galaxy.geometry.V0
    np.testing.assert_array_equal(flat["v_now"].isel(point=p).to_numpy(), v)
    np.testing.assert_array_equal(flat["n_tc"].isel(point=p).to_numpy(), ens.census[0, :, -1, 3])
    curve = (ens.census[0, :, :, 3].mean(0) / galaxy.geometry.V0).astype(np.float32)
    np.testing.assert_array_equal(flat["v_curve"].isel(point=p).to_numpy(), curve)
    # The history has observers, TCs and clusters to test (else the atlas tests test nothing).
    assert flat["n_observers"].sum() > 0 and flat["n_clusters"].sum() > 0
    assert flat["n_candidates"].sum() > flat["n_observers"].sum()


def test_blocks_of_points_merge_bitwise_to_the_whole_atlas(flat):
    parts = [small_atlas(process_index=i, process_count=3) for i in range(3)]
    assert [p.sizes["point"] for p in parts] == [2, 2, 2]
    merged = inf.merge_atlas(parts[::-1])
    for name in flat.data_vars:
        np.testing.assert_array_equal(merged[name].to_numpy(), flat[name].to_numpy(), err_msg=name)
    with pytest.raises(ValueError, match="missing"):
        inf.merge_atlas(parts[:2])
    with pytest.raises(ValueError, match="overlap"):
        inf.merge_atlas([parts[0], parts[0], parts[1], parts[2]])


def test_finished_points_resume_and_foreign_points_are_redone(flat, tmp_path, monkeypatch):
    work = tmp_path / "points"
    first = small_atlas(work_dir=work, process_index=0, process_count=2)  # points 0, 2, 4 only
    assert sorted(p.name for p in work.iterdir()) == [f"point00000{i}.npz" for i in (0, 2, 4)]
    calls = []
    real = inf.PointSimulator.__call__
    monkeypatch.setattr(inf.PointSimulator, "__call__", lambda self, th: calls.append(th) or real(self, th))
    whole = small_atlas(work_dir=work)
    assert len(calls) == 3  # points 1, 3, 5; 0, 2, 4 were loaded
    for name in flat.data_vars:
        np.testing.assert_array_equal(whole[name].to_numpy(), flat[name].to_numpy(), err_msg=name)
    np.testing.assert_array_equal(first["v_now"].to_numpy(), flat["v_now"].isel(point=[0, 2, 4]).to_numpy())
    calls.clear()
    galaxy, space = setting()
    inf.atlas_points(galaxy, NO_RESETS, space, (2, 3), runs=3, seed=6, tests=TESTS, chunk_steps=25,
                     progress=False, work_dir=work)
    assert len(calls) == 6  # another seed: no finished point of this atlas


def test_probabilities_and_standard_errors_of_a_constructed_atlas(flat):
    ds = flat.copy(deep=True)
    ds["v_now"][:] = 0.0
    ds["v_now"][0] = [0.1, 0.3, 0.5]  # 1 of 3 below θ = 0.2
    ds["sun_silent"][:] = 1.0
    ds["v_max_window"][:] = 0.0
    ds["n_observers"][:] = 0
    ds["n_observers"][0] = [2, 0, 4]
    ds["n_observers_silent"][0] = [1, 0, 4]
    ds["n_observers_never_held"][0] = [0, 0, 0]
    ds["n_candidates"][:] = 10
    ds["n_candidates_silent"][:] = 10
    ds["n_candidates_never_held"][:] = 10
    ds["n_candidates_never_held"][1] = 0
    s = inf.summaries(ds)
    np.testing.assert_allclose(s["p_global"][0], 1 / 3)
    np.testing.assert_allclose(s["p_global_se"][0], np.sqrt(1 / 3 * 2 / 3 / 3))
    assert s["p_global"][1] == 1.0 and s["p_global_se"][1] == 0.0
    # pooled: (1 + 0 + 4) / (2 + 0 + 4); SE of the ratio estimator
    p = 5 / 6
    resid = np.array([1, 0, 4]) - p * np.array([2, 0, 4])
    np.testing.assert_allclose(s["p_observer_silence"][0], p)
    np.testing.assert_allclose(s["p_observer_silence_se"][0], np.sqrt((resid**2).sum() / 6) / 2)
    assert s["p_hart"][0] == 0.0 and not s["consistent_hart"][0]
    assert np.isnan(s["p_observer_silence"][2]) and not s["consistent_observer_silence"][2]
    # consistent_all asks the tests every point answers: global (point 0: p = 1/3), window,
    # Sun and the candidates' tests (point 1 fails the candidates' Hart test).
    assert s["consistent_all"][0] and not s["consistent_all"][1]
    assert s["p_candidate_hart"][1] == 0.0 and s["p_candidate_silence"][1] == 1.0


def test_the_assembled_atlas_is_labelled_and_round_trips(flat, tmp_path):
    ds = inf.assemble_atlas(flat)
    assert ds["p_global"].dims == ("tau_134_234", "tau_310")
    assert ds["v_now"].dims == ("tau_134_234", "tau_310", "run")
    assert ds["tau_310"].attrs["units"] == "yr"
    np.testing.assert_allclose(ds["log10_tau_310"].to_numpy(), [6.5, 7.0, 7.5])
    np.testing.assert_allclose(ds["tau_310"].to_numpy(), 10 ** np.array([6.5, 7.0, 7.5]))
    # Point (1, 2) of the grid is flat point 5 (C order).
    np.testing.assert_array_equal(ds["v_now"].isel(tau_134_234=1, tau_310=2).to_numpy(),
                                  flat["v_now"].isel(point=5).to_numpy())
    path = inf.save_atlas(ds, tmp_path / "atlas.nc")
    back = xr.open_dataset(path, engine="h5netcdf")
    np.testing.assert_array_equal(back["p_global"].to_numpy(), ds["p_global"].to_numpy())
    assert json.loads(back.attrs["tests"])["radius_kpc"] == 1.0
    with pytest.raises(ValueError, match="not a ghz_jax atlas"):
        xr.Dataset({"x": ("a", [1])}).to_netcdf(tmp_path / "other.nc", engine="h5netcdf")
        inf.open_atlas(tmp_path / "other.nc")


def test_figures_of_an_atlas(flat, tmp_path):
    from ghz_jax.plots import write_atlas_figures

    paths = write_atlas_figures(inf.assemble_atlas(flat), tmp_path)
    assert {p.name for p in paths} >= {"atlas_p_global.png", "atlas_p_hart.pdf", "atlas_v_now_mean.png"}
    column = inf.assemble_atlas(flat).isel(tau_310=[1])  # one τ_310: nothing to map, lines
    paths = write_atlas_figures(column, tmp_path / "column")
    assert sorted(p.name for p in paths) == ["atlas_lines.pdf", "atlas_lines.png"]


def test_the_map_draws_every_boundary_trace_it_holds(flat):
    """Bisection, plain and safeguarded Newton are drawn where they have a root; a trace with
    none (NaN everywhere) is left out of the map and its legend."""
    from matplotlib.figure import Figure

    from ghz_jax.plots import plot_atlas_map

    ds = inf.assemble_atlas(flat).assign(
        boundary_bisection=("boundary", [np.nan, 7.4]), boundary_newton=("boundary", [np.nan, np.nan]),
        boundary_safeguarded=("boundary", [7.2, 7.39]), boundary_log10_tau_310=("boundary", [6.5, 7.0]))
    ax = Figure().subplots()
    plot_atlas_map(ds, "p_global", ax)
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert set(lines) == {"bisection", "safeguarded"}
    np.testing.assert_array_equal(lines["safeguarded"].get_xdata(), [7.2, 7.39])
    np.testing.assert_array_equal(lines["safeguarded"].get_ydata(), [6.5, 7.0])


@pytest.mark.parametrize("key, value, match", [
    ("atlas.lower", "[7.0]", "needs 2 entries"),
    ("atlas.points", "[0, 3]", "in \\[1, 1000\\]"),
    ("atlas.free", '["P_999"]', "P_999"),
    ("atlas.threshold", "0", "threshold"),
    ("atlas.r_sun_kpc", "12.0", "GHZ annulus"),
    ("run.kernel", '"exact"', "needs \"clock\""),
])
def test_bad_atlas_configuration_names_the_key(key, value, match):
    from ghz_jax import io

    cfg = io.apply_overrides(io.preset_config("quick"), [f"{key}={value}"])
    if key == "atlas.free":
        cfg = io.apply_overrides(cfg, ["atlas.lower=[7.0]", "atlas.upper=[8.0]", "atlas.points=[2]"])
    with pytest.raises(io.ConfigError, match=match) as e:
        inf.atlas_setup(io.resolve(cfg))
    assert e.value.key == key


def _cli(*args, timeout=600):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "ghz_jax.cli", *args], env=env, capture_output=True,
                          text=True, timeout=timeout)


CLI_SETTING = ["--set", "grid.cells_per_kpc=2", "--set", "time.t_now=40", "--set", "run.runs=2",
               "--set", "run.snapshot_epochs=[]",
               "--set", "habitability.onset=\"immediate\"", "--set", "tensor.unit=\"Myr\"",
               *[x for k, v in TAUS_MYR.items() for x in ("--set", f"tensor.timescales.{k}=[{v}, 0]")],
               "--set", "atlas.points=[2, 2]", "--set", "atlas.lower=[6.5, 6.5]",
               "--set", "atlas.upper=[7.5, 7.5]", "--no-progress", "--no-compile-cache"]


def _free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # 62 s; the block merge is tested alone above, the two-process launch
# in tests/ensemble/test_sharding.py
def test_cli_atlas_two_processes_merge_to_the_single_process_atlas(tmp_path):
    """``ghz-jax atlas --distributed`` on two local processes (coordinator on loopback), then
    ``ghz-jax merge``: bitwise the atlas of one process; ``ghz-jax plot`` draws its maps."""
    one = _cli("atlas", *CLI_SETTING, "--out", str(tmp_path / "one.nc"), "--figures", str(tmp_path / "fig"))
    assert one.returncode == 0, one.stderr[-2000:]
    assert (tmp_path / "fig" / "atlas_p_global.png").exists()
    assert not (tmp_path / "one.nc.points").exists()  # removed once the atlas is saved
    address = f"127.0.0.1:{_free_port()}"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    procs = [subprocess.Popen([sys.executable, "-m", "ghz_jax.cli", "atlas", *CLI_SETTING,
                               "--out", str(tmp_path / "mh.nc"), "--distributed", "--coordinator",
                               address, "--num-processes", "2", "--process-id", str(i)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    parts = [str(tmp_path / f"mh.part00{i}-of-002.nc") for i in range(2)]
    assert not (tmp_path / "mh.nc.points").exists()  # each part holds its points durably
    merged = _cli("merge", *parts, "--out", str(tmp_path / "merged.nc"))
    assert merged.returncode == 0, merged.stderr
    a, b = inf.open_atlas(tmp_path / "one.nc"), inf.open_atlas(tmp_path / "merged.nc")
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].to_numpy(), b[name].to_numpy(), err_msg=name)
    plot = _cli("plot", str(tmp_path / "merged.nc"), "--out", str(tmp_path / "fig2"))
    assert plot.returncode == 0 and (tmp_path / "fig2" / "atlas_p_hart.png").exists(), plot.stderr


def test_atlas_counts_are_the_data_of_each_probability(flat):
    ds = inf.assemble_atlas(flat)
    for test in ("p_global", "p_sun_silence", "p_candidate_silence", "p_candidate_hart", "p_joint"):
        theta, k, n = inf.atlas_counts(ds, test)
        p = ds[test].stack(point=ds[test].dims).to_numpy()
        keep = np.isfinite(p)
        assert theta.shape == (int(keep.sum()), 2) and np.all(k <= n)
        np.testing.assert_allclose(k / n, p[keep], err_msg=test)
    with pytest.raises(ValueError, match="allowed"):
        inf.atlas_counts(ds, "p_nothing")


def test_a_boundary_root_that_did_not_converge_is_not_drawn():
    from ghz_jax.inference._boundary import BoundaryTrace, Root

    trace = BoundaryTrace(np.array([6.0, 6.9, 7.6]),
                          [None, Root(8.42, 20, False), Root(8.69, 1, True)],
                          [None, Root(7.65, 7, True), Root(8.68, 7, True)], np.zeros((3, 2)))
    np.testing.assert_array_equal(trace.newton, [np.nan, np.nan, 8.69])
    np.testing.assert_array_equal(trace.bisection, [np.nan, 7.65, 8.68])
    assert trace.newton_roots[1].theta == 8.42  # the last iterate stays on record


def test_the_panspermia_timescale_is_an_atlas_axis():
    """``P_012=P_013=P_014`` (weighted by the stellar density, docs/model.md §15) as a free
    axis: each point equals an independent run of its tensor with the same keys, and a faster
    panspermia leaves more TCs at t_now (the axis does something)."""
    galaxy = Galaxy(Geometry(cells_per_kpc=2.0), t_now=T_NOW, habitability=Habitability(onset="immediate"))
    taus = {**TAUS_MYR, "P_010": 60.0, "P_012": 20.0, "P_013": 20.0, "P_014": 20.0}
    space = ParameterSpace(TransitionTensor.from_timescales(taus, unit="Myr"),
                           ["P_012=P_013=P_014"], lower=[6.5], upper=[8.5])
    atlas, runs = _atlas_and_runs(galaxy, space)
    for p, ens in enumerate(runs):
        np.testing.assert_array_equal(atlas["n_tc"].isel(point=p).to_numpy(), ens.census[0, :, -1, 3])
    assert atlas["n_tc"].isel(point=0).sum() > atlas["n_tc"].isel(point=1).sum()


def _atlas_and_runs(galaxy, space):
    """A 2-point atlas over one axis, and an independent run of each point with its keys."""
    atlas = inf.atlas_points(galaxy, NO_RESETS, space, (2,), runs=3, seed=5, tests=TESTS,
                             chunk_steps=30, progress=False)
    spec = RunSpec(runs=3, seed=5, kernel=ClockKernel(), snapshot_epochs=(T_NOW,))
    return atlas, [simulate(galaxy, space.to_tensor(theta), NO_RESETS, spec, progress=False)
                   for theta in inf.grid_points(space, (2,))]


def test_on_a_disk_the_global_tests_are_given_over_the_ghz_and_over_the_disk(tmp_path):
    """``grid.beyond_ghz`` (docs/model.md §16): the disk variables of a point are those of an
    independent run with the same keys, and the disk tests and ``consistent_all_disk`` are
    the GHZ's definitions with V/V_disk."""
    geo = Geometry(2.0, beyond_ghz=True)
    galaxy = Galaxy(geo, t_now=T_NOW, habitability=Habitability(onset="immediate"))
    base = TransitionTensor.from_timescales({**TAUS_MYR, "P_034": 10.0}, unit="Myr")
    space = ParameterSpace(base, ["P_134=P_234=P_034"], lower=[6.5], upper=[7.5])
    flat, runs = _atlas_and_runs(galaxy, space)
    for p, ens in enumerate(runs):
        np.testing.assert_array_equal(flat["v_now"].isel(point=p).to_numpy(), ens.v_over_v0[0, :, -1])
        np.testing.assert_array_equal(flat["v_now_disk"].isel(point=p).to_numpy(),
                                      ens.v_over_v_disk[0, :, -1])
    assert flat["v_now_disk"].max() > 0 and not np.array_equal(flat["v_now_disk"], flat["v_now"])
    out = inf.summaries(flat)
    np.testing.assert_array_equal(out["p_global_disk"], (flat["v_now_disk"] < TESTS.threshold).mean("run"))
    expect = np.logical_and.reduce([out["consistent_global_disk"], out["consistent_global_window_disk"]]
                                   + [out["consistent_" + t.removeprefix("p_")] for t in inf.ALL_TESTS[2:]])
    np.testing.assert_array_equal(out["consistent_all_disk"], expect)
    from ghz_jax.plots import write_atlas_figures

    atlas = inf.assemble_atlas(flat)
    assert atlas["p_global_disk"].attrs["long_name"].startswith("P(V/V_disk")
    assert [p.name for p in write_atlas_figures(atlas, tmp_path)] == ["atlas_lines.png", "atlas_lines.pdf"]

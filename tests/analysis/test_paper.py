"""The analysis behind the paper's figures (ghz_jax.analysis._paper) on small hand-made
ensembles: readers of an ensemble's configuration, the cluster analysis of one tensor point
and its statistics (docs/model.md §6, §8)."""

from __future__ import annotations

import copy
import subprocess
import sys

import numpy as np
import pytest

from ghz_jax import analysis as gan
from ghz_jax.analysis import (
    alpha_over_epochs,
    fit_alpha_lsq,
    fit_alpha_mle,
    label_clusters,
)
from ghz_jax.ensemble import Ensemble
from ghz_jax.model import T_OFFSET_GYR, Geometry

GEO = Geometry(cells_per_kpc=2.0)  # a 40 x 40 box
EPOCHS = (800, 900, 1000)
T_NOW, RUNS = 1000, 2


def _lattices(seed: int, density: float = 0.3) -> np.ndarray:
    """``(RUNS, n, n)`` lattices: σ = 3 on a random share of the active cells, else 1."""
    rng = np.random.default_rng(seed)
    lat = np.where(GEO.active & (rng.random((RUNS, *GEO.shape)) < density), 3, 1).astype(np.uint8)
    lat[:, ~GEO.active] = 4
    return lat


def _ensemble(empty_epoch: int | None = None, config: dict | None = None, points: int = 1) -> Ensemble:
    snaps = {}
    for i, ep in enumerate(EPOCHS):
        lat = np.stack([_lattices(10 * p + i) for p in range(points)])
        if ep == empty_epoch:
            lat[lat == 3] = 1
        snaps[ep] = {"lattice": lat, "tc_age": np.where(lat == 3, 5, -1).astype(np.int16)}
    census = np.zeros((points, RUNS, T_NOW + 1, 4), np.int32)
    census[..., 3] = np.arange(T_NOW + 1)
    grid = {"cells_per_kpc": GEO.cells_per_kpc, "r_inner_kpc": GEO.r_inner_kpc, "r_outer_kpc": GEO.r_outer_kpc}
    cfg = {"grid": grid, **(config or {})}
    return Ensemble(census, snaps, int(GEO.active.sum()), cfg, {"wall_s": 1.0})


def _masses(lattice: np.ndarray) -> np.ndarray:
    labels, n = label_clusters((lattice == 3) & GEO.active, 8)
    return np.bincount(labels.ravel(), minlength=n + 1)[1:]


# ----------------------------------------------------------------------------- alpha_over_epochs
def test_alpha_over_epochs_pools_a_stack_of_lattices():
    lat = _lattices(0)
    pooled = np.concatenate([_masses(lat[0]), _masses(lat[1])])
    ((epoch, fit),) = alpha_over_epochs({900: lat}, GEO.active, method="mle", s_min=2, n_boot=20, seed=3)
    assert epoch == 900
    assert fit == fit_alpha_mle(pooled, 2, n_boot=20, seed=3)
    ((_, one),) = alpha_over_epochs([(900, lat[1])], GEO.active, method="lsq")
    assert one == fit_alpha_lsq(_masses(lat[1]), 1)


def test_alpha_over_epochs_on_error():
    empty = np.ones(GEO.shape, np.uint8)
    with pytest.raises(ValueError, match="epoch 5"):
        alpha_over_epochs({5: empty}, GEO.active)
    fits = alpha_over_epochs({5: empty, 3: _lattices(1)[0]}, GEO.active, method="lsq", on_error="none")
    assert [e for e, _ in fits] == [3, 5] and fits[0][1] is not None and fits[1][1] is None
    with pytest.raises(ValueError, match="on_error"):
        alpha_over_epochs({5: empty}, GEO.active, on_error="skip")


# ----------------------------------------------------------------------------- analyse
def test_analyse_fits_every_run_and_the_pool_at_every_epoch():
    ens = _ensemble(empty_epoch=800)
    an = gan.analyse(ens, epoch=940, n_boot=30, seed=1)
    assert an.epoch == 900 and an.runs == RUNS and an.alpha_epochs == list(EPOCHS)
    assert len(an.clusters) == RUNS and an.has_clusters
    np.testing.assert_array_equal(np.sort(an.column("mass", 1)), np.sort(_masses(ens.snapshots[900]["lattice"][0, 1])))
    assert an.column("mass").sum() == sum(_masses(ens.snapshots[900]["lattice"][0, r]).sum() for r in range(RUNS))
    s = an.s_min or 1
    for e, ep in enumerate(EPOCHS):
        lat = ens.snapshots[ep]["lattice"][0]
        if ep == 800:  # no clusters: nan, not an error
            assert np.isnan(an.alpha_t["mle"][:, e]).all() and np.isnan(an.alpha_t_pooled["lsq"][e])
            continue
        for r in range(RUNS):
            f = fit_alpha_mle(_masses(lat[r]), s, n_boot=30, seed=1)
            assert (an.alpha_t["mle"][r, e], an.alpha_t_err["mle"][r, e]) == (f.alpha, f.alpha_err)
            assert an.alpha_t["lsq"][r, e] == fit_alpha_lsq(_masses(lat[r]), 1).alpha
        pooled = np.concatenate([_masses(lat[r]) for r in range(RUNS)])
        f = fit_alpha_mle(pooled, s, n_boot=30, seed=1)
        assert (an.alpha_t_pooled["mle"][e], an.alpha_t_pooled["mle_err"][e]) == (f.alpha, f.alpha_err)
    assert set(an.fits) == {"lsq", "lsq_smin", "mle", "mle_s1"}
    assert all(len(v) == RUNS for v in an.run_fits.values())


def test_analyse_without_snapshots():
    ens = _ensemble()
    bare = Ensemble(ens.census, {}, ens.V0, ens.config)
    an = gan.analyse(bare)
    assert an.epoch is None and not an.has_clusters and an.alpha_epochs == []
    assert [x.size for x in gan.alpha_last_gyr(an, T_NOW)] == [0, 0, 0]


def test_alpha_last_gyr_and_trend():
    an = gan.analyse(_ensemble(), n_boot=5)
    ep, mean, err = gan.alpha_last_gyr(an, T_NOW, "lsq")
    assert list(ep) == list(EPOCHS)
    np.testing.assert_allclose(mean, np.nanmean(an.alpha_t["lsq"], 0))
    np.testing.assert_allclose(err, np.std(an.alpha_t["lsq"], 0, ddof=1) / np.sqrt(RUNS))
    x = np.arange(5.0)
    slope, slope_err = gan.trend(x, 1 + 2 * x)
    assert slope == pytest.approx(2.0) and slope_err == pytest.approx(0.0, abs=1e-12)
    assert all(np.isnan(gan.trend(x[:2], x[:2])))
    assert gan.trend(x, 1 + 2 * x, np.full(5, 0.1))[0] == pytest.approx(2.0)


def test_spanning_and_lengthscales():
    ens = _ensemble()
    an = gan.analyse(ens, alpha_epochs=False, n_boot=5)
    d = gan.spanning_by_point(ens, [an])
    assert set(d) == {"spanning_fraction", "spanning_fraction_literal", "max_span_over_width", "v_over_v0_now"}
    assert 0 <= d["spanning_fraction_literal"][0] <= d["spanning_fraction"][0] <= 1
    assert d["v_over_v0_now"][0] == pytest.approx(T_NOW / ens.V0)
    width = GEO.r_outer_kpc - GEO.r_inner_kpc
    np.testing.assert_array_equal(an.spanning_literal(),
                                  an.column("radial_span_kpc") >= width - gan.LITERAL_SPAN_TOL_KPC)
    edges = gan.lengthscale_edges_kpc(GEO)
    assert edges[0] == pytest.approx(GEO.cell_kpc) and edges[-1] >= 2 * GEO.r_outer_kpc * 10 ** -0.1
    mode = gan.lengthscale_mode_kpc(np.full(7, 1.3), GEO)
    k = np.searchsorted(edges, 1.3) - 1
    assert mode == pytest.approx(np.sqrt(edges[k] * edges[k + 1]))
    top = an.largest_per_run(3)
    assert len(top) == 3 * RUNS and top[0].mass == max(c.mass for c in an.clusters[0])


def test_log_bin_stat():
    x = np.array([1, 1, 1, 20, 20, 30, 30, 500])
    centres, vals = gan.log_bin_stat(x, x * 2.0)
    assert list(vals) == [2.0, 50.0]  # the bin of 500 has one point only
    assert centres[0] == pytest.approx(10 ** 0.125)
    assert [a.size for a in gan.log_bin_stat(np.array([]), np.array([]))] == [0, 0]


# ----------------------------------------------------------------------------- readers
def test_geometry_and_time_readers():
    ens = _ensemble()
    assert gan.geometry_of(ens) == GEO
    assert gan.geometry_of(Ensemble(ens.census, ens.snapshots, ens.V0)) == Geometry(cells_per_kpc=2.0)
    with pytest.raises(ValueError):
        gan.geometry_of(Ensemble(ens.census, {}, ens.V0))
    assert gan.disk_offset_gyr(ens) == T_OFFSET_GYR
    later = _ensemble(config={"time": {"t_offset_gyr": 4}})
    assert gan.disk_offset_gyr(later) == 4.0 and gan.disk_age_of(later, 1000) == pytest.approx(5.0)
    assert gan.last_gyr_mask(ens, 0.5).sum() == 501


def _sweep(taus, unit="Myr", **extra):
    tensor = {"unit": unit, "timescales": {"P_134": [11.0, 1.0], "P_230": [30.0, 5.0]}}
    cfg = {"tensor": tensor, "sweep": {"elements": ["P_134", "P_234"], "tau": list(taus)}, **extra}
    return _ensemble(config=cfg, points=len(taus))


def test_timescale_readers():
    sweep = _sweep([7.0, 11.0, 16.0])
    assert gan.sweep_taus_myr(sweep) == [7.0, 11.0, 16.0]
    assert gan.sweep_taus_myr(_ensemble()) is None
    assert gan.tau_of(sweep, 2, "P_134") == 16.0 and gan.tau_of(sweep, 2, "P_230") == 30.0
    assert gan.tau_of(sweep, 0, "P_010") is None
    in_yr = _sweep([2e7, 1.1e8], unit="yr")
    assert gan.sweep_taus_myr(in_yr) == pytest.approx([20.0, 110.0])
    assert gan.configured_tau_myr(in_yr, "P_230") == pytest.approx(30e-6)
    main = _ensemble(config={"tensor": {"unit": "Myr", "timescales": {"P_134": [11.0, 1.0]}}})
    assert gan.fiducial_tau_myr(main, sweep) == 11.0


def test_default_pairing():
    sweep = _sweep([7.0, 11.0, 16.0])
    one = _ensemble(config={"tensor": {"unit": "Myr", "timescales": {"P_134": [11.0, 1.0]}}})
    assert gan.default_pairing(one, sweep) == (sweep, 1, 0)
    assert gan.default_pairing(one, None) is None
    two = _sweep([30.0, 9.5])
    assert gan.default_pairing(two, sweep) == (two, 0, 1)
    other = _ensemble(config={"tensor": {"unit": "Myr", "timescales": {"P_134": [12.0, 1.0]}}})
    assert gan.default_pairing(other, sweep) is None


def test_merge_sweeps_orders_by_tau_and_refuses_other_settings():
    a, b = _sweep([16.0, 7.0]), _sweep([11.0])
    b.census = b.census + 1
    merged = gan.merge_sweeps([a, b])
    assert merged.config["sweep"]["tau"] == [7.0, 11.0, 16.0]
    np.testing.assert_array_equal(merged.census, np.concatenate([a.census, b.census])[[1, 2, 0]])
    np.testing.assert_array_equal(merged.snapshots[900]["lattice"][1], b.snapshots[900]["lattice"][0])
    assert merged.metadata["merged_from"] == 2 and merged.metadata["points"] == 3
    assert gan.merge_sweeps([a]) is a
    c = _sweep([11.0])
    c.config = copy.deepcopy(c.config)
    c.config["grid"]["r_inner_kpc"] = 5.0
    with pytest.raises(ValueError, match="sweep file 1"):
        gan.merge_sweeps([a, c])
    with pytest.raises(ValueError):
        gan.merge_sweeps([])


def test_paper_numbers_and_layering():
    assert gan.PAPER["V0_R100"] == Geometry(gan.PAPER["cells_per_kpc"]).V0
    assert gan.PAPER["alpha"] == 1.72 and gan.PAPER["tc_onset_step"] == 7000
    code = "import sys, ghz_jax.analysis; sys.exit('matplotlib' in sys.modules or 'ghz_jax.plots' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0, "analysis must not load matplotlib or plots"

"""Colonization beyond the GHZ: a colonizable disk around the annulus (docs/model.md §16).

Laws: a disk of the GHZ's own radii is the GHZ, bit for bit; outside the GHZ no life arises by
itself when ``weights.outside_ghz`` is 0, and with 1 it arises by the GHZ's Markov law; resets
hit every active cell at the per-cell rate; the samplers agree in distribution on a disk; the
outer census survives files, merges, checkpoints and the atlas. Statistical checks use fixed
seeds and 5 binomial or two-sample standard errors (helpers.N_SE)."""

import jax
import numpy as np
import pytest
from helpers import (
    FAST_COLONIZATION,
    NO_RESETS,
    SAMPLERS,
    assert_binomial_counts,
    assert_same_ensemble,
    assert_two_sample_close,
    run_ensemble,
)

from ghz_jax import (
    Galaxy,
    Geometry,
    ParameterError,
    Resets,
    RunSpec,
    TransitionTensor,
    Weights,
    fiducial,
    io,
    simulate,
)
from ghz_jax.ensemble import memory_estimate
from ghz_jax.kernels import make_model
from ghz_jax.model import make_hit_fn

#: Fast Table-2-like dynamics with colonization of lifeless systems (P_034), in Myr.
FAST = {**FAST_COLONIZATION, "P_034": (4, 1)}


def _disk(R=2.0, inner=2.0, outer=15.0):
    return Geometry(R, beyond_ghz=True, disk_inner_kpc=inner, disk_outer_kpc=outer)



# --------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("kw, param", [
    ({"disk_inner_kpc": 6.5}, "disk_inner_kpc"), ({"disk_inner_kpc": -1.0}, "disk_inner_kpc"),
    ({"disk_outer_kpc": 9.0}, "disk_outer_kpc"), ({"disk_outer_kpc": float("inf")}, "disk_outer_kpc"),
    ({"beyond_ghz": "yes"}, "beyond_ghz"),
])
def test_a_disk_that_does_not_contain_the_ghz_is_refused(kw, param):
    with pytest.raises(ParameterError) as err:
        Geometry(2.0, **{"beyond_ghz": True, **kw})
    assert err.value.kind == "Geometry" and [p.param for p in err.value.problems] == [param]


def test_the_disk_widens_the_box_and_keeps_the_ghz_cells():
    geo, ghz = _disk(R=5.0), Geometry(5.0)
    assert geo.n == 150 and ghz.n == 100  # 2 * 15 kpc and 2 * 10 kpc at 5 cells per kpc
    assert geo.V0 == ghz.V0 and geo.n_active == geo.V0 + geo.V_outer
    r = geo.radius_kpc
    np.testing.assert_array_equal(geo.outer, geo.active & ((r < 6.0) | (r >= 10.0)))
    assert np.all(r[geo.active] >= 2.0) and np.all(r[geo.active] < 15.0)
    # Without beyond_ghz the disk radii do nothing (and do not enter the fingerprint).
    assert repr(Geometry(5.0, disk_outer_kpc=20.0)) == repr(ghz)
    assert Geometry(5.0, disk_outer_kpc=20.0).n == ghz.n and ghz.V_outer == 0
    big = _disk(R=25.0)  # the numbers of docs/model.md §16, counted without the lattice
    assert (big.n, big.V0, big.V_outer) == (750, 125_676, 308_252)


# --------------------------------------------------------------------------- bit for bit
@pytest.mark.parametrize("kernel", SAMPLERS, ids=str)
def test_a_disk_of_the_ghzs_own_radii_is_the_ghz_bit_for_bit(kernel):
    """beyond_ghz with the disk = the annulus: the same cells, keys and draws, the same results;
    the outer census is empty (and the biogenesis weight outside acts on no cell)."""
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    args = dict(kernel=kernel, t_now=50, runs=2, seed=4, resets=Resets(2e-3, 2e-3, 0.3), epochs=(0, 50))
    _, plain = run_ensemble(Geometry(3.0), tensor, **args)
    _, same = run_ensemble(_disk(3.0, 6.0, 10.0), tensor, **args)
    assert same.census_outer is not None and not same.census_outer.any() and same.V_outer == 0
    same.census_outer = None
    assert_same_ensemble(plain, same)


# --------------------------------------------------------------------------- laws
@pytest.mark.parametrize("kernel, waiting", [("exact", "memoryless"), ("clock", "memoryless"),
                                             ("relaxed", "memoryless"), ("clock", "uniform")])
def test_no_life_arises_beyond_the_ghz_by_itself(kernel, waiting):
    """Biogenesis and evolution, no colonization, every cell habitable from t = 0: the outer
    region stays lifeless while the GHZ comes alive; with ``outside_ghz = 1`` it is as alive as
    the GHZ, P(still lifeless at t) = exp(−t/τ) (memoryless, spread "none")."""
    tau = 30.0
    tensor = TransitionTensor.from_timescales({"P_010": (tau, 0.0), "P_120": (20.0, 0.0)},
                                              unit="Myr", spread="none", waiting=waiting)
    geo = _disk()
    _, off = run_ensemble(geo, tensor, kernel, t_now=60, onset="immediate")
    assert np.all(off.census_outer[..., 0] == geo.V_outer)  # every outer cell, every step
    assert off.census[0, :, -1, 0].max() < 0.5 * geo.V0  # while the GHZ has come alive
    if waiting != "memoryless":
        return
    _, on = run_ensemble(geo, tensor, kernel, t_now=60, weights=Weights(outside_ghz=1.0), onset="immediate")
    n = 2 * geo.V_outer
    for t in (10, 30, 60):
        lifeless = int(on.census_outer[0, :, t, 0].sum())
        p = np.exp(-t / tau)
        assert_binomial_counts([lifeless, n - lifeless], [p, 1 - p], n, what=f"t = {t}")


def test_a_biogenesis_weight_outside_the_ghz_scales_its_law():
    """``outside_ghz = 0.25``: outside the GHZ P(still lifeless at t) = exp(−0.25·t/τ)."""
    tau = 20.0
    tensor = TransitionTensor.from_timescales({"P_010": (tau, 0.0)}, unit="Myr", spread="none")
    geo = _disk()
    _, ens = run_ensemble(geo, tensor, "exact", t_now=60, weights=Weights(outside_ghz=0.25), onset="immediate")
    n = 2 * geo.V_outer
    for t in (20, 60):
        lifeless = int(ens.census_outer[0, :, t, 0].sum())
        p = np.exp(-0.25 * t / tau)
        assert_binomial_counts([lifeless, n - lifeless], [p, 1 - p], n, what=f"t = {t}")


def test_a_timer_takes_only_an_outside_weight_of_zero_or_one():
    timer = TransitionTensor.from_timescales({"P_010": (30.0, 10.0)}, unit="Myr", waiting="uniform")
    with pytest.raises(ParameterError) as err:
        make_model(Galaxy(_disk(), t_now=10, weights=Weights(outside_ghz=0.5)), NO_RESETS, timer)
    assert [p.param for p in err.value.problems] == ["outside_ghz"]
    make_model(Galaxy(_disk(), t_now=10, weights=Weights(outside_ghz=1.0)), NO_RESETS, timer)


def test_resets_hit_the_outer_region_at_the_per_cell_rate():
    """Supernovae only, Γ = 0.02 per cell per Myr at t_now: a cell away from the edges is hit
    with probability 1 − exp(−Γ) per step, inside the GHZ and outside it alike."""
    geo = _disk(R=4.0)
    galaxy = Galaxy(geo, t_now=100)
    gamma = 0.02
    hit_fn = jax.jit(make_hit_fn(Resets(sn_rate=gamma, grb_rate=0.0), galaxy))
    steps = 60
    hits = sum(np.asarray(hit_fn(jax.random.fold_in(jax.random.PRNGKey(5), i), 100)) for i in range(steps))
    p = 1 - np.exp(-gamma * galaxy.sfr_ratio()[100])
    for name, cells in (("GHZ", geo.ghz), ("outside", geo.outer)):
        n = int(cells.sum()) * steps
        k = int(hits[cells].sum())
        assert_binomial_counts([k, n - k], [p, 1 - p], n, what=name)
    assert not hits[~geo.active].any()


def test_tcs_colonize_the_disk_and_the_samplers_agree_there():
    """Colonization of lifeless systems carries TCs beyond the GHZ; the clock kernel and the
    reference step agree in distribution on both censuses, with resets on."""
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    resets = Resets(2e-3, 2e-3, 0.4)
    runs, t_now = 16, 100
    geo = _disk()
    _, c = run_ensemble(geo, tensor, "clock", t_now, runs, seed=1, resets=resets)
    _, e = run_ensemble(geo, tensor, "exact", t_now, runs, seed=2, resets=resets)
    assert c.census_outer[0, :, -1, 3].min() > 0.05 * geo.V_outer  # TCs well beyond the GHZ
    for t in (40, 70, 100):
        for which in ("census", "census_outer"):
            assert_two_sample_close(getattr(c, which)[0, :, t].astype(float),
                                    getattr(e, which)[0, :, t].astype(float), what=f"{which}, t = {t}")
    np.testing.assert_array_equal(c.census.sum(-1), geo.V0)
    np.testing.assert_array_equal(c.census_outer.sum(-1), geo.V_outer)
    v_disk = (c.census[..., 3] + c.census_outer[..., 3]) / geo.n_active
    np.testing.assert_array_equal(c.v_over_v_disk, v_disk)


# --------------------------------------------------------------------------- outputs
@pytest.fixture(scope="module")
def disk_run():
    galaxy = Galaxy(_disk(), t_now=40)
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    cfg = io.preset_config()
    cfg = io.apply_overrides(cfg, ["grid.cells_per_kpc=2", "grid.beyond_ghz=true", "time.t_now=40"])
    return galaxy, tensor, cfg


def test_the_outer_census_survives_the_results_file_and_a_merge(disk_run, tmp_path):
    galaxy, tensor, cfg = disk_run
    parts = []
    for first in (0, 2):
        c = io.apply_overrides(cfg, [f"run.first_run={first}", "run.runs=2"])
        spec = RunSpec(runs=2, first_run=first, chunk_steps=40, snapshot_epochs=(40,))
        ens = simulate(galaxy, tensor, Resets(), spec, progress=False, config=c)
        parts.append(io.save_results(ens, tmp_path / f"part{first}.h5"))
    back = io.load_results(parts[0])
    assert back.census_outer is not None and back.V_outer == galaxy.geometry.V_outer
    with io.open_results(parts[0]) as ds:
        np.testing.assert_array_equal(ds["census_outer"].values, back.census_outer)
        np.testing.assert_allclose(ds["v_over_v_disk"].values, back.v_over_v_disk)
        assert int(ds["disk"].values.sum()) == galaxy.geometry.n_active
        assert int(ds["active"].values.sum()) == galaxy.geometry.V0 == ds.attrs["V0"]
    whole = simulate(galaxy, tensor, Resets(), RunSpec(runs=4, chunk_steps=40, snapshot_epochs=(40,)),
                     progress=False)
    merged = io.merge_results(parts)
    np.testing.assert_array_equal(merged.census_outer, whole.census_outer)
    np.testing.assert_array_equal(merged.census, whole.census)


def test_a_disk_run_resumes_from_its_checkpoint_bit_for_bit(disk_run, tmp_path, monkeypatch):
    import ghz_jax.ensemble._driver as driver

    galaxy, tensor, _ = disk_run
    spec = RunSpec(runs=2, chunk_steps=10, snapshot_epochs=(20, 40))
    reference = simulate(galaxy, tensor, Resets(), spec, progress=False)
    save = driver._save_checkpoint

    def save_then_interrupt(*a, **k):
        save(*a, **k)
        raise KeyboardInterrupt

    path = tmp_path / "ck.h5"
    monkeypatch.setattr(driver, "_save_checkpoint", save_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        simulate(galaxy, tensor, Resets(), spec, progress=False, checkpoint=path)
    monkeypatch.setattr(driver, "_save_checkpoint", save)
    assert_same_ensemble(reference, simulate(galaxy, tensor, Resets(), spec, progress=False,
                                             checkpoint=path))


def test_the_memory_estimate_counts_the_disk():
    tensor = fiducial()
    spec = RunSpec(runs=2, snapshot_epochs=())
    ghz = memory_estimate(Galaxy(Geometry(10.0), t_now=300), tensor, spec)
    disk = memory_estimate(Galaxy(_disk(10.0), t_now=300), tensor, spec)
    geo = _disk(10.0)
    assert disk["census"] == 2 * ghz["census"]  # the GHZ's census and the outer region's
    # The biogenesis element is weighted outside the GHZ: one weight plane more.
    assert disk["tables"] == (15 + 12) * geo.n ** 2 + 4 * geo.n_active

"""The 3-D slab: N_z layers of cubic cells over the annulus (docs/model.md §17).

Laws: one layer is the plane, bit for bit, in every sampler (same keys, same draws); the
26-cell Moore counts and the clock kernel's neighbour lists match brute force; the GRB ball
has the lattice points within its radius, and resets hit a cell at ``Γ·ρ(z)/ρ(0)``;
with forcing off every cell follows the exact one-cell Markov chain, weighted by the vertical
habitability profile; the clock kernel and the reference step agree in distribution on a slab
with colonization and resets. Statistical checks use fixed seeds and 5 binomial or
two-sample standard errors (helpers.N_SE)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    FAST_COLONIZATION,
    NO_RESETS,
    SAMPLERS,
    assert_binomial_counts,
    assert_two_sample_close,
    assert_within_se,
    run_ensemble,
)
from oracles import cell_markov_matrix, distribution_after, moore_counts

from ghz_jax import (
    ClockKernel,
    Galaxy,
    Geometry,
    ParameterError,
    Resets,
    RunSpec,
    TransitionTensor,
    Weights,
    io,
)
from ghz_jax.ensemble import memory_estimate
from ghz_jax.kernels import _clock as clock
from ghz_jax.model import make_hit_fn, perceive
from ghz_jax.model._resets import footprint_offsets, footprint_size




# --------------------------------------------------------------------------- geometry
def test_a_slab_stacks_the_annulus_in_layers_about_the_mid_plane():
    plane, slab = Geometry(5.0), Geometry(5.0, layers=4, scale_height_kpc=0.3)
    assert slab.shape == (4, 100, 100) and slab.n_cells == 4 * 100 * 100
    assert slab.V0 == 4 * plane.V0 and int(slab.ghz.sum()) == slab.V0
    np.testing.assert_allclose(slab.height_kpc, [-0.3, -0.1, 0.1, 0.3])
    np.testing.assert_allclose(slab.layer_weight, np.exp(-np.abs(slab.height_kpc) / 0.3))
    np.testing.assert_allclose(Geometry(5.0, layers=4, vertical="uniform").layer_weight, 1.0)
    np.testing.assert_array_equal(slab.active_index[: plane.V0], plane.active_index)
    np.testing.assert_array_equal(np.flatnonzero(slab.active.ravel()), slab.active_index)
    assert slab.weighted_active == pytest.approx(slab.layer_weight.sum() * plane.V0)
    # The plane's fingerprint does not see the slab's fields.
    assert repr(Geometry(5.0, scale_height_kpc=0.5)) == repr(plane)
    # The full thin disk at R = 25 (+-0.9 kpc, three scale heights): counted without arrays.
    thick = Geometry(25.0, layers=45)
    assert thick.V0 == 45 * 125_676 and thick.n_cells == 45 * 500 * 500


@pytest.mark.parametrize("kw, param", [
    ({"layers": -1}, "layers"), ({"layers": 2.5}, "layers"), ({"layers": True}, "layers"),
    ({"layers": 2, "vertical": "gaussian"}, "vertical"),
    ({"layers": 2, "scale_height_kpc": 0.0}, "scale_height_kpc"),
    ({"layers": 2, "scale_height_kpc": float("inf")}, "scale_height_kpc"),
    ({"cells_per_kpc": 2000.0, "layers": 600}, "layers"),  # 600 x 40000^2 cells: > int32
])
def test_bad_slab_values_are_refused_naming_the_parameter(kw, param):
    with pytest.raises(ParameterError) as err:
        Geometry(**{"cells_per_kpc": 5.0, **kw})
    assert err.value.kind == "Geometry" and [p.param for p in err.value.problems] == [param]


def test_the_slab_is_configured_by_the_grid_keys():
    cfg = io.apply_overrides(io.preset_config(), ["grid.cells_per_kpc=2", "grid.layers=3",
                                                  "grid.scale_height_kpc=0.5"])
    geo = io.resolve(cfg).galaxy.geometry
    assert (geo.layers, geo.vertical, geo.scale_height_kpc) == (3, "exponential", 0.5)
    with pytest.raises(io.ConfigError) as err:
        io.resolve(io.apply_overrides(cfg, ["grid.layers=-2"]))
    assert err.value.key == "grid.layers"


# --------------------------------------------------------------------------- bit for bit
def _squeezed(ens):
    return [ens.census] + [ens.snapshots[e][k].reshape(ens.snapshots[e][k].shape[:2] + (-1,))
                           for e in sorted(ens.snapshots) for k in ("lattice", "tc_age")]


@pytest.mark.parametrize("kernel", SAMPLERS, ids=str)
@pytest.mark.parametrize("correlated", [True, False])
def test_one_layer_is_the_plane_bit_for_bit(kernel, correlated):
    """``layers = 1``: the same cells, keys and draws as the plane (its one layer sits at
    z = 0, where the profile is 1; a GRB ball there is the plane's disc)."""
    tensor = TransitionTensor.from_timescales({**FAST_COLONIZATION, "P_012": (50, 10)}, unit="Myr")
    args = dict(kernel=kernel, t_now=40, runs=2, seed=3, epochs=(0, 40),
                resets=Resets(3e-3, 3e-3, 0.7, correlated=correlated))
    _, plane = run_ensemble(Geometry(3.0), tensor, **args)
    _, one = run_ensemble(Geometry(3.0, layers=1), tensor, **args)
    assert one.snapshots[40]["lattice"].shape[2:] == (1, 60, 60)
    for a, b in zip(_squeezed(plane), _squeezed(one)):
        np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------- neighbourhood
@pytest.mark.parametrize("seed", [0, 1])
def test_26_neighbour_counts_match_brute_force(seed):
    lattice = np.random.default_rng(seed).integers(0, 5, size=(4, 7, 6)).astype(np.uint8)
    got = np.asarray(perceive(jnp.asarray(lattice), (0, 1, 2, 3)))
    assert got.shape == (4, 4, 7, 6)
    for s in range(4):
        np.testing.assert_array_equal(got[s], moore_counts(lattice, s))


def test_clock_neighbours_on_a_slab_match_brute_force():
    galaxy = Galaxy(Geometry(2.0, layers=3), t_now=10)
    tensor = TransitionTensor.from_timescales(FAST_COLONIZATION, unit="Myr")
    tb = clock.clock_tables(galaxy, NO_RESETS, tensor)
    nz, n = 3, galaxy.geometry.n
    cells = [(0, 0, 0), (2, n - 1, n - 1), (1, n // 2, 3), (1, 0, n // 2), (2, 5, 0)]
    idx = np.array([(z * n + y) * n + x for z, y, x in cells] + [tb.N], np.int32)
    got = np.asarray(clock.neighbours(tb, jnp.asarray(idx), 0)).reshape(-1, 26)
    assert np.all(got[-1] == tb.N)
    for row, (z, y, x) in zip(got, cells):
        want = sorted(((z + a) * n + y + b) * n + x + c
                      for a, b, c in itertools.product((-1, 0, 1), repeat=3)
                      if (a, b, c) != (0, 0, 0) and 0 <= z + a < nz and 0 <= y + b < n
                      and 0 <= x + c < n)
        assert sorted(v for v in row if v < tb.N) == want


def test_the_clock_kernels_forcing_count_holds_26_neighbours():
    """A σ = 1 cell inside a 3 × 3 × 3 block of TCs: its flag byte counts 26 (five bits, below
    the hit bit) and its forced threshold moves by 26 neighbour-steps."""
    geo = Geometry(2.0, r_inner_kpc=0.0, layers=3, vertical="uniform")
    galaxy = Galaxy(geo, t_now=10)
    tensor = TransitionTensor.from_timescales(FAST_COLONIZATION, unit="Myr")
    tb = clock.clock_tables(galaxy, NO_RESETS, tensor)
    n, c = geo.n, geo.n // 2
    lat = np.where(geo.active, 0, 4).astype(np.uint8)
    lat[:, c - 1:c + 2, c - 1:c + 2] = 3
    lat[1, c, c] = 1
    rf = jnp.full((1, tb.N), 100.0, jnp.float32)
    out_rf, aux, _ = clock.forced_update(tb, jnp.asarray(lat.reshape(1, -1)), rf,
                                         jnp.zeros((1, 0, tb.N)), jnp.zeros((1, tb.N), jnp.int32), 0)
    centre = (1 * n + c) * n + c
    assert int(aux[0, centre]) & clock.COUNT_MASK == 26 and int(aux[0, centre]) < clock.HIT_BIT
    assert float(out_rf[0, centre]) == 100.0 - 26


# --------------------------------------------------------------------------- resets
@pytest.mark.parametrize("radius, layers", [(0.0, 1), (1.0, 2), (1.5, 5), (2.325, 45), (3.2, 3)])
def test_the_grb_ball_holds_the_lattice_points_within_its_radius(radius, layers):
    m = int(np.floor(radius))
    want = {(a, b, c) for a, b, c in itertools.product(range(-m, m + 1), repeat=3)
            if a * a + b * b + c * c <= radius * radius + 1e-9 and abs(a) < layers}
    got = {tuple(int(v) for v in o) for o in footprint_offsets(radius, layers).T}
    assert got == want and footprint_size(radius, layers) == len(want)


@pytest.mark.parametrize("vertical", ["exponential", "uniform"])
def test_resets_hit_each_layer_at_its_density(vertical):
    """Supernovae only: a cell at height z is hit with probability 1 − exp(−Γ·ρ(z)/ρ(0))."""
    geo = Geometry(3.0, layers=4, vertical=vertical, scale_height_kpc=0.4)
    galaxy = Galaxy(geo, t_now=100)
    gamma, steps = 0.05, 40
    hit_fn = jax.jit(make_hit_fn(Resets(sn_rate=gamma, grb_rate=0.0), galaxy))
    hits = sum(np.asarray(hit_fn(jax.random.fold_in(jax.random.PRNGKey(7), i), 100)) for i in range(steps))
    assert not hits[~geo.active].any()
    for z in range(geo.layers):
        p = 1 - np.exp(-gamma * galaxy.sfr_ratio()[100] * geo.layer_weight[z])
        n = int(geo.plane_active.sum()) * steps
        k = int(hits[z][geo.plane_active].sum())
        assert_binomial_counts([k, n - k], [p, 1 - p], n, what=f"layer {z}")


def test_a_grb_ball_hits_interior_cells_at_the_per_cell_rate():
    """GRBs only, uniform profile: the ball (radius 1.5 cells: 19 cells) centred ∝ density hits
    a cell far from the slab's faces and the annulus' edges at 1 − exp(−Γ)."""
    geo = Geometry(3.0, layers=7, vertical="uniform")
    galaxy = Galaxy(geo, t_now=100)
    gamma, steps = 0.05, 60
    resets = Resets(sn_rate=0.0, grb_rate=gamma, grb_radius_kpc=1.5 / 3.0)
    assert footprint_size(1.5, 7) == 19
    hit_fn = jax.jit(make_hit_fn(resets, galaxy))
    hits = sum(np.asarray(hit_fn(jax.random.fold_in(jax.random.PRNGKey(8), i), 100)) for i in range(steps))
    r = geo.plane_radius_kpc
    interior = (r > 6.0 + 0.6) & (r < 10.0 - 0.6)
    p = 1 - np.exp(-gamma * galaxy.sfr_ratio()[100])
    k = int(hits[2:5][:, interior].sum())
    n = 3 * int(interior.sum()) * steps
    # Hits of one burst are correlated (19 cells at once): widen by the footprint's size.
    assert_within_se(k / n, p, np.sqrt(p * (1 - p) * 19 / n), what="interior hit rate")


# --------------------------------------------------------------------------- laws
@pytest.mark.parametrize("kernel", ["exact", "clock"])
def test_forcing_off_every_cell_follows_the_markov_chain_weighted_by_height(kernel):
    """Intrinsic channels only, every cell's onset at t = 0 with chance ρ(z)/ρ(0): the expected
    census is Σ_z N_plane [w_z p(t) + (1 − w_z) δ_0], p(t) the one-cell chain's law."""
    tensor = TransitionTensor.from_timescales(
        {"P_010": (20.0, 0.0), "P_120": (15.0, 0.0), "P_230": (10.0, 0.0), "P_310": (8.0, 0.0)},
        unit="Myr", spread="none")
    geo = Geometry(2.0, layers=5, scale_height_kpc=0.6)
    _, ens = run_ensemble(geo, tensor, kernel, t_now=40, runs=4, seed=5, onset="immediate")
    Q, N_plane = cell_markov_matrix(tensor), int(geo.plane_active.sum())
    for t in (10, 25, 40):
        p = distribution_after(Q, t)
        mean = np.zeros(4)
        var = np.zeros(4)
        for w in geo.layer_weight:
            q = w * p + (1 - w) * np.eye(4)[0]
            mean += N_plane * q
            var += N_plane * q * (1 - q)
        got = ens.census[0, :, t].astype(float)  # (runs, 4)
        assert_within_se(got.mean(0), mean, np.sqrt(var / got.shape[0]), what=f"t = {t}")


def test_the_samplers_agree_on_a_slab_with_colonization_and_resets():
    tensor = TransitionTensor.from_timescales(FAST_COLONIZATION, unit="Myr")
    resets = Resets(2e-3, 2e-3, 0.5)
    geo = Geometry(2.0, layers=4, scale_height_kpc=0.8)
    _, c = run_ensemble(geo, tensor, "clock", 80, 12, seed=1, resets=resets)
    _, e = run_ensemble(geo, tensor, "exact", 80, 12, seed=2, resets=resets)
    assert c.census[0, :, -1, 3].mean() > 0.02 * geo.V0  # TCs, and colonies, in 3-D
    for t in (30, 55, 80):
        assert_two_sample_close(c.census[0, :, t].astype(float), e.census[0, :, t].astype(float),
                                what=f"t = {t}")
    np.testing.assert_array_equal(c.census.sum(-1), geo.V0)


def test_the_stellar_density_weight_falls_off_with_height():
    geo = Geometry(2.0, layers=3, scale_height_kpc=0.3)
    w = Weights().plane("P_012", geo)
    plane = Weights().plane("P_012", Geometry(2.0))
    np.testing.assert_allclose(w[geo.active], (plane * geo.layer_weight[:, None, None])[geo.active])


def test_the_memory_estimate_counts_every_layer():
    tensor = TransitionTensor.from_timescales(FAST_COLONIZATION, unit="Myr")
    spec = RunSpec(runs=1, kernel=ClockKernel(), snapshot_epochs=(10_000,))
    one = memory_estimate(Galaxy(Geometry(25.0)), tensor, spec)
    thick = memory_estimate(Galaxy(Geometry(25.0, layers=45)), tensor, spec)
    assert thick["state"] == 45 * one["state"]
    assert thick["total"] < 8 * 2**30  # the full thin disk at R = 25 fits this machine

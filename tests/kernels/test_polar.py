"""The polar lattice of a rotating Galaxy (docs/model.md §19).

Laws: the rings tile the annulus in cells of about one ring width, so V0 is the annulus' area
in cells, as on the Cartesian box; the neighbour map and the GRB footprints match brute force
over the true centres at several times, and the neighbour relation is symmetric; a solid body
is back in place, bit for bit, after one turn, and every ring turns at its Ω(r); rotation
moves no state (without forcing a rotating and a fixed run are bitwise equal); with forcing off
each cell follows the one-cell Markov chain; on a 5-cell ring the kernels follow the joint
chain with steps of dt and converge to continuous time; the polar census agrees with the
Cartesian one; the clock kernel and the reference step agree with rotation, resets and
colonization. Statistical checks use fixed seeds and 5 SE (helpers.N_SE)."""

import jax
import jax.numpy as jnp
import numpy as np
import oracles
import pytest
from helpers import (
    FAST_COLONIZATION,
    NO_RESETS,
    assert_binomial_counts,
    assert_sample_mean,
    assert_two_sample_close,
    assert_within_se,
    run_ensemble,
)

from ghz_jax import Galaxy, Geometry, ParameterError, RelaxedKernel, Resets, RunSpec, TransitionTensor, io
from ghz_jax.ensemble import simulate
from ghz_jax.model import (
    Habitability,
    PolarGeometry,
    RotationCurve,
    footprint,
    footprint_cells,
    make_hit_fn,
    polar_neighbours,
    polar_tables,
)

#: Geometries of the brute-force checks: the default annulus, a disk down to r = 0 (rings of
#: 3 and 9 cells), a non-integer ring count and small rings.
SMALL = [(10.0, 6.0, 10.0), (3.0, 0.0, 2.0), (2.0, 0.3, 1.7), (5.0, 1.0, 3.0)]


def _neighbour_pairs(geo, step):
    """``(pairs, repeats)``: the kernels' neighbour relation at ``step`` as a set of ``(a, b)``,
    and the number of cells whose list holds a neighbour twice."""
    nb = np.asarray(polar_neighbours(polar_tables(geo), jnp.arange(geo.n_cells, dtype=jnp.int32), step))
    pairs = {(a, int(b)) for a, row in enumerate(nb) for b in row if b < geo.n_cells}
    repeats = sum(len(set(r[r < geo.n_cells])) != int((r < geo.n_cells).sum()) for r in nb)
    return pairs, repeats


# --------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("R", [10.0, 25.0])
def test_the_rings_tile_the_annulus_in_cells_of_one_ring_width(R):
    geo = PolarGeometry(R)
    assert geo.n_rings == 4 * R and geo.cell_kpc == pytest.approx(1 / R)
    area = np.pi * (10.0**2 - 6.0**2) * R**2  # the annulus in cells of 1/R²
    # Each ring's count is 2π r_i / Δr rounded: V0 is the area to half a cell per ring.
    assert abs(geo.V0 - area) <= geo.n_rings / 2
    # The Cartesian box digitizes the same annulus: the geometric difference is < 0.2 %.
    assert abs(geo.V0 / Geometry(R).V0 - 1) < 2e-3
    arc = 2 * np.pi * geo.ring_radius_kpc / geo.ring_cells
    assert np.all(np.abs(arc / geo.cell_kpc - 1) < 0.01)
    np.testing.assert_array_equal(np.bincount(geo.cell_ring), geo.ring_cells)
    assert geo.V0 == geo.n_cells == int(geo.active.sum()) and not geo.outer.any()


@pytest.mark.parametrize("kw, param", [
    ({"cells_per_kpc": 0.0}, "cells_per_kpc"), ({"r_inner_kpc": 10.0}, "r_inner_kpc"),
    ({"r_outer_kpc": float("inf")}, "r_outer_kpc"), ({"cells_per_kpc": 0.1}, "cells_per_kpc"),
    ({"cells_per_kpc": 2000.0}, "cells_per_kpc"),  # > 65535 cells in the outer ring
])
def test_bad_polar_values_are_refused_naming_the_parameter(kw, param):
    with pytest.raises(ParameterError) as err:
        PolarGeometry(**kw)
    assert err.value.kind == "Geometry" and [p.param for p in err.value.problems] == [param]


@pytest.mark.parametrize("kw, param", [
    ({"curve": "keplerian"}, "curve"), ({"v_c_kms": -1.0}, "v_c_kms"), ({"v_c_kms": 2200.0}, "v_c_kms"),
    ({"r_ref_kpc": 0.0}, "r_ref_kpc"), ({"curve": "table", "radii_kpc": (1.0, 2.0)}, "radii_kpc"),
    ({"curve": "table", "radii_kpc": (2.0, 1.0), "speeds_kms": (200.0, 210.0)}, "radii_kpc"),
    ({"curve": "table", "radii_kpc": (1.0, 2.0), "speeds_kms": (200.0, -5.0)}, "speeds_kms"),
])
def test_bad_rotation_curves_are_refused_naming_the_parameter(kw, param):
    with pytest.raises(ParameterError) as err:
        RotationCurve(**kw)
    assert err.value.kind == "RotationCurve" and [p.param for p in err.value.problems] == [param]


def test_the_rotation_curves_give_the_documented_speeds():
    r = np.array([6.0, 8.0, 10.0])
    flat = RotationCurve()
    np.testing.assert_allclose(flat.speed_kms(r), 220.0)
    # The solar ring turns once in ≈ 223 Myr at 220 km/s (docs/model.md §19.2).
    assert 1 / flat.turns_per_myr(8.0) == pytest.approx(223.4, abs=0.1)
    np.testing.assert_allclose(RotationCurve("solid", 200.0, 8.0).speed_kms(r), [150.0, 200.0, 250.0])
    np.testing.assert_allclose(RotationCurve("none").turns_per_myr(r), 0.0)
    table = RotationCurve("table", radii_kpc=(6.0, 10.0), speeds_kms=(200.0, 240.0))
    np.testing.assert_allclose(table.speed_kms([5.0, 8.0, 12.0]), [200.0, 220.0, 240.0])


# --------------------------------------------------------------------------- neighbours
@pytest.mark.parametrize("args", SMALL, ids=str)
def test_the_neighbour_map_matches_brute_force_at_several_times(args):
    geo = PolarGeometry(*args)
    for step in (0, 17, 1234, 98_765):
        got, repeats = _neighbour_pairs(geo, step)
        near, ambiguous = oracles.polar_brute_neighbours(geo, step)
        assert not (got ^ near) - ambiguous, f"step {step}"
        assert got == {(b, a) for a, b in got} and repeats == 0, f"step {step}"


def test_cells_have_about_eight_neighbours():
    geo = PolarGeometry(10.0)
    pairs, _ = _neighbour_pairs(geo, 500)
    deg = np.bincount([a for a, _ in pairs], minlength=geo.n_cells)
    inner = (geo.cell_ring > 0) & (geo.cell_ring < geo.n_rings - 1)
    assert abs(deg[inner].mean() - 8) < 0.02 and set(np.unique(deg[inner])) <= {7, 8, 9}
    assert set(np.unique(deg[~inner])) <= {4, 5, 6}  # one adjacent ring: 2 + about 3


def test_a_solid_body_is_back_in_place_after_one_turn():
    # v_c at r_ref chosen so that a turn is 256 steps: 2^24 turn units per step, exactly.
    period = 256.0
    v = 2 * np.pi * 8.0 / period / 1.0227121650537077e-3
    geo = PolarGeometry(5.0, 6.0, 10.0, RotationCurve("solid", v, 8.0))
    np.testing.assert_array_equal(geo.turn_rates(), 2**24)
    np.testing.assert_array_equal(geo.phases(256), 0)
    np.testing.assert_array_equal(geo.positions_kpc(256), geo.positions_kpc(0))
    assert _neighbour_pairs(geo, 0) == _neighbour_pairs(geo, 256)
    # Half a turn moves every cell to the opposite side of the Galactic Centre.
    np.testing.assert_allclose(geo.positions_kpc(128), -geo.positions_kpc(0), atol=1e-12)


def test_every_ring_turns_at_its_angular_speed():
    geo = PolarGeometry(10.0)  # flat 220 km/s
    t = 10_000
    theta = 2 * np.pi * geo.rotation.turns_per_myr(geo.ring_radius_kpc)[geo.cell_ring] * t
    c, s = np.cos(theta), np.sin(theta)
    x0, y0 = geo.positions_kpc(0).T
    want = np.stack([c * x0 - s * y0, s * x0 + c * y0], -1)
    # Ω is kept to 2^-33 turns a step: after t steps at most t·2^-33 turns, kpc at r ≤ 10.
    bound = t * 2.0**-33 * 2 * np.pi * 10.0
    assert np.abs(geo.positions_kpc(t) - want).max() < bound


# --------------------------------------------------------------------------- resets
@pytest.mark.parametrize("args, radius", [((10.0, 6.0, 10.0), 0.93), ((10.0, 6.0, 10.0), 2.5),
                                          ((3.0, 0.0, 2.0), 1.7), ((5.0, 1.0, 3.0), 3.2)], ids=str)
def test_the_grb_footprint_holds_the_cells_within_its_radius(args, radius):
    geo = PolarGeometry(*args)
    pt, fp = polar_tables(geo), footprint(geo, radius)
    centres = np.arange(0, geo.n_cells, max(1, geo.n_cells // 200))
    for step in (0, 333):
        out = np.asarray(footprint_cells(pt, fp, jnp.asarray(centres, jnp.int32), step))
        # The disc is inclusive (d ≤ radius, to 1e-9 as on the box): the oracle at radius⁺.
        near, ambiguous = oracles.polar_brute_neighbours(geo, step, radius=np.sqrt(radius**2 + 1e-9))
        want, unsure = {}, {}
        for pairs, into in ((near, want), (ambiguous, unsure)):
            for x, b in pairs:
                into.setdefault(x, {x}).add(b)
        for a, row in zip(centres, out):
            got = row[row < geo.n_cells]
            assert len(set(got)) == got.size
            assert not (set(got) ^ want.get(a, {a})) - unsure.get(a, set())


def test_the_mean_footprint_is_the_measured_one():
    """A_X (the rate's footprint) against the measured footprint of interior centres over
    random rotation phases: the mean cells to within 1 %."""
    geo = PolarGeometry(10.0)
    radius = 2.5
    fp, pt = footprint(geo, radius), polar_tables(geo)
    inner = np.flatnonzero((geo.cell_ring > 3) & (geo.cell_ring < geo.n_rings - 4))
    sizes = [(np.asarray(footprint_cells(pt, fp, jnp.asarray(inner, jnp.int32), s)) < geo.n_cells).sum(1)
             for s in (0, 101, 2024, 7777)]
    assert np.mean(sizes) == pytest.approx(fp.mean_cells, rel=0.01)
    assert abs(fp.mean_cells - np.pi * radius**2) < 1.5  # the disc's area, to its digitization


def test_grbs_hit_interior_cells_at_the_per_cell_rate_on_the_polar_lattice():
    geo = PolarGeometry(3.0)
    galaxy = Galaxy(geo, t_now=100)
    gamma, steps, radius = 0.05, 80, 1.5
    resets = Resets(sn_rate=0.0, grb_rate=gamma, grb_radius_kpc=radius / 3.0)
    hit_fn = jax.jit(make_hit_fn(resets, galaxy))
    hits = sum(np.asarray(hit_fn(jax.random.fold_in(jax.random.PRNGKey(8), i), 100)) for i in range(steps))
    interior = (geo.cell_ring >= 2) & (geo.cell_ring < geo.n_rings - 2)
    p = 1 - np.exp(-gamma * galaxy.sfr_ratio()[100])
    n = int(interior.sum()) * steps
    k = int(hits[interior].sum())
    size = footprint(geo, radius).mean_cells  # hits of one burst are correlated
    assert_within_se(k / n, p, np.sqrt(p * (1 - p) * size / n), what="interior hit rate")


# --------------------------------------------------------------------------- laws
def test_rotation_moves_no_state():
    """Without forcing and with supernovae only (one-cell footprints), neighbours never act:
    a run with a flat rotation curve and one without are bitwise equal, every cell keeping its
    state and age wherever its ring has turned. With colonization the two differ."""
    quiet = TransitionTensor.from_timescales(
        {"P_010": (20.0, 5.0), "P_120": (15.0, 5.0), "P_230": (10.0, 2.0), "P_310": (8.0, 2.0)},
        unit="Myr")
    sn = Resets(sn_rate=0.01, grb_rate=0.0)
    runs = {}
    for curve in ("flat", "none"):
        geo = PolarGeometry(5.0, rotation=RotationCurve(curve))
        fast = TransitionTensor.from_timescales(FAST_COLONIZATION, unit="Myr")
        for name, tensor in (("quiet", quiet), ("fast", fast)):
            runs[curve, name] = run_ensemble(geo, tensor, "clock", t_now=300, runs=2, seed=4,
                                             resets=sn, epochs=(150, 300))[1]
    a, b = runs["flat", "quiet"], runs["none", "quiet"]
    np.testing.assert_array_equal(a.census, b.census)
    for e in (150, 300):
        for f in ("lattice", "tc_age"):
            np.testing.assert_array_equal(a.snapshots[e][f], b.snapshots[e][f])
    assert not np.array_equal(runs["flat", "fast"].census, runs["none", "fast"].census)


@pytest.mark.parametrize("kernel", ["exact", "clock"])
def test_forcing_off_every_polar_cell_follows_the_markov_chain(kernel):
    tensor = TransitionTensor.from_timescales(
        {"P_010": (20.0, 0.0), "P_120": (15.0, 0.0), "P_230": (10.0, 0.0), "P_310": (8.0, 0.0)},
        unit="Myr", spread="none")
    geo = PolarGeometry(3.0)
    _, ens = run_ensemble(geo, tensor, kernel, t_now=40, runs=4, seed=5, onset="immediate")
    Q = oracles.cell_markov_matrix(tensor)
    for t in (10, 25, 40):
        p = oracles.distribution_after(Q, t)
        got = ens.census[0, :, t].astype(float)
        assert_within_se(got.mean(0), geo.V0 * p, np.sqrt(geo.V0 * p * (1 - p) / got.shape[0]),
                         what=f"t = {t}")


#: One ring of 5 cells (ρ = 0.8 ring widths), each a neighbour of the other 4.
RING5 = PolarGeometry(1.0, 0.3, 1.3)
SHORT = {"P_010": (6.0, 0.0), "P_120": (5.0, 0.0), "P_230": (4.0, 0.0), "P_310": (8.0, 0.0),
         "P_134": (3.0, 0.0), "P_234": (3.0, 0.0)}


def _ring5_neighbours():
    near, _ = oracles.polar_brute_neighbours(RING5, 0)
    return [sorted(b for a, b in near if a == c) for c in range(RING5.n_cells)]


@pytest.mark.parametrize("kernel, k", [("exact", 1), ("clock", 1), ("exact", 2), ("clock", 4)])
def test_a_five_cell_ring_follows_the_joint_chain_with_steps_of_dt(kernel, k):
    assert RING5.n_cells == 5 and all(len(n) == 4 for n in _ring5_neighbours())
    tensor = TransitionTensor.from_timescales(SHORT, unit="Myr", spread="none")
    galaxy = Galaxy(RING5, t_now=16, dt_myr=1 / k, habitability=Habitability(onset="immediate"))
    spec = RunSpec(runs=1500, seed=k, chunk_steps=16, kernel=kernel, snapshot_epochs=(16,))
    ens = simulate(galaxy, tensor, NO_RESETS, spec, progress=False)
    law = oracles.joint_chain_census(np.ones(5, bool), tensor, 16 * k, dt=1 / k,
                                     neighbours=_ring5_neighbours())[::k]
    for t in (4, 8, 16):
        assert_sample_mean(ens.census[0][:, t].astype(float), law[t], what=f"{kernel}, 1/{k}, t = {t}")


def test_the_polar_step_converges_to_continuous_time():
    """The largest census error at 4, 8, 16 Myr halves with dt: 0.54, 0.27, 0.13 cells of 5
    for dt = 1, 1/2, 1/4 (3.97 TCs expected at 16 Myr)."""
    tensor = TransitionTensor.from_timescales(SHORT, unit="Myr", spread="none")
    nb = _ring5_neighbours()
    epochs = (4, 8, 16)
    exact = oracles.joint_generator_census(np.ones(5, bool), tensor, epochs, neighbours=nb)
    err = [np.abs(oracles.joint_chain_census(np.ones(5, bool), tensor, 16 * k, 1 / k, nb)
                  [[t * k for t in epochs]] - exact).max() for k in (1, 2, 4)]
    ratios = np.array(err[1:]) / np.array(err[:-1])
    assert np.all((ratios > 0.45) & (ratios < 0.55)), (err, ratios)
    assert err[0] > 0.5 and err[2] < 0.15, err


def test_without_rotation_the_polar_census_is_the_cartesian_one():
    """Same R, colonization and resets: the mean census fractions M_σ/V0 agree (two-sample,
    5 SE); the lattices differ only by the digitization of the annulus' edges (≈ 1/R of the
    cells have 5 neighbours on either lattice, against 3 to 5 on the box)."""
    tensor = TransitionTensor.from_timescales(FAST_COLONIZATION, unit="Myr")
    resets = Resets(2e-3, 2e-3, 0.5)
    polar, cart = PolarGeometry(4.0, rotation=RotationCurve("none")), Geometry(4.0)
    _, p = run_ensemble(polar, tensor, "clock", 120, 16, seed=1, resets=resets)
    _, c = run_ensemble(cart, tensor, "clock", 120, 16, seed=2, resets=resets)
    assert p.census[0, :, -1, 3].mean() > 0.05 * polar.V0
    for t in (40, 80, 120):
        assert_two_sample_close(p.census[0, :, t] / polar.V0, c.census[0, :, t] / cart.V0,
                                what=f"t = {t}")


def test_the_clock_kernel_is_exact_on_a_rotating_polar_lattice():
    tensor = TransitionTensor.from_timescales(FAST_COLONIZATION, unit="Myr")
    resets = Resets(2e-3, 2e-3, 0.5)
    # Fast solid-body rotation (a turn in ≈ 50 Myr) so that the neighbours change every step.
    geo = PolarGeometry(3.0, rotation=RotationCurve("solid", 1000.0, 8.0))
    _, c = run_ensemble(geo, tensor, "clock", 100, 12, seed=1, resets=resets)
    _, e = run_ensemble(geo, tensor, "exact", 100, 12, seed=2, resets=resets)
    assert c.census[0, :, -1, 3].mean() > 0.05 * geo.V0
    for t in (30, 60, 100):
        assert_two_sample_close(c.census[0, :, t].astype(float), e.census[0, :, t].astype(float),
                                what=f"t = {t}")
    np.testing.assert_array_equal(c.census.sum(-1), geo.V0)


# --------------------------------------------------------------------------- configuration
def test_the_polar_lattice_is_configured_by_grid_lattice_and_rotation(tmp_path):
    r = io.resolve({"grid": {"lattice": "polar", "cells_per_kpc": 2.0},
                    "rotation": {"curve": "solid", "v_c_kms": 180.0},
                    "time": {"t_now": 30}, "run": {"runs": 1, "kernel": "clock",
                                                   "snapshot_epochs": [30]}})
    geo = r.galaxy.geometry
    assert isinstance(geo, PolarGeometry) and geo.rotation == RotationCurve("solid", 180.0)
    assert type(io.resolve({}).galaxy.geometry) is Geometry  # the default stays the box
    ens = simulate(r.galaxy, r.tensor, r.resets, r.spec, progress=False, config=r.config)
    path = io.save_results(ens, tmp_path / "polar.h5")
    ds = ens.to_xarray()
    assert ds["lattice"].dims == ("point", "run", "epoch", "cell")
    np.testing.assert_allclose(ds["r_kpc"], geo.radius_kpc)
    back = io.load_results(path)
    np.testing.assert_array_equal(back.snapshots[30]["lattice"], ens.snapshots[30]["lattice"])


@pytest.mark.parametrize("override, key", [
    ({"run": {"kernel": "relaxed"}}, "run.kernel"),
    ({"grid": {"lattice": "polar", "layers": 3}}, "grid.lattice"),
    ({"grid": {"lattice": "polar", "beyond_ghz": True}}, "grid.lattice"),
    ({"grid": {"lattice": "hexagonal"}}, "grid.lattice"),
    ({"rotation": {"curve": "table", "radii_kpc": [1.0]}}, "rotation.radii_kpc"),
])
def test_bad_polar_settings_name_their_key(override, key):
    cfg = {"grid": {"lattice": "polar"}}
    for section, values in override.items():
        cfg.setdefault(section, {}).update(values)
    with pytest.raises(io.ConfigError) as err:
        io.resolve(cfg)
    assert err.value.key == key


def test_the_relaxed_kernel_refuses_the_polar_lattice():
    tensor = TransitionTensor.from_timescales(FAST_COLONIZATION, unit="Myr")
    with pytest.raises(ParameterError, match="Cartesian lattice only"):
        RelaxedKernel().model(Galaxy(PolarGeometry(2.0), t_now=10), NO_RESETS, tensor)

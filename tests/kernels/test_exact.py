"""Tests of ghz_jax.step: perceive, the exact competing-hazards sampler and the laws of docs/model.md §9.

Statistical checks use fixed seeds and a tolerance of helpers.N_SE = 5 binomial standard
errors (a false failure probability of ~6e-7 per comparison for a correct implementation);
the references (Markov chain of one cell, brute-force counts, graph distances) are in
tests/oracles.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ghz_jax import Galaxy, Geometry, RunSpec, TransitionTensor, simulate
from ghz_jax.model import INERT, InputCurve
from ghz_jax.kernels import CellState, make_model
from ghz_jax.model import perceive, sample_exact, table_hazards, tc_age
from ghz_jax.model import PAPER_TABLE2_YR
from helpers import NO_RESETS, assert_binomial_counts
from oracles import (
    cell_markov_matrix,
    chebyshev_bfs,
    competing_hazards,
    distribution_after,
    moore_counts,
    stationary,
)

INTRINSIC = ("P_010", "P_120", "P_230", "P_310")  # the forcing-free elements of Table 2


# --------------------------------------------------------------------------- helpers
def galaxy_habitable_at_start(geometry: Geometry, t_now: int) -> Galaxy:
    """A Galaxy whose PFR puts all its mass on t = 0, through the public curve API only.

    SFR is constant (so SFR(0) > 0, as Galaxy demands); the AMR is [Fe/H] = −2 (P_FE = 0, so
    P_HE = 0) at every lookback age except the oldest, a = t_now·dt, where [Fe/H] = 0
    (P_HE = 0.97). Step t = 1 has a = a_max − 0.001 Gyr, below the 0.0005-Gyr ramp."""
    a_max = t_now / 1000.0
    sfr = InputCurve("sfr", np.array([0.0, a_max + 1.0]), np.array([1.0, 1.0]))
    amr = InputCurve(
        "feh",
        np.array([0.0, a_max - 0.0005, a_max, a_max + 1.0]),
        np.array([-2.0, -2.0, 0.0, 0.0]),
        nonnegative=False,
    )
    g = Galaxy(geometry, t_now=t_now, sfr=sfr, amr=amr)
    pfr = g.pfr()
    assert pfr[0] == 1.0 and np.all(pfr[1:] == 0.0)
    return g


def certain_colonization_tensor(p034=False, conversion="exp"):
    P = np.zeros((4, 4, 6))
    P[1, 3, 4] = P[2, 3, 4] = 1.0
    if p034:
        P[0, 3, 4] = 1.0
    # spread "none", no resets. p = 1 is τ = tiny (h ≈ 8.5e37, "exp") or τ = dt (h = inf,
    # "linear"): both must give certainty.
    return TransitionTensor.from_probabilities(P, conversion=conversion)


def make_state(model, tensor, lattice, t_hab=None):
    lay = model.layout
    hz = table_hazards(tensor, lay, jnp.zeros(len(tensor.elements)))
    lattice = jnp.asarray(lattice, jnp.uint8)
    t_hab = jnp.zeros(lattice.shape, jnp.int32) if t_hab is None else jnp.asarray(t_hab, jnp.int32)
    return CellState(lattice, hz, jnp.zeros(lattice.shape, jnp.int32), t_hab)


def run_steps(model, tensor, state, steps):
    step = jax.jit(model.step_fn)
    key = jax.random.PRNGKey(0)
    states = [state]
    for t in range(steps):
        state = step(state, t, key, tensor)
        states.append(state)
    return states


# --------------------------------------------------------------------------- perceive
@pytest.mark.parametrize("seed", [0, 1])
def test_perceive_matches_brute_force_random_box(seed):
    rng = np.random.default_rng(seed)
    lattice = rng.integers(0, 5, size=(13, 17)).astype(np.uint8)  # 4 = INERT, box border included
    counted = (0, 1, 2, 3)
    got = np.asarray(perceive(jnp.asarray(lattice), counted))
    assert got.shape == (4, 13, 17)
    for c, s in enumerate(counted):
        np.testing.assert_array_equal(got[c], moore_counts(lattice, s))
    # A subset of states, in the order given.
    got = np.asarray(perceive(jnp.asarray(lattice), (3,)))
    np.testing.assert_array_equal(got[0], moore_counts(lattice, 3))
    assert perceive(jnp.asarray(lattice), ()).shape == (0, 13, 17)


def test_perceive_on_annulus_mask():
    geo = Geometry(cells_per_kpc=3)  # 60×60 box, inner hole of radius 18 cells
    rng = np.random.default_rng(2)
    lattice = np.where(geo.active, rng.integers(0, 4, geo.shape), INERT).astype(np.uint8)
    got = np.asarray(perceive(jnp.asarray(lattice), (0, 1, 2, 3)))
    for s in range(4):
        ref = moore_counts(lattice, s)
        np.testing.assert_array_equal(got[s], ref)
    # Cells touching the inner hole or the outer edge exist and have fewer than 8 live
    # neighbours: inert cells never count as any state.
    live = got.sum(0)
    edge = geo.active & (live < 8)
    r = geo.radius_kpc
    assert np.any(edge & (r < 6.5)) and np.any(edge & (r > 9.5))
    # Inside the hole nothing is counted except next to the annulus.
    deep_hole = geo.radius_kpc < 5.5
    assert np.all(live[deep_hole] == 0)


def test_perceive_all_live_box_border():
    lattice = np.ones((6, 7), np.uint8)
    got = np.asarray(perceive(jnp.asarray(lattice), (1,)))[0]
    expected = np.full((6, 7), 8)
    expected[0, :] = expected[-1, :] = expected[:, 0] = expected[:, -1] = 5
    expected[0, 0] = expected[0, -1] = expected[-1, 0] = expected[-1, -1] = 3
    np.testing.assert_array_equal(got, expected)


# --------------------------------------------------------------------------- exact sampler
@pytest.mark.parametrize("hazards", [[0.3, 0.1, 0.0], [0.0, 0.2], [1.5, 0.5, 2.0], [0.02]])
def test_sample_exact_distribution(hazards):
    n = 400_000
    rng = np.random.default_rng(10)
    u = jnp.asarray(rng.random(n), jnp.float32)
    h = jnp.broadcast_to(jnp.asarray(hazards, jnp.float32)[:, None], (len(hazards), n))
    moved, slot = (np.asarray(x) for x in sample_exact(u, h))
    observed = np.array([np.sum(~moved)] + [np.sum(moved & (slot == s)) for s in range(len(hazards))])
    assert_binomial_counts(observed, competing_hazards(hazards), n, what=str(hazards))
    # A zero-hazard slot (leading or trailing) is never chosen.
    for s, hs in enumerate(hazards):
        if hs == 0.0:
            assert not np.any(moved & (slot == s))


def test_sample_exact_edge_uniforms_never_pick_a_zero_slot():
    h = jnp.asarray([[0.3], [0.1], [0.0]], jnp.float32)
    # The threshold exactly as float32 computes it: q = 1 − e^{−H}, H = 0.3 + 0.1 + 0.
    q = np.float32(-jnp.expm1(-jnp.cumsum(h[:, 0])[-1]))
    # Uniforms at and just below the leave threshold, and at 0.
    u = np.array([0.0, np.nextafter(q, np.float32(0)), q, np.nextafter(np.float32(1), np.float32(0))],
                 np.float32)
    hb = jnp.broadcast_to(h, (3, u.size))
    moved, slot = (np.asarray(x) for x in sample_exact(jnp.asarray(u), hb))
    np.testing.assert_array_equal(moved, [True, True, False, False])
    assert slot[0] == 0 and slot[1] == 1  # u → 0 picks the first slot, u → q the last nonzero
    # All-zero hazards: never moves.
    moved, _ = sample_exact(jnp.asarray(u), jnp.zeros((2, u.size)))
    assert not np.any(np.asarray(moved))


# --------------------------------------------------------------------------- intrinsic Markov law
SCALED_TAU_MYR = (50.0, 150.0, 30.0, 10.0)  # P_010, P_120, P_230, P_310: mixes in ~few hundred steps


def fiducial_intrinsic_tensor(conversion="exp"):
    """Table 2's intrinsic elements (mean timescales), no forcing."""
    return TransitionTensor.from_timescales({n: PAPER_TABLE2_YR[n][0] for n in INTRINSIC}, unit="yr",
                                            spread="none", conversion=conversion)


def test_fiducial_stationary_shares_exact():
    taus = [PAPER_TABLE2_YR[n][0] / 1e6 for n in INTRINSIC]  # Myr
    target = np.array([0.0, 3000.0, 600.0, 20.0]) / 3620.0  # docs/model.md §9
    # With p = dt/τ (the "linear" option) the cycle 1→2→3→1 has π_i ∝ 1/p_i = τ_i exactly.
    np.testing.assert_allclose(stationary(cell_markov_matrix(fiducial_intrinsic_tensor("linear"))),
                               target, atol=1e-12)
    # With the default p = 1 − e^{−dt/τ}: π_i ∝ 1/p_i = τ_i + dt/2 + O(dt/τ), so the shares
    # differ from (0, 3000, 600, 20)/3620 by up to 2.5 % (σ = 3); state it exactly.
    Q = cell_markov_matrix(fiducial_intrinsic_tensor("exp"))
    inv_p = 1.0 / (1.0 - np.exp(-1.0 / np.array(taus[1:])))
    np.testing.assert_allclose(stationary(Q), np.concatenate([[0.0], inv_p / inv_p.sum()]), atol=1e-12)
    np.testing.assert_allclose(stationary(Q), target, rtol=0.03, atol=1e-12)


# Both kernels of simulate() ("exact": ghz_jax.step; "clock": ghz_jax.clock) must obey the law.
@pytest.mark.parametrize(
    "kernel, conversion",
    [("exact", "exp"), ("clock", "exp"),
     pytest.param("exact", "linear", marks=pytest.mark.slow),
     pytest.param("clock", "linear", marks=pytest.mark.slow)],
)
def test_intrinsic_only_census_is_markov_chain(kernel, conversion):
    t_now = 1000
    galaxy = galaxy_habitable_at_start(Geometry(cells_per_kpc=10), t_now)
    tensor = TransitionTensor.from_timescales(
        dict(zip(INTRINSIC, SCALED_TAU_MYR)), unit="Myr", spread="none", conversion=conversion
    )
    spec = RunSpec(runs=2, seed=3, chunk_steps=1000, snapshot_epochs=(), kernel=kernel)
    ens = simulate(galaxy, tensor, NO_RESETS, spec, progress=False)
    n = spec.runs * galaxy.geometry.V0
    census = ens.census[0].sum(0)  # (t_now + 1, 4), summed over runs
    assert np.all(census.sum(1) == n)
    Q = cell_markov_matrix(tensor)
    for t in (10, 100, 500, 1000):
        assert_binomial_counts(census[t], distribution_after(Q, t), n, what=f"t={t}")
    # Long run: the census has reached the stationary shares of Q (|e0 Q^1000 − π| < 1e-8).
    pi = stationary(Q)
    np.testing.assert_allclose(distribution_after(Q, t_now), pi, atol=1e-8)
    assert_binomial_counts(census[t_now], pi, n, what="stationary")


@pytest.mark.slow
@pytest.mark.parametrize("kernel", ["exact", "clock"])
def test_intrinsic_only_census_fiducial_timescales(kernel):
    t_now = 10_000
    galaxy = galaxy_habitable_at_start(Geometry(cells_per_kpc=6), t_now)
    tensor = fiducial_intrinsic_tensor()
    spec = RunSpec(runs=4, seed=5, chunk_steps=2500, snapshot_epochs=(), kernel=kernel)
    ens = simulate(galaxy, tensor, NO_RESETS, spec, progress=False)
    n = spec.runs * galaxy.geometry.V0
    census = ens.census[0].sum(0)
    Q = cell_markov_matrix(tensor)
    for t in (100, 1000, 3000, 10_000):
        assert_binomial_counts(census[t], distribution_after(Q, t), n, what=f"t={t}")
    # (Not yet stationary in σ = 0: e^{−10} of the cells are still lifeless at t = 10 000.)
    assert_binomial_counts(census[t_now, 1:], stationary(Q)[1:], n, what="stationary, sigma 1..3")


# --------------------------------------------------------------------------- certain colonization
@pytest.mark.parametrize("conversion", ["exp", "linear"])
def test_certain_colonization_is_a_chebyshev_ball(conversion):
    geo = Geometry(cells_per_kpc=10, r_inner_kpc=0.0, r_outer_kpc=1.0)  # 20×20 disc, no hole
    galaxy = Galaxy(geo, t_now=20)
    tensor = certain_colonization_tensor(conversion=conversion)
    model = make_model(galaxy, NO_RESETS, tensor)
    c = (geo.n // 2, geo.n // 2)
    lattice = np.where(geo.active, 1, INERT)
    lattice[c] = 3
    states = run_steps(model, tensor, make_state(model, tensor, lattice), 12)
    yy, xx = np.indices(geo.shape)
    cheb = np.maximum(np.abs(yy - c[0]), np.abs(xx - c[1]))
    dist = chebyshev_bfs(geo.active, c)
    for t, s in enumerate(states):
        tc = np.asarray(s.lattice) == 3
        if 1 <= t <= 5:
            ball = cheb <= t
            assert np.all(geo.active[ball])  # the ball lies inside the active disc ...
            np.testing.assert_array_equal(tc, ball, err_msg=f"t={t}")  # ... and is the TC set
        # At every t (the ball clipped by the disc edge from t = 7 on): graph distance ≤ t.
        np.testing.assert_array_equal(tc, (dist >= 0) & (dist <= t), err_msg=f"t={t}")
        # TC age = t − (step of arrival) = t − distance.
        age = np.asarray(tc_age(s, t))
        np.testing.assert_array_equal(age[tc], t - dist[tc])
        assert np.all(age[~tc] == -1)
        # Inert cells stay inert; the rest is simple life.
        np.testing.assert_array_equal(np.asarray(s.lattice)[~geo.active], INERT)
        assert np.all(np.asarray(s.lattice)[geo.active & ~tc] == 1)
    assert np.all(np.asarray(states[-1].lattice)[geo.active] == 3)  # whole disc taken


def test_no_colonization_before_habitability_onset():
    geo = Geometry(cells_per_kpc=10, r_inner_kpc=0.0, r_outer_kpc=1.0)
    galaxy = Galaxy(geo, t_now=20)
    tensor = certain_colonization_tensor(p034=True)  # P_034 = 1: even σ = 0 is taken at once
    model = make_model(galaxy, NO_RESETS, tensor)
    c = (geo.n // 2, geo.n // 2)
    lattice = np.where(geo.active, 0, INERT)
    lattice[c] = 3
    t_hab = np.full(geo.shape, 4)
    t_hab[c] = 0
    states = run_steps(model, tensor, make_state(model, tensor, lattice, t_hab), 6)
    yy, xx = np.indices(geo.shape)
    cheb = np.maximum(np.abs(yy - c[0]), np.abs(xx - c[1]))
    for t in range(5):  # steps 0..3 are before the onset: nothing colonized
        assert np.sum(np.asarray(states[t].lattice) == 3) == 1, t
    np.testing.assert_array_equal(np.asarray(states[5].lattice) == 3, cheb <= 1)
    np.testing.assert_array_equal(np.asarray(states[6].lattice) == 3, cheb <= 2)


# --------------------------------------------------------------------------- inactive cells
def test_tc_next_to_inner_hole_never_colonizes_into_it():
    geo = Geometry(cells_per_kpc=3)  # annulus 6–10 kpc in a 60×60 box
    galaxy = Galaxy(geo, t_now=30)
    tensor = certain_colonization_tensor()
    model = make_model(galaxy, NO_RESETS, tensor)
    live = np.asarray(perceive(jnp.asarray(np.where(geo.active, 1, INERT).astype(np.uint8)), (1,)))[0]
    inner_edge = geo.active & (live < 8) & (geo.radius_kpc < 8.0)
    assert inner_edge.sum() > 10
    lattice = np.where(geo.active, 1, INERT)
    lattice[inner_edge] = 3
    states = run_steps(model, tensor, make_state(model, tensor, lattice), 25)
    for s in states:
        lat = np.asarray(s.lattice)
        np.testing.assert_array_equal(lat[~geo.active], INERT)
    # The TCs do spread through the annulus (the rule is live), but only through active cells.
    assert np.all(np.asarray(states[-1].lattice)[geo.active] == 3)
    # (Inert cells after full simulate() runs of both kernels, with resets and every
    # transition active: tests/test_simulation.py::test_snapshots.)

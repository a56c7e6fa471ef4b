"""The NumPy baseline of the benchmarks (benchmarks/numpy_reference.py) implements the same
model as ghz_jax: neighbour counts exactly, certain colonization exactly, and the census
distribution of the full rules (spreads, forcing, onset, correlated resets) statistically
against ghz_jax's reference step, within 5 standard errors per state and epoch."""

import numpy as np

import oracles
from benchmarks.numpy_reference import NumpyModel, moore_counts
from ghz_jax import Galaxy, Geometry, Habitability, Resets, RunSpec, TransitionTensor, simulate
from ghz_jax.model import INERT
from helpers import NO_RESETS, assert_two_sample_close


def test_moore_counts_match_brute_force():
    lattice = np.random.default_rng(0).integers(0, 5, size=(13, 17))  # 4 = INERT
    for s in range(4):
        np.testing.assert_array_equal(moore_counts(lattice == s), oracles.moore_counts(lattice, s))


def test_certain_colonization_is_a_chebyshev_ball():
    geo = Geometry(cells_per_kpc=10, r_inner_kpc=0.0, r_outer_kpc=1.0)  # 20×20 disc, no hole
    galaxy = Galaxy(geo, t_now=20, habitability=Habitability(onset="immediate"))
    P = np.zeros((4, 4, 6))
    P[1, 3, 4] = P[2, 3, 4] = 1.0
    model = NumpyModel(galaxy, NO_RESETS, TransitionTensor.from_probabilities(P))
    rng = np.random.default_rng(1)
    st = model.init(rng)
    c = (geo.n // 2, geo.n // 2)
    st.lattice[geo.active] = 1
    st.lattice[c] = 3
    yy, xx = np.indices(geo.shape)
    cheb = np.maximum(np.abs(yy - c[0]), np.abs(xx - c[1]))
    for t in range(5):
        model.step(st, t, rng)
        ball = cheb <= t + 1
        assert np.all(geo.active[ball])
        np.testing.assert_array_equal(st.lattice == 3, ball, err_msg=f"t={t + 1}")
        np.testing.assert_array_equal(st.lattice[geo.active & ~ball], 1)
        np.testing.assert_array_equal(st.lattice[~geo.active], INERT)
        np.testing.assert_array_equal(st.entered[ball & (cheb > 0)], cheb[ball & (cheb > 0)])


def test_census_distribution_matches_the_exact_step():
    """80 runs of each on a 100×100 box (V0 ≈ 5 000) over 100 steps, with timescales of
    10–20 Myr and raised reset rates so that every state, forced colonization and both reset
    footprints occur many times."""
    galaxy = Galaxy(Geometry(cells_per_kpc=5), t_now=100)
    tensor = TransitionTensor.from_timescales(
        {"P_010": (20.0, 20.0), "P_120": (25.0, 10.0), "P_230": (20.0, 5.0),
         "P_134": (10.0, 3.0), "P_234": (10.0, 3.0), "P_310": (8.0, 3.0)},
        unit="Myr",
    )
    resets = Resets(sn_rate=2e-3, grb_rate=2e-3, grb_radius_kpc=0.7)  # GRB disc of 37 cells
    runs = 80
    ref = simulate(galaxy, tensor, resets, RunSpec(runs=runs, kernel="exact", chunk_steps=100,
                                                   snapshot_epochs=()), progress=False).census[0]
    got = NumpyModel(galaxy, resets, tensor).run(seed=1, runs=runs)
    assert got.shape == ref.shape == (runs, 101, 4)
    np.testing.assert_array_equal(got.sum(-1), galaxy.geometry.V0)
    epochs = [20, 40, 60, 80, 100]
    a, b = got[:, epochs].astype(float), ref[:, epochs].astype(float)
    assert np.all(b[:, -1].mean(0) > 50)  # every state is well populated by the end
    assert_two_sample_close(a, b, what="census (epoch × state), NumPy vs exact step")

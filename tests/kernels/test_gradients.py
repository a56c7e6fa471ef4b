"""Gradient validation of the relaxed sampler (docs/model.md §3, §9).

1. Exact: on a 3 × 3 box whose active cells form a plus (V0 = 5, every cell a Moore neighbour
   of the centre, 4^5 = 1024 joint states), the expected census is ``e0 · Q^t`` of the joint
   chain built from ``step.slot_hazards`` (forced colonization included). Its autodiff
   gradient is the truth; the relaxed estimator's mean over runs must match it.
   Tolerance at the default temperature (0.25): cosine ≥ 0.98 and every component within
   ``0.2 ‖g‖ + 3 SE``. Measured at 8192 runs (experiments/inference_results.md): bias
   (0.01, −0.04, 0.11)‖g‖ (|bias| = 0.12‖g‖), cosine 0.994; the SE at the 2048 runs used
   here is ≈ 0.02‖g‖ per component.
2. Moderate size: central finite differences of the *exact* simulator under common random
   numbers against the relaxed mean gradient (slow: 20 × 20 box).
3. Reverse mode through chunked ``jax.checkpoint`` equals forward mode.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ghz_jax import Galaxy, Geometry, Habitability, Resets, TransitionTensor
from ghz_jax.inference import history_fn, joint_chain_census, keys_for, mean_v_over_v0_fn
from ghz_jax.inference import ParameterSpace

NO_RESETS = Resets(sn_rate=0.0, grb_rate=0.0)
PLUS = Geometry(cells_per_kpc=0.13, r_inner_kpc=0.0, r_outer_kpc=10.0)  # centre + 4 edges
T_NOW = 60
TAUS_MYR = {"P_010": 10.0, "P_120": 15.0, "P_230": 30.0, "P_134": 20.0, "P_234": 20.0, "P_310": 20.0}


def plus_world():
    galaxy = Galaxy(PLUS, t_now=T_NOW, habitability=Habitability(onset="immediate"))
    base = TransitionTensor.from_timescales(TAUS_MYR, unit="Myr", spread="none")
    space = ParameterSpace(base, ["P_134=P_234", "P_310", "P_230"], lower=6.0, upper=9.0)
    return galaxy, space


def test_plus_lattice_is_what_the_chain_assumes():
    assert PLUS.n == 3 and PLUS.V0 == 5
    np.testing.assert_array_equal(PLUS.active, [[0, 1, 0], [1, 1, 1], [0, 1, 0]])


@functools.lru_cache(maxsize=None)
def chain_value_and_grad():
    galaxy, space = plus_world()
    theta0 = space.from_tensor()
    f = jax.jit(jax.value_and_grad(lambda th: joint_chain_census(galaxy, space, th, T_NOW)[-1, 3] / PLUS.V0))
    return theta0, f, *f(theta0)


def test_joint_chain_gradient_matches_its_finite_differences():
    theta0, f, _, g = chain_value_and_grad()
    eps = 1e-2
    fd = [(f(theta0.at[a].add(eps))[0] - f(theta0.at[a].add(-eps))[0]) / (2 * eps) for a in range(3)]
    np.testing.assert_allclose(np.asarray(fd), np.asarray(g), rtol=2e-2, atol=2e-3)


def test_relaxed_mean_gradient_matches_exact_chain_gradient():
    galaxy, space = plus_world()
    theta0, _, v_exact, g_exact = chain_value_and_grad()
    g_exact = np.asarray(g_exact)
    runs = 2048
    hist = history_fn(galaxy, NO_RESETS, space)

    def per_run(theta, key):
        v = hist(theta, key[None])[1][0, -1, 3] / PLUS.V0
        return v, v

    jac = jax.jit(jax.vmap(jax.jacfwd(per_run, has_aux=True), (None, 0)))
    J, v = (np.asarray(a) for a in jac(theta0, keys_for(0, runs)))
    # the forward pass is the exact simulator: its mean is the chain's expectation
    assert abs(v.mean() - float(v_exact)) <= 5 * v.std() / np.sqrt(runs)
    m, se = J.mean(0), J.std(0, ddof=1) / np.sqrt(runs)
    norm = np.linalg.norm(g_exact)
    cos = m @ g_exact / (np.linalg.norm(m) * norm)
    assert cos >= 0.98, (m, g_exact, cos)
    assert np.all(np.abs(m - g_exact) <= 0.2 * norm + 3 * se), (m, g_exact, se)


@pytest.mark.slow  # notebooks/03_gradients.ipynb makes the same check in the default suite
def test_reverse_mode_with_checkpointed_chunks_equals_forward_mode():
    galaxy, space = plus_world()
    keys = keys_for(1, 2)
    theta0 = space.from_tensor()
    fwd = jax.jit(jax.jacfwd(mean_v_over_v0_fn(galaxy, NO_RESETS, space, keys)))(theta0)
    rev = jax.jit(jax.grad(mean_v_over_v0_fn(galaxy, NO_RESETS, space, keys, chunk=7)))(theta0)
    np.testing.assert_allclose(np.asarray(rev), np.asarray(fwd), rtol=1e-4, atol=1e-6)


@pytest.mark.slow
def test_relaxed_gradient_matches_finite_differences_of_exact_simulator():
    """20 × 20 box, 64 runs: relaxed mean gradient vs central differences (±0.05 dex) of the
    exact simulator with the same run keys; agreement within 25 % of ‖g‖ + 4 SE."""
    galaxy = Galaxy(Geometry(cells_per_kpc=1.0), t_now=100, habitability=Habitability(onset="immediate"))
    base = TransitionTensor.from_timescales(
        {"P_010": 20.0, "P_120": 30.0, "P_230": 150.0, "P_134": 20.0, "P_234": 20.0, "P_310": 10.0},
        unit="Myr", spread="none")
    space = ParameterSpace(base, ["P_134=P_234", "P_310"], lower=6.0, upper=9.0)
    theta0 = jnp.asarray([7.5, 7.0])
    runs, d = 64, 0.05
    keys = keys_for(0, runs)
    exact = history_fn(galaxy, NO_RESETS, space, kernel="exact")
    per_run_exact = jax.jit(jax.vmap(lambda th: exact(th, keys)[1][:, -1, 3] / galaxy.geometry.V0))
    pts = jnp.stack([theta0 + s * d * e for e in jnp.eye(2) for s in (1, -1)])
    vals = np.asarray(per_run_exact(pts)).reshape(2, 2, runs)
    fd_runs = (vals[:, 0] - vals[:, 1]) / (2 * d)  # (2, runs)
    fd, fd_se = fd_runs.mean(1), fd_runs.std(1, ddof=1) / np.sqrt(runs)
    relaxed = history_fn(galaxy, NO_RESETS, space)
    J = np.asarray(jax.jit(jax.vmap(jax.jacfwd(
        lambda th, k: relaxed(th, k[None])[1][0, -1, 3] / galaxy.geometry.V0), (None, 0)))(theta0, keys))
    m, se = J.mean(0), J.std(0, ddof=1) / np.sqrt(runs)
    norm = np.linalg.norm(fd)
    assert np.all(np.abs(m - fd) <= 0.25 * norm + 4 * np.hypot(se, fd_se)), (m, se, fd, fd_se)

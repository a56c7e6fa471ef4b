"""Gradient validation of the relaxed sampler (docs/model.md §3, §9).

1. Exact: on a 3 × 3 box whose active cells form a plus (V0 = 5, every cell a Moore neighbour
   of the centre, 4^5 = 1024 joint states), the expected census is ``e0 · Q^t`` of the joint
   chain built from ``step.slot_hazards`` (forced colonization included), checked against the
   independent float64 chain of tests/oracles.py (values, and the autodiff gradient against
   the oracle's central differences). Its autodiff gradient is the truth; the relaxed
   estimator's mean over runs must match it.
   Tolerance at the default temperature (0.25): cosine ≥ 0.98 and every component within
   ``0.2 ‖g‖ + 3 SE``. Measured at 8192 runs (experiments/inference_results.md): bias
   (0.01, −0.04, 0.11)‖g‖ (|bias| = 0.12‖g‖), cosine 0.994; the SE at the 2048 runs used
   here is ≈ 0.02‖g‖ per component.
2. Moderate size: central finite differences of the *exact* simulator under common random
   numbers against the relaxed mean gradient (slow: 20 × 20 box).
3. Reverse mode through chunked ``jax.checkpoint`` equals forward mode.
4. The fused relaxed step (``RelaxedKernel(fused=True)``) and the warm start
   (``rollout(grad_from=…)``) against the same exact gradient and tolerance. Measured at 4096
   runs (fused, seed 0): bias (0.01, −0.07, 0.10)‖g‖, cosine 0.996 (the default: (0.03,
   −0.07, 0.12)‖g‖, 0.994); with ``grad_from = 10`` (8 % of the runs have a TC before it, and
   θ includes P_230, which acts before the first TC) the same to 0.002‖g‖; with
   ``grad_from = 40`` (91 %) (0.07, −0.11, 0.14)‖g‖, cosine 0.994.
"""

import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ghz_jax import Galaxy, Geometry, Habitability, TransitionTensor
from ghz_jax.kernels import RelaxedKernel, rollout
from ghz_jax.inference import history_fn, joint_chain_census, keys_for, mean_v_over_v0_fn
from ghz_jax.inference import ParameterSpace
from helpers import NO_RESETS, assert_sample_mean
import oracles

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


def oracle_census(theta):
    """The oracle's float64 joint-chain census at θ = log10 τ/yr of (P_134 = P_234, P_310,
    P_230), the space of :func:`plus_world` written out by hand."""
    col, life, p230 = (10.0 ** (np.asarray(theta, np.float64) - 6.0)).tolist()
    taus = dict(TAUS_MYR, P_134=col, P_234=col, P_310=life, P_230=p230)
    tensor = types.SimpleNamespace(elements=tuple(taus), tau_myr=np.array(list(taus.values())),
                                   conversion="exp")
    return oracles.joint_chain_census(PLUS.active, tensor, T_NOW)


@pytest.mark.parametrize("theta", [None, (7.8, 6.7, 7.0)])
def test_joint_chain_census_matches_the_oracle(theta):
    """Library (float32, through slot_hazards) against the oracle (float64, from the rules):
    measured agreement 1.5e-5 absolute, 5e-6 relative at θ0."""
    galaxy, space = plus_world()
    theta = space.from_tensor() if theta is None else jnp.asarray(theta)
    got = np.asarray(joint_chain_census(galaxy, space, theta, T_NOW))
    want = oracle_census(np.asarray(theta))
    assert want[-1, 3] > 0.5 and want[-1, 0] < 0.1  # TCs and colonization are exercised
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_joint_chain_gradient_matches_oracle_finite_differences():
    """Autodiff through the library's chain against central differences (±1e-3 dex) of the
    oracle's float64 chain: measured agreement 2e-6 of ‖g‖."""
    theta0, _, _, g = chain_value_and_grad()
    th, eps = np.asarray(theta0, np.float64), 1e-3
    fd = [(oracle_census(th + eps * e)[-1, 3] - oracle_census(th - eps * e)[-1, 3]) / (2 * eps) / PLUS.V0
          for e in np.eye(3)]
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, atol=1e-4 * np.linalg.norm(fd))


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
    assert_sample_mean(v, float(v_exact), what="V/V0(t_now), relaxed forward vs chain")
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


def relaxed_jacobian(kernel, runs, seed=0, grad_from=None):
    """Per-run ``d V/V0(t_now) / dθ`` on the plus world and the forward values."""
    galaxy, space = plus_world()
    model = kernel.model(galaxy, NO_RESETS, space.base)

    def per_run(theta, key):
        cen = rollout(model, space.to_tensor(theta), key, T_NOW, grad_from=grad_from,
                      reattach=kernel.reattach)[1]
        return cen[-1, 3] / PLUS.V0, cen[-1, 3] / PLUS.V0

    jac = jax.jit(jax.vmap(jax.jacfwd(per_run, has_aux=True), (None, 0)))
    return (np.asarray(a) for a in jac(space.from_tensor(), keys_for(seed, runs)))


def assert_matches_exact_chain(J, g_exact):
    """The tolerance of :func:`test_relaxed_mean_gradient_matches_exact_chain_gradient`."""
    runs = J.shape[0]
    m, se = J.mean(0), J.std(0, ddof=1) / np.sqrt(runs)
    norm = np.linalg.norm(g_exact)
    cos = m @ g_exact / (np.linalg.norm(m) * norm)
    assert cos >= 0.98, (m, g_exact, cos)
    assert np.all(np.abs(m - g_exact) <= 0.2 * norm + 3 * se), (m, g_exact, se)


@pytest.mark.parametrize("grad_from", [None, 10])
def test_fused_mean_gradient_matches_exact_chain_gradient(grad_from):
    """RelaxedKernel(fused=True), from t = 0 and warm-started at t = 10 (the derivative of
    the first 10 steps omitted, the hazards drawn before reattached): the exact chain's
    gradient within the default kernel's tolerance; the forward pass is the exact simulator."""
    _, _, v_exact, g_exact = chain_value_and_grad()
    J, v = relaxed_jacobian(RelaxedKernel(fused=True), 2048, grad_from=grad_from)
    assert_sample_mean(v, float(v_exact), what="V/V0(t_now), fused forward vs chain")
    assert_matches_exact_chain(J, np.asarray(g_exact))


def test_fused_reverse_mode_with_checkpointed_chunks_equals_forward_mode():
    """The fused step's custom derivative transposes: jax.grad through chunked checkpoints
    equals jax.jacfwd."""
    galaxy, space = plus_world()
    kernel = RelaxedKernel(fused=True)
    keys = keys_for(1, 2)
    theta0 = space.from_tensor()
    f = mean_v_over_v0_fn(galaxy, NO_RESETS, space, keys, kernel=kernel)
    fwd = jax.jit(jax.jacfwd(f))(theta0)
    rev = jax.jit(jax.grad(mean_v_over_v0_fn(galaxy, NO_RESETS, space, keys, kernel=kernel, chunk=7)))(theta0)
    np.testing.assert_allclose(np.asarray(rev), np.asarray(fwd), rtol=1e-4, atol=1e-6)


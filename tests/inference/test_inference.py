"""Tests of ghz_jax.params and ghz_jax.inference: parameter space, optimistix boundary and fit,
emcee posterior with an HDF5 backend (docs/model.md §2, §7)."""

import functools

import emcee
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ghz_jax import Galaxy, Geometry, Habitability, Resets, TransitionTensor
from ghz_jax import inference as inf
from ghz_jax.inference import ParameterSpace

NO_RESETS = Resets(sn_rate=0.0, grb_rate=0.0)
#: Shortened timescales (Myr): TCs appear within tens of steps; colonization sets V/V0.
TAUS_MYR = {"P_010": 20.0, "P_120": 30.0, "P_230": 150.0, "P_134": 20.0, "P_234": 20.0, "P_310": 10.0}


def world(t_now=100, cells_per_kpc=1.0):
    galaxy = Galaxy(Geometry(cells_per_kpc=cells_per_kpc), t_now=t_now,
                    habitability=Habitability(onset="immediate"))
    return galaxy, TransitionTensor.from_timescales(TAUS_MYR, unit="Myr", spread="none")


# ------------------------------------------------------------------ parameter space
def test_to_tensor_sets_tied_elements_and_keeps_the_rest():
    _, base = world()
    space = ParameterSpace(base, ["P_134=P_234", "P_310"], lower=[6.0, 6.0], upper=[9.0, 8.0])
    assert space.dim == 2 and space.names[0] == "log10 τ[P_134=P_234]/yr"
    t = space.to_tensor(jnp.asarray([7.5, 7.0]))
    want = base.replace(P_134=10**1.5, P_234=10**1.5, P_310=10.0)
    np.testing.assert_allclose(np.asarray(t.tau_myr), np.asarray(want.tau_myr), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(space.from_tensor(t)), [7.5, 7.0], rtol=1e-6)
    batch = space.to_tensor(jnp.asarray([[7.0, 6.5], [8.0, 7.5], [7.5, 7.0]]))
    assert batch.tau_myr.shape == (3, len(base.elements))
    vm = jax.vmap(space.to_tensor)(jnp.asarray([[7.0, 6.5], [8.0, 7.5]]))
    np.testing.assert_allclose(np.asarray(vm.tau_myr), np.asarray(batch.tau_myr[:2]), rtol=1e-6)
    g = jax.grad(lambda th: space.to_tensor(th)["P_134"])(jnp.asarray([7.5, 7.0]))
    p = float(space.to_tensor(jnp.asarray([7.5, 7.0]))["P_134"])
    # p = 1 − exp(−1/τ), τ = 10^(θ − 6) Myr: dp/dθ = −(1 − p)·ln10/τ
    np.testing.assert_allclose(float(g[0]), -(1 - p) * np.log(10) / 10**1.5, rtol=1e-4)
    assert float(g[1]) == 0.0


def test_prior_bounds_and_sampling():
    _, base = world()
    uni = ParameterSpace(base, ["P_310"], lower=6.0, upper=8.0)
    np.testing.assert_allclose(float(uni.log_prior(jnp.asarray([7.0]))), -np.log(2.0), rtol=1e-6)
    assert float(uni.log_prior(jnp.asarray([8.5]))) == -np.inf
    np.testing.assert_array_equal(np.asarray(uni.in_bounds(jnp.asarray([[5.0], [7.0], [9.0]]))),
                                  [False, True, False])
    gau = ParameterSpace(base, ["P_310"], lower=6.0, upper=8.0, prior="gaussian",
                         prior_mean=7.2, prior_sigma=0.3)
    x = np.linspace(6.0, 8.0, 4001)
    dens = np.exp(np.asarray(gau.log_prior(jnp.asarray(x)[:, None])))
    np.testing.assert_allclose(np.trapezoid(dens, x), 1.0, rtol=1e-3)  # truncated, normalized
    s = np.asarray(gau.sample_prior(jax.random.PRNGKey(0), 4000))
    assert s.shape == (4000, 1) and np.all((s >= 6.0) & (s <= 8.0))
    assert abs(s.mean() - 7.2) < 0.03


def test_bad_parameter_space_names_every_problem():
    _, base = world()
    with pytest.raises(ValueError) as e:
        ParameterSpace(base, ["P_999", "P_310", "P_310"], lower=8.0, upper=7.0, prior="flat")
    msg = str(e.value)
    for part in ("P_999", "appears twice", "lower < upper", "prior="):
        assert part in msg


# ------------------------------------------------------------------ optimistix
def test_newton_boundary_on_relaxed_agrees_with_bisection_on_exact():
    """Threshold V/V0(t_now) = 0.3 on a 20 × 20 box: Newton (relaxed, forward-mode) and
    Bisection (exact), same run keys per seed, 3 seeds × 12 runs. They must agree within the
    Monte Carlo error (3 combined standard errors over seeds), and the Newton root must also
    solve the *exact* model's equation (the straight-through forward pass is exact)."""
    galaxy, base = world()
    space = ParameterSpace(base, ["P_134=P_234"], lower=6.5, upper=8.5)
    ftol = 0.02
    res = inf.boundary_by_seed_batches(galaxy, NO_RESETS, space, 0.3, seeds=range(3), runs=12,
                                       theta0=7.4, lower=7.0, upper=8.2, ftol=ftol)
    (mn, sn), (mb, sb) = res.newton_mean_sem, res.bisection_mean_sem
    assert 7.0 < mn < 8.2 and 7.0 < mb < 8.2
    assert abs(mn - mb) <= 3 * np.hypot(sn, sb) + 1e-3, (res.newton, res.bisection)
    assert all(r.ok for r in res.bisection_roots)
    f = jax.jit(inf.mean_v_over_v0_fn(galaxy, NO_RESETS, space, inf.keys_for(0, 12), kernel="exact"))
    root = res.newton_roots[0]
    if root.ok:
        assert abs(float(f(jnp.asarray([root.theta]))) / 0.3 - 1) < ftol


def test_least_squares_recovers_known_timescales():
    """Synthetic census curve from the exact model at θ* = (7.5, 7.0) (seed 100), fitted with
    the relaxed model on other run keys (seed 1) by Levenberg–Marquardt from (7.7, 7.2):
    recovered within 0.1 dex (the seed-to-seed scatter at this size is ≈ 0.03 dex)."""
    galaxy, base = world()
    space = ParameterSpace(base, ["P_134=P_234", "P_310"], lower=[6.5, 6.5], upper=[8.5, 8.0])
    truth = jnp.asarray([7.5, 7.0])
    epochs = np.linspace(17, 100, 6).astype(int)
    exact = jax.jit(inf.history_fn(galaxy, NO_RESETS, space, kernel="exact"))
    target = inf.census_curve(exact(truth, inf.keys_for(100, 12))[1], galaxy.geometry.V0, epochs)
    sol = inf.fit_census(galaxy, NO_RESETS, space, target, epochs, keys=inf.keys_for(1, 12),
                         theta0=jnp.asarray([7.7, 7.2]))
    assert np.all(np.abs(np.asarray(sol.value) - np.asarray(truth)) < 0.1), sol.value


# ------------------------------------------------------------------ emcee
@functools.lru_cache(maxsize=None)
def emcee_problem():
    galaxy, base = world(t_now=40)
    space = ParameterSpace(base, ["P_134=P_234", "P_310"], lower=[6.5, 6.0], upper=[9.0, 8.0])
    constraint = inf.FermiConstraint(threshold=0.1, eps=0.05, local=True, radius_kpc=1.5)
    log_prob = inf.make_log_prob(galaxy, NO_RESETS, space, constraint, keys=inf.keys_for(0, 2))
    return galaxy, space, log_prob


def test_emcee_vectorized_with_hdf5_backend_resumes_exactly(tmp_path):
    _, space, log_prob = emcee_problem()
    shapes = []

    def counted(thetas):
        shapes.append(np.shape(thetas))
        return log_prob(thetas)

    kw = dict(n_walkers=8, init_center=[8.5, 6.5], init_scale=0.1, seed=3)
    straight = inf.run_emcee(counted, space, n_steps=6, backend_path=tmp_path / "a.h5", **kw)
    # one call per ensemble update: all walkers at start, then each half of the stretch move
    assert set(shapes) == {(8, 2), (4, 2)}
    inf.run_emcee(counted, space, n_steps=3, backend_path=tmp_path / "b.h5", **kw)
    resumed = inf.run_emcee(counted, space, n_steps=3, backend_path=tmp_path / "b.h5", **kw)
    assert resumed.iteration == 6
    np.testing.assert_array_equal(resumed.get_chain(), straight.get_chain())
    reread = emcee.backends.HDFBackend(str(tmp_path / "b.h5"), name="ghz", read_only=True)
    np.testing.assert_array_equal(reread.get_chain(), straight.get_chain())
    summary = inf.posterior_summary(resumed, space)
    assert summary["autocorr_time"].shape == (2,) and summary["n_samples"] == 48
    assert np.all(np.isfinite(resumed.get_log_prob()) | (resumed.get_log_prob() == -np.inf))


def test_log_prob_maps_out_of_bounds_and_nan_to_minus_inf():
    _, _, log_prob = emcee_problem()
    lp = log_prob(np.array([[8.5, 6.5], [9.5, 6.5], [8.5, 5.0], [np.nan, 6.5]]))
    assert np.isfinite(lp[0]) and np.all(lp[1:] == -np.inf)

"""Tests of ghz_jax.params and ghz_jax.inference: parameter space, optimistix boundary and fit,
emcee posterior with an HDF5 backend (docs/model.md §2, §7)."""

import functools

import emcee
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from scipy import stats

from ghz_jax import Galaxy, Geometry, Habitability, TransitionTensor
from ghz_jax import inference as inf
from ghz_jax.inference import ParameterSpace
from helpers import NO_RESETS, assert_sample_mean, assert_within_se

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
    want = base.replace(unit="Myr", P_134=10**1.5, P_234=10**1.5, P_310=10.0)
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
    # The mean of N(7.2, 0.3) truncated to [6, 8] (7.1966: the upper cut is nearer), within
    # 5 standard errors (0.3/√4000 ≈ 0.005).
    truncated_mean = stats.truncnorm((6.0 - 7.2) / 0.3, (8.0 - 7.2) / 0.3, loc=7.2, scale=0.3).mean()
    assert_sample_mean(s[:, 0], truncated_mean, what="truncated Gaussian prior")


def test_bad_parameter_space_names_every_problem():
    _, base = world()
    with pytest.raises(ValueError) as e:
        ParameterSpace(base, ["P_999", "P_310", "P_310"], lower=8.0, upper=7.0, prior="flat")
    msg = str(e.value)
    for part in ("P_999", "appears twice", "lower < upper", "prior="):
        assert part in msg


# ------------------------------------------------------------------ optimistix
#: Tolerance (dex) between a boundary root and the independent root of the same Monte Carlo
#: objective (dense grid scan, below). Measured with this set-up over seeds 0–19: Newton − grid
#: root has mean +0.001, sd 0.0035, max |·| 0.0067 dex (bisection − grid: sd ≈ 0.002), so 0.015
#: is ≈ 4 sd; the spread of the root itself between independent seed batches is 0.018 dex.
ROOT_TOL_DEX = 0.015


def grid_roots(f, threshold, lower, upper, step=0.01):
    """Every crossing of ``f = threshold`` on a dense θ grid, by linear interpolation between
    neighbouring grid points: an independent root of the same objective (no solver, no
    derivative)."""
    grid = np.round(np.arange(lower, upper + step / 2, step), 6)
    v = np.asarray(f(jnp.asarray(grid)[:, None]), float) - threshold
    i = np.nonzero((v[:-1] * v[1:] <= 0) & (v[:-1] != v[1:]))[0]
    return grid[i] + v[i] / (v[i] - v[i + 1]) * step


def test_newton_boundary_on_relaxed_agrees_with_bisection_on_exact():
    """Threshold V/V0(t_now) = 0.3 on a 20 × 20 box: Newton (relaxed, forward-mode) and
    Bisection (exact), same run keys per seed, 3 seeds × 12 runs.

    With common random numbers the objective is a fine, rough staircase in θ (at 12 runs the
    relative residual |f/0.3 − 1| varies by several 1e-2 within 0.01 dex of a root), so the
    stopping rule is a θ step (or bracket) below ytol = 0.01 dex and a residual below
    ftol = 0.05: with these Newton converges on every one of seeds 0–19 (with ytol = 1e-3 it
    ran out of its 20 steps on half of them). Each root must lie within ROOT_TOL_DEX of
    a root of the *exact* model's objective with the same keys, found independently by a grid
    scan (the straight-through forward pass is the exact step, so they share their roots);
    the two methods' means must agree within the Monte Carlo error (3 combined standard
    errors over seeds)."""
    galaxy, base = world()
    space = ParameterSpace(base, ["P_134=P_234"], lower=6.5, upper=8.5)
    threshold, lower, upper, runs = 0.3, 7.0, 8.2, 12
    res = inf.boundary_by_seed_batches(galaxy, NO_RESETS, space, threshold, seeds=range(3), runs=runs,
                                       theta0=7.4, lower=lower, upper=upper, ytol=0.01, ftol=0.05)
    assert all(r.ok for r in res.newton_roots), res.newton_roots
    assert all(r.ok for r in res.bisection_roots), res.bisection_roots
    exact = inf.history_fn(galaxy, NO_RESETS, space, kernel="exact")
    curve = jax.jit(jax.vmap(lambda th, keys: exact(th, keys)[1][:, -1, 3].mean() / galaxy.geometry.V0,
                             (0, None)))
    for seed, newton, bisection in zip(res.seeds, res.newton, res.bisection):
        keys = inf.keys_for(seed, runs)
        roots = grid_roots(lambda th: curve(th, keys), threshold, lower, upper)
        assert roots.size >= 1, seed  # the threshold is crossed inside the bracket
        for name, root in (("Newton", newton), ("Bisection", bisection)):
            dist = np.min(np.abs(roots - root))
            assert dist < ROOT_TOL_DEX, (seed, name, root, roots)
    (mn, sn), (mb, sb) = res.newton_mean_sem, res.bisection_mean_sem
    assert_within_se(mn, mb, np.hypot(sn, sb), n_se=3, atol=1e-3, what="Newton vs bisection")


def test_warm_start_from_the_first_tc_gives_the_full_history_derivative():
    """history_fn(grad_from=quiet_until(...)): tangents only from the last epoch before the
    first TC of the runs; the value is bit for bit the full history's and so is the derivative
    along colonization and TC lifetime (neither can act before a TC). Elements that act
    earlier, and kernels without derivatives, are refused."""
    galaxy, base = world()
    space = ParameterSpace(base, ["P_134=P_234", "P_310"], lower=[6.5, 6.0], upper=[8.5, 8.0])
    keys = inf.keys_for(0, 4)
    g = inf.quiet_until(galaxy, NO_RESETS, space, keys)
    assert 0 < g < galaxy.t_now
    theta, direction = jnp.asarray([7.3, 7.0]), jnp.asarray([1.0, 0.5])

    def value_and_derivative(grad_from):
        f = inf.mean_v_over_v0_fn(galaxy, NO_RESETS, space, keys, grad_from=grad_from)
        return jax.jit(lambda th: jax.jvp(f, (th,), (direction,)))(theta)

    (v_full, d_full), (v_warm, d_warm) = value_and_derivative(None), value_and_derivative(g)
    assert float(v_warm) == float(v_full) and float(d_full) != 0.0
    np.testing.assert_allclose(float(d_warm), float(d_full), rtol=1e-6)  # bit for bit here
    _, d_late = value_and_derivative(g + 10)  # TCs live before it: their share is lost
    assert abs(float(d_late) / float(d_full) - 1.0) > 1e-4
    with pytest.raises(ValueError, match="P_230"):
        inf.quiet_until(galaxy, NO_RESETS, ParameterSpace(base, ["P_230"], lower=7.0, upper=9.0), keys)
    with pytest.raises(ValueError, match="grad_from"):
        inf.history_fn(galaxy, NO_RESETS, space, kernel="clock", grad_from=g)
    assert inf.acts_through_tcs("P_014") and not inf.acts_through_tcs("P_120")


def test_a_warm_started_boundary_trace_finds_the_same_roots():
    """trace_boundary(warm_start=0): Newton's tangents from the last epoch before the first TC
    (one forward pass for the trace) give the roots of the trace without it, bit for bit."""
    galaxy, base = world()
    space = ParameterSpace(base, ["P_134=P_234", "P_310"], lower=[7.0, 6.5], upper=[8.2, 7.5])
    kw = dict(threshold=0.3, keys=inf.keys_for(0, 12), theta0=[7.4], ytol=0.01, ftol=0.05)
    cold = inf.trace_boundary(galaxy, NO_RESETS, space, [7.0], **kw)
    warm = inf.trace_boundary(galaxy, NO_RESETS, space, [7.0], warm_start=0.0, **kw)
    assert cold.newton_roots[0].ok and np.isfinite(cold.newton[0])
    assert warm.newton_roots[0] == cold.newton_roots[0]
    np.testing.assert_array_equal(warm.bisection, cold.bisection)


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
    for key in ("ess_bulk", "ess_tail", "r_hat", "mcse_mean"):
        assert summary[key].shape == (2,) and np.all(np.isfinite(summary[key])), key
    assert np.all(np.isfinite(resumed.get_log_prob()) | (resumed.get_log_prob() == -np.inf))


def test_log_prob_maps_out_of_bounds_and_nan_to_minus_inf():
    _, _, log_prob = emcee_problem()
    lp = log_prob(np.array([[8.5, 6.5], [9.5, 6.5], [8.5, 5.0], [np.nan, 6.5]]))
    assert np.isfinite(lp[0]) and np.all(lp[1:] == -np.inf)


def test_arviz_diagnostics_of_independent_chains():
    """On independent normal draws ArviZ's R-hat is about 1 and the bulk ESS about the number
    of draws (8 chains x 500 draws; measured over 20 seeds: R-hat 1.00 in every case, as
    ``az.summary`` rounds it, and ESS/n in 0.92-1.06), and a chain with one walker stuck in
    another mode has a large R-hat."""
    rng = np.random.default_rng(3)
    chain = rng.normal(size=(500, 8, 2))
    import arviz as az

    table = az.summary(inf.inference_data(chain, ("a", "b")))
    assert np.all(np.abs(table["r_hat"].to_numpy() - 1.0) < 0.02)
    assert np.all(np.abs(table["ess_bulk"].to_numpy() / 4000 - 1.0) < 0.2)
    chain[:, 0] += 5.0  # one walker in another mode
    assert np.all(az.summary(inf.inference_data(chain, ("a", "b")))["r_hat"].to_numpy() > 1.1)


def _steep_drop_with_shallow_derivative(shallow: float, sign: float):
    """``f(θ) = 0.01·exp(sign·10·(θ − 7.65))`` (root of f = 0.01 at 7.65, a factor 6 per
    0.18 dex as across the atlas's drop), whose derivative is reported ``shallow`` times too
    small, as the straight-through estimator's was on the 10-Gyr history."""
    def f(theta, args):
        return 0.01 * jnp.exp(sign * 10.0 * (theta[0] - 7.65))

    @jax.custom_jvp
    def g(theta, args):
        return f(theta, args)

    @g.defjvp
    def g_jvp(primals, tangents):
        y, dy = jax.jvp(lambda th: f(th, primals[1]), (primals[0],), (tangents[0],))
        return y, dy / shallow

    return g


@pytest.mark.parametrize("sign", [-1.0, 1.0], ids=["falling", "rising"])
def test_safeguarded_newton_converges_where_a_too_shallow_derivative_defeats_newton(sign):
    g = _steep_drop_with_shallow_derivative(6.0, sign)
    kw = dict(lower=7.0, upper=9.0, ytol=0.02, ftol=1.0, max_steps=20)
    plain = inf.boundary_newton(g, 0.01, 7.95, **kw)
    safe = inf.boundary_newton(g, 0.01, 7.95, safeguard=True, **kw)
    assert not plain.ok and plain.steps == 20
    assert safe.ok and safe.steps <= 10 and abs(safe.theta - 7.65) < 0.02, safe
    exact = inf.boundary_newton(_steep_drop_with_shallow_derivative(1.0, sign), 0.01, 7.95,
                                safeguard=True, **kw)  # a good derivative: Newton's own rate
    assert exact.ok and exact.steps <= 5 and abs(exact.theta - 7.65) < 0.02, exact

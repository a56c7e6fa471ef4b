"""Tests of the emulator route (docs/model.md §13.1): a logistic-polynomial emulator fitted to
binomial counts, emcee on it in independent ensembles, and the posterior predictive check.

Every test uses a synthetic "atlas" drawn from a known smooth probability surface
``p(θ) = sigmoid(q(z))`` (``q`` quadratic in the box coordinates ``z ∈ [−1, 1]²``), so the
truth of the fit, of the posterior and of the predictive check is known exactly."""

import functools

import emcee
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import N_SE, assert_within_se
from scipy import stats

from ghz_jax import TransitionTensor
from ghz_jax import inference as inf
from ghz_jax.inference import ParameterSpace

TAUS_MYR = {"P_010": 20.0, "P_120": 30.0, "P_230": 150.0, "P_134": 20.0, "P_234": 20.0, "P_310": 10.0}
LOWER, UPPER = np.array([6.5, 6.0]), np.array([9.0, 8.0])
TRIALS = 8  # runs per atlas point
RESIM = 32  # runs per posterior draw in the predictive check
#: Tail probability of an N_SE-sigma two-sided deviation: the level of the χ²-law checks.
ALPHA = 2 * stats.norm.sf(N_SE)


@functools.cache
def space():
    base = TransitionTensor.from_timescales(TAUS_MYR, unit="Myr", spread="none")
    return ParameterSpace(base, ["P_134=P_234", "P_310"], lower=LOWER, upper=UPPER)


def true_logit(theta, shift=0.0):
    """The known surface: a peak of p ≈ 0.88 inside the box, p ≈ 0.002 at its worst corner."""
    z = 2 * (np.asarray(theta, float) - LOWER) / (UPPER - LOWER) - 1
    z0, z1 = z[..., 0], z[..., 1]
    return 2.0 - 3.0 * (z0 - 0.2) ** 2 - 2.0 * (z1 + 0.1) ** 2 + 1.5 * z0 * z1 + shift


def true_p(theta, shift=0.0):
    return 1 / (1 + np.exp(-true_logit(theta, shift)))


def grid(n=12):
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(LOWER, UPPER)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)


def atlas(seed):
    """A 12 × 12 atlas of Binomial(8, p(θ)) counts."""
    theta = grid()
    return theta, np.random.default_rng(seed).binomial(TRIALS, true_p(theta)), np.full(len(theta), TRIALS)


@functools.cache
def fitted(seed=0, degree=3):
    return inf.fit_emulator(*atlas(seed), LOWER, UPPER, degree=degree)


# ------------------------------------------------------------------ the fit
def test_emulator_recovers_a_known_surface_within_the_binomial_noise():
    """The Fisher-weighted squared logit error ``W = Σ_p n p (1 − p) (η̂_p − η_p)²`` over the
    atlas points is, for a correctly specified binomial GLM, asymptotically χ² with F (= 10
    features) degrees of freedom: the noise of the counts sets the tolerance. Measured over
    seeds 0–59 with degree 3: mean 9.9, sd 5.2, max 23.1 (χ²₁₀: 10, 4.5; KS p = 0.35), so the
    bound is χ²₁₀'s N_SE-sigma quantile (48). A degree-1 fit of the same counts (a plane for a
    quadratic) gives W ≈ 210 and a tiny goodness-of-fit p-value: the check has power."""
    theta = grid()
    p = true_p(theta)
    for seed in range(3):
        emu, report = fitted(seed)
        assert report.converged and report.n_features == 10 and report.dof == 144 - 10
        w = np.sum(TRIALS * p * (1 - p) * (np.asarray(emu.logit(theta), float) - true_logit(theta)) ** 2)
        assert w < stats.chi2.isf(ALPHA, report.n_features), (seed, w)
        assert report.p_value > ALPHA, (seed, report)
        np.testing.assert_allclose(np.asarray(emu.prob(theta)), np.exp(np.asarray(emu.log_prob(theta))),
                                   rtol=1e-5)
    _, plane = fitted(0, degree=1)
    assert plane.n_features == 3 and plane.chi2_per_dof > 2 and plane.p_value < 1e-12


@pytest.mark.parametrize("k", [0, TRIALS])
def test_all_failures_or_all_successes_give_finite_weights(k):
    """``k = 0`` (or ``k = n``) everywhere: without the ridge the intercept runs to ∓∞; with it
    the weights are finite (intercept ∓11.5) and ``p`` within 1e-3 of the data (measured:
    2.3e-5), ``log_prob`` finite."""
    theta = grid()
    emu, report = inf.fit_emulator(theta, np.full(len(theta), k), np.full(len(theta), TRIALS),
                                   LOWER, UPPER)
    w, p = np.asarray(emu.weights), np.asarray(emu.prob(theta))
    assert report.converged and np.all(np.isfinite(w)) and np.all(np.abs(w) < 30)
    assert np.all(np.abs(p - k / TRIALS) < 1e-3)
    assert np.all(np.isfinite(np.asarray(emu.log_prob(theta))))


@pytest.mark.parametrize("change, argument", [
    ({"theta": np.zeros((144,))}, "theta"),
    ({"successes": np.zeros(143)}, "successes"),
    ({"trials": np.zeros(144)}, "trials"),
    ({"successes": np.full(144, TRIALS + 1)}, "successes"),
    ({"successes": np.full(144, np.nan)}, "successes"),
    ({"lower": np.array([6.5])}, "lower"),
    ({"theta": grid() + 5.0}, "theta"),
    ({"ridge": 0.0}, "ridge"),
    ({"degree": -1}, "degree"),
])
def test_bad_atlas_raises_naming_the_argument(change, argument):
    theta, k, n = atlas(0)
    kw = {"theta": theta, "successes": k, "trials": n, "lower": LOWER, "upper": UPPER} | change
    with pytest.raises(ValueError, match=rf"\n  {argument}:"):
        inf.fit_emulator(**kw)


def test_emulator_log_prob_adds_constraints_and_prior_and_is_minus_inf_outside():
    emu, _ = fitted(0)
    log_prob = inf.emulator_log_prob([emu, emu], space())
    pts = np.array([[7.5, 7.0], [8.9, 6.1], [9.5, 7.0], [7.5, 5.0], [np.nan, 7.0]])
    lp = log_prob(pts)
    want = 2 * np.asarray(emu.log_prob(pts[:2])) - np.log(np.prod(UPPER - LOWER))
    assert lp.shape == (5,) and lp.dtype == np.float64
    np.testing.assert_allclose(lp[:2], want, rtol=1e-5)
    assert np.all(lp[2:] == -np.inf)
    other = inf.fit_emulator(np.linspace(6.5, 9.0, 3)[:, None], np.zeros(3), np.ones(3), LOWER[:1],
                             UPPER[:1])[0]
    with pytest.raises(ValueError, match="emulators"):
        inf.emulator_log_prob([emu, other], space())


# ------------------------------------------------------------------ the posterior
def quadrature_moments(log_post, n=401):
    """Posterior mean and std of each parameter by the trapezoid rule on an n × n grid of the
    box (uniform prior): 401 and 801 points agree to 1e-6 dex on this surface."""
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(LOWER, UPPER)]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    lp = np.asarray(log_post(x.reshape(-1, 2)), float).reshape(n, n)
    w = np.exp(lp - lp.max())

    def integral(f):
        return np.trapezoid(np.trapezoid(f * w, axes[1], axis=1), axes[0])

    mean = np.array([integral(x[..., i]) for i in range(2)]) / integral(1.0)
    var = np.array([integral((x[..., i] - mean[i]) ** 2) for i in range(2)]) / integral(1.0)
    return mean, np.sqrt(var)


#: The emulator's own error on the posterior moments (log10 yr): the standard deviation over
#: atlas seeds 0–29 of (quadrature moments of the fitted emulator's posterior − the true
#: posterior's), measured: mean 0.0111, 0.0159; std 0.0073, 0.0061 (largest |·|: 0.024, 0.041;
#: 0.015, 0.014). Rounded up.
EMULATOR_SD_MEAN = np.array([0.012, 0.017])
EMULATOR_SD_STD = np.array([0.008, 0.007])


@pytest.fixture(scope="module")
def posterior(tmp_path_factory):
    """Two independent ensembles of 24 walkers × 2500 steps (250 burn-in) on the seed-0
    emulator. Each emcee step writes to the HDF5 backend (≈ 6 ms a step here), so this is
    the test file's cost (≈ 30 s). emcee's τ is 31–40 steps on this surface: with seeds 0–3
    the 2250 steps after burn-in gave steps/τ of 55–73 (seed 0: 55, 60)."""
    emu, _ = fitted(0)
    log_prob = inf.emulator_log_prob([emu], space())
    path = tmp_path_factory.mktemp("emulator") / "posterior.h5"
    result = inf.emulator_posterior(log_prob, space(), chains=2, n_walkers=24, n_steps=2500,
                                    burn=250, backend_path=path, seed=0)
    return emu, result


def test_emulator_posterior_recovers_the_exact_posterior(posterior):
    """Posterior ∝ p(θ) on the box. The emcee means and stds agree (i) with the quadrature of
    the *fitted emulator's* posterior within N_SE ArviZ Monte Carlo standard errors (ESS-based:
    the sampler alone), and (ii) with the quadrature of the *true* posterior within N_SE
    combined errors, Monte Carlo and the emulator's (EMULATOR_SD_*, independent, in
    quadrature). The run is converged: steps/τ ≥ 50 in each ensemble, R-hat < 1.01."""
    emu, res = posterior
    assert res.converged and np.all(res.tau_ratio >= 50), res.tau_ratio
    assert np.all(res.r_hat < 1.01), res.r_hat
    assert res.chain.shape == (2, 2250, 24, 2) and res.samples.shape == (2 * 2250 * 24, 2)
    assert res.autocorr_time.shape == (2, 2) and np.all(res.acceptance > 0.2)
    # ESS is about the number of samples over τ (ArviZ's estimate vs emcee's τ): a check of
    # the walker-major draws (a step-major interleave overstates it ≈ 40-fold)
    ess_from_tau = res.samples.shape[0] / res.autocorr_time.mean(axis=0)
    assert np.all((res.ess_bulk > 0.5 * ess_from_tau) & (res.ess_bulk < 2 * ess_from_tau)), res.ess_bulk
    mean_emu, std_emu = quadrature_moments(lambda x: emu.log_prob(jnp.asarray(x)))
    assert_within_se(res.mean, mean_emu, res.mcse_mean, what="mean vs emulator quadrature")
    assert_within_se(res.std, std_emu, res.mcse_sd, what="std vs emulator quadrature")
    mean_true, std_true = quadrature_moments(lambda x: -np.logaddexp(0, -true_logit(x)))
    assert_within_se(res.mean, mean_true, np.hypot(res.mcse_mean, EMULATOR_SD_MEAN), what="mean vs truth")
    assert_within_se(res.std, std_true, np.hypot(res.mcse_sd, EMULATOR_SD_STD), what="std vs truth")


@pytest.mark.filterwarnings("ignore:emulator posterior not converged")
def test_emulator_posterior_resumes_bitwise_and_reports_a_short_chain(tmp_path):
    emu, _ = fitted(0)
    log_prob = inf.emulator_log_prob([emu], space())
    kw = {"chains": 2, "n_walkers": 8, "seed": 5, "burn": 10}
    straight = inf.emulator_posterior(log_prob, space(), n_steps=40, backend_path=tmp_path / "a.h5", **kw)
    inf.emulator_posterior(log_prob, space(), n_steps=25, backend_path=tmp_path / "b.h5", **kw)
    resumed = inf.emulator_posterior(log_prob, space(), n_steps=15, backend_path=tmp_path / "b.h5", **kw)
    assert resumed.n_steps == straight.n_steps == 40
    np.testing.assert_array_equal(resumed.chain, straight.chain)
    np.testing.assert_array_equal(resumed.samples, straight.samples)
    # independent ensembles: different starts and random numbers
    assert not np.array_equal(straight.chain[0], straight.chain[1])
    # 30 steps after burn-in are nowhere near 50 τ: reported, not hidden
    assert not straight.converged and np.all(straight.tau_ratio < 50)
    with pytest.warns(UserWarning, match="not converged"):
        inf.emulator_posterior(log_prob, space(), n_steps=1, backend_path=tmp_path / "b.h5", **kw)
    with pytest.raises(ValueError, match="burn"):  # before any sampling
        inf.emulator_posterior(log_prob, space(), n_steps=1, backend_path=tmp_path / "b.h5",
                               **(kw | {"burn": 42}))
    assert emcee.backends.HDFBackend(str(tmp_path / "b.h5"), name="chain0", read_only=True).iteration == 41


# ------------------------------------------------------------------ predictive check
def binomial_simulator(seed, n, shift=0.0):
    rng = np.random.default_rng(seed)

    def simulate_counts(theta):
        return np.array([rng.binomial(n, true_p(theta, shift))]), np.array([n])

    return simulate_counts


def test_predictive_check_passes_the_truth_and_flags_a_shifted_surface(posterior):
    """40 posterior draws re-simulated with 32 runs each. Direct draws from the true p:
    ``|mean z|`` within N_SE/√D and the χ² p-value above ALPHA (the fitted emulator's error,
    a few 0.01 in p, shifts z by ≈ 0.25 at most beside its unit sd at n = 32). With the
    simulator's logit shifted by −1 (p 0.88 → 0.73 at the peak; z ≈ −2 per draw) the mean z
    is far below 0 and the p-value tiny."""
    emu, res = posterior
    draws = res.samples[np.random.default_rng(1).choice(len(res.samples), 40, replace=False)]
    ok = inf.predictive_check(binomial_simulator(2, RESIM), draws, [emu])
    assert ok.z.shape == ok.predicted.shape == ok.frequency.shape == (40, 1)
    np.testing.assert_allclose(ok.predicted[:, 0], np.asarray(emu.prob(draws)), rtol=1e-5)
    assert abs(ok.mean_z[0]) < N_SE / np.sqrt(40), ok.mean_z
    assert ok.p_value[0] > ALPHA and ok.p_value_all > ALPHA and ok.frac_outliers[0] < 0.2
    bad = inf.predictive_check(binomial_simulator(2, RESIM, shift=-1.0), draws, [emu])
    assert bad.mean_z[0] < -N_SE / np.sqrt(40), bad.mean_z
    assert bad.p_value_all < 1e-6
    with pytest.raises(ValueError, match="draws"):
        inf.predictive_check(binomial_simulator(2, RESIM), draws[:19], [emu])

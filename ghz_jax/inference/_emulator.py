"""The emulator route to a posterior (docs/model.md §13.1): a logistic-polynomial emulator of
each Fermi constraint's probability fitted to an atlas of simulated points, emcee on the
emulators' log-likelihood in independent ensembles with ArviZ diagnostics, and a posterior
predictive check that re-simulates posterior draws directly.

θ is always the :class:`~ghz_jax.inference.ParameterSpace` vector, log10 τ / yr.
"""

from __future__ import annotations

import itertools
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import emcee
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from scipy import stats

from ._params import ParameterSpace
from ._sampling import inference_data, run_emcee

#: Steps after burn-in per integrated autocorrelation time below which a chain is not
#: declared converged (emcee's guidance: τ itself is unreliable on shorter chains).
MIN_TAU_RATIO = 50.0
#: R-hat above which the independent ensembles are not declared converged (the rank-normalized
#: split R-hat threshold of Vehtari et al. 2021).
MAX_R_HAT = 1.01


# ----------------------------------------------------------------------------- emulator
def _exponents(dim: int, degree: int) -> tuple[tuple[int, ...], ...]:
    """Multi-indices of every product of Legendre polynomials of total degree ≤ ``degree`` in
    ``dim`` variables (cross terms included), by total degree: ``C(dim + degree, degree)``."""
    idx = [e for e in itertools.product(range(degree + 1), repeat=dim) if sum(e) <= degree]
    return tuple(sorted(idx, key=lambda e: (sum(e), tuple(-i for i in e))))


def _legendre(z, degree: int) -> jax.Array:
    """``(..., degree + 1)`` Legendre polynomials P_0..P_degree of ``z`` ``(...)``, by Bonnet's
    recurrence (orthogonal on [−1, 1]: a well-conditioned basis where monomials are not)."""
    polys = [jnp.ones_like(z), z]
    for n in range(1, degree):
        polys.append(((2 * n + 1) * z * polys[n] - n * polys[n - 1]) / (n + 1))
    return jnp.stack(polys[: degree + 1], axis=-1)


class LogisticEmulator(eqx.Module):
    """A smooth emulator of a probability over θ: ``p(θ) = sigmoid(w · φ(z))``.

    ``z = 2 (θ − lower)/(upper − lower) − 1`` maps the box onto ``[−1, 1]^d`` and ``φ(z)`` is
    every product of Legendre polynomials ``Π_j P_{e_j}(z_j)`` of total degree
    ``Σ_j e_j ≤ degree`` (cross terms included; ``C(d + degree, degree)`` features, e.g. 10 for
    d = 2 and degree 3, 20 for d = 3). Fit with :func:`fit_emulator`.

    Attributes:
        weights: ``(F,)`` weights ``w`` of the features (logit units).
        lower, upper: ``(d,)`` the box (log10 yr) that is mapped onto ``[−1, 1]^d``.
        exponents: the ``F`` multi-indices ``e`` of the features (static).
    """

    weights: jax.Array
    lower: jax.Array
    upper: jax.Array
    exponents: tuple[tuple[int, ...], ...] = eqx.field(static=True)

    @property
    def dim(self) -> int:
        return len(self.exponents[0])

    @property
    def degree(self) -> int:
        return max(sum(e) for e in self.exponents)

    def features(self, theta) -> jax.Array:
        """``(..., F)`` features ``φ(z(θ))`` of θ ``(..., d)`` (log10 yr)."""
        theta = jnp.asarray(theta, jnp.float32)
        z = 2.0 * (theta - self.lower) / (self.upper - self.lower) - 1.0
        leg = _legendre(z, self.degree)  # (..., d, degree + 1)
        e = np.asarray(self.exponents)  # (F, d)
        return jnp.prod(leg[..., np.arange(self.dim), e], axis=-1)

    def logit(self, theta) -> jax.Array:
        """``(...)`` the logit ``w · φ(z(θ))`` of θ ``(..., d)``."""
        return self.features(theta) @ self.weights

    def prob(self, theta) -> jax.Array:
        """``(...)`` the emulated probability ``p(θ)`` of θ ``(..., d)`` (log10 yr)."""
        return jax.nn.sigmoid(self.logit(theta))

    def log_prob(self, theta) -> jax.Array:
        """``(...)`` ``log p(θ)`` by ``log_sigmoid``: finite (≈ the logit) where ``p``
        underflows, so it can be a log-likelihood far from the constraint's region."""
        return jax.nn.log_sigmoid(self.logit(theta))


@dataclass(frozen=True)
class FitReport:
    """Goodness of fit of a :class:`LogisticEmulator` against the atlas counts.

    Attributes:
        converged: BFGS met its tolerances within ``max_steps``. steps: BFGS steps taken.
        n_points: atlas points P. n_features: fitted weights F. dof: ``P − F``.
        deviance: the binomial deviance
            ``2 Σ_p [k log(k/(n p̂)) + (n − k) log((n − k)/(n (1 − p̂)))]`` (per point p).
        pearson_chi2: ``Σ_p r_p²``, the Pearson residuals
            ``r_p = (k_p − n_p p̂_p)/√(n_p p̂_p (1 − p̂_p))`` squared and summed.
        chi2_per_dof: ``pearson_chi2 / dof``: ≈ 1 if the surface is smooth enough for the
            degree and the counts are binomial; ≫ 1 flags an under-fitting degree (or
            over-dispersed counts); NaN if ``dof ≤ 0``.
        p_value: ``P(χ²_dof > pearson_chi2)``: small means a misfit (the χ² law is only
            approximate where ``n p̂`` or ``n (1 − p̂)`` is below ~5).
        pearson_residuals: ``(P,)`` the ``r_p``, to find where a misfit lies.
    """

    converged: bool
    steps: int
    n_points: int
    n_features: int
    dof: int
    deviance: float
    pearson_chi2: float
    chi2_per_dof: float
    p_value: float
    pearson_residuals: np.ndarray


def _validate_atlas(theta, successes, trials, lower, upper, degree, ridge):
    """Every problem with :func:`fit_emulator`'s inputs, as ``"argument: problem"`` lines."""
    errors = []
    if theta.ndim != 2 or theta.shape[0] < 1 or theta.shape[1] < 1:
        errors.append(f"theta: need shape (P, d), got {theta.shape}")
    shape = theta.shape[:1] if theta.ndim == 2 else None
    for name, x in (("successes", successes), ("trials", trials)):
        if shape is not None and x.shape != shape:
            errors.append(f"{name}: need shape {shape} (one per point of theta), got {x.shape}")
        elif not np.all(np.isfinite(x)):
            errors.append(f"{name}: must be finite")
    for name, x in (("lower", lower), ("upper", upper)):
        if theta.ndim == 2 and x.shape != theta.shape[1:]:
            errors.append(f"{name}: need shape ({theta.shape[1]},) (one per parameter), got {x.shape}")
    if not errors:
        if not np.all(np.isfinite(theta)):
            errors.append("theta: must be finite")
        if not (np.all(np.isfinite(lower) & np.isfinite(upper)) and np.all(lower < upper)):
            errors.append(f"lower, upper: need finite lower < upper, got {lower}, {upper}")
        elif np.any((theta < lower - 1e-6 * (upper - lower)) | (theta > upper + 1e-6 * (upper - lower))):
            errors.append("theta: points outside [lower, upper] (the polynomial basis is fitted on the box)")
        if not np.all(trials > 0):
            errors.append("trials: must be > 0 at every point")
        if not np.all((successes >= 0) & (successes <= trials)):
            errors.append("successes: need 0 ≤ successes ≤ trials at every point")
    if not (isinstance(degree, (int, np.integer)) and degree >= 0):
        errors.append(f"degree: need an integer ≥ 0, got {degree!r}")
    if not (np.isfinite(ridge) and ridge > 0):
        errors.append(f"ridge: need a finite value > 0 (it keeps the weights finite), got {ridge!r}")
    return errors


def _objective(w, args):
    """Penalized binomial negative log-likelihood per trial (see :func:`fit_emulator`)."""
    phi, k, n, ridge = args
    eta = phi @ w
    nll = -jnp.sum(k * jax.nn.log_sigmoid(eta) + (n - k) * jax.nn.log_sigmoid(-eta))
    return (nll + 0.5 * ridge * jnp.sum(w**2)) / jnp.sum(n)


def _fit_report(p_hat, k, n, n_features, converged, steps) -> FitReport:
    """Deviance and Pearson χ² of fitted probabilities ``p_hat`` (float64) against counts."""
    p_hat = np.clip(p_hat, 1e-300, 1 - 1e-16)  # the logit is float32: keep the logs finite

    def xlogy(x, y):  # x log(x/y), 0 at x = 0
        return np.where(x > 0, x * np.log(np.where(x > 0, x, 1.0) / y), 0.0)

    deviance = 2.0 * np.sum(xlogy(k, n * p_hat) + xlogy(n - k, n * (1 - p_hat)))
    resid = (k - n * p_hat) / np.sqrt(n * p_hat * (1 - p_hat))
    chi2 = float(np.sum(resid**2))
    dof = k.size - n_features
    per_dof = chi2 / dof if dof > 0 else float("nan")
    p_value = float(stats.chi2.sf(chi2, dof)) if dof > 0 else float("nan")
    return FitReport(bool(converged), int(steps), int(k.size), int(n_features), int(dof),
                     float(deviance), chi2, float(per_dof), p_value, resid)


def fit_emulator(theta, successes, trials, lower, upper, *, degree: int = 3, ridge: float = 1e-3,
                 rtol: float = 1e-6, atol: float = 1e-7, max_steps: int = 1000):
    """Fit a :class:`LogisticEmulator` to an atlas of Monte Carlo counts.

    The weights maximize the binomial log-likelihood of the counts minus a ridge,
    ``Σ_p [k_p log p(θ_p) + (n_p − k_p) log(1 − p(θ_p))] − (ridge/2) Σ_f w_f²``: a MAP
    estimate under independent ``N(0, 1/ridge)`` priors on the weights. With the default
    ``ridge = 1e-3`` the prior's scale (≈ 32 in logit units) is far wider than any fitted weight,
    so it only matters where the data let a weight run off: ``k = 0`` (or ``k = n``) at every
    point, or a perfectly separated atlas, gives finite weights instead of ``±∞``. Each point's
    binomial noise enters through the likelihood, so a point of more runs pulls harder. The
    objective is divided by ``Σ n_p`` (same minimizer, a well-scaled BFGS) and minimized by
    ``optimistix.minimise`` with ``optimistix.BFGS`` from ``w = 0`` (``p = 1/2``), float32.

    Args:
        theta: ``(P, d)`` atlas points, log10 yr, inside ``[lower, upper]``.
        successes: ``(P,)`` runs that satisfied the constraint, ``0 ≤ k_p ≤ n_p``; fractional
            values (the sum of per-run probabilities in [0, 1]) are allowed (a quasi-binomial
            likelihood).
        trials: ``(P,)`` runs per point, ``n_p > 0``.
        lower, upper: ``(d,)`` the box mapped onto ``[−1, 1]^d`` (usually a
            :class:`ParameterSpace`'s bounds), log10 yr.
        degree: total polynomial degree of the logit (default 3: every cubic term).
        ridge: the ridge coefficient ``> 0`` (above).
        rtol, atol, max_steps: BFGS's tolerances (on the weights and the objective) and budget.

    Returns:
        ``(emulator, report)``: the :class:`LogisticEmulator` and its :class:`FitReport`.

    Raises:
        ValueError: naming each bad argument (shapes, ``successes ≤ trials``, ``trials > 0``,
            non-finite values, points outside the box, ``degree``, ``ridge``).
    """
    arrays = [np.asarray(x, np.float64) for x in (theta, successes, trials, lower, upper)]
    errors = _validate_atlas(*arrays, degree, ridge)
    if errors:
        raise ValueError("invalid emulator atlas:\n  " + "\n  ".join(errors))
    theta, k, n, lower, upper = arrays
    template = LogisticEmulator(jnp.zeros(0), jnp.asarray(lower, jnp.float32),
                                jnp.asarray(upper, jnp.float32), _exponents(theta.shape[1], degree))
    phi = template.features(theta)
    f32 = (jnp.asarray(k, jnp.float32), jnp.asarray(n, jnp.float32), jnp.float32(ridge))
    sol = optx.minimise(_objective, optx.BFGS(rtol=rtol, atol=atol), jnp.zeros(phi.shape[1]),
                        (phi, *f32), max_steps=max_steps, throw=False)
    emulator = eqx.tree_at(lambda e: e.weights, template, sol.value)
    eta = np.asarray(phi @ sol.value, np.float64)
    report = _fit_report(1.0 / (1.0 + np.exp(-eta)), k, n, phi.shape[1],
                         sol.result == optx.RESULTS.successful, sol.stats["num_steps"])
    return emulator, report


# ----------------------------------------------------------------------------- log posterior
def emulator_log_prob(emulators: Sequence[LogisticEmulator],
                      space: ParameterSpace) -> Callable[[np.ndarray], np.ndarray]:
    """An emcee ``log_prob`` for ``vectorize=True`` from emulated constraints.

    Log posterior ``= Σ_c emulators[c].log_prob(θ) + space.log_prior(θ)``: the constraints are
    taken as independent, so their log probabilities add. ``(W, d)`` walkers (log10 yr) →
    ``(W,)`` float64, all walkers in one jitted call; ``−inf`` outside the space's bounds (the
    emulators would extrapolate there) and for NaN.

    Raises:
        ValueError: if ``emulators`` is empty or an emulator's dimension is not ``space.dim``.
    """
    emulators = tuple(emulators)
    bad = [i for i, e in enumerate(emulators) if e.dim != space.dim]
    if not emulators or bad:
        raise ValueError(f"emulators: need at least one, each of dimension {space.dim} "
                         f"(the space's); wrong at positions {bad}")

    @jax.jit
    def batched(thetas):
        lp = sum(e.log_prob(thetas) for e in emulators) + space.log_prior(thetas)
        return jnp.where(space.in_bounds(thetas) & ~jnp.isnan(lp), lp, -jnp.inf)

    def log_prob(thetas):
        return np.asarray(batched(jnp.asarray(thetas, jnp.float32)), np.float64)

    return log_prob


# ----------------------------------------------------------------------------- emcee ensembles
@dataclass(frozen=True)
class EmulatorPosterior:
    """Samples and convergence diagnostics of :func:`emulator_posterior`.

    Attributes:
        samples: ``(chains · walkers · (n_steps − burn), d)`` every post-burn-in sample of every
            ensemble, log10 yr (ensemble-major, then walker, then step).
        chain: ``(chains, n_steps − burn, walkers, d)`` the same, per ensemble as emcee stores it.
        n_steps: steps held by each ensemble's backend. burn: steps dropped as burn-in.
        autocorr_time: ``(chains, d)`` emcee's integrated autocorrelation time of each ensemble
            after burn-in, steps.
        tau_ratio: ``(chains,)`` ``(n_steps − burn) / max_d autocorr_time``.
        r_hat, ess_bulk, ess_tail: ``(d,)`` ArviZ's rank-normalized split R-hat and effective
            sample sizes with the ensembles as ArviZ chains (see :func:`emulator_posterior`).
        mcse_mean, mcse_sd: ``(d,)`` ArviZ's Monte Carlo standard errors of the posterior mean
            and standard deviation, log10 yr.
        acceptance: ``(chains,)`` mean acceptance fraction of each ensemble.
        converged: every ensemble has ``tau_ratio ≥ 50`` and every ``r_hat < 1.01``.
        idata: the ``arviz.InferenceData`` the diagnostics come from.
    """

    samples: np.ndarray
    chain: np.ndarray
    n_steps: int
    burn: int
    autocorr_time: np.ndarray
    tau_ratio: np.ndarray
    r_hat: np.ndarray
    ess_bulk: np.ndarray
    ess_tail: np.ndarray
    mcse_mean: np.ndarray
    mcse_sd: np.ndarray
    acceptance: np.ndarray
    converged: bool
    idata: object

    @property
    def mean(self) -> np.ndarray:
        """``(d,)`` posterior mean, log10 yr."""
        return self.samples.mean(axis=0)

    @property
    def std(self) -> np.ndarray:
        """``(d,)`` posterior standard deviation, log10 yr."""
        return self.samples.std(axis=0, ddof=1)


def _chain_seed(seed: int, stream: int) -> int:
    """A distinct non-negative 31-bit seed per ``(seed, stream)`` (stream 0: the start centres,
    ``c + 1``: ensemble ``c``), for JAX's and NumPy's generators alike."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1)[0] & 0x7FFFFFFF)


def _start_centres(space: ParameterSpace, seed: int, chains: int) -> np.ndarray:
    """``(chains, d)`` a prior draw per ensemble, pulled into the inner 80 % of the box so that
    a start ball near an edge is not clipped onto it."""
    draws = np.asarray(space.sample_prior(jax.random.PRNGKey(_chain_seed(seed, 0)), chains))
    lo, hi = np.asarray(space.lower), np.asarray(space.upper)
    return np.clip(draws, lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))


def _diagnostics(chains: np.ndarray, names) -> dict:
    """ArviZ diagnostics of ``(chains, steps, walkers, d)`` with the ensembles as ArviZ chains
    and each ensemble's walkers laid end to end (walker-major) as its draws."""
    c, s, w, d = chains.shape
    draws = chains.transpose(0, 2, 1, 3).reshape(c, w * s, d)
    idata = inference_data(draws.transpose(1, 0, 2), names)  # (draws, chains, d) → ArviZ chains
    import arviz as az  # imported (quietly) by inference_data

    def values(ds):
        return np.array([float(ds[name]) for name in names])

    return {"idata": idata, "r_hat": values(az.rhat(idata)),
            "ess_bulk": values(az.ess(idata, method="bulk")),
            "ess_tail": values(az.ess(idata, method="tail")),
            "mcse_mean": values(az.mcse(idata, method="mean")),
            "mcse_sd": values(az.mcse(idata, method="sd"))}


def emulator_posterior(log_prob: Callable, space: ParameterSpace, *, chains: int = 4,
                       n_walkers: int = 32, n_steps: int = 2000,
                       backend_path: str | os.PathLike, seed: int = 0, burn: int | None = None,
                       init_scale: float | None = None, progress: bool = False) -> EmulatorPosterior:
    """Run (or resume) ``chains`` independent emcee ensembles on ``log_prob`` and diagnose them.

    Ensemble ``c`` is :func:`run_emcee`'s chain in group ``"chain{c}"`` of the one HDF5 file
    ``backend_path``, with its own seed (derived from ``seed`` and ``c``) and its own start: a
    prior draw (pulled into the inner 80 % of the box) plus ``init_scale ×`` standard normals
    (default: 5 % of the narrowest box side). Different starts let R-hat detect ensembles that
    have not forgotten them. Each call adds ``n_steps`` steps to the longest ensemble held and
    brings every other ensemble to the same length, so rerunning continues every ensemble from
    its saved state and random state: a run split into several calls equals one run, bitwise.

    Diagnostics, after dropping ``burn`` steps (default: a quarter of the steps held):

    * emcee's integrated autocorrelation time τ of each ensemble and parameter, and
      ``tau_ratio = (steps after burn-in) / max τ``; τ is reliable, and the run declared
      converged, only at ``tau_ratio ≥ 50`` — a shorter chain is reported (``converged =
      False``, a warning), not hidden;
    * ArviZ's R-hat (< 1.01 required), bulk and tail ESS and Monte Carlo standard errors, with
      the independent ensembles as ArviZ chains. An ensemble's draws are its walkers' chains
      laid end to end (walker-major), so ArviZ's autocorrelation along the draws is a walker's
      own in time (interleaving walkers step by step would put other walkers at lag 1: the ESS
      estimator would stop there and overstate the ESS, ≈ 40-fold on the test problem).
      R-hat's split halves of an ensemble are then its two halves of walkers; the ensemble's
      drift in time is what ``tau_ratio`` and the burn-in guard against.

    Args:
        log_prob: ``(W, d) → (W,)`` log posterior for ``vectorize=True``, e.g.
            :func:`emulator_log_prob`.
        space: the parameter space (dimension, bounds, prior, names).
        chains: independent ensembles (≥ 2 for R-hat). n_walkers: walkers per ensemble.
        n_steps: steps to add in this call. backend_path: the HDF5 file.
        seed: the base seed. burn: burn-in steps dropped from each ensemble (< steps held).
        init_scale: the start ball's standard deviation, log10 yr. progress: emcee's progress bar.

    Returns:
        An :class:`EmulatorPosterior`.
    """
    if chains < 2:
        raise ValueError(f"chains: need ≥ 2 independent ensembles for R-hat, got {chains}")
    names = [f"chain{c}" for c in range(chains)]
    backends = [emcee.backends.HDFBackend(str(backend_path), name=n) for n in names]
    held = [b.iteration if b.initialized else 0 for b in backends]
    target = max(held) + n_steps
    burn = target // 4 if burn is None else int(burn)
    if not 0 <= burn < target:  # checked before sampling: a bad burn wastes no run
        raise ValueError(f"burn: need 0 ≤ burn < steps held after this call ({target}), got {burn}")
    centres = _start_centres(space, seed, chains)
    width = float(np.min(np.asarray(space.upper - space.lower)))
    scale = 0.05 * width if init_scale is None else init_scale
    for c, name in enumerate(names):
        if target > held[c]:
            run_emcee(log_prob, space, n_walkers=n_walkers, n_steps=target - held[c],
                      backend_path=backend_path, name=name, seed=_chain_seed(seed, c + 1),
                      init_center=centres[c], init_scale=scale, progress=progress)
    readers = [emcee.backends.HDFBackend(str(backend_path), name=n, read_only=True) for n in names]
    chain = np.stack([r.get_chain(discard=burn) for r in readers])  # (chains, steps, walkers, d)
    tau = np.stack([r.get_autocorr_time(discard=burn, tol=0) for r in readers])
    ratio = (target - burn) / np.max(tau, axis=1)
    diag = _diagnostics(chain, space.names)
    converged = bool(np.all(ratio >= MIN_TAU_RATIO) and np.all(diag["r_hat"] < MAX_R_HAT))
    if not converged:
        warnings.warn(f"emulator posterior not converged: steps/τ = {np.round(ratio, 1)} "
                      f"(need ≥ {MIN_TAU_RATIO:g}), R-hat = {np.round(diag['r_hat'], 4)} "
                      f"(need < {MAX_R_HAT}); run more steps", stacklevel=2)
    samples = chain.transpose(0, 2, 1, 3).reshape(-1, space.dim)
    acceptance = np.array([np.mean(r.accepted / r.iteration) for r in readers])
    return EmulatorPosterior(samples=samples, chain=chain, n_steps=target, burn=burn,
                             autocorr_time=tau, tau_ratio=ratio, acceptance=acceptance,
                             converged=converged, **diag)


# ----------------------------------------------------------------------------- predictive check
@dataclass(frozen=True)
class PredictiveCheck:
    """A posterior predictive check of emulated constraints (:func:`predictive_check`).

    Attributes:
        theta: ``(D, d)`` the posterior draws re-simulated, log10 yr.
        successes, trials: ``(D, C)`` the direct simulation's counts ``k``, ``n``.
        frequency: ``(D, C)`` ``k / n``. predicted: ``(D, C)`` the emulators' ``p(θ)``.
        z: ``(D, C)`` standardized residuals ``(k − n p)/√(n p (1 − p))``.
        mean_z: ``(C,)`` mean of ``z`` over draws (≈ 0 ± 1/√D if the emulator is right).
        frac_outliers: ``(C,)`` fraction of draws with ``|z| > 2`` (≈ 0.05 if right).
        chi2: ``(C,)`` ``Σ_draws z²``; p_value: ``(C,)`` ``P(χ²_D > chi2)``.
        chi2_all, p_value_all: the same over every draw and constraint (``D · C`` dof).
    """

    theta: np.ndarray
    successes: np.ndarray
    trials: np.ndarray
    frequency: np.ndarray
    predicted: np.ndarray
    z: np.ndarray
    mean_z: np.ndarray
    frac_outliers: np.ndarray
    chi2: np.ndarray
    p_value: np.ndarray
    chi2_all: float
    p_value_all: float


def predictive_check(simulate_counts: Callable, draws, emulators: Sequence[LogisticEmulator], *,
                     min_draws: int = 20) -> PredictiveCheck:
    """Posterior predictive check: re-simulate posterior draws directly and compare the counts
    with the emulators' predictions.

    For each draw ``θ`` and constraint ``c``, ``z = (k − n p)/√(n p (1 − p))`` with ``p`` the
    emulated probability and ``(k, n)`` the direct simulation's counts. How to read it: if
    the emulators are right where the posterior lies, each ``z`` has mean 0 and variance 1
    (binomial noise only), so ``mean_z`` is within a few ``1/√D`` of 0, about 5 % of ``|z|``
    exceed 2 and the χ² p-values are not small. A ``mean_z`` of several ``1/√D`` says the
    emulator is biased there (the posterior sits where it over- or under-predicts the
    constraint); a small p-value with ``mean_z`` ≈ 0 says it is wrong in shape (scatter). The
    emulator's own fitting error is not in the denominator, so with very many direct runs
    per draw even a small emulator error is flagged; the χ² law is approximate where
    ``n p`` or ``n (1 − p)`` is below ~5.

    Args:
        simulate_counts: ``θ (d,) → (successes (C,), trials (C,))``, a direct simulation of a
            point (fresh random numbers per draw; fractional successes allowed).
        draws: ``(D, d)`` posterior draws, ``D ≥ min_draws``, log10 yr (e.g. a random subset
            of :attr:`EmulatorPosterior.samples`).
        emulators: the ``C`` emulators, in the order of ``simulate_counts``'s constraints.
        min_draws: the fewest draws accepted (default 20).

    Returns:
        A :class:`PredictiveCheck`.
    """
    draws = np.asarray(draws, np.float64)
    emulators = tuple(emulators)
    if draws.ndim != 2 or draws.shape[0] < min_draws:
        raise ValueError(f"draws: need shape (D, d) with D ≥ {min_draws}, got {draws.shape}")
    if not emulators or any(e.dim != draws.shape[1] for e in emulators):
        raise ValueError(f"emulators: need at least one, each of dimension {draws.shape[1]}")
    counts = [tuple(np.asarray(x, np.float64) for x in simulate_counts(t)) for t in draws]
    k = np.stack([s for s, _ in counts])
    n = np.stack([t for _, t in counts])
    if k.shape != (len(draws), len(emulators)) or n.shape != k.shape:
        raise ValueError(f"simulate_counts: need (successes, trials) of shape ({len(emulators)},) "
                         f"per draw (one per emulator), got {k.shape[1:]}, {n.shape[1:]}")
    eta = np.stack([np.asarray(e.logit(draws), np.float64) for e in emulators], axis=1)
    p = np.clip(1.0 / (1.0 + np.exp(-eta)), 1e-12, 1 - 1e-12)  # float64 from the logit
    z = (k - n * p) / np.sqrt(n * p * (1 - p))
    chi2 = np.sum(z**2, axis=0)
    chi2_all = float(np.sum(chi2))
    return PredictiveCheck(theta=draws, successes=k, trials=n, frequency=k / n, predicted=p, z=z,
                           mean_z=z.mean(axis=0), frac_outliers=np.mean(np.abs(z) > 2, axis=0),
                           chi2=chi2, p_value=stats.chi2.sf(chi2, len(draws)),
                           chi2_all=chi2_all, p_value_all=float(stats.chi2.sf(chi2_all, z.size)))

"""Waiting-time readings of a timescale (docs/model.md §2a) against exact laws, in both samplers.

References are computed here with scipy in float64, independently of
:mod:`ghz_jax.model._waiting`: the survival ``S(a) = P(T ≥ a)`` of the uniform law clipped at
dt, of the gamma law of mean τ and standard deviation δτ, and of the memoryless reading
(geometric, or a mixture of geometrics under spread ``"entry"``).

* Sojourn law: isolated cells leaving σ = 0 by P_010 alone; the histogram of the step they
  leave in against ``S(a) − S(a + 1)`` (chi-square, p > 1e-4) and the Kolmogorov distance of
  ``M_0(t)/n`` from ``S(t)`` (below 1.95/√n: p ≈ 0.001 for a continuous law, conservative here).
* Competing timers: the same cells then enter σ = 1, which two intrinsic timers leave to
  absorbing states; the census at t_now against the discrete-time law (the split
  ``Π_c S_c(a) (1 − e^{−H(a)}) H_c(a)/H(a)`` per clock age, convolved with the step σ = 0 is
  left in), 5 binomial SE.
* The samplers agree with resets, onsets and colonization under every reading (5 SE), and
  ``gamma`` with ``δτ = τ`` is the memoryless reading with spread ``"none"`` in law (slow).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import NO_RESETS, assert_binomial_counts, assert_chi_square_fits, assert_two_sample_close
from scipy import stats

from ghz_jax import Galaxy, Geometry, Habitability, Resets, RunSpec, TransitionTensor, simulate, stack
from ghz_jax.kernels import RelaxedKernel
from ghz_jax.model import ParameterError, age_hazard, event_time, point_labels, survival

#: Chi-square level of the sojourn histograms.
ALPHA = 1e-4


def reference_survival(waiting: str, tau: float, dtau: float, age, spread: str = "none") -> np.ndarray:
    """``S(a) = P(T ≥ a)`` in float64 (docs/model.md §2a), ``a`` in steps (Myr)."""
    a = np.asarray(age, float)
    if waiting == "memoryless":
        if spread == "none" or dtau == 0:
            return np.exp(-a / tau)
        u = (np.arange(20_000) + 0.5) / 20_000  # τ' = max(U[τ − δτ, τ + δτ], dt)
        taus = np.maximum(tau + dtau * (2 * u - 1), 1.0)
        return np.exp(-a[:, None] / taus).mean(1)
    if dtau == 0:
        return (a <= tau).astype(float)
    if waiting == "uniform":
        return np.where(a <= 1.0, 1.0, stats.uniform(tau - dtau, 2 * dtau).sf(a))
    k = (tau / dtau) ** 2
    return stats.gamma(k, scale=dtau**2 / tau).sf(a)


def _run(tensor, kernel, t_now, runs=4, seed=0, resets=NO_RESETS, cells_per_kpc=5, **hab):
    galaxy = Galaxy(Geometry(cells_per_kpc=cells_per_kpc), t_now=t_now,
                    habitability=Habitability(**(hab or {"onset": "immediate"})))
    spec = RunSpec(runs=runs, seed=seed, chunk_steps=t_now, snapshot_epochs=(), kernel=kernel)
    return simulate(galaxy, tensor, resets, spec, progress=False).census


# ----------------------------------------------------------------------------- the laws
@pytest.mark.parametrize("waiting, tau, dtau", [
    ("uniform", 20.0, 10.0), ("uniform", 6.0, 12.0), ("gamma", 20.0, 10.0), ("gamma", 6.0, 12.0),
    ("gamma", 600.0, 100.0), ("gamma", 3000.0, 100.0), ("uniform", 7.0, 0.0),
])
def test_survival_matches_scipy(waiting, tau, dtau):
    age = np.arange(0, 4 * tau + 5 * dtau + 3)
    got = np.asarray(survival(waiting, jnp.float32(tau), jnp.float32(dtau), jnp.asarray(age, jnp.float32)))
    # float32 gamma survival: 3.5e-4 at shape 900 (GAMMA_SHAPE_MAX), 1e-5 below shape 40.
    tol = 4e-4 if (tau / max(dtau, 1e-9)) ** 2 > 40 else 2e-5
    np.testing.assert_allclose(got, reference_survival(waiting, tau, dtau, age), atol=tol)


def test_gamma_with_dtau_equal_to_tau_is_the_constant_hazard():
    age = jnp.arange(200.0)
    h = np.asarray(age_hazard("gamma", jnp.float32(40.0), jnp.float32(40.0), age))
    np.testing.assert_allclose(h, 1 / 40.0, rtol=2e-4)


def test_age_hazards_telescope_to_the_survival():
    age = jnp.arange(60.0)
    h = np.asarray(age_hazard("uniform", jnp.float32(20.0), jnp.float32(10.0), age))
    np.testing.assert_allclose(np.exp(-np.cumsum(h))[:-1],
                               reference_survival("uniform", 20.0, 10.0, np.arange(1, 60)), atol=1e-6)
    assert np.isinf(h[29]) and h[:10].max() == 0.0  # the timer ends by 30; none before 10


def test_event_time_sits_in_the_drawn_step():
    T = jnp.asarray([0.2, 1.0, 5.5, 29.99, np.inf], jnp.float32)
    ev = np.asarray(event_time("uniform", jnp.float32(20.0), jnp.float32(10.0), T, jnp.full(5, 0.7)))
    np.testing.assert_array_equal(np.floor(ev[:4]), np.floor(np.asarray(T[:4])))
    assert np.isinf(ev[4])


# ----------------------------------------------------------------------------- sojourns
#: The two competing timers of σ = 1 (P_120, P_130, τ ± δτ in Myr); σ = 2 and 3 absorb.
COMPETING = [(20.0, 10.0), (25.0, 10.0)]
#: (waiting, spread, [(τ, δτ) of P_010 per point]), one compiled program per row.
SOJOURNS = [
    pytest.param("memoryless", "none", [(20.0, 10.0)], id="memoryless-none"),
    pytest.param("memoryless", "entry", [(20.0, 10.0)], id="memoryless-entry", marks=pytest.mark.slow),
    pytest.param("uniform", "entry", [(20.0, 10.0), (6.0, 12.0), (9.0, 0.0)], id="uniform"),
    pytest.param("gamma", "entry", [(20.0, 10.0), (6.0, 12.0), (9.0, 0.0)], id="gamma"),
]


def _competing_law(waiting, spread, p0, t_now):
    """Expected census shares at ``t_now`` given the law ``p0`` of the step σ = 0 is left in.

    σ = 1 is entered at ``m + 1`` and left by the first of its two timers: per clock age ``a``
    the exact discrete-time split ``Π_c S_c(a) (1 − e^{−H(a)}) H_c(a)/H(a)``."""
    age = np.arange(t_now + 2)
    S = np.array([reference_survival(waiting, t, d, age, spread) for t, d in COMPETING])
    with np.errstate(divide="ignore", invalid="ignore"):
        H = np.nan_to_num(np.log(S[:, :-1]) - np.log(S[:, 1:]), nan=0.0)
    alive = S[:, :-1].prod(0)  # P(still in σ = 1 at clock age a)
    Htot = H.sum(0)
    share = np.where(Htot > 0, H / np.where(Htot > 0, Htot, 1.0), 0.0)
    won = np.cumsum(alive * -np.expm1(-Htot) * share, axis=1)  # P(channel c fired at ages <= a)
    shares = np.zeros(4)
    for m, p in enumerate(p0[:t_now]):  # left σ = 0 in step m: σ = 1 from m + 1, age t_now − m − 1
        a = t_now - m - 1
        if a < 0:
            continue
        shares[1] += p * alive[a]
        shares[2:] += p * (won[:, a - 1] if a > 0 else 0.0)
    shares[0] = 1.0 - p0[:t_now].sum()
    return shares


@pytest.mark.parametrize("kernel", ["exact", "clock"])
@pytest.mark.parametrize("waiting, spread, laws", SOJOURNS)
def test_sojourn_laws_and_competing_timers(kernel, waiting, spread, laws):
    """σ = 0 → 1 by P_010 alone (isolated cells, no resets, immediate onset), then two timers."""
    t_now = 150
    tensor = stack([TransitionTensor.from_timescales(
        {"P_010": law, "P_120": COMPETING[0], "P_130": COMPETING[1]}, unit="Myr", spread=spread,
        waiting=waiting) for law in laws])
    census = _run(tensor, kernel, t_now, runs=4, seed=11)
    for point, (tau, dtau) in enumerate(laws):
        c = census[point].sum(0).astype(float)  # (t_now + 1, 4), pooled over runs
        m0, n = c[:, 0], c[0, 0]
        S = reference_survival(waiting, tau, dtau, np.arange(t_now + 1), spread)
        what = f"{kernel}, {waiting} {tau} ± {dtau}"
        ks = np.abs(m0 / n - S).max()
        assert ks < 1.95 / np.sqrt(n), f"{what}: Kolmogorov distance {ks:.4g}"
        p0 = S[:-1] - S[1:]  # P(leaving σ = 0 in step a)
        if dtau == 0:  # a fixed duration: every cell leaves in step floor(τ)
            np.testing.assert_array_equal(m0, n * S, err_msg=what)
        else:
            left = np.append(m0[:-1] - m0[1:], m0[-1])  # leaving in step a; still in at t_now
            expected = n * np.append(p0, S[-1])
            keep = expected >= 5  # pool the bins of too small an expectation into one
            obs = np.append(left[keep], left[~keep].sum())
            exp = np.append(expected[keep], expected[~keep].sum())
            if exp[-1] < 5:
                obs, exp = np.append(obs[:-2], obs[-2:].sum()), np.append(exp[:-2], exp[-2:].sum())
            assert_chi_square_fits(obs, exp, ALPHA, what)
        if waiting == "memoryless" and spread == "entry":
            continue  # per-cell rates: the split is not a function of the mixture's survivals
        shares = _competing_law(waiting, spread, p0, t_now)
        assert_binomial_counts(c[-1], shares, n, what=f"{what}: census at t_now")


# ----------------------------------------------------------------------------- samplers
FAST = dict(P_010=(30, 30), P_120=(60, 10), P_230=(40, 10), P_310=(10, 5), P_134=(5, 1), P_234=(3, 1))


#: (runs, t_now, cells per kpc) of the sampler comparisons: the default suite's size, and a
#: larger one (``-m slow``, 2.5 min for the gamma case, which evaluates the gamma survival at
#: every cell in every exact step).
SIZES = [pytest.param((16, 120, 3), id="small"),
         pytest.param((64, 240, 5), id="large", marks=pytest.mark.slow)]


@pytest.mark.parametrize("size", SIZES)
@pytest.mark.parametrize("waiting", ["uniform", "gamma"])
def test_clock_matches_exact_under_timers_with_resets_onsets_and_colonization(waiting, size):
    runs, t_now, cpk = size
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr", waiting=waiting)
    resets = Resets(3e-3, 3e-3, 0.5)
    kw = dict(runs=runs, resets=resets, onset="pfr", cells_per_kpc=cpk)
    clock_c = _run(tensor, "clock", t_now, seed=1, **kw)[0]
    exact_c = _run(tensor, "exact", t_now, seed=2, **kw)[0]
    for t in (20, 60, 120, t_now):
        assert_two_sample_close(clock_c[:, t].astype(float), exact_c[:, t].astype(float),
                                what=f"{waiting}, t = {t}")


@pytest.mark.slow
def test_gamma_with_dtau_equal_to_tau_is_memoryless_in_law():
    runs, t_now, cpk = 48, 240, 5
    scales = {k: (v[0], v[0]) if k in ("P_010", "P_120", "P_230", "P_310") else v for k, v in FAST.items()}
    gamma = TransitionTensor.from_timescales(scales, unit="Myr", waiting="gamma", spread="none")
    memoryless = TransitionTensor.from_timescales(scales, unit="Myr", spread="none")
    kw = dict(runs=runs, resets=Resets(3e-3, 3e-3, 0.5), onset="pfr", cells_per_kpc=cpk)
    a = _run(gamma, "clock", t_now, seed=3, **kw)[0]
    b = _run(memoryless, "clock", t_now, seed=4, **kw)[0]
    for t in (20, 60, 120, t_now):
        assert_two_sample_close(a[:, t].astype(float), b[:, t].astype(float), what=f"t = {t}")


# ----------------------------------------------------------------------------- refusals
def test_relaxed_kernel_refuses_a_timer_reading():
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr", waiting="uniform")
    galaxy = Galaxy(Geometry(cells_per_kpc=2), t_now=10)
    with pytest.raises(ParameterError, match="waiting = 'uniform' is not supported by the relaxed"):
        RelaxedKernel().model(galaxy, NO_RESETS, tensor.structure)


def test_gamma_refuses_a_shape_beyond_the_float32_survival():
    with pytest.raises(ParameterError, match=r"P_120: .*shape \(tau/dtau\)\^2 = 3600 exceeds 900"):
        TransitionTensor.from_timescales({"P_120": (3000, 50)}, unit="Myr", waiting="gamma")
    # Forced elements are hazards, never timers: no limit there.
    TransitionTensor.from_timescales({"P_134": (3000, 1)}, unit="Myr", waiting="gamma")


def test_the_configuration_key_sets_the_reading_and_labels_name_it():
    from ghz_jax.io import apply_overrides, preset_config, resolve

    tensor = resolve(apply_overrides(preset_config("quick"), ["tensor.waiting=gamma"])).tensor
    assert tensor.structure.waiting == "gamma"
    assert TransitionTensor.from_dict(tensor.to_dict()).waiting == "gamma"
    assert point_labels(tensor) == ["waiting gamma"]

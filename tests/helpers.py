"""Shared settings and assertions of the test suite (importable from every test folder:
pyproject.toml sets pytest's ``pythonpath = ["tests"]``).

Statistical assertions compare with a fixed seed; each states its tolerance in standard
errors, ``N_SE`` unless a test says otherwise. Independent references (brute-force counts,
Markov chains) are in :mod:`oracles`.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from ghz_jax import Galaxy, Habitability, RelaxedKernel, Resets, RunSpec, Weights, simulate

#: No reset events at all (docs/model.md §5): SN II and GRB rates zero.
NO_RESETS = Resets(sn_rate=0.0, grb_rate=0.0)
#: Fast Table-2-like dynamics with colonization, in Myr: TCs and colonies within 100 Myr on
#: small lattices (the slab, disk and polar tests).
FAST_COLONIZATION = {"P_010": (40, 20), "P_120": (30, 10), "P_230": (20, 5), "P_310": (15, 5),
                     "P_134": (4, 1), "P_234": (4, 1)}
#: Every sampler of the one rule (docs/model.md §10), for tests that must hold in all of them.
SAMPLERS = ["exact", "clock", "relaxed", RelaxedKernel(fused=True)]


def run_ensemble(geometry, tensor, kernel="clock", t_now=60, runs=2, seed=0, resets=NO_RESETS,
                 weights=Weights(), epochs=None, **hab):
    """``(galaxy, ensemble)``: ``runs`` runs of one chunk on ``geometry`` (snapshots at
    ``epochs``, default t_now), the habitability options ``hab``."""
    galaxy = Galaxy(geometry, t_now=t_now, habitability=Habitability(**hab), weights=weights)
    spec = RunSpec(runs=runs, seed=seed, chunk_steps=t_now, kernel=kernel,
                   snapshot_epochs=tuple(epochs or (t_now,)))
    return galaxy, simulate(galaxy, tensor, resets, spec, progress=False)

#: Tolerance of every statistical comparison, in standard errors. For a correct implementation
#: a deviation beyond 5 SE has two-sided probability 2·Φ(−5) ≈ 5.7e-7 per comparison (normal
#: approximation), so the ~10³ comparisons of the suite fail falsely with probability < 1e-3;
#: a systematic error of 5 SE or more is caught.
N_SE = 5.0


def _message(what, **values):
    body = ", ".join(f"{k}={np.array2string(np.asarray(v), precision=6, threshold=40)}"
                     for k, v in values.items())
    return f"{what}: {body}" if what else body


def assert_within_se(observed, expected, se, n_se: float = N_SE, what: str = "", atol: float = 0.0):
    """``|observed − expected| ≤ n_se · se + atol``, elementwise (arrays broadcast).

    ``observed`` is an estimate (a count or a mean), ``expected`` its exact expectation and
    ``se`` its standard error. ``atol`` only for a stated floor (e.g. an integer count)."""
    observed, expected, se = (np.asarray(x, dtype=float) for x in (observed, expected, se))
    dev = np.abs(observed - expected)
    ok = dev <= n_se * se + atol
    assert np.all(ok), _message(what, observed=observed, expected=expected, se=se,
                                z=np.divide(dev, se, out=np.full(dev.shape, np.inf), where=se > 0))


def binomial_se(n, p):
    """Standard error of a Binomial(n, p) count."""
    n, p = np.asarray(n, dtype=float), np.asarray(p, dtype=float)
    return np.sqrt(n * p * (1.0 - p))


def assert_binomial_counts(observed, probs, n, n_se: float = N_SE, what: str = ""):
    """Counts ``observed`` of ``n`` trials against ``n · probs`` within ``n_se`` binomial
    standard errors, elementwise (e.g. a census against a distribution over states)."""
    probs = np.asarray(probs, dtype=float)
    assert_within_se(observed, n * probs, binomial_se(n, probs), n_se, what, atol=1e-9)


def mean_and_se(samples, axis: int = 0):
    """Sample mean and its standard error (``ddof = 1``) along ``axis``."""
    x = np.asarray(samples, dtype=float)
    n = x.shape[axis]
    return x.mean(axis), x.std(axis, ddof=1) / np.sqrt(n)


def assert_sample_mean(samples, expected, n_se: float = N_SE, what: str = "", axis: int = 0):
    """The mean of independent ``samples`` along ``axis`` equals ``expected`` within ``n_se``
    standard errors of the mean (estimated from the samples)."""
    m, se = mean_and_se(samples, axis)
    assert_within_se(m, expected, se, n_se, what)


def two_sample_z(a, b, axis: int = 0):
    """``(mean(a) − mean(b)) / se`` of independent samples along ``axis``, with
    ``se² = var(a)/n_a + var(b)/n_b`` (``ddof = 1``); 0 where both are constant and equal."""
    (ma, sa), (mb, sb) = mean_and_se(a, axis), mean_and_se(b, axis)
    d, se = ma - mb, np.hypot(sa, sb)
    return np.divide(d, se, out=np.where(d == 0, 0.0, np.inf) * np.sign(d), where=se > 0)


def assert_two_sample_close(a, b, n_se: float = N_SE, what: str = "", axis: int = 0, atol: float = 0.0):
    """Independent samples ``a`` and ``b`` have the same mean along ``axis``: the difference of
    the sample means is within ``n_se`` standard errors of that difference (``+ atol``)."""
    (ma, sa), (mb, sb) = mean_and_se(a, axis), mean_and_se(b, axis)
    assert_within_se(ma, mb, np.hypot(sa, sb), n_se, what, atol)


def assert_chi_square_fits(observed, expected, alpha: float, what: str = "", min_expected: float = 5.0):
    """Pearson chi-square goodness of fit of ``observed`` counts to ``expected`` counts (same
    total) at level ``alpha``: p-value > ``alpha``. Every expected count must be at least
    ``min_expected`` (validity of the chi-square approximation)."""
    observed, expected = np.asarray(observed, dtype=float), np.asarray(expected, dtype=float)
    assert expected.min() >= min_expected, _message(what, expected_min=expected.min())
    p = stats.chisquare(observed, expected).pvalue
    assert p > alpha, _message(what, p_value=p, observed=observed, expected=expected)


def assert_same_ensemble(a, b):
    """Two ``Ensemble`` results are bitwise equal: census (values and dtype; the outer
    region's too) and every snapshot array at every epoch."""
    assert a.census.dtype == b.census.dtype
    np.testing.assert_array_equal(a.census, b.census)
    assert (a.census_outer is None) == (b.census_outer is None)
    if a.census_outer is not None:  # a colonizable disk's outer region (docs/model.md §16)
        np.testing.assert_array_equal(a.census_outer, b.census_outer)
    assert sorted(a.snapshots) == sorted(b.snapshots)
    for e in a.snapshots:
        assert sorted(a.snapshots[e]) == sorted(b.snapshots[e]), e
        for k in a.snapshots[e]:
            np.testing.assert_array_equal(a.snapshots[e][k], b.snapshots[e][k], err_msg=f"{e} {k}")

"""Finer time steps, ``Galaxy.dt_myr = 1/k`` (docs/model.md §18).

The laws: with steps of ``dt`` each per-step probability is the one for ``dt`` (the joint
chain of a tiny lattice, brute force in :mod:`oracles`, at ``dt = 1, 1/2, 1/4``); that chain
converges to the continuous-time chain at first order in ``dt`` (its error halves with
``dt``); reset hits per step follow ``1 − e^{−Γ dt}``; a timer's duration is in Myr whatever
the step; every output stays on the Myr axis; ``dt = 1`` is the kernel itself, bit for bit.
Statistical comparisons are at ``N_SE`` standard errors with fixed seeds.
"""

from __future__ import annotations

import numpy as np
import oracles
import pytest
from helpers import NO_RESETS, assert_binomial_counts, assert_sample_mean, assert_two_sample_close
from scipy import stats

import ghz_jax as gj
from ghz_jax import Galaxy, Geometry, Habitability, Resets, RunSpec, TransitionTensor, simulate
from ghz_jax.kernels import ExactKernel, RelaxedKernel
from ghz_jax.kernels._base import in_myr
from ghz_jax.model import ParameterError, make_hit_fn, stream

#: Centre and its four edge neighbours: the tiny lattice of the joint chain (5 cells).
PLUS = Geometry(cells_per_kpc=0.13, r_inner_kpc=0.0, r_outer_kpc=10.0)
#: Timescales of a few Myr, so that the step's size shows: forced colonization by TCs.
SHORT = dict(P_010=3.0, P_120=3.0, P_230=4.0, P_310=3.0, P_134=2.0, P_234=2.0)
EPOCHS = (4, 8, 16)
FAST = dict(P_010=(30, 30), P_120=(60, 10), P_230=(40, 10), P_310=(10, 5), P_134=(5, 1), P_234=(3, 1))


def _ensemble(geometry, tensor, dt, kernel="exact", t_now=16, runs=8, seed=0, resets=NO_RESETS,
              epochs=(), chunk=None, **hab):
    galaxy = Galaxy(geometry, t_now=t_now, habitability=Habitability(**hab), dt_myr=dt)
    spec = RunSpec(runs=runs, seed=seed, chunk_steps=chunk or t_now, kernel=kernel,
                   snapshot_epochs=epochs)
    return simulate(galaxy, tensor, resets, spec, progress=False)


# ----------------------------------------------------------------------------- the setting
@pytest.mark.parametrize("dt", [0.3, 2.0, 0.0, -0.5, float("nan"), 1 / 101, "0.5", True])
def test_bad_step_is_refused_naming_dt_myr(dt):
    with pytest.raises(ParameterError, match=r"dt_myr = .*1/k Myr for an integer k in \[1, 100\]"):
        Galaxy(Geometry(cells_per_kpc=2), t_now=10, dt_myr=dt)


def test_step_count_bound_and_config_key():
    with pytest.raises(ParameterError, match="t_now / dt_myr = 2000000 steps exceeds 1000000"):
        Galaxy(Geometry(cells_per_kpc=2), t_now=1_000_000, dt_myr=0.5)
    with pytest.raises(gj.io.ConfigError, match="time.dt_myr"):
        gj.resolve({"time": {"dt_myr": 0.3}})
    g = gj.resolve({"grid": {"cells_per_kpc": 2.0}, "time": {"t_now": 10, "dt_myr": 0.1},
                    "run": {"snapshot_epochs": [10]}}).galaxy
    assert (g.substeps, g.n_steps, g.sfr_ratio().shape, g.pfr().shape) == (10, 100, (101,), (101,))
    assert g.lookback_gyr(0) == pytest.approx(0.01) and g.lookback_gyr(100) == 0.0


def test_one_myr_step_is_the_kernel_itself():
    """dt = 1: the same Model object and the same repr (so fingerprints of checkpoints and
    stored programs do not move); the golden hashes (tests/test_golden.py) pin the numbers."""
    galaxy = Galaxy(PLUS, t_now=5)
    model = ExactKernel().step_model(galaxy, NO_RESETS, TransitionTensor.from_timescales(SHORT, unit="Myr"))
    assert in_myr(model, 1) is model
    assert "dt_myr" not in repr(galaxy) and "dt_myr=0.5" in repr(Galaxy(PLUS, t_now=5, dt_myr=0.5))


# ----------------------------------------------------------------------------- exact laws
@pytest.mark.parametrize("kernel", ["exact", "clock"])
@pytest.mark.parametrize("k", [1, 2, 4])
def test_census_follows_the_joint_chain_of_its_step(kernel, k):
    """With forcing, no resets: E[census] at every Myr = the joint chain with steps of 1/k."""
    tensor = TransitionTensor.from_timescales(SHORT, unit="Myr", spread="none")
    ens = _ensemble(PLUS, tensor, 1 / k, kernel, runs=1500, seed=k, onset="immediate")
    law = oracles.joint_chain_census(PLUS.active, tensor, EPOCHS[-1] * k, dt=1 / k)[::k]
    c = ens.census[0].astype(float)
    for t in EPOCHS:
        assert_sample_mean(c[:, t], law[t], what=f"{kernel}, dt = 1/{k}, t = {t} Myr")
    if k == 4:  # the test tells the steps apart: dt = 1's law is far outside the tolerance
        coarse = oracles.joint_chain_census(PLUS.active, tensor, EPOCHS[-1])[EPOCHS[-1], 3]
        se = c[:, EPOCHS[-1], 3].std(ddof=1) / np.sqrt(c.shape[0])
        assert abs(coarse - law[EPOCHS[-1], 3]) > 10 * se


def test_the_step_converges_to_continuous_time_at_first_order():
    """The joint chain's distance to the continuous-time chain halves with dt (dt = 1, 1/2,
    1/4, 1/8); at dt = 1/4 the expected TC census is within 0.15 of 3.79 TCs (4 %)."""
    tensor = TransitionTensor.from_timescales(SHORT, unit="Myr", spread="none")
    exact = oracles.joint_generator_census(PLUS.active, tensor, EPOCHS)
    err = []
    for k in (1, 2, 4, 8):
        law = oracles.joint_chain_census(PLUS.active, tensor, EPOCHS[-1] * k, dt=1 / k)
        err.append(np.abs(law[[t * k for t in EPOCHS]] - exact).max())
    ratios = np.array(err[1:]) / np.array(err[:-1])
    assert np.all((ratios > 0.45) & (ratios < 0.55)), ratios
    assert err[2] < 0.15 and err[0] > 0.5, err


@pytest.mark.parametrize("correlated", [True, False])
def test_reset_hits_per_step_follow_the_rate_times_dt(correlated):
    """Hits per cell per step of dt = 1/4: 1 − e^{−Γ dt} (binomial over steps and cells)."""
    galaxy = Galaxy(Geometry(cells_per_kpc=5), t_now=20, dt_myr=0.25)
    resets = Resets(sn_rate=2e-3, grb_rate=0.0 if correlated else 2e-3, correlated=correlated)
    hit_fn = make_hit_fn(resets, galaxy)
    steps = np.arange(0, galaxy.n_steps, 4)
    hits = sum(int(np.asarray(hit_fn(stream(gj.model.step_key(np.array([0, 7], np.uint32), int(s)), 3), int(s))).sum())
               for s in steps)
    rate = (resets.sn_rate + resets.grb_rate) * galaxy.dt_myr * galaxy.sfr_ratio()[steps]
    n = galaxy.geometry.V0
    p = float(np.mean(-np.expm1(-rate)))
    assert_binomial_counts(np.array([hits, n * steps.size - hits]), np.array([p, 1 - p]),
                           n * steps.size, what=f"correlated={correlated}")


@pytest.mark.parametrize("kernel, waiting", [
    ("exact", "uniform"), ("exact", "gamma"), ("clock", "uniform"),
    pytest.param("clock", "gamma", marks=pytest.mark.slow)])
def test_timer_durations_are_in_myr_whatever_the_step(kernel, waiting):
    """σ = 0 → 1 by a 20 ± 10 Myr timer at dt = 1/4: the share still in σ = 0 at Myr t is the
    law's survival S(t) (Kolmogorov distance, as tests/kernels/test_waiting.py)."""
    tensor = TransitionTensor.from_timescales({"P_010": (20.0, 10.0)}, unit="Myr", waiting=waiting)
    ens = _ensemble(Geometry(cells_per_kpc=2), tensor, 0.25, kernel, t_now=40, runs=4, seed=5,
                    onset="immediate")
    c = ens.census[0].sum(0).astype(float)
    law = (stats.uniform(10.0, 20.0) if waiting == "uniform" else stats.gamma(4.0, scale=5.0))
    n = c[0, 0]
    ks = np.abs(c[:, 0] / n - law.sf(np.arange(41.0))).max()
    assert ks < 1.95 / np.sqrt(n), ks


# ----------------------------------------------------------------------------- samplers
@pytest.mark.parametrize("dt", [0.25, pytest.param(0.5, marks=pytest.mark.slow)])
def test_clock_matches_exact_with_resets_spread_and_onset(dt):
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    resets = Resets(3e-3, 3e-3, 0.5)
    geo = Geometry(cells_per_kpc=3)
    clock = _ensemble(geo, tensor, dt, "clock", t_now=60, runs=24, seed=1, resets=resets).census[0]
    exact = _ensemble(geo, tensor, dt, "exact", t_now=60, runs=24, seed=2, resets=resets).census[0]
    for t in (15, 30, 60):
        assert_two_sample_close(clock[:, t].astype(float), exact[:, t].astype(float), what=f"dt={dt}, t={t}")


def test_relaxed_forward_is_the_exact_step_and_differentiable():
    """At dt = 1/2 the relaxed kernels' forward lattices are the exact step's bit for bit, as at
    dt = 1, and the fused kernel's forward-mode derivative of the mean TC census along the
    colonization timescale (the Newton direction of docs/model.md §13) is finite and non-zero."""
    import jax
    import jax.numpy as jnp

    from ghz_jax.inference import ParameterSpace, history_fn, keys_for

    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    geo, resets = Geometry(cells_per_kpc=2), Resets(3e-3, 3e-3, 0.5)
    exact = _ensemble(geo, tensor, 0.5, "exact", t_now=20, runs=2, resets=resets)
    relaxed = _ensemble(geo, tensor, 0.5, RelaxedKernel(), t_now=20, runs=2, resets=resets)
    np.testing.assert_array_equal(relaxed.census, exact.census)
    galaxy = Galaxy(geo, t_now=20, dt_myr=0.5)
    space = ParameterSpace(tensor, ["P_134=P_234", "P_310"], lower=6.0, upper=9.0)
    hist = history_fn(galaxy, resets, space, kernel=RelaxedKernel(fused=True))
    value, tangent = jax.jvp(lambda th: hist(th, keys_for(0, 2))[1][:, -1, 3].mean(),
                             (space.from_tensor(tensor),), (jnp.array([1.0, 0.0]),))
    assert float(value) == exact.census[0, :, -1, 3].mean()
    assert np.isfinite(tangent) and tangent != 0, tangent


# ----------------------------------------------------------------------------- outputs
def test_outputs_stay_on_the_myr_axis_and_do_not_depend_on_chunks(tmp_path):
    """Census rows and snapshot epochs are Myr; TC ages are Myr (ceil of the entry step);
    chunking and a results file round-trip change nothing."""
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    geo, resets = Geometry(cells_per_kpc=2), Resets(3e-3, 3e-3, 0.5)
    one = _ensemble(geo, tensor, 0.25, "clock", t_now=40, runs=2, resets=resets, epochs=(20, 40))
    chunked = _ensemble(geo, tensor, 0.25, "clock", t_now=40, runs=2, resets=resets, epochs=(20, 40),
                        chunk=7)
    assert one.census.shape == (1, 2, 41, 4)
    np.testing.assert_array_equal(one.census, chunked.census)
    for t in (20, 40):
        snap = one.snapshots[t]
        np.testing.assert_array_equal(snap["tc_age"], chunked.snapshots[t]["tc_age"])
        tc = snap["lattice"] == 3
        assert np.all((snap["tc_age"][tc] >= 0) & (snap["tc_age"][tc] <= t)) and np.all(snap["tc_age"][~tc] == -1)
        np.testing.assert_array_equal(tc.sum((-1, -2)), one.census[:, :, t, 3])
    path = gj.io.save_results(one, tmp_path / "dt.nc")
    np.testing.assert_array_equal(gj.io.load_results(path).census, one.census)


def test_cells_report_entry_steps_in_myr():
    """Entry steps of dt = 1/k map to the Myr at whose end they fall: a transition in step s
    is at (s + 1)/k Myr, reported as ceil((s + 1)/k), the 1-Myr convention."""
    from ghz_jax.kernels._base import _in_myr

    steps = np.array([0, 1, 2, 3, 4, 5, 41])
    np.testing.assert_array_equal(np.asarray(_in_myr(steps, 2)), [0, 1, 1, 2, 2, 3, 21])
    galaxy = Galaxy(PLUS, t_now=10, dt_myr=0.25)
    assert int(_in_myr(np.int32(galaxy.n_steps + 1), 4)) == galaxy.t_now + 1  # never habitable

"""Tests of ghz_jax.relaxed: the straight-through sampler has the exact step's distribution.

Statistical checks use fixed seeds; tolerances are 5 standard errors or chi-square p > 1e-4
(false-failure probability ~1e-6 / 1e-4 per comparison for a correct implementation)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ghz_jax import Galaxy, Geometry, Resets, TransitionTensor, make_model
from ghz_jax.inference import keys_for
from ghz_jax.kernels import (
    DEFAULT_TEMPERATURE,
    category_logits,
    conditional_perturbed,
    gumbel,
    make_relaxed_model,
    rollout,
    sample_categories,
)
from helpers import N_SE, NO_RESETS, assert_chi_square_fits, assert_two_sample_close
from oracles import competing_hazards

T_NOW = 60
RUNS = 64
TAUS_MYR = {"P_010": (15.0, 10.0), "P_120": (20.0, 5.0), "P_230": (30.0, 10.0),
            "P_134": (6.0, 2.0), "P_234": (6.0, 2.0), "P_310": (15.0, 5.0)}
#: Fixed slot hazards (S = 2) spanning rare, common, one-slot, saturated and frozen cells.
HAZARDS = np.array([[0.05, 0.02], [0.5, 0.0], [0.0, 0.3], [1.5, 2.0], [0.0, 0.0]], np.float32)


def draws(mode, n, seed):
    """``n`` draws per hazard row: ``(k (rows, n), y (rows, 3, n))``."""
    h = jnp.asarray(np.repeat(HAZARDS[:, :, None], n, 2).transpose(1, 0, 2))  # (S, rows, n)
    key = jax.random.PRNGKey(seed)
    u = jax.random.uniform(jax.random.fold_in(key, 1), h.shape[1:])
    v = jax.random.uniform(jax.random.fold_in(key, 3), (4,) + h.shape[1:], minval=1e-12)
    k, y = jax.jit(sample_categories, static_argnums=4)(h, u, v, DEFAULT_TEMPERATURE, mode)
    return np.asarray(k), np.asarray(jnp.moveaxis(y, 0, 1))


@pytest.mark.parametrize("mode", ["st", "soft"])
def test_category_frequencies_chi_square(mode):
    """Per-cell category frequencies for fixed hazards match the competing-hazards law."""
    n = 20_000
    k, y = draws(mode, n, seed=11)
    for row, h in enumerate(HAZARDS):
        p = competing_hazards(h.astype(np.float64))  # (stay, slot 1, slot 2), docs/model.md §3
        counts = np.bincount(k[row], minlength=3)
        assert np.all(counts[p == 0] == 0), (h, counts)
        keep = p > 0
        if keep.sum() > 1:
            assert_chi_square_fits(counts[keep], n * p[keep], 1e-4, f"{mode} {h}")
        if mode == "st":  # the forward value is exactly one-hot of the hard draw
            np.testing.assert_array_equal(y[row], np.eye(3, dtype=np.float32)[k[row]].T)


def test_conditional_gumbel_has_the_gumbel_softmax_law():
    """Noise drawn conditionally on the exact step's category gives (hard, soft) the joint law
    of the usual Gumbel-max / Gumbel-softmax pair: E[soft_c · 1{k = c'}] agree."""
    n, T = 40_000, DEFAULT_TEMPERATURE
    h = jnp.asarray(np.repeat(HAZARDS[:4, :, None], n, 2).transpose(1, 0, 2))

    @jax.jit
    def both(key):
        logits = category_logits(h)
        u = jax.random.uniform(jax.random.fold_in(key, 1), h.shape[1:])
        v = jax.random.uniform(jax.random.fold_in(key, 2), (4,) + h.shape[1:], minval=1e-12)
        k_st, _ = sample_categories(h, u, v, T, "st")
        pert = conditional_perturbed(logits, k_st, v)
        w = jax.random.uniform(jax.random.fold_in(key, 3), (3,) + h.shape[1:], minval=1e-12)
        pert_free = logits + gumbel(w)
        return (k_st, jnp.argmax(pert, 0), jax.nn.softmax(pert / T, 0),
                jnp.argmax(pert_free, 0), jax.nn.softmax(pert_free / T, 0))

    k_st, k_pert, soft_st, k_free, soft_free = both(jax.random.PRNGKey(5))
    assert bool(jnp.all(k_pert == k_st))
    for c2 in range(3):
        xa = np.asarray(soft_st * (k_st == c2))  # (3, rows, n)
        xb = np.asarray(soft_free * (k_free == c2))
        # (a standard-error floor of 1e-7 for float32 means of constant samples)
        assert_two_sample_close(xa, xb, axis=-1, atol=N_SE * 1e-7, what=f"k = {c2}")


# ------------------------------------------------------------------ whole-lattice histories
def small_world(spread="entry", with_resets=True):
    """20 × 20 box (V0 = 204), PFR onset, correlated SN + GRB resets (or none)."""
    galaxy = Galaxy(Geometry(cells_per_kpc=1.0), t_now=T_NOW)
    rate = 3e-3 if with_resets else 0.0
    resets = Resets(sn_rate=rate, grb_rate=rate, grb_radius_kpc=1.5)
    tensor = TransitionTensor.from_timescales(TAUS_MYR, unit="Myr", spread=spread)
    return galaxy, resets, tensor


@functools.lru_cache(maxsize=None)
def histories(kind, spread="entry"):
    """Jitted ``keys → (final states, census (R, T+1, 4))`` of the exact or relaxed model."""
    galaxy, resets, tensor = small_world(spread)
    model = (make_model if kind == "exact" else make_relaxed_model)(galaxy, resets, tensor)
    return jax.jit(jax.vmap(lambda key: rollout(model, tensor, key, T_NOW))), tensor


def test_straight_through_forward_is_the_exact_step_bit_for_bit():
    """Same run keys → the same lattice, entry steps and census as step.make_model, with
    resets, spread "entry" and PFR onset; the relaxed x is exactly one_hot(lattice)."""
    keys = keys_for(0, RUNS)
    ex_state, ex_cen = histories("exact")[0](keys)
    rl_state, rl_cen = histories("relaxed")[0](keys)
    np.testing.assert_array_equal(np.asarray(rl_state.cell.lattice), np.asarray(ex_state.lattice))
    np.testing.assert_array_equal(np.asarray(rl_state.cell.entered), np.asarray(ex_state.entered))
    np.testing.assert_array_equal(np.asarray(rl_cen), np.asarray(ex_cen))
    onehot = jax.nn.one_hot(rl_state.cell.lattice, 4, axis=1)
    np.testing.assert_array_equal(np.asarray(rl_state.x), np.asarray(onehot))
    assert float(ex_cen[:, -1, 3].mean()) > 1.0  # TCs exist, so colonization was exercised


def test_census_distribution_matches_exact_over_seeds():
    """Census at several epochs: relaxed (seed 1) vs exact (seed 2), independent runs."""
    rl = np.asarray(histories("relaxed")[0](keys_for(1, RUNS))[1])
    ex = np.asarray(histories("exact")[0](keys_for(2, RUNS))[1])
    for t in (T_NOW // 3, 2 * T_NOW // 3, T_NOW):
        assert_two_sample_close(rl[:, t], ex[:, t], what=f"census at t={t}")


def test_spread_run_gradient_is_finite_and_nonzero():
    """Spread "run" (τ = τ̄ + δτ(2u − 1) per run) is reparameterized: d M_3 / d log τ exists."""
    tensor = TransitionTensor.from_timescales(TAUS_MYR, unit="Myr", spread="run")
    galaxy = Galaxy(Geometry(cells_per_kpc=0.13, r_inner_kpc=0.0, r_outer_kpc=10.0), t_now=T_NOW)
    model = make_relaxed_model(galaxy, NO_RESETS, tensor)
    key = keys_for(3, 1)[0]

    def m3_final(log_tau):
        t = TransitionTensor(tensor.elements, jnp.exp(log_tau), tensor.dtau_myr, tensor.reset,
                             tensor.spread, tensor.conversion)
        return rollout(model, t, key, T_NOW)[1][-1, 3]

    g = np.asarray(jax.jit(jax.jacfwd(m3_final))(jnp.log(tensor.tau_myr)))
    assert np.all(np.isfinite(g)) and np.any(g != 0), g


def test_soft_forward_approaches_the_hard_chain_at_low_temperature():
    """mode="soft": at T → 0 the relaxed lattice value is the one-hot of its Gumbel-max chain."""
    galaxy, resets, tensor = small_world("none", with_resets=False)
    model = make_relaxed_model(galaxy, resets, tensor, mode="soft", temperature=1e-3)
    state, cen = jax.jit(lambda k: rollout(model, tensor, k, 30))(keys_for(4, 1)[0])
    onehot = jax.nn.one_hot(state.cell.lattice, 4, axis=0)
    assert float(jnp.abs(state.x - onehot).max()) < 1e-2
    np.testing.assert_allclose(np.asarray(cen.sum(-1)), galaxy.geometry.V0, rtol=1e-5)


def test_bad_mode_raises():
    galaxy, resets, tensor = small_world("none")
    with pytest.raises(ValueError, match="mode"):
        make_relaxed_model(galaxy, resets, tensor, mode="hard")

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
    RelaxedKernel,
    category_logits,
    conditional_perturbed,
    gumbel,
    make_relaxed_model,
    rollout,
    sample_categories,
)
from ghz_jax.kernels._relaxed import _soft_tangent, uniform, uniform_planes
from helpers import N_SE, NO_RESETS, assert_chi_square_fits, assert_sample_mean, assert_two_sample_close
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
    """Jitted ``keys → (final states, census (R, T+1, 4))`` of the exact, relaxed or fused
    relaxed model."""
    galaxy, resets, tensor = small_world(spread)
    if kind == "exact":
        model = make_model(galaxy, resets, tensor)
    else:
        model = make_relaxed_model(galaxy, resets, tensor, fused=kind == "fused")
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


# ------------------------------------------------------------------ random numbers
@pytest.mark.parametrize("shape, minval", [((20, 21), 0.0), ((4, 20, 21), 1e-12), ((3,), 0.0)])
def test_uniform_is_jax_random_uniform_bit_for_bit(shape, minval):
    """The unrolled Threefry of the relaxed kernel gives jax.random.uniform's bits (under
    jit, where XLA simplifies both alike)."""
    key = jax.random.fold_in(jax.random.PRNGKey(3), 7)
    want = jax.jit(lambda k: jax.random.uniform(k, shape, minval=minval))(key)
    got = jax.jit(lambda k: uniform(k, shape, minval))(key)
    np.testing.assert_array_equal(np.asarray(got).view(np.uint32), np.asarray(want).view(np.uint32))


def test_uniform_planes_are_uniform_and_independent():
    """Both Threefry words as separate uniforms: mean 1/2, variance 1/12, uncorrelated planes."""
    v = np.asarray(jax.jit(lambda k: uniform_planes(k, 3, (200, 200), 1e-12))(jax.random.PRNGKey(0)))
    assert v.shape == (3, 200, 200) and v.min() >= 1e-12 and v.max() < 1.0
    n = v[0].size
    for plane in v:
        assert_sample_mean(plane.ravel(), 0.5, what="mean")
        assert abs(plane.var() - 1 / 12) < N_SE * np.sqrt(1 / 180 / n)  # var of (u - 1/2)^2 is 1/180
    for a, b in ((0, 1), (0, 2), (1, 2)):
        assert abs(np.corrcoef(v[a].ravel(), v[b].ravel())[0, 1]) < N_SE / np.sqrt(n)


# ------------------------------------------------------------------ the fused step
def test_fused_forward_is_the_default_bit_for_bit():
    """RelaxedKernel(fused=True): lattice, entry steps, census and x are the default mode's
    (hence the exact step's), with resets, spread "entry" and PFR onset."""
    keys = keys_for(0, 16)
    df_state, df_cen = histories("relaxed")[0](keys)
    fu_state, fu_cen = histories("fused")[0](keys)
    for a, b in zip(jax.tree.leaves(fu_state), jax.tree.leaves(df_state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(fu_cen), np.asarray(df_cen))


def test_fused_relaxed_sample_tangent_is_the_default_straight_through():
    """Given the same uniforms (the default's per category, the fused one's per rank among the
    categories other than the drawn one), the fused tangent of the relaxed sample (the
    exponential race) equals the default sample_categories(..., "st") tangent."""
    n, T = 2000, DEFAULT_TEMPERATURE
    hz = np.concatenate([HAZARDS, [[1e-4, 3e-3], [20.0, 0.1]]]).astype(np.float32)
    h = jnp.asarray(np.repeat(hz[:, :, None], n, 2).transpose(1, 0, 2))  # (S, rows, n)
    key = jax.random.PRNGKey(0)
    u = jax.random.uniform(jax.random.fold_in(key, 1), h.shape[1:])
    v_rank = np.asarray(jax.random.uniform(jax.random.fold_in(key, 2), (3,) + h.shape[1:], minval=1e-12))
    dh = jax.random.normal(jax.random.fold_in(key, 3), h.shape) * h
    k = np.asarray(sample_categories(h, u, jnp.full((4,) + h.shape[1:], 0.5), T, "st")[0])
    v_cat = np.full((4,) + h.shape[1:], 0.5, np.float32)
    v_cat[0] = v_rank[0]
    for c in range(3):
        for drawn in range(3):
            if c != drawn:
                v_cat[1 + c][k == drawn] = v_rank[1 + c - (c > drawn)][k == drawn]
    _, (_, want) = jax.jvp(lambda hh: sample_categories(hh, u, jnp.asarray(v_cat), T, "st"), (h,), (dh,))
    for power in (4, None):  # integer 1/T and the general power
        got = np.stack(_soft_tangent(h, dh, jnp.asarray(k), jnp.asarray(v_rank), 1 / T, power))
        np.testing.assert_allclose(got, np.asarray(want), rtol=0, atol=1e-5 * np.abs(want).max())


def test_fused_gradient_has_the_default_law():
    """Per run, d M_σ(t_now) / d log τ (every element at once) of the fused and the default
    kernel on the same keys: the same forward history, different Gumbel noise, so their
    paired difference has mean zero."""
    galaxy, resets, tensor = small_world("entry")

    def jac(fused):
        model = make_relaxed_model(galaxy, resets, tensor, fused=fused)

        def one(key):
            def f(log_tau):
                t = TransitionTensor(tensor.elements, jnp.exp(log_tau), tensor.dtau_myr,
                                     tensor.reset, tensor.spread, tensor.conversion)
                return rollout(model, t, key, T_NOW)[1][-1]
            lt = jnp.log(tensor.tau_myr)
            return jax.jvp(f, (lt,), (jnp.ones_like(lt),))[1]
        return np.asarray(jax.jit(jax.vmap(one))(keys_for(5, RUNS)))

    fused, default = jac(True), jac(False)
    assert np.abs(default).max() > 1.0  # the gradient is exercised
    assert_sample_mean(fused - default, 0.0, what="fused − default d M(t_now)")


def test_fused_needs_straight_through():
    with pytest.raises(ValueError, match="fused"):
        RelaxedKernel(mode="soft", fused=True)


# ------------------------------------------------------------------ warm starts
@pytest.mark.parametrize("fused", [False, True])
def test_rollout_from_its_own_state_at_t0_is_the_full_rollout(fused):
    """rollout(state=s(t0), t0=t0) continues the full history bit for bit."""
    galaxy, resets, tensor = small_world("entry")
    model = make_relaxed_model(galaxy, resets, tensor, fused=fused)
    key, t0 = keys_for(6, 1)[0], 25

    @jax.jit
    def both(key):
        full_state, full = rollout(model, tensor, key, T_NOW)
        mid, head = rollout(model, tensor, key, t0)
        state, tail = rollout(model, tensor, key, T_NOW - t0, state=mid, t0=t0)
        return full_state, full, state, jnp.concatenate([head, tail[1:]])

    full_state, full, state, joined = both(key)
    np.testing.assert_array_equal(np.asarray(joined), np.asarray(full))
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(full_state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("spread", ["entry", "run"])
def test_grad_from_is_exact_before_the_first_tc(spread):
    """rollout(grad_from=t, reattach=kernel.reattach): the values are the full history's bit
    for bit; for colonization and TC lifetime (no effect on the lattice before the first TC)
    the derivative is the full history's in every run whose first TC comes at or after t,
    and differs in the others (the omitted share)."""
    galaxy, resets, tensor = small_world(spread, with_resets=False)
    kernel = RelaxedKernel(fused=True)
    model = kernel.model(galaxy, resets, tensor)
    idx = jnp.array([tensor.elements.index(e) for e in ("P_134", "P_234", "P_310")])

    def tangents(grad_from):
        def one(key):
            def f(log_tau):
                t = TransitionTensor(tensor.elements, tensor.tau_myr.at[idx].set(jnp.exp(log_tau)),
                                     tensor.dtau_myr, tensor.reset, tensor.spread, tensor.conversion)
                return rollout(model, t, key, T_NOW, grad_from=grad_from, reattach=kernel.reattach)[1]
            lt = jnp.log(tensor.tau_myr[idx])
            return jax.jvp(f, (lt,), (jnp.ones_like(lt),))
        return [np.asarray(a) for a in jax.jit(jax.vmap(one))(keys_for(7, 16))]

    cen, full = tangents(None)
    first_tc = np.argmax(cen[:, :, 3] > 0, axis=1)
    grad_from = int(np.median(first_tc))
    cen_w, warm = tangents(grad_from)
    np.testing.assert_array_equal(cen_w, cen)
    quiet = first_tc > grad_from  # no TC up to the state at grad_from
    assert 0 < quiet.sum() < len(quiet), first_tc
    np.testing.assert_allclose(warm[quiet], full[quiet], rtol=0, atol=1e-5 * np.abs(full).max())
    assert np.abs(warm[~quiet] - full[~quiet]).max() > 1e-3 * np.abs(full).max()

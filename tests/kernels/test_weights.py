"""Spatial weights of an element's hazard, and panspermia (docs/model.md §15).

Laws: a weight ``w`` multiplies the hazard, so an isolated cell leaves σ = 0 by an intrinsic
channel with probability ``1 − exp(−w·h)`` per step and a forced one with ``1 − exp(−w·n·h)``;
weights of 1 change no bit. Statistical checks use fixed seeds and 5 binomial or two-sample
standard errors (helpers.N_SE)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import NO_RESETS, SAMPLERS, assert_binomial_counts, assert_same_ensemble, assert_two_sample_close
from oracles import moore_counts

import ghz_jax.kernels._clock as clock
from ghz_jax import (
    Galaxy,
    Geometry,
    Habitability,
    ParameterError,
    Resets,
    RunSpec,
    TransitionTensor,
    Weights,
    fiducial,
    simulate,
)
from ghz_jax.kernels import CellState, RelaxedState, make_model, make_relaxed_model
from ghz_jax.model import INERT, PANSPERMIA, table_hazards

#: A radial step: w = 2 inside 7.5 kpc, 1 to 9 kpc, 0 beyond (cell centres never fall in the
#: 1e-6-kpc ramps at R = 10).
STEP = [[6.0, 2.0], [7.5, 2.0], [7.500001, 1.0], [9.0, 1.0], [9.000001, 0.0], [10.0, 0.0]]


def _ensemble(kernel, tensor, weights, t_now, runs=2, seed=0, resets=NO_RESETS, R=10.0,
              epochs=None, **hab):
    galaxy = Galaxy(Geometry(R), t_now=t_now, habitability=Habitability(**hab), weights=weights)
    spec = RunSpec(runs=runs, seed=seed, chunk_steps=t_now, kernel=kernel,
                   snapshot_epochs=tuple(epochs or (t_now,)))
    return galaxy, simulate(galaxy, tensor, resets, spec, progress=False)


# --------------------------------------------------------------------------- values
@pytest.mark.parametrize("weights, param", [
    ({"P_010": -1.0}, "P_010"), ({"P_010": float("nan")}, "P_010"), ({"P_134": "halo"}, "P_134"),
    ({"P_134": [[8.0, 1.0], [7.0, 2.0]]}, "P_134"), ({"P_134": [[8.0, 1.0]]}, "P_134"),
    ({"P_134": [[6.0, -1.0], [9.0, 1.0]]}, "P_134"), ({"P_105": 1.0}, "P_105"), ({"X": 1.0}, "X"),
    ({"P_010": True}, "P_010"),
])
def test_a_bad_weight_is_refused_naming_its_element(weights, param):
    with pytest.raises(ParameterError) as err:
        Weights(weights)
    assert err.value.kind == "Weights" and [p.param for p in err.value.problems] == [param]


@pytest.mark.parametrize("field", ["scale_length_kpc", "r_sun_kpc"])
def test_the_stellar_density_lengths_must_be_positive(field):
    with pytest.raises(ParameterError, match=field):
        Weights(**{field: 0.0})


def test_stellar_density_is_one_at_the_sun_and_the_panspermia_default():
    w = Weights({"P_134": [[6.0, 3.0], [10.0, 1.0]]})
    r = np.array([8.0, 10.6, 6.0])
    for name in PANSPERMIA:
        assert w.weight_of(name) == "stellar_density"
        np.testing.assert_allclose(w.field(name, r), np.exp(-(r - 8.0) / 2.6))
    np.testing.assert_allclose(w.field("P_134", [6.0, 8.0, 12.0]), [3.0, 2.0, 1.0])
    assert w.weight_of("P_010") is None and np.all(w.field("P_010", r) == 1.0)
    assert Weights({"P_012": 1.0}).weight_of("P_012") == 1.0  # its own weight wins


def test_a_weight_needs_its_element_and_a_timer_takes_only_zero_or_one():
    galaxy = Galaxy(Geometry(5.0), t_now=10, weights=Weights({"P_012": 1.0}))
    with pytest.raises(ParameterError, match="P_012.*no timescale"):
        make_model(galaxy, NO_RESETS, fiducial())
    timer = fiducial(waiting="uniform")
    half = Galaxy(Geometry(5.0), t_now=10, weights=Weights({"P_010": 0.5}))
    with pytest.raises(ParameterError, match="P_010.*0 or 1"):
        make_model(half, NO_RESETS, timer)
    make_model(half, NO_RESETS, fiducial())  # memoryless: any weight
    forced = Galaxy(Geometry(5.0), t_now=10, weights=Weights({"P_134": 0.5, "P_010": 0.0}))
    make_model(forced, NO_RESETS, timer)  # forced elements stay hazards under a timer


# --------------------------------------------------------------------------- bit for bit
@pytest.mark.parametrize("kernel", SAMPLERS + ["clock-uniform"], ids=str)
def test_weights_of_one_change_no_bit(kernel):
    waiting = "memoryless"
    if kernel == "clock-uniform":
        kernel, waiting = "clock", "uniform"
    ones = Weights({name: 1.0 for name in ("P_010", "P_120", "P_134", "P_034", "P_310")})
    args = dict(t_now=60, runs=2, seed=4, resets=Resets(2e-3, 2e-3, 0.3), R=3.0, epochs=(0, 60))
    tensor = TransitionTensor.from_timescales(
        {"P_010": (40, 20), "P_120": (60, 10), "P_230": (30, 10), "P_310": (15, 5),
         "P_134": (6, 1), "P_234": (6, 1), "P_034": (20, 5)}, unit="Myr", waiting=waiting)
    assert_same_ensemble(_ensemble(kernel, tensor, Weights(), **args)[1],
                         _ensemble(kernel, tensor, ones, **args)[1])


# --------------------------------------------------------------------------- laws
@pytest.mark.parametrize("kernel, waiting", [("exact", "memoryless"), ("clock", "memoryless"),
                                             ("relaxed", "memoryless"), ("clock", "uniform"),
                                             ("exact", "uniform")])
def test_an_intrinsic_weight_scales_the_markov_law(kernel, waiting):
    """Biogenesis only, every cell habitable from t = 0: a cell of weight w is still lifeless at
    t with probability exp(−w t/τ) (memoryless), or 1 for t < τ and then 0 where w = 1 (a
    fixed 60-Myr timer); never where w = 0."""
    tau = 60.0
    tensor = TransitionTensor.from_timescales({"P_010": (tau, 0.0)}, unit="Myr", spread="none",
                                              waiting=waiting)
    table = STEP if waiting == "memoryless" else [[6.0, 1.0], [9.0, 1.0], [9.000001, 0.0]]
    galaxy, ens = _ensemble(kernel, tensor, Weights({"P_010": table}), 100, runs=2,
                            epochs=(30, 100), onset="immediate")
    w = Weights({"P_010": table}).field("P_010", galaxy.geometry.radius_kpc)
    for t in (30, 100):
        lattice = ens.snapshots[t]["lattice"][0]  # (runs, n, n)
        for weight in np.unique(w[galaxy.geometry.active]):
            cells = galaxy.geometry.active & (w == weight)
            n = int(cells.sum()) * lattice.shape[0]
            lifeless = int((lattice[:, cells] == 0).sum())
            if waiting == "memoryless":
                p = np.exp(-weight * t / tau)
                assert_binomial_counts([lifeless, n - lifeless], [p, 1 - p], n,
                                       what=f"w = {weight}, t = {t}")
            else:
                assert lifeless == (n if weight == 0 or t < tau else 0), (weight, t, lifeless)


def _colonies_after_one_step(model, tensor, lattice, keys, relaxed):
    """New TCs per cell after one step of the dense reference/relaxed step from ``lattice``."""
    hz = table_hazards(tensor, model.layout, jnp.zeros(len(tensor.elements)))
    lat = jnp.asarray(lattice, jnp.uint8)
    zeros = jnp.zeros(lat.shape, jnp.int32)
    state = CellState(lat, hz, zeros, zeros)
    if relaxed:
        state = RelaxedState(state, jax.nn.one_hot(lat, 4, axis=0, dtype=jnp.float32))
    step = jax.jit(lambda k: model.step_fn(state, 0, k, tensor))
    out = []
    for k in keys:
        new = step(k)
        new = new.cell if relaxed else new
        out.append((np.asarray(new.lattice) == 3) & (np.asarray(lattice) == 1))
    return np.sum(out, 0)


@pytest.mark.parametrize("relaxed", [False, True])
def test_a_forced_weight_scales_one_steps_forced_law(relaxed):
    """TCs on 12 % of the cells at random, simple life elsewhere: a σ = 1 cell with n TC
    neighbours and weight w becomes a TC in one step with probability 1 − exp(−w·n·h),
    h = 1/τ."""
    tau = 40.0
    geo = Geometry(cells_per_kpc=20, r_inner_kpc=0.0, r_outer_kpc=3.0)  # 120 × 120, a disc
    table = [[0.0, 2.0], [1.5, 2.0], [1.500001, 0.5], [3.0, 0.5]]
    galaxy = Galaxy(geo, t_now=10, weights=Weights({"P_134": table}))
    tensor = TransitionTensor.from_timescales({"P_134": (tau, 0.0)}, unit="Myr", spread="none")
    make = make_relaxed_model if relaxed else make_model
    model = make(galaxy, NO_RESETS, tensor)
    tcs = np.random.default_rng(0).random(geo.shape) < 0.12
    lattice = np.where(geo.active, np.where(tcs, 3, 1), INERT)
    keys = [jax.random.fold_in(jax.random.PRNGKey(7), i) for i in range(24)]
    got = _colonies_after_one_step(model, tensor, lattice, keys, relaxed)
    w = Weights({"P_134": table}).field("P_134", geo.radius_kpc)
    n_tc = moore_counts(lattice, 3)
    for weight in (2.0, 0.5):
        for n in (1, 2, 3):
            cells = (lattice == 1) & (w == weight) & (n_tc == n)
            p = 1 - np.exp(-weight * n / tau)
            trials = int(cells.sum()) * len(keys)
            hits = int(got[cells].sum())
            assert trials > 2000
            assert_binomial_counts([hits, trials - hits], [p, 1 - p], trials, what=f"w={weight}, n={n}")


def test_the_clock_kernel_schedules_weighted_clocks_at_one_over_w():
    """``enter`` with the same uniforms: the intrinsic wait and the forced threshold (in
    neighbour-steps) of a cell of weight w are those of weight 1 divided by w."""
    geo = Geometry(cells_per_kpc=5)
    tensor = TransitionTensor.from_timescales(
        {"P_010": (30, 10), "P_120": (60, 10), "P_134": (5, 1), "P_310": (10, 5)}, unit="Myr")
    elements = {"P_010": 2.5, "P_120": 0.0, "P_134": 4.0}
    plain = clock.clock_tables(Galaxy(geo, t_now=10), NO_RESETS, tensor)
    weighted = clock.clock_tables(Galaxy(geo, t_now=10, weights=Weights(elements)), NO_RESETS, tensor)
    cells = jnp.asarray(np.flatnonzero(geo.active.ravel())[:64], jnp.int32)
    u = jax.random.uniform(jax.random.PRNGKey(3), (64, clock.n_uniforms(plain, tensor)))
    for state, name in ((0, "P_010"), (1, "P_134")):
        s = jnp.full(64, state, jnp.int32)
        t1, _, r1, _ = clock.enter(plain, tensor, s, cells, 5, 0, u, None)
        tw, _, rw, _ = clock.enter(weighted, tensor, s, cells, 5, 0, u, None)
        if state == 0:
            np.testing.assert_allclose(np.asarray(tw) - 5, (np.asarray(t1) - 5) / elements[name], rtol=1e-5)
        else:
            np.testing.assert_allclose(np.asarray(rw), np.asarray(r1) / elements[name], rtol=1e-5)
            # P_120, weight 0, is state 1's only intrinsic channel: it never fires.
            assert np.all(np.isinf(np.asarray(tw)))


def test_the_samplers_agree_with_panspermia_on():
    """Table-2-like dynamics sped up, with P_012, P_013, P_014 weighted by the stellar density:
    the clock kernel and the reference step agree in distribution (run-mean census)."""
    tensor = TransitionTensor.from_timescales(
        {"P_010": (120, 60), "P_120": (60, 10), "P_230": (40, 10), "P_310": (10, 5),
         "P_134": (5, 1), "P_234": (5, 1), "P_012": (30, 0), "P_013": (30, 0), "P_014": (30, 0)},
        unit="Myr")
    resets = Resets(2e-3, 2e-3, 0.4)
    runs, t_now = 24, 120
    c = _ensemble("clock", tensor, Weights(), t_now, runs=runs, seed=1, resets=resets, R=5.0)[1]
    e = _ensemble("exact", tensor, Weights(), t_now, runs=runs, seed=2, resets=resets, R=5.0)[1]
    for t in (20, 60, 120):
        assert_two_sample_close(c.census[0, :, t].astype(float), e.census[0, :, t].astype(float),
                                what=f"t = {t}")
    # ... and panspermia did something: without it, 8.6x as many systems are still lifeless
    # at t = 120 (measured: 3311 against 387 of 5032 cells, mean of 24 runs).
    off = Weights({name: 0.0 for name in PANSPERMIA})
    o = _ensemble("clock", tensor, off, t_now, runs=runs, seed=1, resets=resets, R=5.0)[1]
    assert c.census[0, :, t_now, 0].mean() < 0.25 * o.census[0, :, t_now, 0].mean()


def test_the_relaxed_gradient_in_the_panspermia_timescale_matches_the_exact_simulator():
    """The atlas can take the panspermia timescale as a parameter: on a 20 × 20 box with the
    stellar-density weights (2.16 to 0.46 across the annulus), the relaxed mean derivative of
    the lifeless share at t = 40 in log10 τ(P_012 = P_013 = P_014) matches central differences
    (±0.05 dex) of the exact simulator with the same run keys, within 25 % + 4 SE (as
    tests/kernels/test_gradients.py does for the colonization and lifetime timescales)."""
    from ghz_jax.inference import ParameterSpace, history_fn, keys_for

    galaxy = Galaxy(Geometry(cells_per_kpc=1.0), t_now=40, habitability=Habitability(onset="immediate"))
    base = TransitionTensor.from_timescales(
        {"P_010": 60.0, "P_120": 30.0, "P_012": 30.0, "P_013": 30.0, "P_014": 30.0},
        unit="Myr", spread="none")
    space = ParameterSpace(base, ["P_012=P_013=P_014"], lower=6.0, upper=9.0)
    theta0, runs, d = jnp.asarray([np.log10(30e6)]), 64, 0.05
    keys = keys_for(0, runs)
    V0 = galaxy.geometry.V0
    exact = history_fn(galaxy, NO_RESETS, space, kernel="exact")
    per_run = jax.jit(jax.vmap(lambda th: exact(th, keys)[1][:, -1, 0] / V0))
    vals = np.asarray(per_run(jnp.stack([theta0 + d, theta0 - d])))
    fd_runs = (vals[0] - vals[1]) / (2 * d)
    fd, fd_se = fd_runs.mean(), fd_runs.std(ddof=1) / np.sqrt(runs)
    relaxed = history_fn(galaxy, NO_RESETS, space)
    J = np.asarray(jax.jit(jax.vmap(jax.jacfwd(
        lambda th, k: relaxed(th, k[None])[1][0, -1, 0] / V0), (None, 0)))(theta0, keys))[:, 0]
    m, se = J.mean(), J.std(ddof=1) / np.sqrt(runs)
    assert fd > 4 * fd_se  # a slower panspermia leaves more systems lifeless
    assert abs(m - fd) <= 0.25 * abs(fd) + 4 * np.hypot(se, fd_se), (m, se, fd, fd_se)

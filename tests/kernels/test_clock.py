"""The hazard-clock kernel is exact: same distribution as the reference step (docs/model.md §3, §9).

Statistical comparisons use fixed seeds and 5-standard-error bounds on z-scores of the run-mean
census (two-sided false-alarm chance ~6e-7 per comparison), plus two-sample Kolmogorov–Smirnov
tests (p > 1e-4) of the per-run final counts. Structural tests check the event compaction and that the result does not
depend on the event-buffer size (the per-cell keys make it independent of how events are
grouped into rounds).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import oracles
import pytest
from helpers import NO_RESETS, assert_two_sample_close, assert_within_se
from scipy import stats

import ghz_jax.kernels._clock as clock
from ghz_jax import (
    Galaxy,
    Geometry,
    Habitability,
    Resets,
    RunSpec,
    TransitionTensor,
    simulate,
)
from ghz_jax.kernels import ClockKernel

FAST = dict(P_010=(30, 30), P_120=(60, 10), P_230=(40, 10), P_310=(10, 5), P_134=(5, 1), P_234=(3, 1))


def _census(kernel, tensor, resets, runs, t_now=240, cells_per_kpc=5, seed=0, **hab):
    galaxy = Galaxy(Geometry(cells_per_kpc=cells_per_kpc), t_now=t_now, habitability=Habitability(**hab))
    spec = RunSpec(runs=runs, seed=seed, chunk_steps=t_now, snapshot_epochs=(), kernel=kernel)
    return simulate(galaxy, tensor, resets, spec, progress=False).census[0]


@pytest.mark.parametrize(
    "name, timescales, resets, spread",
    [
        ("forced+resets+entry", FAST, Resets(3e-3, 3e-3, 0.5), "entry"),
        ("forced, run spread, no resets", FAST, NO_RESETS, "run"),
        # P_034 alone: forcing of σ = 0 cells, gated by their onset, on the sparse forced path.
        ("onset-gated sparse forcing", dict(FAST, P_034=(20, 5)), Resets(2e-3, 0.0), "entry"),
        # P_034 and panspermia P_012: several forced slots per state -> the general clock path.
        ("general forced path", dict(FAST, P_034=(20, 5), P_012=(40, 5)), Resets(2e-3, 0.0), "entry"),
    ],
)
def test_clock_matches_exact_step_in_distribution(name, timescales, resets, spread):
    tensor = TransitionTensor.from_timescales(timescales, unit="Myr", spread=spread)
    runs = 48
    clock_c = _census("clock", tensor, resets, runs, seed=1)
    exact_c = _census("exact", tensor, resets, runs, seed=2)
    for t in (20, 60, 120, 240):
        assert_two_sample_close(clock_c[:, t].astype(float), exact_c[:, t].astype(float),
                                what=f"{name}, t = {t}")
    # Runs are independent (cells within a run are not): the distribution of the per-run
    # final counts must agree too (two-sample Kolmogorov-Smirnov, each state).
    for state in range(4):
        p = stats.ks_2samp(clock_c[:, -1, state], exact_c[:, -1, state]).pvalue
        assert p > 1e-4, (name, state, p)


@pytest.mark.parametrize("kernel", ["clock", "event"])
def test_clock_reproduces_markov_chain_with_onset_gating(kernel):
    """Intrinsic only, all habitable at t = 0: census = N e0 Q^t exactly in expectation (the
    clock kernel and the event kernel, docs/model.md §10.4)."""
    tensor = TransitionTensor.from_timescales(
        dict(P_010=50.0, P_120=150.0, P_230=30.0, P_310=10.0), unit="Myr", spread="none"
    )
    c = _census(kernel, tensor, NO_RESETS, runs=64, t_now=200, onset="immediate")
    Q = oracles.cell_markov_matrix(tensor)
    V0 = c[0, 0].sum()
    for t in (10, 50, 200):
        p = oracles.distribution_after(Q, t)
        assert_within_se(c[:, t].mean(0), V0 * p, np.sqrt(V0 * p * (1 - p) / c.shape[0]),
                         what=f"t = {t}", atol=1e-9)


@pytest.mark.parametrize("density", [0.0, 0.003, 0.3, 1.0])
def test_pack_select_is_flatnonzero(density):
    flags = jax.random.uniform(jax.random.PRNGKey(3), (4097,)) < density
    packed = clock.pack(flags)
    ref = np.flatnonzero(np.asarray(flags))
    got = np.concatenate([np.asarray(clock.select(packed, r * 256, 256, flags.size)) for r in range(17)])
    assert np.array_equal(got[: ref.size], ref)
    assert np.all(got[ref.size:] == flags.size)
    assert int(packed[2][-1]) == ref.size


def test_result_does_not_depend_on_event_buffer_size():
    """Tiny buffers force many rounds per step for events and for forcing cells."""
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    galaxy = Galaxy(Geometry(cells_per_kpc=4), t_now=120)
    spec = RunSpec(runs=2, chunk_steps=120, snapshot_epochs=(120,), kernel=ClockKernel())
    ref = simulate(galaxy, tensor, Resets(3e-3, 3e-3, 0.5), spec, progress=False)
    tiny = dataclasses.replace(spec, kernel=ClockKernel(capacity=8))
    small = simulate(galaxy, tensor, Resets(3e-3, 3e-3, 0.5), tiny, progress=False)
    assert np.array_equal(ref.census, small.census)
    assert np.array_equal(ref.snapshots[120]["lattice"], small.snapshots[120]["lattice"])
    assert np.array_equal(ref.snapshots[120]["tc_age"], small.snapshots[120]["tc_age"])


def test_clock_census_matches_its_lattice():
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    galaxy = Galaxy(Geometry(cells_per_kpc=5), t_now=150)
    ens = simulate(galaxy, tensor, Resets(3e-3, 3e-3, 0.5),
                   RunSpec(runs=3, chunk_steps=50, snapshot_epochs=(50, 150)), progress=False)
    for epoch in (50, 150):
        lat = ens.snapshots[epoch]["lattice"][0]
        counted = np.stack([(lat == s).sum((1, 2)) for s in range(4)], -1)
        assert np.array_equal(counted, ens.census[0, :, epoch])
    assert jnp.all(ens.census.sum(-1) == galaxy.geometry.V0)


# --------------------------------------------------------------------------- the pieces alone
def _tables(tensor=None, cells_per_kpc=2, **resets):
    galaxy = Galaxy(Geometry(cells_per_kpc=cells_per_kpc), t_now=50)
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr") if tensor is None else tensor
    return galaxy, tensor, clock.clock_tables(galaxy, Resets(**resets), tensor.structure, capacity=8)


def test_tables_pick_the_fast_forced_path_for_colonization_only():
    _, _, tb = _tables()
    assert tb.scaled and tb.sparse_forced and not tb.gate_onset and tb.counted == (3,)
    assert (tb.K, tb.K_f, tb.N) == (8, 16, tb.n * tb.n)
    general = TransitionTensor.from_timescales({**FAST, "P_012": (50, 5), "P_034": (5, 1)}, unit="Myr")
    _, _, tb = _tables(general)
    assert not tb.scaled and not tb.sparse_forced and tb.gate_onset and tb.counted == (1, 3)


def test_neighbours_match_a_brute_force_moore_neighbourhood():
    _, _, tb = _tables()
    n, N = tb.n, tb.N
    idx = np.array([0, n - 1, n * (n // 2) + n // 2, N - 1, N])  # corners, centre, sentinel
    got = np.asarray(clock.neighbours(tb, jnp.asarray(idx, jnp.int32), 0)).reshape(-1, 8)
    for row, c in zip(got, idx):
        if c == N:
            assert np.all(row == N)
            continue
        y, x = divmod(int(c), n)
        want = sorted((y + a) * n + (x + b) for a in (-1, 0, 1) for b in (-1, 0, 1)
                      if (a, b) != (0, 0) and 0 <= y + a < n and 0 <= x + b < n)
        assert sorted(v for v in row if v < N) == want
        assert np.sum(row == N) == 8 - len(want)


def test_enter_schedules_the_intrinsic_clock_at_start_plus_e_over_h():
    _, tensor, tb = _tables()
    state = jnp.array([0, 1, 2, 3], jnp.int32)
    u = jnp.full((4, 3 + tb.S), 0.5)
    t_int, j_int, r_f, _ = clock.enter(tb, tensor, state, state, 10, 0, u, None)
    h = np.asarray(clock.sojourn_hazards(tensor, tb.element[state], u_cell=u[:, 3:]))
    H = np.where(np.asarray(tb.intrinsic[state]), h, 0).sum(-1)
    np.testing.assert_allclose(np.asarray(t_int), 10 + np.log(2) / H, rtol=1e-6)
    assert list(np.asarray(j_int)) == [1, 2, 3, 1]  # the only intrinsic channel of each state
    # Forced threshold in neighbour-steps, E / h, for states with a forced slot (1, 2).
    assert np.isinf(np.asarray(r_f)[[0, 3]]).all() and np.all(np.asarray(r_f)[[1, 2]] > 0)


def test_force_round_counts_each_forcing_neighbour_once():
    _, _, tb = _tables()
    n = tb.n
    lat = np.zeros(tb.N, np.uint8)
    c = n * (n // 2) + n // 2
    lat[[c, c + 1]] = 3  # two adjacent TCs
    src = clock.pack(jnp.asarray(lat == 3))
    rf = jnp.full(tb.N, 5.0)
    aux = jnp.zeros(tb.N, jnp.uint8)
    rf, aux = clock.force_round(tb, 0, 4, src, jnp.asarray(lat), rf, aux, jnp.zeros(tb.N, jnp.int32), 0)
    aux, rf = np.asarray(aux), np.asarray(rf)
    assert aux[c] == 1 and aux[c + 1] == 1 and aux[c - 1] == 1 and aux[c + 2] == 1
    assert aux[c + n] == 2 and aux[c + n + 1] == 2 and aux.sum() == 2 * 8
    np.testing.assert_array_equal(rf, 5.0 - aux)


def test_in_rounds_visits_every_rank_once_in_big_then_small_rounds():
    def body(first, size, carry):
        return carry.at[first + jnp.arange(size)].add(1, mode="drop")

    carry = clock.in_rounds(jnp.array([37, 5]), 16, body, jnp.zeros(64, jnp.int32))
    carry = np.asarray(carry)
    assert np.all(carry[:37] == 1) and np.all(carry[40:] == 0)  # 2 rounds of 16, 2 of 4


def test_flag_events_marks_hits_due_clocks_and_crossed_thresholds():
    galaxy, _, tb = _tables(sn_rate=0.0, grb_rate=0.0)
    N = tb.N
    t_int = jnp.full(N, jnp.inf).at[3].set(7.5)  # due in step 7
    rf = jnp.ones(N).at[5].set(-0.1)  # crossed
    aux, packed = clock.flag_events(tb, jax.random.PRNGKey(0), t_int.reshape(tb.n, tb.n),
                                    jnp.zeros(N, jnp.uint8), rf, 7)
    flagged = np.asarray(clock.select(packed, 0, 4, N))
    assert list(flagged) == [3, 5, N, N] and not np.any(np.asarray(aux) & clock.HIT_BIT)


def test_forced_dense_takes_each_cells_forcing_neighbours_times_its_hazard():
    general = TransitionTensor.from_timescales({**FAST, "P_012": (50, 5), "P_034": (5, 1)}, unit="Myr")
    _, _, tb = _tables(general)
    n, N = tb.n, tb.N
    rng = np.random.default_rng(0)
    lat = rng.integers(0, 4, N).astype(np.uint8)
    hzf = rng.uniform(0.1, 1.0, (2, N)).astype(np.float32)
    counts, rf = clock.forced_dense(tb, jnp.asarray(lat), jnp.zeros(N), jnp.asarray(hzf),
                                    jnp.zeros(N, jnp.int32), 0)
    want = np.stack([oracles.moore_counts(lat.reshape(n, n), k).ravel() for k in tb.counted])
    np.testing.assert_array_equal(np.asarray(counts), want)
    # σ = 0 is forced by σ = 3 (P_034) and σ = 1 by σ = 1 (P_012): F = Σ n_k h_k per cell.
    src = np.asarray(tb.f_source)[lat]  # (N, F): 1 + index of the counted state, 0: none
    n_k = np.where(src > 0, want[np.maximum(src - 1, 0).T, np.arange(N)].T, 0)
    np.testing.assert_allclose(np.asarray(rf), -(hzf.T * n_k).sum(-1), rtol=1e-6)


def test_process_round_applies_due_clocks_and_redraws_the_entered_cells():
    """A constructed step: one cell's intrinsic clock is due (1 → 2), one is hit by a reset
    (2 → 0), and a lifeless one is hit and keeps its state, so its clock moves one step later."""
    _, tensor, tb = _tables()
    N = tb.N
    a, b, c = 3 * tb.n + 3, 3 * tb.n + 7, 7 * tb.n + 3  # no two are neighbours
    lat = np.zeros(N, np.uint8)
    lat[[a, b]] = [1, 2]
    t = 5
    t_int = np.full(N, np.inf, np.float32)
    t_int[[a, b, c]] = [t + 0.5, 50.0, 60.0]
    j_int = np.zeros(N, np.uint8)
    j_int[a] = 2
    flags = np.zeros(N, bool)
    flags[[a, b, c]] = True
    aux = np.zeros(N, np.uint8)
    aux[[b, c]] = clock.HIT_BIT
    carry = clock.Carry(jnp.asarray(lat), jnp.asarray(t_int), jnp.asarray(j_int),
                        jnp.full(N, jnp.inf), jnp.zeros((0, N)), jnp.zeros(N, jnp.int32),
                        jnp.array([N - 2, 1, 1, 0], jnp.int32))
    inputs = clock.StepInputs(clock.pack(jnp.asarray(flags)), jnp.asarray(aux), None,
                              jax.random.PRNGKey(1), jnp.zeros(N, jnp.int32), jnp.zeros(6))
    out = clock.process_round(tb, 0, 8, carry, inputs, tensor, t)  # resets sterilize: σ > 0 → 0
    new = np.asarray(out.lat)
    assert (new[a], new[b], new[c]) == (2, 0, 0)
    assert np.array_equal(np.delete(new, [a, b, c]), np.delete(lat, [a, b, c]))
    np.testing.assert_array_equal(np.asarray(out.census), [N - 1, 0, 1, 0])
    assert np.asarray(out.entered)[[a, b, c]].tolist() == [t + 1, t + 1, 0]
    # Cells that entered a new state have fresh clocks, due after this step; the hit cell
    # that kept its state has this step taken out of its clock time.
    t_new = np.asarray(out.t_int)
    assert t_new[a] > t + 1 and t_new[b] > t + 1 and t_new[c] == 61.0

"""The event kernel is exact, and its results do not depend on any buffer (docs/model.md §10.4).

* Bitwise laws. The kernel draws the clock kernel's random numbers and keeps its clocks, so
  wherever forcing never changes a count (no TCs, or no forced channel) its runs are the clock
  kernel's bit for bit: with resets, onsets, spreads, the record and every waiting reading.
  Its results are bitwise the same for every round size, calendar horizon and bucket size,
  including buckets so small that most steps overflow and go through the dense scan.
* Laws in distribution, with forcing: against the reference step (5 SE on the run-mean census
  at four epochs, and Kolmogorov-Smirnov p > 1e-4 on the per-run final counts), with resets,
  spread and onsets (32 runs; 48 runs and a run spread, slow); against the clock kernel under
  the timer readings (slow). The single-cell Markov law is tested with the clock kernel's
  (``test_clock.py``).
* The calendar alone: the newest entries of a bucket are the cells whose event falls in its
  step, whatever was rescheduled; an overflow marks the bucket lost.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import NO_RESETS, assert_two_sample_close
from scipy import stats

import ghz_jax.kernels._calendar as cal
from ghz_jax import (
    ClockKernel,
    EventKernel,
    Galaxy,
    Geometry,
    Habitability,
    PolarGeometry,
    Resets,
    RunSpec,
    TransitionTensor,
    simulate,
)
from ghz_jax.model import ParameterError

FAST = dict(P_010=(30, 30), P_120=(60, 10), P_230=(40, 10), P_310=(10, 5), P_134=(5, 1), P_234=(3, 1))
#: No TCs ever (no noogenesis): forcing never changes a count.
NO_TCS = {k: v for k, v in FAST.items() if k != "P_230"}
RESETS = Resets(3e-3, 3e-3, 0.5)


def _ensemble(kernel, tensor, resets=RESETS, runs=2, t_now=120, R=4, seed=0, epochs=None,
              batching="auto", geometry=None, **hab):
    galaxy = Galaxy(geometry or Geometry(cells_per_kpc=R), t_now=t_now,
                    habitability=Habitability(**hab))
    spec = RunSpec(runs=runs, seed=seed, chunk_steps=t_now, kernel=kernel,
                   snapshot_epochs=tuple(epochs or (t_now,)), batching=batching)
    return simulate(galaxy, tensor, resets, spec, progress=False)


def _final(kernel, galaxy, tensor, steps, seed=0):
    """One run's state after ``steps`` steps, stepped one by one from its ``Model``."""
    m = kernel.model(galaxy, RESETS, tensor.structure)
    key = jax.random.PRNGKey(seed)
    s = m.init_fn(key, tensor)
    step = jax.jit(m.step_fn)
    for t in range(steps):
        s = step(s, t, key, tensor)
    return s


def _same(a, b, epoch):
    assert np.array_equal(a.census, b.census)
    for field in ("lattice", "tc_age"):
        assert np.array_equal(a.snapshots[epoch][field], b.snapshots[epoch][field]), field


# ----------------------------------------------------------------------------- bitwise laws
@pytest.mark.parametrize("waiting, spread", [("memoryless", "entry"), ("memoryless", "run"),
                                             ("uniform", "entry"), ("gamma", "none")])
def test_without_count_changes_it_is_the_clock_kernel_bit_for_bit(waiting, spread):
    tensor = TransitionTensor.from_timescales(NO_TCS, unit="Myr", spread=spread, waiting=waiting)
    clock = _ensemble(ClockKernel(), tensor)
    event = _ensemble(EventKernel(), tensor)
    assert clock.census[0, :, -1, 2].sum() > 0 and clock.census[0, :, -1, 3].sum() == 0
    _same(clock, event, 120)


def test_the_record_is_the_clock_kernels_without_count_changes():
    tensor = TransitionTensor.from_timescales(NO_TCS, unit="Myr")
    galaxy = Galaxy(Geometry(cells_per_kpc=4), t_now=80)
    states = [_final(k, galaxy, tensor, 80, seed=5) for k in (ClockKernel(record=True),
                                                             EventKernel(record=True))]
    for field in ("how", "came_from", "prev_entered", "tc_left"):
        assert np.array_equal(getattr(states[0].record, field), getattr(states[1].record, field))
    assert np.array_equal(states[0].entered, states[1].entered)


@pytest.mark.parametrize("options", [dict(horizon=1), dict(capacity=4, horizon=3, bucket=1),
                                     pytest.param(dict(capacity=8), marks=pytest.mark.slow),
                                     pytest.param(dict(horizon=5, bucket=3), marks=pytest.mark.slow)])
def test_results_do_not_depend_on_any_buffer(options):
    """With colonization, resets and TCs: tiny rounds, a calendar of one step, and buckets so
    small that most steps overflow and find their events by the dense scan."""
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    ref = _ensemble(EventKernel(), tensor)
    assert ref.census[0, :, -1, 3].min() > 0
    _same(ref, _ensemble(EventKernel(**options), tensor), 120)


def test_tiny_buckets_take_the_dense_path_and_count_it():
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    galaxy = Galaxy(Geometry(cells_per_kpc=4), t_now=60)
    finals = [_final(k, galaxy, tensor, 60) for k in (EventKernel(), EventKernel(horizon=3, bucket=2))]
    dense, refills = np.asarray(finals[1].overflow)
    assert dense > 30 and refills == 20
    assert np.asarray(finals[0].overflow)[0] == 0 and np.asarray(finals[0].overflow)[1] == 2
    assert np.array_equal(finals[0].lattice, finals[1].lattice)
    assert np.array_equal(finals[0].n_f, finals[1].n_f)


def test_results_files_carry_the_dense_path_counts(tmp_path):
    """``kernel_counters`` in the metadata, per point and run, through a saved file and a merge
    of two blocks of runs."""
    from ghz_jax import io as gio

    parts = []
    for first in (0, 2):
        r = gio.resolve(gio.apply_overrides({}, ["grid.cells_per_kpc=4", "time.t_now=60", "run.runs=2",
                                                 f"run.first_run={first}", "run.kernel='event'",
                                                 "run.snapshot_epochs=[60]"]))
        spec = dataclasses.replace(r.spec, kernel=EventKernel(horizon=3, bucket=2))
        ens = simulate(r.galaxy, r.tensor, r.resets, spec, progress=False, config=r.config)
        parts.append(gio.save_results(ens, tmp_path / f"part{first}.h5"))
    counters = gio.load_results(parts[0]).metadata["kernel_counters"]
    assert np.asarray(counters["refills"]).tolist() == [[20, 20]]
    assert np.asarray(counters["dense_steps"]).min() > 0
    merged = gio.merge_results(parts).metadata["kernel_counters"]
    assert np.asarray(merged["dense_steps"]).shape == (1, 4)
    assert np.asarray(merged["dense_steps"])[:, :2].tolist() == counters["dense_steps"]
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    plain = _ensemble(EventKernel(), tensor, t_now=60, R=4).metadata["kernel_counters"]
    assert np.asarray(plain["dense_steps"]).tolist() == [[0, 0]]
    assert "kernel_counters" not in _ensemble(ClockKernel(), tensor, t_now=60, R=4).metadata


# ----------------------------------------------------------------------------- native
@pytest.mark.parametrize("batching, geometry", [
    ("map", Geometry(cells_per_kpc=4)), ("vmap", Geometry(cells_per_kpc=4)),
    ("map", Geometry(cells_per_kpc=3, layers=3, scale_height_kpc=0.3))])
def test_native_forcing_changes_are_xlas_bit_for_bit(batching, geometry):
    """The C++ forcing change against the XLA one: the same snapshots, census and dense-path
    counts, one run after another, vectorised (``vmap``) and in a slab (26 neighbours)."""
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    runs = [_ensemble(EventKernel(native=native), tensor, batching=batching, geometry=geometry)
            for native in (False, True)]
    assert runs[0].census[0, :, -1, 3].min() > 0
    _same(*runs, 120)
    assert runs[0].metadata["kernel_counters"] == runs[1].metadata["kernel_counters"]


def test_native_forcing_changes_with_lost_buckets_keep_xlas_clocks():
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    galaxy = Galaxy(Geometry(cells_per_kpc=4), t_now=60)
    xla, native = (_final(EventKernel(horizon=3, bucket=2, native=n), galaxy, tensor, 60)
                   for n in (False, True))
    assert np.asarray(native.overflow)[0] > 30
    assert np.array_equal(xla.lattice, native.lattice)
    assert np.array_equal(xla.clock, native.clock)  # t_int, r_f, t_c and the counts
    assert np.array_equal(xla.census, native.census)


def test_without_the_native_handler_native_true_says_why_and_none_warns(monkeypatch):
    import ghz_jax.kernels._event as event

    monkeypatch.setattr(event, "forcing_change_available", lambda: (False, "no C++ compiler: test"))
    galaxy = Galaxy(Geometry(cells_per_kpc=2), t_now=10)
    structure = TransitionTensor.from_timescales(FAST, unit="Myr").structure
    with pytest.raises(RuntimeError, match="EventKernel.native = True.*no C\\+\\+ compiler: test"):
        EventKernel(native=True).model(galaxy, RESETS, structure)
    with pytest.warns(UserWarning, match="run in XLA.*no C\\+\\+ compiler: test"):
        EventKernel().model(galaxy, RESETS, structure)
    with pytest.raises(TypeError, match="EventKernel.native = 'yes'"):
        EventKernel(native="yes")


def test_the_native_library_is_built_once_and_a_failed_build_says_why(monkeypatch, tmp_path):
    import ghz_jax.kernels._native as native

    lib = native._build(tmp_path)
    stamp = lib.stat().st_mtime_ns
    assert native._build(tmp_path) == lib and lib.stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [lib.name]  # no partial file left
    monkeypatch.setenv("CXX", "no-such-compiler-ghz")
    with pytest.raises(native.NativeUnavailable, match="no-such-compiler-ghz"):
        native._build(tmp_path / "other")
    monkeypatch.setenv("CXX", "false")  # runs, and fails
    with pytest.raises(native.NativeUnavailable, match="failed to build"):
        native._build(tmp_path / "other")
    assert not list((tmp_path / "other").glob("*"))


def test_forcing_counts_are_the_tcs_among_the_moore_neighbours():
    """The counts kept by changes equal a brute-force count of the lattice at every step."""
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    galaxy = Galaxy(Geometry(cells_per_kpc=3), t_now=100)
    m = EventKernel(capacity=16).model(galaxy, RESETS, tensor.structure)
    key = jax.random.PRNGKey(2)
    s = m.init_fn(key, tensor)
    step = jax.jit(m.step_fn)
    seen = 0
    for t in range(100):
        s = step(s, t, key, tensor)
        tc = np.pad(np.asarray(s.lattice) == 3, 1)
        n = sum(np.roll(np.roll(tc, dy, 0), dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
                if (dy, dx) != (0, 0))[1:-1, 1:-1]
        assert np.array_equal(np.asarray(s.n_f), n), t
        seen += int(tc.sum())
    assert seen > 0


# ----------------------------------------------------------------------------- in distribution
def _census(kernel, tensor, resets, runs, seed, t_now=240, **hab):
    return _ensemble(kernel, tensor, resets, runs=runs, t_now=t_now, R=5, seed=seed, epochs=(),
                     **hab).census[0]


@pytest.mark.parametrize("name, resets, spread, runs, t_now", [
    ("forced+resets+entry", RESETS, "entry", 32, 160),
    pytest.param("forced+resets+entry", RESETS, "entry", 48, 240, marks=pytest.mark.slow),
    pytest.param("forced, run spread, no resets", NO_RESETS, "run", 48, 240, marks=pytest.mark.slow),
])
def test_event_matches_the_reference_step_in_distribution(name, resets, spread, runs, t_now):
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr", spread=spread)
    event = _census(EventKernel(), tensor, resets, runs, seed=1, t_now=t_now)
    exact = _census("exact", tensor, resets, runs, seed=2, t_now=t_now)
    for t in (20, 60, t_now // 2, t_now):
        assert_two_sample_close(event[:, t].astype(float), exact[:, t].astype(float),
                                what=f"{name}, t = {t}")
    for state in range(4):
        p = stats.ks_2samp(event[:, -1, state], exact[:, -1, state]).pvalue
        assert p > 1e-4, (name, state, p)


@pytest.mark.slow
@pytest.mark.parametrize("waiting", ["uniform", "gamma"])
def test_event_matches_the_clock_kernel_under_timer_readings(waiting):
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr", waiting=waiting)
    event = _census(EventKernel(), tensor, RESETS, 32, seed=3, t_now=160)
    clock = _census(ClockKernel(), tensor, RESETS, 32, seed=4, t_now=160)
    assert event[:, -1, 3].mean() > 5
    for t in (40, 100, 160):
        assert_two_sample_close(event[:, t].astype(float), clock[:, t].astype(float),
                                what=f"{waiting}, t = {t}")


# ----------------------------------------------------------------------------- the calendar
def test_newest_bucket_entries_are_the_cells_due_in_the_step():
    rng = np.random.default_rng(0)
    N, B, C = 500, 8, 64
    steps = rng.integers(10, 40, N).astype(np.int32)
    c, slot = cal.empty_calendar(B, C), cal.unscheduled(jnp.asarray(steps))
    c, slot = cal.refill(c, slot, 10, True, N, 32, 128)
    for _ in range(5):  # reschedule random cells, some twice, into and beyond the window
        cells = rng.integers(0, N + 1, 40).astype(np.int32)  # N: a sentinel
        new = rng.integers(11, 40, 40).astype(np.int32)
        ok = cells < N
        steps[cells[ok]] = new[ok]
        c, slot = cal.schedule(c, slot, jnp.asarray(cells), jnp.asarray(steps[np.minimum(cells, N - 1)]), N)
    for t in range(11, 18):
        got, newest = cal.due(c, slot, t, 0, C)
        assert not bool(c.lost[t % B])
        assert sorted(np.asarray(got)[np.asarray(newest)].tolist()) == np.flatnonzero(steps == t).tolist()
    later = steps >= 18  # beyond the window: not in the wheel, the step kept in the slot
    assert np.asarray(slot)[later].tolist() == (-1 - steps[later]).tolist()


@pytest.mark.parametrize("B", [8, 2**21])  # 2**21 buckets: keys past int32, the two-operand sort
def test_a_bucket_takes_its_cells_in_index_order_after_its_earlier_entries(B):
    rng = np.random.default_rng(1)
    N, C, k = 5000, 600, 1024
    cells = rng.permutation(N)[:k].astype(np.int32)
    cells[rng.random(k) < 0.2] = N  # sentinels
    steps = rng.integers(0, 4, k).astype(np.int32)
    c = cal.empty_calendar(B, C)._replace(fill=jnp.zeros((B,), jnp.int32).at[1].set(3), end=jnp.int32(B))
    slot = jnp.full((N,), -1, jnp.int32)
    c, slot = jax.jit(cal._insert, static_argnums=4)(c, slot, jnp.asarray(cells), jnp.asarray(steps), N)
    for b in range(4):
        mine = cells[(steps == b) & (cells < N)]
        first = 3 if b == 1 else 0
        assert int(c.fill[b]) == first + mine.size
        assert np.asarray(c.cells[b, first:first + mine.size]).tolist() == mine.tolist()
        assert np.asarray(slot)[mine].tolist() == (b * C + first + np.arange(mine.size)).tolist()


def test_a_full_bucket_is_marked_lost():
    steps = jnp.where(jnp.arange(10) < 5, 2, 1)
    c, slot = cal.empty_calendar(4, 3), cal.unscheduled(steps)
    c, slot = cal.refill(c, slot, 0, True, 10, 8, 16)
    assert np.asarray(c.lost).tolist() == [False, True, True, False]
    assert np.asarray(c.fill).tolist() == [0, 3, 3, 0]
    assert int((np.asarray(slot) < 0).sum()) == 4  # 2 + 2 cells did not fit: found by a scan
    assert not bool(cal.in_window(c, 4)) and bool(cal.in_window(c, 3))


# ----------------------------------------------------------------------------- options, refusals
def test_settings_it_does_not_run_are_refused_naming_the_kernel():
    tensor = TransitionTensor.from_timescales(FAST, unit="Myr")
    general = TransitionTensor.from_timescales({**FAST, "P_034": (20, 5)}, unit="Myr")
    polar = Galaxy(PolarGeometry(cells_per_kpc=2), t_now=10)
    box = Galaxy(Geometry(cells_per_kpc=2), t_now=10)
    for galaxy, resets, t in ((polar, RESETS, tensor), (box, dataclasses.replace(RESETS, correlated=False), tensor),
                              (box, RESETS, general)):
        with pytest.raises(ParameterError, match="kernel.*clock"):
            EventKernel().model(galaxy, resets, t.structure)
    for bad in (dict(horizon=0), dict(bucket=0), dict(capacity=1.5)):
        with pytest.raises(ValueError, match="EventKernel"):
            EventKernel(**bad)


def test_auto_takes_the_event_kernel_on_a_cpu():
    from ghz_jax.kernels import as_kernel

    assert isinstance(as_kernel("auto"), EventKernel)
    assert isinstance(RunSpec(kernel="auto").kernel, EventKernel)
    with pytest.raises(ValueError, match="auto"):
        as_kernel("fast")

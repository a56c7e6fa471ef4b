"""The clock kernel's cell record (docs/model.md §7.1): how each cell's current state arose.

The record draws no random numbers, so everything else is bitwise that of a run without it;
its fields obey the laws of the rule on every cell, and match a brute-force history tracked
step by step from outside the kernel.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import NO_RESETS, assert_same_ensemble

from ghz_jax import (
    Galaxy,
    Geometry,
    Habitability,
    Resets,
    RunSpec,
    TransitionTensor,
    fiducial,
    simulate,
)
from ghz_jax.kernels import (
    NEVER,
    ORIGIN_FORCED,
    ORIGIN_INITIAL,
    ORIGIN_INTRINSIC,
    ORIGIN_RESET,
    ClockKernel,
)
from ghz_jax.model import run_keys

#: Fast timescales (Myr): TCs by noogenesis P_230 within ~100 Myr, then colonization.
FAST = {"P_010": (30, 30), "P_120": (60, 10), "P_230": (40, 10), "P_310": (10, 5), "P_134": (5, 1),
        "P_234": (3, 1)}
#: Slower colonization: intrinsic and colonized TCs coexist at t = T.
MIXED = {"P_230": (30, 10), "P_134": (60, 10), "P_234": (60, 10)}
RESETS = Resets(3e-3, 3e-3, 0.5)
T = 300


def _galaxy(onset="immediate", cells_per_kpc=3):
    return Galaxy(Geometry(cells_per_kpc=cells_per_kpc), t_now=T, habitability=Habitability(onset=onset))


def _tensor(resets="sterilize", **timescales):
    return TransitionTensor.from_timescales({**FAST, **timescales}, unit="Myr", resets=resets)


def _history(kernel, galaxy, resets, tensor, key, steps=T):
    """Final state and ``(steps + 1, 4)`` census of one run stepped by ``model.step_fn``."""
    model = kernel.model(galaxy, resets, tensor.structure)

    def run(k):
        def body(s, t):
            s = model.step_fn(s, t, k, tensor)
            return s, model.census_fn(s)

        s0 = model.init_fn(k, tensor)
        s, cen = jax.lax.scan(body, s0, jnp.arange(steps))
        return s, jnp.concatenate([s0.census[None], cen])

    return jax.jit(run)(key)


def _arrays(state):
    return {k: np.asarray(v) for k, v in state._asdict().items() if k != "record"}


# The general path is slow (16 s): it runs with -m slow; the sparse path is the default's.
@pytest.mark.parametrize("extra", [{}, pytest.param({"P_034": (20, 5), "P_012": (40, 5)},
                                                     marks=pytest.mark.slow)],
                         ids=["sparse forced path", "general forced path"])
def test_record_changes_nothing_else_bitwise(extra):
    galaxy, tensor = _galaxy(onset="pfr"), _tensor(**extra)
    key = run_keys(7, 0, 1)[0]
    plain, cen_plain = _history(ClockKernel(), galaxy, RESETS, tensor, key)
    rec, cen_rec = _history(ClockKernel(record=True), galaxy, RESETS, tensor, key)
    assert plain.record is None and rec.record is not None
    np.testing.assert_array_equal(np.asarray(cen_plain), np.asarray(cen_rec))
    a, b = _arrays(plain), _arrays(rec)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert int(np.sum(np.asarray(rec.record.how) == ORIGIN_RESET)) > 0  # resets did act


def test_record_changes_no_ensemble_bitwise():
    """Through the ensemble driver (batched steps, chunks, snapshots)."""
    galaxy, tensor = Galaxy(Geometry(cells_per_kpc=2), t_now=120), _tensor()
    spec = RunSpec(runs=2, seed=3, chunk_steps=40, snapshot_epochs=(40, 120), kernel=ClockKernel())
    plain = simulate(galaxy, tensor, RESETS, spec, progress=False)
    spec = RunSpec(runs=2, seed=3, chunk_steps=40, snapshot_epochs=(40, 120),
                   kernel=ClockKernel(record=True))
    assert_same_ensemble(plain, simulate(galaxy, tensor, RESETS, spec, progress=False))


def test_kernel_options_of_the_record():
    assert ClockKernel().result_key() == "clock"
    assert ClockKernel(record=True).result_key() == "clock+record"
    s0, t0 = ClockKernel().bytes_per_cell(fiducial())
    s1, t1 = ClockKernel(record=True).bytes_per_cell(fiducial())
    assert (s1 - s0, t1) == (10, t0)
    with pytest.raises(TypeError, match="record"):
        ClockKernel(record=1)


def _laws(state, geometry, t, reset_targets):
    """The record's laws on every cell of a state after ``t`` steps."""
    lat, entered = np.asarray(state.lattice), np.asarray(state.entered)
    r = {k: np.asarray(v) for k, v in state.record._asdict().items()}
    how, came, prev, left = r["how"], r["came_from"], r["prev_entered"], r["tc_left"]
    assert how.dtype == came.dtype == np.uint8 and prev.dtype == left.dtype == np.int32
    init = how == ORIGIN_INITIAL
    assert np.all(init[~geometry.active]) and np.all(came[~geometry.active] == 4)
    assert np.all(entered[init] == 0) and np.all(came[init] == lat[init])
    assert np.all(prev[init] == 0) and np.all(left[init] == NEVER)
    assert np.all(lat[init & geometry.active] == 0)
    ch = ~init
    assert np.all(came[ch] != lat[ch]) and np.all(prev[ch] < entered[ch]) and np.all(entered[ch] <= t)
    assert np.all(np.isin(how, [ORIGIN_INITIAL, ORIGIN_INTRINSIC, ORIGIN_FORCED, ORIGIN_RESET]))
    # The only intrinsic channel into σ = 3 is P_230; a hit never makes a TC here.
    assert np.all(came[(lat == 3) & (how == ORIGIN_INTRINSIC)] == 2)
    assert np.all(np.isin(lat[how == ORIGIN_RESET], reset_targets))
    # tc_left: the last exit from σ = 3, never after the last change, and equal to it when
    # the last change left σ = 3.
    held = left != NEVER
    assert np.all(left[held] <= entered[held]) and np.all(left[held] >= 1)
    np.testing.assert_array_equal(ch & (came == 3), held & (left == entered))
    assert np.all(left[(lat == 3) & held] <= prev[(lat == 3) & held])
    return lat, how, came


@pytest.mark.parametrize("resets", ["sterilize", "simple_life_survives"])
def test_record_laws_with_resets(resets):
    galaxy, tensor = _galaxy(), _tensor(resets, **MIXED)
    state, _ = _history(ClockKernel(record=True), galaxy, RESETS, tensor, run_keys(1, 0, 1)[0])
    targets = [0] if resets == "sterilize" else [0, 1]
    lat, how, came = _laws(state, galaxy.geometry, T, targets)
    tc = lat == 3
    assert np.any(tc & (how == ORIGIN_INTRINSIC)) and np.any(tc & (how == ORIGIN_FORCED))
    assert set(np.unique(came[tc & (how == ORIGIN_FORCED)])) <= {1, 2}
    assert np.any((how == ORIGIN_RESET) & (came == 3))
    # Only a hit leads into σ = 0, and (with simple life surviving) from σ = 2 into σ = 1.
    changed = how != ORIGIN_INITIAL
    assert np.all(how[changed & (lat == 0)] == ORIGIN_RESET)
    assert np.all(how[(came == 2) & (lat == 1)] == ORIGIN_RESET)
    assert np.any(changed & (lat == 0)) or np.any((came == 2) & (lat == 1))


def test_no_forced_tcs_without_colonization():
    galaxy, tensor = _galaxy(), _tensor(P_134=np.inf, P_234=np.inf)
    state, _ = _history(ClockKernel(record=True), galaxy, RESETS, tensor, run_keys(2, 0, 1)[0])
    lat, how, _ = _laws(state, galaxy.geometry, T, [0])
    assert np.any(lat == 3) and not np.any(how == ORIGIN_FORCED)


def test_colonization_from_noogenesis_seeds_with_p034():
    """P_034 on (the general path with P_012): forced TCs may also come from σ = 0."""
    galaxy, tensor = _galaxy(onset="pfr"), _tensor(**MIXED, P_034=(20, 5), P_012=(40, 5))
    state, _ = _history(ClockKernel(record=True), galaxy, NO_RESETS, tensor, run_keys(4, 0, 1)[0])
    lat, how, came = _laws(state, galaxy.geometry, T, [])
    forced_tc = (lat == 3) & (how == ORIGIN_FORCED)
    assert np.any(forced_tc) and set(np.unique(came[forced_tc])) <= {0, 1, 2}
    assert np.any(forced_tc & (came == 0))


#: The channel kind of each transition i → j of the brute-force tensor, which has exactly one
#: channel per pair (P_234 off, so 2 → 3 is P_230; 0 → 3 is P_034, 1 → 3 P_134).
_KIND = {(0, 1): ORIGIN_INTRINSIC, (1, 2): ORIGIN_INTRINSIC, (2, 3): ORIGIN_INTRINSIC,
         (3, 1): ORIGIN_INTRINSIC, (1, 3): ORIGIN_FORCED, (0, 3): ORIGIN_FORCED}


def test_record_matches_a_brute_force_history():
    tensor = TransitionTensor.from_timescales(
        {k: v for k, v in {**FAST, "P_034": (15, 5)}.items() if k != "P_234"}, unit="Myr")
    galaxy = _galaxy(onset="pfr", cells_per_kpc=2)
    model = ClockKernel(record=True).model(galaxy, NO_RESETS, tensor.structure)
    key = run_keys(5, 0, 1)[0]
    step = jax.jit(lambda s, t: model.step_fn(s, t, key, tensor))
    st = model.init_fn(key, tensor)
    lat = np.asarray(st.lattice).copy()
    entered = np.zeros(lat.shape, np.int64)
    how = np.zeros(lat.shape, np.int64)
    came, prev, left = lat.copy(), np.zeros(lat.shape, np.int64), np.full(lat.shape, NEVER)
    seen = set()
    for t in range(T):
        st = step(st, jnp.int32(t))
        new = np.asarray(st.lattice)
        ch = new != lat
        for y, x in zip(*np.nonzero(ch)):
            pair = (int(lat[y, x]), int(new[y, x]))
            seen.add(pair)
            how[y, x] = _KIND[pair]
        left[ch & (lat == 3)] = t + 1
        prev[ch], came[ch], entered[ch] = entered[ch], lat[ch], t + 1
        lat = new.copy()
        if t % 50 == 49 or t == T - 1:
            np.testing.assert_array_equal(np.asarray(st.entered), entered, err_msg=f"t = {t}")
            r = st.record
            np.testing.assert_array_equal(np.asarray(r.how), how, err_msg=f"how, t = {t}")
            np.testing.assert_array_equal(np.asarray(r.came_from), came, err_msg=f"came_from, t = {t}")
            np.testing.assert_array_equal(np.asarray(r.prev_entered), prev, err_msg=f"prev, t = {t}")
            np.testing.assert_array_equal(np.asarray(r.tc_left), left, err_msg=f"tc_left, t = {t}")
    assert seen == set(_KIND), seen  # every channel fired

"""Observers like us and their silence (docs/model.md §7.1), on lattices built by hand.

The geometry has an odd box (181 cells a side at 10 cells/kpc), so cell centres lie on the
0.1-kpc grid and the Sun's cell at (8, 0) kpc is exact: distances between cells are whole
multiples of the cell where the tests need them to be.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import NO_RESETS

from ghz_jax import Galaxy, Geometry, Habitability, TransitionTensor
from ghz_jax.analysis import (
    candidate_silence,
    candidates,
    hart_never_held,
    local_silence_at_sun,
    nearby_max,
    observer_silence,
    observers,
    solar_ring,
    sun_cell,
    tc_within,
)
from ghz_jax.kernels import (
    NEVER,
    ORIGIN_FORCED,
    ORIGIN_INITIAL,
    ORIGIN_INTRINSIC,
    CellRecord,
    ClockKernel,
)
from ghz_jax.model import run_keys, tc_age

G = Geometry(cells_per_kpc=10, r_inner_kpc=7.0, r_outer_kpc=9.05)
SUN = (90, 170)  # centre (x, y) = (8.0, 0.0) kpc
T_NOW = 5000


def _blank(geometry=G):
    """Every active cell σ = 1 since t = 0: lattice, tc ages, entered, record (numpy)."""
    lat = np.where(geometry.active, 1, 4).astype(np.uint8)
    shape = geometry.shape
    rec = CellRecord(how=np.full(shape, ORIGIN_INITIAL, np.uint8), came_from=lat.copy(),
                     prev_entered=np.zeros(shape, np.int32), tc_left=np.full(shape, NEVER, np.int32))
    return lat, np.full(shape, -1, np.int32), np.zeros(shape, np.int32), rec


def _tc(lat, age, entered, cell, a, t=T_NOW):
    lat[cell], age[cell], entered[cell] = 3, a, t - a


# ----------------------------------------------------------------------------- the Sun
def test_sun_cell_is_the_nearest_active_cell():
    assert sun_cell(G) == SUN and G.active[SUN] and G.radius_kpc[SUN] == pytest.approx(8.0)
    assert sun_cell(G, azimuth_deg=90) == (170, 90)
    assert sun_cell(G, azimuth_deg=180) == (90, 10)
    assert sun_cell(G, r_sun_kpc=7.5, azimuth_deg=270) == (15, 90)
    # An even box: (8, 0) lies between four centres; the first in row-major order wins.
    even = Geometry(cells_per_kpc=10, r_inner_kpc=7.0, r_outer_kpc=9.0)
    assert sun_cell(even) == (89, 169)
    for az in (0.0, 33.0, 131.0, 250.0):
        row, col = sun_cell(G, 8.0, az)
        c = (np.arange(G.n) + 0.5 - G.n / 2) * G.cell_kpc
        d = np.hypot(c[None, :] - 8 * np.cos(np.deg2rad(az)), c[:, None] - 8 * np.sin(np.deg2rad(az)))
        assert G.active[row, col] and d[row, col] <= d[G.active].min() + 1e-12
    with pytest.raises(ValueError, match="outside the annulus"):
        sun_cell(G, r_sun_kpc=6.0)


def test_tc_within_counts_the_centre_cell_and_cells_exactly_at_the_radius():
    lat, age, _, _ = _blank()
    assert not tc_within(lat, age, G, SUN, 0.1, 1.0)
    _tc(lat, age, np.zeros_like(age), SUN, 1)
    assert tc_within(lat, age, G, SUN, 0.1, 1.0)  # the Sun's own cell counts
    assert not tc_within(lat, age, G, SUN, 0.1, 2.0)  # too young
    lat, age, _, _ = _blank()
    _tc(lat, age, np.zeros_like(age), (90, 171), 1)  # 1 cell = 0.1 kpc: on the sphere
    assert tc_within(lat, age, G, SUN, 0.1, 1.0) and not tc_within(lat, age, G, SUN, 0.09, 1.0)
    lat, age, _, _ = _blank()
    _tc(lat, age, np.zeros_like(age), (91, 171), 5)  # √2 cells: outside 0.1, inside 0.2
    assert not tc_within(lat, age, G, SUN, 0.1, 1.0) and tc_within(lat, age, G, SUN, 0.2, 1.0)
    lat, age, _, _ = _blank()
    _tc(lat, age, np.zeros_like(age), (91, 172), 5)  # √5 cells
    assert not tc_within(lat, age, G, SUN, 0.2, 1.0) and tc_within(lat, age, G, SUN, 0.224, 1.0)
    # An age exactly at the threshold counts; a fractional threshold rounds up.
    assert tc_within(lat, age, G, SUN, 0.3, 5.0) and not tc_within(lat, age, G, SUN, 0.3, 5.5)
    # Only σ = 3 counts, whatever the ages say.
    lat[91, 172] = 2
    assert not tc_within(lat, age, G, SUN, 0.3, 1.0)


def test_local_silence_at_the_sun():
    lat, age, _, _ = _blank()
    assert local_silence_at_sun(lat, age, G)
    _tc(lat, age, np.zeros_like(age), SUN, 0)  # us: age 0 never counts
    assert local_silence_at_sun(lat, age, G)
    _tc(lat, age, np.zeros_like(age), (89, 170), 1)  # 100 pc away, 1 Myr older
    assert not local_silence_at_sun(lat, age, G)
    assert local_silence_at_sun(lat, age, G, min_age_myr=2.0)
    assert local_silence_at_sun(lat, age, G, azimuth_deg=180.0)  # another Sun
    f = jax.jit(lambda lt, a: local_silence_at_sun(lt, a, G))
    assert not f(jnp.asarray(lat), jnp.asarray(age))


# ----------------------------------------------------------------------------- observers
def _observer_lattice():
    """Candidates on (and off) the ring at T_NOW; returns the arrays and the true observers."""
    lat, age, entered, rec = _blank()
    how, came, prev = rec.how, rec.came_from, rec.prev_entered

    def cand(cell, a, sojourn, kind=ORIGIN_INTRINSIC, frm=2, state=3):
        lat[cell], entered[cell] = state, T_NOW - a
        age[cell] = a if state == 3 else -1
        how[cell], came[cell], prev[cell] = kind, frm, T_NOW - a - sojourn

    cand(SUN, 0, 500)  # an observer: sojourn exactly 500 Myr
    cand((170, 90), 1, 600)  # an observer: age exactly the largest
    cand((90, 10), 2, 600)  # too old
    cand((10, 90), 0, 499)  # sojourn one step short
    cand((90, 172), 0, 600, kind=ORIGIN_FORCED)  # colonized (r = 8.2 kpc is off the ring anyway)
    cand((91, 170), 0, 600, kind=ORIGIN_FORCED)  # colonized, on the ring
    cand((89, 170), 0, 600, frm=1)  # not from complex life
    cand((90, 175), 0, 600)  # off the ring: r = 8.5 kpc
    cand((92, 170), 0, 600, state=2)  # no TC
    truth = np.zeros(G.shape, bool)
    truth[SUN] = truth[170, 90] = True
    return lat, age, entered, rec, truth


def test_observers_are_young_homegrown_tcs_on_the_ring():
    lat, _, entered, rec, truth = _observer_lattice()
    ring = solar_ring(G)
    assert all(ring[c] for c in [SUN, (170, 90), (90, 10), (10, 90), (91, 170), (89, 170), (92, 170)])
    assert not ring[90, 175] and not ring[90, 172]
    got = np.asarray(observers(lat, entered, rec, G, T_NOW))
    np.testing.assert_array_equal(got, truth)
    wider = np.asarray(observers(lat, entered, rec, G, T_NOW, max_age_myr=2.0, min_sojourn_myr=499.0))
    assert set(zip(*np.nonzero(wider))) == {SUN, (170, 90), (90, 10), (10, 90)}
    jitted = jax.jit(lambda *a: observers(*a, G, T_NOW))(lat, entered, jax.tree.map(jnp.asarray, rec))
    np.testing.assert_array_equal(np.asarray(jitted), truth)


def test_observer_silence_by_hand():
    lat, age, entered, _, obs = _observer_lattice()
    # The Sun's observer (age 0) has a colonized TC of age 0 next to it (91, 170): silent.
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G)) == (2, 2)
    # ... of age 1 (at exactly 0.1 kpc): no longer.
    age[91, 170] = 1
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G)) == (2, 1)
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G, radius_kpc=0.09)) == (2, 2)
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G, min_age_myr=1.5)) == (2, 2)
    # The observer of age 1 at (170, 90): a TC of age 2 at √2 cells is outside 0.1 kpc ...
    _tc(lat, age, entered, (171, 91), 2)
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G)) == (2, 1)
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G, radius_kpc=0.15)) == (2, 0)
    # ... and one of age 1 (not older by A) inside it never counts.
    _tc(lat, age, entered, (170, 91), 1)
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G)) == (2, 1)
    # An observer's own TC never counts, even with A = 0; another TC of its age then does.
    lat, age, entered, _, obs = _observer_lattice()
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G, min_age_myr=0.0)) == (2, 1)
    lat[91, 170] = lat[89, 170] = 1  # no TC beside the Sun's observer
    assert tuple(int(x) for x in observer_silence(lat, age, obs, G, min_age_myr=0.0)) == (2, 2)


def _brute_silence(lat, age, obs, radius_cells, A):
    tcs = list(zip(*np.nonzero(lat == 3)))
    silent = 0
    for o in zip(*np.nonzero(obs)):
        loud = False
        for c in tcs:
            if c != o and (c[0] - o[0]) ** 2 + (c[1] - o[1]) ** 2 <= radius_cells**2 + 1e-9:
                loud |= age[c] >= age[o] + A
        silent += not loud
    return int(obs.sum()), silent


@pytest.mark.parametrize("seed", [0, 1])
def test_observer_silence_matches_a_brute_force_double_loop(seed):
    rng = np.random.default_rng(seed)
    lat, age, _, _ = _blank()
    box = np.zeros(G.shape, bool)
    box[60:120, 140:] = True  # a dense patch, edges of the box included
    tc = box & G.active & (rng.random(G.shape) < 0.3)
    lat[tc] = 3
    age[tc] = rng.integers(0, 4, tc.sum())
    obs = tc & (rng.random(G.shape) < 0.4)
    f = jax.jit(lambda lt, a, o, r, A: observer_silence(lt, a, o, G, radius_kpc=r, min_age_myr=A),
                static_argnums=(3,))
    for r, A in itertools.product((0.05, 0.1, 0.2, 0.3), (0.0, 1.0, 1.5, 2.0)):
        got = tuple(int(x) for x in f(lat, age, obs, r, A))
        assert got == _brute_silence(lat, age, obs, r * G.cells_per_kpc, A), (r, A)


def test_nearby_max_excludes_the_centre():
    rng = np.random.default_rng(3)
    g = Geometry(cells_per_kpc=2, r_inner_kpc=0.0, r_outer_kpc=4.0)  # 16 x 16
    v = rng.integers(-1, 50, g.shape).astype(np.int32)
    for r in (0.4, 0.5, 1.0, 1.3, 2.0):
        got = np.asarray(nearby_max(v, g, r))
        rc = r * g.cells_per_kpc
        for y, x in itertools.product(range(g.n), range(g.n)):
            near = [v[b, a] for b in range(g.n) for a in range(g.n)
                    if (b, a) != (y, x) and (b - y) ** 2 + (a - x) ** 2 <= rc**2 + 1e-9]
            assert got[y, x] == max(near, default=-1), (r, y, x)


def test_hart_never_held_at_the_window_edge():
    _, _, entered, rec, obs = _observer_lattice()
    assert tuple(int(x) for x in hart_never_held(rec, entered, obs, T_NOW)) == (2, 2)  # NEVER
    rec.tc_left[SUN] = T_NOW - 4000  # left exactly at the window's start: never held in it
    assert tuple(int(x) for x in hart_never_held(rec, entered, obs, T_NOW)) == (2, 2)
    rec.tc_left[SUN] = T_NOW - 3999
    assert tuple(int(x) for x in hart_never_held(rec, entered, obs, T_NOW)) == (2, 1)
    assert tuple(int(x) for x in hart_never_held(rec, entered, obs, T_NOW, window_myr=3999)) == (2, 2)
    rec.tc_left[90, 10] = T_NOW - 1  # not an observer: does not count
    assert tuple(int(x) for x in hart_never_held(rec, entered, obs, T_NOW)) == (2, 1)


# ----------------------------------------------------------------------------- end to end
def test_observers_of_a_clock_run_satisfy_their_definition():
    tensor = TransitionTensor.from_timescales(
        {"P_010": (10, 5), "P_120": (20, 5), "P_230": (60, 20), "P_310": (20, 5),
         "P_134": (300, 50), "P_234": (300, 50)},
        unit="Myr")  # slow colonization: σ = 2 cells stay on the ring
    geo = Geometry(cells_per_kpc=10, r_inner_kpc=7.5, r_outer_kpc=8.5)
    galaxy = Galaxy(geo, t_now=400, habitability=Habitability(onset="immediate"))
    model = ClockKernel(record=True).model(galaxy, NO_RESETS, tensor.structure)
    key = run_keys(0, 0, 1)[0]
    t_now, max_age, min_soj = 400, 5.0, 40.0

    def run(k):
        return jax.lax.fori_loop(0, t_now, lambda t, s: model.step_fn(s, t, k, tensor), model.init_fn(k, tensor))

    st = jax.jit(run)(key)
    obs = np.asarray(observers(st.lattice, st.entered, st.record, geo, t_now,
                               max_age_myr=max_age, min_sojourn_myr=min_soj))
    lat, ent = np.asarray(st.lattice), np.asarray(st.entered)
    r = {k: np.asarray(v) for k, v in st.record._asdict().items()}
    ring = solar_ring(geo)
    want = np.zeros_like(obs)
    for y, x in zip(*np.nonzero(ring)):
        want[y, x] = (lat[y, x] == 3 and r["how"][y, x] == ORIGIN_INTRINSIC and r["came_from"][y, x] == 2
                      and t_now - ent[y, x] <= max_age and ent[y, x] - r["prev_entered"][y, x] >= min_soj)
    np.testing.assert_array_equal(obs, want)
    assert obs.sum() >= 3  # observers exist
    assert np.any(ring & (lat == 3) & (r["how"] == ORIGIN_FORCED))  # and colonized TCs beside them
    ages = np.asarray(tc_age(st, t_now))
    n_obs, n_silent = (int(x) for x in observer_silence(lat, ages, obs, geo, radius_kpc=0.3))
    assert (n_obs, n_silent) == _brute_silence(lat, ages, obs, 3.0, 1.0)
    n_obs_h, n_never = (int(x) for x in hart_never_held(st.record, ent, obs, t_now, window_myr=300.0))
    assert n_obs_h == n_obs and n_never == int(np.sum(obs & (r["tc_left"] <= t_now - 300)))


def test_candidates_are_long_lived_complex_life_on_the_ring_and_see_as_a_new_tc_would():
    lat, age, entered, rec = _blank()
    y, x = SUN
    lat[y, x], entered[y, x] = 2, T_NOW - 500  # exactly 500 Myr of complex life: a candidate
    lat[y, x - 1], entered[y, x - 1] = 2, T_NOW - 499  # one step short
    lat[y + 30, x] = 2  # complex life, but off the ring
    mask = np.asarray(candidates(lat, entered, G, T_NOW, min_sojourn_myr=500.0))
    assert mask[y, x] and not mask[y, x - 1] and not mask[y + 30, x] and mask.sum() == 1
    # A TC of age 0 one cell away does not break a new TC's silence; one of age 1 does.
    _tc(lat, age, entered, (y + 1, x), 0)
    assert tuple(map(int, candidate_silence(lat, age, mask, G, radius_kpc=0.1))) == (1, 1)
    _tc(lat, age, entered, (y + 1, x), 1)
    assert tuple(map(int, candidate_silence(lat, age, mask, G, radius_kpc=0.1))) == (1, 0)
    # ... unless it lies beyond the radius (0.1 kpc = 1 cell; this one is 2 cells away).
    lat[y + 1, x], age[y + 1, x] = 1, -1
    _tc(lat, age, entered, (y + 2, x), 7)
    assert tuple(map(int, candidate_silence(lat, age, mask, G, radius_kpc=0.1))) == (1, 1)
    assert tuple(map(int, candidate_silence(lat, age, mask, G, radius_kpc=0.2))) == (1, 0)

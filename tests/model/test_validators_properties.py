"""Property-based tests (hypothesis) of the validators (issue #13): the configuration's
(:func:`ghz_jax.io.resolve`, docs/model.md §12.3), the transition tensor's (docs/model.md §2) and
the SFR's (docs/model.md §4).

The properties: a value within a key's documented bounds resolves, a value outside them (or
of the wrong type) is refused with a one-line :class:`~ghz_jax.io.ConfigError` naming the key;
a tensor timescale inside the float32-representable positive range builds and round-trips
bitwise, one outside it (or not a number at all) is refused naming the element; no SFR table
silently yields a broken planet formation distribution. The examples are derandomized (the
same every run) and kept few, so the file takes seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from ghz_jax import io as gio
from ghz_jax.io import ConfigError
from ghz_jax.model import (
    UNITS,
    Galaxy,
    Geometry,
    InputCurve,
    ParameterError,
    TransitionTensor,
    element_name,
    stack,
)

F32_MAX = float(np.finfo(np.float32).max)
F32_TINY = float(np.finfo(np.float32).tiny)
#: Few examples each, the same every run, nothing written to disk (no example database).
FAST = settings(max_examples=12, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow])

#: A cheap base configuration: the 40 x 40 box of 2 cells/kpc, 50 steps, one snapshot.
BASE = {"grid": {"cells_per_kpc": 2.0}, "time": {"t_now": 50}, "run": {"runs": 2, "snapshot_epochs": [0]}}
#: Every k = 0..4 timescale element (off-diagonal), and every reset element P_ij5.
TIMESCALE_ELEMENTS = [element_name(i, j, k) for i in range(4) for j in range(4) for k in range(5) if i != j]
RESET_ELEMENTS = [element_name(i, j, 5) for i in range(4) for j in range(4) if i != j]


def _with(key: str, value) -> dict:
    """``BASE`` with the dotted ``key`` set to ``value``."""
    cfg = {s: dict(v) for s, v in BASE.items()}
    *sections, name = key.split(".")
    node = cfg
    for s in sections:
        node = node.setdefault(s, {})
    node[name] = value
    return cfg


def _refused(cfg: dict, key: str) -> ConfigError:
    """The ConfigError of ``cfg``, checked to name ``key`` first, in one line led by it."""
    with pytest.raises(ConfigError) as info:
        gio.resolve(cfg)
    err = info.value
    assert err.key == key, str(err)
    assert str(err).startswith(key) and "\n" not in str(err)
    return err


def _floats(lo: float, hi: float, **kw) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, **kw)


def _non_finite() -> st.SearchStrategy[float]:
    return st.sampled_from([math.nan, math.inf, -math.inf])


# ----------------------------------------------------------------------------- configuration
#: Numeric keys: (key, values within the documented bounds, values outside them). Grid and
#: time values stay small enough for a cheap Galaxy; the [resets] keys are left to their own
#: tests (their upper bounds are being set elsewhere).
NUMERIC = [
    ("grid.cells_per_kpc", _floats(0.5, 20.0),
     st.one_of(_floats(-1e300, 0.0), _floats(1e-300, 0.12), st.just(math.nan), st.just(math.inf))),
    ("grid.r_inner_kpc", _floats(0.0, 8.0),
     st.one_of(_floats(-1e300, -1e-300), _floats(10.0, 1e300), _non_finite())),
    ("grid.r_outer_kpc", _floats(6.5, 12.0), st.one_of(_floats(-1e300, 0.0), _non_finite())),
    ("time.t_now", st.integers(1, 10**6), st.one_of(st.integers(-10**9, 0), st.integers(10**6 + 1, 10**12))),
    ("time.t_offset_gyr", _floats(-1e300, 1e300), _non_finite()),
    ("habitability.f_hab", _floats(0.0, 1.0),
     st.one_of(_floats(-1e300, -1e-300), _floats(1.0, 1e300, exclude_min=True), st.just(math.nan))),
    ("habitability.scale_length_kpc", _floats(1e-300, 1e300),
     st.one_of(_floats(-1e300, 0.0), _non_finite())),
    ("run.runs", st.integers(1, 100_000), st.one_of(st.integers(-10**9, 0), st.integers(100_001, 10**12))),
    ("run.seed", st.integers(0, 2**31 - 1), st.one_of(st.integers(-10**9, -1), st.integers(2**31, 2**40))),
    # BASE has 2 runs, so the last run id first_run + 1 stays within int32 (docs/model.md §11).
    ("run.first_run", st.integers(0, 2**31 - 2), st.one_of(st.integers(-10**9, -1), st.integers(2**31, 2**40))),
    ("run.chunk_steps", st.integers(1, 10**6), st.one_of(st.integers(-10**9, 0), st.integers(10**6 + 1, 10**12))),
    ("run.memory_limit_gb", _floats(0.0, 1e300), st.one_of(_floats(-1e300, -1e-300), _non_finite())),
]
_IDS = [k for k, _, _ in NUMERIC]


@pytest.mark.parametrize("key, inside, outside", NUMERIC, ids=_IDS)
def test_a_value_within_the_bounds_resolves(key, inside, outside):
    @FAST
    @given(inside)
    def check(value):
        resolved = gio.resolve(_with(key, value))
        section, name = key.split(".")
        assert resolved.config[section][name] == value

    check()


@pytest.mark.parametrize("key, inside, outside", NUMERIC, ids=_IDS)
def test_a_value_outside_the_bounds_is_refused_naming_the_key(key, inside, outside):
    @FAST
    @given(outside)
    def check(value):
        _refused(_with(key, value), key)

    check()


#: Short strings, some of them numbers in words ("1.5", "1e9"); a small alphabet keeps
#: hypothesis from building its Unicode tables (seconds).
TEXT = st.text(alphabet="0123456789.e-x _P", max_size=6)
#: What no numeric key takes: strings, bools, lists, tables, nothing.
NOT_A_NUMBER = st.one_of(TEXT, st.booleans(), st.none(), st.lists(st.integers(0, 9), max_size=3),
                         st.dictionaries(TEXT, st.integers(), max_size=1))


@pytest.mark.parametrize("key", _IDS)
def test_a_value_of_the_wrong_type_is_refused_naming_the_key(key):
    integer = key.startswith("run.") and key != "run.memory_limit_gb" or key == "time.t_now"

    @FAST
    @given(st.one_of(NOT_A_NUMBER, _floats(-1e9, 1e9).filter(lambda x: x != int(x)))
           if integer else NOT_A_NUMBER)
    def check(value):
        _refused(_with(key, value), key)

    check()


@FAST
@given(st.sampled_from(list(gio.SCHEMA)), st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1,
                                                  max_size=12))
def test_an_unknown_key_is_refused_naming_it(section, name):
    if name in gio.SCHEMA[section]:
        return
    _refused(_with(f"{section}.{name}", 1), f"{section}.{name}")


@FAST
@given(st.sampled_from(TIMESCALE_ELEMENTS), _floats(1e6, 1e44), st.one_of(st.just(0.0), _floats(1e-30, 1e44)))
def test_a_timescale_within_the_bounds_resolves(element, tau, dtau):
    resolved = gio.resolve(_with(f"tensor.timescales.{element}", [tau, dtau]))
    a = resolved.tensor.index(element)
    assert float(resolved.tensor.tau_myr[a]) == float(np.float32(tau * UNITS["yr"]))
    assert float(resolved.tensor.dtau_myr[a]) == float(np.float32(dtau * UNITS["yr"]))


#: τ (yr) that the configuration refuses: not > 0, below the 1-Myr step, or beyond float32.
BAD_TAU_YR = st.one_of(_floats(-1e300, 0.0), _floats(1e-300, 0.999e6), _floats(3.5e44, 1e300), st.just(math.nan))
#: δτ (yr) that it refuses: negative, not finite, beyond float32, or a float32 underflow.
BAD_DTAU_YR = st.one_of(_floats(-1e300, -1e-300), _non_finite(), _floats(3.5e44, 1e300), _floats(1e-300, 1e-33))


@FAST
@given(st.sampled_from(TIMESCALE_ELEMENTS), st.one_of(
    st.tuples(BAD_TAU_YR, st.just(0.0)), st.tuples(st.just(1e9), BAD_DTAU_YR)))
def test_a_timescale_outside_the_bounds_is_refused_naming_its_key(element, pair):
    err = _refused(_with(f"tensor.timescales.{element}", list(pair)), f"tensor.timescales.{element}")
    assert err.keys == (f"tensor.timescales.{element}",)


@FAST
@given(st.sampled_from(RESET_ELEMENTS), st.one_of(_floats(0.0, 1.0), _floats(-1e300, -1e-300),
                                                  _floats(1.0, 1e300, exclude_min=True)))
def test_a_reset_probability_resolves_iff_it_lies_in_0_1(element, p):
    cfg = _with(f"tensor.resets.{element}", p)
    if 0.0 <= p <= 1.0:
        i, j = int(element[2]), int(element[3])
        assert float(gio.resolve(cfg).tensor.reset[i, j]) == float(np.float32(p))
    else:
        _refused(cfg, f"tensor.resets.{element}")


@FAST
@given(st.lists(st.one_of(_floats(1e6, 1e44), BAD_TAU_YR), min_size=1, max_size=3))
def test_a_sweep_resolves_iff_every_tau_is_within_the_bounds(taus):
    cfg = _with("sweep.tau", taus)
    cfg["sweep"]["elements"] = ["P_134"]
    if all(1e6 <= t <= 1e44 for t in taus):
        tensor = gio.resolve(cfg).tensor
        np.testing.assert_array_equal(tensor.tau_myr[:, tensor.index("P_134")],
                                      np.float32(np.array(taus) * UNITS["yr"]))
    else:
        _refused(cfg, "sweep.tau")


# ----------------------------------------------------------------------------- tensor
#: τ or δτ in Myr inside the float32 positive range, with room for τ + δτ.
IN_RANGE_MYR = _floats(F32_TINY, F32_MAX / 2)
#: Positive finite values beyond it: overflow to inf, or underflow below the smallest normal.
OUT_OF_RANGE_MYR = st.one_of(_floats(3.5e38, 1e300), _floats(1e-300, F32_TINY / 2))


@FAST
@given(st.sampled_from(TIMESCALE_ELEMENTS), st.sampled_from(list(UNITS)), IN_RANGE_MYR,
       st.one_of(st.just(0.0), IN_RANGE_MYR), st.sampled_from(["entry", "run", "none"]))
def test_a_timescale_in_the_float32_range_builds_and_round_trips(element, unit, tau, dtau, spread):
    scale = UNITS[unit]
    t = TransitionTensor.from_timescales({element: (tau / scale, dtau / scale)}, unit=unit,
                                         spread=spread, allow_sub_step=True)
    assert t.elements == (element,)
    assert float(t.tau_myr[0]) == float(np.float32(tau / scale * scale))
    assert float(t.dtau_myr[0]) == float(np.float32(dtau / scale * scale))
    assert np.isfinite(np.asarray(t.tau_myr)).all() and np.asarray(t.tau_myr)[0] > 0
    back = TransitionTensor.from_dict(t.to_dict(), allow_sub_step=True)
    np.testing.assert_array_equal(np.asarray(back.tau_myr), np.asarray(t.tau_myr))
    np.testing.assert_array_equal(np.asarray(back.dtau_myr), np.asarray(t.dtau_myr))
    np.testing.assert_array_equal(np.asarray(back.reset), np.asarray(t.reset))
    assert back.structure == t.structure


@FAST
@given(st.sampled_from(TIMESCALE_ELEMENTS), st.sampled_from(list(UNITS)), st.one_of(
    st.tuples(OUT_OF_RANGE_MYR, st.just(0.0)), st.tuples(st.just(1e3), OUT_OF_RANGE_MYR),
    st.tuples(_floats(2e38, 3e38), _floats(2e38, 3e38))))
def test_a_timescale_outside_the_float32_range_is_refused_naming_the_element(element, unit, pair):
    tau, dtau = (x / UNITS[unit] for x in pair)
    with pytest.raises(ParameterError) as info:
        TransitionTensor.from_timescales({element: (tau, dtau)}, unit=unit, allow_sub_step=True)
    assert info.value.kind == "TransitionTensor" and info.value.params == (element,)
    assert "float32" in str(info.value) and str(info.value).startswith(element)


#: Values that are no timescale: not a number, or a sequence of other than two numbers.
NOT_A_TIMESCALE = st.one_of(
    TEXT, st.booleans(), st.none(), st.dictionaries(TEXT, st.integers(), max_size=1),
    st.lists(_floats(1.0, 10.0), min_size=0, max_size=1), st.lists(_floats(1.0, 10.0), min_size=3, max_size=4),
    st.tuples(TEXT, _floats(1.0, 2.0)), st.tuples(_floats(1.0, 2.0), st.none()),
)


@FAST
@given(st.sampled_from(TIMESCALE_ELEMENTS), NOT_A_TIMESCALE)
def test_a_value_that_is_no_timescale_is_refused_naming_the_element(element, value):
    with pytest.raises(ParameterError) as info:
        TransitionTensor.from_timescales({element: value}, unit="Myr")
    assert info.value.params == (element,) and "expected tau or (tau, dtau)" in str(info.value)


@FAST
@given(st.one_of(TEXT, st.text(alphabet="P_0123456789", max_size=6), st.integers(), st.none()))
def test_a_name_that_is_no_element_is_refused_naming_it(name):
    if isinstance(name, str) and len(name) == 5 and name[:2] == "P_" and name[2:].isdigit():
        return  # a well-formed name (perhaps diagonal or k = 5: their own checks)
    with pytest.raises(ParameterError) as info:
        TransitionTensor.from_timescales({name: 100.0}, unit="Myr")
    assert info.value.params == (str(name),)


@FAST
@given(st.dictionaries(st.sampled_from(RESET_ELEMENTS), _floats(0.0, 1.0), max_size=6))
def test_reset_probabilities_build_iff_each_row_sums_to_at_most_1(resets):
    rows = np.zeros(4)
    for name, p in resets.items():
        rows[int(name[2])] += p
    if (rows <= 1.0 + 1e-9).all():
        t = TransitionTensor.from_timescales({}, unit="yr", resets=resets)
        m = np.asarray(t.reset_matrix())
        np.testing.assert_allclose(m.sum(-1), 1.0, atol=1e-6)
        assert (m >= -1e-7).all()
    else:
        with pytest.raises(ParameterError) as info:
            TransitionTensor.from_timescales({}, unit="yr", resets=resets)
        assert set(info.value.params) == {"resets"}


@FAST
@given(st.dictionaries(st.sampled_from(TIMESCALE_ELEMENTS), st.one_of(st.just(0.0), _floats(1e-6, 0.9)),
                       max_size=5))
def test_probabilities_round_trip(entries):
    P = np.zeros((4, 4, 6))
    for name, p in entries.items():
        P[int(name[2]), int(name[3]), int(name[4])] = p
    t = TransitionTensor.from_probabilities(P)
    np.testing.assert_allclose(np.asarray(t.probabilities()), P, rtol=1e-5, atol=1e-12)


_SHAPE = st.lists(st.integers(1, 3), max_size=2).map(tuple)


@FAST
@given(_SHAPE, _SHAPE, _SHAPE)
def test_direct_construction_needs_equal_batch_shapes(tau_batch, dtau_batch, reset_batch):
    args = {"elements": ("P_010", "P_120"), "tau_myr": np.ones(tau_batch + (2,), np.float32),
            "dtau_myr": np.zeros(dtau_batch + (2,), np.float32),
            "reset": np.zeros(reset_batch + (4, 4), np.float32)}
    if tau_batch == dtau_batch == reset_batch:
        assert TransitionTensor(**args).tau_myr.shape == tau_batch + (2,)
    else:
        with pytest.raises(ParameterError) as info:
            TransitionTensor(**args)
        assert info.value.params == ("tau_myr",) and "batch shapes differ" in str(info.value)


@FAST
@given(st.lists(_floats(1.0, 1e30), min_size=1, max_size=4))
def test_a_stack_holds_each_point_bitwise(taus):
    points = [TransitionTensor.from_timescales({"P_010": (tau, 0.5)}, unit="Myr") for tau in taus]
    batch = stack(points)
    assert batch.tau_myr.shape == (len(taus), 1)
    for a, point in enumerate(points):
        np.testing.assert_array_equal(np.asarray(batch.tau_myr[a]), np.asarray(point.tau_myr))


# ----------------------------------------------------------------------------- SFR
@FAST
@given(st.lists(_floats(1e-3, 1e3), min_size=2, max_size=5), st.integers(-300, 308))
@example([1.0, 1.0], 308)  # the SFR of 1e308 whose sum is inf: refused
@example([1.0, 2.0], -300)
def test_an_sfr_table_gives_a_proper_planet_formation_pmf_or_is_refused(values, exponent):
    """Any SFR table, scaled by 10^exponent: either a finite pmf that sums to 1 and finite
    float32 reset-rate scalings, or a refusal naming the SFR (docs/model.md §4, §5)."""
    with np.errstate(over="ignore"):
        scaled = np.array(values) * 10.0**exponent
    if not np.isfinite(scaled).all():
        return  # not a table InputCurve accepts (refused there, tests/model/test_galaxy.py)
    sfr = InputCurve("sfr", np.linspace(0.0, 20.0, len(values)), scaled)
    try:
        galaxy = Galaxy(Geometry(cells_per_kpc=2.0), t_now=200, sfr=sfr)
    except ParameterError as e:
        assert e.params == ("sfr",) and e.kind == "Galaxy"
        return
    pmf = galaxy.pfr()
    assert np.isfinite(pmf).all() and abs(pmf.sum() - 1.0) < 1e-9
    assert np.isfinite(np.asarray(galaxy.sfr_ratio(), np.float32)).all()

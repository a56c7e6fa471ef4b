"""Tests of ghz_jax.tensor: the transition tensor P[i, j, k] (docs/model.md §2; paper Tables 1–2)."""

import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ghz_jax.model import (
    PAPER_TABLE2_YR,
    ParameterError,
    TransitionTensor,
    fiducial,
    stack,
)

# float32 storage: probabilities agree with float64 formulas to ~1e-7 relative.
RTOL32 = 2e-6

TABLE_MYR = {"P_010": (50.0, 5.0), "P_134": (110.0, 10.0), "P_310": (20.0, 10.0)}


def _scaled(table_myr, factor):
    return {k: (t * factor, d * factor) for k, (t, d) in table_myr.items()}


# --------------------------------------------------------------------------- construction & units
def test_units_yr_myr_gyr_give_the_same_tensor():
    a = TransitionTensor.from_timescales(_scaled(TABLE_MYR, 1e6), unit="yr")
    b = TransitionTensor.from_timescales(TABLE_MYR, unit="Myr")
    c = TransitionTensor.from_timescales(_scaled(TABLE_MYR, 1e-3), unit="Gyr")
    for x in (a, c):
        assert x.elements == b.elements
        np.testing.assert_allclose(x.tau_myr, b.tau_myr, rtol=RTOL32)
        np.testing.assert_allclose(x.dtau_myr, b.dtau_myr, rtol=RTOL32)
        np.testing.assert_array_equal(x.reset, b.reset)
    np.testing.assert_allclose(b.tau_myr, [50.0, 110.0, 20.0])


def test_unit_is_mandatory():
    with pytest.raises(TypeError):
        TransitionTensor.from_timescales(TABLE_MYR)  # no unit: never guessed
    with pytest.raises(ValueError, match="kyr"):
        TransitionTensor.from_timescales(TABLE_MYR, unit="kyr")
    with pytest.raises(ValueError, match="unit"):
        TransitionTensor.from_dict({"timescales": {"P_010": [1e9, 0.0]}})


def test_named_access_exp_and_linear_conversions():
    tau = {"P_134": 110.0, "P_010": 7.0}
    t_exp = TransitionTensor.from_timescales(tau, unit="Myr")
    t_lin = TransitionTensor.from_timescales(tau, unit="Myr", conversion="linear")
    for name, tv in tau.items():
        np.testing.assert_allclose(float(t_exp[name]), 1.0 - math.exp(-1.0 / tv), rtol=RTOL32)
        np.testing.assert_allclose(float(t_lin[name]), 1.0 / tv, rtol=RTOL32)
    # Elements not in use are 0; k = 5 comes from the reset matrix (sterilize preset).
    assert float(t_exp["P_230"]) == 0.0
    assert float(t_exp["P_105"]) == 1.0 and float(t_exp["P_215"]) == 0.0
    with pytest.raises(ValueError, match="P_1x4"):
        t_exp["P_1x4"]


def test_probabilities_dense_array():
    t = fiducial()
    P = np.asarray(t.probabilities())
    assert P.shape == (4, 4, 6)
    expected = np.zeros((4, 4, 6))
    for name, (tau_yr, _) in PAPER_TABLE2_YR.items():
        i, j, k = int(name[2]), int(name[3]), int(name[4])
        expected[i, j, k] = 1.0 - math.exp(-1e6 / tau_yr)  # dt = 1 Myr
    expected[1, 0, 5] = expected[2, 0, 5] = expected[3, 0, 5] = 1.0  # sterilize (docs/model.md §5)
    np.testing.assert_allclose(P, expected, rtol=RTOL32, atol=0)
    # Diagonal never set; reset_matrix fills it with what is left (row-stochastic).
    assert np.all(P[np.arange(4), np.arange(4), :] == 0)
    R = np.asarray(t.reset_matrix())
    np.testing.assert_allclose(R.sum(1), 1.0)
    np.testing.assert_array_equal(R[:, 0], [1, 1, 1, 1])
    survive = fiducial(resets="simple_life_survives").probabilities()
    assert float(survive[2, 1, 5]) == 1.0 and float(survive[3, 1, 5]) == 1.0
    assert float(survive[1, 0, 5]) == 0.0


def test_fiducial_matches_paper_table2():
    # The paper's Table 2, in years, typed in here independently of the module's copy.
    table = {
        "P_010": (1.0e9, 1.0e9),
        "P_120": (3.0e9, 1.0e8),
        "P_230": (6.0e8, 1.0e8),
        "P_234": (1.1e8, 1.0e7),
        "P_134": (1.1e8, 1.0e7),
        "P_310": (2.0e7, 1.0e7),
    }
    t = fiducial()
    assert set(t.elements) == set(table)
    assert t.spread == "entry" and t.conversion == "exp"
    for name, (tau, dtau) in table.items():
        got_tau, got_dtau = t.timescale(name)
        np.testing.assert_allclose(float(got_tau), tau / 1e6, rtol=RTOL32)
        np.testing.assert_allclose(float(got_dtau), dtau / 1e6, rtol=RTOL32)
    assert "P_034" not in t.elements  # 0 by default (docs/model.md §2)
    t034 = fiducial(p034=True)
    np.testing.assert_allclose(float(t034.timescale("P_034")[0]), 110.0, rtol=RTOL32)


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "timescales, named",
    [
        ({"P_010": 0.0}, "P_010"),
        ({"P_120": -5.0}, "P_120"),
        ({"P_230": float("nan")}, "P_230"),
        ({"P_310": (20.0, -1.0)}, "P_310"),
        ({"P_134": (20.0, float("inf"))}, "P_134"),
        ({"P_110": 5.0}, "P_110"),  # diagonal: not an input
        ({"P_1x4": 5.0}, "P_1x4"),  # malformed
        ({"Q_134": 5.0}, "Q_134"),
        ({"P_016": 5.0}, "P_016"),  # k out of range
        ({"P_105": 5.0}, "P_105"),  # k = 5 belongs in resets
    ],
)
def test_from_timescales_errors_name_the_element(timescales, named):
    with pytest.raises(ParameterError, match=named) as info:
        TransitionTensor.from_timescales(timescales, unit="Myr")
    assert (info.value.kind, info.value.params) == ("TransitionTensor", (named,))


def test_reset_probability_outside_unit_interval_is_named():
    with pytest.raises(ValueError, match="P_105"):
        TransitionTensor.from_timescales({"P_010": 5.0}, unit="Myr", resets={"P_105": 1.5})
    with pytest.raises(ValueError, match="P_215"):
        TransitionTensor.from_timescales({"P_010": 5.0}, unit="Myr", resets={"P_215": -0.1})
    with pytest.raises(ValueError, match="P_115"):
        TransitionTensor.from_timescales({"P_010": 5.0}, unit="Myr", resets={"P_115": 0.5})


def test_from_probabilities_errors():
    P = np.zeros((4, 4, 6))
    P[0, 1, 0] = 1.5
    with pytest.raises(ValueError, match="P_010"):
        TransitionTensor.from_probabilities(P)
    P = np.zeros((4, 4, 6))
    P[3, 0, 5] = -0.2
    with pytest.raises(ValueError, match="P_305"):
        TransitionTensor.from_probabilities(P)
    P = np.zeros((4, 4, 6))
    P[1, 1, 0] = 0.1
    with pytest.raises(ValueError, match="P_110"):
        TransitionTensor.from_probabilities(P)
    with pytest.raises(ValueError, match=r"\(4, 4, 5\)"):
        TransitionTensor.from_probabilities(np.zeros((4, 4, 5)))


def test_from_probabilities_round_trip():
    P = np.zeros((4, 4, 6))
    P[0, 1, 0], P[1, 3, 4], P[2, 0, 5] = 0.01, 0.2, 1.0
    t = TransitionTensor.from_probabilities(P)
    np.testing.assert_allclose(np.asarray(t.probabilities()), P, rtol=1e-5, atol=1e-7)
    assert t.spread == "none"


def test_several_bad_elements_all_named_in_one_error():
    bad = {
        "P_010": -1.0,
        "P_120": float("nan"),
        "P_110": 5.0,
        "P_9": 1.0,
        "P_230": (1.0, -2.0),
    }
    with pytest.raises(ValueError) as info:
        TransitionTensor.from_timescales(bad, unit="Myr", resets={"P_105": 2.0})
    msg = str(info.value)
    for name in ("P_010", "P_120", "P_110", "P_9", "P_230", "P_105"):
        assert name in msg, (name, msg)
    assert isinstance(info.value, ParameterError)
    assert info.value.params == ("P_010", "P_120", "P_110", "P_9", "P_230", "P_105")
    P = np.zeros((4, 4, 6))
    P[0, 1, 0], P[2, 2, 1], P[3, 1, 5] = 2.0, 0.5, -1.0
    with pytest.raises(ValueError) as info:
        TransitionTensor.from_probabilities(P)
    for name in ("P_010", "P_221", "P_315"):
        assert name in str(info.value)
    assert info.value.params == ("P_010", "P_221", "P_315")


def test_stack_of_mismatched_elements_raises():
    a = TransitionTensor.from_timescales({"P_010": 5.0}, unit="Myr")
    b = TransitionTensor.from_timescales({"P_010": 5.0, "P_120": 3.0}, unit="Myr")
    with pytest.raises(ValueError, match=r"tensors\[1\]"):
        stack([a, b])
    c = TransitionTensor.from_timescales({"P_010": 5.0}, unit="Myr", spread="none")
    with pytest.raises(ValueError, match=r"tensors\[1\]"):
        stack([a, c])
    with pytest.raises(ValueError):
        stack([])


def test_replace():
    t = fiducial()
    r = t.replace(unit="Myr", P_134=(50.0, 5.0), P_034=(110.0, 10.0))
    np.testing.assert_allclose(float(r["P_134"]), 1 - math.exp(-1 / 50), rtol=RTOL32)
    np.testing.assert_allclose(float(r.timescale("P_134")[1]), 5.0)
    np.testing.assert_allclose(float(r["P_034"]), 1 - math.exp(-1 / 110), rtol=RTOL32)
    # Everything else carried over; the original is untouched (immutable).
    for name in t.elements:
        if name != "P_134":
            np.testing.assert_array_equal(np.asarray(r.timescale(name)), np.asarray(t.timescale(name)))
    np.testing.assert_array_equal(r.reset, t.reset)
    assert (r.spread, r.conversion) == (t.spread, t.conversion)
    np.testing.assert_allclose(float(t.timescale("P_134")[0]), 110.0)
    assert "P_034" not in t.elements
    with pytest.raises(ValueError, match="P_134"):
        t.replace(unit="Myr", P_134=-1.0)


# --------------------------------------------------------------------------- units (issue #12)
def test_replace_needs_a_unit():
    t = fiducial()
    with pytest.raises(TypeError, match="unit") as info:
        t.replace(P_134=(50.0, 10.0))  # Myr? yr? never guessed
    assert all(u in str(info.value) for u in ("'yr'", "'Myr'", "'Gyr'"))
    with pytest.raises(TypeError):
        t.replace("Myr", P_134=(50.0, 10.0))  # keyword-only
    with pytest.raises(ParameterError, match="kyr") as info:
        t.replace(unit="kyr", P_134=(50.0, 10.0))
    assert info.value.params == ("unit",)


def test_replace_in_any_unit_gives_the_same_tensor():
    t = fiducial()
    gyr = t.replace(unit="Gyr", P_134=(0.05, 0.01))
    myr = t.replace(unit="Myr", P_134=(50, 10))
    yr = t.replace(unit="yr", P_134=(5e7, 1e7))
    for other in (gyr, yr):
        assert other.elements == myr.elements
        np.testing.assert_allclose(np.asarray(other.tau_myr), np.asarray(myr.tau_myr), rtol=RTOL32)
        np.testing.assert_allclose(np.asarray(other.dtau_myr), np.asarray(myr.dtau_myr), rtol=RTOL32)
    np.testing.assert_allclose(np.asarray(myr.timescale("P_134")), [50.0, 10.0])
    # Elements not replaced are carried over exactly, whatever the unit.
    for name in t.elements:
        if name != "P_134":
            np.testing.assert_array_equal(np.asarray(gyr.timescale(name)), np.asarray(t.timescale(name)))


SUB_STEP = "is below the step dt = 1 Myr (1e6 yr); pass allow_sub_step=True to accept it"


@pytest.mark.parametrize("unit, tau", [("yr", 600.0), ("Myr", 0.5), ("Gyr", 1e-4)])
def test_a_timescale_below_the_step_is_refused_with_its_unit(unit, tau):
    with pytest.raises(ParameterError) as info:
        TransitionTensor.from_timescales({"P_230": (tau, 0.0)}, unit=unit)
    assert info.value.params == ("P_230",)
    assert str(info.value) == f"P_230: tau = {tau:g} {unit} {SUB_STEP}"
    assert info.value.value == tau
    # ... and so in from_dict and replace, in the unit given there.
    with pytest.raises(ParameterError, match=re.escape(f"P_230: tau = {tau:g} {unit} {SUB_STEP}")):
        TransitionTensor.from_dict({"unit": unit, "timescales": {"P_230": [tau, 0.0]}})
    with pytest.raises(ParameterError, match=re.escape(f"P_230: tau = {tau:g} {unit} {SUB_STEP}")):
        fiducial().replace(unit=unit, P_230=(tau, 0.0))


def test_allow_sub_step():
    # Deliberately below the step: explicitly allowed.
    t = TransitionTensor.from_timescales({"P_230": (0.5, 0.1)}, unit="Myr", allow_sub_step=True)
    np.testing.assert_allclose(np.asarray(t.timescale("P_230")), [0.5, 0.1], rtol=RTOL32)
    np.testing.assert_allclose(float(t["P_230"]), 1 - math.exp(-2.0), rtol=RTOL32)
    d = TransitionTensor.from_dict({"unit": "yr", "timescales": {"P_230": [5e5, 0.0]}}, allow_sub_step=True)
    np.testing.assert_allclose(float(d.timescale("P_230")[0]), 0.5, rtol=RTOL32)
    r = fiducial().replace(unit="yr", P_230=(5e5, 1e5), allow_sub_step=True)
    np.testing.assert_allclose(np.asarray(r.timescale("P_230")), [0.5, 0.1], rtol=RTOL32)
    # A replace elsewhere keeps an element accepted before; a new sub-step value is refused.
    np.testing.assert_allclose(float(r.replace(unit="Myr", P_134=50.0).timescale("P_230")[0]), 0.5, rtol=RTOL32)
    with pytest.raises(ParameterError, match="P_134: tau = 0.5 Myr"):
        r.replace(unit="Myr", P_134=0.5)
    # Exactly one step is not below it, in any unit.
    for unit, one in (("yr", 1e6), ("Myr", 1.0), ("Gyr", 1e-3)):
        assert float(TransitionTensor.from_timescales({"P_230": one}, unit=unit).timescale("P_230")[0]) \
            == pytest.approx(1.0)


def test_linear_conversion_refuses_sub_step_even_when_allowed():
    with pytest.raises(ParameterError, match=r"P_010: tau = 0.5 Myr .*p = dt/tau > 1"):
        TransitionTensor.from_timescales({"P_010": 0.5}, unit="Myr", conversion="linear",
                                         allow_sub_step=True)


def test_from_probabilities_accepts_p_one():
    # p = 1 per step is tau -> 0 (exp) or tau = dt (linear): a probability asks for it.
    P = np.zeros((4, 4, 6))
    P[0, 1, 0], P[1, 2, 0] = 1.0, 0.9
    for conversion in ("exp", "linear"):
        t = TransitionTensor.from_probabilities(P, conversion=conversion)
        np.testing.assert_allclose(float(t["P_010"]), 1.0)
        np.testing.assert_allclose(float(t["P_120"]), 0.9, rtol=RTOL32)


def test_mean_hazard_with_full_spread_is_several_times_one_over_tau():
    # τ' ~ U[τ − δτ, τ + δτ] = U[0, 2τ] clipped below at dt, h = dt / max(τ', dt):
    # E[h] = (1/2τ)[∫_0^dt 1 dτ' + ∫_dt^2τ dt/τ' dτ'] = (dt / 2τ)(1 + ln(2τ/dt)).
    tau, dt = 1000.0, 1.0
    expected = dt / (2 * tau) * (1.0 + math.log(2 * tau / dt))
    t = fiducial()
    got = float(t.mean_hazards()[t.index("P_010")])
    assert got == pytest.approx(expected, rel=0.01)  # brief: within 1%
    assert got > 4.0 / tau  # 4.3×, "several times 1/τ" (docs/model.md §2)
    # Without spread it is exactly h(τ) = dt/τ.
    none = fiducial(spread="none")
    np.testing.assert_allclose(float(none.mean_hazards()[none.index("P_010")]), dt / tau, rtol=RTOL32)


def test_pytree_vmap_over_stacked_tensor():
    taus = [50.0, 110.0, 200.0]
    batch = stack([fiducial().replace(unit="Myr", P_134=(tv, 1.0)) for tv in taus])
    assert batch.tau_myr.shape == (3, 6)
    got = jax.vmap(lambda t: t["P_134"])(batch)
    np.testing.assert_allclose(np.asarray(got), [1 - math.exp(-1 / tv) for tv in taus], rtol=RTOL32)
    assert jax.vmap(lambda t: t.probabilities())(batch).shape == (3, 4, 4, 6)
    # jit over the pytree: static fields (elements, spread) in the treedef, arrays as leaves.
    f = jax.jit(lambda t: t["P_134"] * 2.0)
    np.testing.assert_allclose(float(f(fiducial())), 2 * (1 - math.exp(-1 / 110)), rtol=RTOL32)
    assert len(jax.tree.leaves(fiducial())) == 3
    assert isinstance(jax.vmap(lambda t: t["P_134"])(batch), jnp.ndarray)


def test_from_dict_panspermia_adds_the_three_elements_at_a_gyr_unless_given():
    t = TransitionTensor.from_dict({"unit": "Myr", "panspermia": True,
                                    "timescales": {"P_013": [500.0, 100.0]}})
    assert {"P_012", "P_013", "P_014"} <= set(t.elements)
    assert [float(x) for x in t.timescale("P_012")] == [1000.0, 0.0]
    assert [float(x) for x in t.timescale("P_013")] == [500.0, 100.0]
    assert "P_012" not in TransitionTensor.from_dict({"unit": "yr", "panspermia": False}).elements
    with pytest.raises(ParameterError, match="panspermia"):
        TransitionTensor.from_dict({"unit": "yr", "panspermia": "yes"})

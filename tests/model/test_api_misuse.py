"""Misuse of the Python API (issue #13, D11–D14): every bad call is a one-line
:class:`~ghz_jax.model.ParameterError` naming the element or argument, never a bare Python error
from deep inside NumPy or JAX (docs/model.md §2, §4, §5)."""

from __future__ import annotations

import numpy as np
import pytest

from ghz_jax import io as gio
from ghz_jax.model import (
    Galaxy,
    Geometry,
    InputCurve,
    ParameterError,
    TransitionTensor,
    fiducial,
    parse_element,
    stack,
)

TINY = Geometry(cells_per_kpc=2.0)


def _timescales(value, **kw):
    return lambda: TransitionTensor.from_timescales({"P_120": value}, unit="yr", **kw)


def _direct(**kw):
    args = {"elements": ("P_010",), "tau_myr": np.ones(1), "dtau_myr": np.zeros(1), "reset": np.zeros((4, 4))}
    return lambda: TransitionTensor(**{**args, **kw})


def _sfr(*values):
    return InputCurve("sfr", np.linspace(0.0, 20.0, len(values)), np.array(values, float))


#: (call, param): a bad call and the one parameter its error must name.
MISUSE = [
    # D11: a τ that is no number, or no (τ, δτ) pair
    (_timescales((3e9, 1e8, 1e7)), "P_120"),
    (_timescales("3e9"), "P_120"),
    (_timescales("abc"), "P_120"),
    (_timescales(None), "P_120"),
    (_timescales(True), "P_120"),
    (_timescales((None, 1e8)), "P_120"),
    (_timescales(("3e9", 1e8)), "P_120"),
    (_timescales({"tau": 3e9}), "P_120"),
    (_timescales([3e9]), "P_120"),
    (lambda: fiducial().replace(unit="yr", P_134=(1.1e8, 1e7, 1e6)), "P_134"),
    (lambda: fiducial().replace(unit="yr", P_134="1.1e8"), "P_134"),
    (lambda: fiducial().replace(unit="yr", P_134=None), "P_134"),
    # D12: timescales that pass the float64 checks but not the float32 cast
    (_timescales((3e9, 1e300)), "P_120"),
    (_timescales(1e-300, allow_sub_step=True), "P_120"),
    (_timescales(1e300), "P_120"),
    (_timescales((3e9, 1e-300)), "P_120"),
    (_timescales((3e44, 3e44)), "P_120"),
    (lambda: fiducial().replace(unit="Gyr", P_134=(0.11, 1e300)), "P_134"),
    (lambda: TransitionTensor.from_probabilities(_p(0, 1, 0, 1e-45)), "P_010"),
    # the other arguments
    (lambda: TransitionTensor.from_timescales(None, unit="yr"), "timescales"),
    (lambda: TransitionTensor.from_timescales([("P_120", 3e9)], unit="yr"), "timescales"),
    (lambda: TransitionTensor.from_timescales({5: 3e9}, unit="yr"), "5"),
    (lambda: TransitionTensor.from_timescales({}, unit=["yr"]), "unit"),
    (lambda: TransitionTensor.from_timescales({}, unit="yr", resets=None), "resets"),
    (lambda: TransitionTensor.from_timescales({}, unit="yr", resets=["P_105"]), "resets"),
    (lambda: TransitionTensor.from_timescales({}, unit="yr", resets={"P_105": "1"}), "P_105"),
    (lambda: TransitionTensor.from_timescales({}, unit="yr", resets={105: 1.0}), "105"),
    (lambda: TransitionTensor.from_timescales({"P_120": 3e9}, unit="yr", allow_sub_step="no"), "allow_sub_step"),
    (lambda: fiducial().replace(unit=["yr"], P_134=1e8), "unit"),
    (lambda: TransitionTensor.from_dict(None), "d"),
    (lambda: TransitionTensor.from_dict([("unit", "yr")]), "d"),
    (lambda: TransitionTensor.from_probabilities("P"), "P"),
    (lambda: TransitionTensor.from_probabilities([[1, 2], [3]]), "P"),
    # D14: tensors of mismatched shapes, built directly or stacked
    (_direct(tau_myr=np.ones((3, 1)), dtau_myr=np.zeros((2, 1))), "tau_myr"),
    (_direct(tau_myr=np.ones((3, 1)), dtau_myr=np.zeros((3, 1))), "tau_myr"),  # reset not batched
    (_direct(tau_myr=np.array(["1"])), "tau_myr"),
    (_direct(elements="P_010"), "elements"),
    (_direct(elements=["P_010"]), "elements"),
    (_direct(elements=("P_0x0",)), "P_0x0"),
    (_direct(elements=("P_110",)), "P_110"),
    (_direct(elements=("P_105",)), "P_105"),
    (_direct(elements=("P_010", "P_010"), tau_myr=np.ones(2), dtau_myr=np.zeros(2)), "elements"),
    (lambda: stack([fiducial(), "fiducial"]), "tensors[1]"),
    (lambda: stack([stack([fiducial(), fiducial()]), fiducial()]), "tensors[1]"),
    # D13: an SFR whose planet formation sum, or reset scaling, is not finite
    (lambda: Galaxy(TINY, t_now=100, sfr=_sfr(1e308, 1e308)), "sfr"),
    (lambda: Galaxy(TINY, t_now=100, sfr=_sfr(1e-300, 1.0, 1.0)), "sfr"),
]


def _p(i, j, k, p):
    P = np.zeros((4, 4, 6))
    P[i, j, k] = p
    return P


def _id(row):
    return f"{MISUSE.index(row)}-{row[1]}"


@pytest.mark.parametrize("call, param", MISUSE, ids=[_id(r) for r in MISUSE])
def test_a_misuse_is_one_line_naming_the_parameter(call, param):
    with pytest.raises(ParameterError) as info:
        call()
    err = info.value
    assert err.params == (param,), str(err)
    assert str(err).startswith(param) and "\n" not in str(err)
    assert err.allowed  # says what would be allowed


def test_the_float32_errors_say_float32_and_the_unit():
    with pytest.raises(ParameterError, match=r"P_120: dtau = 1e\+300 yr overflows float32"):
        _timescales((3e9, 1e300))()
    with pytest.raises(ParameterError, match=r"P_120: tau = 1e-300 yr underflows float32"):
        _timescales(1e-300, allow_sub_step=True)()
    with pytest.raises(ParameterError, match="give tau = inf"):
        _timescales(1e300)()


def test_the_edges_of_the_float32_range_build():
    tiny, big = float(np.finfo(np.float32).tiny), float(np.finfo(np.float32).max)
    t = TransitionTensor.from_timescales({"P_120": tiny, "P_230": (big / 2, big / 2), "P_010": np.inf},
                                         unit="Myr", allow_sub_step=True)
    assert np.asarray(t.tau_myr).tolist() == [np.inf, np.float32(tiny), np.float32(big / 2)]
    # numbers of any kind are numbers: NumPy scalars, 0-d and (2,) arrays
    t = TransitionTensor.from_timescales({"P_120": np.float32(3e9), "P_230": np.array([6e8, 1e8]),
                                          "P_310": np.array(2e7)}, unit="yr")
    assert t.elements == ("P_120", "P_230", "P_310")


def test_an_sfr_sum_that_overflows_is_refused_and_a_large_one_is_not():
    with pytest.raises(ParameterError, match="sums to inf") as info:
        Galaxy(TINY, t_now=100, sfr=_sfr(1e308, 1e308))
    assert gio.toml_key(info.value.kind, info.value.param) == "habitability.sfr_csv"
    pmf = Galaxy(TINY, t_now=100, sfr=_sfr(1e300, 1e300)).pfr()
    assert np.isfinite(pmf).all() and abs(pmf.sum() - 1.0) < 1e-12


def test_parse_element_refuses_what_is_not_a_string():
    for name in (134, None, b"P_134"):
        with pytest.raises(ValueError, match="expected 'P_ijk'"):
            parse_element(name)


def test_a_huge_memory_limit_resolves_as_no_limit_beyond_8_eib():
    cfg = {"grid": {"cells_per_kpc": 2.0}, "time": {"t_now": 50},
           "run": {"runs": 2, "snapshot_epochs": [0], "memory_limit_gb": 1e300}}
    assert gio.resolve(cfg).memory_limit_bytes == 2**63


def test_run_ids_past_int32_are_refused_naming_first_run():
    from ghz_jax.ensemble import RunSpec

    with pytest.raises(ParameterError, match=r"first_run \+ runs - 1 = 2147483648") as info:
        RunSpec(runs=2, first_run=2**31 - 1)
    assert str(info.value).count("\n") == 0 and str(info.value).startswith("run.first_run")
    assert RunSpec(runs=2, first_run=2**31 - 2).first_run == 2**31 - 2


def test_a_grid_of_tensors_is_refused_before_a_run_and_a_flat_batch_is_not():
    import jax

    from ghz_jax import Resets, RunSpec, simulate

    flat = stack([fiducial()] * 4)
    grid = jax.tree.map(lambda x: x.reshape((2, 2) + x.shape[1:]), flat)
    with pytest.raises(ParameterError, match=r"tensor: batch shape \(2, 2\)"):
        simulate(Galaxy(TINY, t_now=5), grid, Resets(), RunSpec(runs=1, snapshot_epochs=()))

"""Structured validation errors (ghz_jax.model.ParameterError) and their TOML keys (ghz_jax.io)."""

import pickle

import jax.numpy as jnp
import numpy as np
import pytest

from ghz_jax.ensemble import RunSpec
from ghz_jax.io import PARAMETER_KEYS, ConfigError, toml_key
from ghz_jax.io._config import _config_error
from ghz_jax.model import (
    Galaxy,
    Geometry,
    Habitability,
    InputCurve,
    ParameterError,
    Problem,
    Resets,
    TransitionTensor,
    load_curve,
    stack,
)

TINY = Geometry(cells_per_kpc=2)


# --------------------------------------------------------------------------- the classes
def test_problem_line_names_the_param_value_and_file():
    p = Problem("cells_per_kpc", "must be finite and > 0", np.float64(-1.0), "finite, > 0")
    assert str(p) == p.line() == "cells_per_kpc = -1.0: must be finite and > 0"  # not np.float64(...)
    assert p.line("grid.cells_per_kpc") == "grid.cells_per_kpc = -1.0: must be finite and > 0"
    q = Problem("sfr", "data row 2 is not two numbers", "1,2,3", "rows of two numbers", "a.csv",
                show_value=False)
    assert q.line() == "sfr (a.csv): data row 2 is not two numbers"


def test_parameter_error_carries_kind_param_allowed_and_is_a_value_error():
    err = ParameterError("Geometry", Problem("cells_per_kpc", "must be finite and > 0", 0, "finite, > 0"))
    assert isinstance(err, ValueError)
    assert (err.kind, err.param, err.value, err.allowed) == ("Geometry", "cells_per_kpc", 0, "finite, > 0")
    assert err.message == "must be finite and > 0" and err.params == ("cells_per_kpc",)
    assert str(err) == "cells_per_kpc = 0: must be finite and > 0"
    with pytest.raises(ValueError, match="cells_per_kpc"):
        raise err
    with pytest.raises(TypeError):
        ParameterError("Geometry", [])


def test_several_problems_one_line_each_and_namespace():
    err = ParameterError("RunSpec", [Problem("runs", "must be an integer in [1, 100000]", 0, "[1, 100000]"),
                                     Problem("seed", "must be an integer in [0, 2147483647]", -1, "")],
                         namespace="run.")
    assert err.params == ("runs", "seed") and err.param == "runs"  # the namespace is not the param
    assert err.lines() == ["run.runs = 0: must be an integer in [1, 100000]",
                           "run.seed = -1: must be an integer in [0, 2147483647]"]
    assert str(err) == "invalid RunSpec:\n  " + "\n  ".join(err.lines())


def test_errors_survive_pickling():
    err = ParameterError("Resets", Problem("sn_rate", "must be finite and >= 0", -1.0, "finite, >= 0"),
                         namespace="x.")
    again = pickle.loads(pickle.dumps(err))
    assert (type(again), again.kind, again.problems, again.namespace, str(again)) == (
        ParameterError, err.kind, err.problems, err.namespace, str(err))
    cfg = ConfigError("resets.sn_rate", "must be finite", ["resets.sn_rate", "resets.grb_rate"])
    again = pickle.loads(pickle.dumps(cfg))
    assert (again.key, again.keys, str(again)) == (cfg.key, cfg.keys, "resets.sn_rate: must be finite")


def test_config_error_message_starts_with_its_key():
    assert str(ConfigError("run.runs", "run.runs = 0: bad")) == "run.runs = 0: bad"
    assert str(ConfigError("run.runs", "bad")) == "run.runs: bad"
    e = ConfigError(None, "config file x.toml: cannot read it")
    assert e.key is None and e.keys == () and str(e) == "config file x.toml: cannot read it"


# --------------------------------------------------------------------------- every constructor
def _tensor(**kw):
    return TransitionTensor.from_timescales(kw.pop("timescales", {"P_010": 5.0}), unit=kw.pop("unit", "Myr"), **kw)


def _p(i, j, k, value, shape=(4, 4, 6)):
    P = np.zeros(shape)
    P[i, j, k] = value
    return P


def _curve(name, ages, values, nonnegative=True):
    return InputCurve(name, np.array(ages, float), np.array(values, float), nonnegative=nonnegative)


_POOR = InputCurve("feh", np.array([0.0, 20.0]), np.array([-2.0, -2.0]), nonnegative=False)
_ZERO_TODAY = InputCurve("sfr", np.array([0.0, 1.0]), np.array([0.0, 1.0]))

#: (bad call, kind, param, TOML key or None where no key sets that param)
BAD = [
    (lambda: Geometry(cells_per_kpc=0), "Geometry", "cells_per_kpc", "grid.cells_per_kpc"),
    (lambda: Geometry(cells_per_kpc=float("nan")), "Geometry", "cells_per_kpc", "grid.cells_per_kpc"),
    (lambda: Geometry(cells_per_kpc=0.1), "Geometry", "cells_per_kpc", "grid.cells_per_kpc"),
    (lambda: Geometry(r_inner_kpc=-1.0), "Geometry", "r_inner_kpc", "grid.r_inner_kpc"),
    (lambda: Geometry(r_outer_kpc=float("inf")), "Geometry", "r_outer_kpc", "grid.r_outer_kpc"),
    (lambda: Geometry(r_inner_kpc=10.0, r_outer_kpc=6.0), "Geometry", "r_inner_kpc", "grid.r_inner_kpc"),
    (lambda: Habitability(f_hab=1.5), "Habitability", "f_hab", "habitability.f_hab"),
    (lambda: Habitability(radial="gaussian"), "Habitability", "radial", "habitability.radial"),
    (lambda: Habitability(scale_length_kpc=0.0), "Habitability", "scale_length_kpc", "habitability.scale_length_kpc"),
    (lambda: Habitability(onset="later"), "Habitability", "onset", "habitability.onset"),
    (lambda: _curve("sfr", [0, 1], [1, -1]), "InputCurve", "sfr", "habitability.sfr_csv"),
    (lambda: _curve("sfr", [0, 0], [1, 1]), "InputCurve", "sfr", "habitability.sfr_csv"),
    (lambda: _curve("feh", [0], [0], False), "InputCurve", "feh", "habitability.amr_csv"),
    (lambda: _curve("feh", [0, 1], [0, np.nan], False), "InputCurve", "feh", "habitability.amr_csv"),
    (lambda: load_curve("/no/such/sfr.csv", "sfr"), "InputCurve", "sfr", "habitability.sfr_csv"),
    (lambda: Galaxy(TINY, t_now=0), "Galaxy", "t_now", "time.t_now"),
    (lambda: Galaxy(TINY, t_now=2.5), "Galaxy", "t_now", "time.t_now"),
    (lambda: Galaxy(TINY, t_now=True), "Galaxy", "t_now", "time.t_now"),
    (lambda: Galaxy(TINY, t_now=100, sfr=_ZERO_TODAY), "Galaxy", "sfr", "habitability.sfr_csv"),
    (lambda: Galaxy(TINY, t_now=100, amr=_POOR), "Galaxy", "amr", "habitability.amr_csv"),
    (lambda: Resets(sn_rate=-1e-4), "Resets", "sn_rate", "resets.sn_rate"),
    (lambda: Resets(grb_rate=float("nan")), "Resets", "grb_rate", "resets.grb_rate"),
    (lambda: Resets(grb_radius_kpc=float("inf")), "Resets", "grb_radius_kpc", "resets.grb_radius_kpc"),
    (lambda: _tensor(timescales={"P_134": -1.0}), "TransitionTensor", "P_134", "tensor.timescales.P_134"),
    (lambda: _tensor(timescales={"P_230": (1.0, -2.0)}), "TransitionTensor", "P_230", "tensor.timescales.P_230"),
    (lambda: _tensor(timescales={"P_110": 5.0}), "TransitionTensor", "P_110", "tensor.timescales.P_110"),
    (lambda: _tensor(timescales={"P_120": (1.0, 2.0, 3.0)}), "TransitionTensor", "P_120", "tensor.timescales.P_120"),
    (lambda: _tensor(timescales={"P_9": 1.0}), "TransitionTensor", "P_9", None),
    (lambda: _tensor(unit="kyr"), "TransitionTensor", "unit", "tensor.unit"),
    (lambda: _tensor(spread="bogus"), "TransitionTensor", "spread", "tensor.spread"),
    (lambda: _tensor(conversion="log"), "TransitionTensor", "conversion", "tensor.conversion"),
    (lambda: _tensor(timescales={"P_010": 0.5}, conversion="linear"), "TransitionTensor", "P_010",
     "tensor.timescales.P_010"),
    (lambda: _tensor(resets={"P_105": 1.5}), "TransitionTensor", "P_105", "tensor.resets.P_105"),
    (lambda: _tensor(resets={"P_115": 0.5}), "TransitionTensor", "P_115", "tensor.resets.P_115"),
    (lambda: _tensor(resets="all"), "TransitionTensor", "resets", "tensor.resets"),
    (lambda: _tensor(resets={"P_105": 0.7, "P_125": 0.7}), "TransitionTensor", "resets", "tensor.resets"),
    (lambda: TransitionTensor.from_probabilities(np.zeros((4, 4, 5))), "TransitionTensor", "P", None),
    (lambda: TransitionTensor.from_probabilities(_p(0, 1, 0, 1.5)), "TransitionTensor", "P_010",
     "tensor.timescales.P_010"),
    (lambda: TransitionTensor.from_probabilities(_p(3, 0, 5, -0.2)), "TransitionTensor", "P_305",
     "tensor.resets.P_305"),
    (lambda: TransitionTensor.from_dict({"timescales": {}}), "TransitionTensor", "unit", "tensor.unit"),
    (lambda: TransitionTensor.from_dict({"unit": "yr", "bogus": 1}), "TransitionTensor", "bogus", None),
    (lambda: TransitionTensor(elements=("P_010",), tau_myr=jnp.ones(2), dtau_myr=jnp.ones(1),
                              reset=jnp.zeros((4, 4))), "TransitionTensor", "tau_myr", None),
    (lambda: stack([]), "TransitionTensor", "tensors", None),
    (lambda: stack([_tensor(), _tensor(spread="none")]), "TransitionTensor", "tensors[1]", None),
    (lambda: RunSpec(runs=0), "RunSpec", "runs", "run.runs"),
    (lambda: RunSpec(runs=2.5), "RunSpec", "runs", "run.runs"),
    (lambda: RunSpec(seed=-1), "RunSpec", "seed", "run.seed"),
    (lambda: RunSpec(first_run=-3), "RunSpec", "first_run", "run.first_run"),
    (lambda: RunSpec(chunk_steps=0), "RunSpec", "chunk_steps", "run.chunk_steps"),
    (lambda: RunSpec(batching="loop"), "RunSpec", "batching", "run.batching"),
    (lambda: RunSpec(snapshot_epochs=(1.5,)), "RunSpec", "snapshot_epochs", "run.snapshot_epochs"),
    (lambda: RunSpec(snapshot_epochs=(5, 200)).validate_for(Galaxy(TINY, t_now=100)), "RunSpec",
     "snapshot_epochs", "run.snapshot_epochs"),
]


def _ids(row):
    return f"{row[1]}.{row[2]}"


@pytest.mark.parametrize("call, kind, param, key", BAD, ids=[_ids(r) for r in BAD])
def test_bad_constructor_calls_name_the_param(call, kind, param, key):
    with pytest.raises(ParameterError) as info:
        call()
    err = info.value
    assert (err.kind, err.param) == (kind, param)
    assert err.params == (param,)  # one bad value, one problem
    assert param in str(err) and "\n" not in str(err)
    assert err.message in str(err)
    assert err.allowed  # every problem says what would be allowed


@pytest.mark.parametrize("call, kind, param, key", BAD, ids=[_ids(r) for r in BAD])
def test_each_param_maps_to_its_toml_key(call, kind, param, key):
    with pytest.raises(ParameterError) as info:
        call()
    err = info.value
    assert toml_key(err.kind, err.param) == key
    cfg = _config_error(err, "section")
    assert isinstance(cfg, ConfigError) and "\n" not in str(cfg)
    if key is None:  # no key sets it: reported under the fallback, the model's own line kept
        assert cfg.key == "section" and str(cfg) == f"section: {err.problems[0].line()}"
    else:
        assert cfg.key == key and cfg.keys == (key,)
        assert str(cfg) == err.problems[0].line(key) and str(cfg).startswith(key)


def test_file_problems_name_the_file(tmp_path):
    bad = tmp_path / "sfr.csv"
    bad.write_text("age_gyr,sfr\n0,1\n1,2,3\n")
    with pytest.raises(ParameterError) as info:
        load_curve(bad, "sfr")
    assert info.value.problems[0].source == str(bad)
    assert str(info.value) == f"sfr ({bad}): data row 2 is not two numbers: '1,2,3'"
    binary = tmp_path / "b.csv"
    binary.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ParameterError, match="not a text file") as info:
        load_curve(binary, "sfr")
    assert info.value.problems[0].source == str(binary)
    with pytest.raises(ParameterError) as info:
        Galaxy(TINY, t_now=100, sfr=_ZERO_TODAY)
    assert _config_error(info.value, "time").key == "habitability.sfr_csv"


def test_tensor_names_every_bad_element_in_one_error_and_the_config_every_key():
    with pytest.raises(ParameterError) as info:
        TransitionTensor.from_timescales(
            {"P_010": -1.0, "P_120": float("nan"), "P_230": (1.0, -2.0)}, unit="Myr",
            resets={"P_105": 2.0}, spread="bogus")
    err = info.value
    assert err.params == ("P_010", "P_120", "P_230", "P_105", "spread")
    assert str(err).startswith("invalid TransitionTensor:\n  P_010: tau = -1.0 Myr, must be > 0")
    cfg = _config_error(err, "tensor")
    assert cfg.keys == ("tensor.timescales.P_010", "tensor.timescales.P_120", "tensor.timescales.P_230",
                        "tensor.resets.P_105", "tensor.spread")
    assert str(cfg).split("; ")[-1] == "tensor.spread = 'bogus': allowed ('entry', 'run', 'none')"


def test_several_problems_of_one_object_are_reported_together():
    with pytest.raises(ParameterError) as info:
        Habitability(f_hab=2.0, radial="disk")
    assert info.value.params == ("f_hab", "radial")
    with pytest.raises(ParameterError) as info:
        RunSpec(runs=0, seed=-1, batching="loop")
    assert info.value.params == ("batching", "runs", "seed")
    assert all(line.startswith("run.") for line in info.value.lines())
    assert _config_error(info.value, "run").keys == ("run.batching", "run.runs", "run.seed")


def test_every_table_key_is_a_schema_key():
    from ghz_jax.io import SCHEMA

    for (kind, param), key in PARAMETER_KEYS.items():
        section, name = key.split(".")
        assert name in SCHEMA[section], (kind, param, key)
    assert toml_key("TransitionTensor", "P_134") == "tensor.timescales.P_134"
    assert toml_key("TransitionTensor", "P_215") == "tensor.resets.P_215"
    assert toml_key("Geometry", "P_134") is None  # elements are the tensor's only

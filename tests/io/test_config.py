"""The configuration schema, layering, validation and TOML output (ghz_jax.config)."""

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

import ghz_jax
from ghz_jax import io as config
from ghz_jax.io import ConfigError
from ghz_jax.model import PAPER_TABLE2_YR, disk_age_gyr, fiducial

TINY = ["grid.cells_per_kpc=2", "time.t_now=50", "run.runs=2", "run.snapshot_epochs=[25, 50]"]
KEY_LINE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*) = ")


def resolve(*overrides, base=None):
    return config.resolve(config.apply_overrides(base or config.preset_config(), [*TINY, *overrides]))


def test_presets_differ_only_in_resolution_and_runs():
    paper, quick = config.default_config("paper"), config.default_config("quick")
    assert (paper["grid"]["cells_per_kpc"], paper["run"]["runs"], paper["time"]["t_now"]) == (100, 10, 10_000)
    assert (quick["grid"]["cells_per_kpc"], quick["run"]["runs"], quick["time"]["t_now"]) == (10, 4, 10_000)
    assert config.default_config() == quick
    for cfg in (paper, quick):
        del cfg["grid"]["cells_per_kpc"], cfg["run"]["runs"]
    assert paper == quick
    # The paper preset is docs/model.md: Table 2, 6-10 kpc, default resets, 9000..10000 epochs.
    assert paper["tensor"]["timescales"] == {k: list(v) for k, v in PAPER_TABLE2_YR.items()}
    assert (paper["grid"]["r_inner_kpc"], paper["grid"]["r_outer_kpc"]) == (6.0, 10.0)
    assert paper["run"]["snapshot_epochs"] == list(range(9000, 10001, 100))


def test_unknown_preset():
    with pytest.raises(ConfigError, match="preset 'nope'.*paper, quick"):
        config.default_config("nope")


@pytest.mark.parametrize("extra", [
    [],
    ["tensor.unit=Myr", "tensor.timescales.P_034=[110, 10]", "tensor.timescales.P_310=[inf, 0]",
     "tensor.resets.P_105=1.0", "tensor.resets.P_215=0.5", "sweep.elements=['P_134', 'P_234']",
     "sweep.tau=[80, 110.5]", "output.checkpoint=ck.h5", "tensor.spread=run", "resets.correlated=false"],
    ["tensor.panspermia=true", "weights.elements.P_012='stellar_density'", "weights.r_sun_kpc=8.2",
     "weights.elements.P_134=[[6.0, 2.0], [10.0, 1.0]]", "weights.elements.P_010=0.5"],
])
@pytest.mark.parametrize("preset", list(config.PRESETS))
def test_toml_round_trips_to_the_same_config(preset, extra):
    cfg = config.resolve(config.apply_overrides(config.preset_config(preset), extra)).config
    text = config.to_toml(cfg)
    again = config.resolve(tomllib.loads(text)).config
    assert again == cfg
    assert config.to_toml(again) == text


def test_every_key_has_a_comment_above_it():
    cfg = config.resolve(config.apply_overrides({}, ["tensor.resets.P_105=1"])).config
    lines = config.to_toml(cfg).splitlines()
    keys, tables = [], []
    for a, line in enumerate(lines):
        if KEY_LINE.match(line) or line.startswith("[tensor."):
            assert lines[a - 1].startswith("# "), f"no comment above {line!r}"
            (tables if line.startswith("[") else keys).append(line.split(" = ")[0])
    expected = []
    for section, entries in config.SCHEMA.items():
        values = cfg[section]
        expected += [k for k in entries if not isinstance(values[k], dict)]
        expected += [e for k in entries if isinstance(values[k], dict) for e in values[k]]
    assert keys == expected
    assert tables == ["[tensor.timescales]", "[tensor.resets]"]
    # Every documented key names its docs/model.md section, or (run/output) says what it is for.
    for section, entries in config.SCHEMA.items():
        for name, key in entries.items():
            assert "Allowed" in key.doc, f"{section}.{name}"
            assert "docs/model.md §" in key.doc or section in ("run", "output"), f"{section}.{name}"


def test_overrides_parse_toml_values_with_bare_string_fallback():
    cfg = config.apply_overrides({}, [
        "run.snapshot_epochs=[25,50]", "resets.correlated=false", "tensor.spread=run",
        "output.path=2024", 'output.checkpoint="a b.h5"', "resets.sn_rate=1e-5",
        "tensor.timescales.P_034=[1.1e8, 1e7]",
    ])
    assert cfg["run"]["snapshot_epochs"] == [25, 50]
    assert cfg["resets"]["correlated"] is False
    assert cfg["tensor"]["spread"] == "run"
    assert cfg["output"] == {"path": "2024", "checkpoint": "a b.h5"}  # string keys stay text
    assert cfg["resets"]["sn_rate"] == 1e-5
    assert cfg["tensor"]["timescales"] == {"P_034": [1.1e8, 1e7]}
    with pytest.raises(ConfigError, match="expected section.key=value"):
        config.apply_overrides({}, ["run.runs"])


def test_layers_merge_tables():
    cfg = config.merge(config.preset_config("paper"), {"grid": {"r_inner_kpc": 7}, "run": {"seed": 3}})
    assert cfg == {"grid": {"cells_per_kpc": 100.0, "r_inner_kpc": 7}, "run": {"runs": 10, "seed": 3},
                   "time": {"t_now": 10_000}}


def test_resolve_builds_the_objects():
    r = resolve("resets.sn_rate=2e-4", "habitability.radial=exponential", "run.seed=5", "run.memory_limit_gb=1.5")
    assert r.galaxy.geometry.n == 40 and r.galaxy.t_now == 50
    assert r.galaxy.habitability.radial == "exponential"
    assert r.resets.sn_rate == 2e-4
    assert (r.spec.runs, r.spec.seed, r.spec.snapshot_epochs) == (2, 5, (25, 50))
    assert r.memory_limit_bytes == int(1.5 * 2**30)
    assert r.output == {"path": "ghz_results.h5", "checkpoint": None, "progress": True}
    np.testing.assert_allclose(r.tensor.tau_myr, fiducial().tau_myr)
    assert r.tensor.elements == fiducial().elements
    assert "output" not in r.result_config and "memory_limit_gb" not in r.result_config["run"]


def test_timescales_not_given_are_table_2_in_the_configured_unit():
    r = resolve("tensor.unit=Myr", "tensor.timescales.P_134=[50, 5]")
    t = r.config["tensor"]["timescales"]
    assert t["P_010"] == [1000.0, 1000.0] and t["P_310"] == [20.0, 10.0]
    assert t["P_134"] == [50.0, 5.0]
    assert float(r.tensor.timescale("P_134")[0]) == 50.0
    assert float(r.tensor.timescale("P_230")[0]) == pytest.approx(600.0)


def test_sweep_gives_one_tensor_point_per_tau():
    r = resolve("sweep.elements=['P_134','P_234']", "sweep.tau=[5e7, 1.1e8, 2e8]")
    assert r.tensor.tau_myr.shape == (3, len(fiducial().elements))
    for name in ("P_134", "P_234"):
        tau, dtau = r.tensor.timescale(name)
        np.testing.assert_allclose(tau, [50.0, 110.0, 200.0])
        np.testing.assert_allclose(dtau, [10.0] * 3)  # δτ kept
    np.testing.assert_allclose(r.tensor.timescale("P_230")[0], [600.0] * 3)
    assert config.point_labels(r.config, 3) == ["τ_134 = τ_234 = 50 Myr", "fiducial (Table 2)",
                                                 "τ_134 = τ_234 = 200 Myr"]


def test_a_changed_tensor_is_never_labelled_fiducial():
    """A point's label names what differs from Table 2 (issue: honest labels)."""
    from ghz_jax.model import point_labels

    fid = fiducial()
    assert point_labels(fid) == ["fiducial (Table 2)"]
    assert point_labels(fid.replace(unit="Myr", P_310=(20.0, 5.0))) == ["τ_310 = 20 Myr ± 5 Myr"]
    assert point_labels(fiducial(spread="none")) == ["spread none"]
    assert point_labels(fiducial(resets="simple_life_survives")) == ["reset response changed"]
    changed = config.resolve(config.apply_overrides({}, ["tensor.timescales.P_230=[3e8, 1e8]"]))
    assert config.point_labels(changed.config, 1) == ["τ_230 = 300 Myr"]


@pytest.mark.parametrize("override, message", [
    ("grid.nope=1", "grid.nope: unknown key; allowed keys in [grid]: cells_per_kpc, r_inner_kpc, r_outer_kpc"),
    ("nope.key=1", "nope: unknown section; allowed sections: grid, time"),
    ("run.runs=0", "run.runs = 0: must be an integer in [1, 100000]"),
    ("run.runs=2.5", "run.runs = 2.5: expected an integer"),
    ("run.runs=true", "run.runs = True: expected an integer"),
    ("grid.cells_per_kpc=-1", "grid.cells_per_kpc = -1.0: must be finite and > 0"),
    ("grid.r_inner_kpc=11", "grid.r_inner_kpc = 11.0: must be < r_outer_kpc = 10.0"),
    ("grid.r_outer_kpc=5", "grid.r_inner_kpc = 6.0: must be < r_outer_kpc = 5.0"),
    ("grid.r_outer_kpc=inf", "grid.r_outer_kpc = inf: must be finite and > 0"),
    ("grid.cells_per_kpc=0.1", "grid.cells_per_kpc = 0.1: gives a box of 2 cells a side"),
    ("time.t_now=0", "time.t_now = 0: must be an integer"),
    ("time.t_offset_gyr=nan", "time.t_offset_gyr = nan: must be finite"),
    ("habitability.f_hab=2", "habitability.f_hab = 2.0: must lie in [0, 1]"),
    ("habitability.radial=disk", "habitability.radial = 'disk': allowed"),
    ("habitability.sfr_csv=/no/such.csv", "habitability.sfr_csv (/no/such.csv): cannot read the file"),
    ("habitability.amr_csv=/no/such.csv", "habitability.amr_csv (/no/such.csv): cannot read the file"),
    ("habitability.scale_length_kpc=0", "habitability.scale_length_kpc = 0.0: must be finite and > 0"),
    ("habitability.onset=never", "habitability.onset = 'never': allowed ('pfr', 'immediate')"),
    ("resets.grb_rate=-1", "resets.grb_rate = -1.0: must be finite and >= 0"),
    ("tensor.timescales.P_120=[-1,0]", "tensor.timescales.P_120: tau = -1.0 yr, must be > 0"),
    ("tensor.timescales.P_120=[1e9,-1]", "tensor.timescales.P_120: dtau = -1.0 yr"),
    ("tensor.timescales.P_120=[1,2,3]", "tensor.timescales.P_120 = [1, 2, 3]: expected [tau, dtau]"),
    ("tensor.timescales.P_110=1e9", "tensor.timescales.P_110: diagonal elements are not inputs"),
    ("tensor.timescales.P_9=1", "tensor.timescales.P_9: element 'P_9': expected 'P_ijk'"),
    ("tensor.timescales.P_105=1", "tensor.timescales.P_105: k = 5 elements are reset probabilities"),
    ("tensor.timescales=3", "tensor.timescales = 3: expected a table"),
    ("tensor.spread=bogus", "tensor.spread = 'bogus': allowed ('entry', 'run', 'none')"),
    ("tensor.conversion=log", "tensor.conversion = 'log': allowed"),
    ("tensor.waiting=timer", "tensor.waiting = 'timer': allowed ('memoryless', 'uniform', 'gamma')"),
    ("tensor.unit=s", "tensor.unit = 's': allowed yr, Myr, Gyr"),
    ("tensor.resets=all", "tensor.resets = 'all': allowed presets"),
    ("tensor.resets.P_105=2", "tensor.resets.P_105: p = 2.0, must lie in [0, 1]"),
    ("tensor.resets.P_120=1", "tensor.resets.P_120: only k = 5 elements"),
    ("sweep.tau=[1e8]", "sweep.elements and sweep.tau: give both lists"),
    ("sweep.elements=['P_034']", "sweep.elements and sweep.tau: give both lists"),
    ("run.kernel=fast", "run.kernel = 'fast': allowed"),
    ("run.snapshot_epochs=[25, 60]", "run.snapshot_epochs: [60] must lie in [0, t_now = 50]"),
    ("run.batching=loop", "run.batching = 'loop': allowed ('auto', 'map', 'vmap')"),
    ("run.seed=-1", "run.seed = -1: must be an integer in [0, 2147483647]"),
    ("run.snapshot_epochs=25", "run.snapshot_epochs = 25: expected a list of integers"),
    ("run.memory_limit_gb=-1", "run.memory_limit_gb = -1.0: must be finite and >= 0"),
    ("output.path=/no/such/dir/r.h5", "output.path = '/no/such/dir/r.h5': directory '/no/such/dir' does not exist"),
    ("output.checkpoint=ghz_results.h5", "output.checkpoint = 'ghz_results.h5': must differ from output.path"),
    ("output.progress=1", "output.progress = 1: expected true or false"),
    ("tensor.panspermia=1", "tensor.panspermia = 1: expected true or false"),
    ("weights.elements.P_134=-1", "weights.elements.P_134 = -1: a weight must be a finite number >= 0"),
    ("weights.elements.P_134='halo'", "weights.elements.P_134 = 'halo': unknown weight profile"),
    ("weights.elements.P_134=[[8, 1], [7, 2]]", "weights.elements.P_134: a weight table needs strictly"),
    ("weights.elements.P_012=1", "weights.elements.P_012: has a weight but no timescale in the tensor"),
    ("weights.elements.P_105=1", "weights.elements.P_105 = 'P_105': is not the name of a transition"),
    ("weights.elements.P_9=1", "weights.elements.P_9: element 'P_9': expected 'P_ijk'"),
    ("weights.elements=3", "weights.elements = 3: expected a table [weights.elements]"),
    ("weights.scale_length_kpc=0", "weights.scale_length_kpc = 0.0: must be finite and > 0"),
    ("weights.outside_ghz=-1", "weights.outside_ghz = -1.0: must be a finite number >= 0"),
    ("grid.beyond_ghz=true;grid.disk_inner_kpc=7", "grid.disk_inner_kpc = 7.0: must lie in [0, r_inner_kpc = 6.0]"),
    ("grid.beyond_ghz=true;grid.disk_outer_kpc=9", "grid.disk_outer_kpc = 9.0: must be finite and >= r_outer_kpc = 10.0"),
    ("grid.beyond_ghz=true;tensor.waiting=uniform;weights.outside_ghz=0.5",
     "weights.outside_ghz = 0.5: must be 0 or 1 under a timer reading"),
])
def test_bad_values_name_their_key_in_one_line(override, message):
    with pytest.raises(ConfigError) as err:
        resolve(*override.split(";"))
    assert message in str(err.value)
    assert "\n" not in str(err.value)
    # The key it carries leads the message; it is the key overridden, or (an unknown
    # section, a resolution that blames the other radius) the section or a key of it.
    key = err.value.key
    assert key and str(err.value).startswith(key) and err.value.keys[0] == key
    last = override.split(";")[-1]
    assert last.split("=")[0].startswith(key) or key.split(".")[0] == last.split(".")[0]


def test_panspermia_adds_three_weighted_elements_at_a_gyr():
    r = resolve("tensor.panspermia=true", "tensor.timescales.P_013=[5e8, 1e8]",
                "weights.elements.P_014=0.5")
    for name, tau in (("P_012", 1000.0), ("P_013", 500.0), ("P_014", 1000.0)):
        assert float(r.tensor.timescale(name)[0]) == tau
    assert r.galaxy.weights.weight_of("P_012") == "stellar_density"
    assert r.galaxy.weights.weight_of("P_014") == 0.5
    assert "P_012" not in resolve().tensor.elements  # off by default
    with pytest.raises(ConfigError, match="tensor.waiting|weights.elements.P_010"):
        resolve("tensor.waiting=uniform", "weights.elements.P_010=0.5")


@pytest.mark.parametrize("sweep, message", [
    (["sweep.elements=['P_034']", "sweep.tau=[1e8]"], "sweep.elements: 'P_034' is not in [tensor.timescales]"),
    (["sweep.elements=['P_134','P_134']", "sweep.tau=[1e8]"], "an element is listed twice"),
    (["sweep.elements=['P_134']", "sweep.tau=[1e8, 0]"], "sweep.tau: 0.0 yr, every value must be > 0"),
    (["sweep.elements=['P_134']", "sweep.tau=[0.5]", "tensor.unit=Myr", "tensor.conversion=linear"],
     "sweep.tau: 0.5 Myr is below the step dt = 1 Myr (1e6 yr)"),
])
def test_bad_sweeps(sweep, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        resolve(*sweep)


def test_several_tensor_errors_stay_on_one_line():
    with pytest.raises(ConfigError) as err:
        resolve("tensor.timescales.P_120=[-1, 0]", "tensor.spread=bogus")
    assert str(err.value) == ("tensor.timescales.P_120: tau = -1.0 yr, must be > 0 (inf switches it off); "
                              "tensor.spread = 'bogus': allowed ('entry', 'run', 'none')")
    assert err.value.key == "tensor.timescales.P_120"
    assert err.value.keys == ("tensor.timescales.P_120", "tensor.spread")


def test_load_toml_reports_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="config file .*missing.toml: cannot read it"):
        config.load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid\ncells_per_kpc = 3\n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        config.load_toml(bad)


def _packaged_sfr() -> str:
    return (Path(ghz_jax.__file__).parent / "data" / "sfr_schematic.csv").read_text()


def test_user_csv_tables(tmp_path):
    good = tmp_path / "sfr.csv"
    good.write_text(_packaged_sfr().replace("1.36052", "2.5"))
    r = resolve(f"habitability.sfr_csv={good}")
    assert r.galaxy.sfr(0.0) == 2.5 and r.galaxy.sfr.source == str(good)
    bad = tmp_path / "bad.csv"
    bad.write_text("age_gyr,sfr\n0.0,1.0\n1.0,oops\n")
    with pytest.raises(ConfigError, match=r"^habitability.sfr_csv \(.*bad.csv\): data row 2 is not two numbers"):
        resolve(f"habitability.sfr_csv={bad}")
    zero = tmp_path / "zero.csv"
    zero.write_text("age_gyr,sfr\n0.0,0.0\n20.0,0.0\n")
    with pytest.raises(ConfigError, match=r"^habitability.sfr_csv \(.*\): SFR at lookback age 0 must be > 0"):
        resolve(f"habitability.sfr_csv={zero}")
    poor = tmp_path / "poor.csv"  # [Fe/H] = -2 dex: P_HE = 0, no planets ever form
    poor.write_text("age_gyr,feh\n0.0,-2.0\n20.0,-2.0\n")
    with pytest.raises(ConfigError, match=r"^habitability.amr_csv \(.*poor.csv\): the planet formation rate") as err:
        resolve(f"habitability.amr_csv={poor}")
    assert err.value.key == "habitability.amr_csv"


def test_a_bug_while_building_is_not_a_config_error(monkeypatch):
    """Only a model object's ParameterError is bad input; any other ValueError is a bug and
    passes through as it is (the CLI then shows its traceback)."""
    from ghz_jax.io import _config

    def broken(*args, **kwargs):
        raise ValueError("not a parameter problem")

    monkeypatch.setattr(_config, "make_geometry", broken)
    with pytest.raises(ValueError, match="not a parameter problem") as err:
        resolve()
    assert not isinstance(err.value, ConfigError)


def test_disk_age_axis():
    np.testing.assert_allclose(disk_age_gyr([0, 7000, 10_000]), [3.1, 10.1, 13.1])


# ----------------------------------------------------------------------------- units (issue #12)
SUB_STEP = "is below the step dt = 1 Myr (1e6 yr)"


def test_a_timescale_below_the_step_is_refused_with_its_key_and_unit():
    # 600 meant in Myr, read in the default unit yr: far below the 1-Myr step.
    with pytest.raises(ConfigError) as err:
        resolve("tensor.timescales.P_230=[600,100]")
    assert str(err.value).startswith(f"tensor.timescales.P_230: tau = 600 yr {SUB_STEP}")
    assert err.value.key == "tensor.timescales.P_230" and "\n" not in str(err.value)
    assert "allow_sub_step" not in str(err.value)  # no such TOML key: the API's hint stays out
    # Every such element is named, each by its key.
    with pytest.raises(ConfigError) as err:
        resolve("tensor.timescales.P_230=[0.6,0.1]", "tensor.timescales.P_120=[0.5,0]", "tensor.unit=Myr")
    assert err.value.keys == ("tensor.timescales.P_120", "tensor.timescales.P_230")
    assert f"tensor.timescales.P_120: tau = 0.5 Myr {SUB_STEP}" in str(err.value)
    # The same numbers in the unit meant, and exactly one step, are fine.
    r = resolve("tensor.timescales.P_230=[600,100]", "tensor.unit=Myr")
    np.testing.assert_allclose(float(r.tensor.timescale("P_230")[0]), 600.0)
    assert float(resolve("tensor.timescales.P_230=[1e6,0]").tensor.timescale("P_230")[0]) == 1.0
    assert float(resolve("tensor.timescales.P_230=[0.001,0]", "tensor.unit=Gyr").tensor.timescale("P_230")[0]) \
        == pytest.approx(1.0)


def test_a_sweep_value_below_the_step_is_refused():
    with pytest.raises(ConfigError) as err:
        resolve("sweep.elements=['P_134','P_234']", "sweep.tau=[1e8, 5e5]")
    assert str(err.value).startswith(f"sweep.tau: 500000 yr {SUB_STEP}")
    assert err.value.key == "sweep.tau"
    with pytest.raises(ConfigError, match=re.escape(f"sweep.tau: 50 yr {SUB_STEP}")):
        resolve("sweep.elements=['P_134']", "sweep.tau=[50]")
    r = resolve("sweep.elements=['P_134']", "sweep.tau=[50]", "tensor.unit=Myr")
    np.testing.assert_allclose(np.asarray(r.tensor.timescale("P_134")[0]), [50.0])


def test_cli_exits_2_on_a_timescale_below_the_step(capsys, tmp_path):
    from ghz_jax import cli

    out = tmp_path / "r.h5"
    sets = [a for s in TINY for a in ("--set", s)]
    code = cli.main(["run", *sets, "--set", "tensor.timescales.P_230=[600,100]", "--out", str(out),
                     "--no-progress"])
    stdout, err = capsys.readouterr()
    assert code == 2 and stdout == "" and err.count("\n") == 1
    assert err.startswith("ghz-jax: error: tensor.timescales.P_230: tau = 600 yr " + SUB_STEP)
    assert "Traceback" not in err and not out.exists()


"""The figure pipeline of the paper reproduction (ghz_jax.plots, `ghz-jax figures`,
experiments/reproduce_paper.py) end to end on tiny results files (docs/model.md §6, §8)."""

from __future__ import annotations

import copy
import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import xarray as xr
from PIL import Image
import pytest

from ghz_jax import analysis, cli
from ghz_jax import io as gio
from ghz_jax import plots as figures
from ghz_jax.ensemble import Ensemble, simulate
from ghz_jax.model import TransitionTensor, stack

ROOT = Path(__file__).resolve().parents[2]
EPOCHS = [0, 100, 200, 300]  # t = 0 has no TC: the degenerate epoch; chunks of one length
TAUS_COL = [7.0, 11.0, 16.0]  # Myr: the tiny colonization sweep; 11 is its "fiducial" point
TAU_230, DIVISOR = 30.0, math.sqrt(10.0)
# Timescales shortened to Myr so that TCs and clusters exist after 300 steps.
TINY = [
    "grid.cells_per_kpc=4", "time.t_now=300", "run.runs=2", "run.chunk_steps=100",
    f"run.snapshot_epochs={EPOCHS}", 'tensor.unit="Myr"', "output.progress=false",
    "tensor.timescales.P_010=[20.0, 10.0]", "tensor.timescales.P_120=[30.0, 5.0]",
    f"tensor.timescales.P_230=[{TAU_230}, 5.0]", "tensor.timescales.P_134=[11.0, 1.0]",
    "tensor.timescales.P_234=[11.0, 1.0]", "tensor.timescales.P_310=[2.0, 1.0]",
]


def _config(extra=()):
    return gio.apply_overrides(gio.default_config("quick"), [*TINY, *extra])


def _subset(ens: Ensemble, points, config) -> Ensemble:
    idx = list(points)
    snaps = {e: {k: v[idx] for k, v in d.items()} for e, d in ens.snapshots.items()}
    return Ensemble(ens.census[idx], snaps, ens.V0, config, dict(ens.metadata))


def make_tiny_results(directory: Path) -> dict[str, Path]:
    """One simulate call (4 tensor points: the colonization sweep and P_230 × 10^0.5) split
    into the three results files of the reproduction: main, sweep, sensitivity (2 points)."""
    sweep_cfg = _config(['sweep.elements=["P_134","P_234"]', f"sweep.tau={TAUS_COL}"])
    resolved = gio.resolve(sweep_cfg)
    main_cfg = gio.resolve(_config()).config
    raised = gio.resolve(_config([f"tensor.timescales.P_230=[{TAU_230 / DIVISOR!r}, 5.0]"]))
    base = gio.resolve(_config()).tensor
    tensors = stack([*(TransitionTensor.from_dict({**resolved.config["tensor"], "timescales": {
        **resolved.config["tensor"]["timescales"], "P_134": [t, 1.0], "P_234": [t, 1.0]}})
        for t in TAUS_COL), raised.tensor])
    assert np.allclose(np.asarray(tensors.tau_myr[1]), np.asarray(base.tau_myr))
    ens = simulate(resolved.galaxy, tensors, resolved.resets, resolved.spec, progress=False)
    sens_cfg = copy.deepcopy(main_cfg)
    sens_cfg["sweep"] = {"elements": ["P_230"], "tau": [TAU_230, TAU_230 / DIVISOR]}
    files = {
        "main": _subset(ens, [1], main_cfg),
        "sweep": _subset(ens, [0, 1, 2], resolved.config),
        "sensitivity": _subset(ens, [1, 3], sens_cfg),
    }
    return {k: gio.save_results(e, directory / f"{k}.h5") for k, e in files.items()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return make_tiny_results(tmp_path_factory.mktemp("tiny"))


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("reproduce_paper", ROOT / "experiments" / "reproduce_paper.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _expect_files(directory: Path, names, exts=("png", "pdf")):
    missing = [f"{n}.{e}" for n in names for e in exts if not (directory / f"{n}.{e}").is_file()]
    assert not missing, f"missing figure files: {missing}"


def _texts(fig) -> str:
    out = [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        out += [t.get_text() for t in ax.texts] + [ax.get_title()]
    if fig._suptitle is not None:
        out.append(fig._suptitle.get_text())
    return "\n".join(out)


# ----------------------------------------------------------------------------- tests
def test_tiny_results_have_clusters(tiny):
    ens = gio.load_results(tiny["main"])
    assert ens.census.shape == (1, 2, 301, 4)
    lat = ens.snapshots[200]["lattice"]
    assert (lat == 3).sum() > 20, "the tiny run should hold TC clusters at t = 200"
    assert not (ens.snapshots[0]["lattice"] == 3).any()


def test_script_end_to_end_writes_every_figure_and_the_numbers(tiny, script, tmp_path, capsys):
    out, small, numbers = tmp_path / "out", tmp_path / "small", tmp_path / "numbers.json"
    md = tmp_path / "REPRO.md"
    md.write_text(f"# title\n\n{script.BEGIN}\nSTALE-ROWS\n{script.END}\n\nafter\n")
    config = tmp_path / "exp.toml"  # the experiment's TOML with a short bootstrap
    config.write_text((ROOT / "experiments" / "reproduce_paper.toml").read_text().replace(
        "n_boot = 200", "n_boot = 10"))
    code = script.main([
        "--config", str(config), "--results", str(tiny["main"]), "--sweep-results", str(tiny["sweep"]),
        "--sensitivity-results", str(tiny["sensitivity"]), "--out", str(out),
        "--figures-dir", str(small), "--numbers", str(numbers), "--update-md", str(md), "--dpi", "60",
        "--set", "run.snapshot_epochs=[200]",  # unused: every stage comes from a file
    ])
    assert code == 0
    _expect_files(out / "figures", figures.FIGURES)
    _expect_files(small, figures.FIGURES, ("png",))
    assert all((small / f"{n}.png").stat().st_size < 400_000 for n in figures.FIGURES)
    assert all(_dpi(small / f"{n}.png") >= 150 for n in figures.FIGURES)  # the repository's copies

    nb = json.loads(numbers.read_text())
    assert {"generated_utc", "full_run_command", "paper", "analysis", "V0_at_R100", "main", "sweep",
            "sensitivity", "resolution_check", "table_rows"} <= nb.keys()
    assert nb["V0_at_R100"] == 2_010_660
    assert {"setting", "census", "clusters"} <= nb["main"].keys()
    assert {"v_over_v0_now", "tc_onset_t_0p1pct", "sigma1_dominant_all_runs",
            "v_over_v0_ratio_now_over_2gyr_ago"} <= nb["main"]["census"].keys()
    cl = nb["main"]["clusters"]
    assert {"alpha_pooled", "alpha_per_run", "filling_large", "lengthscale_mode_kpc",
            "spanning_default_fraction_of_runs", "spanning_literal_fraction_of_runs",
            "alpha_last_gyr"} <= cl.keys()
    assert cl["epoch"] == 300  # the stored epoch nearest 9500
    assert set(cl["alpha_pooled"]) == {"lsq", "lsq_smin", "mle", "mle_s1"}
    assert len(nb["sweep"]["points"]) == 3
    assert [p["tau_col_myr"] for p in nb["sweep"]["points"]] == TAUS_COL
    assert {"v_over_v0_now", "v_over_v0_paired_ratio", "alpha_mle"} <= nb["sensitivity"].keys()
    assert nb["main"]["setting"]["cells_per_kpc"] == 4 and nb["main"]["setting"]["runs"] == 2
    ids = [r["id"] for r in nb["table_rows"]]
    for want in ("V0", "1", "2a", "3-lsq", "3-mle", "4", "5a", "5b", "5c-default", "5c-literal",
                 "6a", "6b", "7", "5c+6a"):
        assert want in ids
    assert "res" not in ids  # the sweep ran at the main ensemble's resolution
    assert all(set(r) == {"id", "claim", "paper", "ours", "how", "verdict", "refresh"} for r in nb["table_rows"])
    text = md.read_text()
    assert text.startswith("# title") and text.rstrip().endswith("after") and "STALE-ROWS" not in text
    assert "| 5c-literal |" in text and "R = 4 cells/kpc" in text
    assert "| 3-mle |" in capsys.readouterr().out


def _dpi(png: Path) -> float:
    with Image.open(png) as im:
        return min(im.info["dpi"])


def test_census_plot_has_linear_and_log_panels_at_150_dpi(tiny, tmp_path):
    main = gio.load_results(tiny["main"])
    paths = figures.write_census_figures(main, tmp_path)
    assert {p.name for p in paths} == {"census.png", "census.pdf", "v_over_v0.png", "v_over_v0.pdf"}
    assert all(_dpi(p) >= 150 for p in paths if p.suffix == ".png")
    fig = figures.plot_census(main).figure
    assert fig.axes[0].get_yscale() == "linear"
    assert figures.plot_census(main, log=True).get_yscale() == "log"
    # One band convention everywhere: the legend says it.
    assert figures.BAND_LABEL in fig.axes[0].get_legend().get_title().get_text()


def test_committed_paper_figures_are_at_least_150_dpi():
    pngs = sorted((ROOT / "experiments" / "figures").glob("fig*.png"))
    assert len(pngs) >= 11
    low = [p.name for p in pngs if _dpi(p) < 150]
    assert not low, f"regenerate at >= 150 dpi: {low}"


def test_cli_figures_subcommand(tiny, tmp_path, capsys):
    out = tmp_path / "figs"
    code = cli.main(["figures", str(tiny["main"]), "--out", str(out), "--sweep", str(tiny["sweep"]),
                     "--sensitivity", str(tiny["sensitivity"]), "--dpi", "60", "--n-boot", "10"])
    printed = capsys.readouterr().out
    assert code == 0
    _expect_files(out, figures.FIGURES)
    assert str(out / "fig11_v_over_v0_sweep.png") in printed
    # (Without the optional files only figures 3-10 are drawn: test_epoch_without_clusters...)
    # Bad input: exit status 2 and one line.
    assert cli.main(["figures", str(tmp_path / "missing.h5"), "--out", str(out)]) == 2


def test_every_figure_states_resolution_and_runs(tiny):
    main = gio.load_results(tiny["main"])
    an = figures.analyse(main, epoch=200, n_boot=10)
    for fig in (figures.fig03_census(main), figures.fig04_map(main, an), figures.fig07_mass_function(main, an),
                figures.fig10_alpha_last_gyr(main, an)):
        text = _texts(fig)
        assert "R = 4 cells/kpc" in text and "2 runs" in text and "paper: R = 100 cells/kpc, 10 runs" in text


def test_epoch_without_clusters_does_not_crash(tiny, tmp_path):
    main = gio.load_results(tiny["main"])
    an = figures.analyse(main, epoch=0, n_boot=10)  # t = 0: every cell in sigma = 0
    assert an.epoch == 0 and not an.has_clusters
    for fn in (figures.fig04_map, figures.fig05_polygon, figures.fig06_filling,
               figures.fig07_mass_function, figures.fig08_lengthscale):
        assert "no clusters" in _texts(fn(main, an)), fn.__name__
    # And the whole writer, on a file whose every snapshot lost its TCs.
    for d in main.snapshots.values():
        d["lattice"][d["lattice"] == 3] = 1
        d["tc_age"][...] = -1
    paths = figures.write_paper_figures(main, tmp_path / "empty", n_boot=10, dpi=40)
    # Figures 3-10 only (no sweep, no sensitivity file), and the (empty) catalogue beside them.
    assert len(paths) == 2 * 8 + 1 and paths[-1].name == figures.CATALOGUE_FILE
    assert xr.open_dataset(paths[-1], engine="h5netcdf").sizes["cluster"] == 0
    _expect_files(tmp_path / "empty", figures.FIGURES[:8])
    an = figures.analyse(main, n_boot=10)
    assert np.all(np.isnan(an.alpha_t["mle"]))
    assert figures.NO_CLUSTERS in _texts(figures.fig09_alpha_late_epochs(main, an))
    assert figures.NO_CLUSTERS in _texts(figures.fig10_alpha_last_gyr(main, an))


def test_sensitivity_pairs_with_the_sweeps_fiducial_point(tiny):
    sweep = gio.load_results(tiny["sweep"])
    sens2 = gio.load_results(tiny["sensitivity"])
    # A 1-point sensitivity file at the sweep's settings pairs with the sweep point tau = 11 Myr.
    one = _subset(sens2, [1], copy.deepcopy(gio.load_results(tiny["main"]).config))
    one.config["tensor"]["timescales"]["P_230"] = [TAU_230 / DIVISOR, 5.0]
    base, bp, sp = figures.default_pairing(one, sweep)
    assert base is sweep and (bp, sp) == (1, 0)
    np.testing.assert_array_equal(sweep.census[bp], sens2.census[0])  # common random numbers
    assert figures.default_pairing(sens2, None) == (sens2, 0, 1)


def test_sensitivity_plan_runs_one_point_when_the_sweep_holds_the_baseline(script):
    sweep = gio.resolve(_config(['sweep.elements=["P_134","P_234"]', f"sweep.tau={TAUS_COL}"]))
    cfg, paired = script.sensitivity_plan(_config(), sweep, DIVISOR)
    assert paired and "sweep" not in cfg
    assert cfg["tensor"]["timescales"]["P_230"] == [pytest.approx(TAU_230 / DIVISOR), 5.0]
    other = gio.resolve(_config(['sweep.elements=["P_134","P_234"]', "sweep.tau=[3.0, 8.0]"]))
    cfg, paired = script.sensitivity_plan(_config(), other, DIVISOR)
    assert not paired and cfg["sweep"] == {"elements": ["P_230"], "tau": [TAU_230, pytest.approx(TAU_230 / DIVISOR)]}


def test_plots_reexports_the_analysis_it_draws():
    """The names moved to ghz_jax.analysis are still reachable from ghz_jax.plots, as the same objects."""
    for name in ("PAPER", "Analysis", "analyse", "alpha_last_gyr", "default_pairing", "geometry_of",
                 "merge_sweeps", "spanning_by_point", "sweep_taus_myr", "tau_of", "trend"):
        assert getattr(figures, name) is getattr(analysis, name), name
    assert callable(figures.write_paper_figures) and callable(figures.write_census_figures)


# ----------------------------------------------------------------------------- numbers joined over calls
@pytest.fixture(scope="module")
def sweep_numbers(tiny, script, tmp_path_factory):
    """The numbers of a call with the sweep and the sensitivity files and no main ensemble."""
    out = tmp_path_factory.mktemp("no_main")
    code = script.main(["--stages", "", "--sweep-results", str(tiny["sweep"]), "--sensitivity-results",
                        str(tiny["sensitivity"]), "--out", str(out), "--figures-dir", "",
                        "--numbers", str(out / "numbers.json")])
    assert code == 0
    assert not (out / "figures").exists(), "no figures without a main ensemble"
    return json.loads((out / "numbers.json").read_text())


def _batch(nb: dict, points: slice, wall: float) -> dict:
    """``nb`` with only some of its sweep points, as a call that ran only those would give."""
    part = copy.deepcopy(nb)
    part["sweep"]["points"] = part["sweep"]["points"][points]
    part["sweep"]["setting"].update(points=len(part["sweep"]["points"]), wall_s=wall)
    return part


def test_numbers_without_a_main_ensemble_hold_the_other_stages(sweep_numbers):
    assert sweep_numbers["main"] is None
    assert [p["tau_col_myr"] for p in sweep_numbers["sweep"]["points"]] == TAUS_COL
    ids = {r["id"] for r in sweep_numbers["table_rows"]}
    assert {"7", "alt-τ7", "alt-τ11", "alt-τ16"} <= ids and not {"2a", "5c+6a"} & ids


def test_sweep_batches_joined_over_calls_give_the_rows_of_one_call(script, sweep_numbers):
    first = script.merge_numbers(None, {**_batch(sweep_numbers, slice(0, 1), 10.0), "sensitivity": None})
    joined = script.merge_numbers(first, _batch(sweep_numbers, slice(1, 3), 20.0))
    assert joined["table_rows"] == script.table_rows(sweep_numbers)
    sw = joined["sweep"]
    assert sw["setting"]["points"] == 3 and sw["setting"]["wall_s"] == 30.0
    assert [b["taus"] for b in sw["batches"]] == [[7.0], [11.0, 16.0]]
    # a later batch at a swept τ replaces that point (and its batch's share of the time)
    again = _batch(sweep_numbers, slice(0, 1), 5.0)
    again["sweep"]["points"][0]["v_over_v0_now"]["mean"] = 0.123
    redone = script.merge_numbers(joined, again)
    assert [p["tau_col_myr"] for p in redone["sweep"]["points"]] == TAUS_COL
    assert redone["sweep"]["points"][0]["v_over_v0_now"]["mean"] == 0.123
    assert [b["taus"] for b in redone["sweep"]["batches"]] == [[11.0, 16.0], [7.0]]
    assert redone["sweep"]["setting"]["wall_s"] == 25.0


def test_sweeps_of_other_settings_are_not_joined(script, sweep_numbers):
    other = copy.deepcopy(sweep_numbers)
    other["sweep"]["setting"]["cells_per_kpc"] = 25.0
    with pytest.raises(ValueError, match="cells_per_kpc"):
        script.merge_numbers(sweep_numbers, other)


def test_readings_table_is_made_from_the_store(sweep_numbers, tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "experiments"))
    spec = importlib.util.spec_from_file_location("waiting_readings", ROOT / "experiments" / "waiting_readings.py")
    wr = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(wr)
    nb = tmp_path / "numbers.json"
    nb.write_text(json.dumps(_batch(sweep_numbers, slice(0, 2), 10.0)))
    md = tmp_path / "R.md"
    md.write_text(f"{wr.BEGIN} (x) -->\nSTALE\n{wr.END}\n")
    store = tmp_path / "store"
    args = ["--stages", "", "--store", str(store), "--out", str(tmp_path / "out"), "--update-md", str(md)]
    assert wr.main([*args, "--add", f"gamma={nb}"]) == 0
    assert wr.main([*args, "--add", f"gamma={nb}"]) == 0  # joining the same numbers again changes nothing
    stored = json.loads((store / "gamma.json").read_text())
    assert [p["tau_col_myr"] for p in stored["sweep"]["points"]] == TAUS_COL[:2]
    text = md.read_text()
    assert "STALE" not in text and "- `memoryless`: nothing run" in text
    row = next(line for line in text.splitlines() if line.startswith("| alt-τ11 |"))
    assert row.count("not run") == 2 and "V/V0 =" in row.split("|")[-2]
    with pytest.raises(SystemExit, match="--add"):
        wr.main([*args, "--add", f"lazy={nb}"])

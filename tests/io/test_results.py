"""The results file (ghz_jax.io, docs/model.md §12.2): a labelled xarray Dataset on plain HDF5;
layout, round trip, atomic writes, the first format."""

import json
import tomllib

import h5py
import numpy as np
import pytest
import xarray as xr

import ghz_jax as gj
from ghz_jax import io as gio
from ghz_jax import io as config
from ghz_jax.model import INERT
from ghz_jax.ensemble import Ensemble, versions


@pytest.fixture(scope="module")
def resolved():
    """A 2-point sweep of P_134 on the 40 x 40 box of 2 cells/kpc, 3 runs from run id 5."""
    return config.resolve(config.apply_overrides({}, [
        "grid.cells_per_kpc=2", "time.t_now=20", "run.runs=3", "run.first_run=5",
        "run.snapshot_epochs=[0, 20]", "sweep.elements=['P_134']", "sweep.tau=[5e7, 1e8]",
    ]))


@pytest.fixture(scope="module")
def ensemble(resolved):
    """A synthetic ensemble of that configuration (no simulation)."""
    active = resolved.galaxy.geometry.active
    V0 = resolved.galaxy.geometry.V0
    rng = np.random.default_rng(1)
    census = rng.multinomial(V0, [0.4, 0.3, 0.2, 0.1], size=(2, 3, 21)).astype(np.int32)
    lattice = np.where(active, rng.integers(0, 4, (2, 3, 40, 40)), INERT).astype(np.uint8)
    tc_age = np.where(lattice == 3, rng.integers(0, 20, lattice.shape), -1).astype(np.int16)
    snapshots = {0: {"lattice": lattice, "tc_age": tc_age}, 20: {"lattice": lattice[..., ::-1], "tc_age": tc_age}}
    metadata = {"seed": 0, "versions": versions(), "wall_s": 1.5, "points": 2, "runs": 3, "first_run": 5}
    return Ensemble(census, snapshots, V0, resolved.config, metadata)


@pytest.fixture(scope="module")
def results(ensemble, tmp_path_factory):
    return gio.save_results(ensemble, tmp_path_factory.mktemp("results") / "r.h5")


def assert_same_ensemble(back, ens):
    assert back.census.dtype == np.int32
    np.testing.assert_array_equal(back.census, ens.census)
    assert list(back.snapshots) == sorted(ens.snapshots)
    for epoch, snap in ens.snapshots.items():
        assert set(back.snapshots[epoch]) == set(snap)
        for name, arr in snap.items():
            assert back.snapshots[epoch][name].dtype == arr.dtype
            np.testing.assert_array_equal(back.snapshots[epoch][name], arr)
    assert back.V0 == ens.V0
    assert back.config == ens.config
    assert {k: back.metadata[k] for k in ens.metadata} == ens.metadata
    np.testing.assert_array_equal(back.v_over_v0, ens.v_over_v0)


def test_round_trip_is_exact(ensemble, results):
    assert_same_ensemble(gio.load_results(results), ensemble)


def test_a_file_from_before_a_key_existed_reads_with_its_default(ensemble, results, tmp_path):
    """A file written before ``grid.beyond_ghz`` and ``weights.outside_ghz`` existed (its
    configuration lacks them) reads as that version ran, with them at their defaults, so its
    sweep merges with a newer file's (docs/model.md §12.2)."""
    from ghz_jax.analysis import merge_sweeps

    old = tmp_path / "old.h5"
    old.write_bytes(results.read_bytes())
    with h5py.File(old, "r+") as f:
        cfg = json.loads(f.attrs["config_json"])
        del cfg["grid"]["beyond_ghz"], cfg["grid"]["disk_outer_kpc"], cfg["weights"]["outside_ghz"]
        f.attrs["config_json"] = json.dumps(cfg)
    back = gio.load_results(old)
    assert back.config == ensemble.config
    assert back.config["grid"]["beyond_ghz"] is False and back.config["weights"]["outside_ghz"] == 0.0
    merged = merge_sweeps([back, gio.load_results(results)])
    assert merged.census.shape[0] == 4


def test_xarray_opens_a_labelled_dataset(ensemble, resolved, results):
    geometry = resolved.galaxy.geometry
    with xr.open_dataset(results, engine="h5netcdf") as ds:
        assert dict(ds.sizes) == {"point": 2, "run": 3, "t": 21, "state": 4, "epoch": 2, "y": 40, "x": 40}
        assert ds["census"].dims == ("point", "run", "t", "state") and ds["census"].dtype == np.int32
        assert ds["v_over_v0"].dims == ("point", "run", "t")
        assert ds["lattice"].dims == ("point", "run", "epoch", "y", "x") and ds["lattice"].dtype == np.uint8
        assert ds["tc_age"].dims == ds["lattice"].dims
        assert ds["active"].dims == ("y", "x")
        # Coordinates: time in Myr with the disk age on it, states, epochs, run ids, kpc.
        np.testing.assert_array_equal(ds["t"], np.arange(21))
        assert ds["t"].attrs["units"] == "Myr" and ds["disk_age_gyr"].dims == ("t",)
        np.testing.assert_allclose(ds["disk_age_gyr"][[0, -1]], [3.1, 3.12])
        assert list(ds["state"].values) == ["no life", "simple life", "complex life", "TC"]
        np.testing.assert_array_equal(ds["epoch"], [0, 20])
        np.testing.assert_array_equal(ds["run"], [5, 6, 7])
        assert ds["x"].attrs["units"] == ds["y"].attrs["units"] == "kpc"
        np.testing.assert_allclose(np.diff(ds["x"]), geometry.cell_kpc)
        np.testing.assert_allclose(np.hypot(ds["x"].values[None, :], ds["y"].values[:, None]),
                                   geometry.radius_kpc)
        np.testing.assert_array_equal(ds["active"], geometry.active)
        # Per-point timescales: the swept element, and every other element unchanged.
        np.testing.assert_array_equal(ds["tau_P_134"], [5e7, 1e8])
        assert ds["tau_P_134"].dims == ("point",) and ds["tau_P_134"].attrs["units"] == "yr"
        np.testing.assert_array_equal(ds["dtau_P_134"], [1e7, 1e7])
        np.testing.assert_array_equal(ds["tau_P_234"], [1.1e8, 1.1e8])
        assert list(ds["label"].values) == gio.point_labels(resolved.config, 2)
        # Selection by label, the point of the exercise.
        np.testing.assert_array_equal(
            ds["census"].sel(state="TC", run=6).isel(point=1), ensemble.census[1, 1, :, 3])
        np.testing.assert_array_equal(
            ds["lattice"].sel(epoch=20).isel(point=0, run=2), ensemble.snapshots[20]["lattice"][0, 2])
        # CF attributes.
        numeric = [v for v in ds.variables.values() if v.dtype.kind in "iuf"]
        assert len(numeric) >= 20
        assert all(v.attrs.get("units") and v.attrs.get("long_name") for v in numeric)
        assert ds["census"].attrs["units"] == "1" and ds["tc_age"].attrs["units"] == "Myr"
        lat = ds["lattice"].attrs
        np.testing.assert_array_equal(lat["flag_values"], [0, 1, 2, 3, 4])
        assert lat["flag_meanings"].split() == [
            "no_life", "simple_life", "complex_life", "technological_civilization", "inert"]
        # xarray's default decoding masks the -1 fill of tc_age.
        age, first = ds["tc_age"].isel(epoch=0).values, ensemble.snapshots[0]
        assert np.isnan(age[first["lattice"] != 3]).all()
        np.testing.assert_array_equal(age[first["lattice"] == 3], first["tc_age"][first["lattice"] == 3])
        assert ds.attrs["format"] == "ghz_jax-results-2" and ds.attrs["Conventions"] == "CF-1.8"
        assert "arXiv:1206.3467" in ds.attrs["references"]
        assert ds.attrs["title"] and ds.attrs["source"].startswith("ghz_jax")


def test_to_xarray_is_the_file(ensemble, results):
    opened = gj.open_results(results)
    with opened:
        labels = gio.point_labels(ensemble.config, 2)
        built = ensemble.to_xarray(labels)
        # The save adds its time stamp and the configuration as documented TOML.
        assert built.attrs["config_toml"] == ""
        built.attrs.update({a: opened.attrs[a] for a in ("created_utc", "config_toml")})
        xr.testing.assert_identical(built, opened)
        xr.testing.assert_identical(gio.load_results(results).to_xarray(labels), opened)
        assert "label" not in ensemble.to_xarray().coords
        assert opened["tc_age"].dtype == np.int16 and opened["tc_age"].attrs["_FillValue"] == -1


def test_file_is_plain_hdf5(ensemble, results):
    with h5py.File(results, "r") as f:
        assert f.attrs["format"] == "ghz_jax-results-2"
        assert f["census"].shape == (2, 3, 21, 4) and f["census"].dtype == np.int32
        np.testing.assert_array_equal(f["census"][...], ensemble.census)
        np.testing.assert_array_equal(f["census"][...].sum(-1), ensemble.V0)
        np.testing.assert_array_equal(f["v_over_v0"][...], f["census"][..., 3] / f.attrs["V0"])
        np.testing.assert_array_equal(f["t"][...], np.arange(21))
        assert f["active"][...].sum() == f.attrs["V0"]
        lat = f["lattice"]
        assert lat.compression == "gzip" and lat.chunks == (1, 1, 1, 40, 40)
        np.testing.assert_array_equal(lat[:, :, 1], ensemble.snapshots[20]["lattice"])
        assert f["tc_age"].dtype == np.int16 and f["census"].compression == "gzip"
        # Snapshots at level 1 without shuffle (fast to write), time series at 4 with it.
        assert [(f[v].compression_opts, f[v].shuffle) for v in ("lattice", "tc_age", "census")] == [
            (1, False), (1, False), (4, True)]
        # The configuration and provenance, readable without ghz_jax.
        assert tomllib.loads(f.attrs["config_toml"]) == ensemble.config
        assert json.loads(f.attrs["config_json"]) == ensemble.config
        assert f.attrs["seed"] == 0 and f.attrs["V0"] == ensemble.V0
        assert np.ndim(f.attrs["seed"]) == np.ndim(f.attrs["V0"]) == 0  # scalars, as before
        stored = json.loads(f.attrs["versions_json"])
        assert stored["jax"] == versions()["jax"]
        # The CPU, whose vector extensions XLA compiles for (docs/model.md §11).
        assert stored["cpu"] == versions()["cpu"] and stored["cpu"].strip()
        assert json.loads(f.attrs["metadata_json"])["wall_s"] == 1.5
        assert f.attrs["created_utc"].endswith("+00:00")


def test_explicit_config_toml_is_stored_verbatim(ensemble, tmp_path):
    text = config.to_toml(ensemble.config, header="made by a test")
    path = gio.save_results(ensemble, tmp_path / "r.h5", text)
    with h5py.File(path, "r") as f:
        assert f.attrs["config_toml"] == text
    assert gio.load_results(path).metadata["config_toml"] == text


def test_ensemble_without_snapshots_or_config(tmp_path, resolved):
    # From a configuration, no snapshot epochs: the snapshot arrays are there, with no epochs.
    cfg = json.loads(json.dumps(resolved.config))
    cfg["run"]["snapshot_epochs"] = []
    census = np.full((2, 3, 21, 4), [resolved.galaxy.geometry.V0, 0, 0, 0], np.int32)
    ens = Ensemble(census, {}, resolved.galaxy.geometry.V0, cfg, {"seed": 3})
    back = gio.load_results(gio.save_results(ens, tmp_path / "a.h5"))
    assert_same_ensemble(back, ens)
    with gj.open_results(tmp_path / "a.h5") as ds:
        assert ds.sizes["epoch"] == 0 and ds["lattice"].shape == (2, 3, 0, 40, 40)
    # From simulate() without a configuration: no geometry, no timescales, no lattice.
    bare = Ensemble(census[:1, :1], {}, 7, {}, {"seed": 3})
    back = gio.load_results(gio.save_results(bare, tmp_path / "b.h5"))
    assert_same_ensemble(back, bare)
    with gj.open_results(tmp_path / "b.h5") as ds:
        assert "lattice" not in ds and "x" not in ds.coords and "tau_P_134" not in ds.coords
        assert list(ds["label"].values) == gio.point_labels({}, 1)


@pytest.mark.parametrize("existing", [False, True])
def test_failed_save_leaves_no_partial_file(ensemble, tmp_path, monkeypatch, existing):
    path = tmp_path / "r.h5"
    if existing:
        path.write_bytes(b"previous results")
    real = h5py.Group.create_dataset
    calls = []

    def failing(self, *args, **kwargs):
        calls.append(kwargs.get("name") or args[0])
        if len(calls) == 6:
            raise OSError("disk full (simulated)")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(OSError, match="disk full"):
        gio.save_results(ensemble, path)
    assert len(calls) == 6  # it failed midway, after writing some datasets
    assert not (tmp_path / "r.h5.tmp").exists()
    assert path.read_bytes() == b"previous results" if existing else not path.exists()


def _write_format_1(ens: Ensemble, path) -> None:
    """A file as ghz_jax wrote it before the labelled layout (format "ghz_jax-results-1")."""
    with h5py.File(path, "w") as f:
        f.attrs.update(format="ghz_jax-results-1", config_toml=config.to_toml(ens.config),
                       config_json=json.dumps(ens.config), seed=0, V0=ens.V0,
                       versions_json=json.dumps(versions()), metadata_json=json.dumps(ens.metadata),
                       created_utc="2025-01-01T00:00:00+00:00")
        f["census"] = ens.census
        f["v_over_v0"] = ens.v_over_v0
        for epoch, snap in ens.snapshots.items():
            g = f.create_group(f"snapshots/t{epoch}")
            g.attrs["t_step"] = epoch
            g["lattice"], g["tc_age"] = snap["lattice"], snap["tc_age"]


def test_first_format_still_loads(ensemble, tmp_path):
    old = tmp_path / "old.h5"
    _write_format_1(ensemble, old)
    back = gio.load_results(old)
    assert_same_ensemble(back, ensemble)
    assert back.metadata["created_utc"] == "2025-01-01T00:00:00+00:00"
    with gj.open_results(old) as ds:  # converted in memory
        assert ds.attrs["format"] == "ghz_jax-results-2" and ds["lattice"].dims[2] == "epoch"
    # Saving it again writes the labelled layout, with a new time stamp.
    again = gio.save_results(back, tmp_path / "new.h5")
    assert_same_ensemble(gio.load_results(again), ensemble)
    assert gio.load_results(again).metadata["created_utc"] != "2025-01-01T00:00:00+00:00"


def test_load_rejects_other_files(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    for read in gio.load_results, gj.open_results:
        with pytest.raises(ValueError, match="notes.h5: not a ghz_jax results file \\(not an HDF5 file\\)"):
            read(text)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    for read in gio.load_results, gj.open_results:
        with pytest.raises(ValueError, match="other.h5: not a ghz_jax results file \\(format attribute None"):
            read(other)
    future = tmp_path / "future.h5"
    with h5py.File(future, "w") as f:
        f.attrs["format"] = "ghz_jax-results-9"
    with pytest.raises(ValueError, match="future.h5: .*'ghz_jax-results-9', expected 'ghz_jax-results-2'"):
        gio.load_results(future)
    with pytest.raises(FileNotFoundError):
        gio.load_results(tmp_path / "missing.h5")


def test_figures_of_a_sweep(ensemble, tmp_path):
    from ghz_jax import plots as plotting

    paths = plotting.write_census_figures(ensemble, tmp_path / "figs")
    assert sorted(p.name for p in paths) == sorted(
        f"{n}.{e}" for n in ("census_point0", "census_point1", "v_over_v0") for e in ("png", "pdf"))
    assert all(p.stat().st_size > 1000 for p in paths)
    ax = plotting.plot_v_over_v0(ensemble, last_gyr=0.01)
    assert ax.get_xlim() == pytest.approx((3.1 + 0.01, 3.1 + 0.02))
    labels = gio.point_labels(ensemble.config, 2)
    assert [t.get_text() for t in ax.get_legend().get_texts()] == labels
    assert "2 cells/kpc" in ax.get_title() and "3 runs" in ax.get_title()
    assert ax.get_xlabel().startswith("thin-disk age [Gyr]")
    ax = plotting.plot_census(ensemble, point=1, t_offset_gyr=0.0)
    assert ax.get_xlim() == pytest.approx((0.0, 0.02))
    assert len(ax.get_legend().get_texts()) == 4 and ax.get_ylabel().startswith("cells in state")
    assert labels[1] in ax.get_title()

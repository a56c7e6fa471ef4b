"""The HDF5 results file (ghz_jax.results): layout, round trip, atomic writes."""

import json
import tomllib

import h5py
import numpy as np
import pytest

from ghz_jax import io as gio
from ghz_jax import io as config
from ghz_jax.model import INERT
from ghz_jax.ensemble import Ensemble, versions


@pytest.fixture(scope="module")
def ensemble():
    """A synthetic 2-point, 3-run ensemble on the 40 x 40 box of 2 cells/kpc (no simulation)."""
    cfg = config.resolve(config.apply_overrides({}, [
        "grid.cells_per_kpc=2", "time.t_now=20", "run.runs=3", "run.snapshot_epochs=[0, 20]",
        "sweep.elements=['P_134']", "sweep.tau=[5e7, 1e8]",
    ]))
    active = cfg.galaxy.geometry.active
    V0 = cfg.galaxy.geometry.V0
    rng = np.random.default_rng(1)
    census = rng.multinomial(V0, [0.4, 0.3, 0.2, 0.1], size=(2, 3, 21)).astype(np.int32)
    lattice = np.where(active, rng.integers(0, 4, (2, 3, 40, 40)), INERT).astype(np.uint8)
    tc_age = np.where(lattice == 3, rng.integers(0, 20, lattice.shape), -1).astype(np.int16)
    snapshots = {0: {"lattice": lattice, "tc_age": tc_age}, 20: {"lattice": lattice[..., ::-1], "tc_age": tc_age}}
    metadata = {"seed": 0, "versions": versions(), "wall_s": 1.5, "points": 2, "runs": 3}
    return Ensemble(census, snapshots, V0, cfg.config, metadata)


def test_round_trip_is_exact(ensemble, tmp_path):
    path = gio.save_results(ensemble, tmp_path / "r.h5")
    back = gio.load_results(path)
    assert back.census.dtype == np.int32
    np.testing.assert_array_equal(back.census, ensemble.census)
    assert list(back.snapshots) == [0, 20]
    for epoch, snap in ensemble.snapshots.items():
        for name, arr in snap.items():
            assert back.snapshots[epoch][name].dtype == arr.dtype
            np.testing.assert_array_equal(back.snapshots[epoch][name], arr)
    assert back.V0 == ensemble.V0
    assert back.config == ensemble.config
    assert {k: back.metadata[k] for k in ensemble.metadata} == ensemble.metadata
    np.testing.assert_array_equal(back.v_over_v0, ensemble.v_over_v0)


def test_file_is_self_describing_with_plain_h5py(ensemble, tmp_path):
    path = gio.save_results(ensemble, tmp_path / "r.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "ghz_jax-results-1"
        assert f["census"].shape == (2, 3, 21, 4) and f["census"].dtype == np.int32
        np.testing.assert_array_equal(f["census"][...].sum(-1), ensemble.V0)
        assert f["v_over_v0"].dtype == np.float64
        np.testing.assert_array_equal(f["v_over_v0"][...], f["census"][..., 3] / f.attrs["V0"])
        np.testing.assert_array_equal(f["t_step"][...], np.arange(21))
        np.testing.assert_allclose(f["disk_age_gyr"][[0, -1]], [3.1, 3.12])
        assert f["active"][...].sum() == f.attrs["V0"]
        lat = f["snapshots/t20/lattice"]
        assert lat.compression == "gzip" and lat.chunks == (1, 1, 40, 40)
        assert f["snapshots/t20"].attrs["t_step"] == 20
        # The configuration and provenance, readable without ghz_jax.
        assert tomllib.loads(f.attrs["config_toml"]) == ensemble.config
        assert json.loads(f.attrs["config_json"]) == ensemble.config
        assert f.attrs["seed"] == 0
        assert json.loads(f.attrs["versions_json"])["jax"] == versions()["jax"]
        assert f.attrs["created_utc"].endswith("+00:00")
        described = []
        f.visititems(lambda name, obj: described.append(
            isinstance(obj, h5py.Group) or bool(obj.attrs.get("description"))))
        assert all(described) and len(described) >= 12


def test_explicit_config_toml_is_stored_verbatim(ensemble, tmp_path):
    text = config.to_toml(ensemble.config, header="made by a test")
    with h5py.File(gio.save_results(ensemble, tmp_path / "r.h5", text), "r") as f:
        assert f.attrs["config_toml"] == text


@pytest.mark.parametrize("existing", [False, True])
def test_failed_save_leaves_no_partial_file(ensemble, tmp_path, monkeypatch, existing):
    path = tmp_path / "r.h5"
    if existing:
        path.write_bytes(b"previous results")
    real = h5py.Group.create_dataset
    calls = []

    def failing(self, *args, **kwargs):
        calls.append(args[0])
        if len(calls) == 4:
            raise OSError("disk full (simulated)")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(OSError, match="disk full"):
        gio.save_results(ensemble, path)
    assert len(calls) == 4  # it failed midway, after writing some datasets
    assert not (tmp_path / "r.h5.tmp").exists()
    assert path.read_bytes() == b"previous results" if existing else not path.exists()


def test_load_rejects_other_files(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(ValueError, match="not a ghz_jax results file \\(not an HDF5 file\\)"):
        gio.load_results(text)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(ValueError, match="not a ghz_jax results file \\(format attribute None"):
        gio.load_results(other)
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
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "τ(P_134) = 5e+07 yr", "τ(P_134) = 1e+08 yr"]
    assert "2 cells/kpc" in ax.get_title() and "3 runs" in ax.get_title()
    assert ax.get_xlabel().startswith("thin-disk age [Gyr]")
    ax = plotting.plot_census(ensemble, point=1, t_offset_gyr=0.0)
    assert ax.get_xlim() == pytest.approx((0.0, 0.02))
    assert len(ax.get_legend().get_texts()) == 4 and ax.get_ylabel().startswith("cells in state")
    assert "τ(P_134) = 1e+08 yr" in ax.get_title()

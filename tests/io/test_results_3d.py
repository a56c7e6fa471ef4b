"""The results file of a 3-D slab (ghz_jax.io, docs/model.md §12.2, §17): snapshots on
``(point, run, epoch, z, y, x)`` with a ``z`` coordinate in kpc, the masks on ``(y, x)``, chunks of
one (point, run, epoch) slab, an exact round trip, merging, and the plane left as it was."""

import json

import h5py
import numpy as np
import pytest
import xarray as xr

import ghz_jax as gj
from ghz_jax import io as gio
from ghz_jax.ensemble import Ensemble
from helpers import assert_same_ensemble

EPOCHS = [0, 15, 30]
# Timescales in Myr so that every state is present after 30 steps.
TINY_SLAB = [
    "grid.cells_per_kpc=3", "grid.layers=3", "time.t_now=30", "run.runs=2", "run.chunk_steps=15",
    f"run.snapshot_epochs={EPOCHS}", 'tensor.unit="Myr"', "output.progress=false",
    "tensor.timescales.P_010=[8.0, 4.0]", "tensor.timescales.P_120=[8.0, 4.0]",
    "tensor.timescales.P_230=[6.0, 3.0]", "tensor.timescales.P_134=[4.0, 1.0]",
    "tensor.timescales.P_234=[4.0, 1.0]", "tensor.timescales.P_310=[25.0, 5.0]",
]


@pytest.fixture(scope="module")
def resolved():
    """R = 3 cells/kpc, 3 layers, 30 steps, 2 runs."""
    return gio.resolve(gio.apply_overrides(gio.default_config("quick"), TINY_SLAB))


@pytest.fixture(scope="module")
def ensemble(resolved):
    return gj.simulate(resolved.galaxy, resolved.tensor, resolved.resets, resolved.spec,
                       config=resolved.config, progress=False)


@pytest.fixture(scope="module")
def results(ensemble, tmp_path_factory):
    return gio.save_results(ensemble, tmp_path_factory.mktemp("slab") / "r.h5")


def test_the_slab_ensemble_has_3d_snapshots(ensemble, resolved):
    geo = resolved.galaxy.geometry
    assert ensemble.layers == 3 and geo.shape == (3, 60, 60)
    for snap in ensemble.snapshots.values():
        assert snap["lattice"].shape == snap["tc_age"].shape == (1, 2, 3, 60, 60)
    assert set(np.unique(ensemble.snapshots[30]["lattice"])) == {0, 1, 2, 3, 4}


def test_round_trip_is_exact(ensemble, results):
    back = gio.load_results(results)
    assert_same_ensemble(back, ensemble)
    assert back.config == ensemble.config and back.V0 == ensemble.V0 and back.layers == 3
    assert back.snapshots[30]["tc_age"].dtype == ensemble.snapshots[30]["tc_age"].dtype


def test_dims_coordinates_and_attributes(ensemble, resolved, results):
    geo = resolved.galaxy.geometry
    with gj.open_results(results) as ds:
        assert dict(ds.sizes) == {"point": 1, "run": 2, "t": 31, "state": 4, "epoch": 3,
                                  "z": 3, "y": 60, "x": 60}
        assert ds["lattice"].dims == ds["tc_age"].dims == ("point", "run", "epoch", "z", "y", "x")
        assert ds["active"].dims == ("y", "x")
        np.testing.assert_array_equal(ds["active"], geo.plane_ghz)
        assert "every layer" in ds["active"].attrs["comment"]
        assert int(ds["active"].sum()) * 3 == ds.attrs["V0"] == geo.V0
        np.testing.assert_array_equal(ds["z"], geo.height_kpc)
        z = ds["z"].attrs
        assert (z["units"], z["axis"], z["positive"]) == ("kpc", "Z", "up") and z["long_name"]
        np.testing.assert_allclose(ds["z"], [-1 / 3, 0, 1 / 3], atol=1e-15)
        np.testing.assert_array_equal(ds["lattice"].sel(epoch=15).isel(point=0, run=1, z=2),
                                      ensemble.snapshots[15]["lattice"][0, 1, 2])
        assert ds["lattice"].attrs["comment"].startswith("Layer z, row y, column x")


def test_chunks_are_one_point_run_epoch_slab(results):
    with h5py.File(results, "r") as f:
        for name in ("lattice", "tc_age"):
            assert f[name].chunks == (1, 1, 1, 3, 60, 60) and f[name].compression == "gzip"
        assert f["active"].shape == (60, 60)


def test_to_xarray_is_the_file(ensemble, results):
    with gj.open_results(results) as opened:
        built = ensemble.to_xarray(gio.point_labels(ensemble.config, 1))
        built.attrs.update({a: opened.attrs[a] for a in ("created_utc", "config_toml")})
        xr.testing.assert_identical(built, opened)


def test_without_a_configuration_the_layers_come_from_the_snapshots(ensemble, tmp_path):
    """As from simulate() called without a configuration: no coordinates, the GHZ from the
    first snapshot's non-inert cells, the layers from its shape."""
    bare = Ensemble(ensemble.census, ensemble.snapshots, ensemble.V0, {}, {"seed": 1})
    assert bare.layers == 3
    back = gio.load_results(gio.save_results(bare, tmp_path / "bare.h5"))
    assert_same_ensemble(back, bare)
    with gj.open_results(tmp_path / "bare.h5") as ds:
        assert ds["lattice"].dims[3:] == ("z", "y", "x") and "z" not in ds.coords
        np.testing.assert_array_equal(ds["active"], ensemble.snapshots[0]["lattice"][0, 0, 0] != 4)


def test_no_snapshot_epochs_leaves_an_empty_slab(ensemble, resolved, tmp_path):
    cfg = json.loads(json.dumps(resolved.config))
    cfg["run"]["snapshot_epochs"] = []
    ens = Ensemble(ensemble.census, {}, ensemble.V0, cfg, {"seed": 1})
    assert ens.layers == 3
    with gj.open_results(gio.save_results(ens, tmp_path / "empty.h5")) as ds:
        assert ds["lattice"].shape == (1, 2, 0, 3, 60, 60) and ds["tc_age"].dims[3] == "z"


def test_merge_of_two_blocks_of_runs_is_the_whole(ensemble, tmp_path):
    paths = []
    for first in (0, 1):
        cfg = json.loads(json.dumps(ensemble.config))
        cfg["run"].update(first_run=first, runs=1)
        snaps = {e: {k: v[:, first:first + 1] for k, v in d.items()} for e, d in ensemble.snapshots.items()}
        part = Ensemble(ensemble.census[:, first:first + 1], snaps, ensemble.V0, cfg, dict(ensemble.metadata))
        paths.append(gio.save_results(part, tmp_path / f"part{first}.h5"))
    merged = gio.merge_results(paths[::-1])
    assert_same_ensemble(merged, ensemble)
    assert merged.config == ensemble.config and merged.layers == 3


def test_the_plane_has_no_z(tmp_path):
    """A 2-D ensemble keeps its ``(point, run, epoch, y, x)`` layout and no ``z``."""
    geo = gj.Geometry(cells_per_kpc=1)
    lat = np.where(geo.active, 1, 4).astype(np.uint8)[None, None]
    snaps = {0: {"lattice": lat, "tc_age": np.full(lat.shape, -1, np.int16)}}
    census = np.tile(np.array([0, geo.V0, 0, 0], np.int32), (1, 1, 2, 1))
    ens = Ensemble(census, snaps, geo.V0, {"grid": {"cells_per_kpc": 1.0}}, {"seed": 0})
    assert ens.layers == 0
    with gj.open_results(gio.save_results(ens, tmp_path / "plane.h5")) as ds:
        assert "z" not in ds.dims and ds["lattice"].dims == ("point", "run", "epoch", "y", "x")
        assert "every layer" not in ds["active"].attrs["comment"]

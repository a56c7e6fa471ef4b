"""The cluster catalogue (ghz_jax.analysis.cluster_catalogue, `ghz-jax catalogue`) against
:func:`~ghz_jax.analysis.analyse_clusters` on single snapshots (docs/model.md §6)."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from ghz_jax import analysis, cli
from ghz_jax import io as gio
from ghz_jax.ensemble import Ensemble
from ghz_jax.model import INERT

EPOCHS = [0, 10, 20]
POINTS, RUNS, FIRST_RUN = 2, 3, 5


@pytest.fixture(scope="module")
def ensemble():
    """A synthetic ensemble on the 40 x 40 box of 2 cells/kpc (no simulation); epoch 0 has no TC."""
    resolved = gio.resolve(gio.apply_overrides({}, [
        "grid.cells_per_kpc=2", "time.t_now=20", f"run.runs={RUNS}", f"run.first_run={FIRST_RUN}",
        f"run.snapshot_epochs={EPOCHS}", "sweep.elements=['P_134']", "sweep.tau=[5e7, 1e8]",
    ]))
    geo = resolved.galaxy.geometry
    rng = np.random.default_rng(4)
    snaps = {}
    for ep in EPOCHS:
        lat = np.where(geo.active, rng.choice(4, (POINTS, RUNS, geo.n, geo.n), p=[0.3, 0.2, 0.2, 0.3]), INERT)
        if ep == 0:
            lat[lat == 3] = 1
        lat = lat.astype(np.uint8)
        snaps[ep] = {"lattice": lat, "tc_age": np.where(lat == 3, 1, -1).astype(np.int16)}
    census = np.zeros((POINTS, RUNS, 21, 4), np.int32)
    census[..., 0] = geo.V0
    return Ensemble(census, snaps, geo.V0, resolved.config, {"seed": 0})


def _direct(ens: Ensemble, epoch: int, point: int, run: int, connectivity: int = 8):
    geo = analysis.geometry_of(ens)
    lat = ens.snapshots[epoch]["lattice"][point, run]
    return analysis.analyse_clusters(lat, geo.active, geo.cell_kpc, geo.r_inner_kpc, geo.r_outer_kpc,
                                     connectivity=connectivity), lat, geo


@pytest.mark.parametrize("connectivity", [8, 4])
def test_catalogue_equals_analyse_clusters_on_each_snapshot(ensemble, connectivity):
    cat = analysis.cluster_catalogue(ensemble, connectivity=connectivity)
    assert cat.attrs["connectivity"] == connectivity
    n_total = 0
    for ep in EPOCHS:
        for p in range(POINTS):
            for r in range(RUNS):
                clusters, lat, geo = _direct(ensemble, ep, p, r, connectivity)
                rows = cat.where((cat.epoch == ep) & (cat.point == p) & (cat.run == FIRST_RUN + r), drop=True)
                table = analysis.cluster_table(clusters)
                assert rows.sizes["cluster"] == len(clusters)
                n_total += len(clusters)
                if not clusters:
                    continue
                np.testing.assert_array_equal(rows.label, [c.label for c in clusters])
                np.testing.assert_array_equal(rows.mass, table["mass"])
                for name in ("filling", "lengthscale_kpc", "radial_span_kpc"):
                    np.testing.assert_allclose(rows[name], table[name], rtol=0, atol=0)
                np.testing.assert_array_equal(rows.spanning.astype(bool), table["spanning"])
                # The centroid is the mean of the cluster's cell centres.
                labels, _ = analysis.label_clusters((lat == 3) & geo.active, connectivity)
                c = (np.arange(geo.n) + 0.5 - geo.n / 2) * geo.cell_kpc
                for k, cl in enumerate(clusters):
                    iy, ix = np.nonzero(labels == cl.label)
                    assert rows.x_kpc.values[k] == pytest.approx(c[ix].mean(), abs=1e-12)
                    assert rows.y_kpc.values[k] == pytest.approx(c[iy].mean(), abs=1e-12)
    assert cat.sizes["cluster"] == n_total > 0
    assert not np.any(cat.epoch == 0)  # epoch 0 has no TC
    np.testing.assert_array_equal(cat.attrs["snapshot_epochs"], EPOCHS)


@pytest.mark.parametrize("point", range(POINTS))
def test_analysis_reads_its_columns_from_the_catalogue(ensemble, point):
    # What the figures and the reproduction table draw (Analysis.column) are the catalogue's
    # rows of that point and epoch, run by run.
    an = analysis.analyse(ensemble, point, epoch=20, n_boot=5, alpha_epochs=False)
    cat = analysis.cluster_catalogue(ensemble)
    rows = cat.where((cat.epoch == 20) & (cat.point == point), drop=True)
    for name in ("mass", "hull_area_kpc2", "filling", "lengthscale_kpc", "radial_span_kpc", "x_kpc",
                 "y_kpc", "spanning"):
        np.testing.assert_array_equal(an.catalogue[name].values, rows[name].values.astype(an.catalogue[name].dtype))
        np.testing.assert_array_equal(an.column(name), an.catalogue[name].values.astype(an.column(name).dtype))
    assert an.catalogue.attrs["n_points"] == 1
    for r in range(RUNS):
        mine = rows.where(rows.run == FIRST_RUN + r, drop=True)
        np.testing.assert_array_equal(an.column("mass", r), mine.mass.values.astype(np.int64))
        assert an.column("spanning", r).dtype == bool
        assert [c.mass for c in an.clusters[r]] == list(an.column("mass", r))


def test_figures_save_the_catalogue_they_drew(ensemble, tmp_path):
    from ghz_jax import plots

    an = analysis.analyse(ensemble, 1, epoch=20, n_boot=5, alpha_epochs=False)
    paths = plots.write_paper_figures(ensemble, tmp_path, analysis=an, dpi=30)
    assert paths[-1] == tmp_path / plots.CATALOGUE_FILE
    with xr.open_dataset(paths[-1], engine="h5netcdf") as ds:
        assert ds.attrs["format"] == analysis.CATALOGUE_FORMAT
        np.testing.assert_array_equal(ds.mass.values, an.column("mass"))
        np.testing.assert_array_equal(ds.filling.values, an.column("filling"))


def test_hull_area_is_the_polygon_area():
    square = analysis.Cluster(1, 4, np.array([[0, 0], [2, 0], [2, 3], [0, 3]], float), 1.0, 0, 0, 0, 0, False)
    assert analysis.hull_area_kpc2(square) == pytest.approx(6.0)
    segment = analysis.Cluster(1, 2, np.array([[0, 0], [1, 0]], float), 1.0, 1.0, 0, 0, 0, False)
    assert analysis.hull_area_kpc2(segment) == 0.0


def test_catalogue_command_writes_netcdf_with_units(ensemble, tmp_path, capsys):
    results = gio.save_results(ensemble, tmp_path / "r.h5")
    assert cli.main(["catalogue", str(results)]) == 0
    out = tmp_path / "r.clusters.nc"
    assert str(out) in capsys.readouterr().out
    cat = analysis.cluster_catalogue(ensemble)
    with xr.open_dataset(out, engine="h5netcdf") as ds:
        assert ds.attrs["format"] == analysis.CATALOGUE_FORMAT
        assert ds.sizes["cluster"] == cat.sizes["cluster"]
        for name in ("mass", "hull_area_kpc2", "filling", "lengthscale_kpc", "radial_span_kpc", "x_kpc", "y_kpc"):
            np.testing.assert_array_equal(ds[name].values, cat[name].values)
            assert ds[name].attrs["units"] and ds[name].attrs["long_name"]
        assert ds.hull_area_kpc2.attrs["units"] == "kpc2"
        for name in ("point", "run", "epoch", "disk_age_gyr"):
            np.testing.assert_array_equal(ds[name].values, cat[name].values)
    assert cli.main(["catalogue", str(results), "--out", str(tmp_path / "c4.nc"), "--connectivity", "4"]) == 0
    assert (tmp_path / "c4.nc").exists()


def test_catalogue_command_bad_input_exits_2_with_one_line(ensemble, tmp_path, capsys):
    foreign = tmp_path / "foreign.h5"
    foreign.write_text("not hdf5")
    for path in (tmp_path / "missing.h5", foreign):
        capsys.readouterr()
        assert cli.main(["catalogue", str(path), "--out", str(tmp_path / "c.nc")]) == cli.EXIT_ERROR
        err = capsys.readouterr().err
        assert err.startswith("ghz-jax: error: ") and err.count("\n") == 1
    bare = Ensemble(ensemble.census, {}, ensemble.V0, ensemble.config, {"seed": 0})
    results = gio.save_results(bare, tmp_path / "bare.h5")
    assert cli.main(["catalogue", str(results)]) == cli.EXIT_ERROR
    assert "no snapshots" in capsys.readouterr().err
    assert not (tmp_path / "c.nc").exists()

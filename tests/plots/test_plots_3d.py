"""Maps of a 3-D slab (ghz_jax.plots, docs/model.md §17): one layer (the middle one by default)
or the projection along z, named in the title, in figures 4 and 5, the movie and write_figures;
on a synthetic slab ensemble, Agg only."""

from __future__ import annotations

import io

import matplotlib
import numpy as np
import pytest
from matplotlib.image import AxesImage
from PIL import Image

from ghz_jax import analysis, plots
from ghz_jax.ensemble import Ensemble
from ghz_jax.model import INERT, Geometry

matplotlib.use("Agg")
GEO = Geometry(cells_per_kpc=2.0, layers=3)  # a 40 x 40 box, layers at z = -0.5, 0, +0.5 kpc
EPOCHS = (10, 20)


@pytest.fixture(scope="module")
def slab():
    """A synthetic 2-run slab ensemble with its analysis at t = 20 (no simulation)."""
    rng = np.random.default_rng(6)
    snaps = {}
    for ep in EPOCHS:
        states = np.where(rng.random((1, 2, *GEO.shape)) < 0.25, 3, rng.integers(0, 3, (1, 2, *GEO.shape)))
        lat = np.where(GEO.active, states, INERT).astype(np.uint8)
        snaps[ep] = {"lattice": lat, "tc_age": np.where(lat == 3, 1, -1).astype(np.int16)}
    census = np.tile(np.array([0, GEO.V0, 0, 0], np.int32), (1, 2, 21, 1))
    ens = Ensemble(census, snaps, GEO.V0, {"grid": {"cells_per_kpc": 2.0, "layers": 3}}, {"seed": 0})
    return ens, analysis.analyse(ens, epoch=20, n_boot=5)


def _image(fig) -> np.ndarray:
    """The data of the first image of a figure."""
    return next(a for ax in fig.axes for a in ax.get_children() if isinstance(a, AxesImage)).get_array().data


def _renders(fig) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=40)
    assert buf.getvalue().startswith(b"\x89PNG")


def test_snapshot_map_picks_a_layer_or_projects():
    values = np.random.default_rng(0).integers(0, 4, GEO.shape).astype(np.uint8)
    mid, what = plots.snapshot_map(values, GEO)
    np.testing.assert_array_equal(mid, values[1])
    assert what == "layer 1 of 3 (z = +0 kpc, the mid-plane)"
    low, what = plots.snapshot_map(values, GEO, 0)
    np.testing.assert_array_equal(low, values[0])
    assert what == "layer 0 of 3 (z = -0.5 kpc)"
    proj, what = plots.snapshot_map(values, GEO, plots.PROJECTION)
    np.testing.assert_array_equal(proj, values.max(axis=0))
    assert what.startswith("projection of the 3 layers")
    flat = values[0]
    plane, what = plots.snapshot_map(flat, Geometry(cells_per_kpc=2.0))
    assert plane is flat and what == ""


def test_projection_shows_a_tc_in_any_layer_else_the_highest_state():
    column = np.array([[[0, 1, 4]], [[3, 2, 4]], [[1, 0, 4]]], np.uint8)  # (3 layers, 1, 3)
    np.testing.assert_array_equal(plots.snapshot_map(column, GEO, "projection")[0], [[3, 2, 4]])
    mask = np.zeros((3, 1, 2), bool)
    mask[2, 0, 1] = True
    np.testing.assert_array_equal(plots.snapshot_map(mask, GEO, "projection")[0], [[False, True]])


@pytest.mark.parametrize("layer", [3, -1, True, 1.0, "mid", "Projection"])
def test_a_bad_layer_is_refused(layer):
    with pytest.raises(ValueError, match="layer"):
        plots.snapshot_map(np.zeros(GEO.shape, np.uint8), GEO, layer)


def test_a_layer_on_the_plane_is_refused():
    with pytest.raises(ValueError, match="3-D slab"):
        plots.snapshot_map(np.zeros((4, 4), np.uint8), Geometry(cells_per_kpc=2.0), 0)


@pytest.mark.parametrize("layer, index", [(None, 1), (0, 0), ("projection", None)])
def test_fig04_draws_the_layer_named_in_its_title(slab, layer, index):
    ens, an = slab
    fig = plots.fig04_map(ens, an, run=1, layer=layer)
    lat = ens.snapshots[20]["lattice"][0, 1]
    np.testing.assert_array_equal(_image(fig), lat.max(axis=0) if index is None else lat[index])
    assert plots.snapshot_map(lat, GEO, layer)[1] in fig._suptitle.get_text()
    assert "3-D slab of 3 layers" in fig._suptitle.get_text()
    _renders(fig)


@pytest.mark.parametrize("layer", [None, "projection"])
def test_fig05_draws_the_cluster_on_the_layer_or_projection(slab, layer):
    ens, an = slab
    fig = plots.fig05_polygon(ens, an, run=0, layer=layer)
    big = max(an.clusters[0], key=lambda c: c.mass)
    labels, _ = analysis.label_clusters((ens.snapshots[20]["lattice"][0, 0] == 3) & GEO.active)
    mine = plots.snapshot_map(labels == big.label, GEO, layer)[0]
    assert mine.any() and np.all(_image(fig)[mine] == 3)
    text = fig._suptitle.get_text()
    assert plots.snapshot_map(labels, GEO, layer)[1] in text
    assert any("cells at z =" in t.get_text() for t in fig.axes[0].texts)
    _renders(fig)


def test_movie_of_a_slab_projection(slab, tmp_path):
    ens, _ = slab
    path = plots.write_movie(ens, tmp_path / "m.gif", run=1, dpi=30, layer="projection")
    with Image.open(path) as gif:
        assert gif.n_frames == len(EPOCHS)
    with pytest.raises(ValueError, match="layer"):
        plots.write_movie(ens, tmp_path / "bad.gif", layer=5)
    assert not (tmp_path / "bad.gif").exists()


def test_write_figures_of_a_slab(slab, tmp_path):
    ens, an = slab
    paths = plots.write_paper_figures(ens, tmp_path, analysis=an, dpi=40, layer=0)
    names = {p.name for p in paths}
    assert {"fig04_map.png", "fig05_polygon.pdf", "clusters.nc"} <= names
    cat = analysis.cluster_catalogue(ens)
    assert cat.attrs["connectivity"] == 26 and "z_kpc" in cat

"""Clusters, catalogues and maps on the polar lattice (docs/model.md §19.3).

Laws: the labels are the connected components of the brute-force neighbour graph (a
breadth-first search over all pairs of true centres) at the snapshot's step, so they change
with the rotation; hulls, lengthscales, radial spans and filling factors of known shapes equal
direct computations in kpc; the catalogue's centroids are the mean true centres; every pixel
of a map shows the cell under it."""

import numpy as np
import oracles
import pytest
from scipy.spatial import ConvexHull

from ghz_jax.analysis import analyse_polar_clusters, label_polar_clusters, snapshot_clusters
from ghz_jax.model import PolarGeometry, RotationCurve
from ghz_jax.plots import snapshot_map

GEO = PolarGeometry(5.0, 6.0, 8.0)  # flat 220 km/s


@pytest.mark.parametrize("step", [0, 40, 555])
def test_labels_are_the_components_of_the_neighbour_graph(step):
    rng = np.random.default_rng(step)
    mask = rng.random(GEO.n_cells) < 0.45  # near percolation: large, ragged clusters
    labels, n = label_polar_clusters(mask, GEO, step)
    near, _ = oracles.polar_brute_neighbours(GEO, step)
    want, m = oracles.graph_bfs_labels(mask, near)
    # Both number clusters by their first cell, so the labellings are identical.
    assert n == m and np.array_equal(labels, want)


def test_rotation_reshapes_clusters():
    rng = np.random.default_rng(1)
    mask = rng.random(GEO.n_cells) < 0.45
    a, _ = label_polar_clusters(mask, GEO, 0)
    b, _ = label_polar_clusters(mask, GEO, 40)  # adjacent rings slip by ≈ 1 cell in ≈ 36 Myr
    assert not np.array_equal(a, b)
    still, _ = label_polar_clusters(mask, PolarGeometry(5.0, 6.0, 8.0, RotationCurve("none")), 40)
    assert np.array_equal(a, still)


def test_an_arc_of_one_ring_is_a_cluster_of_its_chord():
    geo = PolarGeometry(5.0, 6.0, 8.0, RotationCurve("none"))
    ring = 4
    cells = geo.ring_start[ring] + np.arange(10)
    lattice = np.zeros(geo.n_cells, np.uint8)
    lattice[cells] = 3
    (c,) = analyse_polar_clusters(lattice, geo, 0)
    xy = geo.positions_kpc(0)[cells]
    assert c.mass == 10 and c.radial_span_kpc == 0.0 and not c.spanning
    assert c.lengthscale_kpc == pytest.approx(np.hypot(*(xy[0] - xy[-1])))
    hull = ConvexHull(xy)
    np.testing.assert_allclose(np.sort(c.hull, 0), np.sort(xy[hull.vertices], 0))
    # The arc's hull holds only its own centres (the chord cuts off the ring's bulge).
    assert c.filling == 1.0


def test_a_radial_bar_spans_and_a_wedge_fills_its_hull():
    geo = PolarGeometry(5.0, 6.0, 8.0, RotationCurve("none"))
    xy = geo.positions_kpc(0)
    theta = np.arctan2(xy[:, 1], xy[:, 0])
    lattice = np.zeros(geo.n_cells, np.uint8)
    wedge = (np.abs(theta) < 0.08)
    lattice[wedge] = 3
    clusters = snapshot_clusters(lattice, geo, 0)
    (c,) = clusters
    assert c.mass == int(wedge.sum()) and c.spanning
    assert c.radial_span_kpc == pytest.approx(geo.ring_radius_kpc[-1] - geo.ring_radius_kpc[0])
    hull = ConvexHull(xy[wedge])
    inside = np.all(xy @ hull.equations[:, :2].T + hull.equations[:, 2] <= 1e-9, axis=1)
    assert c.filling == pytest.approx(wedge.sum() / inside.sum())
    assert 0.8 < c.filling <= 1.0


def test_the_polar_map_shows_the_cell_under_each_pixel():
    geo = PolarGeometry(2.0, 6.0, 8.0)
    step = 77
    lattice = (np.arange(geo.n_cells) % 4).astype(np.uint8)
    image, what = snapshot_map(lattice, geo, step=step)
    assert what == "" and image.shape == (128, 128)  # four pixels per ring width
    index = geo.raster_index(step)
    c = (np.arange(128) + 0.5) / 128 * 16 - 8
    x, y = np.meshgrid(c, c)
    r = np.hypot(x, y)
    on = (r >= 6.0) & (r < 8.0)
    assert np.all(image[~on] == 4) and np.all(index[~on] == geo.n_cells)
    # The pixel's radius is in the cell's ring, its azimuth in the cell's turned extent.
    cell = index[on]
    ring = geo.cell_ring[cell]
    assert np.all(np.abs(r[on] - geo.ring_radius_kpc[ring]) <= geo.cell_kpc / 2 + 1e-12)
    turns = np.mod(np.arctan2(y[on], x[on]) / (2 * np.pi) - geo.phases(step)[ring] / 2**32, 1.0)
    slot = geo.cell_slot[cell]
    n = geo.ring_cells[ring]
    assert np.all((turns >= slot / n - 1e-12) & (turns < (slot + 1) / n + 1e-12))
    np.testing.assert_array_equal(image[on], lattice[cell])


def test_the_catalogue_of_a_polar_run_places_clusters_at_their_true_centres():
    from helpers import run_ensemble

    from ghz_jax import TransitionTensor, io
    from ghz_jax.analysis import cluster_catalogue

    fast = {"P_010": (20, 5), "P_120": (15, 5), "P_230": (10, 2), "P_310": (15, 5),
            "P_134": (3, 1), "P_234": (3, 1)}
    r = io.resolve({"grid": {"lattice": "polar", "cells_per_kpc": 3.0}, "time": {"t_now": 60},
                    "run": {"runs": 2, "kernel": "clock", "snapshot_epochs": [30, 60]}})
    geo, ens = run_ensemble(r.galaxy.geometry, TransitionTensor.from_timescales(fast, unit="Myr"),
                            t_now=60, runs=2, epochs=(30, 60))
    ens.config.update({"grid": r.config["grid"], "rotation": r.config["rotation"]})
    cat = cluster_catalogue(ens)
    assert cat.sizes["cluster"] > 10 and cat.attrs["connectivity"] == 8
    row = int(np.argmax(cat["mass"].values))
    epoch, run = int(cat["epoch"][row]), int(cat["run"][row])
    lattice = ens.snapshots[epoch]["lattice"][0, run]
    labels, _ = label_polar_clusters(lattice == 3, geo.geometry, epoch)
    xy = geo.geometry.positions_kpc(epoch)[labels == int(cat["label"][row])]
    assert xy.shape[0] == int(cat["mass"][row])
    np.testing.assert_allclose([cat["x_kpc"][row], cat["y_kpc"][row]], xy.mean(0))

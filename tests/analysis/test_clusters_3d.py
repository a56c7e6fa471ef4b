"""Clusters on a 3-D slab (ghz_jax.analysis, docs/model.md §6, §17): 26- and 6-connected labels
against a flood fill, polyhedral hulls, filling factors against brute-force hull membership,
cylindrical spans, one layer against the plane, the catalogue and the analysis of a slab."""

import itertools

import numpy as np
import pytest
from oracles import bfs_labels
from scipy.spatial import ConvexHull

from ghz_jax import analysis
from ghz_jax.analysis import (
    alpha_over_epochs,
    analyse_clusters,
    fit_alpha_lsq,
    hull_footprint,
    label_clusters,
    resolve_connectivity,
)
from ghz_jax.ensemble import Ensemble
from ghz_jax.model import INERT, Geometry

CELL = 0.01  # kpc


def _one_cluster(mask, active=None, cell=CELL, r_inner=0.0, r_outer=1e3, **kw):
    """analyse_clusters on a slab lattice that must hold exactly one cluster."""
    active = np.ones(mask.shape, dtype=bool) if active is None else active
    clusters = analyse_clusters(np.where(mask, 3, 0), active, cell, r_inner, r_outer, **kw)
    assert len(clusters) == 1
    return clusters[0]


def _centres_kpc(shape, cell=CELL):
    """``(z, y, x)`` cell-centre coordinates (kpc) of a slab box, each of ``shape``."""
    return [(np.arange(n) + 0.5 - n / 2)[idx] * cell
            for n, idx in zip(shape, np.indices(shape))]


def _slab_annulus(layers=3, n=24, cell=0.5, r_inner=2.0, r_outer=6.0):
    x = (np.arange(n) + 0.5 - n / 2) * cell
    plane = np.hypot(x[None, :], x[:, None])
    plane = (plane >= r_inner) & (plane < r_outer)
    return np.broadcast_to(plane, (layers, n, n)), plane


# --- labelling -------------------------------------------------------------------------------


@pytest.mark.parametrize("connectivity", [6, 26])
def test_labels_match_a_3d_flood_fill(connectivity):
    for seed in range(4):
        rng = np.random.default_rng(seed)
        mask = rng.random((3 + seed % 3, 11, 13)) < (0.25 if connectivity == 26 else 0.4)
        labels, n = label_clusters(mask, connectivity)
        ref, n_ref = bfs_labels(mask, connectivity)
        assert labels.dtype == np.int32 and labels.shape == mask.shape
        assert n == n_ref and np.array_equal(labels > 0, mask)
        # Same partition up to a permutation: the label pairs form a bijection.
        pairs = set(zip(labels[mask].tolist(), ref[mask].tolist()))
        assert len(pairs) == n == len(set(ref[mask].tolist()))


def test_default_connectivity_is_the_models_moore_neighbourhood():
    rng = np.random.default_rng(3)
    mask = rng.random((4, 9, 9)) < 0.3
    np.testing.assert_array_equal(label_clusters(mask)[0], label_clusters(mask, 26)[0])
    plane = mask[0]
    np.testing.assert_array_equal(label_clusters(plane)[0], label_clusters(plane, 8)[0])
    assert (resolve_connectivity(None, 2), resolve_connectivity(None, 3)) == (8, 26)


@pytest.mark.parametrize("bad, shape", [(8, (2, 3, 3)), (4, (2, 3, 3)), (26, (3, 3)), (6, (3, 3)),
                                        (18, (2, 3, 3)), (None, (2, 2, 3, 3)), (None, (3,))])
def test_connectivity_must_fit_the_mask_dimension(bad, shape):
    with pytest.raises(ValueError, match="connectivity|mask"):
        label_clusters(np.ones(shape, dtype=bool), bad)


def test_a_space_diagonal_is_one_cluster_only_under_26_connectivity():
    mask = np.zeros((3, 5, 5), dtype=bool)
    mask[0, 1, 1] = mask[1, 2, 2] = mask[2, 3, 3] = True  # corners touch, no face or edge
    assert label_clusters(mask, 6)[1] == 3 and label_clusters(mask, 26)[1] == 1
    c = _one_cluster(mask)
    assert c.mass == 3 and c.filling == 1.0 and c.hull.shape == (2, 3)
    assert c.lengthscale_kpc == pytest.approx(2 * np.sqrt(3) * CELL, rel=1e-12)
    z, y, x = _centres_kpc(mask.shape)
    np.testing.assert_allclose(c.hull, [[x[0, 1, 1], y[0, 1, 1], z[0, 1, 1]],
                                        [x[2, 3, 3], y[2, 3, 3], z[2, 3, 3]]], atol=1e-15)
    assert len(analyse_clusters(np.where(mask, 3, 0), np.ones(mask.shape, bool), CELL, 0, 1e3,
                                connectivity=6)) == 3


# --- hulls, lengthscales, spans ----------------------------------------------------------------


@pytest.mark.parametrize("L", [2, 7])
def test_straight_rod_along_x(L):
    mask = np.zeros((3, 4, 12), dtype=bool)
    mask[2, 1, 2:2 + L] = True
    c = _one_cluster(mask)
    z, y, x = _centres_kpc(mask.shape)
    r = np.hypot(x, y)[mask]
    assert c.mass == L and c.filling == 1.0 and c.hull.shape == (2, 3)
    assert c.lengthscale_kpc == pytest.approx((L - 1) * CELL, rel=1e-12)
    np.testing.assert_allclose(c.hull[:, 2], z[2, 0, 0])
    assert (c.r_min_kpc, c.r_max_kpc) == pytest.approx((r.min(), r.max()), rel=1e-12)
    assert c.radial_span_kpc == pytest.approx(r.max() - r.min(), rel=1e-12)


def test_vertical_rod_has_no_radial_span():
    """The radii are cylindrical: a column of cells has one radius however tall it is."""
    mask = np.zeros((5, 6, 6), dtype=bool)
    mask[:, 4, 1] = True
    c = _one_cluster(mask)
    z, y, x = _centres_kpc(mask.shape)
    assert c.mass == 5 and c.filling == 1.0 and c.hull.shape == (2, 3)
    assert c.lengthscale_kpc == pytest.approx(4 * CELL, rel=1e-12)
    assert c.r_min_kpc == c.r_max_kpc == pytest.approx(np.hypot(x[0, 4, 1], y[0, 4, 1]), rel=1e-12)
    assert c.radial_span_kpc == 0.0
    assert hull_footprint(c.hull).shape == (1, 2) and analysis.hull_area_kpc2(c) == 0.0


@pytest.mark.parametrize("dims", [(3, 3, 3), (2, 4, 5)])
def test_solid_box_fills_its_hull(dims):
    nz, ny, nx = dims
    mask = np.zeros((4, 8, 9), dtype=bool)
    mask[1:1 + nz, 2:2 + ny, 3:3 + nx] = True
    c = _one_cluster(mask)
    assert c.mass == nz * ny * nx and c.filling == 1.0
    assert c.hull.shape == (8, 3)  # the corners
    corners = {(round(x / CELL, 6), round(y / CELL, 6), round(z / CELL, 6)) for x, y, z in c.hull}
    assert len(corners) == 8
    diag = np.sqrt((nx - 1) ** 2 + (ny - 1) ** 2 + (nz - 1) ** 2)
    assert c.lengthscale_kpc == pytest.approx(diag * CELL, rel=1e-12)
    assert analysis.hull_area_kpc2(c) == pytest.approx((nx - 1) * (ny - 1) * CELL**2, rel=1e-12)
    with pytest.raises(ValueError):
        c.hull[0, 0] = 1.0  # read-only


def test_hollow_cube_filling_counts_only_active_cells():
    mask = np.zeros((7, 7, 7), dtype=bool)
    mask[1:6, 1:6, 1:6] = True
    interior = np.zeros_like(mask)
    interior[2:5, 2:5, 2:5] = True
    mask &= ~interior  # a 5³ shell of 98 cells around 27
    assert _one_cluster(mask).filling == pytest.approx(98 / 125, rel=1e-12)
    assert _one_cluster(mask, active=~interior).filling == 1.0


def test_single_cell_and_coplanar_fallbacks():
    mask = np.zeros((3, 6, 6), dtype=bool)
    mask[1, 2, 3] = True
    c = _one_cluster(mask)
    z, y, x = _centres_kpc(mask.shape)
    assert c.mass == 1 and c.filling == 1.0 and c.lengthscale_kpc == 0.0
    np.testing.assert_allclose(c.hull, [[x[1, 2, 3], y[1, 2, 3], z[1, 2, 3]]], atol=1e-15)
    # A vertical wall (plane x = const) of 3 x 3 cells: a square polygon with its x.
    wall = np.zeros((3, 6, 6), dtype=bool)
    wall[:, 1:4, 2] = True
    c = _one_cluster(wall)
    assert c.hull.shape == (4, 3) and c.filling == 1.0
    np.testing.assert_allclose(c.hull[:, 0], x[0, 0, 2])
    assert c.lengthscale_kpc == pytest.approx(2 * np.sqrt(2) * CELL, rel=1e-12)
    # A tilted triangle across two layers, with a hole in its plane x - z = 0 left inactive.
    tri = np.zeros((3, 6, 6), dtype=bool)
    tri[0, 0, 0] = tri[0, 2, 0] = tri[2, 0, 2] = tri[1, 0, 1] = tri[1, 1, 1] = True
    c = _one_cluster(tri)
    assert c.hull.shape == (3, 3)
    # Plane cells in the triangle: (x=z=0, y=0..2), (x=z=1, y=0..1), (x=z=2, y=0): 6, 5 held.
    assert c.filling == pytest.approx(5 / 6, rel=1e-12)


def _brute_inside(pts, candidates):
    """Active candidate points (cells) inside or on the hull of ``pts``: adding one leaves the
    hull's volume (or, for coplanar points, its area in that plane) unchanged."""
    rank = np.linalg.matrix_rank(pts - pts[0])
    if rank < 2:
        return len(pts)  # a filled segment or one cell
    if rank == 2:
        _, _, vt = np.linalg.svd(pts - pts[0])
        candidates = candidates[np.abs((candidates - pts[0]) @ vt[2]) < 1e-9]
        pts, candidates = (pts - pts[0]) @ vt[:2].T, (candidates - pts[0]) @ vt[:2].T
    size = ConvexHull(pts).volume
    return sum(ConvexHull(np.vstack([pts, p])).volume <= size + 1e-9 for p in candidates)


def test_filling_matches_brute_force_hull_membership():
    active, _ = _slab_annulus()
    checked, shapes = 0, set()
    for seed, p in itertools.product(range(3), (0.15, 0.3)):
        lattice = np.where(np.random.default_rng(seed).random(active.shape) < p, 3, 0)
        labels, _ = label_clusters((lattice == 3) & active)
        for c in analyse_clusters(lattice, active, 0.5, 2.0, 6.0, min_mass=3):
            cells = np.argwhere(labels == c.label)[:, ::-1].astype(float)  # (x, y, z)
            lo, hi = cells.min(0).astype(int), cells.max(0).astype(int)
            box = np.argwhere(active[lo[2]:hi[2] + 1, lo[1]:hi[1] + 1, lo[0]:hi[0] + 1])[:, ::-1] + lo
            assert c.filling == pytest.approx(c.mass / _brute_inside(cells, box.astype(float)), rel=1e-12)
            shapes.add(np.linalg.matrix_rank(cells - cells[0]))
            checked += 1
    assert checked >= 15 and shapes == {1, 2, 3}


def test_one_layer_slab_is_the_plane():
    """A one-layer slab (1, ny, nx) gives the plane's clusters exactly: masses, hulls (with
    z = 0), fillings, lengthscales, spans."""
    _, plane = _slab_annulus(n=40, cell=0.25, r_inner=1.5, r_outer=5.0)
    for seed in range(3):
        lattice = np.random.default_rng(seed).integers(0, 4, plane.shape)
        for conn2, conn3 in ((8, 26), (4, 6)):
            flat = analyse_clusters(lattice, plane, 0.25, 1.5, 5.0, connectivity=conn2)
            slab = analyse_clusters(lattice[None], plane[None], 0.25, 1.5, 5.0, connectivity=conn3)
            assert len(flat) == len(slab) > 20
            for a, b in zip(flat, slab):
                assert (a.label, a.mass, a.filling, a.lengthscale_kpc, a.r_min_kpc, a.r_max_kpc,
                        a.radial_span_kpc, a.spanning) == (b.label, b.mass, b.filling, b.lengthscale_kpc,
                                                            b.r_min_kpc, b.r_max_kpc, b.radial_span_kpc,
                                                            b.spanning)
                np.testing.assert_array_equal(b.hull[:, :2], a.hull)
                np.testing.assert_array_equal(b.hull[:, 2], 0.0)
                assert analysis.hull_area_kpc2(a) == analysis.hull_area_kpc2(b)


def test_a_prism_has_its_base_polygons_filling_and_spans():
    """A plane cluster repeated in every layer: the same radii and filling factor (every layer
    is active alike), a lengthscale of its base diameter and height."""
    _, plane = _slab_annulus(n=40, cell=0.25, r_inner=1.5, r_outer=5.0)
    lattice = np.where(np.random.default_rng(5).random(plane.shape) < 0.5, 3, 0)
    flat = {c.label: c for c in analyse_clusters(lattice, plane, 0.25, 1.5, 5.0, min_mass=4)}
    labels, _ = label_clusters((lattice == 3) & plane)
    for label, a in list(flat.items())[:8]:
        one = np.broadcast_to(labels == label, (4, *plane.shape))
        b = _one_cluster(one, np.broadcast_to(plane, one.shape), 0.25, 1.5, 5.0)
        assert b.mass == 4 * a.mass and b.filling == pytest.approx(a.filling, rel=1e-12)
        assert (b.r_min_kpc, b.r_max_kpc, b.radial_span_kpc) == (a.r_min_kpc, a.r_max_kpc, a.radial_span_kpc)
        assert b.lengthscale_kpc == pytest.approx(np.hypot(a.lengthscale_kpc, 3 * 0.25), rel=1e-12)
        assert analysis.hull_area_kpc2(b) == pytest.approx(analysis.hull_area_kpc2(a), rel=1e-9)


def test_alpha_over_epochs_pools_the_slabs_of_a_stack():
    active, _ = _slab_annulus()
    rng = np.random.default_rng(9)
    stack = np.where(rng.random((2, *active.shape)) < 0.12, 3, 1)  # (runs, N_z, ny, nx)
    masses = np.concatenate([np.bincount(label_clusters((s == 3) & active)[0].ravel())[1:] for s in stack])
    (epoch, fit), = alpha_over_epochs({7: stack}, active, method="lsq")
    assert epoch == 7 and fit == fit_alpha_lsq(masses)
    (_, one), = alpha_over_epochs([(7, stack[0])], active, method="lsq")
    assert one == fit_alpha_lsq(masses[:label_clusters((stack[0] == 3) & active)[1]])


# --- the catalogue and the analysis of a slab ensemble ------------------------------------------


@pytest.fixture(scope="module")
def slab_ensemble():
    """A synthetic 2-run ensemble on a 3-layer slab of 2 cells/kpc (no simulation)."""
    geo = Geometry(cells_per_kpc=2.0, layers=3)
    rng = np.random.default_rng(4)
    snaps = {}
    for ep, p in ((10, 0.2), (20, 0.3)):
        lat = np.where(geo.active, np.where(rng.random((1, 2, *geo.shape)) < p, 3, 1), INERT).astype(np.uint8)
        snaps[ep] = {"lattice": lat, "tc_age": np.where(lat == 3, 1, -1).astype(np.int16)}
    census = np.tile(np.array([0, geo.V0, 0, 0], np.int32), (1, 2, 21, 1))
    grid = {"cells_per_kpc": 2.0, "layers": 3}
    return Ensemble(census, snaps, geo.V0, {"grid": grid, "run": {"first_run": 0}}, {"seed": 0}), geo


def test_catalogue_of_a_slab(slab_ensemble):
    ens, geo = slab_ensemble
    cat = analysis.cluster_catalogue(ens)
    assert cat.attrs["connectivity"] == 26 and cat.attrs["layers"] == 3
    assert {"z_kpc", "x_kpc", "y_kpc"} <= set(cat.data_vars) and cat["z_kpc"].attrs["units"] == "kpc"
    lat = ens.snapshots[20]["lattice"][0, 1]
    labels, n = label_clusters((lat == 3) & geo.active)
    rows = cat.where((cat["epoch"] == 20) & (cat["run"] == 1), drop=True)
    assert rows.sizes["cluster"] == n
    z, y, x = (np.broadcast_to(c, geo.shape) for c in np.meshgrid(
        geo.height_kpc, *2 * [(np.arange(geo.n) + 0.5 - geo.n / 2) * geo.cell_kpc], indexing="ij"))
    for i, label in enumerate(rows["label"].values.astype(int)):
        cells = labels == label
        assert rows["mass"].values[i] == cells.sum()
        np.testing.assert_allclose([rows[f"{a}_kpc"].values[i] for a in "xyz"],
                                   [x[cells].mean(), y[cells].mean(), z[cells].mean()], atol=1e-12)
    assert cat.sizes["cluster"] == sum(
        label_clusters((ens.snapshots[e]["lattice"][0, r] == 3) & geo.active)[1] for e in (10, 20) for r in (0, 1))


def test_analyse_a_slab(slab_ensemble):
    ens, geo = slab_ensemble
    an = analysis.analyse(ens, epoch=20, n_boot=5)
    assert an.connectivity == 26 and an.geometry == geo and an.epoch == 20
    assert all(c.hull.shape[1] == 3 for cl in an.clusters for c in cl)
    for r in range(2):
        labels, n = label_clusters((ens.snapshots[20]["lattice"][0, r] == 3) & geo.active)
        np.testing.assert_array_equal(np.sort(an.column("mass", r)), np.sort(np.bincount(labels.ravel())[1:]))
    assert an.alpha_t["lsq"].shape == (2, 2)
    assert analysis.analyse(ens, epoch=20, connectivity=6, alpha_epochs=False).connectivity == 6
    with pytest.raises(ValueError, match="connectivity"):
        analysis.analyse(ens, epoch=20, connectivity=8)


def test_geometry_of_reads_layers_from_the_snapshots_without_the_key(slab_ensemble):
    ens, geo = slab_ensemble
    bare = Ensemble(ens.census, ens.snapshots, ens.V0, {"grid": {"cells_per_kpc": 2.0}}, {})
    assert bare.layers == 3 and analysis.geometry_of(bare) == geo
    assert analysis.geometry_of(Ensemble(ens.census, ens.snapshots, ens.V0, {}, {})).layers == 3

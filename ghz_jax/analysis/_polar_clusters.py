"""Clusters on the polar lattice of a rotating Galaxy (docs/model.md §19.3).

The counterpart of :mod:`ghz_jax.analysis._clusters` for a flat ``(N,)`` polar snapshot: two
cells are connected when they are neighbours by the model's polar rule at the snapshot's step
(:func:`~ghz_jax.model.polar_neighbours`, the rotated positions), clusters are the connected
components of that graph (``scipy.sparse.csgraph``), and every length is measured between the
cells' true centres in the Galactic plane, kpc: the hull is the convex hull of those centres,
the filling factor counts the cells whose centre lies inside or on it. The results are
:class:`~ghz_jax.analysis.Cluster` objects, as on the Cartesian lattice.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..model import PolarGeometry, polar_neighbours, polar_tables
from ._clusters import Cluster, analyse_clusters, resolve_connectivity

__all__ = ["POLAR_CONNECTIVITY", "analyse_polar_clusters", "label_polar_clusters",
           "polar_connectivity", "polar_masses", "snapshot_clusters", "snapshot_connectivity"]

#: The connectivity recorded for the polar rule: about 8 neighbours (docs/model.md §19.1).
POLAR_CONNECTIVITY = 8

# Hull tests in kpc: centres are ≥ ~1e-3 cells from a hull through other centres unless on it,
# so this absorbs only the rounding of the hull's equations.
_HULL_TOL = 1e-9


def label_polar_clusters(mask: np.ndarray, geometry: PolarGeometry, step: int,
                         dt_myr: float = 1.0) -> tuple[np.ndarray, int]:
    """Label the connected clusters of a ``(N,)`` bool polar snapshot (docs/model.md §19.3).

    Args:
        mask: ``(N,)`` bool occupied cells.
        geometry: the polar lattice.
        step: the snapshot's step (``epoch / dt_myr``): the rotation of its neighbour rule.
        dt_myr: the step, Myr.

    Returns:
        ``(labels, n)``: ``(N,)`` int32, 0 for empty cells and ``1..n`` for the clusters in the
        order of their first cell (flat index); ``n`` the number of clusters.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    mask = np.asarray(mask, bool)
    N = geometry.n_cells
    if mask.shape != (N,):
        raise ValueError(f"mask must be ({N},), the polar lattice, got {mask.shape}")
    occ = np.flatnonzero(mask)
    labels = np.zeros(N, np.int32)
    if occ.size == 0:
        return labels, 0
    # Padded to a power of two (sentinel N) so that snapshots of other sizes reuse the programs.
    padded = np.full(max(256, 1 << int(occ.size - 1).bit_length()), N, np.int32)
    padded[:occ.size] = occ
    nb = np.asarray(polar_neighbours(polar_tables(geometry, dt_myr), jnp.asarray(padded), int(step)))[:occ.size]
    local = np.full(N + 1, -1, np.int64)
    local[occ] = np.arange(occ.size)
    dst = local[nb.ravel()]
    src = np.repeat(np.arange(occ.size), nb.shape[1])
    keep = dst >= 0
    graph = coo_matrix((np.ones(int(keep.sum()), np.int8), (src[keep], dst[keep])),
                       shape=(occ.size, occ.size))
    # Components are numbered in the order of their first node, i.e. of their first cell.
    n, comp = connected_components(graph, directed=False)
    labels[occ] = comp + 1
    return labels, int(n)


def polar_connectivity(connectivity: int | None) -> int:
    """The polar lattice has one neighbour rule: ``None`` or 8 (its name, about 8 neighbours)
    give :data:`POLAR_CONNECTIVITY`; anything else is a ``ValueError``."""
    if connectivity is None or (connectivity == POLAR_CONNECTIVITY and not isinstance(connectivity, bool)):
        return POLAR_CONNECTIVITY
    raise ValueError(f"connectivity must be None or {POLAR_CONNECTIVITY} on the polar lattice (its "
                     f"one neighbour rule, docs/model.md §19.1), got {connectivity!r}")


def polar_masses(lattices: np.ndarray, geometry: PolarGeometry, step: int, dt_myr: float = 1.0,
                 state: int = 3) -> np.ndarray:
    """Cluster masses of one ``(N,)`` polar snapshot, or of each of a stack ``(k, N)`` pooled
    (in stack order)."""
    masses = []
    for lat in np.asarray(lattices).reshape(-1, geometry.n_cells):
        labels, n = label_polar_clusters(lat == state, geometry, step, dt_myr)
        masses.append(np.bincount(labels, minlength=n + 1)[1:])
    return np.concatenate(masses)


def _hull(pts: np.ndarray):
    """``(vertices, hull)`` of centres ``(k, 2)``, kpc: the convex hull (counter-clockwise),
    or for one point the point and for collinear points the two ends (hull None)."""
    if len(pts) == 1:
        return pts, None
    from scipy.spatial import ConvexHull, QhullError

    centred = pts - pts.mean(0)
    if len(pts) > 2:
        try:
            hull = ConvexHull(pts)
            return pts[hull.vertices], hull
        except QhullError:  # collinear centres
            pass
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    along = centred @ axis
    return pts[[int(np.argmin(along)), int(np.argmax(along))]], None


def analyse_polar_clusters(lattice: np.ndarray, geometry: PolarGeometry, step: int,
                           dt_myr: float = 1.0, state: int = 3, min_mass: int = 1,
                           span_tol_kpc: float | None = None) -> list[Cluster]:
    """Clusters of ``state`` on a polar snapshot and their polygons (docs/model.md §19.3).

    As :func:`~ghz_jax.analysis.analyse_clusters` (same :class:`~ghz_jax.analysis.Cluster`
    fields, same spanning rule with ``span_tol_kpc`` default two ring widths), with the cells'
    true centres at the snapshot's step. A cluster of collinear centres has the two ends as
    its hull and fills it (filling 1).

    Args:
        lattice: ``(N,)`` int states σ of one snapshot.
        geometry: the polar lattice.
        step: the snapshot's step (``epoch / dt_myr``).
        dt_myr: the step, Myr.
        state: the state whose clusters are analysed (default σ = 3).
        min_mass: clusters with fewer cells are skipped.
        span_tol_kpc: slack of the spanning test, kpc (None: ``2 Δr``).

    Returns:
        list of :class:`~ghz_jax.analysis.Cluster`, ordered by label.
    """
    from scipy.spatial import cKDTree
    from scipy.spatial.distance import pdist

    lattice = np.asarray(lattice)
    labels, n = label_polar_clusters(lattice == state, geometry, step, dt_myr)
    xy = geometry.positions_kpc(step, dt_myr)
    radius = geometry.radius_kpc
    tree = cKDTree(xy)
    span_tol = 2.0 * geometry.cell_kpc if span_tol_kpc is None else span_tol_kpc
    min_span = geometry.r_outer_kpc - geometry.r_inner_kpc - span_tol
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(n + 2))
    clusters = []
    for label in range(1, n + 1):
        cells = order[bounds[label]:bounds[label + 1]]
        if cells.size < min_mass:
            continue
        vertices, hull = _hull(xy[cells])
        inside = cells.size
        if hull is not None:
            centre = vertices.mean(0)
            near = np.asarray(tree.query_ball_point(centre, np.hypot(*(vertices - centre).T).max()
                                                    + _HULL_TOL))
            eq = hull.equations
            inside = int(np.all(xy[near] @ eq[:, :2].T + eq[:, 2] <= _HULL_TOL, axis=1).sum())
        r = radius[cells]
        span = float(r.max() - r.min())
        vertices = vertices.copy()
        vertices.setflags(write=False)
        clusters.append(Cluster(
            label=label, mass=int(cells.size), hull=vertices, filling=float(cells.size / inside),
            lengthscale_kpc=float(pdist(vertices).max()) if len(vertices) > 1 else 0.0,
            r_min_kpc=float(r.min()), r_max_kpc=float(r.max()), radial_span_kpc=span,
            spanning=bool(span >= min_span)))
    return clusters


def snapshot_connectivity(connectivity: int | None, geometry) -> int:
    """:func:`~ghz_jax.analysis.resolve_connectivity` on the box, :func:`polar_connectivity`
    on the polar lattice."""
    if isinstance(geometry, PolarGeometry):
        return polar_connectivity(connectivity)
    return resolve_connectivity(connectivity, len(geometry.shape))


def snapshot_clusters(lattice: np.ndarray, geometry, step: int, dt_myr: float = 1.0,
                      connectivity: int | None = None, **options) -> list[Cluster]:
    """The clusters of one snapshot on either lattice: :func:`~ghz_jax.analysis.analyse_clusters`
    on the box (``step`` unused), :func:`analyse_polar_clusters` at ``step`` on the polar
    lattice. ``options``: ``state``, ``min_mass``, ``span_tol_kpc``."""
    if isinstance(geometry, PolarGeometry):
        polar_connectivity(connectivity)
        return analyse_polar_clusters(lattice, geometry, step, dt_myr, **options)
    return analyse_clusters(lattice, geometry.active, geometry.cell_kpc, geometry.r_inner_kpc,
                            geometry.r_outer_kpc, connectivity=connectivity, **options)

"""Cluster analysis of technological civilizations (docs/model.md §6).

Implements the cluster part of docs/model.md §6 for the σ = 3 cells of a lattice snapshot, on
the 2-D plane ``(ny, nx)`` or on a 3-D slab ``(N_z, ny, nx)`` (``Geometry(layers=N_z)``):

* labelling of connected clusters: 8- (default) or 4-connected on the plane, 26- (default) or
  6-connected on a slab (the defaults are the model's Moore neighbourhoods, docs/model.md §1);
  mass ``S`` = cell count;
* the paper's polygonal representation of a cluster, taken as the convex hull of its cell
  centres **[assumed]** (a convex polyhedron on a slab), with the filling factor (S / active
  cells inside or on the hull), the lengthscale (hull diameter), the radial span (of the
  cylindrical galactocentric radius) and the spanning flag;
* the cluster mass function ``N(>S) ∝ S^-α``, fitted by least squares on the cumulative in
  log-log (the paper's estimator, :func:`fit_alpha_lsq`) and by the discrete power-law
  maximum-likelihood estimate of Clauset, Shalizi & Newman (2009, SIAM Review 51, 661), with a
  KS choice of ``s_min`` and likelihood-ratio tests against other tails
  (:func:`compare_tails`); these three come from the ``powerlaw`` package (Alstott et al.
  2014), imported when first used since it loads matplotlib.pyplot;
* ``α`` over a sequence of epochs.

Everything here is plain numpy/scipy/powerlaw: it runs on host copies of the lattice.

Coordinates: the lattice is a box centred on the Galactic Centre (docs/model.md §1); the cell
``(iy, ix)`` of an ``(ny, nx)`` lattice has its centre at
``x = (ix + 0.5 - nx/2)·cell_kpc``, ``y = (iy + 0.5 - ny/2)·cell_kpc`` and galactocentric radius
``r = hypot(x, y)``, all in kpc; on a slab the cell ``(iz, iy, ix)`` has the same ``x``, ``y``
and ``r`` (cylindrical: the height does not enter) and height
``z = (iz + 0.5 - N_z/2)·cell_kpc`` above the mid-plane (``Geometry.height_kpc``).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from scipy.spatial import ConvexHull

# scipy (ndimage, spatial, stats) is imported where it is used: at module level it cost 0.6 s
# of every start-up, ``ghz-jax run`` included, which never labels a cluster.

__all__ = [
    "TAIL_ALTERNATIVES",
    "Cluster",
    "PowerLawFit",
    "TailComparison",
    "alpha_over_epochs",
    "analyse_clusters",
    "choose_s_min_ks",
    "cluster_table",
    "compare_tails",
    "fit_alpha_lsq",
    "fit_alpha_mle",
    "hull_footprint",
    "label_clusters",
    "mass_function",
    "resolve_connectivity",
]

# Bounds of the density exponent γ searched by the MLE (docs/model.md §6), powerlaw's
# parameter_ranges["alpha"] (its default, (0, 3), would cap the cumulative α at 2).
_GAMMA_BOUNDS = (1.0001, 6.0)

# Hull tests run in cell units, where distinct lattice points outside a lattice polygon lie at
# least ~1/diameter ≳ 1e-4 from it (~1/diameter² ≳ 1e-7 from a lattice polyhedron), so this only
# absorbs rounding of the hull equations.
_HULL_TOL_CELLS = 1e-9

# The connectivities label_clusters takes, by the mask's dimension; the first is the default,
# the model's Moore neighbourhood (docs/model.md §1).
_CONNECTIVITIES = {2: (8, 4), 3: (26, 6)}


def resolve_connectivity(connectivity: int | None, ndim: int) -> int:
    """The connectivity of clusters on an ``ndim``-D lattice (docs/model.md §6).

    Args:
        connectivity: 8 or 4 on the plane (``ndim`` 2), 26 or 6 on a slab (``ndim`` 3), or
            ``None`` for the model's neighbourhood: 8 on the plane, 26 on a slab.
        ndim: 2 for a ``(ny, nx)`` lattice, 3 for an ``(N_z, ny, nx)`` slab.

    Returns:
        The connectivity (int).

    Raises:
        ValueError: ``ndim`` is not 2 or 3, or ``connectivity`` is not one of its values.
    """
    if ndim not in _CONNECTIVITIES:
        raise ValueError(f"mask must be 2-D (ny, nx) or 3-D (N_z, ny, nx), got {ndim} dimensions")
    allowed = _CONNECTIVITIES[ndim]
    if connectivity is None:
        return allowed[0]
    if isinstance(connectivity, bool) or connectivity not in allowed:
        raise ValueError(f"connectivity must be {allowed[1]} or {allowed[0]} for a {ndim}-D "
                         f"mask, got {connectivity!r}")
    return int(connectivity)


def label_clusters(mask: np.ndarray, connectivity: int | None = None) -> tuple[np.ndarray, int]:
    """Label the connected clusters of a boolean lattice (docs/model.md §6).

    Args:
        mask: ``(ny, nx)`` or ``(N_z, ny, nx)`` bool occupied cells, e.g.
            ``(lattice == 3) & active``.
        connectivity: on the plane 8, the Moore neighbourhood, or 4, the von Neumann one; on a
            slab 26 (Moore) or 6 (von Neumann); ``None`` (default): the model's neighbourhood,
            8 on the plane and 26 on a slab (docs/model.md §1).

    Returns:
        ``(labels, n)``: ``labels`` int32 of ``mask``'s shape, 0 for empty cells and ``1..n``
        for the clusters (open boundaries, no wrap-around); ``n`` (int) the number of clusters.

    Raises:
        ValueError: ``mask`` is not 2-D or 3-D, or ``connectivity`` is not one of its values.
    """
    mask = np.asarray(mask, dtype=bool)
    connectivity = resolve_connectivity(connectivity, mask.ndim)
    from scipy import ndimage

    # rank 1: faces only (4 or 6 neighbours); rank ndim: faces, edges and corners (8 or 26).
    structure = ndimage.generate_binary_structure(mask.ndim, 1 if connectivity in (4, 6) else mask.ndim)
    labels, n = ndimage.label(mask, structure=structure, output=np.int32)
    return labels, int(n)


@dataclass(frozen=True, eq=False)
class Cluster:
    """One cluster and its polygonal representation (docs/model.md §6).

    ``eq=False``: clusters compare by identity, since ``hull`` is an array. On a slab
    (``(N_z, ny, nx)`` lattices) the polygon is a convex polyhedron and every length is 3-D,
    but the radii are cylindrical (``hypot(x, y)`` of the cell centres: the height does not
    enter).

    Attributes:
        label: its label (int) in the output of :func:`~ghz_jax.analysis.label_clusters`.
        mass: ``S``, the number of cells.
        hull: float64, kpc, read-only. On the plane ``(k, 2)``, columns ``(x, y)``: the
            vertices of the convex hull of the cell centres, counter-clockwise (k ≥ 3); for
            collinear cells the two end points of the segment (k = 2); for one cell its centre
            (k = 1). On a slab ``(k, 3)``, columns ``(x, y, z)``: the vertices of the 3-D
            convex hull (k ≥ 4, in raster order of the cells); for coplanar cells the
            polygon of the plane they lie in (k ≥ 3, counter-clockwise in the two coordinates
            other than the one the plane's normal is largest along: a cluster within one layer
            has the plane's hull in ``(x, y)`` and that layer's ``z``); for collinear cells
            the two end points; for one cell its centre.
        filling: ``S`` / number of active cells whose centre lies inside or on the hull (≤ 1;
            1 for a single cell; for coplanar cells on a slab, the active cells of that plane
            inside or on the polygon).
        lengthscale_kpc: largest distance between hull vertices (the hull diameter, 3-D on a
            slab), kpc; 0 for a single cell.
        r_min_kpc: smallest galactocentric (cylindrical) radius of the cell centres, kpc.
        r_max_kpc: largest galactocentric (cylindrical) radius of the cell centres, kpc.
        radial_span_kpc: ``r_max_kpc - r_min_kpc``, kpc.
        spanning: ``radial_span_kpc >= r_outer - r_inner - span_tol_kpc`` (see
            :func:`~ghz_jax.analysis.analyse_clusters`).
    """

    label: int
    mass: int
    hull: np.ndarray
    filling: float
    lengthscale_kpc: float
    r_min_kpc: float
    r_max_kpc: float
    radial_span_kpc: float
    spanning: bool


def _ends(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lexicographic extremes (first, last) of integer points ``(k, d)``, columns x, y[, z]."""
    # Lexicographic order is monotone along any lattice line, so its ends are the extremes.
    order = np.lexsort(pts.T[::-1])
    return pts[order[0]], pts[order[-1]]


def _polygon(pts: np.ndarray) -> tuple[np.ndarray, ConvexHull | None]:
    """Hull of integer points, shape (k, 2) columns (x, y), in cell units.

    Returns the hull vertices (counter-clockwise for a proper polygon; the two end points for
    collinear points; the point itself for one point) and the scipy hull, or None when the
    points are collinear.
    """
    first, last = _ends(pts)
    d = pts - first
    far = last - first
    # Exact integer cross products: collinearity needs no tolerance, and Qhull never sees a
    # flat input.
    if not np.any(d[:, 0] * far[1] - d[:, 1] * far[0]):
        ends = first[None, :] if not far.any() else np.stack([first, last])
        return ends, None
    from scipy.spatial import ConvexHull

    hull = ConvexHull(pts)
    return pts[hull.vertices], hull


def _active_in_hull(hull: ConvexHull, prefix: np.ndarray, origin) -> int:
    """Count active cells whose centre is inside or on a hull (docs/model.md §6).

    ``hull`` (2-D or 3-D, points columns x, y[, z]) in cell units relative to the lattice cell
    ``origin`` = ``(x0, y0[, z0])``. ``prefix`` is shape ``([N_z,] ny, nx + 1)``:
    ``prefix[..., iy, ix]`` = number of active cells in row ``iy`` (of its layer) left of
    ``ix``. Work is per hull row (a line along x), not per cell, so a GHZ-spanning hull costs
    O(rows × facets).
    """
    # Inside: a·x + b·y [+ c·z] + d ≤ tol for every facet; on a row that is an interval in x.
    a, rest, off = hull.equations[:, 0], hull.equations[:, 1:-1], hull.equations[:, -1]
    vertices = hull.points[hull.vertices]
    lo_v, hi_v = vertices.min(0), vertices.max(0)
    axes = [np.arange(int(lo_v[k]), int(hi_v[k]) + 1) for k in range(1, vertices.shape[1])]
    rows = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)  # y[, z]
    rhs = _HULL_TOL_CELLS - off[None, :]
    for k in range(rows.shape[1]):
        rhs = rhs - rest[None, :, k] * rows[:, k, None]
    upper = np.min(rhs[:, a > 0] / a[a > 0], axis=1)
    lower = np.max(rhs[:, a < 0] / a[a < 0], axis=1)
    row_ok = np.all(rhs[:, a == 0] >= 0, axis=1)
    lo = np.maximum(np.ceil(lower), lo_v[0]).astype(np.int64)
    hi = np.minimum(np.floor(upper), hi_v[0]).astype(np.int64)
    row_ok &= hi >= lo
    where = tuple(rows[row_ok, k] + origin[k + 1] for k in reversed(range(rows.shape[1])))  # ([z,] y)
    x0 = origin[0]
    return int((prefix[(*where, hi[row_ok] + x0 + 1)] - prefix[(*where, lo[row_ok] + x0)]).sum())


def _coplanar(pts: np.ndarray, normal: np.ndarray, active_box: np.ndarray) -> tuple[np.ndarray, int]:
    """Hull vertices ``(k, 3)`` and active-cell count of coplanar, non-collinear integer points.

    ``pts`` ``(m, 3)`` columns (x, y, z) in cells from the corner of ``active_box`` (its cluster's
    bounding box, ``(bz, by, bx)`` bool); ``normal`` an integer normal of their plane. The plane
    is mapped one to one onto the two axes other than the normal's largest component, where
    the 2-D polygon of :func:`_polygon` counts the active cells of the plane (for a cluster in
    one layer: exactly the 2-D hull and count of that layer).
    """
    k = int(np.argmax(np.abs(normal)))
    keep = [i for i in range(3) if i != k]
    level = int(normal @ pts[0])
    vertices2, hull2 = _polygon(pts[:, keep])
    size = active_box.shape[::-1]  # (bx, by, bz)
    u, v = np.meshgrid(np.arange(size[keep[0]]), np.arange(size[keep[1]]))  # (nv, nu)
    num = level - normal[keep[0]] * u - normal[keep[1]] * v
    w = num // normal[k]
    on = (num % normal[k] == 0) & (w >= 0) & (w < size[k])
    xyz = [None] * 3
    xyz[keep[0]], xyz[keep[1]], xyz[k] = u, v, np.where(on, w, 0)
    plane_active = on & active_box[xyz[2], xyz[1], xyz[0]]
    prefix = np.zeros((plane_active.shape[0], plane_active.shape[1] + 1), dtype=np.int64)
    np.cumsum(plane_active, axis=1, out=prefix[:, 1:])
    vertices = np.empty((len(vertices2), 3), dtype=np.int64)
    vertices[:, keep] = vertices2
    vertices[:, k] = (level - vertices2 @ normal[keep]) // normal[k]
    return vertices, _active_in_hull(hull2, prefix, (0, 0))


def _polyhedron(pts: np.ndarray, origin, prefix: np.ndarray, active_box: np.ndarray,
                mass: int) -> tuple[np.ndarray, int]:
    """Hull vertices ``(k, 3)`` (cells from the box corner) and active cells inside or on the
    hull of the integer points ``pts`` ``(m, 3)`` (columns x, y, z) of one slab cluster.

    ``origin`` = ``(x0, y0, z0)``, the box corner in the lattice; ``prefix`` the slab's row prefix
    sums of ``active`` (:func:`_active_in_hull`); ``active_box`` the active cells of the box.
    Degenerate sets fall back as :class:`Cluster` documents (exact integer tests, so Qhull never
    sees a flat input): one cell, a segment (filled, count = ``mass``), a plane polygon.
    """
    first, last = _ends(pts)
    far = last - first
    if not far.any():
        return first[None, :], mass
    cross = np.cross(pts - first, far)
    if not cross.any():
        # A 26-connected collinear set holds every lattice point of its segment.
        return np.stack([first, last]), mass
    normal = cross[np.flatnonzero(cross.any(axis=1))[0]]
    if not np.any((pts - first) @ normal):
        return _coplanar(pts, normal // np.gcd.reduce(normal), active_box)
    from scipy.spatial import ConvexHull

    hull = ConvexHull(pts)
    return pts[hull.vertices], _active_in_hull(hull, prefix, origin)


def _shape(labels: np.ndarray, box: tuple, origin: np.ndarray, label: int, mass: int,
           prefix: np.ndarray, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``(pts, vertices, inside)`` of one cluster: its cells and hull vertices (integer, columns
    x, y[, z], cells from ``origin``, the corner of its bounding box ``box``) and the active
    cells inside or on its hull."""
    pts = np.column_stack(np.nonzero(labels[box] == label)[::-1])
    if labels.ndim == 3:
        vertices, inside = _polyhedron(pts, origin, prefix, active[box], mass)
        return pts, vertices, inside
    vertices, hull = _polygon(pts)
    # A connected collinear set holds every lattice point of its segment, so fills it.
    return pts, vertices, mass if hull is None else _active_in_hull(hull, prefix, origin)


def analyse_clusters(
    lattice: np.ndarray,
    active: np.ndarray,
    cell_kpc: float,
    r_inner_kpc: float,
    r_outer_kpc: float,
    state: int = 3,
    connectivity: int | None = None,
    min_mass: int = 1,
    span_tol_kpc: float | None = None,
) -> list[Cluster]:
    """Clusters of ``state`` among the active cells and their polygons (docs/model.md §6).

    Per-cluster work is confined to its bounding box (``scipy.ndimage.find_objects``), and the
    hull's point count is done per row with prefix sums of ``active``: about 40 µs per cluster
    (2 × 10^4 clusters on the default 2000 × 2000 lattice in ≈ 1 s). On a slab the hull is the
    3-D convex hull of the cell centres (``scipy.spatial.ConvexHull``), its count done per row
    along x the same way; degenerate clusters (coplanar, collinear, one cell) fall back as
    :class:`~ghz_jax.analysis.Cluster` documents.

    Args:
        lattice: ``(ny, nx)``, or ``(N_z, ny, nx)`` on a slab, int states σ of one snapshot
            (uint8 in a results file).
        active: bool of ``lattice``'s shape, the GHZ annulus (docs/model.md §1; in every layer
            of a slab, e.g. ``Geometry.ghz``). Only active cells can belong to a cluster, and
            only active cells count in the filling factor's denominator.
        cell_kpc: cell side, kpc (``1 / R``).
        r_inner_kpc: inner GHZ radius, kpc.
        r_outer_kpc: outer GHZ radius, kpc; ``r_outer_kpc - r_inner_kpc`` is the width a
            spanning cluster must cover.
        state: the state whose clusters are analysed (default σ = 3, technological
            civilizations).
        connectivity: 8 or 4 on the plane, 26 or 6 on a slab; ``None`` (default): 8 on the
            plane, 26 on a slab; see :func:`~ghz_jax.analysis.label_clusters`.
        min_mass: clusters with fewer cells are skipped (their polygons are not built).
        span_tol_kpc: slack of the spanning test
            ``radial_span >= (r_outer - r_inner) - span_tol_kpc``, kpc **[assumed]**. The
            centres of active cells lie in ``[r_inner, r_outer)`` and never on both edges, so
            with no slack no cluster could ever span: a digital radial bar through the whole
            default GHZ falls 0.1-1.8 cells short of the width. ``None`` (default) means
            ``2 * cell_kpc``: one cell at each edge, so a cluster reaching the innermost and
            the outermost layer of active cells spans. Pass ``1e-9`` for the literal
            docs/model.md §6 rule.

    Returns:
        list of :class:`~ghz_jax.analysis.Cluster`, ordered by label (raster order of each
        cluster's first cell).

    Raises:
        ValueError: ``lattice`` and ``active`` are not 2-D or 3-D of one shape, or a bad
            ``connectivity``.
    """
    lattice = np.asarray(lattice)
    active = np.asarray(active, dtype=bool)
    if lattice.ndim not in (2, 3) or lattice.shape != active.shape:
        raise ValueError("lattice and active must be 2-D or 3-D of one shape, got "
                         f"{lattice.shape} and {active.shape}")
    from scipy import ndimage
    from scipy.spatial.distance import pdist

    labels, n = label_clusters((lattice == state) & active, connectivity)
    masses = np.bincount(labels.ravel(), minlength=n + 1)
    prefix = np.zeros((*active.shape[:-1], active.shape[-1] + 1), dtype=np.int64)
    np.cumsum(active, axis=-1, out=prefix[..., 1:])
    # Cell centres never reach both GHZ edges, hence the slack (see span_tol_kpc).
    span_tol = 2.0 * cell_kpc if span_tol_kpc is None else span_tol_kpc
    min_span = r_outer_kpc - r_inner_kpc - span_tol
    half = np.array(lattice.shape[::-1]) / 2  # (nx, ny[, nz]) / 2: the box is centred on the GC

    clusters = []
    for label, box in enumerate(ndimage.find_objects(labels), start=1):
        if masses[label] < min_mass:
            continue
        origin = np.array([s.start for s in box[::-1]])  # (x0, y0[, z0])
        pts, vertices, inside = _shape(labels, box, origin, label, int(masses[label]), prefix, active)
        lengthscale = float(pdist(vertices).max()) * cell_kpc if len(vertices) > 1 else 0.0
        centres = (pts + origin + 0.5 - half) * cell_kpc
        r = np.hypot(centres[:, 0], centres[:, 1])  # cylindrical on a slab
        hull_kpc = (vertices + (origin + 0.5 - half)) * cell_kpc
        hull_kpc.setflags(write=False)
        span = float(r.max() - r.min())
        clusters.append(
            Cluster(
                label=label,
                mass=int(masses[label]),
                hull=hull_kpc,
                filling=float(masses[label] / inside),
                lengthscale_kpc=lengthscale,
                r_min_kpc=float(r.min()),
                r_max_kpc=float(r.max()),
                radial_span_kpc=span,
                spanning=bool(span >= min_span),
            )
        )
    return clusters


def hull_footprint(hull: np.ndarray) -> np.ndarray:
    """The footprint of a cluster's hull on the Galactic plane, kpc (docs/model.md §6).

    Args:
        hull: a :attr:`Cluster.hull`, ``(k, 2)`` (the plane) or ``(k, 3)`` (a slab), kpc.

    Returns:
        ``(m, 2)`` float64 kpc, columns ``(x, y)``: a plane hull itself; for a slab the convex
        hull of the vertices' ``(x, y)``, counter-clockwise (m ≥ 3), or the two end points
        of a segment, or one point.
    """
    hull = np.asarray(hull, dtype=float)
    if hull.shape[1] == 2:
        return hull
    xy = np.unique(hull[:, :2], axis=0)
    if len(xy) < 3:
        return xy
    d, far = xy - xy[0], xy[-1] - xy[0]  # unique rows are sorted, so xy[-1] is an extreme
    # Vertices are lattice points in kpc: a cross product of a proper polygon is ≳ cell².
    if np.all(np.abs(d[:, 0] * far[1] - d[:, 1] * far[0]) <= 1e-9 * float(far @ far)):
        return xy[[0, -1]]
    from scipy.spatial import ConvexHull

    return xy[ConvexHull(xy).vertices]


def cluster_table(clusters: Sequence[Cluster]) -> dict[str, np.ndarray]:
    """Columns of a cluster list for writing or plotting (docs/model.md §6).

    Returns:
        dict of 1-D arrays, each ``(len(clusters),)``: ``mass`` (int64, cells), ``filling``
        (float64), ``lengthscale_kpc`` (float64, kpc), ``radial_span_kpc`` (float64, kpc),
        ``spanning`` (bool).
    """
    return {
        "mass": np.array([c.mass for c in clusters], dtype=np.int64),
        "filling": np.array([c.filling for c in clusters], dtype=float),
        "lengthscale_kpc": np.array([c.lengthscale_kpc for c in clusters], dtype=float),
        "radial_span_kpc": np.array([c.radial_span_kpc for c in clusters], dtype=float),
        "spanning": np.array([c.spanning for c in clusters], dtype=bool),
    }


def _as_masses(masses) -> np.ndarray:
    """Masses as a 1-D int64 array of positive integers."""
    arr = np.asarray(masses).ravel()
    if arr.size and (np.any(arr < 1) or np.any(arr != np.round(arr))):
        raise ValueError("masses must be positive integers (cell counts)")
    return arr.astype(np.int64)


def mass_function(masses) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative cluster mass function (docs/model.md §6).

    The paper's ``N(>S)`` ("clusters with more than S cells") is taken as the complementary
    cumulative count ``N(≥S)``, so that ``N_ge[0]`` is the number of clusters; on a log-log
    plot the two differ by one step in ``S`` only.

    ``masses`` is ``(n_clusters,)`` positive integers (cells).

    Returns:
        ``(S, N_ge)``: ``S`` ``(m,)`` int64 the distinct masses, ascending; ``N_ge`` ``(m,)``
        int64 the number of clusters with mass ≥ ``S``, non-increasing.

    Raises:
        ValueError: a mass that is not a positive integer.
    """
    m = np.sort(_as_masses(masses))
    S = np.unique(m)
    return S, (m.size - np.searchsorted(m, S, side="left")).astype(np.int64)


@dataclass(frozen=True)
class PowerLawFit:
    """A fit of the mass exponent ``α`` of ``N(>S) ∝ S^-α`` (docs/model.md §6).

    Attributes:
        alpha: the cumulative exponent ``α``.
        alpha_err: its standard error (regression error for ``"lsq"``, bootstrap for the MLE).
        s_min: lower end of the fit range (cells).
        s_max: upper end (cells): the ``s_max`` asked for, else the largest mass in the sample
            (``"lsq"``: in the range).
        n_used: ``"lsq"``: number of distinct masses (regression points); MLE: number of
            clusters.
        method: ``"lsq"``, ``"mle"`` (untruncated discrete power law) or ``"mle_truncated"``
            (normalised on ``[s_min, s_max]``).
    """

    alpha: float
    alpha_err: float
    s_min: int
    s_max: int
    n_used: int
    method: str


def fit_alpha_lsq(masses, s_min: int = 1, s_max: int | None = None) -> PowerLawFit:
    """Least-squares ``α`` from the cumulative mass function in log-log (docs/model.md §6).

    Fits ``log N(≥S) = const - α log S`` over the distinct masses ``s_min ≤ S ≤ s_max``
    (``N(≥S)`` counts all clusters, in range or not). ``alpha_err`` is the regression's
    standard error of the slope; the points of a cumulative are correlated, so it
    underestimates the true uncertainty.

    Args:
        masses: ``(n_clusters,)`` positive integers (cells).
        s_min: lower end of the fit range, cells (inclusive).
        s_max: upper end, cells (inclusive); ``None`` means no upper limit.

    Returns:
        The :class:`~ghz_jax.analysis.PowerLawFit`, ``method = "lsq"``.

    Raises:
        ValueError: fewer than 2 distinct masses lie in the range.
    """
    S, N = mass_function(masses)
    sel = (S >= s_min) & (S <= (np.inf if s_max is None else s_max))
    if sel.sum() < 2:
        raise ValueError(
            f"fit_alpha_lsq needs at least 2 distinct masses in [{s_min}, {s_max}], "
            f"got {int(sel.sum())}"
        )
    from scipy import stats

    reg = stats.linregress(np.log(S[sel]), np.log(N[sel]))
    return PowerLawFit(
        alpha=float(-reg.slope),
        alpha_err=float(reg.stderr),
        s_min=int(s_min),
        s_max=int(S[sel].max() if s_max is None else s_max),
        n_used=int(sel.sum()),
        method="lsq",
    )


def _tail(masses, s_min: int, s_max: int | None, caller: str) -> np.ndarray:
    """Masses in ``[s_min, s_max]``, at least 2 of them."""
    m = _as_masses(masses)
    m = m[(m >= s_min) & (m <= (np.iinfo(np.int64).max if s_max is None else s_max))]
    if m.size < 2:
        raise ValueError(f"{caller} needs at least 2 masses in [{s_min}, {s_max}], got {m.size}")
    return m


@contextmanager
def _quiet() -> Iterator[None]:
    """Silence what ``powerlaw`` says while it fits.

    ``verbose=0`` stops its prints and progress bars, but the distributions a ``Fit`` builds
    lazily still warn (start outside the search range, fit near a bound, divide by zero in the
    continuous start value when every mass equals ``s_min``, ``sigma`` deprecation): the results
    carry that information, so the warnings are dropped.
    """
    from scipy.optimize import OptimizeWarning

    with warnings.catch_warnings():
        for category in (UserWarning, RuntimeWarning, DeprecationWarning, OptimizeWarning):
            warnings.simplefilter("ignore", category)
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            yield


def _fit(m: np.ndarray, s_min: int | None, s_max: int | None = None):
    """``powerlaw.Fit`` of masses (cells) with the exact discrete power law (docs/model.md §6).

    ``discrete=True, estimate_discrete=False``: the Hurwitz-zeta likelihood maximised
    numerically, never the continuum formula of Clauset et al. (2009) eq. 3.7; ``γ`` searched in
    :data:`_GAMMA_BOUNDS`, a range shared by the truncated power law. ``s_min`` None: powerlaw's
    KS choice over every distinct mass but the largest. Call inside :func:`_quiet`; ``powerlaw``
    is imported here, not at module import, because it loads matplotlib.pyplot.
    """
    import powerlaw

    return powerlaw.Fit(
        np.asarray(m, dtype=float),
        discrete=True,
        xmin=None if s_min is None else float(s_min),
        xmax=None if s_max is None else float(s_max),
        estimate_discrete=False,
        parameter_ranges={"alpha": _GAMMA_BOUNDS},
        xmin_distance="D",
        verbose=0,
    )


def _gamma(m: np.ndarray, s_min: int, s_max: int | None) -> float:
    """powerlaw's discrete MLE of the density exponent γ of masses already in range."""
    return float(_fit(m, s_min, s_max).power_law.alpha)


def fit_alpha_mle(
    masses, s_min: int = 1, s_max: int | None = None, n_boot: int = 200, seed: int = 0
) -> PowerLawFit:
    """Discrete power-law maximum-likelihood ``α`` (Clauset et al. 2009; docs/model.md §6).

    Model: ``p(S) = S^-γ / Σ_{s=s_min}^{s_max} s^-γ`` for ``s_min ≤ S ≤ s_max``, fitted by the
    ``powerlaw`` package (Alstott, Bullmore & Plenz 2014, PLoS ONE 9, e85777) as
    ``powerlaw.Fit(masses, discrete=True, xmin=s_min, xmax=s_max, estimate_discrete=False)``:
    its discrete power law is normalised exactly by the Hurwitz zeta
    ``ζ(γ, s_min) - ζ(γ, s_max + 1)`` (no continuum approximation; ``estimate_discrete=False``
    stops the approximate closed form, eq. 3.7 of Clauset et al., that powerlaw would otherwise
    use for ``s_min ≥ 10``), and the likelihood is maximised by Nelder-Mead (tolerance 1e-4)
    over ``γ ∈ (1.0001, 6)``. An estimate at a bound means the data are not power-law-like
    there.

    The reported ``alpha = γ - 1`` (powerlaw's ``alpha`` is ``γ``) is the exponent of the
    cumulative ``N(≥S) ∝ S^-α`` (exact for the untruncated law at large S), so it is comparable
    with :func:`fit_alpha_lsq` and with the paper's ``α``.

    Args:
        masses: ``(n_clusters,)`` positive integers (cells).
        s_min: smallest mass fitted, cells; see :func:`~ghz_jax.analysis.choose_s_min_ks`.
        s_max: largest mass fitted, cells; ``None`` fits the untruncated law.
        n_boot: bootstrap resamples (with replacement, of the masses in range, each refitted
            by powerlaw) for ``alpha_err``; fewer than 2 give ``alpha_err = nan``.
        seed: seed of ``np.random.default_rng`` for the bootstrap.

    Returns:
        The :class:`~ghz_jax.analysis.PowerLawFit`, ``method`` ``"mle"`` or
        ``"mle_truncated"`` (with ``s_max``).

    Raises:
        ValueError: fewer than 2 masses lie in range.
    """
    m = _tail(masses, s_min, s_max, "fit_alpha_mle")
    rng = np.random.default_rng(seed)
    with _quiet():
        gamma = _gamma(m, s_min, s_max)
        boot = [_gamma(rng.choice(m, m.size), s_min, s_max) for _ in range(n_boot)]
    return PowerLawFit(
        alpha=gamma - 1.0,
        alpha_err=float(np.std(boot, ddof=1)) if n_boot > 1 else float("nan"),
        s_min=int(s_min),
        s_max=int(m.max() if s_max is None else s_max),
        n_used=int(m.size),
        method="mle" if s_max is None else "mle_truncated",
    )


def choose_s_min_ks(masses, candidates=None) -> int:
    """``s_min`` minimising the KS distance of the MLE fit (Clauset et al. 2009; docs/model.md §6).

    For each candidate, powerlaw fits the untruncated discrete law (as in
    :func:`~ghz_jax.analysis.fit_alpha_mle`) to the masses ≥ it and measures the KS distance
    ``D`` between the empirical and the model CDF, both taken as ``P(S < s)`` at the distinct
    masses of the tail. As in powerlaw's own choice, candidates whose fit is flagged (γ within
    0.01 of a search bound, or the optimiser failed) are passed over unless every one is.

    Args:
        masses: ``(n_clusters,)`` positive integers (cells).
        candidates: candidate ``s_min`` values (cells); default: every distinct mass but the
            largest, chosen among by ``powerlaw.Fit(masses, discrete=True)`` itself (its
            ``find_xmin``). Candidates leaving fewer than 2 masses are skipped.

    Returns:
        The chosen ``s_min`` (int, cells).

    Raises:
        ValueError: no candidate leaves at least 2 masses.
    """
    m = np.sort(_as_masses(masses))
    if candidates is None:
        if np.unique(m).size < 2:
            raise ValueError("choose_s_min_ks: no candidate s_min leaves at least 2 masses")
        with _quiet():
            return int(_fit(m, None).xmin)
    cands = [int(s) for s in candidates if m.size - np.searchsorted(m, int(s)) >= 2]
    if not cands:
        raise ValueError("choose_s_min_ks: no candidate s_min leaves at least 2 masses")
    with _quiet():
        fits = [_fit(m, s).power_law for s in cands]
    d = np.array([f.D for f in fits])
    valid = np.array([f.in_range() and not f.noise_flag for f in fits])
    if valid.any():
        d = np.where(valid, d, np.inf)
    return cands[int(np.argmin(d))]


#: The alternatives :func:`compare_tails` tests the power law against (powerlaw's names).
TAIL_ALTERNATIVES = ("lognormal", "exponential", "truncated_power_law")


@dataclass(frozen=True)
class TailComparison:
    """Is the tail of a mass function a power law? (Clauset et al. 2009 §5; docs/model.md §6).

    Attributes:
        alpha: the cumulative exponent ``α = γ - 1`` of the discrete power-law MLE on the tail.
        alpha_err: its asymptotic standard error ``(γ - 1)/√n_tail`` (powerlaw's
            ``standard_err``).
        s_min: start of the tail (cells): the one asked for, or powerlaw's KS choice.
        n_tail: number of clusters with mass ≥ ``s_min``.
        ks_distance: KS distance ``D`` between the tail and the fitted power law.
        loglik_ratio: ``{alternative: R}`` over :data:`TAIL_ALTERNATIVES`, the normalised
            log-likelihood ratio (power law over alternative); ``R > 0`` favours the power law.
        p_value: ``{alternative: p}``, the significance of the sign of ``R``; below ~0.05 the
            sign is meaningful, above it the data cannot tell the two apart.
    """

    alpha: float
    alpha_err: float
    s_min: int
    n_tail: int
    ks_distance: float
    loglik_ratio: Mapping[str, float]
    p_value: Mapping[str, float]


def compare_tails(masses, s_min: int | None = None) -> TailComparison:
    """Power law against lognormal, exponential and truncated power law (docs/model.md §6).

    With α ≈ 4 and clusters of a few cells, is ``N(≥S)`` a power law at all? Following
    Clauset, Shalizi & Newman (2009 §5), all through the ``powerlaw`` package:
    ``powerlaw.Fit(masses, discrete=True, xmin=s_min, estimate_discrete=False)`` fits the exact
    discrete power law (as :func:`~ghz_jax.analysis.fit_alpha_mle`) and the alternatives by
    maximum likelihood on the same tail ``S ≥ s_min``, and
    ``Fit.distribution_compare('power_law', alt, normalized_ratio=True)`` gives ``R`` and ``p``.
    The exponential (geometric) and the truncated power law ``S^-γ e^(-λS)`` (Lerch-phi
    normalisation, ``γ`` in the power law's range ``(1.0001, 6)``) are exactly discrete; the
    lognormal is discretised by powerlaw's ``discrete_normalization='round'`` (probability of
    ``[S - 1/2, S + 1/2]``). Lognormal and exponential are not nested in the power law: ``p`` is
    Vuong's two-sided normal test. The truncated power law nests it: ``p`` is the χ²₁ test of
    ``2R`` (Wilks), and ``R ≤ 0`` up to the optimisers' tolerance, so a small ``p`` there means a
    significant cutoff.

    Args:
        masses: ``(n_clusters,)`` positive integers (cells).
        s_min: start of the tail, cells; ``None``: powerlaw's KS choice (as
            :func:`~ghz_jax.analysis.choose_s_min_ks` with its default candidates).

    Returns:
        The :class:`~ghz_jax.analysis.TailComparison`.

    Raises:
        ValueError: fewer than 2 masses ≥ ``s_min``, or (``s_min`` None) fewer than 2 distinct
            masses.
    """
    if s_min is None:
        s_min = choose_s_min_ks(masses)
    m = _tail(masses, s_min, None, "compare_tails")
    with _quiet():
        fit = _fit(m, s_min)
        pl = fit.power_law
        tests = {
            alt: fit.distribution_compare("power_law", alt, normalized_ratio=True)
            for alt in TAIL_ALTERNATIVES
        }
    return TailComparison(
        alpha=float(pl.alpha) - 1.0,
        alpha_err=float(pl.standard_err),
        s_min=int(s_min),
        n_tail=int(m.size),
        ks_distance=float(pl.D),
        loglik_ratio=MappingProxyType({k: float(r) for k, (r, _) in tests.items()}),
        p_value=MappingProxyType({k: float(p) for k, (_, p) in tests.items()}),
    )


def alpha_over_epochs(
    snapshots: Mapping[int, np.ndarray] | Sequence[tuple[int, np.ndarray]],
    active: np.ndarray,
    state: int = 3,
    connectivity: int | None = None,
    method: str = "mle",
    s_min: int = 1,
    s_max: int | None = None,
    n_boot: int = 200,
    seed: int = 0,
    on_error: str = "raise",
    masses_fn=None,
) -> list[tuple[int, PowerLawFit | None]]:
    """Mass exponent ``α`` of the ``state`` clusters at each epoch (docs/model.md §6).

    docs/model.md §6 asks for α every 100 Myr over the last Gyr. Only masses are needed, so the
    polygons are not built.

    Args:
        snapshots: a mapping epoch → lattice, or a sequence of ``(epoch, lattice)``. Lattices
            are int arrays of ``active``'s shape, ``(ny, nx)`` or on a slab ``(N_z, ny, nx)``;
            epochs are steps (Myr). A lattice may also be a stack ``(k, *active.shape)``, e.g.
            the runs of one epoch: the clusters of each of the k lattices are labelled apart
            and their masses pooled (in stack order) into one fit.
        active: ``(ny, nx)`` bool, the GHZ annulus, or ``(N_z, ny, nx)`` on a slab (which
            also tells a slab from a stack of planes).
        state: the state whose clusters are fitted (default σ = 3), as in
            :func:`~ghz_jax.analysis.analyse_clusters`.
        connectivity: 8 or 4 on the plane, 26 or 6 on a slab (``None``, default: 8 or 26), as
            in :func:`~ghz_jax.analysis.analyse_clusters`.
        method: ``"mle"`` (:func:`~ghz_jax.analysis.fit_alpha_mle`, default) or ``"lsq"``
            (:func:`~ghz_jax.analysis.fit_alpha_lsq`).
        s_min: lower end of the fit range (cells), the same at every epoch.
        s_max: upper end (cells), or ``None``.
        n_boot: bootstrap resamples of the MLE (ignored by ``"lsq"``).
        seed: seed of the MLE's bootstrap (ignored by ``"lsq"``).
        on_error: what an epoch with too few clusters in range gives: ``"raise"`` a
            ``ValueError`` (default), or ``"none"`` ``None`` in place of its fit.
        masses_fn: ``(epoch, lattice) → masses`` in place of the labelling on ``active``'s
            box (the polar lattice's, whose neighbours turn with the epoch: docs/model.md
            §19.3); ``None`` (default) for the box.

    Returns:
        list of ``(epoch, PowerLawFit or None)``, ascending in epoch.

    Raises:
        ValueError: an unknown ``method`` or ``on_error``, or (naming the epoch, with
            ``on_error="raise"``) a snapshot with too few clusters in range to fit.
    """
    if method not in ("mle", "lsq"):
        raise ValueError(f"method must be 'mle' or 'lsq', got {method!r}")
    if on_error not in ("raise", "none"):
        raise ValueError(f"on_error must be 'raise' or 'none', got {on_error!r}")
    items = snapshots.items() if isinstance(snapshots, Mapping) else snapshots
    active = np.asarray(active, dtype=bool)
    fits = []
    for epoch, lattice in sorted(items, key=lambda item: item[0]):
        if masses_fn is None:
            masses = _stack_masses(np.asarray(lattice), active, state, connectivity)
        else:
            masses = masses_fn(epoch, np.asarray(lattice))
        try:
            if method == "mle":
                fit = fit_alpha_mle(masses, s_min, s_max, n_boot=n_boot, seed=seed)
            else:
                fit = fit_alpha_lsq(masses, s_min, s_max)
        except ValueError as err:
            if on_error == "raise":
                raise ValueError(f"epoch {epoch}: {err}") from err
            fit = None
        fits.append((int(epoch), fit))
    return fits


def _stack_masses(lattice: np.ndarray, active: np.ndarray, state: int,
                  connectivity: int | None) -> np.ndarray:
    """Cluster masses of one lattice of ``active``'s shape, or of each lattice of a stack
    ``(k, *active.shape)`` pooled."""
    masses = []
    for lat in lattice.reshape(-1, *active.shape):
        labels, n = label_clusters((lat == state) & active, connectivity)
        masses.append(np.bincount(labels.ravel(), minlength=n + 1)[1:])
    return np.concatenate(masses)

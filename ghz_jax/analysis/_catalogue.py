"""A catalogue of every TC cluster of an ensemble's snapshots (docs/model.md §6).

One row per cluster, for every tensor point, run and snapshot epoch: its mass, hull area,
filling factor, lengthscale, radial span and centroid. The per-cluster values are those of
:func:`~ghz_jax.analysis.analyse_clusters` and :func:`~ghz_jax.analysis.cluster_table`; the
hull area (shoelace formula on :attr:`Cluster.hull`; on a slab on its footprint on the
Galactic plane, :func:`~ghz_jax.analysis.hull_footprint`) and the centroid (mean of the cell
centres, over the labels of :func:`~ghz_jax.analysis.label_clusters`, which
:func:`analyse_clusters` uses too; on a slab also its height ``z_kpc``) are added here. The table is a tidy
:class:`xarray.Dataset` on one ``cluster`` dimension, ready for ``to_dataframe()`` or
:func:`write_catalogue` (netCDF-4 / HDF5 via h5netcdf).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import xarray as xr

from ..ensemble import Ensemble, write_atomically
from ._clusters import (
    Cluster,
    cluster_table,
    hull_footprint,
    label_clusters,
)
from ._polar_clusters import label_polar_clusters, snapshot_clusters, snapshot_connectivity
from ._readers import disk_age_of, geometry_of, step_myr_of, step_of

__all__ = ["CATALOGUE_FORMAT", "cluster_catalogue", "hull_area_kpc2", "point_catalogue", "write_catalogue"]

#: The ``format`` attribute of a catalogue file.
CATALOGUE_FORMAT = "ghz_jax-clusters-1"

# name: (long_name, units) of each per-cluster column, in file order.
_COLUMNS = {
    "mass": ("cluster mass S: number of cells in the cluster", "1"),
    "hull_area_kpc2": ("area of the convex hull of the cluster's cell centres", "kpc2"),
    "filling": ("filling factor: S / active cells inside or on the hull", "1"),
    "lengthscale_kpc": ("cluster lengthscale: largest distance between hull vertices", "kpc"),
    "radial_span_kpc": ("radial span: r_max - r_min of the cell centres", "kpc"),
    "r_min_kpc": ("smallest galactocentric radius of the cell centres", "kpc"),
    "r_max_kpc": ("largest galactocentric radius of the cell centres", "kpc"),
    "x_kpc": ("centroid x of the cell centres (Galactic Centre at 0)", "kpc"),
    "y_kpc": ("centroid y of the cell centres (Galactic Centre at 0)", "kpc"),
    "spanning": ("whether the cluster spans the GHZ radially (1) or not (0)", "1"),
}
# What a slab's catalogue says otherwise or more (docs/model.md §17): 3-D hulls, cylindrical r.
_SLAB_COLUMNS = {
    "hull_area_kpc2": ("area of the footprint on the Galactic plane of the 3-D convex hull of "
                       "the cluster's cell centres", "kpc2"),
    "lengthscale_kpc": ("cluster lengthscale: largest 3-D distance between hull vertices", "kpc"),
    "radial_span_kpc": ("radial span: r_max - r_min of the cylindrical radii of the cell centres",
                        "kpc"),
    "z_kpc": ("centroid z of the cell centres (height above the Galactic mid-plane)", "kpc"),
}


def _columns(layers: int) -> dict[str, tuple[str, str]]:
    """``{name: (long_name, units)}`` of the per-cluster columns, in file order: those of the
    plane, and on a slab (``layers`` ≥ 1) their 3-D meanings and ``z_kpc`` after ``y_kpc``."""
    if not layers:
        return _COLUMNS
    cols = {}
    for name, meta in _COLUMNS.items():
        cols[name] = _SLAB_COLUMNS.get(name, meta)
        if name == "y_kpc":
            cols["z_kpc"] = _SLAB_COLUMNS["z_kpc"]
    return cols


def hull_area_kpc2(cluster: Cluster) -> float:
    """Area of a cluster's convex hull of cell centres, kpc² (0 for fewer than 3 vertices).

    Args:
        cluster: a :class:`~ghz_jax.analysis.Cluster`; its ``hull`` is ``(k, 2)`` kpc, or
            ``(k, 3)`` on a slab.

    Returns:
        The shoelace area of the hull polygon, kpc² (float); on a slab, of the hull's
        footprint on the Galactic plane (:func:`~ghz_jax.analysis.hull_footprint`).
    """
    h = hull_footprint(cluster.hull)
    if len(h) < 3:
        return 0.0
    x, y = h[:, 0], h[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _centroids(lattice: np.ndarray, active: np.ndarray, cell_kpc: float, state: int,
               connectivity: int) -> tuple[np.ndarray, ...]:
    """``(x, y)`` centroids (kpc) of every cluster, indexed by label (index 0 unused); on a slab
    ``(x, y, z)``, ``z`` the height above the mid-plane."""
    labels, n = label_clusters((lattice == state) & active, connectivity)
    mass = np.bincount(labels.ravel(), minlength=n + 1).astype(float)
    mass[0] = 1.0
    # np.indices gives ([iz,] iy, ix); the centroids come out as (x, y[, z]).
    return tuple(
        np.bincount(labels.ravel(), weights=((i + 0.5 - size / 2) * cell_kpc).ravel(), minlength=n + 1) / mass
        for i, size in zip(np.indices(labels.shape)[::-1], labels.shape[::-1]))


def _polar_centroids(lattice: np.ndarray, geo, step: int, dt_myr: float, state: int) -> tuple[np.ndarray, ...]:
    """:func:`_centroids` on the polar lattice: of the cells' true centres at ``step``."""
    labels, n = label_polar_clusters(lattice == state, geo, step, dt_myr)
    mass = np.bincount(labels, minlength=n + 1).astype(float)
    mass[0] = 1.0
    xy = geo.positions_kpc(step, dt_myr)
    return tuple(np.bincount(labels, weights=xy[:, k], minlength=n + 1) / mass for k in range(2))


def _snapshot_rows(clusters, lattice: np.ndarray, geo, state: int, connectivity: int,
                   step: int = 0, dt_myr: float = 1.0) -> dict[str, np.ndarray]:
    """The catalogue columns, plus ``label``, of the ``clusters`` of one ``(ny, nx)`` lattice
    (or ``(N_z, ny, nx)`` slab: with ``z_kpc``; or ``(N,)`` polar one at ``step``)."""
    table = cluster_table(clusters)
    labels = np.array([c.label for c in clusters], dtype=np.int64)
    if lattice.ndim == 1:
        centroids = _polar_centroids(lattice, geo, step, dt_myr, state)
    else:
        centroids = _centroids(lattice, geo.active, geo.cell_kpc, state, connectivity)
    table.update(
        label=labels,
        hull_area_kpc2=np.array([hull_area_kpc2(c) for c in clusters], dtype=float),
        r_min_kpc=np.array([c.r_min_kpc for c in clusters], dtype=float),
        r_max_kpc=np.array([c.r_max_kpc for c in clusters], dtype=float),
        **{f"{axis}_kpc": c[labels] for axis, c in zip("xyz", centroids)},
    )
    return table


def _dataset(ensemble: Ensemble, geo, parts: list[dict], keys: list[np.ndarray], *, state: int,
             connectivity: int, min_mass: int, span_tol_kpc: float | None, epochs, n_points: int) -> xr.Dataset:
    """The catalogue Dataset of the rows ``parts`` (one per snapshot and run, ≥ 1) keyed by
    ``keys`` ((3, rows) point, run id, epoch each), with the settings they were found with."""
    key = np.concatenate(keys, axis=1).astype(np.int64)
    columns = _columns(geo.layers)
    col = {name: np.concatenate([part[name] for part in parts]) for name in (*columns, "label")}
    col["spanning"] = col["spanning"].astype(np.uint8)
    coords = {
        "point": ("cluster", key[0].astype(np.int32), {"long_name": "tensor point index", "units": "1"}),
        "run": ("cluster", key[1], {"long_name": "Monte Carlo run id", "units": "1"}),
        "epoch": ("cluster", key[2].astype(np.int32), {"long_name": "snapshot epoch: time since the "
                                                       "start of the model", "units": "Myr"}),
        "disk_age_gyr": ("cluster", np.asarray(disk_age_of(ensemble, key[2]), dtype=float),
                         {"long_name": "thin-disk age of the snapshot epoch", "units": "Gyr"}),
        "label": ("cluster", col.pop("label"), {"long_name": "cluster label in its snapshot", "units": "1"}),
    }
    data = {name: ("cluster", col[name], {"long_name": ln, "units": u}) for name, (ln, u) in columns.items()}
    attrs = {
        "format": CATALOGUE_FORMAT, "title": "ghz_jax cluster catalogue (docs/model.md §6)",
        "state": state, "connectivity": connectivity, "min_mass": min_mass,
        "span_tol_kpc": 2.0 * geo.cell_kpc if span_tol_kpc is None else float(span_tol_kpc),
        "cells_per_kpc": geo.cells_per_kpc, "r_inner_kpc": geo.r_inner_kpc, "r_outer_kpc": geo.r_outer_kpc,
        "snapshot_epochs": np.array(epochs, dtype=np.int32),
        "n_points": n_points, "n_runs": ensemble.census.shape[1], "first_run": _first_run(ensemble),
        **({"layers": geo.layers} if geo.layers else {}),
    }
    return xr.Dataset(data, coords, attrs)


def _first_run(ensemble: Ensemble) -> int:
    """The run id of an ensemble's first run (its ``run.first_run``; 0 when not recorded)."""
    return int(ensemble.config.get("run", {}).get("first_run", ensemble.metadata.get("first_run", 0)))


def point_catalogue(ensemble: Ensemble, point: int, epoch: int, clusters: list[list[Cluster]],
                    connectivity: int | None = None, state: int = 3, min_mass: int = 1,
                    span_tol_kpc: float | None = None) -> xr.Dataset:
    """The catalogue of one tensor point at one snapshot epoch, from its clusters already found.

    What :func:`~ghz_jax.analysis.analyse` keeps, so that every per-cluster number it and the
    figures use comes from the catalogue's rows (the rows of :func:`cluster_catalogue` for
    that point and epoch).

    Args:
        ensemble: the ensemble, with a snapshot at ``epoch``.
        point: the tensor point.
        epoch: the snapshot epoch (step, Myr).
        clusters: per run, the :class:`~ghz_jax.analysis.Cluster` list of
            :func:`~ghz_jax.analysis.analyse_clusters` on that run's lattice at ``epoch`` with
            the settings given here.
        connectivity, state, min_mass, span_tol_kpc: those settings (``connectivity`` None:
            the model's, 8 on the plane, 26 on a slab).

    Returns:
        The :class:`xarray.Dataset` of :func:`cluster_catalogue`, restricted to ``point`` and
        ``epoch`` (its ``n_points`` attribute is 1).
    """
    geo = geometry_of(ensemble)
    connectivity = snapshot_connectivity(connectivity, geo)
    lattice = ensemble.snapshots[epoch]["lattice"][point]
    first = _first_run(ensemble)
    where = (step_of(ensemble, epoch), step_myr_of(ensemble))
    parts = [_snapshot_rows(cl, lattice[r], geo, state, connectivity, *where)
             for r, cl in enumerate(clusters)]
    keys = [np.full((3, part["mass"].size), [[point], [first + r], [epoch]]) for r, part in enumerate(parts)]
    return _dataset(ensemble, geo, parts, keys, state=state, connectivity=connectivity, min_mass=min_mass,
                    span_tol_kpc=span_tol_kpc, epochs=[epoch], n_points=1)


def cluster_catalogue(ensemble: Ensemble, connectivity: int | None = None, state: int = 3, min_mass: int = 1,
                      span_tol_kpc: float | None = None) -> xr.Dataset:
    """Every cluster of every snapshot of an ensemble, as one tidy table (docs/model.md §6).

    Rows are ordered by epoch, then point, then run, then label (raster order of the
    cluster's first cell), one :func:`~ghz_jax.analysis.analyse_clusters` call per snapshot.

    Args:
        ensemble: the ensemble; its snapshots ``{epoch: {"lattice": (points, runs, ny, nx)}}``
            (``(points, runs, N_z, ny, nx)`` on a slab) are analysed on the geometry of
            :func:`~ghz_jax.analysis.geometry_of`.
        connectivity: 8 or 4 on the plane, 26 or 6 on a slab; ``None`` (default): 8 or 26, as
            in :func:`~ghz_jax.analysis.analyse_clusters`.
        state: the state whose clusters are catalogued (default σ = 3, TCs).
        min_mass: smallest mass catalogued, cells.
        span_tol_kpc: slack of the spanning test, kpc (None: 2 cells), as in
            :func:`~ghz_jax.analysis.analyse_clusters`.

    Returns:
        An :class:`xarray.Dataset` on the dimension ``cluster`` (n rows, 0 without clusters):
        coordinates ``point`` (tensor point index), ``run`` (run id, as in the results file),
        ``epoch`` (step, Myr), ``disk_age_gyr`` (Gyr) and ``label``; variables ``mass``
        (int64, cells), ``hull_area_kpc2`` (kpc²), ``filling`` (1), ``lengthscale_kpc``,
        ``radial_span_kpc``, ``r_min_kpc``, ``r_max_kpc``, ``x_kpc``, ``y_kpc`` (float64, kpc)
        and ``spanning`` (uint8, 0/1), each with ``long_name`` and ``units``; on a slab also
        ``z_kpc`` (kpc), with the hull area that of the 3-D hull's footprint on the plane, the
        lengthscale 3-D and the radii cylindrical. Attributes record the settings (the
        connectivity used, never None), the snapshot epochs and the numbers of points and
        runs (so an epoch without clusters is known to have been looked at); on a slab also
        ``layers`` (N_z).

    Raises:
        ValueError: the ensemble has no snapshots, or a bad ``connectivity``.
    """
    if not ensemble.snapshots:
        raise ValueError("no snapshots in this ensemble: record some with run.snapshot_epochs")
    geo = geometry_of(ensemble)
    connectivity = snapshot_connectivity(connectivity, geo)
    points, runs = ensemble.census.shape[:2]
    first = _first_run(ensemble)
    parts, keys = [], []
    for epoch in sorted(ensemble.snapshots):
        lattice = ensemble.snapshots[epoch]["lattice"]
        where = (step_of(ensemble, epoch), step_myr_of(ensemble))
        for p in range(points):
            for r in range(runs):
                clusters = snapshot_clusters(lattice[p, r], geo, *where, connectivity, state=state,
                                             min_mass=min_mass, span_tol_kpc=span_tol_kpc)
                rows = _snapshot_rows(clusters, lattice[p, r], geo, state, connectivity, *where)
                parts.append(rows)
                keys.append(np.full((3, rows["mass"].size), [[p], [first + r], [epoch]]))
    return _dataset(ensemble, geo, parts, keys, state=state, connectivity=connectivity, min_mass=min_mass,
                    span_tol_kpc=span_tol_kpc, epochs=sorted(ensemble.snapshots), n_points=points)


def write_catalogue(catalogue: xr.Dataset, path: str | os.PathLike) -> Path:
    """Write a catalogue to a netCDF-4 / HDF5 file (h5netcdf engine), atomically.

    Args:
        catalogue: the Dataset of :func:`cluster_catalogue`.
        path: the file; written to ``<path>.tmp`` first and moved into place
            (:func:`~ghz_jax.ensemble.write_atomically`).

    Returns:
        ``path``, as a :class:`~pathlib.Path`.
    """
    encoding = {name: {"_FillValue": None} for name, v in catalogue.variables.items() if v.dtype.kind == "f"}
    # Built in memory, so a full disk fails in a plain write, never inside HDF5.
    return write_atomically(path, catalogue.to_netcdf(engine="h5netcdf", encoding=encoding),
                            "the cluster catalogue")

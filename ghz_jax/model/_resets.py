"""Reset events (k = 5): type II supernovae and gamma-ray bursts, docs/model.md §5.

Each class is a Poisson process on the annulus whose per-cell hit rate follows the star
formation history, ``Γ_X(t) = Γ_X,0 · SFR(a(t)) / SFR(0)``. An event's centre is uniform over
the active cells; a supernova hits that one cell, a GRB every cell whose centre lies within
``grb_radius_kpc`` of it. The expected number of events in a step is therefore
``Γ_X(t) · V / A_X`` with ``V`` the active cells (``V0``, or those of the colonizable disk,
docs/model.md §16) and ``A_X`` the footprint in cells, so the per-cell hit rate is ``Γ_X`` away
from the edges of the active region (a disc centred near an edge loses its outside part).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import ParameterError, Problem
from ._galaxy import Galaxy
from ._polar import PolarGeometry, footprint, footprint_cells, polar_tables


@dataclass(frozen=True)
class Resets:
    """Reset-event configuration (docs/model.md §5; rates are calibration knobs, not measurements).

    The ``[resets]`` keys of the configuration; bad values raise a
    :class:`~ghz_jax.model.ParameterError` (kind ``"Resets"``) naming every one.

    Attributes:
        sn_rate: supernova hit rate today, ``Γ_SN,0``, per cell per Myr, in ``[0, MAX_RATE]``
            (default 1e-4; 0 switches the class off).
        grb_rate: gamma-ray-burst hit rate today, ``Γ_GRB,0``, per cell per Myr, in
            ``[0, MAX_RATE]`` (default 1e-4).
        grb_radius_kpc: GRB footprint radius, kpc, in ``[0, MAX_GRB_RADIUS_KPC]`` (default
            0.093, the area-equivalent disc of a beamed burst).
        correlated: ``True`` (default) draws spatially correlated events; ``False`` replaces
            them by independent per-cell coin flips at the same per-cell rate (an explicit
            approximation, docs/model.md §5).
    """

    sn_rate: float = 1e-4
    grb_rate: float = 1e-4
    grb_radius_kpc: float = 0.093
    correlated: bool = True

    #: Largest ``sn_rate`` and ``grb_rate``, per cell per Myr: at 100 hits per cell per Myr every
    #: cell is hit in every step (``1 − exp(−100 · 0.44) = 1`` in float64 even at the shipped
    #: SFR's lowest ratio), so a larger rate changes nothing but the event buffers (docs/model.md
    #: §5, "Fixed buffer"), which grow with it; it is most likely a unit mistake.
    MAX_RATE: ClassVar[float] = 100.0
    #: Largest ``grb_radius_kpc``, kpc: the default outer radius of the GHZ annulus (§1).
    #: A burst that large sterilises a region the size of the Galactic disc; its footprint of
    #: ``π (radius · cells_per_kpc)²`` cells enters every step's buffers (§5), and a radius in pc
    #: typed as kpc (93 for 0.093) is the likely mistake.
    MAX_GRB_RADIUS_KPC: ClassVar[float] = 10.0

    def __post_init__(self):
        problems = []
        top = self.MAX_RATE
        for name in ("sn_rate", "grb_rate"):
            v = getattr(self, name)
            if not (0.0 <= v < np.inf):
                problems.append(Problem(name, f"must be finite and >= 0 (per cell per Myr; "
                                        f"allowed [0, {top:g}])", v, f"[0, {top:g}]"))
            elif v > top:
                problems.append(Problem(
                    name, f"must be <= {top:g} per cell per Myr (allowed [0, {top:g}]): at "
                    f"{top:g} every cell is already hit in every step", v, f"[0, {top:g}]"))
        r, top = self.grb_radius_kpc, self.MAX_GRB_RADIUS_KPC
        if not (0.0 <= r < np.inf):
            problems.append(Problem("grb_radius_kpc", f"must be finite and >= 0 (kpc; allowed "
                                    f"[0, {top:g}])", r, f"[0, {top:g}]"))
        elif r > top:
            problems.append(Problem(
                "grb_radius_kpc", f"must be <= {top:g} kpc (allowed [0, {top:g}]: a disc as large as "
                "the default GHZ; a radius in pc typed as kpc?)", r, f"[0, {top:g}]"))
        if problems:
            raise ParameterError("Resets", problems)


def disc_offsets(radius_cells: float) -> np.ndarray:
    """``(2m+1, 2m+1)`` bool footprint of cells whose centre is within ``radius_cells``."""
    m = int(np.floor(radius_cells))
    d = np.arange(-m, m + 1)
    return (d[None, :] ** 2 + d[:, None] ** 2) <= radius_cells**2 + 1e-9


def footprint_reach(radius_cells: float, layers: int = 0) -> int:
    """Largest ``|dz|`` of a GRB footprint's offsets: 0 on the plane, else the ball's radius in
    whole cells capped at ``layers − 1`` (no centre in the slab reaches further)."""
    return min(int(np.floor(radius_cells)), layers - 1) if layers else 0


def footprint_offsets(radius_cells: float, layers: int = 0) -> np.ndarray:
    """``(3, A)`` int64 ``(dz, dy, dx)`` offsets of a GRB's footprint (docs/model.md §5, §17):
    the disc of :func:`disc_offsets` on the plane (``dz = 0``); on a slab of ``layers`` layers
    the ball of cells within ``radius_cells``, less the offsets that no centre in the slab can
    reach (``|dz| ≥ layers``), so one layer's footprint is the plane's disc."""
    disc = disc_offsets(radius_cells)
    m = disc.shape[0] // 2
    if not layers:
        dy, dx = np.nonzero(disc)
        return np.stack([np.zeros_like(dy), dy - m, dx - m])
    top = footprint_reach(radius_cells, layers)
    d = np.arange(-m, m + 1)
    dz = np.arange(-top, top + 1)
    ball = (dz[:, None, None] ** 2 + d[None, :, None] ** 2 + d[None, None, :] ** 2
            <= radius_cells**2 + 1e-9)
    z, y, x = np.nonzero(ball)
    return np.stack([z - top, y - m, x - m])


def _capacity(mean_max: float) -> int:
    # Poisson(λ) exceeds λ + 10√λ + 10 with probability < 1e-15 for every λ: a fixed buffer
    # that never truncates in practice keeps shapes static under jit.
    return int(np.ceil(mean_max + 10.0 * np.sqrt(mean_max) + 10.0))


def disc_size(radius_cells: float, dz: int = 0) -> int:
    """Cells of :func:`disc_offsets` ``(radius_cells)``, counted row by row in ``O(radius)``
    memory (the mask itself has ``(2m+1)²`` cells; the rows go in blocks of 2^20); the same
    comparison, so the same count. With ``dz`` the cells of the ball's layer at that offset
    (the comparison of :func:`footprint_offsets`)."""
    m = int(np.floor(radius_cells))
    top = radius_cells**2 + 1e-9 - dz * dz
    if top < 0:
        return 0
    total = 0
    for first in range(-m, m + 1, 2**20):
        d2 = np.arange(first, min(first + 2**20, m + 1)) ** 2
        k = np.floor(np.sqrt(np.maximum(top - d2, 0.0))).astype(np.int64)
        k += (d2 + (k + 1) ** 2) <= top  # the float root may be one off either way
        k -= (d2 + k**2) > top
        total += int(np.where(d2 <= top, 2 * np.minimum(k, m) + 1, 0).sum())
    return total


def footprint_size(radius_cells: float, layers: int = 0) -> int:
    """Cells of :func:`footprint_offsets` in ``O(radius)`` memory."""
    if not layers:
        return disc_size(radius_cells)
    top = footprint_reach(radius_cells, layers)
    return sum(disc_size(radius_cells, dz) for dz in range(-top, top + 1))


def _footprint_cells(resets: Resets, galaxy: Galaxy) -> tuple[float, int]:
    """``(A, slots)``: a GRB footprint's cells ``A_X`` (for the rate) and its buffer slots:
    the disc's cells on the Cartesian lattice (both), on the polar one its mean over centres
    and phases and the cells searched (docs/model.md §19.1)."""
    geo = galaxy.geometry
    if isinstance(geo, PolarGeometry):
        fp = footprint(geo, resets.grb_radius_kpc / geo.cell_kpc)
        return fp.mean_cells, fp.slots
    size = footprint_size(resets.grb_radius_kpc * geo.cells_per_kpc, geo.layers)
    return size, size


def hit_buffer_sizes(resets: Resets, galaxy: Galaxy) -> tuple[int, int, int]:
    """``(cap_sn, cap_grb, footprint)``: the event buffers of :func:`make_hit_indices`.

    The slots of the supernova and GRB centre buffers (docs/model.md §5, "Fixed buffer"; 0 for
    a class switched off) and the cells of one GRB footprint's buffer, from the configuration
    alone: no lattice-sized array is built (the memory estimate uses it before any work starts).
    ``make_hit_indices(...).capacity == cap_sn + cap_grb · footprint``."""
    geo = galaxy.geometry
    # Events fall on every active cell (docs/model.md §16), at the slab's density (§17).
    V = geo.weighted_active
    area, slots = _footprint_cells(resets, galaxy)
    # Expected events per step today; a step is dt_myr Myr (docs/model.md §18).
    lam_sn = resets.sn_rate * galaxy.dt_myr * V
    lam_grb = resets.grb_rate * galaxy.dt_myr * V / area
    top = float(galaxy.sfr_ratio().max())
    cap_sn = _capacity(lam_sn * top) if lam_sn > 0 else 0
    cap_grb = _capacity(lam_grb * top) if lam_grb > 0 else 0
    return cap_sn, cap_grb, slots


def make_hit_indices(resets: Resets, galaxy: Galaxy):
    """Factory: a pure ``hit_indices(key, t)`` giving the cells hit in step ``t``.

    Correlated events only. The result is ``(capacity,)`` int32 flat box indices; unused
    entries and footprint cells off the annulus hold the sentinel (the box's cell count), and
    a cell may appear more than once (hit twice). On a slab an event's layer is drawn ∝ the
    layer's density (docs/model.md §17), from its own stream, so one layer draws as the plane.

    The buffer sizes follow docs/model.md §5 ("Fixed buffer"); ``hit_indices.capacity`` is
    the length of the result. Raises ``ValueError`` when ``resets.correlated`` is False."""
    if not resets.correlated:
        raise ValueError("make_hit_indices: resets.correlated is False (hits are per-cell coin flips)")
    geo = galaxy.geometry
    N, V = geo.n_cells, geo.weighted_active
    ratio = jax.device_put(np.asarray(galaxy.sfr_ratio(), np.float32))
    area, slots = _footprint_cells(resets, galaxy)
    lam_sn = resets.sn_rate * galaxy.dt_myr * V  # expected SN per step today (§18)
    lam_grb = resets.grb_rate * galaxy.dt_myr * V / area
    cap_sn, cap_grb, _ = hit_buffer_sizes(resets, galaxy)
    # device_put, not jnp.asarray (a compiled program per array in JAX 0.10).
    plane_index = jax.device_put(geo.plane_active_index)
    n_plane = geo.plane_active_index.size
    layer_cdf = jax.device_put(np.cumsum(geo.layer_weight / geo.layer_weight.sum()).astype(np.float32))
    spread = _polar_discs(resets, galaxy) if isinstance(geo, PolarGeometry) else _box_discs(resets, geo)

    def centres(key, lam, cap):
        k_n, k_c = jax.random.split(key)
        count = jax.random.poisson(k_n, lam)
        idx = plane_index[jax.random.randint(k_c, (cap,), 0, n_plane)]
        if geo.layers:
            u = jax.random.uniform(jax.random.fold_in(k_c, 1), (cap,))
            z = jnp.minimum(jnp.searchsorted(layer_cdf, u, side="right"), geo.layers - 1)
            idx = z.astype(jnp.int32) * (geo.n * geo.n) + idx
        return idx, jnp.arange(cap) < count

    def hit_indices(key, t):
        k_sn, k_grb = jax.random.split(key)
        out = []
        if cap_sn:
            idx, valid = centres(k_sn, lam_sn * ratio[t], cap_sn)
            out.append(jnp.where(valid, idx, N))
        if cap_grb:
            idx, valid = centres(k_grb, lam_grb * ratio[t], cap_grb)
            out.append(spread(jnp.where(valid, idx, N), t).ravel())
        return jnp.concatenate(out) if out else jnp.full((0,), N, jnp.int32)

    hit_indices.capacity = cap_sn + cap_grb * slots
    return hit_indices


def _box_discs(resets: Resets, geo):
    """``(centres (K,), t) → (K, A)`` flat indices of the footprints of bursts at the box cells
    ``centres`` (sentinel ``N``: none, or off the active cells)."""
    n, N = geo.n, geo.n_cells
    active_flat = jax.device_put(np.append(geo.active.ravel(), False))
    offsets = footprint_offsets(resets.grb_radius_kpc * geo.cells_per_kpc, geo.layers)
    dz, dy, dx = (jax.device_put(a) for a in offsets)

    def spread(idx, t):
        z = idx[:, None] // (n * n) + dz[None, :]
        y = idx[:, None] // n % n + dy[None, :]
        x = idx[:, None] % n + dx[None, :]
        inside = ((idx[:, None] < N) & (z >= 0) & (z < geo.n_layers) & (y >= 0) & (y < n)
                  & (x >= 0) & (x < n))
        flat = jnp.where(inside, (z * n + y) * n + x, N)
        return jnp.where(active_flat[flat], flat, N)

    return spread


def _polar_discs(resets: Resets, galaxy: Galaxy):
    """:func:`_box_discs` on the polar lattice: the cells within the radius at the rotated
    positions of step ``t`` (docs/model.md §19.1)."""
    geo = galaxy.geometry
    pt = polar_tables(geo, galaxy.dt_myr)
    fp = footprint(geo, resets.grb_radius_kpc / geo.cell_kpc)
    return lambda idx, t: footprint_cells(pt, fp, idx, t)


def make_hit_fn(resets: Resets, galaxy: Galaxy):
    """Factory: a pure ``hit_fn(key, t)`` → bool mask (of the lattice's shape) of the cells hit
    in step ``t``.

    ``t`` may be traced. Inactive cells are never hit; on a slab the rate follows the layer's
    density (docs/model.md §17)."""
    geo = galaxy.geometry
    shape = geo.shape
    active = jax.device_put(geo.active)
    ratio = jax.device_put(np.asarray(galaxy.sfr_ratio(), np.float32))

    if not resets.correlated:
        density = jax.device_put(geo.layer_weight.astype(np.float32)[:, None, None]) if geo.layers else 1.0

        def independent_hits(key, t):
            p = -jnp.expm1(-(resets.sn_rate + resets.grb_rate) * galaxy.dt_myr * ratio[t] * density)
            return (jax.random.uniform(key, shape) < p) & active

        return independent_hits

    hit_indices = make_hit_indices(resets, galaxy)

    def hit_fn(key, t):
        hit = jnp.zeros(geo.n_cells, bool).at[hit_indices(key, t)].set(True, mode="drop")
        return hit.reshape(shape)

    return hit_fn

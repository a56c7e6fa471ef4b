"""The polar lattice of a rotating Galaxy (docs/model.md §19).

Rings of width ``Δr ≈ 1/R`` kpc between ``r_inner`` and ``r_outer``, each cut into cells of
about equal arc length (so of about equal area, ``Δr²``). A cell's neighbours are the other cells
whose centres lie within :data:`NEIGHBOUR_RADIUS` ring widths of its centre, at the cells' true
positions in the Galactic plane: its two ring neighbours and about three cells in each adjacent
ring, about 8 in all, the Moore count of the Cartesian lattice.

Each ring turns rigidly at ``Ω(r)`` (:class:`RotationCurve`). A cell is a set of stars and keeps
its place in the arrays: rotation moves it in azimuth and changes only which cells of the
adjacent rings are its neighbours. Azimuths are fixed-point fractions of a turn in uint32
(``2^-32`` turns), so ``phase = rate · step`` wraps exactly: positions and neighbour relations
are exact and symmetric, however long the history. The lattice is flat, ``(N,)``, ring by ring.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import ParameterError, Problem, _shown
from ._weights import _is_number

#: 1 km/s in kpc per Myr.
KMS_IN_KPC_PER_MYR = 1.0227121650537077e-3
#: The rotation curves (:attr:`RotationCurve.curve`).
ROTATION_CURVES = ("flat", "solid", "none", "table")
#: The neighbour distance, in ring widths: ``√(1 + 1.5²)``, so a cell of an adjacent ring is a
#: neighbour when its centre is within 1.5 cells in azimuth (3 cells), as the Moore rule's.
NEIGHBOUR_RADIUS = float(np.sqrt(3.25))
#: Most cells of one ring (the exact fixed-point product of :func:`_mulhi` needs < 2^16).
MAX_RING_CELLS = 65_535
_TURN = 2**32


@dataclass(frozen=True)
class RotationCurve:
    """The circular speed ``v_c(r)`` of the disk (docs/model.md §19.2).

    Bad values raise a :class:`~ghz_jax.model.ParameterError` (kind ``"RotationCurve"``).

    Attributes:
        curve: ``"flat"`` (default, ``v_c`` at every radius), ``"solid"`` (solid body,
            ``v_c · r / r_ref_kpc``), ``"none"`` (no rotation) or ``"table"``
            (``speeds_kms`` at ``radii_kpc``, linear between them and constant beyond).
        v_c_kms: the circular speed, km/s, in ``[0, 1000]`` (default 220).
        r_ref_kpc: the radius where a solid body turns at ``v_c_kms``, kpc, > 0 (default 8).
        radii_kpc: the table's radii, kpc, at least 2, increasing, >= 0 (``"table"`` only).
        speeds_kms: the table's speeds, km/s, in ``[0, 1000]`` (``"table"`` only).
    """

    curve: str = "flat"
    v_c_kms: float = 220.0
    r_ref_kpc: float = 8.0
    radii_kpc: tuple = ()
    speeds_kms: tuple = ()

    #: Largest speed, km/s: several times any disk's, so a speed in m/s is the likely mistake.
    MAX_SPEED_KMS: ClassVar[float] = 1000.0

    def __post_init__(self):
        object.__setattr__(self, "radii_kpc", tuple(float(r) for r in self.radii_kpc))
        object.__setattr__(self, "speeds_kms", tuple(float(v) for v in self.speeds_kms))
        problems, top = [], self.MAX_SPEED_KMS
        if self.curve not in ROTATION_CURVES:
            problems.append(Problem("curve", f"allowed {ROTATION_CURVES}", self.curve,
                                    " | ".join(ROTATION_CURVES)))
        v = self.v_c_kms
        if not (_is_number(v) and 0 <= v <= top):
            problems.append(Problem("v_c_kms", f"must be in [0, {top:g}] km/s", v, f"[0, {top:g}]"))
        if not (_is_number(self.r_ref_kpc) and 0 < self.r_ref_kpc < np.inf):
            problems.append(Problem("r_ref_kpc", "must be finite and > 0 (kpc)", self.r_ref_kpc,
                                    "finite, > 0"))
        if self.curve == "table":
            problems += self._table_problems()
        if problems:
            raise ParameterError("RotationCurve", problems)

    def _table_problems(self) -> list[Problem]:
        r, v, top = np.asarray(self.radii_kpc), np.asarray(self.speeds_kms), self.MAX_SPEED_KMS
        if r.size < 2 or r.size != v.size:
            return [Problem("radii_kpc", f"a table needs at least 2 radii and as many speeds "
                            f"(got {r.size} radii, {v.size} speeds)", self.radii_kpc,
                            ">= 2 radii, one speed each")]
        problems = []
        if not (np.all(np.isfinite(r)) and r[0] >= 0 and np.all(np.diff(r) > 0)):
            problems.append(Problem("radii_kpc", "must be finite, >= 0 and increasing (kpc)",
                                    self.radii_kpc, "increasing, >= 0"))
        if not (np.all(np.isfinite(v)) and np.all((v >= 0) & (v <= top))):
            problems.append(Problem("speeds_kms", f"must lie in [0, {top:g}] km/s", self.speeds_kms,
                                    f"[0, {top:g}]"))
        return problems

    def speed_kms(self, r_kpc) -> np.ndarray:
        """Float64 ``v_c(r)``, km/s, at radii ``r_kpc`` (kpc)."""
        r = np.asarray(r_kpc, float)
        if self.curve == "flat":
            return np.full(r.shape, float(self.v_c_kms))
        if self.curve == "solid":
            return self.v_c_kms * r / self.r_ref_kpc
        if self.curve == "none":
            return np.zeros(r.shape)
        return np.interp(r, self.radii_kpc, self.speeds_kms)

    def turns_per_myr(self, r_kpc) -> np.ndarray:
        """Float64 angular speed ``Ω(r) / 2π``, turns per Myr, at radii ``r_kpc > 0``."""
        r = np.asarray(r_kpc, float)
        return self.speed_kms(r) * KMS_IN_KPC_PER_MYR / (2 * np.pi * r)


@dataclass(frozen=True)
class PolarGeometry:
    """The GHZ annulus ``r_inner ≤ r < r_outer`` on rings that turn (docs/model.md §19).

    ``n_rings = round((r_outer − r_inner)·R)`` rings of width ``Δr = (r_outer − r_inner) /
    n_rings`` (``1/R`` kpc when that is whole); ring ``i`` at ``r_i = r_inner + (i + ½)Δr``
    has ``max(3, round(2π r_i / Δr))`` cells. Every cell is active and in the GHZ. The interface
    is :class:`~ghz_jax.model.Geometry`'s, on a flat ``(N,)`` lattice; bad values raise a
    :class:`~ghz_jax.model.ParameterError` (kind ``"Geometry"``).

    Attributes:
        cells_per_kpc: the resolution ``R``, rings per kpc (default 100).
        r_inner_kpc: the inner radius of the annulus, kpc, >= 0 (default 6).
        r_outer_kpc: its outer radius, kpc (default 10).
        rotation: the :class:`RotationCurve` (default flat, 220 km/s).
    """

    cells_per_kpc: float = 100.0
    r_inner_kpc: float = 6.0
    r_outer_kpc: float = 10.0
    rotation: RotationCurve = field(default_factory=RotationCurve)

    lattice: ClassVar[str] = "polar"
    beyond_ghz: ClassVar[bool] = False
    layers: ClassVar[int] = 0

    def __post_init__(self):
        R, r_in, r_out = self.cells_per_kpc, self.r_inner_kpc, self.r_outer_kpc
        problems = []
        if not (_is_number(R) and np.isfinite(R) and R > 0):
            problems.append(Problem("cells_per_kpc", "must be finite and > 0", R, "finite, > 0"))
        if not (_is_number(r_in) and 0 <= r_in < np.inf):
            problems.append(Problem("r_inner_kpc", "must be finite and >= 0", r_in, "finite, >= 0"))
        if not (_is_number(r_out) and 0 < r_out < np.inf):
            problems.append(Problem("r_outer_kpc", "must be finite and > 0", r_out, "finite, > 0"))
        elif not problems and not r_in < r_out:
            problems.append(Problem(
                "r_inner_kpc", f"must be < r_outer_kpc = {_shown(r_out)}", r_in,
                "0 <= r_inner_kpc < r_outer_kpc"))
        if not isinstance(self.rotation, RotationCurve):
            problems.append(Problem("rotation", "must be a RotationCurve", self.rotation,
                                    "RotationCurve"))
        if not problems:
            top = 2 * np.pi * r_out * R + 1
            if round((r_out - r_in) * R) < 1:
                problems.append(Problem(
                    "cells_per_kpc", "gives no ring: (r_outer_kpc - r_inner_kpc) * cells_per_kpc "
                    "must round to >= 1", R, "(r_outer - r_inner) * R >= 0.5"))
            elif top > MAX_RING_CELLS:
                problems.append(Problem(
                    "cells_per_kpc", f"gives up to {int(top)} cells in the outer ring, need <= "
                    f"{MAX_RING_CELLS} (2 pi r_outer_kpc cells_per_kpc)", R,
                    f"<= {MAX_RING_CELLS / (2 * np.pi * r_out):.0f} at this r_outer_kpc"))
        if problems:
            raise ParameterError("Geometry", problems)

    # ------------------------------------------------------------------ rings and cells
    @property
    def n_rings(self) -> int:
        """Rings between ``r_inner`` and ``r_outer``."""
        return int(round((self.r_outer_kpc - self.r_inner_kpc) * self.cells_per_kpc))

    @property
    def cell_kpc(self) -> float:
        """``Δr``, the ring width, kpc: the nominal cell size."""
        return (self.r_outer_kpc - self.r_inner_kpc) / self.n_rings

    @functools.cached_property
    def ring_radius_kpc(self) -> np.ndarray:
        """``(n_rings,)`` float64 radius of each ring's centre line, kpc."""
        return self.r_inner_kpc + (np.arange(self.n_rings) + 0.5) * self.cell_kpc

    @functools.cached_property
    def ring_cells(self) -> np.ndarray:
        """``(n_rings,)`` int64 cells of each ring."""
        return _cells_of(self.ring_radius_kpc / self.cell_kpc)

    @functools.cached_property
    def ring_start(self) -> np.ndarray:
        """``(n_rings,)`` int64 flat index of each ring's first cell."""
        return np.concatenate([[0], np.cumsum(self.ring_cells)[:-1]])

    @functools.cached_property
    def cell_ring(self) -> np.ndarray:
        """``(N,)`` int32 ring of each cell."""
        return np.repeat(np.arange(self.n_rings, dtype=np.int32), self.ring_cells)

    @functools.cached_property
    def cell_slot(self) -> np.ndarray:
        """``(N,)`` int32 place ``j`` of each cell in its ring."""
        return (np.arange(self.n_cells) - self.ring_start[self.cell_ring]).astype(np.int32)

    @functools.cached_property
    def cell_centre(self) -> np.ndarray:
        """``(N,)`` uint32 azimuth of each cell centre in its ring's frame, ``2^-32`` turns:
        ``⌊(j + ½)/n · 2^32⌋``."""
        j, n = self.cell_slot.astype(np.uint64), self.ring_cells[self.cell_ring].astype(np.uint64)
        return (((2 * j + 1) << np.uint64(32)) // (2 * n)).astype(np.uint32)

    # ------------------------------------------------------------------ Geometry's interface
    @property
    def n_cells(self) -> int:
        """Cells of the lattice, ``N``, also the sentinel flat index."""
        return int(self.ring_cells.sum())

    @property
    def shape(self) -> tuple[int]:
        """``(N,)``: the lattice is flat, ring by ring."""
        return (self.n_cells,)

    @property
    def active_radii_kpc(self) -> tuple[float, float]:
        """``(r_inner, r_outer)``, kpc: every cell is in the GHZ."""
        return (self.r_inner_kpc, self.r_outer_kpc)

    @property
    def radius_kpc(self) -> np.ndarray:
        """``(N,)`` float64 radius of each cell centre (its ring's), kpc."""
        return self.ring_radius_kpc[self.cell_ring]

    @property
    def active(self) -> np.ndarray:
        """``(N,)`` bool, all True."""
        return np.ones(self.shape, bool)

    ghz = active

    @property
    def outer(self) -> np.ndarray:
        """``(N,)`` bool, all False (no colonizable disk)."""
        return np.zeros(self.shape, bool)

    @property
    def active_index(self) -> np.ndarray:
        """Flat indices of the active cells (all), int32."""
        return np.arange(self.n_cells, dtype=np.int32)

    plane_active_index = active_index

    @property
    def V0(self) -> int:
        """Cells of the GHZ, ``N``."""
        return self.n_cells

    n_active = V0

    @property
    def weighted_active(self) -> float:
        """``N`` (a plane: every cell weighs 1)."""
        return float(self.n_cells)

    V_outer: ClassVar[int] = 0

    @property
    def layer_weight(self) -> np.ndarray:
        """``[1]``: one layer."""
        return np.ones(1)

    # ------------------------------------------------------------------ rotation
    def turn_rates(self, dt_myr: float = 1.0) -> np.ndarray:
        """``(n_rings,)`` uint32 azimuth advanced by each ring per step of ``dt_myr``, in
        ``2^-32`` turns (``Ω(r) dt / 2π``, rounded: ``Ω`` is kept to ``2^-32`` turns a step)."""
        rate = self.rotation.turns_per_myr(self.ring_radius_kpc) * dt_myr
        return (np.round(np.mod(rate, 1.0) * _TURN).astype(np.uint64) % _TURN).astype(np.uint32)

    def phases(self, step: int, dt_myr: float = 1.0) -> np.ndarray:
        """``(n_rings,)`` uint32 azimuth of each ring's frame after ``step`` steps, exact."""
        return ((self.turn_rates(dt_myr).astype(np.uint64) * np.uint64(step)) % _TURN).astype(np.uint32)

    def positions_kpc(self, step: int = 0, dt_myr: float = 1.0) -> np.ndarray:
        """``(N, 2)`` float64 Galactocentric ``(x, y)`` of the cell centres after ``step``
        steps, kpc."""
        turns = ((self.cell_centre.astype(np.uint64) + self.phases(step, dt_myr)[self.cell_ring])
                 % _TURN) / _TURN
        theta = 2 * np.pi * turns
        r = self.radius_kpc
        return np.stack([r * np.cos(theta), r * np.sin(theta)], -1)

    def raster_index(self, step: int = 0, dt_myr: float = 1.0, pixels: int | None = None) -> np.ndarray:
        """``(pixels, pixels)`` int64 flat index of the cell under each pixel of the square
        :meth:`extent_kpc` after ``step`` steps (``N`` off the annulus): a map of the lattice
        in the Galactic plane, rows ``y`` upwards (``imshow(origin="lower")``). ``pixels``
        defaults to four per ring width a side, at most 2000."""
        if pixels is None:
            pixels = min(2000, int(np.ceil(8 * self.r_outer_kpc / self.cell_kpc)))
        c = (np.arange(pixels) + 0.5) / pixels * 2 * self.r_outer_kpc - self.r_outer_kpc
        x, y = np.meshgrid(c, c)
        ring = np.floor((np.hypot(x, y) - self.r_inner_kpc) / self.cell_kpc).astype(np.int64)
        on = (ring >= 0) & (ring < self.n_rings)
        ring = np.clip(ring, 0, self.n_rings - 1)
        turns = np.mod(np.arctan2(y, x) / (2 * np.pi) - self.phases(step, dt_myr)[ring] / _TURN, 1.0)
        slot = np.minimum((turns * self.ring_cells[ring]).astype(np.int64), self.ring_cells[ring] - 1)
        return np.where(on, self.ring_start[ring] + slot, self.n_cells)

    def extent_kpc(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the disk ``r < r_outer``, kpc (for ``imshow``)."""
        h = self.r_outer_kpc
        return (-h, h, -h, h)


def _cells_of(rho) -> np.ndarray:
    """Cells of rings at radii ``rho`` (in ring widths): about one ring width of arc each."""
    return np.maximum(3, np.round(2 * np.pi * np.asarray(rho, float))).astype(np.int64)


def _reach(rho_a, rho_b, dist) -> np.ndarray:
    """Azimuth differences, ``2^-32`` turns (int64), within which two centres at radii
    ``rho_a``, ``rho_b`` (ring widths) lie within ``dist`` (ring widths): from
    ``d² = (ρa − ρb)² + 4 ρa ρb sin²(π δ)``; −1 where no difference does, ``2^31`` for every one."""
    rho_a, rho_b = np.asarray(rho_a, float), np.asarray(rho_b, float)
    s2 = (dist**2 - (rho_a - rho_b) ** 2) / (4 * rho_a * rho_b)
    with np.errstate(invalid="ignore"):
        d = np.arcsin(np.sqrt(np.clip(s2, 0, 1))) / np.pi * _TURN
    return np.where(s2 < 0, -1, np.where(s2 >= 1, 2**31, np.floor(d))).astype(np.int64)


# ----------------------------------------------------------------------------- kernels' tables
class PolarTables(NamedTuple):
    """The device tables of the polar neighbour rule and reset footprints (a setting's).

    Attributes:
        ring, slot: ``(N,)`` int32 ring and place of each cell.
        centre: ``(N,)`` uint32 azimuth of each cell centre in its ring's frame (2^-32 turns).
        start, cells: ``(n_rings,)`` int32 first flat index and cells of each ring.
        rate: ``(n_rings,)`` uint32 azimuth advanced per step (2^-32 turns).
        reach: ``(n_rings, 3)`` int32 azimuth differences within which a centre of ring
            ``i − 1``, ``i`` or ``i + 1`` (columns 0–2) is a neighbour of one of ring ``i``;
            −1 where that ring does not exist.
        window: static half-width, in cells, of the search in a ring.
        N: static number of cells.
    """

    ring: jax.Array
    slot: jax.Array
    centre: jax.Array
    start: jax.Array
    cells: jax.Array
    rate: jax.Array
    reach: jax.Array
    window: int
    N: int

    @property
    def n_neighbours(self) -> int:
        """``M``, candidate neighbours per cell (sentinel where not one)."""
        return 3 * (2 * self.window + 1)


def _window(reach, cells_b) -> int:
    """Half-width of a search around the cell of ring b that holds a point: a cell ``o``
    places away has its centre at least ``|o| − ½`` cells from the point, so the cells within
    ``reach`` are those with ``|o| < reach · n_b + ½``."""
    return max(1, int(np.ceil((np.maximum(reach, 0) / _TURN * cells_b).max() + 0.5)) - 1)


@functools.lru_cache(maxsize=16)
def polar_tables(geometry: PolarGeometry, dt_myr: float = 1.0) -> PolarTables:
    """The :class:`PolarTables` of a geometry for steps of ``dt_myr`` (built once per setting:
    the perceive, the resets, the clock kernel and the cluster analysis share them)."""
    rho = geometry.ring_radius_kpc / geometry.cell_kpc
    cells = geometry.ring_cells
    reach = -np.ones((geometry.n_rings, 3), np.int64)
    reach[:, 1] = _reach(rho, rho, NEIGHBOUR_RADIUS)
    window = _window(reach[:, 1], cells)
    if geometry.n_rings > 1:
        pair = _reach(rho[:-1], rho[1:], NEIGHBOUR_RADIUS)
        reach[1:, 0], reach[:-1, 2] = pair, pair
        window = max(window, _window(pair, cells[:-1]), _window(pair, cells[1:]))
    put = jax.device_put
    return PolarTables(
        ring=put(geometry.cell_ring), slot=put(geometry.cell_slot), centre=put(geometry.cell_centre),
        start=put(geometry.ring_start.astype(np.int32)), cells=put(cells.astype(np.int32)),
        rate=put(geometry.turn_rates(dt_myr)),
        reach=put(np.minimum(reach, 2**31 - 1).astype(np.int32)), window=window,
        N=geometry.n_cells)


def _mulhi(u, n):
    """``⌊u · n / 2^32⌋`` exactly for uint32 ``u`` and ``n < 2^16``: the cell of a ring of
    ``n`` cells that holds azimuth ``u``."""
    n = n.astype(jnp.uint32)
    hi, lo = u >> 16, u & jnp.uint32(0xFFFF)
    return ((hi * n + ((lo * n) >> 16)) >> 16).astype(jnp.int32)


def _signed(a):
    """uint32 → int32 of the same bits: an azimuth difference in ``[−½, ½)`` turn."""
    return jax.lax.bitcast_convert_type(a, jnp.int32)


def ring_search(pt: PolarTables, u, ring, half: int):
    """The cells of ``ring`` around azimuth ``u`` (in that ring's frame): ``(..., 2·half + 1)``
    flat indices and their azimuth differences ``u − centre`` (int32, ``2^-32`` turns), with a
    mask that drops the repeats of a ring of fewer than ``2·half + 1`` cells."""
    n, first = pt.cells[ring], pt.start[ring]
    held = _mulhi(u, n)
    o = jnp.arange(-half, half + 1, dtype=jnp.int32)
    lo = -(n // 2)
    cand = first[..., None] + jnp.mod(held[..., None] + o, n[..., None])
    delta = _signed(u[..., None] - pt.centre[cand])
    return cand, delta, (o >= lo[..., None]) & (o <= (n - 1 + lo)[..., None])


def polar_neighbours(pt: PolarTables, idx, t):
    """``(K,)`` flat indices (sentinel ``N``) → ``(K, M)`` their neighbours at step ``t``
    (sentinel ``N`` where a candidate is not one; docs/model.md §19.1).

    The cells of the inner ring, the cell's own and the outer ring whose centres lie within
    :data:`NEIGHBOUR_RADIUS` of its centre, at the rotated positions of step ``t``."""
    ok = idx < pt.N
    c = jnp.minimum(idx, pt.N - 1)
    i = pt.ring[c]
    phase = pt.rate * jnp.asarray(t).astype(jnp.uint32)  # wraps mod 2^32: exact turns
    last = pt.cells.shape[0] - 1
    out = []
    for side in range(3):
        other = jnp.clip(i + side - 1, 0, last)
        u = pt.centre[c] + phase[i] - phase[other]
        cand, delta, distinct = ring_search(pt, u, other, pt.window)
        reach = pt.reach[i, side][..., None]
        near = distinct & (delta >= -reach) & (delta <= reach) & (cand != c[..., None])
        out.append(jnp.where(near & ok[..., None], cand, pt.N))
    return jnp.concatenate(out, -1)


def polar_perceive(pt: PolarTables, lattice, counted: tuple[int, ...], t):
    """``(len(counted), N)`` uint8 neighbour counts of each state in ``counted`` at step ``t``
    (the polar :func:`~ghz_jax.model.perceive`)."""
    nb = polar_neighbours(pt, jnp.arange(pt.N, dtype=jnp.int32), t)
    padded = jnp.append(lattice, jnp.uint8(4))  # the sentinel reads as inert
    states = padded[nb]
    out = [jnp.sum(states == s, axis=-1, dtype=jnp.uint8) for s in counted]
    return jnp.stack(out) if out else jnp.zeros((0, pt.N), jnp.uint8)


# ----------------------------------------------------------------------------- reset footprints
class Footprint(NamedTuple):
    """A GRB footprint on the polar lattice: the cells whose centres lie within ``radius``
    (ring widths) of a burst at a cell centre (docs/model.md §19.1).

    Attributes:
        reach: ``(n_rings, 2m + 1)`` int32 azimuth differences (``2^-32`` turns) within which
            a centre of ring ``i + k`` is hit by a burst in ring ``i`` (−1: none, or no ring).
        m: static rings searched on each side (``⌊radius⌋``).
        window: static half-width of the search in a ring, cells.
        mean_cells: the mean footprint, cells, over centres and rotation phases, as if the
            annulus went on beyond its edges (the ``A_X`` of docs/model.md §5).
    """

    reach: jax.Array
    m: int
    window: int
    mean_cells: float

    @property
    def slots(self) -> int:
        """Candidate cells per burst."""
        return (2 * self.m + 1) * (2 * self.window + 1)


def footprint(geometry: PolarGeometry, radius_cells: float) -> Footprint:
    """The :class:`Footprint` of bursts of ``radius_cells`` ring widths (true distance, ``≤
    radius`` as on the Cartesian lattice)."""
    rho = geometry.ring_radius_kpc / geometry.cell_kpc
    m = int(np.floor(radius_cells))
    k = np.arange(-m, m + 1)
    rho_b = rho[:, None] + k[None, :]  # ring i + k, also beyond the edges (for the mean)
    reach = _reach(rho[:, None], np.maximum(rho_b, 1e-12), np.sqrt(radius_cells**2 + 1e-9))
    reach = np.where(rho_b > 0, reach, -1)
    reach[:, m] = np.maximum(reach[:, m], 0)  # the centre itself
    cells_b = _cells_of(np.maximum(rho_b, 0.5))
    frac = np.maximum(reach, 0) / _TURN
    # Own ring: the centre and the whole cells on each side; others: 2·reach·n on average.
    own = 1 + 2 * np.floor(frac[:, m] * cells_b[:, m])
    per_ring = np.where(reach >= 0, np.minimum(cells_b, 2 * frac * cells_b), 0.0)
    per_ring[:, m] = np.minimum(own, cells_b[:, m])
    weight = geometry.ring_cells / geometry.ring_cells.sum()
    inside = (rho_b >= rho[0] - 0.5) & (rho_b <= rho[-1] + 0.5)
    reach = np.where(inside, reach, -1)
    window = max(1, int(np.ceil((frac * cells_b).max() + 0.5)) - 1)
    return Footprint(jax.device_put(np.minimum(reach, 2**31 - 1).astype(np.int32)), m, window,
                     float((per_ring.sum(1) * weight).sum()))


def footprint_cells(pt: PolarTables, fp: Footprint, centres, t):
    """``(K,)`` burst centres (flat indices, sentinel ``N``) at step ``t`` → ``(K, slots)``
    flat indices of the cells hit (sentinel ``N`` for the rest)."""
    ok = centres < pt.N
    c = jnp.minimum(centres, pt.N - 1)
    i0 = pt.ring[c]
    phase = pt.rate * jnp.asarray(t).astype(jnp.uint32)
    u0 = pt.centre[c] + phase[i0]
    k = jnp.arange(-fp.m, fp.m + 1, dtype=jnp.int32)
    ring = i0[:, None] + k  # (K, 2m + 1)
    inside = (ring >= 0) & (ring < pt.cells.shape[0])
    ring = jnp.clip(ring, 0, pt.cells.shape[0] - 1)
    cand, delta, distinct = ring_search(pt, u0[:, None] - phase[ring], ring, fp.window)
    reach = fp.reach[i0][..., None]
    hit = distinct & inside[..., None] & ok[:, None, None] & (delta >= -reach) & (delta <= reach)
    return jnp.where(hit, cand, pt.N).reshape(centres.shape[0], -1)

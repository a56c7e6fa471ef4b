"""The Galaxy the automaton lives in: annulus geometry, input curves and planet formation.

docs/model.md §1 (lattice and annulus), §4 (habitability onset from the planet formation rate
``PFR(t) ∝ SFR(a) · P_HE([Fe/H](a))``). Ages ``a`` are lookback ages in Gyr; times ``t`` are
automaton steps of ``dt`` (1 Myr, or ``1/k`` Myr with ``Galaxy.dt_myr``) with
``a = (t_now·k − t)·dt``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import ParameterError, Problem, _shown
from ._time import F32_MAX, MAX_STEPS, MAX_SUBSTEPS
from ._weights import Weights, _is_number

RADIAL_MODES = ("uniform", "exponential")
VERTICAL_MODES = ("exponential", "uniform")
ONSET_MODES = ("pfr", "immediate")
#: Lattice value of an inert cell (outside the annulus): never changes, never a neighbour.
INERT = 4
#: Most cells a side of the box: flat cell indices (and their sentinel ``n·n``) are int32.
MAX_SIDE = 46_340
#: Most cells of a box (all layers): flat indices and their sentinel are int32.
MAX_CELLS = 2**31 - 1


# --------------------------------------------------------------------------- input curves
@dataclass(frozen=True, eq=False)
class InputCurve:
    """A tabulated curve ``value(age_gyr)``, linearly interpolated (docs/model.md §4).

    Bad tables raise a :class:`~ghz_jax.model.ParameterError` (kind ``"InputCurve"``, param
    ``name``) naming the row.

    Attributes:
        name: the quantity the table holds (``"sfr"``, ``"feh"``).
        age_gyr: ``(rows,)`` float64 lookback ages, Gyr, ≥ 0 and strictly increasing.
        value: ``(rows,)`` float64 finite values in the curve's own unit (SFR: arbitrary
            units; [Fe/H]: dex).
        source: the file it came from, ``""`` for none.
        provenance: the file's ``#`` header lines, verbatim.
        nonnegative: whether values must be ≥ 0 (True for the SFR, False for [Fe/H]).
    """

    name: str
    age_gyr: np.ndarray
    value: np.ndarray
    source: str = ""
    provenance: str = ""
    nonnegative: bool = True

    def __post_init__(self):
        # A problem of a curve is named by the curve (its quantity, e.g. "sfr") and its file.
        def problem(message, value, allowed):
            return Problem(self.name, message, value, allowed, self.source, show_value=False)

        a, v = np.asarray(self.age_gyr, float), np.asarray(self.value, float)
        if a.ndim != 1 or a.shape != v.shape or a.size < 2:
            raise ParameterError("InputCurve", problem(
                f"need two equal 1-D columns of >= 2 rows, got {a.shape}, {v.shape}",
                (a.shape, v.shape), "two equal 1-D columns, >= 2 rows"))
        problems = []
        for col, x in (("age_gyr", a), (self.name, v)):
            bad = np.flatnonzero(~np.isfinite(x))
            if bad.size:
                problems.append(problem(f"column {col} not finite at row {bad[0] + 1}",
                                        float(x[bad[0]]), "finite"))
        if np.any(a < 0):
            row = np.flatnonzero(a < 0)[0]
            problems.append(problem(f"ages must be >= 0 (row {row + 1})", float(a[row]), "age >= 0 Gyr"))
        bad = np.flatnonzero(np.diff(a) <= 0)
        if bad.size:
            problems.append(problem(f"ages must be strictly increasing (row {bad[0] + 2})",
                                    float(a[bad[0] + 1]), "strictly increasing ages"))
        if self.nonnegative and np.any(v < 0):
            row = np.flatnonzero(v < 0)[0]
            problems.append(problem(f"values must be >= 0 (row {row + 1})", float(v[row]), "value >= 0"))
        if problems:
            raise ParameterError("InputCurve", problems)
        object.__setattr__(self, "age_gyr", a)
        object.__setattr__(self, "value", v)

    def __call__(self, age_gyr):
        """Interpolated value at lookback ages ``age_gyr`` (Gyr); outside the table the end
        values are held."""
        return np.interp(age_gyr, self.age_gyr, self.value)


def load_curve(path: str | Path, name: str, *, nonnegative: bool = True) -> InputCurve:
    """Read a two-column CSV ``age_gyr,<value>`` with ``#`` provenance lines and one header row.

    Ages are lookback ages in Gyr; the value's unit is the curve's own (docs/model.md §4).

    Args:
        path: the CSV file.
        name: the curve's name, the quantity it holds (``"sfr"``, ``"feh"``).
        nonnegative: whether values must be >= 0.

    Returns:
        The :class:`InputCurve`, ``source`` the file and ``provenance`` its ``#`` lines.

    Raises:
        ParameterError: (kind ``"InputCurve"``, param ``name``, ``source`` the file) on a file
            that cannot be read or anything malformed, naming the row.
    """
    path = Path(path)

    def problem(message, value, allowed):
        return Problem(name, message, value, allowed, str(path), show_value=False)

    try:
        text = path.read_text()
    except OSError as e:
        raise ParameterError("InputCurve", problem(
            f"cannot read the file: {e.strerror or e}", str(path), "a readable CSV file")) from e
    except UnicodeDecodeError as e:
        raise ParameterError("InputCurve", problem(
            f"not a text file: {e.reason} at byte {e.start}", str(path), "a UTF-8 CSV file")) from e
    header = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("#")]
    rows = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    if not rows or not rows[0].lower().startswith("age_gyr"):
        raise ParameterError("InputCurve", problem(
            "first non-comment row must be the header 'age_gyr,<column>'",
            rows[0] if rows else "", "header row 'age_gyr,<column>'"))
    ages, vals = [], []
    for n, ln in enumerate(rows[1:], 2):
        parts = ln.split(",")
        try:
            a, v = (float(x) for x in parts)
        except ValueError:
            raise ParameterError("InputCurve", problem(
                f"data row {n - 1} is not two numbers: {ln!r}", ln, "rows of two numbers")) from None
        ages.append(a)
        vals.append(v)
    return InputCurve(name, np.array(ages), np.array(vals), str(path), "\n".join(header), nonnegative)


def _packaged(filename: str) -> Path:
    return Path(str(resources.files("ghz_jax") / "data" / filename))


def default_sfr() -> InputCurve:
    """The shipped SFR: a schematic shape of Rocha-Pinto et al. (2000), NOT digitized data."""
    return load_curve(_packaged("sfr_schematic.csv"), "sfr")


def default_amr() -> InputCurve:
    """The shipped age–metallicity relation ``[Fe/H](a) = −0.70 + 0.56 (15 − a)/15``."""
    return load_curve(_packaged("amr_default.csv"), "feh", nonnegative=False)


# --------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class Geometry:
    """The GHZ annulus ``r_inner ≤ r < r_outer`` on a square box centred on the Galactic Centre,
    optionally inside a wider colonizable disk (docs/model.md §1, §16).

    The active cells (those on the lattice) are the GHZ's, or with ``beyond_ghz`` those of the
    disk ``disk_inner ≤ r < disk_outer``, which contains the GHZ. The box has side
    ``2·r_box`` (``r_box`` the outermost active radius) and ``n = round(2·r_box·cells_per_kpc)``
    cells a side (at least 3); ``r`` is the radius of the cell centre. Bad values raise a
    :class:`~ghz_jax.model.ParameterError` (kind ``"Geometry"``).

    Attributes:
        cells_per_kpc: the resolution ``R``, cells per kpc (default 100).
        r_inner_kpc: the inner radius ``R_inn`` of the annulus, kpc (default 6).
        r_outer_kpc: the outer radius ``R_out``, kpc (default 10).
        beyond_ghz: whether TCs can colonize the disk outside the GHZ (default False).
        disk_inner_kpc: the inner radius of the colonizable disk, kpc, ``≤ r_inner_kpc``
            (default 2; used with ``beyond_ghz`` only).
        disk_outer_kpc: its outer radius, kpc, ``≥ r_outer_kpc`` (default 15; used with
            ``beyond_ghz`` only).
        layers: ``0`` (default) for the paper's 2-D plane, or the number ``N_z ≥ 1`` of layers
            of a 3-D slab of cubic cells centred on the mid-plane (docs/model.md §17): every
            lattice array is then ``(N_z, n, n)`` and the neighbourhood the 26-cell Moore one.
        vertical: the slab's vertical density profile ``ρ(z)/ρ(0)``: ``"exponential"``
            (default, ``exp(−|z|/scale_height_kpc)``) or ``"uniform"`` (1); it weights the
            chance of habitability and the reset rates (3-D only).
        scale_height_kpc: the thin disk's scale height ``h``, kpc (default 0.3; 3-D only).
    """

    cells_per_kpc: float = 100.0
    r_inner_kpc: float = 6.0
    r_outer_kpc: float = 10.0
    beyond_ghz: bool = False
    disk_inner_kpc: float = 2.0
    disk_outer_kpc: float = 15.0
    layers: int = 0
    vertical: str = "exponential"
    scale_height_kpc: float = 0.3

    def __post_init__(self):
        R, r_in, r_out = self.cells_per_kpc, self.r_inner_kpc, self.r_outer_kpc
        problems = []
        if not (np.isfinite(R) and R > 0):
            problems.append(Problem("cells_per_kpc", "must be finite and > 0", R, "finite, > 0"))
        if not (0 <= r_in < np.inf):
            problems.append(Problem("r_inner_kpc", "must be finite and >= 0", r_in, "finite, >= 0"))
        if not (0 < r_out < np.inf):
            problems.append(Problem("r_outer_kpc", "must be finite and > 0", r_out, "finite, > 0"))
        elif 0 <= r_in < np.inf and not r_in < r_out:
            problems.append(Problem(
                "r_inner_kpc", f"must be < r_outer_kpc = {_shown(r_out)} (need 0 <= r_inner_kpc "
                "< r_outer_kpc < inf)", r_in, "0 <= r_inner_kpc < r_outer_kpc"))
        if not problems and self.beyond_ghz is not False and self.beyond_ghz is not True:
            problems.append(Problem("beyond_ghz", "must be true or false", self.beyond_ghz, "true | false"))
        elif not problems and self.beyond_ghz:
            problems += self._disk_problems()
        problems += self._slab_problems()
        if not problems and self.n < 3:
            problems.append(Problem(
                "cells_per_kpc", f"gives a box of {self.n} cells a side (2 * {self._box_key} * "
                "cells_per_kpc, rounded), need >= 3", R, "a box of >= 3 cells a side"))
        elif not problems and self.n > MAX_SIDE:
            problems.append(Problem(
                "cells_per_kpc", f"gives a box of {self.n} cells a side (2 * {self._box_key} * "
                f"cells_per_kpc, rounded), need <= {MAX_SIDE}: cells are indexed by int32 flat "
                f"indices, so n * n must stay below 2^31", R,
                f"a box of 3 to {MAX_SIDE} cells a side"))
        elif not problems and self.layers * self.n * self.n > MAX_CELLS:
            problems.append(Problem(
                "layers", f"gives a box of {self.layers} x {self.n} x {self.n} cells, need at most "
                f"{MAX_CELLS} (int32 flat indices)", self.layers,
                f"1 to {MAX_CELLS // (self.n * self.n)} layers at this resolution"))
        if problems:
            raise ParameterError("Geometry", problems)

    def _slab_problems(self) -> list[Problem]:
        problems = []
        L = self.layers
        if isinstance(L, bool) or not isinstance(L, (int, np.integer)) or L < 0:
            problems.append(Problem("layers", "must be an integer >= 0 (0: the 2-D plane; N_z >= 1: "
                                    "a 3-D slab of N_z layers)", L, "integer >= 0"))
        if self.vertical not in VERTICAL_MODES:
            problems.append(Problem("vertical", f"allowed {VERTICAL_MODES}", self.vertical,
                                    str(VERTICAL_MODES)))
        h = self.scale_height_kpc
        if not (_is_number(h) and np.isfinite(h) and h > 0):
            problems.append(Problem("scale_height_kpc", "must be finite and > 0 (kpc)", h, "finite, > 0"))
        return problems

    def _disk_problems(self) -> list[Problem]:
        d_in, d_out = self.disk_inner_kpc, self.disk_outer_kpc
        problems = []
        if not (0 <= d_in <= self.r_inner_kpc):
            problems.append(Problem(
                "disk_inner_kpc", f"must lie in [0, r_inner_kpc = {_shown(self.r_inner_kpc)}]: the "
                "colonizable disk contains the GHZ", d_in, "0 <= disk_inner_kpc <= r_inner_kpc"))
        if not (self.r_outer_kpc <= d_out < np.inf):
            problems.append(Problem(
                "disk_outer_kpc", f"must be finite and >= r_outer_kpc = {_shown(self.r_outer_kpc)}: "
                "the colonizable disk contains the GHZ", d_out, "r_outer_kpc <= disk_outer_kpc < inf"))
        return problems

    def __repr__(self) -> str:
        # The disk's radii and the slab only where they act, so that a 2-D setting without a
        # disk keeps the fingerprint (checkpoints, stored programs) it had before they existed.
        disk = (f", beyond_ghz=True, disk_inner_kpc={self.disk_inner_kpc!r}, "
                f"disk_outer_kpc={self.disk_outer_kpc!r}") if self.beyond_ghz else ""
        slab = (f", layers={self.layers!r}, vertical={self.vertical!r}, "
                f"scale_height_kpc={self.scale_height_kpc!r}") if self.layers else ""
        return (f"Geometry(cells_per_kpc={self.cells_per_kpc!r}, r_inner_kpc={self.r_inner_kpc!r}, "
                f"r_outer_kpc={self.r_outer_kpc!r}{disk}{slab})")

    @property
    def _box_key(self) -> str:
        return "disk_outer_kpc" if self.beyond_ghz else "r_outer_kpc"

    @property
    def active_radii_kpc(self) -> tuple[float, float]:
        """``(inner, outer)`` radii of the active cells, kpc: the disk's with ``beyond_ghz``,
        else the GHZ's."""
        if self.beyond_ghz:
            return (self.disk_inner_kpc, self.disk_outer_kpc)
        return (self.r_inner_kpc, self.r_outer_kpc)

    @property
    def n(self) -> int:
        """Cells along each side of the box."""
        return int(round(2 * self.active_radii_kpc[1] * self.cells_per_kpc))

    @property
    def plane_shape(self) -> tuple[int, int]:
        """``(n, n)``, the shape of one layer."""
        return (self.n, self.n)

    @property
    def shape(self) -> tuple[int, ...]:
        """The shape of every lattice array: ``(n, n)``, or ``(N_z, n, n)`` for a slab."""
        return ((self.layers,) if self.layers else ()) + self.plane_shape

    @property
    def n_layers(self) -> int:
        """Layers of the box: ``N_z``, or 1 for the plane."""
        return max(self.layers, 1)

    @property
    def n_cells(self) -> int:
        """Cells of the box (all layers), also the sentinel flat index."""
        return self.n_layers * self.n * self.n

    @functools.cached_property
    def height_kpc(self) -> np.ndarray:
        """``(N_z,)`` float64 height of each layer's centre above the mid-plane, kpc (``[0]``
        for the plane)."""
        return (np.arange(self.n_layers) + 0.5 - self.n_layers / 2) * self.cell_kpc

    @functools.cached_property
    def layer_weight(self) -> np.ndarray:
        """``(N_z,)`` float64 ``ρ(z)/ρ(0)`` of each layer (docs/model.md §17): the
        exponential or uniform profile; ``[1]`` for the plane (and for one layer, ``z = 0``)."""
        if not self.layers or self.vertical == "uniform":
            return np.ones(self.n_layers)
        return np.exp(-np.abs(self.height_kpc) / self.scale_height_kpc)

    @property
    def vertical_profile(self) -> np.ndarray:
        """:attr:`layer_weight` broadcast to :attr:`shape` (a read-only view; 1 on the plane)."""
        if not self.layers:
            return np.ones(self.shape)
        return np.broadcast_to(self.layer_weight[:, None, None], self.shape)

    def _full(self, plane: np.ndarray) -> np.ndarray:
        """A ``(n, n)`` per-layer array as :attr:`shape` (a read-only view for a slab)."""
        return np.broadcast_to(plane, self.shape) if self.layers else plane

    @property
    def cell_kpc(self) -> float:
        """The cell side, kpc (``1 / cells_per_kpc``)."""
        return 1.0 / self.cells_per_kpc

    @functools.cached_property
    def plane_radius_kpc(self) -> np.ndarray:
        """``(n, n)`` galactocentric (cylindrical) radius of each cell centre of a layer, kpc."""
        c = (np.arange(self.n) + 0.5 - self.n / 2) * self.cell_kpc
        return np.hypot(c[None, :], c[:, None])

    @property
    def radius_kpc(self) -> np.ndarray:
        """Cylindrical radius of each cell centre, kpc, of :attr:`shape`."""
        return self._full(self.plane_radius_kpc)

    @functools.cached_property
    def plane_active(self) -> np.ndarray:
        """``(n, n)`` bool active cells of a layer: the annulus, or the colonizable disk."""
        r, (r_in, r_out) = self.plane_radius_kpc, self.active_radii_kpc
        return (r >= r_in) & (r < r_out)

    @functools.cached_property
    def plane_ghz(self) -> np.ndarray:
        """``(n, n)`` bool GHZ cells of a layer."""
        r = self.plane_radius_kpc
        return (r >= self.r_inner_kpc) & (r < self.r_outer_kpc)

    @property
    def active(self) -> np.ndarray:
        """Bool mask of the active cells, of :attr:`shape`: the annulus (in every layer of a
        slab), or the colonizable disk."""
        return self._full(self.plane_active)

    @property
    def ghz(self) -> np.ndarray:
        """Bool mask of the GHZ cells, of :attr:`shape` (``active`` without ``beyond_ghz``)."""
        return self._full(self.plane_ghz)

    @property
    def outer(self) -> np.ndarray:
        """Bool mask of the active cells outside the GHZ, of :attr:`shape` (docs/model.md §16)."""
        return self.active & ~self.ghz

    @functools.cached_property
    def plane_active_index(self) -> np.ndarray:
        """Flat indices (into one ``n·n`` layer) of a layer's active cells, int32."""
        return np.flatnonzero(self.plane_active.ravel()).astype(np.int32)

    @functools.cached_property
    def active_index(self) -> np.ndarray:
        """Flat indices (into the box, all layers) of the active cells, int32."""
        plane, nn = self.plane_active_index, self.n * self.n
        if not self.layers:
            return plane
        return (np.arange(self.layers, dtype=np.int64)[:, None] * nn + plane).ravel().astype(np.int32)

    @functools.cached_property
    def V0(self) -> int:
        """Number of GHZ cells (the GHZ volume of the paper's ``V/V0``).

        Counted row by row in ``O(n)`` memory, without the ``(n, n)`` arrays, so that the memory
        a run needs is known before any lattice-sized array exists (docs/model.md §12.1); the
        count is exactly ``ghz.sum()`` (:func:`_active_per_row`)."""
        if "plane_active_index" in self.__dict__ and not self.beyond_ghz:
            return self.n_layers * int(self.plane_active_index.size)
        return self.n_layers * int(_active_per_row(self, self.r_inner_kpc, self.r_outer_kpc).sum())

    @functools.cached_property
    def n_active(self) -> int:
        """Number of active cells: ``V0``, or with ``beyond_ghz`` the colonizable disk's
        ``V0 + V_outer`` (counted as :attr:`V0` is; in every layer of a slab)."""
        if not self.beyond_ghz:
            return self.V0
        return self.n_layers * int(_active_per_row(self, *self.active_radii_kpc).sum())

    @property
    def weighted_active(self) -> float:
        """``Σ ρ(z)/ρ(0)`` over the active cells: :attr:`n_active` on the plane (docs/model.md
        §17: the reset events per step scale with it)."""
        if not self.layers:
            return float(self.n_active)
        return float(self.layer_weight.sum()) * (self.n_active // self.layers)

    @property
    def V_outer(self) -> int:
        """Number of active cells outside the GHZ (0 without ``beyond_ghz``)."""
        return self.n_active - self.V0

    def extent_kpc(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the box, kpc (for ``imshow``)."""
        h = self.n / 2 * self.cell_kpc
        return (-h, h, -h, h)


def _active_per_row(geo: Geometry, r_inner_kpc: float, r_outer_kpc: float,
                    window: int = 4) -> np.ndarray:
    """``(n,)`` int64 number of cells with ``r_inner_kpc ≤ r < r_outer_kpc`` in each row of the
    box, in ``O(n)`` memory.

    Bitwise the row sums of that mask (:attr:`Geometry.ghz`, :attr:`Geometry.active`): each
    cell's radius is the same
    ``np.hypot`` of the same ``float64`` coordinates. In a row at height ``y`` the radius grows
    with ``|x|``, so the cells with ``r < ρ`` are the ``k`` smallest ``|x|``, ``k`` found from the
    half-chord ``sqrt(ρ² − y²)``; the ``2·window`` sorted ``|x|`` around it are evaluated
    exactly, so no rounding of the chord (nor of ``np.hypot``, within 1 ulp) can move a cell
    across the edge: the cells outside the window are at least a cell away from it."""
    n = geo.n
    c = (np.arange(n) + 0.5 - n / 2) * geo.cell_kpc  # as in radius_kpc
    u = np.sort(np.abs(c))
    span = np.arange(2 * window)

    def below(rho):  # (n,) per row: cells with hypot(x, y) < rho
        k = np.searchsorted(u, np.sqrt(np.maximum(rho * rho - c * c, 0.0)))
        lo, hi = np.clip(k - window, 0, n), np.clip(k + window, 0, n)
        j = lo[:, None] + span
        exact = np.hypot(u[np.minimum(j, n - 1)], c[:, None]) < rho
        return lo + (exact & (j < hi[:, None])).sum(1)

    return below(r_outer_kpc) - below(r_inner_kpc)


# --------------------------------------------------------------------------- planet formation
@dataclass(frozen=True)
class Habitability:
    """Which cells ever become habitable, and when (docs/model.md §4).

    The ``[habitability]`` keys of the configuration, less the tables; bad values raise a
    :class:`~ghz_jax.model.ParameterError` (kind ``"Habitability"``).

    Attributes:
        f_hab: fraction of cells that ever become habitable, in ``[0, 1]`` (default 1).
        radial: ``"uniform"`` (default) or ``"exponential"``; with the latter a cell's chance
            is ``f_hab · exp(−(r − r_inner)/scale_length_kpc)`` (exponential disk, [assumed]).
        scale_length_kpc: the disk scale length ``L`` of ``"exponential"``, kpc (default 2.6).
        onset: ``"pfr"`` (default: onset steps drawn from the planet formation rate) or
            ``"immediate"`` (every habitable cell from t = 0, as in the exact laws of
            docs/model.md §9).
    """

    f_hab: float = 1.0
    radial: str = "uniform"
    scale_length_kpc: float = 2.6
    onset: str = "pfr"

    def __post_init__(self):
        problems = []
        if not (0.0 <= self.f_hab <= 1.0):
            problems.append(Problem("f_hab", "must lie in [0, 1]", self.f_hab, "[0, 1]"))
        if self.radial not in RADIAL_MODES:
            problems.append(Problem("radial", f"allowed {RADIAL_MODES}", self.radial, str(RADIAL_MODES)))
        if not (self.scale_length_kpc > 0 and np.isfinite(self.scale_length_kpc)):
            problems.append(Problem("scale_length_kpc", "must be finite and > 0 (kpc)",
                                    self.scale_length_kpc, "finite, > 0"))
        if self.onset not in ONSET_MODES:
            problems.append(Problem("onset", f"allowed {ONSET_MODES}", self.onset, str(ONSET_MODES)))
        if problems:
            raise ParameterError("Habitability", problems)


def p_habitable_earth(feh):
    """``P_HE = P_FE · (1 − P_DE)`` of docs/model.md §4 (Lineweaver 2001 structure)."""
    feh = np.asarray(feh, float)
    p_fe = np.clip(feh + 1.0, 0.0, 1.0)
    p_de = np.minimum(1.0, 0.03 * 10.0 ** (2.0 * feh))
    return p_fe * (1.0 - p_de)


@dataclass(frozen=True)
class Galaxy:
    """Geometry, time span and astrophysical inputs (docs/model.md §1, §4).

    Bad values raise a :class:`~ghz_jax.model.ParameterError` (kind ``"Galaxy"``), also when
    the planet formation rate vanishes at every step, when its sum over the steps is not finite
    (an SFR table of values near 1e308) or when ``SFR(a)/SFR(0)``, which scales the reset rates
    in float32 (docs/model.md §5), exceeds the float32 range (param ``"sfr"``).

    Attributes:
        geometry: the lattice and annulus: the box (:class:`~ghz_jax.model.Geometry`) or
            the rings of a rotating Galaxy (:class:`~ghz_jax.model.PolarGeometry`, §19).
        t_now: number of 1-Myr steps from the start to the present, in ``[1, 10^6]``
            (default 10 000).
        sfr: the star-formation history, arbitrary units against lookback age (Gyr); must be
            > 0 at age 0 (default :func:`~ghz_jax.model.default_sfr`).
        amr: the age–metallicity relation, [Fe/H] in dex against lookback age (Gyr) (default
            :func:`~ghz_jax.model.default_amr`).
        habitability: which cells ever become habitable, and the onset mode
            (:class:`~ghz_jax.model.Habitability`).
        weights: per-cell weights of elements' hazards (:class:`~ghz_jax.model.Weights`,
            docs/model.md §15); by default only panspermia elements, if the tensor has any,
            are weighted (by the stellar density).
        dt_myr: the automaton's step, Myr: 1 (default, the paper's) or ``1/k`` for an integer
            ``k`` in ``[1, 100]`` (0.5, 0.25, 0.1, ...; docs/model.md §18). The kernels then take
            ``k`` steps per Myr; every output stays on the Myr axis (``t_now`` is in Myr).

    Per-step arrays (:meth:`sfr_ratio`, :meth:`pfr`, the onsets) are over the
    :attr:`n_steps` ``+ 1`` steps of ``dt``.
    """

    geometry: Geometry = field(default_factory=Geometry)  # or a PolarGeometry
    t_now: int = 10_000
    sfr: InputCurve = field(default_factory=default_sfr)
    amr: InputCurve = field(default_factory=default_amr)
    habitability: Habitability = field(default_factory=Habitability)
    weights: Weights = field(default_factory=Weights)
    dt_myr: float = 1.0

    def __post_init__(self):
        problems = []
        t_ok = (isinstance(self.t_now, (int, np.integer)) and not isinstance(self.t_now, bool)
                and 1 <= self.t_now <= 1_000_000)
        if not t_ok:
            problems.append(Problem("t_now", "must be an integer number of Myr in [1, 10^6]",
                                    self.t_now, "integer in [1, 1000000]"))
        k = _substeps(self.dt_myr)
        if k is None:
            problems.append(Problem(
                "dt_myr", f"must be 1/k Myr for an integer k in [1, {MAX_SUBSTEPS}] (e.g. 1, 0.5, "
                "0.25, 0.1) so that every Myr is a whole number of steps", self.dt_myr,
                f"1/k, k integer in [1, {MAX_SUBSTEPS}]"))
        elif t_ok and self.t_now * k > MAX_STEPS:
            problems.append(Problem(
                "dt_myr", f"t_now / dt_myr = {self.t_now * k} steps exceeds {MAX_STEPS} (the "
                "bound on t_now at 1 Myr: float32 event times); use a larger dt_myr or a smaller t_now",
                self.dt_myr, f"t_now / dt_myr <= {MAX_STEPS}"))
        t_ok = t_ok and k is not None and self.t_now * k <= MAX_STEPS
        sfr_today = float(self.sfr(0.0))
        if not sfr_today > 0:
            problems.append(Problem(
                "sfr", "SFR at lookback age 0 must be > 0 (rates scale by it)", sfr_today,
                "SFR(0) > 0", self.sfr.source, show_value=False))
        elif t_ok:
            # The onset of habitability is drawn from the PFR, so it must not vanish (§4), and
            # its sum must be finite: an inf sum would normalize it to all zeros.
            a = self.lookback_gyr(np.arange(self.n_steps + 1))
            sfr = self.sfr(a)
            with np.errstate(over="ignore"):
                total = (sfr * p_habitable_earth(self.amr(a))).sum()
                ratio = float(sfr.max()) / sfr_today
            if not np.isfinite(total):
                problems.append(Problem(
                    "sfr", f"the planet formation rate SFR * P_HE([Fe/H]) sums to {total} over the "
                    f"{self.n_steps + 1} steps of [0, t_now]: the SFR values (largest "
                    f"{float(sfr.max()):.3g}) are too large; rescale the table (its unit is "
                    "arbitrary)", total, "a finite sum", self.sfr.source, show_value=False))
            elif not ratio <= F32_MAX:
                # The reset rates scale by SFR(a)/SFR(0), held in float32 (docs/model.md §5).
                problems.append(Problem(
                    "sfr", f"SFR(a)/SFR(0) reaches {ratio:.3g}, beyond float32 (largest "
                    f"{F32_MAX:.3g}): SFR(0) = {sfr_today:.3g} is too small against the table's "
                    "largest value", ratio, "SFR(a)/SFR(0) <= 3.4e38", self.sfr.source,
                    show_value=False))
            elif not total > 0:
                problems.append(Problem(
                    "amr", "the planet formation rate SFR * P_HE([Fe/H]) is 0 at every step of "
                    "[0, t_now]: P_HE > 0 needs -1 < [Fe/H] < 0.76 dex where the SFR is > 0",
                    None, "-1 < [Fe/H] < 0.76 dex somewhere the SFR is > 0", self.amr.source,
                    show_value=False))
        if problems:
            raise ParameterError("Galaxy", problems)

    def __repr__(self) -> str:
        # dt_myr only when it is not the paper's 1 Myr, so a 1-Myr setting keeps the
        # fingerprint of its checkpoints and stored compiled programs.
        names = [f.name for f in fields(self) if f.name != "dt_myr" or self.dt_myr != 1]
        return f"Galaxy({', '.join(f'{n}={getattr(self, n)!r}' for n in names)})"

    @property
    def substeps(self) -> int:
        """``k = 1/dt``: steps per Myr (docs/model.md §18)."""
        return _substeps(self.dt_myr)

    @property
    def n_steps(self) -> int:
        """Steps of ``dt`` from the start to the present, ``t_now·k``."""
        return self.t_now * self.substeps

    def lookback_gyr(self, t):
        """Lookback age ``a = (t_now·k − t)·dt`` in Gyr of step ``t`` (a step of ``dt``)."""
        return (self.n_steps - np.asarray(t, float)) / self.substeps / 1000.0

    def sfr_ratio(self) -> np.ndarray:
        """``(n_steps + 1,)`` float64 ``SFR(a(t)) / SFR(0)`` at every step.

        It scales the reset rates (docs/model.md §5)."""
        return self.sfr(self.lookback_gyr(np.arange(self.n_steps + 1))) / self.sfr(0.0)

    def pfr(self) -> np.ndarray:
        """``(n_steps + 1,)`` float64 planet formation pmf over onset steps ``t = 0..n_steps``.

        It sums to 1 (docs/model.md §4); ``ValueError`` if it vanishes everywhere or its sum is
        not finite."""
        a = self.lookback_gyr(np.arange(self.n_steps + 1))
        w = self.sfr(a) * p_habitable_earth(self.amr(a))
        if not (0 < w.sum() < np.inf):
            raise ValueError(f"planet formation rate sums to {w.sum()} over [0, t_now], need a "
                             "finite sum > 0: check the SFR/AMR tables")
        return w / w.sum()

    def p_ever_habitable(self) -> np.ndarray:
        """Float64 probability, of the lattice's shape, that a cell ever becomes habitable (0
        on inert cells; at most 1, which the exponential profile reaches inside ``r_inner`` on
        a disk). On a slab it is weighted by the vertical profile ``ρ(z)/ρ(0)`` (§17)."""
        h, geo = self.habitability, self.geometry
        p = np.full(geo.shape, h.f_hab)
        if h.radial == "exponential":
            p = p * np.exp(-(geo.radius_kpc - geo.r_inner_kpc) / h.scale_length_kpc)
        if geo.layers:
            p = p * geo.vertical_profile
        return np.where(geo.active, np.minimum(p, 1.0), 0.0)

    def onset_sampler(self):
        """A pure function ``key → t_hab`` (int32, of the lattice's shape) drawing each cell's
        onset step.

        The step is drawn from the PFR by inverse CDF (or is 0 with ``onset = "immediate"``);
        cells that never become habitable get ``n_steps + 1`` (docs/model.md §4)."""
        cdf = jnp.asarray(np.cumsum(self.pfr()), jnp.float32)
        p_ever = jnp.asarray(self.p_ever_habitable(), jnp.float32)
        never = self.n_steps + 1
        shape = self.geometry.shape

        immediate = self.habitability.onset == "immediate"

        def sample(key):
            u_time, u_ever = jax.random.uniform(key, (2,) + shape)
            t_hab = jnp.minimum(jnp.searchsorted(cdf, u_time * cdf[-1], side="right"), self.n_steps)
            if immediate:
                t_hab = jnp.zeros_like(t_hab)
            return jnp.where(u_ever < p_ever, t_hab, never).astype(jnp.int32)

        return sample


def _substeps(dt_myr) -> int | None:
    """``k`` with ``dt_myr = 1/k`` (to 1e-9), ``1 <= k <= MAX_SUBSTEPS``; ``None`` otherwise."""
    if not _is_number(dt_myr) or not 0 < dt_myr <= 1:
        return None
    k = round(1.0 / dt_myr)
    return k if k <= MAX_SUBSTEPS and abs(k * dt_myr - 1.0) < 1e-9 else None

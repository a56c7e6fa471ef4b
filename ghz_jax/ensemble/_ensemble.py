"""The result of an ensemble: census, snapshots, configuration and metadata (docs/model.md §6),
and its labelled form, the :class:`xarray.Dataset` that is also the layout of the results file
(docs/model.md §12.2)."""

from __future__ import annotations

import datetime
import functools
import importlib.metadata as md
import json
import platform
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import jax
import numpy as np

from ..model import sweep_timescales

if TYPE_CHECKING:
    import xarray


@dataclass
class Ensemble:
    """Results of :func:`simulate` (or :func:`ghz_jax.io.load_results`).

    ``census``: ``(points, runs, t_now + 1, 4)`` int32 ``M_σ(t)``. ``snapshots``:
    ``{epoch: {"lattice": (points, runs, n, n) uint8, "tc_age": (points, runs, n, n) int}}``,
    on a 3-D slab (``grid.layers = N_z ≥ 1``) ``(points, runs, N_z, n, n)`` each
    (σ = 4 marks inert cells; TC age −1 where σ ≠ 3). ``V0``: the GHZ's cells. ``config``:
    the full resolved configuration (a dict), ``metadata``: seed, versions, timings.
    ``census_outer``: on a colonizable disk (``grid.beyond_ghz``, docs/model.md §16) the census
    of the active cells outside the GHZ, shaped as ``census``; ``None`` without one."""

    census: np.ndarray
    snapshots: dict[int, dict[str, np.ndarray]]
    V0: int
    config: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    census_outer: np.ndarray | None = None

    #: The ``format`` attribute of the Dataset of :meth:`to_xarray`, so of the results file.
    FORMAT: ClassVar[str] = "ghz_jax-results-2"

    @property
    def v_over_v0(self) -> np.ndarray:
        """``(points, runs, t_now + 1)`` ``V/V0(t) = M_3(t) / V0`` (docs/model.md §6)."""
        return self.census[..., 3] / self.V0

    @property
    def V_outer(self) -> int:
        """Active cells outside the GHZ (0 without a colonizable disk): a census row's sum."""
        return 0 if self.census_outer is None else int(self.census_outer[0, 0, 0].sum())

    @property
    def census_disk(self) -> np.ndarray:
        """``(points, runs, t_now + 1, 4)`` ``M_σ(t)`` of every active cell: the GHZ's and the
        outer region's together (the GHZ's without a colonizable disk)."""
        return self.census if self.census_outer is None else self.census + self.census_outer

    @property
    def v_over_v_disk(self) -> np.ndarray:
        """``(points, runs, t_now + 1)`` TCs of the whole colonizable disk over its cells,
        ``(M_3 + M_3,outer)/(V0 + V_outer)`` (docs/model.md §16); ``V/V0`` without a disk."""
        return self.census_disk[..., 3] / (self.V0 + self.V_outer)

    @property
    def layers(self) -> int:
        """``N_z`` of a 3-D slab, 0 for the 2-D plane (docs/model.md §17): the configuration's
        ``grid.layers``, else read from the snapshots (``(points, runs, N_z, n, n)`` on a slab),
        else 0."""
        grid = self.config.get("grid", {})
        if "layers" in grid:
            return int(grid["layers"])
        for snap in self.snapshots.values():
            return snap["lattice"].shape[2] if snap["lattice"].ndim == 5 else 0
        return 0

    @property
    def t(self) -> np.ndarray:
        """Steps ``0..t_now`` (Myr since the start)."""
        return np.arange(self.census.shape[2])

    def to_xarray(self, labels: Sequence[str] | None = None) -> xarray.Dataset:
        """The ensemble as a labelled :class:`xarray.Dataset`: the layout of the results file.

        :func:`ghz_jax.io.save_results` writes exactly this Dataset (with the h5netcdf engine)
        and :func:`ghz_jax.open_results` reads it back: for ``ens = load_results(p)``,
        ``ens.to_xarray(io.point_labels(ens.config, points))`` is identical to
        ``open_results(p)`` (docs/model.md §12.2).

        Dimensions ``point, run, t, state, epoch, y, x``, and ``z`` on a 3-D slab
        (:attr:`layers` ≥ 1). Coordinates: ``t`` (steps, Myr since the start) and
        ``disk_age_gyr`` on it; ``state`` names; ``epoch`` (Myr) and ``epoch_disk_age_gyr``;
        ``run`` ids; ``x``/``y`` cell centres in kpc, on a slab ``z`` the heights of the layer
        centres above the mid-plane in kpc; on ``point``, ``label`` and
        ``tau_<element>``/``dtau_<element>`` for every element of ``[tensor.timescales]`` (in
        ``tensor.unit``). Variables: ``census (point, run, t, state)`` int32, ``v_over_v0
        (point, run, t)`` float64, ``lattice`` uint8 and ``tc_age`` (int16, int32 from
        ``t_now`` = 32768) on ``(point, run, epoch, y, x)`` (``(point, run, epoch, z, y, x)``
        on a slab), ``active (y, x)`` uint8 (on a slab the mask of every layer: they are all
        alike); on a colonizable disk also ``census_outer``, ``v_over_v_disk`` and ``disk (y,
        x)`` (docs/model.md §16; without a ``grid`` section ``active`` is then every
        non-inert cell, the GHZ being unknown). Numeric variables carry CF ``units`` and
        ``long_name``; the lattice ``flag_values``/``flag_meanings``; ``tc_age`` its
        ``_FillValue`` −1.

        What the ensemble does not know is left out: ``x``/``y``/``z`` values and ``tau_*`` without a
        ``grid`` or ``tensor`` section in ``config`` (e.g. from :func:`simulate` called without
        one), the spatial variables when neither the grid nor a snapshot gives the box. The
        snapshots of :func:`simulate` are slices of one array per variable, which the dataset
        takes as it is; others (e.g. built by hand) are copied into one array each.

        Args:
            labels: one label per tensor point, the ``label`` coordinate (left out if
                ``None``); :func:`ghz_jax.io.save_results` gives
                :func:`ghz_jax.io.point_labels` of the configuration.

        Returns:
            The Dataset; arrays are in memory, global attributes as in the results file
            (``config_toml`` and ``created_utc`` from ``metadata`` where it has them, as a
            loaded ensemble does).
        """
        import xarray as xr

        coords = _axis_coords(self, labels)
        data = {
            "census": (("point", "run", "t", "state"), self.census.astype(np.int32, copy=False), _cf(
                "active cells in each state, M_sigma(t)", "1",
                "Cells of the GHZ annulus in state sigma after t steps; each row sums to V0. "
                "docs/model.md §6.")),
            "v_over_v0": (("point", "run", "t"), self.v_over_v0.astype(np.float64, copy=False), _cf(
                "fraction of GHZ cells holding a TC, V/V0 = M_3(t)/V0", "1", "docs/model.md §6.")),
        }
        if self.census_outer is not None:
            data["census_outer"] = (("point", "run", "t", "state"), self.census_outer.astype(
                np.int32, copy=False), _cf(
                "active cells outside the GHZ in each state", "1",
                "Cells of the colonizable disk outside the GHZ annulus in state sigma after t "
                "steps; each row sums to V_outer. docs/model.md §16."))
            data["v_over_v_disk"] = (("point", "run", "t"), self.v_over_v_disk, _cf(
                "fraction of the colonizable disk's cells holding a TC", "1",
                "(M_3 + M_3 outside the GHZ)/(V0 + V_outer). docs/model.md §16."))
        spatial_coords, spatial_data = _spatial(self)
        return xr.Dataset({**data, **spatial_data}, {**coords, **spatial_coords}, _file_attrs(self))


def _axis_coords(ens: Ensemble, labels: Sequence[str] | None) -> dict:
    """The coordinates of ``point``, ``run``, ``t``, ``state`` and ``epoch``."""
    from ..model import T_OFFSET_GYR, disk_age_gyr

    P, R, T1, _ = ens.census.shape
    cfg = ens.config
    t_offset = cfg.get("time", {}).get("t_offset_gyr", T_OFFSET_GYR)
    first_run = cfg.get("run", {}).get("first_run", ens.metadata.get("first_run", 0))
    t = np.arange(T1, dtype=np.int32)
    epochs = np.array(sorted(ens.snapshots), dtype=np.int32)
    coords = {
        "point": ("point", np.arange(P, dtype=np.int32),
                  _cf("index of the transition-tensor point (sweep value)", "1")),
        **_timescale_coords(cfg, P),
        "run": ("run", np.arange(first_run, first_run + R, dtype=np.int64),
                _cf("Monte Carlo run id: its key is fold_in(PRNGKey(seed), run)", "1")),
        "t": ("t", t, _cf("time since the start of the model, in steps of dt = 1 Myr", "Myr")),
        "disk_age_gyr": ("t", disk_age_gyr(t, t_offset), _cf(
            f"thin-disk age, t*dt/1000 + t_offset_gyr (t_offset_gyr = {t_offset:g})", "Gyr")),
        "state": ("state", np.array(_STATE_NAMES, dtype=object),
                  {"long_name": "cell state sigma = 0, 1, 2, 3"}),
        "epoch": ("epoch", epochs, _cf("snapshot epoch: time since the start of the model", "Myr")),
        "epoch_disk_age_gyr": ("epoch", disk_age_gyr(epochs, t_offset),
                               _cf("thin-disk age of the snapshot epoch", "Gyr")),
    }
    if labels is not None:
        if len(labels) != P:
            raise ValueError(f"to_xarray: {len(labels)} labels for {P} tensor points")
        coords["label"] = ("point", np.array(list(labels), dtype=object),
                           {"long_name": "label of the transition-tensor point"})
    return coords


def _box(ens: Ensemble) -> tuple[dict, tuple, np.ndarray, np.ndarray | None] | None:
    """``(coords, dims, active, disk)`` of the lattice: the ``x``/``y`` coordinates in kpc (and
    ``z`` on a slab; none without ``[grid]``), the spatial dims of a snapshot (``("y", "x")``,
    or ``("cell",)`` on the polar lattice) and the masks of one layer (``disk`` None without a
    colonizable disk), from ``[grid]`` or else the first snapshot; None where neither gives the
    lattice."""
    from ..model import INERT, PolarGeometry, make_geometry

    epochs = sorted(ens.snapshots)
    if "grid" in ens.config:
        geometry = make_geometry({**ens.config["grid"], "layers": ens.layers},
                                 ens.config.get("rotation"))
        if isinstance(geometry, PolarGeometry):
            return _rings(geometry), ("cell",), geometry.active, None
        n = geometry.n
        disk = geometry.plane_active if geometry.beyond_ghz else None
        coords = {}
        if geometry.layers:
            coords["z"] = ("z", np.array(geometry.height_kpc), {
                **_cf("height of the layer centre above the Galactic mid-plane", "kpc"),
                "axis": "Z", "positive": "up"})
        # Cell centres, as Geometry.radius_kpc places them: the box is centred on the GC.
        centres = (np.arange(n) + 0.5 - n / 2) * geometry.cell_kpc
        for axis in "yx":
            coords[axis] = (axis, centres, {
                **_cf(f"Galactocentric {axis} of the cell centre", "kpc"), "axis": axis.upper()})
        return coords, ("y", "x"), geometry.plane_ghz, disk
    if epochs:
        first = ens.snapshots[epochs[0]]["lattice"]
        plane = first[0, 0, 0] if first.ndim == 5 else first[0, 0]  # the layers are all alike
        return {}, ("y", "x") if plane.ndim == 2 else ("cell",), plane != INERT, None
    return None


def _rings(geometry) -> dict:
    """The ``cell`` coordinates of a polar lattice (docs/model.md §19): ring, radius and
    azimuth at t = 0 (each ring turns by its own ``Ω`` since)."""
    return {
        "cell": ("cell", np.arange(geometry.n_cells, dtype=np.int32),
                 _cf("flat index of the cell on the polar lattice, ring by ring", "1")),
        "ring": ("cell", geometry.cell_ring, _cf("ring of the cell, from the inside out", "1")),
        "r_kpc": ("cell", geometry.radius_kpc, _cf("Galactocentric radius of the cell centre", "kpc")),
        "azimuth0_turns": ("cell", geometry.cell_centre / 2.0**32, _cf(
            "azimuth of the cell centre at t = 0; ring i has turned by Omega(r_i) t since", "1")),
    }


def _over_epochs(arrays: list[np.ndarray]) -> np.ndarray:
    """``np.stack(arrays, axis=2)``: the epochs' ``(points, runs, ...)`` snapshots as one
    array, without a copy where they are the consecutive slices of one (as
    :func:`~ghz_jax.ensemble.simulate` writes them)."""
    base = arrays[0].base
    if (isinstance(base, np.ndarray) and base.ndim == arrays[0].ndim + 1
            and base.shape[2] == len(arrays)
            and all(a.__array_interface__ == base[:, :, i].__array_interface__
                    for i, a in enumerate(arrays))):
        return base
    return np.stack(arrays, axis=2)


def _spatial(ens: Ensemble) -> tuple[dict, dict]:
    """``(coords, data)``: ``x``/``y`` (``z`` on a slab) in kpc (from ``[grid]``), ``active``
    (and ``disk``) on ``(y, x)`` (``(cell,)`` on the polar lattice) and the snapshot arrays
    ``lattice``/``tc_age`` stacked over ``epoch``; nothing where the lattice is unknown."""
    from ._driver import _age_dtype

    box = _box(ens)
    if box is None:
        return {}, {}
    coords, plane, active, disk = box
    P, R, T1, _ = ens.census.shape
    epochs, layers = sorted(ens.snapshots), ens.layers
    if epochs:
        lattice = _over_epochs([ens.snapshots[e]["lattice"] for e in epochs])
        tc_age = _over_epochs([ens.snapshots[e]["tc_age"] for e in epochs])
    else:
        empty = (P, R, 0, *((layers,) if layers else ()), *active.shape)
        lattice = np.zeros(empty, np.uint8)
        tc_age = np.zeros(empty, _age_dtype(T1 - 1))
    dims = ("point", "run", "epoch", *(("z",) if layers else ()), *plane)
    # On a slab the masks are those of every layer (Geometry.active is one layer broadcast).
    every = ("; the same in every layer of the slab, so {} is N_z times the sum" if layers
             else "; {} is the sum")
    data = {
        "active": (plane, np.asarray(active, dtype=np.uint8), {
            **_cf("cell of the GHZ annulus r_inner <= r < r_outer", "1",
                  f"r of the cell centre{every.format('V0')}. docs/model.md §1."),
            "flag_values": np.array([0, 1], np.uint8), "flag_meanings": "outside_ghz inside_ghz"}),
        **({} if disk is None else {"disk": (("y", "x"), np.asarray(disk, dtype=np.uint8), {
            **_cf("cell of the colonizable disk disk_inner <= r < disk_outer", "1",
                  f"r of the cell centre{every.format('V0 + V_outer')}. docs/model.md §16."),
            "flag_values": np.array([0, 1], np.uint8), "flag_meanings": "inert on_disk"})}),
        "lattice": (dims, lattice.astype(np.uint8, copy=False), {
            **_cf("cell state sigma at the snapshot epoch", "1",
                  f"{'Layer z, row' if layers else 'Row'} y, column x (a cell of the polar lattice); 4 "
                  "marks an inert cell outside "
                  "the annulus. docs/model.md §1, §6."),
            "flag_values": np.arange(5, dtype=np.uint8), "flag_meanings": _FLAG_MEANINGS}),
        "tc_age": (dims, tc_age, {
            **_cf("age of the technological civilization of the cell", "Myr",
                  "Steps since the cell last entered sigma = 3, 0 for one that arrived in the last "
                  "step; -1 (the fill value) where sigma != 3. docs/model.md §6."),
            "_FillValue": tc_age.dtype.type(-1), "valid_min": tc_age.dtype.type(0)}),
    }
    return coords, data


def _file_attrs(ens: Ensemble) -> dict:
    """The global attributes: format, CF metadata, the configuration and the provenance."""
    meta = ens.metadata
    vers = meta.get("versions") or versions()
    return {
        "format": ens.FORMAT,
        "Conventions": "CF-1.8",
        "title": "Galactic Habitable Zone probabilistic cellular automaton: an ensemble of histories",
        "source": f"ghz_jax {vers.get('ghz_jax', 'unknown')}, a JAX simulator of the "
                  "Vukotic & Cirkovic (2012) model (docs/model.md)",
        "references": _REFERENCE,
        "description": (
            "Ensemble of histories of the Vukotic & Cirkovic (2012) Galactic Habitable Zone "
            "probabilistic cellular automaton, written by ghz_jax (see docs/model.md). Axes: "
            "points of transition-tensor space (sweep), Monte Carlo runs, steps of 1 Myr."),
        "config_toml": meta.get("config_toml", ""),
        "config_json": json.dumps(ens.config),
        **({"seed": int(meta["seed"])} if "seed" in meta else {}),
        "versions_json": json.dumps(vers),
        # What the file holds in its own attributes is not repeated in metadata_json.
        "metadata_json": json.dumps(
            {k: v for k, v in meta.items() if k not in ("created_utc", "config_toml")}, default=str),
        "V0": int(ens.V0),
        **({"V_outer": ens.V_outer} if ens.census_outer is not None else {}),
        "created_utc": meta.get("created_utc") or _utc_now(),
    }


#: The ``state`` coordinate: the names of σ = 0, 1, 2, 3 (docs/model.md §2).
_STATE_NAMES = ("no life", "simple life", "complex life", "TC")
#: CF ``flag_meanings`` of the lattice values 0..4 (4 = inert, outside the annulus).
_FLAG_MEANINGS = "no_life simple_life complex_life technological_civilization inert"
#: The ``references`` attribute: the paper whose model this is.
_REFERENCE = ("Vukotic, B. & Cirkovic, M. M. (2012), Astrobiological Complexity with Probabilistic "
             "Cellular Automata, Origins of Life and Evolution of Biospheres 42, 347-371, "
             "arXiv:1206.3467")


def _utc_now() -> str:
    """The current UTC time, ISO 8601 to the second (``created_utc``)."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _cf(long_name: str, units: str, comment: str = "") -> dict:
    return {"long_name": long_name, "units": units, **({"comment": comment} if comment else {})}


def _timescale_coords(cfg: dict, points: int) -> dict:
    """``tau_<element>`` and ``dtau_<element>`` on ``point`` for every element of
    ``[tensor.timescales]``, a swept element taking its ``sweep.tau`` (docs/model.md §2)."""
    tensor, sweep = cfg.get("tensor", {}), cfg.get("sweep", {})
    if "timescales" not in tensor:
        return {}
    unit = tensor.get("unit", "yr")
    taus = sweep.get("tau", [])
    per_point = (sweep_timescales(tensor["timescales"], sweep.get("elements", []), taus)
                 if len(taus) == points else [tensor["timescales"]] * points)
    out = {}
    for name, (_, dtau) in tensor["timescales"].items():
        out[f"tau_{name}"] = ("point", np.array([p[name][0] for p in per_point], np.float64), _cf(
            f"mean timescale tau of the transition {name}", unit))
        out[f"dtau_{name}"] = ("point", np.full(points, dtau, np.float64), _cf(
            f"half-width dtau of the range [tau - dtau, tau + dtau] of tau of {name}", unit))
    return out


def versions() -> dict[str, str]:
    """Versions of the packages that determine a result."""

    out = {}
    for name in ("ghz_jax", "jax", "jaxlib", "numpy", "scipy", "h5py", "equinox"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = "not installed"
    out["jax_backend"] = jax.default_backend()
    out["prng_impl"] = str(jax.config.jax_default_prng_impl)
    out["cpu"] = _cpu()
    return out


# XLA:CPU compiles for the host's vector extensions, and float32 exp, log and the gamma
# sampler's rejection tests round differently with and without FMA (docs/model.md §11), so a
# result names the CPU it was made on.
_ISA = ("avx512f", "avx2", "fma", "avx", "sse4_2", "neon", "asimd")


@functools.cache  # the host does not change within a process
def _cpu() -> str:
    """The host CPU's model and which of :data:`_ISA` it has, e.g. ``"AMD EPYC; avx512f avx2
    fma avx sse4_2"`` (``platform.processor()`` where ``/proc/cpuinfo`` is not readable)."""
    try:
        info = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    fields = {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in info if ":" in line)}
    model = fields.get("model name") or fields.get("CPU part") or platform.machine()
    flags = set((fields.get("flags") or fields.get("Features") or "").split())
    return f"{model}; " + " ".join(f for f in _ISA if f in flags)

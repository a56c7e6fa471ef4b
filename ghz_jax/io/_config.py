"""The user-facing configuration: one documented TOML schema for a whole run (docs/model.md §12.3).

Sections map onto the model's parts: ``[grid]`` and ``[time]`` (docs/model.md §1), ``[habitability]``
(§4), ``[resets]`` (§5), ``[tensor]`` and ``[sweep]`` (§2), ``[run]`` and ``[output]`` (how to run
an ensemble and where its results go, §6, §10–§12). A configuration is layered: the schema defaults (the
values of docs/model.md, i.e. the ``paper`` preset), then a preset, then a TOML file, then
``section.key=value`` overrides; :func:`resolve` fills what is missing, checks every value by
building the model objects, and names the offending TOML key in a one-line :class:`ConfigError`:
a model object's :class:`~ghz_jax.model.ParameterError` names the parameter as the object does,
and :data:`PARAMETER_KEYS` says which key sets it.
"""

from __future__ import annotations

import copy
import json
import math
import os
import textwrap
import tomllib
from collections.abc import Iterable, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis import FermiTests
from ..ensemble import BATCHING, DEFAULT_EPOCHS, RunSpec
from ..kernels import KERNEL_NAMES
from ..model import (
    CONVERSIONS,
    ONSET_MODES,
    PAPER_TABLE2_YR,
    RADIAL_MODES,
    RESET_KIND,
    RESET_PRESETS,
    SPREAD_MODES,
    STELLAR_DENSITY,
    T_OFFSET_GYR,
    UNITS,
    WAITING_MODES,
    Galaxy,
    Geometry,
    Habitability,
    ParameterError,
    Resets,
    RotationCurve,
    TransitionTensor,
    Weights,
    below_step,
    default_amr,
    default_sfr,
    is_timer,
    load_curve,
    make_geometry,
    panspermia_timescales,
    parse_element,
    stack,
    step_text,
    sweep_timescales,
)
from ..model import point_labels as tensor_point_labels

#: The presets, as overrides of the schema defaults (which are docs/model.md's values). ``quick`` is
#: the same physics at a coarse resolution; retune it here and nowhere else.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"grid.cells_per_kpc": 100.0, "run.runs": 10, "time.t_now": 10_000},
    "quick": {"grid.cells_per_kpc": 10.0, "run.runs": 4, "time.t_now": 10_000},
}
DEFAULT_PRESET = "quick"


class ConfigError(ValueError):
    """A configuration problem, in one line that starts with the TOML key it concerns.

    A ``ValueError``. A problem found by a model object (a
    :class:`~ghz_jax.model.ParameterError`) is its ``__cause__``.

    Attributes:
        key: the dotted TOML key, e.g. ``"grid.cells_per_kpc"`` or ``"tensor.timescales.P_134"``
            (a section's name for a problem of a whole section), or ``None`` for a problem
            that is no one key's: an unreadable file, a malformed ``--set``, an unknown preset.
        keys: every key the message names, ``key`` first (several where one object found
            several bad values).
    """

    def __init__(self, key: str | None, message: str, keys: Iterable[str] = ()):
        if key and not message.startswith(key):
            message = f"{key}: {message}"
        super().__init__(message)
        self.key = key
        self.keys: tuple[str, ...] = tuple(keys) or ((key,) if key else ())

    def __reduce__(self):
        return (type(self), (self.key, str(self), self.keys))


@dataclass(frozen=True)
class Key:
    """One configuration key: its default, its type and the comment written above it."""

    default: Any
    kind: str  # "int", "float", "bool", "str", "list[<kind>]", "timescales" or "resets"
    doc: str


def with_added_keys(cfg: Mapping) -> dict:
    """``cfg`` with every key of :data:`SCHEMA` that a section of it lacks set to the key's
    default (a copy). A file written before a key existed thus reads as that version ran: every
    key added since defaults to the behaviour before it (e.g. ``grid.beyond_ghz = false``), so
    files of either age compare equal where they ran the same model."""
    out = copy.deepcopy(dict(cfg))
    for section, keys in SCHEMA.items():
        if isinstance(out.get(section), dict):
            for name, key in keys.items():
                out[section].setdefault(name, copy.deepcopy(key.default))
    return out


def _choices(values: Iterable[str]) -> str:
    return " | ".join(f'"{v}"' for v in values)


_GEO, _HAB, _RES, _RUN, _FERMI = Geometry(), Habitability(), Resets(), RunSpec(), FermiTests()
_ROT = RotationCurve()
#: The kernels of the polar lattice (grid.lattice = "polar", docs/model.md §19).
POLAR_KERNELS = ("exact", "clock")
_WEIGHTS = Weights()
_STATE = ("no life", "simple life", "complex life", "a TC")
# Short descriptions of the paper's Table 1 elements, for the comments of [tensor.timescales].
_MEANING = {
    "P_010": "biogenesis, the 'Copernican' hypothesis",
    "P_100": "sterilization by intrinsic life hostility",
    "P_120": "simple to complex life, the 'Cambrian explosion'",
    "P_200": "sterilization of complex life",
    "P_210": "extermination of complex life",
    "P_230": "noogenesis, the rise of a TC",
    "P_300": "sterilization of a TC's system",
    "P_310": "destruction of a TC",
    "P_320": "destruction of a TC, complex life survives",
    "P_034": "colonization of a lifeless system",
    "P_134": "colonization of a simple-life system",
    "P_234": "colonization of a complex-life system",
    "P_012": "panspermia",
    "P_013": "panspermia",
    "P_014": "panspermia",
}

SCHEMA: dict[str, dict[str, Key]] = {
    "grid": {
        "cells_per_kpc": Key(_GEO.cells_per_kpc, "float",
            "Lattice resolution R (paper: 100, i.e. 10-pc cells); the box has 2*r_outer_kpc*R "
            "cells a side. Unit: cells per kpc. Allowed: > 0, 3 to 46340 cells a side (int32 "
            "cell indices); a run too large for the memory is refused before it starts. "
            "docs/model.md §1, §12.1."),
        "r_inner_kpc": Key(_GEO.r_inner_kpc, "float",
            "Inner radius of the GHZ annulus r_inner <= r < r_outer (r of the cell centre). "
            "Unit: kpc. Allowed: 0 <= r_inner_kpc < r_outer_kpc. docs/model.md §1."),
        "r_outer_kpc": Key(_GEO.r_outer_kpc, "float",
            "Outer radius of the GHZ annulus, also half the side of the box (without "
            "beyond_ghz). Unit: kpc. Allowed: r_inner_kpc < r_outer_kpc < inf. docs/model.md §1."),
        "beyond_ghz": Key(_GEO.beyond_ghz, "bool",
            "Extend the lattice to the colonizable disk disk_inner_kpc <= r < disk_outer_kpc: "
            "TCs colonize it beyond the GHZ, life arises there by itself only with the weight "
            "weights.outside_ghz, and the results carry the outer region's census and V over "
            "the whole disk beside the GHZ's V/V0. Allowed: true | false. docs/model.md §16."),
        "disk_inner_kpc": Key(_GEO.disk_inner_kpc, "float",
            "Inner radius of the colonizable disk (with beyond_ghz). Unit: kpc. Allowed: "
            "0 <= disk_inner_kpc <= r_inner_kpc. docs/model.md §16."),
        "disk_outer_kpc": Key(_GEO.disk_outer_kpc, "float",
            "Outer radius of the colonizable disk, then half the side of the box (with "
            "beyond_ghz). Unit: kpc. Allowed: r_outer_kpc <= disk_outer_kpc < inf. "
            "docs/model.md §16."),
        "layers": Key(_GEO.layers, "int",
            "0: the paper's 2-D plane. N_z >= 1: a 3-D slab of N_z layers of cubic cells "
            "(side 1/cells_per_kpc) centred on the mid-plane, with the 26-cell Moore "
            "neighbourhood, GRB balls, V0 counted in 3-D and 3-D snapshots (e.g. 45 layers at "
            "cells_per_kpc = 25: +-0.9 kpc, three scale heights). Allowed: integer >= 0, at most "
            "2^31 - 1 cells in the box. docs/model.md §17."),
        "vertical": Key(_GEO.vertical, "str",
            "The slab's vertical density profile rho(z)/rho(0), weighting the chance of "
            "habitability, the reset rates and the stellar-density weight (with layers >= 1). "
            'Allowed: "exponential" (exp(-|z|/scale_height_kpc)) | "uniform". docs/model.md §17.'),
        "scale_height_kpc": Key(_GEO.scale_height_kpc, "float",
            "Scale height h of the exponential vertical profile (with layers >= 1). Unit: kpc. "
            "Allowed: finite, > 0. docs/model.md §17."),
        "lattice": Key("cartesian", "str",
            'The lattice: "cartesian" (the paper\'s square box) or "polar" (rings of width '
            "1/cells_per_kpc kpc cut into cells of about equal arc length, which turn with the "
            "rotation curve of [rotation]; the 2-D GHZ annulus only, without beyond_ghz or "
            'layers; kernels "exact" and "clock"). Allowed: "cartesian" | "polar". '
            "docs/model.md §19."),
    },
    "time": {
        "t_now": Key(Galaxy.__dataclass_fields__["t_now"].default, "int",
            "Myr from the start to the present (t = 0..t_now; lookback age a = (t_now - t) Myr). "
            "Unit: Myr. Allowed: integer in [1, 1000000]. docs/model.md §1."),
        "dt_myr": Key(Galaxy.__dataclass_fields__["dt_myr"].default, "float",
            "The automaton's step: 1 (the paper's) or 1/k for an integer k in [1, 100] (0.5, "
            "0.25, 0.1, ...); every probability and reset rate is then per step of dt_myr, and "
            "every output stays on the Myr axis. Unit: Myr. Allowed: 1/k, k integer in "
            "[1, 100], with t_now/dt_myr <= 1000000. docs/model.md §18."),
        "t_offset_gyr": Key(T_OFFSET_GYR, "float",
            "Added to t*dt on plot axes: thin-disk age = t*dt/1000 + t_offset_gyr (the first "
            "3.1 Gyr lack the metallicity for planets). Labels only, no effect on the dynamics. "
            "Unit: Gyr. Allowed: finite. docs/model.md §1."),
    },
    "rotation": {
        "curve": Key(_ROT.curve, "str",
            "The disk's rotation curve on the polar lattice (grid.lattice = \"polar\"; no "
            "effect on the Cartesian one): \"flat\" (v_c_kms at every radius), \"solid\" "
            "(solid body, v_c_kms * r / r_ref_kpc), \"none\" or \"table\" (speeds_kms at "
            'radii_kpc, linear between them, constant beyond). Allowed: "flat" | "solid" | '
            '"none" | "table". docs/model.md §19.2.'),
        "v_c_kms": Key(_ROT.v_c_kms, "float",
            "Circular speed of the flat curve, and of the solid body at r_ref_kpc. Unit: km/s. "
            "Allowed: [0, 1000]. docs/model.md §19.2."),
        "r_ref_kpc": Key(_ROT.r_ref_kpc, "float",
            "Radius at which the solid body turns at v_c_kms. Unit: kpc. Allowed: finite, > 0. "
            "docs/model.md §19.2."),
        "radii_kpc": Key([], "list[float]",
            "Radii of the table curve (curve = \"table\"), at least 2, increasing. Unit: kpc. "
            "Allowed: finite, >= 0. docs/model.md §19.2."),
        "speeds_kms": Key([], "list[float]",
            "Circular speeds at radii_kpc (curve = \"table\"), one per radius. Unit: km/s. "
            "Allowed: [0, 1000]. docs/model.md §19.2."),
    },
    "habitability": {
        "f_hab": Key(_HAB.f_hab, "float",
            "Fraction of active cells that ever become habitable. Unitless. Allowed: [0, 1]. "
            "docs/model.md §4."),
        "radial": Key(_HAB.radial, "str",
            "Radial weighting of that fraction: \"uniform\", or \"exponential\" "
            "(f_hab*exp(-(r - r_inner_kpc)/scale_length_kpc)). Allowed: "
            f"{_choices(RADIAL_MODES)}. docs/model.md §4."),
        "scale_length_kpc": Key(_HAB.scale_length_kpc, "float",
            "Scale length of the exponential disk (used when radial = \"exponential\"). "
            "Unit: kpc. Allowed: finite, > 0. docs/model.md §4."),
        "onset": Key(_HAB.onset, "str",
            "When cells become habitable: \"pfr\" draws each cell's onset step from the planet "
            "formation rate; \"immediate\" makes every habitable cell so at t = 0 (the exact "
            f"Markov-chain law of docs/model.md §9). Allowed: {_choices(ONSET_MODES)}. docs/model.md §4."),
        "sfr_csv": Key("", "str",
            "Star formation history SFR(lookback age): \"\" = the packaged table, a SCHEMATIC "
            "shape of Rocha-Pinto et al. (2000), not digitized data; else a CSV path (relative "
            "to the working directory): '#' provenance lines, a header row 'age_gyr,<name>', "
            "rows of age [Gyr] and SFR [arbitrary units, >= 0, > 0 at age 0]. Drives the onset "
            "of habitability and the reset rates. Allowed: \"\" or a readable CSV file. "
            "docs/model.md §4, §5."),
        "amr_csv": Key("", "str",
            "Age-metallicity relation [Fe/H](lookback age): \"\" = the packaged "
            "[Fe/H] = -0.70 + 0.56*(15 - a)/15; else a CSV path as for sfr_csv, rows of "
            "age [Gyr] and [Fe/H] [dex]. Allowed: \"\" or a readable CSV file. docs/model.md §4."),
    },
    "resets": {
        "sn_rate": Key(_RES.sn_rate, "float",
            "Type II supernova hits per cell per Myr today, scaled in time by SFR(a)/SFR(0); "
            "a calibration knob, not a measurement. Unit: 1/(cell Myr). Allowed: "
            f"[0, {Resets.MAX_RATE:g}] (0 = no supernovae; at {Resets.MAX_RATE:g} every cell is "
            "hit in every step). docs/model.md §5."),
        "grb_rate": Key(_RES.grb_rate, "float",
            "Gamma-ray burst hits per cell per Myr today, scaled like sn_rate; a calibration "
            f"knob. Unit: 1/(cell Myr). Allowed: [0, {Resets.MAX_RATE:g}] (0 = no GRBs). "
            "docs/model.md §5."),
        "grb_radius_kpc": Key(_RES.grb_radius_kpc, "float",
            "Radius of the disc of cells one GRB hits (area-equivalent of a beamed burst). "
            f"Unit: kpc. Allowed: [0, {Resets.MAX_GRB_RADIUS_KPC:g}]. docs/model.md §5."),
        "correlated": Key(_RES.correlated, "bool",
            "true: spatially correlated events (a supernova hits one cell, a GRB a whole disc); "
            "false: independent per-cell coin flips at the same per-cell rate (an explicit "
            "approximation). Allowed: true | false. docs/model.md §5."),
    },
    "tensor": {
        "unit": Key("yr", "str",
            "Unit of the numbers in [tensor.timescales] and sweep.tau; timescales not given are "
            "the paper's Table 2 converted to it. Allowed: "
            f"{_choices(UNITS)}. docs/model.md §2."),
        "spread": Key("entry", "str",
            "How tau is drawn from [tau - dtau, tau + dtau]: \"entry\" = per cell, each time it "
            "enters the source state; \"run\" = once per Monte Carlo run; \"none\" = means only. "
            f"Allowed: {_choices(SPREAD_MODES)}. docs/model.md §2."),
        "conversion": Key("exp", "str",
            "Timescale to per-step probability: \"exp\" = 1 - exp(-dt/tau), \"linear\" = "
            f"dt/tau (needs tau >= dt). Allowed: {_choices(CONVERSIONS)}. docs/model.md §2."),
        "waiting": Key("memoryless", "str",
            "How an intrinsic (k = 0) element's tau +- dtau becomes a waiting time: "
            "\"memoryless\" = a constant hazard dt/tau' (tau' by tensor.spread); \"uniform\" = "
            "a timer lasting max(U[tau - dtau, tau + dtau], dt); \"gamma\" = a timer with mean "
            "tau and standard deviation dtau (needs dtau = 0 or dtau >= tau/30). Under a timer, "
            "spread and conversion apply to the forced elements only; the relaxed kernel needs "
            f"\"memoryless\". Allowed: {_choices(WAITING_MODES)}. docs/model.md §2a."),
        "timescales": Key({k: list(v) for k, v in PAPER_TABLE2_YR.items()}, "timescales",
            "P_ijk = [tau, dtau] in tensor.unit (or tau alone: dtau = 0) for k = 0 (intrinsic) "
            "and k = 1..4 (forced by each Moore neighbour in state k - 1). Allowed: tau >= the "
            "step dt = 1 Myr (1e6 yr; inf switches an element off), dtau >= 0. Elements not "
            "listed keep the paper's "
            "Table 2 value (0 when not in Table 2). docs/model.md §2, §3."),
        "panspermia": Key(False, "bool",
            "true: add the panspermia elements P_012, P_013 and P_014 (life carried from a "
            "neighbour in state 1, 2 or 3 to a lifeless system) at the paper's timescale "
            "of 1e9 yr at the solar radius, dtau = 0, where [tensor.timescales] does not set "
            "them; they are weighted by the stellar density ([weights]). Allowed: true | false. "
            "docs/model.md §15."),
        "resets": Key("sterilize", "resets",
            "Response to a reset hit (k = 5): \"sterilize\" (P_105 = P_205 = P_305 = 1) or "
            "\"simple_life_survives\" (P_215 = P_315 = 1), or a table [tensor.resets] of "
            "P_ij5 = probability of i -> j given a hit. Allowed: "
            f"{_choices(RESET_PRESETS)} | table. docs/model.md §5."),
    },
    "weights": {
        "scale_length_kpc": Key(_WEIGHTS.scale_length_kpc, "float",
            "Scale length L of the stellar-density weight exp(-(r - r_sun_kpc)/L) (exponential "
            "disk). Unit: kpc. Allowed: finite, > 0. docs/model.md §15."),
        "r_sun_kpc": Key(_WEIGHTS.r_sun_kpc, "float",
            "Radius where the stellar-density weight is 1 (the Sun's). Unit: kpc. Allowed: "
            "finite, > 0. docs/model.md §15."),
        "outside_ghz": Key(_WEIGHTS.outside_ghz, "float",
            "Factor on the hazard of every biogenesis element (intrinsic from sigma = 0: "
            "P_010, P_020, P_030) in the cells of the colonizable disk outside the GHZ "
            "(grid.beyond_ghz); 0: no life arises there by itself. Under a timer reading "
            "(tensor.waiting) it must be 0 or 1. Allowed: finite, >= 0. docs/model.md §16."),
        "elements": Key({}, "weights",
            "Per-cell weight of an element's hazard, P_ijk = w: a number >= 0 (the same "
            f"everywhere), \"{STELLAR_DENSITY}\", or a radial table [[r_kpc, w], ...] (>= 2 rows, "
            "increasing r, linear in between, held beyond the ends). The hazard becomes "
            "w * h (intrinsic) or w * n * h (forced). P_012, P_013 and P_014 default to "
            f"\"{STELLAR_DENSITY}\", every other element to 1. Under a timer reading "
            "(tensor.waiting) an intrinsic element's weight must be 0 or 1. Allowed: elements of "
            "[tensor.timescales]. docs/model.md §15."),
    },
    "sweep": {
        "elements": Key([], "list[str]",
            "Elements whose tau is swept, e.g. [\"P_134\", \"P_234\"] for the colonization "
            "timescale. Allowed: names in [tensor.timescales], each once; [] = no sweep. "
            "docs/model.md §2."),
        "tau": Key([], "list[float]",
            "One tensor point per value: every element of sweep.elements gets tau = value "
            "(dtau kept). Unit: tensor.unit. Allowed: each >= the step dt = 1 Myr (1e6 yr); "
            "[] = no sweep; give both lists "
            "or neither. docs/model.md §2."),
    },
    "run": {
        "runs": Key(_RUN.runs, "int",
            "Monte Carlo runs per tensor point. Allowed: integer in [1, 100000]. docs/model.md §6."),
        "seed": Key(_RUN.seed, "int",
            "Base random seed: run r uses fold_in(PRNGKey(seed), first_run + r), so every run "
            "is reproducible. Allowed: integer in [0, 2147483647]."),
        "first_run": Key(_RUN.first_run, "int",
            "Id of the first run: split one ensemble over machines by giving each the same seed "
            "and disjoint run ids. Allowed: integer in [0, 2147483647], with first_run + runs - 1 "
            "at most 2147483647 (run ids are int32)."),
        "chunk_steps": Key(_RUN.chunk_steps, "int",
            "Steps per compiled chunk; progress, checkpoints and snapshots happen between "
            "chunks, the results do not depend on it. Allowed: integer in [1, 1000000]."),
        "snapshot_epochs": Key(list(DEFAULT_EPOCHS), "list[int]",
            "Steps at which the full lattice and TC ages are stored (paper: t = 9500, and every "
            "100 Myr over the last Gyr). Allowed: integers in [0, time.t_now]. docs/model.md §6."),
        "kernel": Key(_RUN.kernel.name, "str",
            "Sampler of the update rule: \"clock\" = the fast hazard-clock kernel, \"event\" = "
            "the clock kernel's law with work per step following the events (faster on a CPU; "
            "the box with colonization by TCs only), \"auto\" = event on a CPU, clock on an "
            "accelerator (clock on the polar lattice), \"exact\" = the "
            "reference step (the same distribution, different random numbers), \"relaxed\" = the "
            "differentiable straight-through kernel (its lattice is the exact step's). Allowed: "
            f"{_choices(KERNEL_NAMES)}. docs/model.md §10."),
        "batching": Key(_RUN.batching, "str",
            "How the runs (and tensor points) on one device are advanced: \"map\" one after "
            "another, \"vmap\" as one vectorised program, \"auto\" = map on a CPU, vmap on "
            "an accelerator; the results are bitwise the same. Allowed: "
            f"{_choices(BATCHING)}."),
        "memory_limit_gb": Key(0.0, "float",
            "Refuse a run estimated to need more memory than this. Unit: GiB. Allowed: >= 0 "
            "(0 = the memory available when the run starts)."),
    },
    "output": {
        "path": Key("ghz_results.h5", "str",
            "Results file of `ghz-jax run` (HDF5, written atomically; relative to the working "
            "directory). Allowed: a file path in an existing, writable directory. docs/model.md §6."),
        "checkpoint": Key("", "str",
            "\"\" = no checkpoint; else a file the run state is saved to after every chunk: "
            "rerun the same command to resume; it is removed once the results file is saved. Allowed: "
            "\"\" or a file path in an existing, writable directory."),
        "progress": Key(True, "bool",
            "Show a progress bar (steps, steps/s, time left) on stderr. Allowed: true | false."),
    },
    "atlas": {
        "free": Key(["P_134=P_234", "P_310"], "list[str]",
            "The free timescales of `ghz-jax atlas`, one grid axis each; \"P_134=P_234\" ties "
            "elements to one timescale (default: colonization, then the TC lifetime; add "
            "\"P_230\" for noogenesis). Allowed: 1-3 distinct tensor elements or tied groups. "
            "docs/model.md §14."),
        "lower": Key([7.0, 6.0], "list[float]",
            "Lower end of each axis, log10(tau / yr), one per free entry. Allowed: >= 6 (the "
            "1-Myr step), < upper. docs/model.md §14."),
        "upper": Key([9.0, 8.5], "list[float]",
            "Upper end of each axis, log10(tau / yr), one per free entry. Allowed: finite, > "
            "lower. docs/model.md §14."),
        "points": Key([12, 12], "list[int]",
            "Grid points per axis (evenly spaced in log10 tau, ends included); every point gets "
            "run.runs runs with the same run keys. Allowed: integers in [1, 1000]. docs/model.md §14."),
        "threshold": Key(_FERMI.threshold, "float",
            "The global test V/V0 < threshold, at t_now and over the window. Unitless. "
            "Allowed: (0, 1]. docs/model.md §14.2."),
        "window_myr": Key(_FERMI.window_myr, "float",
            "Window before t_now of the global test on the largest V/V0. Unit: Myr. "
            "Allowed: >= 0. docs/model.md §14.2."),
        "radius_kpc": Key(_FERMI.radius_kpc, "float",
            "Radius of the silent sphere around the Sun and each observer (paper: 100 pc). "
            "Unit: kpc. Allowed: >= 0. docs/model.md §14.2."),
        "min_age_myr": Key(_FERMI.min_age_myr, "float",
            "A TC breaks the silence if it is at least this much older than the observer "
            "(paper: 1 Myr). Unit: Myr. Allowed: >= 0. docs/model.md §14.2."),
        "observer_max_age_myr": Key(_FERMI.observer_max_age_myr, "float",
            "Observers like us hold a TC at most this old. Unit: Myr. Allowed: >= 0. "
            "docs/model.md §14.2."),
        "observer_min_sojourn_myr": Key(_FERMI.observer_min_sojourn_myr, "float",
            "... that arose from the cell's own complex life after an unbroken sigma = 2 "
            "sojourn of at least this long. Unit: Myr. Allowed: >= 0. docs/model.md §14.2."),
        "hart_window_myr": Key(_FERMI.hart_window_myr, "float",
            "Hart's test: the observer's cell never held a TC during this long before now, "
            "apart from its own. Unit: Myr. Allowed: >= 0. docs/model.md §14.2."),
        "r_sun_kpc": Key(_FERMI.r_sun_kpc, "float",
            "Galactocentric radius of the Sun and of the observers' ring. Unit: kpc. Allowed: "
            "within the GHZ annulus. docs/model.md §14.2."),
        "sun_azimuth_deg": Key(_FERMI.sun_azimuth_deg, "float",
            "Azimuth of the Sun on the lattice, from the +x axis. Unit: degrees. Allowed: finite. "
            "docs/model.md §14.2."),
        "level": Key(_FERMI.level, "float",
            "A point is consistent with a test where the test's probability is >= level "
            "(the observed silence not rejected at this level). Allowed: (0, 1]. docs/model.md §14.3."),
        "path": Key("ghz_atlas.nc", "str",
            "Atlas file of `ghz-jax atlas` (netCDF-4/HDF5, written atomically). Allowed: a file "
            "path in an existing, writable directory. docs/model.md §14.3."),
        "work_dir": Key("", "str",
            "Directory keeping finished points, so that an interrupted atlas resumes point by "
            "point; removed once the atlas file is saved. Allowed: \"\" (= PATH.points beside the "
            "atlas file) or a directory path. docs/model.md §14.1."),
    },
}

#: The TOML key each model parameter is set by: ``(kind, param)`` of a
#: :class:`~ghz_jax.model.ParameterError`'s problem → key. Tensor elements ``P_ijk`` follow a
#: rule instead (:func:`toml_key`). The curves are named by the quantity they hold.
PARAMETER_KEYS: dict[tuple[str, str], str] = {
    **{("RotationCurve", k): f"rotation.{k}"
       for k in ("curve", "v_c_kms", "r_ref_kpc", "radii_kpc", "speeds_kms")},
    **{("Geometry", k): f"grid.{k}" for k in ("lattice", "cells_per_kpc", "r_inner_kpc", "r_outer_kpc",
                                                "beyond_ghz", "disk_inner_kpc", "disk_outer_kpc",
                                                "layers", "vertical", "scale_height_kpc")},
    ("Galaxy", "t_now"): "time.t_now",
    ("Galaxy", "dt_myr"): "time.dt_myr",
    ("Galaxy", "sfr"): "habitability.sfr_csv",
    ("Galaxy", "amr"): "habitability.amr_csv",
    ("InputCurve", "sfr"): "habitability.sfr_csv",
    ("InputCurve", "feh"): "habitability.amr_csv",
    **{("Habitability", k): f"habitability.{k}" for k in ("f_hab", "radial", "scale_length_kpc", "onset")},
    **{("Resets", k): f"resets.{k}" for k in ("sn_rate", "grb_rate", "grb_radius_kpc", "correlated")},
    **{("TransitionTensor", k): f"tensor.{k}"
       for k in ("unit", "spread", "conversion", "waiting", "timescales", "resets")},
    **{("Weights", k): f"weights.{k}" for k in ("scale_length_kpc", "r_sun_kpc", "outside_ghz")},
    **{("RunSpec", k): f"run.{k}"
       for k in ("runs", "seed", "first_run", "chunk_steps", "snapshot_epochs", "kernel", "batching")},
}


def toml_key(kind: str, param: str) -> str | None:
    """The TOML key that sets a model parameter, or ``None`` where no key does.

    ``kind`` and ``param`` as a :class:`~ghz_jax.model.ParameterError` names them
    (:data:`PARAMETER_KEYS`); a tensor element ``"P_ijk"`` is ``tensor.timescales.P_ijk`` for
    k = 0..4 and ``tensor.resets.P_ij5`` for k = 5 (docs/model.md §2, §5)."""
    key = PARAMETER_KEYS.get((kind, param))
    if key is None and kind == "TransitionTensor":
        try:
            k = parse_element(param)[2]
        except ValueError:
            return None
        key = f"tensor.{'resets' if k == RESET_KIND else 'timescales'}.{param}"
    elif key is None and kind == "Weights":
        key = f"weights.elements.{param}"
    return key


def point_labels(cfg: Mapping, points: int) -> list[str]:
    """One label per tensor point of a configuration, naming what differs from Table 2.

    The labels of :func:`~ghz_jax.model.point_labels` (the paper's Table 2, docs/model.md §2);
    ``point p`` for a configuration that does not describe ``points`` points."""
    try:
        full = _fill(cfg)
        labels = tensor_point_labels(_build_tensor(full["tensor"], full["sweep"]))
    except (ConfigError, ParameterError, KeyError):
        labels = []
    return labels if len(labels) == points else [f"point {p}" for p in range(points)]


# ----------------------------------------------------------------------------- layering
def preset_config(name: str = DEFAULT_PRESET) -> dict:
    """The (partial) configuration of a preset: ``paper`` or ``quick``."""
    if name not in PRESETS:
        raise ConfigError(None, f"preset {name!r}: allowed {', '.join(PRESETS)}")
    cfg: dict = {}
    for dotted, value in PRESETS[name].items():
        _set(cfg, dotted.split("."), value)
    return cfg


def default_config(preset: str = DEFAULT_PRESET) -> dict:
    """The complete configuration of a preset, every key filled in."""
    return _fill(preset_config(preset))


def merge(base: Mapping, top: Mapping) -> dict:
    """``top`` layered over ``base``: tables are merged key by key, other values replaced."""
    out = copy.deepcopy(dict(base))
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_toml(path: str | os.PathLike) -> dict:
    """Read a TOML configuration file (not yet validated: see :func:`resolve`)."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise ConfigError(None, f"config file {path}: cannot read it: {e.strerror or e}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(None, f"config file {path}: not valid TOML: {e}") from None


def apply_overrides(cfg: Mapping, overrides: Iterable[str]) -> dict:
    """``cfg`` with ``"section.key=value"`` overrides applied (sub-tables: ``a.b.c=value``).

    ``value`` is read as a TOML value (``3``, ``1e-4``, ``true``, ``[25, 50]``, ``"text"``);
    anything that is not valid TOML, and any value of a string key, is taken as bare text."""
    out = copy.deepcopy(dict(cfg))
    for item in overrides:
        dotted, sep, text = item.partition("=")
        dotted = dotted.strip()
        if not sep or not dotted:
            raise ConfigError(None, f"--set {item!r}: expected section.key=value")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        key = SCHEMA.get(dotted.split(".")[0], {}).get(dotted.partition(".")[2])
        if key is not None and key.kind == "str" and not isinstance(value, str):
            value = text.strip()
        _set(out, dotted.split("."), value)
    return out


def _set(cfg: dict, path: list[str], value) -> None:
    node = cfg
    for depth, part in enumerate(path[:-1]):
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(".".join(path[:depth + 1]), "is a value, not a table")
    node[path[-1]] = value


# ----------------------------------------------------------------------------- checking
_WORDS = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string"}
_PLURAL = {"int": "integers", "float": "numbers", "str": "strings"}


def _coerce(path: str, kind: str, value):
    """``value`` checked against ``kind`` (ints are accepted for floats), or ConfigError."""
    ok = {
        "int": isinstance(value, int) and not isinstance(value, bool),
        "float": isinstance(value, (int, float)) and not isinstance(value, bool),
        "bool": isinstance(value, bool),
        "str": isinstance(value, str),
    }
    if kind.startswith("list["):
        if not isinstance(value, list):
            raise ConfigError(path, f"{path} = {value!r}: expected a list of {_PLURAL[kind[5:-1]]}")
        return [_coerce(f"{path}[{a}]", kind[5:-1], v) for a, v in enumerate(value)]
    if not ok[kind]:
        raise ConfigError(path, f"{path} = {value!r}: expected {_WORDS[kind]}")
    return float(value) if kind == "float" else value


def _fill(cfg: Mapping) -> dict:
    """Every key of the schema, from ``cfg`` or the defaults, type-checked; unknown keys are
    errors. Timescales not given are Table 2 in the configured unit."""
    if not isinstance(cfg, Mapping):
        raise ConfigError(None, f"configuration: expected a table of sections, got {cfg!r}")
    unknown = [s for s in cfg if s not in SCHEMA]
    if unknown:
        raise ConfigError(unknown[0], f"unknown section; allowed sections: {', '.join(SCHEMA)}")
    out: dict = {}
    for section, keys in SCHEMA.items():
        given = cfg.get(section, {})
        if not isinstance(given, Mapping):
            raise ConfigError(section, f"{section} = {given!r}: expected a table [{section}]")
        bad = [k for k in given if k not in keys]
        if bad:
            raise ConfigError(
                f"{section}.{bad[0]}", f"unknown key; allowed keys in [{section}]: {', '.join(keys)}"
            )
        out[section] = {}
        for name, key in keys.items():
            if key.kind in ("timescales", "resets", "weights"):
                continue
            value = given.get(name, copy.deepcopy(key.default))
            out[section][name] = _coerce(f"{section}.{name}", key.kind, value)
    tensor, given = out["tensor"], cfg.get("tensor", {})
    tensor["resets"] = _fill_resets(given.get("resets", SCHEMA["tensor"]["resets"].default))
    tensor["timescales"] = _fill_timescales(given.get("timescales", {}), tensor["unit"],
                                            tensor["panspermia"])
    out["weights"]["elements"] = _fill_weights(cfg.get("weights", {}).get("elements", {}))
    return out


def _fill_timescales(given, unit: str, panspermia: bool = False) -> dict:
    if not isinstance(given, Mapping):
        raise ConfigError("tensor.timescales",
                          f"tensor.timescales = {given!r}: expected a table [tensor.timescales]")
    if unit not in UNITS:
        raise ConfigError("tensor.unit", f"tensor.unit = {unit!r}: allowed {', '.join(UNITS)}")
    scale = UNITS["yr"] / UNITS[unit]
    # 12 significant digits undo the rounding of the unit conversion (1e9 yr -> 1000.0 Myr).
    out = {n: [float(f"{v * scale:.12g}") for v in tv] for n, tv in PAPER_TABLE2_YR.items()}
    if panspermia:
        out.update({n: list(tv) for n, tv in panspermia_timescales(unit).items()})
    for name, value in given.items():
        path = f"tensor.timescales.{name}"
        if _k_of(path, name) == RESET_KIND:
            raise ConfigError(path, "k = 5 elements are reset probabilities, set them in [tensor.resets]")
        pair = value if isinstance(value, list) else [value, 0.0]
        if len(pair) != 2:
            raise ConfigError(path, f"{path} = {value!r}: expected [tau, dtau] in tensor.unit, or tau")
        out[name] = [_coerce(path, "float", v) for v in pair]
    return out


def _fill_weights(given) -> dict:
    if not isinstance(given, Mapping):
        raise ConfigError("weights.elements",
                          f"weights.elements = {given!r}: expected a table [weights.elements]")
    for name in given:
        _k_of(f"weights.elements.{name}", name)
    return dict(given)  # the values are checked by Weights (docs/model.md §15)


def _fill_resets(given):
    if isinstance(given, str):
        return given
    if not isinstance(given, Mapping):
        raise ConfigError(
            "tensor.resets", f"tensor.resets = {given!r}: expected {_choices(RESET_PRESETS)} or a "
            "table of P_ij5 probabilities"
        )
    for name in given:
        if _k_of(f"tensor.resets.{name}", name) != RESET_KIND:
            raise ConfigError(f"tensor.resets.{name}", "only k = 5 elements (P_ij5) are reset probabilities")
    return {name: _coerce(f"tensor.resets.{name}", "float", p) for name, p in given.items()}


def _k_of(path: str, name: str) -> int:
    """The ``k`` of an element name, or a ConfigError at ``path``."""
    try:
        return parse_element(name)[2]
    except ValueError as e:
        raise ConfigError(path, str(e)) from None


def _config_error(err: ParameterError, fallback: str, lead: str | None = None) -> ConfigError:
    """A model object's :class:`~ghz_jax.model.ParameterError` in the configuration's terms.

    Each problem becomes its line led by its TOML key (:func:`toml_key`), the lines joined by
    ``"; "`` into one.

    Args:
        err: the error a constructor raised.
        fallback: the key of a problem no key sets (e.g. the section, ``"tensor"``).
        lead: if given, every problem is reported under ``fallback``, its own line led by
            ``lead`` (a sweep point: ``"sweep.tau = 50"``).

    Returns:
        The :class:`ConfigError`, ``key`` the first problem's key, ``keys`` all of them.
    """
    keys, parts = [], []
    for problem in err.problems:
        key = toml_key(err.kind, problem.param) if lead is None else None
        if key is None:
            key = fallback
            parts.append(f"{lead or fallback}: {problem.line()}")
        else:
            parts.append(problem.line(key))
        keys.append(key)
    return ConfigError(keys[0], "; ".join(parts), dict.fromkeys(keys))


@contextmanager
def _building(fallback: str, lead: str | None = None):
    """Building the model objects is the validation: a ParameterError becomes a ConfigError
    (:func:`_config_error`); any other exception is a bug and passes through."""
    try:
        yield
    except ParameterError as e:
        raise _config_error(e, fallback, lead) from e


# ----------------------------------------------------------------------------- resolving
@dataclass(frozen=True, eq=False)
class Resolved:
    """A validated configuration and the objects it describes (built by :func:`resolve`).

    Attributes:
        galaxy: the :class:`~ghz_jax.model.Galaxy` of ``[grid]``, ``[time]`` and
            ``[habitability]``.
        tensor: the :class:`~ghz_jax.model.TransitionTensor` of ``[tensor]``; batched
            (:func:`~ghz_jax.model.stack`, one point per ``sweep.tau``) when a sweep is given,
            a single tensor otherwise.
        resets: the :class:`~ghz_jax.model.Resets` of ``[resets]``.
        spec: the :class:`~ghz_jax.ensemble.RunSpec` of ``[run]``.
        output: ``{"path", "checkpoint" (None for none), "progress"}`` of ``[output]``.
        config: the complete configuration, every key filled in.
        memory_limit_bytes: ``run.memory_limit_gb`` in bytes, or ``None`` for the memory
            available.
    """

    galaxy: Galaxy
    tensor: TransitionTensor
    resets: Resets
    spec: RunSpec
    output: dict
    config: dict
    memory_limit_bytes: int | None

    @property
    def result_config(self) -> dict:
        """The configuration less what cannot change a result; a checkpoint is matched against it.

        Left out: where it is written, progress, the memory limit, ``run.chunk_steps`` and
        ``run.batching`` (the results are bitwise the same under any of them), so a resumed run
        may change those. Everything else (runs, seed, first run, kernel, snapshot epochs and
        the physics) stays."""
        cfg = copy.deepcopy(self.config)
        del cfg["output"], cfg["atlas"]
        for key in ("memory_limit_gb", "chunk_steps", "batching"):
            del cfg["run"][key]
        return cfg


def resolve(cfg: Mapping) -> Resolved:
    """Validate a (possibly partial) configuration and build the model objects.

    All sections (docs/model.md §1–§6, §12.3). Raises :class:`ConfigError`, one line naming
    the TOML key."""
    cfg = _fill(cfg)
    g, tm, hb = cfg["grid"], cfg["time"], cfg["habitability"]

    with _building("grid"):
        geometry = make_geometry(g, cfg["rotation"])
    if not math.isfinite(tm["t_offset_gyr"]):
        raise ConfigError("time.t_offset_gyr", f"time.t_offset_gyr = {tm['t_offset_gyr']}: must be finite")
    with _building("habitability"):
        habitability = Habitability(hb["f_hab"], hb["radial"], hb["scale_length_kpc"], hb["onset"])
        sfr = load_curve(hb["sfr_csv"], "sfr") if hb["sfr_csv"] else default_sfr()
        amr = load_curve(hb["amr_csv"], "feh", nonnegative=False) if hb["amr_csv"] else default_amr()
    with _building("weights"):
        w = cfg["weights"]
        weights = Weights(w["elements"], w["scale_length_kpc"], w["r_sun_kpc"], w["outside_ghz"])
    with _building("time"):  # also refuses a planet formation rate that vanishes on [0, t_now]
        galaxy = Galaxy(geometry, tm["t_now"], sfr, amr, habitability, weights, tm["dt_myr"])
    with _building("resets"):
        resets = Resets(**cfg["resets"])

    tensor = _build_tensor(cfg["tensor"], cfg["sweep"])
    with _building("weights"):  # weighted elements the tensor lacks, or a timer's bad weight
        weights.check(tensor.elements, is_timer(tensor.waiting), geometry.beyond_ghz)

    run = cfg["run"]
    if run["kernel"] not in KERNEL_NAMES:
        raise ConfigError("run.kernel", f"run.kernel = {run['kernel']!r}: allowed {KERNEL_NAMES}")
    kernel = run["kernel"]
    if g.get("lattice") == "polar" and kernel == "auto":
        kernel = "clock"  # the event kernel does not run on the polar lattice (§10.4)
    elif g.get("lattice") == "polar" and kernel not in POLAR_KERNELS:
        raise ConfigError("run.kernel", f"run.kernel = {run['kernel']!r}: on the polar lattice "
                          f"(grid.lattice) allowed {POLAR_KERNELS} (docs/model.md §19)")
    with _building("run"):
        spec = RunSpec(
            runs=run["runs"], seed=run["seed"], first_run=run["first_run"],
            chunk_steps=run["chunk_steps"], snapshot_epochs=tuple(run["snapshot_epochs"]),
            kernel=kernel, batching=run["batching"],
        )
        spec.validate_for(galaxy)
    run["snapshot_epochs"] = list(spec.snapshot_epochs)
    if not (0.0 <= run["memory_limit_gb"] < math.inf):
        raise ConfigError("run.memory_limit_gb",
                          f"run.memory_limit_gb = {run['memory_limit_gb']}: must be finite and >= 0")
    # A limit beyond 2^63 bytes (8 EiB) limits nothing: capped, so that a huge one (1e300) is no
    # float overflow (inf bytes) when turned into an integer.
    gib = min(run["memory_limit_gb"], 2.0**33)
    memory = None if gib == 0 else max(1, int(gib * 2**30))

    out = cfg["output"]
    _check_target("output.path", out["path"])
    if out["checkpoint"]:
        _check_target("output.checkpoint", out["checkpoint"])
        if Path(out["checkpoint"]).resolve() == Path(out["path"]).resolve():
            raise ConfigError("output.checkpoint",
                              f"output.checkpoint = {out['checkpoint']!r}: must differ from output.path")
    output = {"path": out["path"], "checkpoint": out["checkpoint"] or None, "progress": out["progress"]}
    return Resolved(galaxy, tensor, resets, spec, output, cfg, memory)


def _build_tensor(t: dict, sweep: dict) -> TransitionTensor:
    """The tensor of ``[tensor]``, or the stacked points of ``[sweep]`` (docs/model.md §2)."""
    _refuse_sub_step(t)
    with _building("tensor"):
        base = TransitionTensor.from_dict(t)
    elements, taus = sweep["elements"], sweep["tau"]
    if not elements and not taus:
        return base
    if not (elements and taus):
        raise ConfigError("sweep.elements", "sweep.elements and sweep.tau: give both lists (or neither)",
                          ("sweep.elements", "sweep.tau"))
    for name in elements:
        if name not in t["timescales"]:
            raise ConfigError(
                "sweep.elements", f"sweep.elements: {name!r} is not in [tensor.timescales] "
                f"({', '.join(t['timescales'])})"
            )
    if len(set(elements)) != len(elements):
        raise ConfigError("sweep.elements", f"sweep.elements = {elements}: an element is listed twice")
    bad = [v for v in taus if not v > 0]
    if bad:
        raise ConfigError("sweep.tau", f"sweep.tau: {bad[0]} {t['unit']}, every value must be > 0")
    low = [v for v in taus if below_step(v * UNITS[t["unit"]])]
    if low:
        raise ConfigError("sweep.tau", f"sweep.tau: {low[0]:g} {t['unit']} is below the step "
                          f"dt = {step_text()}; every value must be >= the step (check "
                          "tensor.unit; docs/model.md §2)")
    points = []
    for tau, scales in zip(taus, sweep_timescales(t["timescales"], elements, taus)):
        with _building("sweep.tau", lead=f"sweep.tau = {tau:g}"):
            points.append(TransitionTensor.from_dict({**t, "timescales": scales}))
    return stack(points)


def _refuse_sub_step(t: dict) -> None:
    """A mean timescale below the step ``dt = 1 Myr`` is refused, every such element named by its
    key (``"tensor.timescales.P_230: tau = 600 yr is below the step dt = 1 Myr (1e6 yr); ..."``):
    the 1-Myr step cannot resolve it, and it is most likely a unit mix-up (600 Myr read in
    ``tensor.unit = "yr"``). ``tau <= 0`` is left to the tensor's own checks."""
    low = [(name, tv[0]) for name, tv in t["timescales"].items()
           if tv[0] > 0 and below_step(tv[0] * UNITS[t["unit"]])]
    if low:
        keys = [f"tensor.timescales.{name}" for name, _ in low]
        raise ConfigError(keys[0], "; ".join(
            f"{key}: tau = {tau:g} {t['unit']} is below the step dt = {step_text()}; a timescale "
            "must be >= the step (check tensor.unit; docs/model.md §2)"
            for key, (_, tau) in zip(keys, low)), keys)


def _check_target(key: str, path: str) -> None:
    """Fail before running, not after, on a results or checkpoint path that cannot be written.

    Only a regular file (or a new name) is a target: an existing regular file is replaced
    atomically, a directory, device, FIFO or socket is refused."""
    p = Path(path)
    if not path:
        raise ConfigError(key, "must not be empty")
    if p.is_dir():
        raise ConfigError(key, f"{key} = {path!r}: is a directory")
    if p.exists() and not p.is_file():
        raise ConfigError(key, f"{key} = {path!r}: is not a regular file (a device, FIFO or "
                          "socket); give the path of a regular file to write or replace")
    parent = p.parent
    if not parent.is_dir():
        raise ConfigError(key, f"{key} = {path!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise ConfigError(key, f"{key} = {path!r}: directory {str(parent)!r} is not writable")


# ----------------------------------------------------------------------------- TOML output
def to_toml(cfg: Mapping, header: str = "") -> str:
    """The complete configuration as TOML, loadable with :func:`load_toml`.

    A comment above every key gives its meaning, unit, allowed values and docs/model.md
    section; ``header`` lines come first, as comments."""
    cfg = _fill(cfg)
    lines = [f"# {ln}" if ln else "#" for ln in header.splitlines()]
    lines += [
        "# ghz_jax configuration: the Vukotic & Cirkovic (2012) GHZ automaton (see docs/model.md).",
        "# Every key is documented above it: meaning, unit, allowed values, docs/model.md section.",
        "# Run it with `ghz-jax run --config FILE.toml`; override one key with",
        "# `--set section.key=value`.",
    ]
    for section, keys in SCHEMA.items():
        lines += ["", f"[{section}]"]
        tables = []  # sub-tables follow the section's plain keys, as TOML requires
        for name, key in keys.items():
            value = cfg[section][name]
            if isinstance(value, dict):
                tables.append((f"{section}.{name}", key.doc, value))
                continue
            lines += _comment(key.doc) + [f"{name} = {_value(value)}"]
        for table, doc, entries in tables:
            lines += ["", *_comment(doc), f"[{table}]"]
            for element, value in entries.items():
                lines += _comment(_element_doc(element, cfg["tensor"]["unit"]))
                lines.append(f"{element} = {_value(value)}")
    return "\n".join(lines) + "\n"


def _comment(doc: str) -> list[str]:
    return ["# " + ln for ln in textwrap.wrap(doc, 96)]


def _element_doc(name: str, unit: str) -> str:
    i, j, k = parse_element(name)
    how = ("intrinsic" if k == 0 else "given a reset hit" if k == RESET_KIND
           else f"forced by each neighbour with {_STATE[k - 1]}")
    doc = f"{name}: {_STATE[i]} -> {_STATE[j]}, {how}"
    if name in _MEANING:
        doc += f" ({_MEANING[name]})"
    if k == RESET_KIND:
        return doc + ". Probability in [0, 1]. docs/model.md §5."
    if name in PAPER_TABLE2_YR:
        tau, dtau = PAPER_TABLE2_YR[name]
        doc += f"; paper Table 2: [{tau:g}, {dtau:g}] yr"
    return doc + f". [tau, dtau] in {unit}. docs/model.md §2."


def _value(v) -> str:
    """A TOML value; large and small floats in exponent form (1e+09, not 1000000000.0)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isfinite(v) and v != 0 and not 1e-4 <= abs(v) < 1e5:
            return np.format_float_scientific(v, unique=True, trim="-")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string (ASCII-escaped) is a valid TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)

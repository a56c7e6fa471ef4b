"""The options of the Fermi-paradox tests of an atlas (docs/model.md §14.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FermiTests:
    """The Fermi-paradox tests of an atlas (docs/model.md §14.2), with their options.

    Attributes:
        threshold: ``θ``: the global test is ``V/V0 < θ`` at ``t_now`` (default 0.01).
        window_myr: the test is also made on the largest ``V/V0`` over the last
            ``window_myr`` Myr (default 2000).
        radius_kpc: radius of the silent sphere around the Sun and each observer, kpc
            (default 0.1: the paper's 100 pc).
        min_age_myr: a TC breaks the silence if it is at least this much older than the
            observer, Myr (default 1; the Sun's own TC is taken to be of age 0).
        observer_max_age_myr: observers like us hold a TC at most this old, Myr (default 1).
        observer_min_sojourn_myr: ... that arose after an unbroken σ = 2 sojourn of at least
            this long, Myr (default 500).
        hart_window_myr: Hart's test: an observer's cell never held a TC during this many Myr
            before now, apart from its own (default 4000).
        r_sun_kpc: galactocentric radius of the Sun and of the observers' ring, kpc (8).
        sun_azimuth_deg: azimuth of the Sun on the lattice, degrees from +x (default 0).
        level: a point is consistent with a test where the test's probability is at least
            ``level`` (default 0.05), i.e. where the observed silence is not rejected at 5 %.
    """

    threshold: float = 0.01
    window_myr: float = 2000.0
    radius_kpc: float = 0.1
    min_age_myr: float = 1.0
    observer_max_age_myr: float = 1.0
    observer_min_sojourn_myr: float = 500.0
    hart_window_myr: float = 4000.0
    r_sun_kpc: float = 8.0
    sun_azimuth_deg: float = 0.0
    level: float = 0.05

    def __post_init__(self):
        problems = []
        for name in ("threshold", "level"):
            v = getattr(self, name)
            if not (0.0 < v <= 1.0):
                problems.append(f"{name} = {v}: must be in (0, 1]")
        for name in ("window_myr", "radius_kpc", "min_age_myr", "observer_max_age_myr",
                     "observer_min_sojourn_myr", "hart_window_myr", "r_sun_kpc"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                problems.append(f"{name} = {v}: must be finite and >= 0")
        if not np.isfinite(self.sun_azimuth_deg):
            problems.append(f"sun_azimuth_deg = {self.sun_azimuth_deg}: must be finite")
        if problems:
            raise ValueError("invalid Fermi tests: " + "; ".join(problems))

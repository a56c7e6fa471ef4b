"""The result of an ensemble: census, snapshots, configuration and metadata (docs/model.md §6)."""

from __future__ import annotations

import importlib.metadata as md
from dataclasses import dataclass, field

import jax
import numpy as np


@dataclass
class Ensemble:
    """Results of :func:`simulate` (or :func:`ghz_jax.io.load_results`).

    ``census``: ``(points, runs, t_now + 1, 4)`` int32 ``M_σ(t)``. ``snapshots``:
    ``{epoch: {"lattice": (points, runs, n, n) uint8, "tc_age": (points, runs, n, n) int}}``
    (σ = 4 marks inert cells; TC age −1 where σ ≠ 3). ``V0``: active cells. ``config``:
    the full resolved configuration (a dict), ``metadata``: seed, versions, timings."""

    census: np.ndarray
    snapshots: dict[int, dict[str, np.ndarray]]
    V0: int
    config: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)

    @property
    def v_over_v0(self) -> np.ndarray:
        """``(points, runs, t_now + 1)`` ``V/V0(t) = M_3(t) / V0`` (docs/model.md §6)."""
        return self.census[..., 3] / self.V0

    @property
    def t(self) -> np.ndarray:
        """Steps ``0..t_now`` (Myr since the start)."""
        return np.arange(self.census.shape[2])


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
    return out

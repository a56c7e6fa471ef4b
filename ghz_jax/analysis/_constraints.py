"""Fermi-paradox boundary conditions and the likelihood over runs (docs/model.md §7).

Each constraint is a function of one run's history, in a hard (indicator) and a soft
(differentiable) form:

* global: ``V/V0(t_now) < θ``; soft ``sigmoid((θ − V/V0)/ε)``;
* local silence: "no TC of age ≥ A within radius r of the Sun", evaluated for every active
  cell of the solar ring (a cell is on the ring if its centre lies within half a cell of
  ``R⊙ = 8`` kpc) from a snapshot lattice and its TC ages (:func:`~ghz_jax.model.tc_age`). A
  run's value is the *fraction* of ring cells that are silent, i.e. the probability that the
  Sun, put on a random ring cell, sees silence. The radius test is on cell centres and
  includes the observer's own cell; a TC younger than A (our own, say) never counts.

The likelihood of a parameter point is the probability of the constraint over runs, estimated
by the mean of the per-run values (:func:`~ghz_jax.analysis.likelihood`,
:func:`~ghz_jax.analysis.log_likelihood`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.signal import convolve2d

from ..model import DT_MYR, Geometry, disc_offsets

#: Galactocentric radius of the Sun, kpc (docs/model.md §7 default).
R_SUN_KPC = 8.0


# ----------------------------------------------------------------------------- global
def global_hard(v_over_v0, threshold) -> jax.Array:
    """``1.0`` where ``V/V0(t_now) < threshold``, else ``0.0`` (any shape)."""
    return (jnp.asarray(v_over_v0) < threshold).astype(jnp.float32)


def global_soft(v_over_v0, threshold, eps) -> jax.Array:
    """``sigmoid((threshold − V/V0)/eps)``: the smooth global constraint (→ hard as eps → 0).

    Args:
        v_over_v0: ``V/V0(t_now)`` per run, any shape.
        threshold: ``θ``, the largest allowed fraction of GHZ cells holding a TC.
        eps: ``ε``, the width of the sigmoid (in units of ``V/V0``).

    Returns:
        Float values in (0, 1), of the shape of ``v_over_v0``.
    """
    return jax.nn.sigmoid((threshold - jnp.asarray(v_over_v0)) / eps)


# ----------------------------------------------------------------------------- local
def solar_ring(geometry: Geometry, r_sun_kpc: float = R_SUN_KPC) -> np.ndarray:
    """``(n, n)`` bool: active cells whose centre lies within half a cell of ``r_sun_kpc``."""
    ring = geometry.active & (np.abs(geometry.radius_kpc - r_sun_kpc) <= 0.5 * geometry.cell_kpc)
    if not ring.any():
        raise ValueError(f"no active cell within half a cell of r = {r_sun_kpc} kpc")
    return ring


def nearby_sum(weight, geometry: Geometry, radius_kpc: float) -> jax.Array:
    """The sum of ``weight`` over the disc of radius ``radius_kpc`` around each cell.

    The disc holds the cells whose centre lies within ``radius_kpc`` of the cell's centre,
    itself included; nothing beyond the box counts.

    Args:
        weight: ``(n, n)`` per-cell weights (bool or float).
        geometry: the lattice (its resolution turns ``radius_kpc`` into cells).
        radius_kpc: the disc radius, kpc.

    Returns:
        ``(n, n)`` float32 sums.
    """
    disc = jnp.asarray(disc_offsets(radius_kpc * geometry.cells_per_kpc), jnp.float32)
    return convolve2d(jnp.asarray(weight, jnp.float32), disc, mode="same")


def _old(tc_age, min_age_myr: float):
    return jnp.asarray(tc_age) >= min_age_myr / DT_MYR


def local_silence_hard(lattice, tc_age, geometry: Geometry, *, min_age_myr: float = 1.0,
                       radius_kpc: float = 0.1, r_sun_kpc: float = R_SUN_KPC) -> jax.Array:
    """Fraction of solar-ring cells with no TC of age ≥ ``min_age_myr`` within ``radius_kpc``.

    Args:
        lattice: ``(n, n)`` uint8 snapshot lattice.
        tc_age: ``(n, n)`` int TC ages in steps (Myr), −1 where σ ≠ 3, as
            :func:`~ghz_jax.model.tc_age` gives.
        geometry: the lattice's geometry.
        min_age_myr: ``A``, the age from which a TC counts, Myr (default 1).
        radius_kpc: ``ρ``, the radius of the silent sphere, kpc (default 0.1).
        r_sun_kpc: the radius of the solar ring, kpc (default 8).

    Returns:
        Scalar float32 in [0, 1].

    Raises:
        ValueError: no active cell lies on the solar ring.
    """
    old = (jnp.asarray(lattice) == 3) & _old(tc_age, min_age_myr)
    ring = solar_ring(geometry, r_sun_kpc)
    seen = nearby_sum(old, geometry, radius_kpc)
    return jnp.mean((seen < 0.5)[ring].astype(jnp.float32))


def local_silence_soft(tc_weight, tc_age, geometry: Geometry, *, min_age_myr: float = 1.0,
                       radius_kpc: float = 0.1, r_sun_kpc: float = R_SUN_KPC,
                       eps: float = 0.1) -> jax.Array:
    """Differentiable :func:`~ghz_jax.analysis.local_silence_hard` (docs/model.md §7).

    The ring mean of ``sigmoid((0.5 − Σ_nearby w)/eps)`` with ``w = tc_weight · [age ≥ A]``;
    the ages are the hard ones. For one-hot ``tc_weight`` it equals the hard form to within
    ``sigmoid(−0.5/eps)``.

    Args:
        tc_weight: ``(n, n)`` float relaxed TC occupancy (``state.x[3]`` of
            :class:`~ghz_jax.kernels.RelaxedKernel`).
        tc_age: ``(n, n)`` int hard TC ages in steps (Myr), −1 where σ ≠ 3.
        geometry: the lattice's geometry.
        min_age_myr: ``A``, Myr (default 1).
        radius_kpc: ``ρ``, kpc (default 0.1).
        r_sun_kpc: the radius of the solar ring, kpc (default 8).
        eps: ``ε``, the width of the sigmoid, in cells (default 0.1).

    Returns:
        Scalar float in (0, 1), differentiable in ``tc_weight``.
    """
    w = jnp.asarray(tc_weight) * _old(tc_age, min_age_myr)
    ring = solar_ring(geometry, r_sun_kpc)
    seen = nearby_sum(w, geometry, radius_kpc)
    return jnp.mean(jax.nn.sigmoid((0.5 - seen) / eps)[ring])


# ----------------------------------------------------------------------------- likelihood
def likelihood(per_run, axis: int = -1) -> jax.Array:
    """Probability of a constraint over runs: the mean of per-run values in [0, 1]."""
    return jnp.mean(jnp.asarray(per_run), axis=axis)


def log_likelihood(per_run, axis: int = -1) -> jax.Array:
    """``log`` of :func:`likelihood` (``−inf`` where no run satisfies the constraint)."""
    return jnp.log(likelihood(per_run, axis))

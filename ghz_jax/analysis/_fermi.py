"""Observers like us and the silence they see (docs/model.md §7.1).

Three quantities of one run's state at step ``t``, beyond the ring fraction of
:func:`~ghz_jax.analysis.local_silence_hard`:

* **Local silence at the Sun**: no TC of age ≥ A within ρ of one fixed Sun cell (the paper's
  example, "no TC one Myr or more older than us within 100 pc of the Sun").
* **Observers like us**: solar-ring cells whose TC arose, within the last Myr, from their own
  complex life after a long unbroken σ = 2 sojourn, not by colonization; and how many of them
  see no TC older than themselves (by A or more) nearby.
* **Hart's constraint**: how many of those observers were never held by a TC during the last
  window (4 Gyr by default) before their own.

The observers need how each cell's state arose, the :class:`~ghz_jax.kernels.CellRecord` of
``ClockKernel(record=True)``. Every function takes one run's arrays (no batch axis; vmap or
loop over runs), numpy or jax; the geometry and the keyword options are static, so each works
under ``jax.jit`` with those fixed (:func:`sun_cell` is numpy only). Ages and times are in
steps (1 Myr); lengths in kpc; the radius test is on cell centres (as
:func:`~ghz_jax.analysis.nearby_sum`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..kernels import ORIGIN_INTRINSIC
from ..model import DT_MYR, Geometry, disc_offsets
from ._constraints import R_SUN_KPC, _old, solar_ring


# ----------------------------------------------------------------------------- the Sun
def sun_cell(geometry: Geometry, r_sun_kpc: float = R_SUN_KPC, azimuth_deg: float = 0.0) -> tuple[int, int]:
    """The active cell nearest the Sun (docs/model.md §7.1).

    The Sun is the point at galactocentric radius ``r_sun_kpc`` and azimuth ``azimuth_deg``
    (0 along +x, the column axis; 90 along +y, the row axis). Cell centres are those of
    :attr:`~ghz_jax.model.Geometry.radius_kpc`. Of equally near cells (distances equal to
    1e-6 of a cell) the first in row-major order is taken: on an even box the +x axis runs
    between two rows, and the row of smaller index is taken.

    Args:
        geometry: the lattice.
        r_sun_kpc: the Sun's galactocentric radius, kpc (default 8).
        azimuth_deg: its azimuth, degrees (default 0).

    Returns:
        ``(row, col)`` of the cell.

    Raises:
        ValueError: ``r_sun_kpc`` lies outside the annulus ``[r_inner, r_outer]``, or the
            geometry is a 3-D slab (the tests of this module are defined in the plane,
            docs/model.md §17).
    """
    if geometry.layers:
        raise ValueError(f"sun_cell: geometry.layers = {geometry.layers}: the Sun, the observers "
                         "and their silence are defined in the plane (layers = 0)")
    if not geometry.r_inner_kpc <= r_sun_kpc <= geometry.r_outer_kpc:
        raise ValueError(f"r_sun_kpc = {r_sun_kpc} lies outside the annulus "
                         f"[{geometry.r_inner_kpc}, {geometry.r_outer_kpc}] kpc")
    c = (np.arange(geometry.n) + 0.5 - geometry.n / 2) * geometry.cell_kpc
    phi = np.deg2rad(azimuth_deg)
    d2 = (c[None, :] - r_sun_kpc * np.cos(phi)) ** 2 + (c[:, None] - r_sun_kpc * np.sin(phi)) ** 2
    d2 = np.round(d2 / geometry.cell_kpc**2, 6)  # in cells², so that ties are exact
    flat = int(np.argmin(np.where(geometry.active, d2, np.inf)))
    return divmod(flat, geometry.n)


def _disc_mask(geometry: Geometry, centre: tuple[int, int], radius_kpc: float) -> np.ndarray:
    """``(n, n)`` bool: cells whose centre lies within ``radius_kpc`` of cell ``centre``'s."""
    disc = disc_offsets(radius_kpc * geometry.cells_per_kpc)
    m, (row, col), n = disc.shape[0] // 2, centre, geometry.n
    mask = np.zeros((n + 2 * m, n + 2 * m), bool)
    mask[row: row + 2 * m + 1, col: col + 2 * m + 1] = disc
    return mask[m: m + n, m: m + n]


def tc_within(lattice, tc_age, geometry: Geometry, centre: tuple[int, int], radius_kpc: float,
              min_age_myr: float) -> jax.Array:
    """Whether a TC of age ≥ ``min_age_myr`` lies within ``radius_kpc`` of cell ``centre``.

    Within: its cell centre at most ``radius_kpc`` from ``centre``'s, the cell ``centre``
    itself included (docs/model.md §7.1).

    Args:
        lattice: ``(n, n)`` uint8 states.
        tc_age: ``(n, n)`` int TC ages in steps (Myr), −1 where σ ≠ 3
            (:func:`~ghz_jax.model.tc_age`).
        geometry: the lattice's geometry.
        centre: ``(row, col)`` of the cell (static).
        radius_kpc: ``ρ``, kpc.
        min_age_myr: ``A``, the age from which a TC counts, Myr.

    Returns:
        Scalar bool array.
    """
    old = (jnp.asarray(lattice) == 3) & _old(tc_age, min_age_myr)
    return jnp.any(old & jnp.asarray(_disc_mask(geometry, centre, radius_kpc)))


def local_silence_at_sun(lattice, tc_age, geometry: Geometry, *, radius_kpc: float = 0.1,
                         min_age_myr: float = 1.0, r_sun_kpc: float = R_SUN_KPC,
                         azimuth_deg: float = 0.0) -> jax.Array:
    """No TC of age ≥ ``min_age_myr`` within ``radius_kpc`` of the Sun's cell (§7.1).

    The paper's example, "no TC 1 Myr or more older than us within 100 pc of the Sun", at one
    Sun (:func:`sun_cell`) rather than the ring mean of
    :func:`~ghz_jax.analysis.local_silence_hard`. Arguments as :func:`tc_within` and
    :func:`sun_cell` (defaults ρ = 0.1 kpc, A = 1 Myr, R⊙ = 8 kpc, azimuth 0).

    Returns:
        Scalar bool array: True where silent.
    """
    centre = sun_cell(geometry, r_sun_kpc, azimuth_deg)
    return ~tc_within(lattice, tc_age, geometry, centre, radius_kpc, min_age_myr)


# ----------------------------------------------------------------------------- observers
def observers(lattice, entered, record, geometry: Geometry, t, *, max_age_myr: float = 1.0,
              min_sojourn_myr: float = 500.0, r_sun_kpc: float = R_SUN_KPC) -> jax.Array:
    """Observers like us: young TCs grown from their own cell's complex life (§7.1).

    A cell is an observer when it lies on the solar ring
    (:func:`~ghz_jax.analysis.solar_ring`), holds a TC (σ = 3) that it entered by the
    intrinsic channel from σ = 2 (``how == ORIGIN_INTRINSIC``, ``came_from == 2``: not
    colonized) at most ``max_age_myr`` ago (``t − entered ≤ max_age_myr``), after an unbroken
    σ = 2 sojourn of at least ``min_sojourn_myr`` (``entered − prev_entered ≥
    min_sojourn_myr``).

    Args:
        lattice: ``(n, n)`` uint8 states at step ``t``.
        entered: ``(n, n)`` int32 step of each cell's last entry.
        record: the :class:`~ghz_jax.kernels.CellRecord` of the same state (``(n, n)``
            fields ``how``, ``came_from``, ``prev_entered``; ``ClockKernel(record=True)``).
        geometry: the lattice's geometry.
        t: the step of the state (``t_now``), Myr.
        max_age_myr: the largest age of an observer's TC, Myr (default 1).
        min_sojourn_myr: the shortest σ = 2 sojourn before it, Myr (default 500).
        r_sun_kpc: the radius of the solar ring, kpc (default 8).

    Returns:
        ``(n, n)`` bool mask of the observers.
    """
    entered = jnp.asarray(entered)
    ring = jnp.asarray(solar_ring(geometry, r_sun_kpc))
    own = (jnp.asarray(record.how) == ORIGIN_INTRINSIC) & (jnp.asarray(record.came_from) == 2)
    young = (t - entered) <= max_age_myr / DT_MYR
    grown = (entered - jnp.asarray(record.prev_entered)) >= min_sojourn_myr / DT_MYR
    return ring & (jnp.asarray(lattice) == 3) & own & young & grown


def _row_max(v, lo: int, hi: int, m: int, fill):
    """``out[y, x] = max v[y, x + lo … x + hi]`` (``fill`` beyond the box; ``|lo|, |hi| ≤ m``)."""
    n = v.shape[1]
    q = jnp.pad(v, ((0, 0), (m, m)), constant_values=fill)
    o = lax.reduce_window(q, fill, lax.max, (1, hi - lo + 1), (1, 1), "VALID")
    return o[:, lo + m: lo + m + n]


def nearby_max(values, geometry: Geometry, radius_kpc: float, *, fill=-1) -> jax.Array:
    """The largest of ``values`` over the *other* cells within ``radius_kpc`` of each cell.

    The disc of :func:`~ghz_jax.analysis.nearby_sum` without its centre cell; ``fill`` where
    it is empty and beyond the box. Taken row by row of the disc (a window max along x, then a
    shift along y), so its cost is that of one ``nearby_sum``.

    Args:
        values: ``(n, n)`` numbers (e.g. TC ages, −1 where σ ≠ 3).
        geometry: the lattice (its resolution turns ``radius_kpc`` into cells).
        radius_kpc: the disc radius, kpc.
        fill: the value of an empty disc.

    Returns:
        ``(n, n)`` maxima, of the dtype of ``values``.
    """
    v = jnp.asarray(values)
    fill = jnp.asarray(fill, v.dtype)
    disc = disc_offsets(radius_kpc * geometry.cells_per_kpc)
    m, n = disc.shape[0] // 2, v.shape[0]
    out = jnp.full(v.shape, fill)
    for dy in range(-m, m + 1):
        w = int(disc[dy + m].sum()) // 2  # the disc's row dy spans dx = −w … w
        rows = [_row_max(v, -w, w, m, fill)] if dy else (
            [_row_max(v, -w, -1, m, fill), _row_max(v, 1, w, m, fill)] if w else [])
        for r in rows:  # out[y] = max(out[y], r[y + dy])
            shifted = jnp.pad(r, ((m, m), (0, 0)), constant_values=fill)[m + dy: m + dy + n]
            out = jnp.maximum(out, shifted)
    return out


def observer_silence(lattice, tc_age, obs_mask, geometry: Geometry, *, radius_kpc: float = 0.1,
                     min_age_myr: float = 1.0) -> tuple[jax.Array, jax.Array]:
    """How many observers see no TC older than themselves by ``min_age_myr`` nearby (§7.1).

    An observer ``o`` of TC age ``a_o`` is silent when no *other* TC whose cell centre lies
    within ``radius_kpc`` of its own has an age ≥ ``a_o + min_age_myr``: the paper's "no TC
    1 Myr or more older than us", with the observer in the place of us.

    Args:
        lattice: ``(n, n)`` uint8 states.
        tc_age: ``(n, n)`` int TC ages in steps (Myr), −1 where σ ≠ 3.
        obs_mask: ``(n, n)`` bool observers (:func:`observers`; TC cells).
        geometry: the lattice's geometry.
        radius_kpc: ``ρ``, kpc (default 0.1).
        min_age_myr: ``A``, Myr (default 1).

    Returns:
        ``(n_observers, n_silent)``, int32 scalars.
    """
    age = jnp.where(jnp.asarray(lattice) == 3, jnp.asarray(tc_age), -1).astype(jnp.int32)
    oldest = nearby_max(age, geometry, radius_kpc, fill=-1)
    obs = jnp.asarray(obs_mask, bool)
    loud = (oldest >= 0) & (oldest >= age + min_age_myr / DT_MYR)
    return jnp.sum(obs, dtype=jnp.int32), jnp.sum(obs & ~loud, dtype=jnp.int32)


def hart_never_held(record, entered, obs_mask, t, *, window_myr: float = 4000.0) -> tuple[jax.Array, jax.Array]:
    """Hart's constraint: observers whose cell held no TC in the last ``window_myr`` (§7.1).

    Apart from its own current TC, an observer's cell was never held by a TC during the
    window when it last left σ = 3 no later than ``t − window_myr`` (``record.tc_left``, or
    never: :data:`~ghz_jax.kernels.NEVER`). Colonizers that came and went within the window,
    or died there, would have left their mark on the observer's planet.

    Args:
        record: the :class:`~ghz_jax.kernels.CellRecord` of the state (its ``tc_left``).
        entered: ``(n, n)`` int32 entry steps of the state. Not needed for the count (an
            observer's own TC began after any earlier one left, ``tc_left ≤ prev_entered <
            entered``); taken so that every observer function reads the same state.
        obs_mask: ``(n, n)`` bool observers (:func:`observers`).
        t: the step of the state (``t_now``), Myr.
        window_myr: the window, Myr (default 4000).

    Returns:
        ``(n_observers, n_never)``, int32 scalars.
    """
    del entered
    obs = jnp.asarray(obs_mask, bool)
    never = jnp.asarray(record.tc_left) <= t - window_myr / DT_MYR
    return jnp.sum(obs, dtype=jnp.int32), jnp.sum(obs & never, dtype=jnp.int32)


# ----------------------------------------------------------------------------- would-be observers
def candidates(lattice, entered, geometry: Geometry, t, *, min_sojourn_myr: float = 500.0,
               r_sun_kpc: float = R_SUN_KPC) -> jax.Array:
    """Where an observer like us could arise now: solar-ring cells in σ = 2 whose unbroken
    σ = 2 sojourn has lasted at least ``min_sojourn_myr`` (docs/model.md §7.1).

    Noogenesis (2 → 3) is an intrinsic channel: its hazard does not depend on the neighbours.
    So a TC arising now in a candidate cell sees what the candidate sees, and the candidates'
    tests estimate the observers' tests (exactly if every candidate has the same noogenesis
    hazard, i.e. spread ``"none"`` or ``"run"``; weighted equally instead of by hazard under
    ``"entry"``) from far more cells: a ring holds hundreds of candidates and rarely an
    observer of age ≤ 1 Myr.

    Args:
        lattice: ``(n, n)`` uint8 states at step ``t``.
        entered: ``(n, n)`` int32 step of each cell's last entry.
        geometry: the lattice's geometry.
        t: the step of the state (``t_now``), Myr.
        min_sojourn_myr: the shortest σ = 2 sojourn so far, Myr (default 500).
        r_sun_kpc: the radius of the solar ring, kpc (default 8).

    Returns:
        ``(n, n)`` bool mask of the candidate cells.
    """
    ring = jnp.asarray(solar_ring(geometry, r_sun_kpc))
    grown = (t - jnp.asarray(entered)) >= min_sojourn_myr / DT_MYR
    return ring & (jnp.asarray(lattice) == 2) & grown


def candidate_silence(lattice, tc_age, cand_mask, geometry: Geometry, *, radius_kpc: float = 0.1,
                      min_age_myr: float = 1.0) -> tuple[jax.Array, jax.Array]:
    """:func:`observer_silence` for a TC of age 0 arising in each candidate cell: silent when
    no TC of age ≥ ``min_age_myr`` lies within ``radius_kpc``.

    Returns:
        ``(n_candidates, n_silent)``, int32 scalars.
    """
    cand = jnp.asarray(cand_mask, bool)
    silent = silent_candidates(lattice, tc_age, cand, geometry, radius_kpc=radius_kpc,
                               min_age_myr=min_age_myr)
    return jnp.sum(cand, dtype=jnp.int32), jnp.sum(silent, dtype=jnp.int32)


def silent_candidates(lattice, tc_age, cand_mask, geometry: Geometry, *, radius_kpc: float = 0.1,
                      min_age_myr: float = 1.0) -> jax.Array:
    """``(n, n)`` bool: the candidates of ``cand_mask`` that :func:`candidate_silence` counts
    as silent (no TC of age ≥ ``min_age_myr`` within ``radius_kpc``)."""
    age = jnp.where(jnp.asarray(lattice) == 3, jnp.asarray(tc_age), -1).astype(jnp.int32)
    oldest = nearby_max(age, geometry, radius_kpc, fill=-1)
    loud = (oldest >= 0) & (oldest >= min_age_myr / DT_MYR)
    return jnp.asarray(cand_mask, bool) & ~loud

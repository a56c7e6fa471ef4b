"""Tests of ghz_jax.constraints (docs/model.md §7): global and local Fermi conditions, likelihood."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ghz_jax import Geometry
from ghz_jax.analysis import (
    global_hard,
    global_soft,
    likelihood,
    local_silence_hard,
    local_silence_soft,
    log_likelihood,
    nearby_sum,
    solar_ring,
)
from ghz_jax.model import INERT
from oracles import cell_distances_kpc

GEO = Geometry(cells_per_kpc=5.0)  # 0.2-kpc cells, 100 × 100 box


def blank():
    """All active cells in σ = 1, no TC (ages −1)."""
    lattice = np.where(GEO.active, 1, INERT).astype(np.uint8)
    return lattice, -np.ones(GEO.shape, np.int32)


def test_solar_ring_is_the_cells_within_half_a_cell_of_8_kpc():
    ring = solar_ring(GEO)
    r = GEO.radius_kpc
    assert np.all(np.abs(r[ring] - 8.0) <= 0.1 + 1e-12) and np.all(GEO.active[ring])
    assert not np.any((np.abs(r - 8.0) <= 0.1) & GEO.active & ~ring)
    expected = 2 * np.pi * 8.0 * GEO.cells_per_kpc  # a one-cell-wide ring
    assert abs(ring.sum() / expected - 1) < 0.1
    with pytest.raises(ValueError, match="no active cell"):
        solar_ring(GEO, r_sun_kpc=20.0)


def test_nearby_sum_matches_brute_force_distances():
    w = np.asarray(jax.random.uniform(jax.random.PRNGKey(0), GEO.shape)) * GEO.active
    got = np.asarray(nearby_sum(w, GEO, 0.45))
    for (i, j) in [(0, 0), (10, 50), (50, 93), (99, 99)]:
        d = cell_distances_kpc(GEO.n, GEO.cell_kpc, (i, j))
        np.testing.assert_allclose(got[i, j], w[d <= 0.45 + 1e-9].sum(), rtol=1e-5)


def test_local_silence_counts_only_old_tcs_within_the_radius():
    lattice, age = blank()
    ring = solar_ring(GEO)
    n_ring = ring.sum()
    assert float(local_silence_hard(lattice, age, GEO)) == 1.0
    i, j = np.argwhere(ring)[0]
    lattice[i, j], age[i, j] = 3, 0  # a TC younger than A = 1 Myr: still silent
    assert float(local_silence_hard(lattice, age, GEO)) == 1.0
    age[i, j] = 5  # old enough: its own cell (r = 0.1 kpc < one cell) hears it
    np.testing.assert_allclose(float(local_silence_hard(lattice, age, GEO)), 1 - 1 / n_ring, rtol=1e-6)
    # a larger radius hears it from every ring cell whose centre is within 0.5 kpc
    d = cell_distances_kpc(GEO.n, GEO.cell_kpc, (i, j))
    loud = (ring & (d <= 0.5 + 1e-9)).sum()
    got = float(local_silence_hard(lattice, age, GEO, radius_kpc=0.5))
    np.testing.assert_allclose(got, 1 - loud / n_ring, rtol=1e-6)
    assert float(local_silence_hard(lattice, age, GEO, min_age_myr=10.0)) == 1.0


def test_soft_local_silence_tracks_hard_and_is_differentiable():
    lattice, age = blank()
    ring = np.argwhere(solar_ring(GEO))
    for i, j in ring[:7]:
        lattice[i, j], age[i, j] = 3, 50
    x3 = jnp.asarray((lattice == 3).astype(np.float32))
    hard = float(local_silence_hard(lattice, age, GEO, radius_kpc=0.3))
    soft = float(local_silence_soft(x3, age, GEO, radius_kpc=0.3, eps=0.05))
    assert abs(soft - hard) < 1e-3
    g = np.asarray(jax.grad(lambda x: local_silence_soft(x, age, GEO, radius_kpc=0.3, eps=0.2))(x3))
    i, j = ring[0]
    assert g[i, j] < 0  # more TC weight near the ring, less silence
    young = np.where(age > 0, 0, age)
    assert float(jnp.abs(jax.grad(lambda x: local_silence_soft(x, young, GEO))(x3)).max()) == 0.0


def test_global_constraint_hard_and_soft():
    v = jnp.asarray([0.01, 0.09, 0.11, 0.5])
    np.testing.assert_array_equal(np.asarray(global_hard(v, 0.1)), [1, 1, 0, 0])
    np.testing.assert_allclose(np.asarray(global_soft(v, 0.1, 1e-4)), [1, 1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(float(global_soft(0.1, 0.1, 0.02)), 0.5)
    assert float(jax.grad(lambda x: global_soft(x, 0.1, 0.02))(0.1)) < 0


def test_likelihood_is_the_mean_over_runs():
    per_run = jnp.asarray([[1.0, 0.0, 1.0, 0.5], [0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(likelihood(per_run)), [0.625, 0.0])
    ll = np.asarray(log_likelihood(per_run))
    np.testing.assert_allclose(ll[0], np.log(0.625), rtol=1e-6)
    assert ll[1] == -np.inf

"""Tests of ghz_jax.resets: SN II and GRB reset events (docs/model.md §5).

Per-cell expectation: events of class X are a Poisson process with Γ_X(t)·V0/A_X events per
step, centres uniform over the V0 active cells, footprint A_X cells. A cell whose whole
footprint neighbourhood is active is then hit by Poisson(Γ_X(t)) events per step, so its
per-step hit probability is exactly 1 − exp(−Γ_X(t)) = Γ_X(t) + O(Γ²), with
Γ_X(t) = Γ_X,0 · SFR(a(t))/SFR(0). Tolerances: 5 standard errors."""

import jax
import numpy as np
import pytest
from scipy import ndimage

from ghz_jax import Galaxy, Geometry, Resets
from ghz_jax.model import ParameterError, disc_offsets, make_hit_fn
from helpers import NO_RESETS, assert_binomial_counts, assert_within_se

T_LOW, T_HIGH = 0, 9510  # steps where the packaged SFR ratio is at its minimum / maximum


@pytest.fixture(scope="module")
def galaxy():
    g = Galaxy(Geometry(cells_per_kpc=10), t_now=10_000)  # 200×200 box, V0 ≈ 20 100
    ratio = g.sfr_ratio()
    assert ratio[T_LOW] < 0.5 and ratio[T_HIGH] > 1.4  # the two steps differ by > 3×
    return g


_JITTED = {}


def hits(resets, galaxy, t, n_keys, seed=0):
    """(n_keys, n, n) bool hit masks of step t (traced: one compilation per config), one per key."""
    cache_key = (resets, id(galaxy))
    if cache_key not in _JITTED:
        _JITTED[cache_key] = jax.jit(jax.vmap(make_hit_fn(resets, galaxy), (0, None)))
    keys = jax.random.split(jax.random.PRNGKey(seed), n_keys)
    return np.asarray(_JITTED[cache_key](keys, np.int32(t)))


def interior(geo, radius_cells):
    """Active cells whose whole disc of ``radius_cells`` is active (no edge losses)."""
    if radius_cells < 1:
        return geo.active.copy()
    return ndimage.binary_erosion(geo.active, structure=disc_offsets(radius_cells), border_value=0)


# --------------------------------------------------------------------------- footprints
def test_disc_offsets_are_cells_within_radius():
    for r in (0.0, 0.93, 1.0, 2.5, 5.0, 9.3):
        disc = disc_offsets(r)
        m = disc.shape[0] // 2
        d = np.arange(-m, m + 1)
        ref = np.hypot(d[None, :], d[:, None]) <= r + 1e-9
        np.testing.assert_array_equal(disc, ref)
        assert disc[m, m]
    assert disc_offsets(5.0).sum() == 81  # Gauss circle problem: N(5) = 81
    # The default GRB (0.093 kpc) at the default 10-pc cells: radius 9.3 cells, 277 cells.
    assert disc_offsets(0.093 * 100).sum() == 277


# --------------------------------------------------------------------------- rates follow the SFR
def test_sn_hit_rate_scales_with_sfr(galaxy):
    gamma = 0.02
    res = Resets(sn_rate=gamma, grb_rate=0.0)
    act = galaxy.geometry.active
    n_keys = 200
    freq = {}
    for t in (T_LOW, T_HIGH):
        h = hits(res, galaxy, t, n_keys)
        count = h[:, act].sum()
        n = n_keys * act.sum()
        # SN hit cells independently (Poissonised multinomial): binomial SE is exact.
        p = -np.expm1(-gamma * galaxy.sfr_ratio()[t])
        assert_binomial_counts(count, p, n, what=f"SN hits, t={t}")
        freq[t] = count / n
    # The ratio of the two frequencies follows the SFR ratio (to O(Γ) from 1 − e^{−x} ≈ x).
    r = galaxy.sfr_ratio()
    assert freq[T_HIGH] / freq[T_LOW] == pytest.approx(r[T_HIGH] / r[T_LOW], rel=0.05)


def test_grb_hit_rate_scales_with_sfr_away_from_edges(galaxy):
    gamma, radius_kpc = 0.05, 0.5
    res = Resets(sn_rate=0.0, grb_rate=gamma, grb_radius_kpc=radius_kpc)
    R = radius_kpc * galaxy.geometry.cells_per_kpc  # 5 cells
    A = int(disc_offsets(R).sum())
    inner = interior(galaxy.geometry, R)
    n_keys = 600
    for t in (T_LOW, T_HIGH):
        h = hits(res, galaxy, t, n_keys, seed=1)
        count = h[:, inner].sum()
        n = n_keys * inner.sum()
        p = -np.expm1(-gamma * galaxy.sfr_ratio()[t])
        # Hits come in discs of A cells: Var(count) ≤ A · E[count] (each event adds ≤ A cells).
        assert_within_se(count, n * p, np.sqrt(A * n * p), what=f"GRB hits, t={t}")
        # Edge cells are hit less often (a disc centred near an edge loses its outside part).
        edge = galaxy.geometry.active & ~inner
        assert h[:, edge].mean() < h[:, inner].mean()


def test_single_grb_hits_a_disc_of_the_stated_radius(galaxy):
    radius_kpc = 0.5
    R = radius_kpc * galaxy.geometry.cells_per_kpc
    disc = disc_offsets(R)
    A = int(disc.sum())
    V0 = galaxy.geometry.V0
    gamma = 0.3 * A / V0  # 0.3 events per step today: mostly 0 or 1 event
    res = Resets(sn_rate=0.0, grb_rate=gamma, grb_radius_kpc=radius_kpc)
    act = galaxy.geometry.active
    touches_edge = ndimage.binary_dilation(~act, structure=np.ones((3, 3)))
    h = hits(res, galaxy, galaxy.t_now, 400, seed=2)
    single, checked = 0, 0
    for mask in h:
        labels, nb = ndimage.label(mask, structure=np.ones((3, 3)))
        for b in range(1, nb + 1):
            blob = labels == b
            if np.any(blob & touches_edge):
                continue  # possibly clipped by the annulus edge
            checked += 1
            centres = ndimage.binary_erosion(blob, structure=disc, border_value=0)
            # Every blob away from the edges is a union of whole discs (overlapping events) ...
            np.testing.assert_array_equal(
                ndimage.binary_dilation(centres, structure=disc), blob
            )
            # ... and one event's blob is exactly the disc footprint, centred on a cell.
            if blob.sum() == A:
                (cy,), (cx,) = np.nonzero(centres)
                m = disc.shape[0] // 2
                np.testing.assert_array_equal(blob[cy - m:cy + m + 1, cx - m:cx + m + 1], disc)
                single += 1
    # ≈ 400 × 0.3 = 120 events, most away from the edges: the check is not vacuous.
    assert single >= 50 and checked >= single


# --------------------------------------------------------------------------- inactive cells
@pytest.mark.parametrize("correlated", [True, False])
def test_inactive_cells_are_never_hit(galaxy, correlated):
    # Same configuration as the uncorrelated-option test below (shares its compilation).
    res = Resets(sn_rate=0.01, grb_rate=0.03, grb_radius_kpc=0.5, correlated=correlated)
    h = hits(res, galaxy, T_HIGH, 100, seed=3)
    act = galaxy.geometry.active
    assert not np.any(h[:, ~act])
    # Cells on the edges of the annulus do get hit (the mask is not trivially empty there).
    touches_edge = act & ndimage.binary_dilation(~act, structure=np.ones((3, 3)))
    assert h[:, touches_edge].mean() > 0.01


# --------------------------------------------------------------------------- uncorrelated option
def test_uncorrelated_hits_independent_same_mean(galaxy):
    sn, grb, radius_kpc = 0.01, 0.03, 0.5
    t = T_HIGH
    p = -np.expm1(-(sn + grb) * galaxy.sfr_ratio()[t])
    inner = interior(galaxy.geometry, radius_kpc * galaxy.geometry.cells_per_kpc)
    n_keys = 300
    ind = hits(Resets(sn_rate=sn, grb_rate=grb, grb_radius_kpc=radius_kpc, correlated=False),
               galaxy, t, n_keys, seed=4)
    cor = hits(Resets(sn_rate=sn, grb_rate=grb, grb_radius_kpc=radius_kpc), galaxy, t, n_keys, seed=5)
    n = n_keys * inner.sum()
    # Independent coin flips: binomial SE.
    assert_binomial_counts(ind[:, inner].sum(), p, n, what="uncorrelated hits")
    # Correlated events: same per-cell mean away from the edges (SE as in the GRB test,
    # conservatively with A = 81 for all hits).
    assert_within_se(cor[:, inner].sum(), n * p, np.sqrt(81 * n * p), what="correlated hits")
    # Independence: a cell and its right-hand neighbour are both hit with probability p².
    pair = inner[:, :-1] & inner[:, 1:]
    both_ind = (ind[:, :, :-1] & ind[:, :, 1:])[:, pair]
    m = both_ind.size  # SE √(m p²) (binomial for small p²), plus a floor of one count
    assert_within_se(both_ind.sum(), m * p**2, np.sqrt(m * p**2), atol=1, what="pairs hit together")
    # Correlated GRBs: neighbours are hit together far more often than p².
    both_cor = (cor[:, :, :-1] & cor[:, :, 1:])[:, pair]
    assert both_cor.mean() > 10 * p**2


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"sn_rate": -1e-4}, "sn_rate"),
        ({"sn_rate": float("inf")}, "sn_rate"),
        ({"grb_rate": float("nan")}, "grb_rate"),
        ({"grb_rate": -1.0}, "grb_rate"),
        ({"grb_radius_kpc": -0.1}, "grb_radius_kpc"),
        ({"grb_radius_kpc": float("inf")}, "grb_radius_kpc"),
    ],
)
def test_bad_resets_values_name_the_field(kwargs, field):
    with pytest.raises(ParameterError, match=field) as info:
        Resets(**kwargs)
    assert (info.value.kind, info.value.params) == ("Resets", (field,))


def test_zero_rates_never_hit(galaxy):
    h = hits(NO_RESETS, galaxy, T_HIGH, 5)
    assert not h.any()

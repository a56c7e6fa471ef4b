"""Tests of ghz_jax.clusters: labelling, polygons and mass-function fits (docs/model.md §6, §9)."""

import numpy as np
import pytest
from scipy import optimize, special, stats
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull

from ghz_jax.analysis import (
    Cluster,
    alpha_over_epochs,
    analyse_clusters,
    choose_s_min_ks,
    cluster_table,
    compare_tails,
    fit_alpha_lsq,
    fit_alpha_mle,
    label_clusters,
    mass_function,
)
from oracles import bfs_labels

PC_4 = 0.592746  # site percolation threshold, square lattice, 4-connected (docs/model.md §9)
PC_8 = 0.407254  # 8-connected (the matching lattice: 1 - PC_4)
CELL = 0.01  # kpc, the default 10-pc cell


def _spans_top_bottom(mask, connectivity):
    labels, _ = label_clusters(mask, connectivity)
    common = np.intersect1d(labels[0], labels[-1])
    return bool(np.any(common > 0))


def _discrete_power_law(gamma, n, rng, s_min=1, s_top=10**6):
    """Exact draws from p(s) ∝ s^-γ on [s_min, s_top] by a CDF table.

    The mass beyond s_top = 1e6 is ~1e-11 of the total for γ = 2.72: negligible.
    """
    s = np.arange(s_min, s_top + 1, dtype=float)
    cdf = np.cumsum(s**-gamma)
    cdf /= cdf[-1]
    return np.searchsorted(cdf, rng.random(n), side="right") + s_min


def _one_cluster(mask, active=None, cell=CELL, r_inner=0.0, r_outer=1e3, **kw):
    """analyse_clusters on a lattice that must hold exactly one cluster."""
    lattice = np.where(mask, 3, 0)
    active = np.ones(mask.shape, dtype=bool) if active is None else active
    clusters = analyse_clusters(lattice, active, cell, r_inner, r_outer, **kw)
    assert len(clusters) == 1
    return clusters[0]


# --- labelling -------------------------------------------------------------------------------


@pytest.mark.parametrize("connectivity", [4, 8])
def test_labels_match_bfs_flood_fill(connectivity):
    rng = np.random.default_rng(12345)
    for _ in range(5):
        mask = rng.random((30, 30)) < 0.5
        labels, n = label_clusters(mask, connectivity)
        ref, n_ref = bfs_labels(mask, connectivity)
        assert labels.dtype == np.int32 and labels.shape == mask.shape
        assert n == n_ref
        assert np.array_equal(labels > 0, mask)
        # Same partition up to a permutation: the label pairs form a bijection.
        pairs = set(zip(labels[mask].tolist(), ref[mask].tolist()))
        assert len(pairs) == n == len(set(labels[mask].tolist()))


def test_connectivity_4_and_8_differ_on_a_diagonal():
    mask = np.eye(4, dtype=bool)
    assert label_clusters(mask, 4)[1] == 4
    assert label_clusters(mask, 8)[1] == 1


@pytest.mark.parametrize("bad", [0, 6, "8"])
def test_invalid_connectivity_raises(bad):
    with pytest.raises(ValueError, match="connectivity"):
        label_clusters(np.ones((3, 3), dtype=bool), bad)
    with pytest.raises(ValueError, match="connectivity"):
        analyse_clusters(np.full((3, 3), 3), np.ones((3, 3), bool), CELL, 0, 1, connectivity=bad)


@pytest.mark.parametrize("connectivity, p_c", [(4, PC_4), (8, PC_8)])
def test_spanning_probability_crosses_half_at_pc(connectivity, p_c):
    """docs/model.md §9: P(top-bottom span) of an L×L lattice crosses 1/2 near p_c."""
    L, samples = 64, 200
    rng = np.random.default_rng(2024 + connectivity)
    ps = p_c + np.array([-0.05, -0.025, 0.0, 0.025, 0.05])

    def span_probability(p):
        spans = [_spans_top_bottom(rng.random((L, L)) < p, connectivity) for _ in range(samples)]
        return np.mean(spans)

    prob = np.array([span_probability(p) for p in ps])
    # The transition width at L = 64 is ~L^(-1/ν) = 64^(-3/4) ≈ 0.04, so ±0.05 is well outside.
    assert prob[0] < 0.5 < prob[-1]
    i = int(np.argmax(prob > 0.5))  # first p above 1/2; prob[0] < 0.5 so i ≥ 1
    crossing = ps[i - 1] + (0.5 - prob[i - 1]) / (prob[i] - prob[i - 1]) * (ps[i] - ps[i - 1])
    # Binomial error of each P is ≤ 0.035 (200 samples): a crossing error of ≲ 0.01 in p.
    # Measured: this estimator over 30 seeds (2024 + connectivity + 1000 k, k = 0..29) gives
    # crossing − p_c = −0.0010 ± 0.0023 (4-connected) and −0.0005 ± 0.0022 (8-connected),
    # mean ± sd, extremes ±0.005; the bound 0.01 is 4.3 sd (with the small finite-size shift).
    assert abs(crossing - p_c) < 0.01


def _periodic_masses(mask):
    """4-connected cluster masses of a square lattice with periodic boundaries: open-boundary
    labels, merged across opposite edges."""
    labels, n = label_clusters(mask, connectivity=4)
    a = np.concatenate([labels[0], labels[:, 0]])
    b = np.concatenate([labels[-1], labels[:, -1]])
    both = (a > 0) & (b > 0)
    graph = coo_matrix((np.ones(both.sum()), (a[both], b[both])), shape=(n + 1, n + 1))
    root = connected_components(graph, directed=False)[1]
    masses = np.bincount(root[labels[mask]])
    return masses[masses > 0]


@pytest.mark.slow
def test_cluster_number_exponent_at_pc():
    """docs/model.md §9: at p_c, N(≥S) ∝ S^-(τ-1), τ - 1 = 96/91 ≈ 1.055, on a large lattice.

    Periodic boundaries: with open ones the clusters cut by the edges flatten the cumulative
    (0.93 over [10, 1000] at L = 1024). What remains are corrections to scaling (the local
    density exponent is ≈ 1.87 at S ≈ 12, ≈ 2.0-2.05 at S ≈ 100-500) and the O(1) giant clusters
    per sample, both pulling the fit low: 1.035 (LSQ) and 1.012 (MLE) with this seed.

    Measured spread: this estimator (10 lattices of 2048², same fits) over seeds 0–39 gives
    LSQ 1.0356 ± 0.0129 and MLE 1.0148 ± 0.0060 (mean ± sd; the MLE is powerlaw's, its
    hand-written predecessor gave 1.0147 ± 0.0060, per seed within 2.5e-5). LSQ is 1.5 sd below
    the law: tolerance 5 sd around 96/91. The MLE is biased low by 0.040 (6.7 sd) at this size,
    by the corrections to scaling on [30, 1000]: it is checked at 5 sd around the law minus that
    measured bias, and must lie below the law.
    """
    law = 96 / 91
    rng = np.random.default_rng(7)
    masses = np.concatenate([_periodic_masses(rng.random((2048, 2048)) < PC_4) for _ in range(10)])
    lsq = fit_alpha_lsq(masses, s_min=10, s_max=1000)
    assert abs(lsq.alpha - law) < 5 * 0.0129, lsq.alpha
    # The truncated MLE fits the density on [30, 1000]; its alpha = γ - 1 is the same exponent.
    mle = fit_alpha_mle(masses, s_min=30, s_max=1000, n_boot=50)
    assert abs(mle.alpha - (law - 0.040)) < 5 * 0.0060, mle.alpha
    assert mle.alpha < law


# --- polygons --------------------------------------------------------------------------------


def _disc_grid(n):
    iy, ix = np.mgrid[:n, :n]
    return np.hypot(ix - n // 2, iy - n // 2)


def test_filled_disc_fills_its_hull():
    c = _one_cluster(_disc_grid(51) <= 20)
    # A digital disc is nearly digitally convex: only a few lattice points lie in its hull
    # outside it.
    assert 0.97 < c.filling <= 1.0
    assert c.lengthscale_kpc == pytest.approx(40 * CELL, abs=1e-12)
    assert len(c.hull) >= 8


def test_ring_hardly_fills_its_hull():
    d = _disc_grid(51)
    c = _one_cluster((d >= 19.5) & (d < 21))
    # ~190 cells on the ring against ~1300 inside it.
    assert c.filling < 0.2
    assert c.lengthscale_kpc > 40 * CELL


@pytest.mark.parametrize("L", [3, 10, 57])
def test_horizontal_line(L):
    mask = np.zeros((5, 60), dtype=bool)
    mask[2, 1 : 1 + L] = True
    c = _one_cluster(mask)
    assert c.mass == L
    assert c.hull.shape == (2, 2)
    assert c.lengthscale_kpc == pytest.approx((L - 1) * CELL, rel=1e-12)
    assert c.filling == 1.0


def test_diagonal_line():
    c = _one_cluster(np.eye(6, dtype=bool))
    assert c.hull.shape == (2, 2)
    assert c.filling == 1.0
    assert c.lengthscale_kpc == pytest.approx(5 * np.sqrt(2) * CELL, rel=1e-12)


def test_single_cell_geometry_and_coordinates():
    mask = np.zeros((8, 8), dtype=bool)
    mask[2, 5] = True  # iy = 2, ix = 5
    c = _one_cluster(mask)
    x, y = (5 + 0.5 - 4) * CELL, (2 + 0.5 - 4) * CELL
    assert c.mass == 1 and c.filling == 1.0 and c.lengthscale_kpc == 0.0
    np.testing.assert_allclose(c.hull, [[x, y]], atol=1e-15)
    assert c.r_min_kpc == c.r_max_kpc == pytest.approx(np.hypot(x, y), rel=1e-12)
    assert c.radial_span_kpc == 0.0
    with pytest.raises(ValueError):
        c.hull[0, 0] = 1.0  # the hull is read-only


@pytest.mark.parametrize("second, length", [((2, 3), 1.0), ((3, 3), np.sqrt(2))])
def test_two_cells(second, length):
    mask = np.zeros((6, 6), dtype=bool)
    mask[2, 2] = mask[second] = True
    c = _one_cluster(mask)
    assert c.mass == 2 and c.filling == 1.0
    assert c.hull.shape == (2, 2)
    assert c.lengthscale_kpc == pytest.approx(length * CELL, rel=1e-12)


def test_l_shaped_triangle_is_counter_clockwise():
    mask = np.zeros((5, 5), dtype=bool)
    mask[1, 1] = mask[1, 2] = mask[2, 1] = True
    c = _one_cluster(mask)
    assert c.hull.shape == (3, 2)
    x, y = c.hull.T
    signed_area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert signed_area == pytest.approx(0.5 * CELL**2, rel=1e-9)  # > 0: counter-clockwise
    assert c.filling == 1.0
    assert c.lengthscale_kpc == pytest.approx(np.sqrt(2) * CELL, rel=1e-12)


def test_filling_counts_only_active_cells():
    mask = np.zeros((15, 15), dtype=bool)
    mask[2:13, 2:13] = True
    mask[3:12, 3:12] = False  # a hollow square: 40 cells around 81 interior ones
    interior = np.zeros_like(mask)
    interior[3:12, 3:12] = True
    assert _one_cluster(mask).filling == pytest.approx(40 / 121, rel=1e-12)
    assert _one_cluster(mask, active=~interior).filling == 1.0
    half = ~interior.copy()
    half[3:12, 3:7] = True  # 36 interior cells active again
    assert _one_cluster(mask, active=half).filling == pytest.approx(40 / 76, rel=1e-12)


def test_filling_matches_brute_force_hull_membership():
    """Row-interval count of the hull's active cells against an independent membership test:
    p is in hull(P) iff adding it leaves the hull's area unchanged."""
    rng = np.random.default_rng(8)
    _, active = _small_annulus(n=40, cell=0.25, r_inner=1.5, r_outer=5.0)
    lattice = np.where(rng.random(active.shape) < 0.45, 3, 0)
    labels, _ = label_clusters((lattice == 3) & active, 8)
    checked = 0
    for c in analyse_clusters(lattice, active, 0.25, 1.5, 5.0, min_mass=6):
        iy, ix = np.nonzero(labels == c.label)
        pts = np.column_stack([ix, iy]).astype(float)
        if np.linalg.matrix_rank(pts - pts[0]) < 2:
            continue
        area = ConvexHull(pts).volume
        inside = 0
        for y in range(iy.min(), iy.max() + 1):
            for x in range(ix.min(), ix.max() + 1):
                if active[y, x]:
                    grown = ConvexHull(np.vstack([pts, [x, y]])).volume
                    inside += grown <= area + 1e-9  # areas are multiples of 1/2 here
        assert c.filling == pytest.approx(c.mass / inside, rel=1e-12)
        checked += 1
    assert checked >= 10


def _small_annulus(n=40, cell=0.25, r_inner=2.0, r_outer=5.0):
    x = (np.arange(n) + 0.5 - n / 2) * cell
    r = np.hypot(x[None, :], x[:, None])
    return r, (r >= r_inner) & (r < r_outer)


def test_radial_bar_spans_the_annulus():
    cell, r_inner, r_outer = 0.25, 2.0, 5.0
    _, active = _small_annulus()
    bar = np.zeros_like(active)
    bar[20, 20:] = True  # the row just above the x axis (y = +cell/2), x > 0
    bar &= active
    c = _one_cluster(bar, active=active, cell=cell, r_inner=r_inner, r_outer=r_outer)
    assert c.r_min_kpc == pytest.approx(np.hypot(2.125, 0.125), rel=1e-12)
    assert c.r_max_kpc == pytest.approx(np.hypot(4.875, 0.125), rel=1e-12)
    assert c.radial_span_kpc == pytest.approx(c.r_max_kpc - c.r_min_kpc, rel=1e-12)
    assert c.spanning  # from the innermost to the outermost active cell of the row
    # The literal rule (no slack) cannot be met by cell centres, which lie inside [r_in, r_out).
    literal = _one_cluster(
        bar, active=active, cell=cell, r_inner=r_inner, r_outer=r_outer, span_tol_kpc=1e-9
    )
    assert not literal.spanning
    short = bar.copy()
    short[20, -3:] = False  # three cells short of the outer edge
    c = _one_cluster(short, active=active, cell=cell, r_inner=r_inner, r_outer=r_outer)
    assert not c.spanning


def test_analyse_masses_sum_to_state_cells_and_table():
    rng = np.random.default_rng(99)
    _, active = _small_annulus(n=60, cell=0.2, r_inner=2.0, r_outer=6.0)
    lattice = rng.integers(0, 4, size=active.shape)
    clusters = analyse_clusters(lattice, active, 0.2, 2.0, 6.0)
    assert sum(c.mass for c in clusters) == np.sum((lattice == 3) & active)
    assert all(isinstance(c, Cluster) and 0 < c.filling <= 1 for c in clusters)
    assert all(2.0 <= c.r_min_kpc <= c.r_max_kpc < 6.0 for c in clusters)
    table = cluster_table(clusters)
    assert set(table) == {"mass", "filling", "lengthscale_kpc", "radial_span_kpc", "spanning"}
    assert all(len(v) == len(clusters) for v in table.values())
    assert table["spanning"].dtype == bool
    big = analyse_clusters(lattice, active, 0.2, 2.0, 6.0, min_mass=5)
    assert [c.label for c in big] == [c.label for c in clusters if c.mass >= 5]
    assert len(big) < len(clusters)


# --- mass function and exponent fits ---------------------------------------------------------


def test_mass_function_exact_and_monotone():
    S, N = mass_function([5, 1, 2, 5, 1, 5])
    np.testing.assert_array_equal(S, [1, 2, 5])
    np.testing.assert_array_equal(N, [6, 4, 3])
    masses = _discrete_power_law(2.72, 5000, np.random.default_rng(3))
    S, N = mass_function(masses)
    assert N[0] == masses.size
    assert np.all(np.diff(S) > 0) and np.all(np.diff(N) < 0)
    with pytest.raises(ValueError, match="positive integers"):
        mass_function([1, 2.5])


def test_lsq_is_exact_on_an_exact_power_law_cumulative():
    S = np.arange(1, 101)
    n_ge = np.round(1e6 * S**-1.72).astype(int)
    masses = np.repeat(S, n_ge - np.append(n_ge[1:], 0))
    fit = fit_alpha_lsq(masses, 1, 100)
    assert fit.alpha == pytest.approx(1.72, abs=2e-3)  # rounding of n_ge only
    assert (fit.s_min, fit.s_max, fit.n_used, fit.method) == (1, 100, 100, "lsq")


def test_mle_recovers_exponent():
    masses = _discrete_power_law(2.72, 20000, np.random.default_rng(1))
    fit = fit_alpha_mle(masses, s_min=1, n_boot=200, seed=0)
    # Asymptotic error (γ - 1)/√n ≈ 0.012, so 0.05 is ≈ 4σ.
    assert abs(fit.alpha - 1.72) < 0.05
    assert 0.005 < fit.alpha_err < 0.05
    assert (fit.n_used, fit.method) == (20000, "mle")
    assert fit_alpha_mle(masses, n_boot=20, seed=0) == fit_alpha_mle(masses, n_boot=20, seed=0)


def test_mle_recovers_a_steep_exponent_of_small_clusters():
    """The model's regime (α ≈ 4): γ = 5 draws, 96 % of them single cells.

    Measured: over seeds 100–139 (20000 draws each) α = 3.998 ± 0.050 (mean ± sd), extremes
    3.891 and 4.134; 0.2 is 4 sd.
    """
    masses = _discrete_power_law(5.0, 20000, np.random.default_rng(1))
    fit = fit_alpha_mle(masses, s_min=1, n_boot=0)
    assert abs(fit.alpha - 4.0) < 0.2, fit.alpha
    assert np.isnan(fit.alpha_err)


@pytest.mark.parametrize("gamma, s_min, s_max", [(2.72, 1, None), (2.5, 10, None), (5.0, 1, None),
                                                 (2.0, 5, 200)])
def test_mle_is_the_exact_discrete_likelihood_maximum(gamma, s_min, s_max):
    """powerlaw is asked for the exact Hurwitz-zeta likelihood (estimate_discrete=False): its γ
    equals a direct maximisation of Σ ln p(S), p(S) = S^-γ / (ζ(γ, s_min) − ζ(γ, s_max + 1)),
    to its Nelder-Mead tolerance. At s_min = 10 powerlaw's default would use the continuum
    estimate of Clauset et al. eq. 3.7, 0.004 low in γ on these draws."""
    top = 10**6 if s_max is None else s_max
    masses = _discrete_power_law(gamma, 20000, np.random.default_rng(5), s_min=s_min, s_top=top)
    mean_log = np.log(masses).mean()

    def neg_loglik(g):
        norm = special.zeta(g, s_min) - (0.0 if s_max is None else special.zeta(g, s_max + 1))
        return g * mean_log + np.log(norm)

    exact = optimize.minimize_scalar(neg_loglik, bounds=(1.0001, 6.0), method="bounded",
                                     options={"xatol": 1e-9}).x
    fit = fit_alpha_mle(masses, s_min=s_min, s_max=s_max, n_boot=0)
    assert abs(fit.alpha + 1.0 - exact) < 2e-4, (fit.alpha + 1.0, exact)


def test_truncated_mle_recovers_exponent():
    masses = _discrete_power_law(2.0, 20000, np.random.default_rng(4), s_min=5, s_top=200)
    fit = fit_alpha_mle(masses, s_min=5, s_max=200, n_boot=100)
    assert fit.method == "mle_truncated" and fit.s_max == 200
    assert abs(fit.alpha - 1.0) < 0.05  # bootstrap error ≈ 0.01
    # Ignoring the truncation biases γ up: the missing tail is read as a steeper law.
    assert fit_alpha_mle(masses, s_min=5, n_boot=0).alpha > fit.alpha + 0.05


def test_lsq_recovers_exponent():
    rng = np.random.default_rng(5)
    # s_min = 10, where the discrete cumulative ζ(γ, S) is close to a straight line in log-log.
    fit = fit_alpha_lsq(_discrete_power_law(2.72, 20000, rng, s_min=10), 10, 100)
    # Over 40 seeds: mean 1.745, sd 0.026; 0.15 is ≈ 5σ.
    assert abs(fit.alpha - 1.72) < 0.15
    # From s_min = 1 the cumulative curves (local slope ≈ (γ-1)·S/(S-1/2)): LSQ tracks the
    # slope of the exact model cumulative over the range, not γ - 1.
    masses = _discrete_power_law(2.72, 200000, rng)
    S = np.arange(2, 31)
    expected = -stats.linregress(np.log(S), np.log(special.zeta(2.72, S))).slope
    fit = fit_alpha_lsq(masses, 2, 30)
    assert abs(fit.alpha - expected) < 0.08  # sd over 30 seeds 0.021
    assert expected > 1.72 + 0.1


def test_choose_s_min_ks_finds_start_of_power_law():
    rng = np.random.default_rng(0)
    # A power law from S = 20 on top of a flat head on [1, 19].
    masses = np.concatenate(
        [_discrete_power_law(2.5, 5000, rng, s_min=20), rng.integers(1, 20, 5000)]
    )
    s_min = choose_s_min_ks(masses)
    assert 20 <= s_min <= 40  # 20-35 over 10 seeds
    assert abs(fit_alpha_mle(masses, s_min=s_min, n_boot=0).alpha - 1.5) < 0.1
    assert choose_s_min_ks(masses, candidates=[1, 20]) == 20


def test_fits_reject_too_little_data():
    with pytest.raises(ValueError, match="2 distinct masses"):
        fit_alpha_lsq([3, 3, 3, 1], s_min=2)
    with pytest.raises(ValueError, match="at least 2 masses"):
        fit_alpha_mle([1, 1, 7], s_min=5)
    with pytest.raises(ValueError, match="no candidate"):
        choose_s_min_ks([4])
    with pytest.raises(ValueError, match="no candidate"):
        choose_s_min_ks([4, 4, 4])
    with pytest.raises(ValueError, match="no candidate"):
        choose_s_min_ks([1, 2, 9], candidates=[9])
    with pytest.raises(ValueError, match="at least 2 masses"):
        compare_tails([1, 1, 7], s_min=5)


def test_mle_at_the_search_bound_when_masses_do_not_fall():
    # Every mass at s_min: the likelihood rises without end in γ, so the fit sits at the bound.
    fit = fit_alpha_mle([5, 5, 5], s_min=5, n_boot=0)
    assert 4.99 < fit.alpha <= 5.0


def test_compare_tails_prefers_a_power_law_on_power_law_draws():
    """Measured over seeds 200–219 (3000 draws, γ = 2.5): KS s_min = 1 every time, α = 1.500 ±
    0.031 (mean ± sd), D ≤ 0.0065; normalised R against the exponential 2.5–7.3 (p ≤ 0.014);
    against the lognormal p ≥ 0.037 and the truncated power law p ≥ 0.19 (not distinguishable:
    both can mimic a power law)."""
    masses = _discrete_power_law(2.5, 3000, np.random.default_rng(200))
    tails = compare_tails(masses)
    assert tails.s_min == choose_s_min_ks(masses) == 1
    assert tails.n_tail == masses.size
    assert abs(tails.alpha - 1.5) < 0.15  # 5 sd
    assert 0 < tails.ks_distance < 0.02 and 0 < tails.alpha_err < 0.05
    assert set(tails.loglik_ratio) == set(tails.p_value) == {
        "lognormal", "exponential", "truncated_power_law"}
    assert tails.loglik_ratio["exponential"] > 0 and tails.p_value["exponential"] < 0.05
    assert tails.p_value["lognormal"] > 0.01 and tails.p_value["truncated_power_law"] > 0.05
    with pytest.raises(TypeError):
        tails.p_value["exponential"] = 1.0  # read-only


def test_compare_tails_rejects_a_power_law_on_geometric_draws():
    """Geometric draws, P(S) ∝ 0.8^S (the discrete exponential): measured over seeds 300–309
    (3000 draws) R against the exponential −26 to −30, against the truncated power law −49 to
    −54, p < 1e-140 throughout."""
    masses = np.random.default_rng(300).geometric(0.2, 3000)
    tails = compare_tails(masses, s_min=1)
    assert (tails.s_min, tails.n_tail) == (1, 3000)
    for alt in ("exponential", "truncated_power_law", "lognormal"):
        assert tails.loglik_ratio[alt] < 0 and tails.p_value[alt] < 0.05, alt


def test_alpha_over_epochs():
    rng = np.random.default_rng(11)
    _, active = _small_annulus(n=80, cell=0.1, r_inner=1.0, r_outer=4.0)
    snaps = {e: np.where(rng.random(active.shape) < p, 3, 1) for e, p in [(9600, 0.3), (9500, 0.2)]}
    fits = alpha_over_epochs(snaps, active, method="mle", n_boot=20)
    assert [e for e, _ in fits] == [9500, 9600]
    labels, n = label_clusters((snaps[9500] == 3) & active, 8)
    masses = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    assert fits[0][1] == fit_alpha_mle(masses, n_boot=20)
    as_pairs = alpha_over_epochs(list(snaps.items()), active, method="lsq")
    assert as_pairs[0][1] == fit_alpha_lsq(masses)
    with pytest.raises(ValueError, match="method"):
        alpha_over_epochs(snaps, active, method="ols")
    with pytest.raises(ValueError, match="epoch 1"):
        alpha_over_epochs({1: np.zeros(active.shape, int)}, active)

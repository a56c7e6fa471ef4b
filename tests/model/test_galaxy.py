"""Tests of ghz_jax.galaxy: geometry, input curves, habitability onset (docs/model.md §1, §4)."""

import jax
import numpy as np
import pytest

from ghz_jax import Galaxy, Geometry, Habitability, InputCurve, load_curve
from ghz_jax.model import ParameterError, default_amr, default_sfr, p_habitable_earth
from ghz_jax.model._galaxy import _packaged
from helpers import assert_binomial_counts, assert_chi_square_fits, assert_within_se

ALPHA = 1e-3  # significance level of the goodness-of-fit tests (fixed seed)


# --------------------------------------------------------------------------- geometry
def test_default_geometry_v0_and_box():
    geo = Geometry(cells_per_kpc=100)
    assert geo.n == 2000 and geo.shape == (2000, 2000)
    assert geo.V0 == 2_010_660  # docs/model.md §1
    assert geo.extent_kpc() == pytest.approx((-10.0, 10.0, -10.0, 10.0))


def test_geometry_annulus_by_cell_centre():
    geo = Geometry(cells_per_kpc=5)
    r = geo.radius_kpc
    # Cell centres: the box is symmetric, the innermost centres sit at (±0.5, ±0.5) cells.
    assert r.min() == pytest.approx(np.hypot(0.1, 0.1))
    np.testing.assert_array_equal(geo.active, (r >= 6.0) & (r < 10.0))
    assert geo.V0 == geo.active.sum() == geo.active_index.size
    # Area check: V0 ≈ π (R_out² − R_in²) R² within the pixelation noise (~perimeter cells).
    assert abs(geo.V0 - np.pi * (100 - 36) * 25) < 2 * np.pi * 16 * 5 * 0.5
    with pytest.raises(ParameterError, match="cells_per_kpc") as info:
        Geometry(cells_per_kpc=0)
    assert (info.value.kind, info.value.param) == ("Geometry", "cells_per_kpc")
    with pytest.raises(ParameterError, match="r_inner_kpc"):
        Geometry(r_inner_kpc=10.0, r_outer_kpc=6.0)


# --------------------------------------------------------------------------- input curves
def test_packaged_sfr_says_not_digitized():
    text = _packaged("sfr_schematic.csv").read_text()
    header = "\n".join(ln for ln in text.splitlines() if ln.startswith("#"))
    assert "NOT digitized" in header
    sfr = default_sfr()
    assert "NOT digitized" in sfr.provenance
    assert sfr.source.endswith("sfr_schematic.csv")


def test_packaged_curves_follow_model_formulas():
    G = lambda a, m, w: np.exp(-((a - m) ** 2) / (2 * w**2))  # noqa: E731
    a = np.linspace(0.0, 10.0, 1001)
    sfr = (1 - 0.04 * a) * (1 + G(a, 0.5, 0.35) + G(a, 3.5, 0.8) + 0.8 * G(a, 8.0, 0.6))
    # Shipped SFR is "∝" the formula: compare shapes (ratio constant); 0.01-Gyr tables with
    # 6 significant digits interpolate to 1e-3 relative.
    s = default_sfr()(a)
    np.testing.assert_allclose(s / s[0], sfr / sfr[0], rtol=1e-3)
    np.testing.assert_allclose(default_amr()(a), -0.70 + 0.56 * (15 - a) / 15, atol=1e-5)


def _write(tmp_path, name, body):
    p = tmp_path / name
    p.write_text("# test curve\nage_gyr,sfr\n" + body)
    return p


@pytest.mark.parametrize(
    "body, message",
    [
        ("0,1\n2,1\n1,1\n", "strictly increasing"),
        ("0,1\n1,1\n1,2\n", "strictly increasing"),
        ("0,1\n1,nan\n", "not finite"),
        ("0,1\n1,inf\n", "not finite"),
        ("0,1\nnan,1\n", "not finite"),
        ("0,1\n1,-0.5\n", ">= 0"),
        ("0,1\n1,abc\n", "not two numbers"),
        ("0,1\n1,2,3\n", "not two numbers"),
        ("0,1\n", ">= 2 rows"),
    ],
)
def test_load_curve_errors_name_the_problem_and_file(tmp_path, body, message):
    p = _write(tmp_path, "bad.csv", body)
    with pytest.raises(ParameterError, match=message) as info:
        load_curve(p, "sfr")
    assert str(p) in str(info.value)
    assert (info.value.kind, info.value.param, info.value.problems[0].source) == ("InputCurve", "sfr", str(p))


def test_load_curve_missing_file_and_header(tmp_path):
    missing = tmp_path / "nope.csv"
    with pytest.raises(ValueError, match="nope.csv"):
        load_curve(missing, "sfr")
    p = tmp_path / "noheader.csv"
    p.write_text("0,1\n1,2\n")
    with pytest.raises(ValueError, match="noheader.csv"):
        load_curve(p, "sfr")


def test_load_curve_reads_values_and_provenance(tmp_path):
    p = _write(tmp_path, "ok.csv", "0,1\n1,3\n")
    c = load_curve(p, "sfr")
    assert c(0.5) == pytest.approx(2.0) and c(5.0) == pytest.approx(3.0)  # ends held
    assert c.provenance == "test curve"
    neg = InputCurve("feh", np.array([0.0, 1.0]), np.array([-1.0, -0.5]), nonnegative=False)
    assert neg(1.0) == -0.5


# --------------------------------------------------------------------------- planet formation
def test_pfr_is_sfr_times_p_he():
    g = Galaxy(Geometry(cells_per_kpc=2), t_now=10_000)
    a = g.lookback_gyr(np.arange(g.t_now + 1))
    w = g.sfr(a) * p_habitable_earth(g.amr(a))
    p = g.pfr()
    assert p.shape == (10_001,) and p.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(p, w / w.sum(), rtol=1e-12)
    # P_HE formula (docs/model.md §4) at a few points, computed by hand.
    feh = np.array([-1.2, -0.5, 0.0, 0.3])
    p_fe = np.array([0.0, 0.5, 1.0, 1.0])
    p_de = np.array([0.03 * 10 ** -2.4, 0.03 * 10 ** -1.0, 0.03, 0.03 * 10 ** 0.6])
    np.testing.assert_allclose(p_habitable_earth(feh), p_fe * (1 - p_de))
    np.testing.assert_allclose(g.sfr_ratio()[-1], 1.0)


@pytest.fixture(scope="module")
def onsets():
    g = Galaxy(Geometry(cells_per_kpc=20))  # 80 000 active cells, t_now = 10 000
    t_hab = np.asarray(jax.jit(g.onset_sampler())(jax.random.PRNGKey(42)))
    return g, t_hab[g.geometry.active]


def test_onset_follows_pfr_chi_square(onsets):
    g, t = onsets
    assert t.min() >= 0 and t.max() <= g.t_now  # f_hab = 1: every cell becomes habitable
    pmf = g.pfr()
    edges = np.arange(0, g.t_now + 2, 100)  # 101 bins of 100 steps (the last holds t_now)
    edges[-1] = g.t_now + 1
    obs = np.histogram(t, bins=edges)[0]
    exp = np.add.reduceat(pmf, edges[:-1]) * t.size
    assert_chi_square_fits(obs, exp, ALPHA, "onset steps, 101 bins", min_expected=5)


def test_onset_follows_pfr_binned_ks(onsets):
    g, t = onsets
    cdf = np.cumsum(g.pfr())
    ecdf = np.cumsum(np.bincount(t, minlength=g.t_now + 1)) / t.size
    d = np.max(np.abs(ecdf - cdf))
    # Asymptotic KS critical value at level ALPHA: sqrt(−ln(α/2)/2)/√N. For a discrete
    # distribution the sup over the support points is stochastically smaller, so this is
    # conservative.
    crit = np.sqrt(-np.log(ALPHA / 2) / 2) / np.sqrt(t.size)
    assert d < crit, (d, crit)
    # The test has power: shifting the onsets by 200 steps (0.2 Gyr) is rejected.
    shifted = np.clip(t + 200, 0, g.t_now)
    ecdf_s = np.cumsum(np.bincount(shifted, minlength=g.t_now + 1)) / t.size
    assert np.max(np.abs(ecdf_s - cdf)) > crit


def test_f_hab_never_habitable_fraction():
    g = Galaxy(Geometry(cells_per_kpc=10), t_now=1000, habitability=Habitability(f_hab=0.3))
    t_hab = np.asarray(g.onset_sampler()(jax.random.PRNGKey(7)))
    act = g.geometry.active
    never = t_hab[act] == g.t_now + 1
    assert_binomial_counts(never.sum(), 0.7, never.size, what="never habitable")
    assert np.all(t_hab[act][~never] <= g.t_now)
    assert np.all(t_hab[~act] == g.t_now + 1)  # inactive cells: never


def test_exponential_radial_lowers_outer_fraction():
    geo = Geometry(cells_per_kpc=20)
    g = Galaxy(geo, t_now=1000, habitability=Habitability(radial="exponential"))
    t_hab = np.asarray(g.onset_sampler()(jax.random.PRNGKey(8)))
    hab = t_hab <= g.t_now
    r = geo.radius_kpc
    fractions = {}
    for name, ring in (("inner", geo.active & (r < 6.5)), ("outer", geo.active & (r >= 9.5))):
        # Expected: mean of exp(−(r − 6)/2.6) over the ring; binomial-type SE (sum of Bernoullis).
        p = np.exp(-(r[ring] - 6.0) / 2.6)
        assert_within_se(hab[ring].sum(), p.sum(), np.sqrt(np.sum(p * (1 - p))), what=name)
        fractions[name] = hab[ring].mean()
    assert fractions["outer"] < 0.3 < 0.8 < fractions["inner"]  # exp(−3.5/2.6) ≈ 0.26 at 9.5 kpc
    # Uniform (default) with f_hab = 1: every active cell becomes habitable, at any radius.
    u = Galaxy(geo, t_now=1000)
    assert np.all(np.asarray(u.onset_sampler()(jax.random.PRNGKey(8)))[geo.active] <= 1000)


def test_bad_habitability_and_galaxy_values():
    with pytest.raises(ValueError, match="f_hab"):
        Habitability(f_hab=1.5)
    with pytest.raises(ValueError, match="radial"):
        Habitability(radial="gaussian")
    with pytest.raises(ValueError, match="t_now"):
        Galaxy(Geometry(cells_per_kpc=2), t_now=0)
    zero_today = InputCurve("sfr", np.array([0.0, 1.0]), np.array([0.0, 1.0]))
    with pytest.raises(ParameterError, match="sfr") as info:
        Galaxy(Geometry(cells_per_kpc=2), t_now=100, sfr=zero_today)
    assert (info.value.kind, info.value.param) == ("Galaxy", "sfr")
    # A planet formation rate that vanishes on [0, t_now] (P_HE = 0 at [Fe/H] = -2) is refused.
    poor = InputCurve("feh", np.array([0.0, 20.0]), np.array([-2.0, -2.0]), nonnegative=False)
    with pytest.raises(ParameterError, match="planet formation rate") as info:
        Galaxy(Geometry(cells_per_kpc=2), t_now=100, amr=poor)
    assert info.value.param == "amr"

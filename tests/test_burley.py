"""Burley's normalized diffusion as a material model (cdrf_bake.model.burley) against oracles that do not
use its K0 closed form or its Gaussian-mixture evaluation: mpmath quadrature of the 2-D profile R itself
(across the line for the kernel; over the tangent plane in polar coordinates for the line-domain CDRF;
R's Fourier transform, itself checked by quadrature of R, for the wrapped circle domain), the engines'
own formulas for their asset fields, and the LUT's error measurement."""

from __future__ import annotations

import math

import mpmath as mp
import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.model import burley as B
from cdrf_bake.model.cdrf import reflectance as gaussian_reflectance
from helpers import ROOT, assert_one_line_error, run

DATA = ROOT / "tests" / "data"


def _R(r, d):
    """Christensen-Burley's R(r), d the shape distance (mpmath)."""
    return (mp.exp(-r / d) + mp.exp(-r / (3 * d))) / (8 * mp.pi * d * r)


def _line_oracle(theta: float, b: float) -> float:
    """f(theta) = integral over the tangent plane of lobe(theta - b x) R(|(x, y)|) dx dy, d = 1, in polar
    coordinates (r R(r) is smooth), split at the terminator crossings."""
    with mp.workdps(10):
        th, b, hp = mp.mpf(theta), mp.mpf(b), mp.pi / 2

        def inner(r):  # 2 int_0^pi lobe(theta - b r cos phi) dphi
            a = b * r
            pts = sorted([mp.mpf(0)] + [mp.acos(e / a) for e in (th - hp, th + hp) if -1 < e / a < 1]) + [mp.pi]
            return 2 * mp.quad(lambda p: mp.cos(th - a * mp.cos(p)) if abs(th - a * mp.cos(p)) <= hp else 0, pts)

        cuts = sorted({abs(th - hp) / b, abs(th + hp) / b} - {0})
        return float(mp.quad(lambda r: r * _R(r, 1) * inner(r), [mp.mpf(0)] + cuts + [mp.inf]))


def _phi_quadrature(w: float, d: float = 1.0) -> float:
    """R's 2-D Fourier transform at frequency w: int 2 pi r R(r) J0(w r) dr, by mpmath."""
    return float(mp.quad(lambda r: 2 * mp.pi * r * _R(r, d) * mp.besselj(0, w * r), mp.linspace(0, 60 * d, 7) + [mp.inf]))


def _phi(w, b):
    """Closed form of R's Fourier transform (Hankel transform of exp(-a r) / r), checked by _phi_quadrature."""
    return 0.25 / np.sqrt(1 + (w * b) ** 2) + 0.75 / np.sqrt(1 + (3 * w * b) ** 2)


def _circle_oracle(theta, b, terms=2_000_000):
    """Wrapped CDRF as the clamped cosine's Fourier series damped by R's transform at k (arc x = angle / kappa)."""
    k = np.arange(1, terms + 1)
    even = k[1::2]
    c = (2 / np.pi) * (-1.0) ** (even // 2 + 1) / (even**2 - 1.0)
    theta = np.atleast_1d(np.asarray(theta, float))
    series = (c * _phi(even, b))[None, :] * np.cos(np.outer(theta, even))
    return 1 / np.pi + 0.5 * _phi(1.0, b) * np.cos(theta) + series.sum(axis=1)


# --- the kernel ---------------------------------------------------------------------------------

@pytest.mark.parametrize("x_over_d", [1e-3, 0.3, 1.0, 4.0, 25.0])
def test_marginal_is_the_profile_integrated_across_the_line(x_over_d):
    d = 1.3e-3
    x = x_over_d * d
    with mp.workdps(20):
        want = 2 * mp.quad(lambda y: _R(mp.sqrt(x * x + y * y), mp.mpf(d)), [0, x, 10 * d, mp.inf])
    assert B.marginal(x, d) == pytest.approx(float(want), rel=1e-12)


def test_kernel_has_unit_mass_and_variance_7_d2():
    from scipy.integrate import quad

    d = 0.7e-3
    pieces = [(0, d), (d, 10 * d), (10 * d, 400 * d)]  # the log singularity at 0 is an endpoint
    mass = 2 * sum(quad(lambda x: B.marginal(x, d), lo, hi, epsabs=0, epsrel=1e-13, limit=200)[0] for lo, hi in pieces)
    var = 2 * sum(quad(lambda x: x * x * B.marginal(x, d), lo, hi, epsabs=0, epsrel=1e-13, limit=200)[0]
                  for lo, hi in pieces)
    assert mass == pytest.approx(1.0, abs=1e-12)
    assert var == pytest.approx(7 * d * d, rel=1e-10)
    # sigma0: the mean sigma of the Gaussian scale mixture, by quadrature over the mixing density of sigma
    mean_sigma = sum(w * quad(lambda t: c * d * math.sqrt(2 * t) * t**-0.5 * math.exp(-t) / math.sqrt(math.pi),
                              0, np.inf)[0] for w, c in ((0.25, 1), (0.75, 3)))
    assert B.BurleyProfile("p", (d, d, 2 * d)).sigma0_m == pytest.approx((mean_sigma, mean_sigma, 2 * mean_sigma))
    # the mixture weights the evaluation uses carry the kernel's whole mass where the grid covers it (below
    # SIGMA_FLOOR, f(sigma) - f(0) < 1e-10, so smaller b lose mass that carries no light)
    b = np.array([0.1, 1.0, 1e3])
    assert B._weights(b, B._sigma_grid(float(b.max()))).sum(axis=1) == pytest.approx(1.0, abs=1e-9)


def test_fourier_transform_of_the_profile_by_quadrature():
    for w in (0.3, 7.0):
        assert _phi(w, 1.0) == pytest.approx(_phi_quadrature(w), abs=1e-12)


# --- the reflectance --------------------------------------------------------------------------------

@pytest.mark.parametrize("b,theta", [(1e-3, math.pi / 2), (0.1, 2.0), (1.0, 1.6), (10.0, 0.5), (1e3, 2.5)])
def test_line_domain_against_tangent_plane_quadrature(b, theta):
    d = (1.0e-3, 0.5e-3, 2.0e-3)
    kappa = b / d[0]
    got = B.BurleyProfile("t", d).reflectance(theta, kappa, "line")
    assert got[0] == pytest.approx(_line_oracle(theta, b), abs=1e-8)
    assert got[1:] == pytest.approx(B.reflectance_scaled(theta, kappa * np.array(d[1:])), abs=1e-14)


@pytest.mark.parametrize("b", [1e-3, 0.03, 1.0, 30.0, 1e3])
def test_circle_domain_against_the_profiles_fourier_series(b):
    theta = np.linspace(0, np.pi, 7)
    got = B.reflectance_scaled(theta, b, "circle")
    # the series' tail past K terms is below 1 / (2 pi b K^2)
    assert np.abs(got - _circle_oracle(theta, b, 2_000_000 if b < 0.01 else 200_000)).max() < 2e-8


def test_circle_is_the_wrapped_line_for_a_short_kernel():
    # b = 0.05: the kernel's mass past 3 pi / 2 is below 1e-13, so the circle is the line plus one image each side
    theta = np.array([0.3, 3.0])
    want = sum(B.reflectance_scaled(theta + 2 * np.pi * m, 0.05, "line") for m in (-1, 0, 1))
    assert B.reflectance_scaled(theta, 0.05, "circle") == pytest.approx(want, abs=1e-12)


def test_limits():
    theta = np.linspace(-4, 4, 161)
    for domain in ("line", "circle"):
        flat = gaussian_reflectance(theta, 0.0, domain)
        # no curvature, or no blur: the clamped cosine exactly
        assert np.array_equal(B.BurleyProfile("p", (1e-3, 2e-3, 3e-3)).reflectance(theta, 0.0, domain),
                              np.repeat(flat[:, None], 3, axis=1))
        assert np.array_equal(B.BurleyProfile("lambert", (0, 0, 0)).reflectance(theta, 1e4, domain)[:, 1], flat)
        # a tiny blur differs from it by less than the kernel's width
        assert np.abs(B.reflectance_scaled(theta, 1e-12, domain) - flat).max() < 1e-11
    # huge curvature: the circle forgets the light (f -> 1/pi), the line loses it like 1/b
    big = B.reflectance_scaled(theta, 1e6, "circle")
    assert np.abs(big - _circle_oracle(theta, 1e6, terms=20_000)).max() < 1e-10 and np.abs(big - 1 / np.pi).max() < 1e-6
    line = B.reflectance_scaled(np.array([0.0, 3.0]), np.array([[1e5], [1e6]]), "line")
    assert np.all(np.isfinite(line)) and np.all(line > 0) and line[1] == pytest.approx(line[0] / 10, rel=0.3)


def test_scattered_points_equal_the_grid():
    p = B.BurleyProfile("p", (1e-3, 0.4e-3, 0.2e-3))
    theta, kappa = np.linspace(0, np.pi, 7), np.array([0.0, 50.0, 900.0])
    grid = p.reflectance(theta[None, :], kappa[:, None])
    tt, kk = np.meshgrid(theta, kappa)
    assert np.array_equal(p.reflectance(tt.ravel(), kk.ravel()).reshape(grid.shape), grid)
    with pytest.raises(InputError):
        p.reflectance(np.nan, 1.0)
    # points too many and too different for one product: the line domain integrates the K0 kernel directly
    # (tanh-sinh), the circle the mixture per chunk; both against the product of the same values
    rng = np.random.default_rng(3)
    t, b = rng.uniform(0, np.pi, 300), 10 ** rng.uniform(-4, 3, 300)
    t[:3] = (np.pi / 2, np.pi / 2 + 1e-9, np.pi)
    for domain in ("line", "circle"):
        assert np.abs(B._scattered(t, b, domain) - np.diag(B._on_grid(t, b, domain))).max() < 1e-10


def test_to_dict_round_trip_and_bad_dicts():
    p = B.BurleyProfile("skin", (1e-3, 4e-4, 2e-4), "test")
    assert p.to_dict()["kind"] == "burley" and B.BurleyProfile.from_dict(p.to_dict()) == p
    for bad in ({"kind": "burley"}, {"kind": "gaussians", "d_m": [1, 1, 1]}, {"d_m": [1e-3, -1, 0]}, {"d_m": "x"}):
        with pytest.raises(InputError):
            B.BurleyProfile.from_dict(bad)


# --- the engines' fields ------------------------------------------------------------------------------

def test_unity_asset_gives_the_d_hdrp_uses():
    # HDRP DiffusionProfileSettings.cs, DiffusionProfile.UpdateKernel (Unity-Technologies/Graphics 0777f7c):
    #   sd = scatteringDistanceMultiplier * scatteringDistance;  shapeParam = min(16777216, 1 / sd)
    # SubsurfaceScattering.compute, EvaluateSss: "we perform all computation in millimeters",
    #   mmPerUnit = MILLIMETERS_PER_METER * metersPerUnit (worldScale): so d = 1 / shapeParam is in real mm.
    p = B.parse_spec(str(DATA / "hdrp_skin.asset"))
    assert p.name == "CheekSkin"
    assert p.d_m == pytest.approx((1.25 * 0.8e-3, 1.25 * 0.35e-3, 1.25 * 0.2e-3), rel=1e-15)
    # an asset of HDRP's DiffusionProfileList (before version 2: no multiplier, several profiles by name)
    jade = B.parse_spec(f"{DATA / 'hdrp_profile_list.asset'}#Jade")
    assert jade.d_m == pytest.approx((2.5e-3, 4e-3, 3e-3), rel=1e-15) and "worldScale 0.01" in jade.source
    assert B.parse_spec(f"{DATA / 'hdrp_profile_list.asset'}#Skin").d_m == pytest.approx((0.758e-3, 0.321e-3, 0.201e-3))
    # a black channel: HDRP clamps S at 2^24 per mm
    assert B.hdrp_d_mm((1.0, 0.0, 2.0)) == (1.0, 1 / 16777216, 2.0)


def test_unreal_settings_text_gives_christensen_burley_d():
    text = ("(bEnableBurley=True,SurfaceAlbedo=(R=0.6,G=0.4,B=0.3,A=1.0),MeanFreePathColor=(R=1.0,G=0.35,B=0.2,"
            "A=1.0),MeanFreePathDistance=0.12,WorldUnitScale=0.1)")
    p = B.parse_spec(text)
    for c, (a, col) in enumerate(zip((0.6, 0.4, 0.3), (1.0, 0.35, 0.2))):
        s = 1.85 - a + 7 * abs(a - 0.8) ** 3  # Christensen & Burley 2015, eq. 5 (perpendicular, volume mfp)
        assert p.d_m[c] == pytest.approx(col * 0.12e-2 / s, rel=1e-14)


@pytest.mark.parametrize("spec", ["", "1.2,0.6,0.3", "1mm,2mm", "-1mm", "x.asset", "tests/data",
                                  "tests/data/hdrp_profile_list.asset", "tests/data/hdrp_profile_list.asset#Eye",
                                  "README.md", "head.uasset", "(MeanFreePathColor=(R=1,G=1,B=1))",
                                  "(SurfaceAlbedo=(R=2,G=0.4,B=0.3),MeanFreePathColor=(R=1,G=1,B=1),"
                                  "MeanFreePathDistance=0.1)"])
def test_bad_specs_are_one_input_error(spec, monkeypatch):
    monkeypatch.chdir(ROOT)
    with pytest.raises(InputError) as e:
        B.parse_spec(spec)
    assert "\n" not in str(e.value)


# --- the table -------------------------------------------------------------------------------------

def test_lut_burley_bakes_the_material_table(tmp_path):
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import exact_fn, measure_error, nodes

    out = tmp_path / "skin.exr"
    p = run("lut", "-o", str(out), "--burley", str(DATA / "hdrp_skin.asset"), "--size", "512x128", "--json")
    assert p.returncode == 0, p.stderr
    lut = read_lut(out)
    assert lut.v_axis == "curvature" and lut.v_max == 1000.0 and lut.channels == ("R", "G", "B")
    model = B.parse_spec(str(DATA / "hdrp_skin.asset"))
    assert lut.profile == model  # the header carries the whole model (cdrf:profile_model)
    exact = exact_fn("curvature", lut.v_max, "line", model)
    assert np.abs(lut.table - exact(nodes(512), nodes(128))).max() <= 2.0**-11   # half rounding of [0, 1]
    measured = measure_error(lut.table, exact, "half")
    # docs/lut.md: a 512 x 128 half Burley table of this skin errs by 9.8e-4 max, 5.4e-5 RMS
    assert measured["max_error"] == pytest.approx(9.8e-4, rel=0.02)
    assert measured["rms_error"] == pytest.approx(5.4e-5, rel=0.02)
    again = tmp_path / "again.exr"  # the same spec writes the same bytes
    assert run("lut", "-o", str(again), "--burley", str(DATA / "hdrp_skin.asset"), "--size", "512x128").returncode == 0
    assert again.read_bytes() == out.read_bytes()
    bad = run("lut", "-o", str(out), "--burley", "1mm", "--sigma0", "1mm")
    assert_one_line_error(bad, 2)


def test_one_channel_is_that_channel_of_the_three():
    """BurleyProfile.reflectance_channel (what the measure stage evaluates, a third of the cost) is channel c of
    reflectance: bit for bit at scattered points; on a grid (few distinct curvatures) within 1e-13, the grid's
    nodes following the largest b asked for (both within 3e-11 of quadrature); measure.model_rgb through it."""
    from cdrf_bake.analysis.measure import model_rgb

    model = B.BurleyProfile("b", (0.0012, 0.0005, 0.0))
    rng = np.random.default_rng(7)
    theta, kappa = rng.uniform(0, np.pi, 3000), rng.uniform(0, 800, 3000)
    full = model.reflectance(theta, kappa)
    for c in range(3):
        assert np.array_equal(model.reflectance_channel(theta, kappa, c), full[:, c])
    grid = model.reflectance(theta, np.full(3000, 250.0))
    assert np.abs(model.reflectance_channel(theta, np.full(3000, 250.0), 1) - grid[:, 1]).max() <= 1e-13
    kap3 = np.stack([kappa, kappa[::-1], kappa], axis=1)
    ndl = np.cos(theta)[:, None] * np.ones((1, 3))
    got = model_rgb(model, ndl, kap3)
    want = np.stack([model.reflectance(np.arccos(np.clip(ndl[:, c], -1, 1)), kap3[:, c])[:, c] for c in range(3)], 1)
    assert np.array_equal(got, want) and model_rgb(model, ndl, kap3) is got  # remembered

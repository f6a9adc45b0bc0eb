"""cdrf_bake.model.ambient_fit: the shader's texture-free A_l(sigma) against the exact ambient.zonal.

Oracles: ambient.zonal (itself held to mpmath quadrature by tests/test_ambient.py), the closed forms
at sigma = 0 (ambient.clamped_cosine) and the circle's exact A_1 and A_3, the tails (line A_0 ~
8 pi / (sigma sqrt(2 pi)), circle A_0 -> 4), and ambient.shade_sh for the whole E(n).
"""

from __future__ import annotations

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.model import ambient, ambient_fit, sh
from cdrf_bake.model.analytic import literal
from cdrf_bake.model.shaders import ShaderOptions, generate

# dense where the line fit's error peaks (about 0.03, 0.9, 1.7, 4.3, 24.6), tiny sigmas, and beyond 50
LINE_GRID = np.unique(np.concatenate([[0.0], np.geomspace(1e-30, 1e-2, 12), np.linspace(0, 5, 801),
                                      np.linspace(5, 50, 301), np.geomspace(50, 1e12, 40)]))
CIRCLE_GRID = np.unique(np.concatenate([[0.0], np.geomspace(1e-30, 1e-2, 12), np.linspace(0, 6, 12001),
                                        np.linspace(6, 50, 201), np.geomspace(50, 1e30, 40)]))


@pytest.fixture(scope="module")
def exact():
    return {"line": ambient.zonal(3, LINE_GRID, "line"), "circle": ambient.zonal(3, CIRCLE_GRID, "circle")}


def _grid(domain):
    return LINE_GRID if domain == "line" else CIRCLE_GRID


@pytest.mark.parametrize("domain", ["line", "circle"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_fit_within_its_stated_error_for_every_sigma(domain, dtype, exact):
    s = _grid(domain)
    got = ambient_fit.bands(s.astype(dtype), domain, dtype).astype(np.float64)
    err = np.abs(got - exact[domain]).max(axis=0)
    stated = np.array(ambient_fit.MAX_ERROR[domain])
    assert np.all(err <= stated + 1e-12), (err, stated)  # zonal itself is exact to ~1e-13
    # the statement is the measurement, not a loose cap (bands fitted, not closed forms)
    fitted = [0, 1, 2, 3] if domain == "line" else [0, 2]
    assert np.all(err[fitted] >= 0.5 * stated[fitted]), (err, stated)
    # the budget: 1e-3 of a uniform sky's ambient (pi); reached 2e-5 (line A_0)
    assert stated.max() / np.pi < 3e-5


@pytest.mark.parametrize("domain", ["line", "circle"])
def test_sigma_zero_is_ramamoorthi_hanrahan(domain):
    want = ambient.clamped_cosine(3)  # pi, 2 pi / 3, pi / 4, 0
    assert np.array_equal(ambient_fit.bands(np.float32(0), domain, np.float32), want.astype(np.float32))
    assert np.allclose(ambient_fit.bands(0.0, domain), want, rtol=2e-9, atol=0)  # 9-digit literals


def test_circle_closed_forms():
    s = np.linspace(0, 8, 401)
    a = ambient_fit.bands(s, "circle")
    assert np.allclose(a[:, 1], 2 * np.pi / 3 * np.exp(-s * s / 2), rtol=3e-9, atol=0)
    assert np.all(a[:, 3] == 0)
    assert np.abs(ambient.zonal(3, s, "circle")[:, 3]).max() < 1e-15  # the exact circle has no odd band above 1


def test_tails_and_float32_range():
    # line: A_0 ~ 8 pi / (sigma sqrt(2 pi)) and A_l ~ sigma^-3, continued exactly past SIGMA_CAP
    for s in (1e5, 1e6):
        want = ambient.zonal(3, s, "line")
        got = ambient_fit.bands(s, "line")
        assert got[0] == pytest.approx(want[0], rel=2e-4)
        assert np.allclose(got[1:] * s ** 3, want[1:] * s ** 3, rtol=0.02, atol=0)
    assert ambient_fit.bands(1e30, "line")[0] * 1e30 == pytest.approx(8 * np.pi / np.sqrt(2 * np.pi), rel=2e-4)
    # finite and bounded in float32 from the smallest subnormal to inf
    s = np.array([0, 1e-45, 1e-30, 1e-7, 1.0, 1e4, 1e5, 1e20, 3.4e38, np.inf], np.float32)
    for domain in ("line", "circle"):
        a = ambient_fit.bands(s, domain, np.float32)
        assert np.all(np.isfinite(a)) and np.abs(a).max() <= 4.0
    assert np.array_equal(ambient_fit.bands(np.float32(np.inf), "circle", np.float32), np.float32([4, 0, 0, 0]))


def _max_band_error(domain, s, want):
    return np.abs(ambient_fit.bands(s, domain) - want).max(axis=0)


def test_every_coefficient_matters(monkeypatch, exact):
    """A 1 % change of any one fitted coefficient breaks the stated error of its band."""
    for domain in ("line", "circle"):
        table = ambient_fit.LINE if domain == "line" else ambient_fit.CIRCLE
        bands = range(4) if domain == "line" else (0, 2)
        for l in bands:
            groups = table[l] if domain == "line" else (table[l],)
            for g, coeffs in enumerate(groups):
                for i in range(len(coeffs)):
                    bumped = list(coeffs)
                    bumped[i] *= 1.01
                    if domain == "line":
                        new = list(table)
                        new[l] = tuple(tuple(bumped) if j == g else grp for j, grp in enumerate(table[l]))
                        monkeypatch.setattr(ambient_fit, "LINE", tuple(new))
                    else:
                        monkeypatch.setattr(ambient_fit, "CIRCLE", {**table, l: tuple(bumped)})
                    monkeypatch.setattr(ambient_fit, "_COMPILED", {})
                    err = _max_band_error(domain, _grid(domain), exact[domain])[l]
                    assert err > ambient_fit.MAX_ERROR[domain][l], (domain, l, g, i, err)
                monkeypatch.setattr(ambient_fit, "LINE" if domain == "line" else "CIRCLE", table)


@pytest.mark.parametrize("domain", ["line", "circle"])
@pytest.mark.parametrize("k", [4, 9, 16])
def test_mirror_of_the_shader_matches_shade_sh(domain, k):
    rng = np.random.default_rng(5 + k)
    coeffs = rng.normal(size=(k, 3))
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    palette = np.array([0.0, 1e-6, 0.0325, 0.292, 0.9425, 1.224, 4.311, 24.57, 30.0, 1e3])  # incl. the worst
    sigma = palette[rng.integers(0, len(palette), size=(500, 3))]
    want = ambient.shade_sh(coeffs, n, sigma, domain)
    bound = ambient_fit.error_bound(coeffs, n, sigma, domain)
    for dt, slack in ((np.float64, 1e-12), (np.float32, 3e-6)):
        got = ambient_fit.ambient_sh(coeffs, n, sigma, domain, dt)
        assert got.dtype == dt and got.shape == want.shape
        assert np.all(np.abs(got - want) <= bound + slack)
    # the bound is attained to within a factor 3 somewhere: it states the error, it does not hide it
    assert np.max(np.abs(ambient_fit.ambient_sh(coeffs, n, sigma, domain) - want) / (bound + 1e-300)) > 0.3


def test_uniform_white_sky_is_pi_at_sigma_zero():
    coeffs = np.zeros((9, 3))
    coeffs[0] = 2 * np.sqrt(np.pi)  # L = 1 everywhere: L_00 = int Y_00 = 4 pi / (2 sqrt(pi))
    n = np.array([[0.0, 1.0, 0.0], [0.6, 0.0, -0.8]])
    assert np.allclose(ambient_fit.ambient_sh(coeffs, n, 0.0), np.pi, rtol=1e-8)
    assert np.allclose(ambient_fit.ambient_sh(coeffs, n, 1e3, "circle"), 4.0, rtol=1e-8)  # f -> 1 / pi


@pytest.mark.parametrize("domain", ["line", "circle"])
def test_the_snippet_prints_the_fit(domain):
    from cdrf_bake.model import lut as L

    luts = () if domain == "line" else (L.bake_generic(L.LutOptions(width=16, height=16, domain="circle"),
                                                       measure=False),)
    for lang in ("glsl", "hlsl"):
        text = generate(ShaderOptions(lang), luts)
        table = ambient_fit.LINE if domain == "line" else ambient_fit.CIRCLE
        coeffs = [c for band in table for group in band for c in group] if domain == "line" \
            else [c for band in table.values() for c in band]
        body = text[text.index("cdrf_sh_a0("):]
        assert all(literal(c).lstrip("-") in body for c in coeffs)
        assert f"({domain} domain)" in body and literal(ambient_fit.SIGMA_CAP) in body
        stated = ", ".join(f"{e:.2g}" for e in ambient_fit.MAX_ERROR[domain])
        assert stated in text
        assert sh.CONSTANTS and literal(sh.CONSTANTS[12]) in text  # the basis constants come from model.sh


def test_bad_arguments():
    with pytest.raises(InputError, match="domain"):
        ambient_fit.bands(0.5, "sphere")
    with pytest.raises(ValueError, match="dtype"):
        ambient_fit.bands(0.5, "line", np.float16)
    with pytest.raises(InputError, match="SH coefficients"):
        ambient_fit.ambient_sh(np.zeros((5, 3)), np.array([0.0, 0.0, 1.0]), 0.1)


@pytest.mark.parametrize("domain", ["line", "circle"])
def test_sh_functions_are_branch_free_with_constant_indices(domain):
    import re

    from cdrf_bake.model import lut as L

    luts = () if domain == "line" else (L.bake_generic(L.LutOptions(width=16, height=16, domain="circle"),
                                                       measure=False),)
    text = generate(ShaderOptions("glsl"), luts)
    body = re.sub(r"//[^\n]*", "", text[text.index("vec3 cdrf_sh_a0("):])  # code, not comments
    assert body.count("{") == body.count("}") == 8  # sh_a0..3, bands, ambient_sh1, sh, sh3: all of it
    assert not re.search(r"\b(if|for|while|switch)\b|\?", body)
    indices = re.findall(r"(?<!vec3 )\bsh\[([^\]]*)\]", body)  # uses, not the parameter declarations
    assert indices and all(i.isdigit() for i in indices)
    assert sorted({int(i) for i in indices}) == list(range(16))

"""cdrf_bake.model.ambient: the CDRF kernel's zonal-harmonic coefficients A_l(sigma).

Oracles: Ramamoorthi and Hanrahan's closed form at sigma = 0; mpmath quadrature of the definition
(2 pi int f P_l(cos theta) sin theta dtheta, with f itself the mpmath quadrature of tests/oracle.py);
the two domains' independent methods (the circle's Fourier series, the line's Gauss-Legendre
quadrature of the closed form) against each other where the domains coincide; the limits.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.model import ambient as A
from oracle import f_circle, f_line


def _oracle(l: int, sigma: float, domain: str) -> float:
    f = f_line if domain == "line" else f_circle
    with mp.workdps(20):
        g = lambda t: f(float(t), sigma, dps=20) * mp.legendre(l, mp.cos(t)) * mp.sin(t)
        cuts = sorted({mp.mpf(0), mp.pi, *(min(max(mp.pi / 2 + d * sigma, 0), mp.pi) for d in (-4, -1, 0, 1, 4))})
        return float(2 * mp.pi * mp.quad(g, cuts, method="gauss-legendre"))


def test_sigma_zero_is_the_clamped_cosine():
    want = [np.pi, 2 * np.pi / 3, np.pi / 4, 0.0, -np.pi / 24, 0.0, np.pi / 64]
    assert np.allclose(A.clamped_cosine(6), want, atol=1e-15, rtol=0)
    for domain in ("line", "circle"):
        assert np.allclose(A.zonal(6, 0.0, domain), want, atol=1e-12, rtol=0), domain


@pytest.mark.parametrize("domain, sigma", [("line", 0.3), ("line", 0.7), ("line", 3.0), ("line", 50.0),
                                           ("circle", 1.0), ("circle", 1.5), ("circle", 6.0)])
def test_against_mpmath_quadrature_of_the_definition(domain, sigma):
    got = A.zonal(3, sigma, domain)
    want = [_oracle(l, sigma, domain) for l in range(4)]
    assert np.allclose(got, want, atol=1e-9, rtol=0), (got, want)


def test_the_two_methods_agree_where_the_domains_coincide():
    sigma = np.array([1e-9, 1e-4, 0.01, 0.05, 0.1, 0.2])
    assert np.abs(A.zonal(8, sigma, "line") - A.zonal(8, sigma, "circle")).max() < 1e-12


def test_limits_and_monotone_bands():
    wide = A.zonal(4, 50.0, "circle")
    assert np.allclose(wide, [4.0, 0, 0, 0, 0], atol=1e-12)  # f -> 1/pi everywhere: A_0 = 2 pi * 2 / pi
    # the line loses what is blurred past pi: for sigma >> pi, f -> 2 / (sigma sqrt(2 pi)) on [0, pi]
    for sigma in (1e3, 1e4):
        assert A.zonal(0, sigma, "line")[0] == pytest.approx(8 * np.pi / (sigma * np.sqrt(2 * np.pi)), rel=1e-4)
    s = np.linspace(0, 3, 31)
    a = A.zonal(2, s, "circle")
    assert np.all(np.diff(a[:, 1]) < 0) and np.all(np.diff(a[:, 2]) < 0)  # the bands shrink as sigma grows
    # a uniform sky: the circle's A_0 rises monotonically from pi to 4 (it conserves int f dtheta, not int f domega)
    a0 = A.zonal(0, np.linspace(0, 50, 251), "circle")[:, 0]
    assert np.all(np.diff(a0) >= -1e-12) and a0[0] == pytest.approx(np.pi) and a0[-1] == pytest.approx(4.0)
    assert a.shape == (31, 3) and A.zonal(2, np.zeros((2, 3))).shape == (2, 3, 3)


def test_bad_arguments_are_input_errors():
    for args in ((2, -0.1), (2, np.nan), (2, np.inf), (-1, 0.1), (65, 0.1), (2.5, 0.1)):
        with pytest.raises(InputError):
            A.zonal(*args)
    with pytest.raises(InputError, match="domain"):
        A.zonal(2, 0.1, "sphere")


@pytest.mark.parametrize("domain", ["line", "circle"])
def test_the_spline_of_many_sigmas_follows_the_exact_bands(domain):
    s = np.random.default_rng(0).uniform(0, 50, 200)
    s[:2] = [0.0, 50.0]
    assert np.abs(A.zonal_spline(3, 50.0, domain)(s) - A.zonal(3, s, domain)).max() < 1e-7
    # shade_sh takes the spline beyond 64 distinct sigmas: the same numbers as the exact route
    from cdrf_bake.model import sh

    c = np.random.default_rng(1).normal(size=(16, 3))
    n = np.random.default_rng(2).normal(size=(100, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    sig = np.random.default_rng(3).uniform(0, 3, size=(100, 3))
    want = np.stack([sh.evaluate(c, n[i:i + 1], A.zonal(3, sig[i], domain))[0] for i in range(0, 100, 7)])
    assert np.abs(A.shade_sh(c, n, sig, domain)[::7] - want).max() < 1e-6

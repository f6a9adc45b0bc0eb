"""The CDRF under distant lighting: the zonal-harmonic coefficients ``A_l(sigma)`` of its kernel.

The CDRF's reflected light from a direction at angle ``theta`` to the normal is ``f(theta, sigma)``
(cdrf_bake.model.cdrf.reflectance), a function of ``n . l`` only: a zonal kernel on the sphere.
Under any distant lighting ``L(omega) = sum_lm L_lm Y_lm(omega)`` the shaded value at normal ``n``
is, by the Funk-Hecke theorem::

    E(n) = sum_lm A_l(sigma) L_lm Y_lm(n),   A_l(sigma) = 2 pi int_0^pi f(theta, sigma) P_l(cos theta) sin theta dtheta

At ``sigma = 0`` the kernel is the clamped cosine and ``A_l`` are Ramamoorthi and Hanrahan's
``pi, 2 pi / 3, pi / 4, 0, -pi / 24, ...`` (:func:`clamped_cosine`); as ``sigma`` grows the blur
moves light across the terminator and the higher bands shrink.

How each domain is computed (no fit, no table):

``circle``: the kernel is the Fourier series of the clamped cosine with each harmonic ``k`` damped
by ``exp(-k^2 sigma^2 / 2)`` (cdrf_bake.model.cdrf), so ``A_l = 2 pi sum_k a_k exp(-k^2 sigma^2/2)
J_kl`` with ``J_kl = int_0^pi cos(k theta) P_l(cos theta) sin theta dtheta`` in closed form
(:func:`_j`: ``P_l(cos theta)`` is a cosine polynomial with the coefficients of its generating
function, and ``int_0^pi cos(n theta) sin theta dtheta = (1 + (-1)^n) / (1 - n^2)``).  The terms
fall as ``k^-4``: SERIES_TERMS even harmonics leave below 1e-12 at ``sigma = 0``, and fewer at
any ``sigma > 0``.

``line``: the paper's kernel loses what is blurred past ``pi``, so it is not the circle's once
``sigma`` is comparable to ``pi``; ``A_l`` is the integral above by composite Gauss-Legendre
quadrature of the closed-form ``f`` (cdrf_bake.model.cdrf), with panels at ``pi/2 +- sigma * 2^j``
where the kernel turns over, exact to ~1e-13 at every ``sigma``.  Below ``sigma`` = 0.2 the two
domains agree to 1e-12 (the wrapped images are ``exp(-pi^2 / (2 sigma^2))`` small): the tests
hold each method against the other there and both against mpmath quadrature of the definition.

Conventions: ``sigma`` in radians (``sigma0 * |kappa|``), >= 0 and finite; ``l`` from 0; ``Y_lm``
real and orthonormal, so at ``sigma = 0`` ``E(n)`` is the irradiance ``int L(omega) max(n . omega, 0)
domega``.

The shader's texture-free approximation of ``A_0..A_3``, with its stated error, is
:mod:`cdrf_bake.model.ambient_fit`.
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.model.cdrf import DOMAINS, reflectance

SERIES_TERMS = 4096          # even harmonics of the circle's series
_PANEL_NODES = 48            # Gauss-Legendre nodes per panel (line domain)


def clamped_cosine(l_max: int) -> np.ndarray:
    """``A_l(0)`` for l = 0..l_max in closed form: pi, 2 pi/3, then 0 for odd l >= 3 and
    ``2 pi (-1)^(l/2 - 1) / ((l + 2)(l - 1)) * l! / (2^l ((l/2)!)^2)`` for even l >= 2."""
    from math import comb

    out = np.zeros(l_max + 1)
    for l in range(l_max + 1):
        if l == 0:
            out[l] = np.pi
        elif l == 1:
            out[l] = 2 * np.pi / 3
        elif l % 2 == 0:
            out[l] = 2 * np.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1)) * comb(l, l // 2) / 2.0 ** l
    return out


def zonal(l_max: int, sigma, domain: str = "line") -> np.ndarray:
    """``A_l(sigma)`` for l = 0..l_max: an array of shape ``sigma.shape + (l_max + 1,)``."""
    from cdrf_bake.core.errors import InputError

    if domain not in DOMAINS:
        raise InputError(f"domain must be one of {', '.join(DOMAINS)} (got {domain!r})")
    if not (isinstance(l_max, (int, np.integer)) and 0 <= l_max <= 64):
        raise InputError(f"l_max must be an integer from 0 to 64 (got {l_max!r})")
    sigma = np.asarray(sigma, dtype=np.float64)
    if np.any(~np.isfinite(sigma)) or np.any(sigma < 0):
        raise InputError("sigma must be finite and >= 0")
    flat = sigma.reshape(-1)
    out = _circle(l_max, flat) if domain == "circle" else np.stack([_line(l_max, s) for s in flat]) \
        if flat.size else np.zeros((0, l_max + 1))
    return out.reshape(sigma.shape + (l_max + 1,))


def _coefficients() -> tuple[np.ndarray, np.ndarray]:
    """(k, a_k): the clamped cosine's Fourier cosine coefficients, k = 0, 1, 2, 4, 6, ..."""
    j = np.arange(1, SERIES_TERMS + 1)
    k = np.concatenate([[0, 1], 2 * j])
    a = np.concatenate([[1 / np.pi, 0.5], (2 / np.pi) * (-1.0) ** (j + 1) / (4.0 * j * j - 1)])
    return k, a


def _s(n: np.ndarray) -> np.ndarray:
    """``int_0^pi cos(n theta) sin theta dtheta``: (1 + (-1)^n) / (1 - n^2), and 0 at n = +-1."""
    n = np.abs(n).astype(np.float64)
    odd = np.remainder(n, 2) == 1
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 2.0 / (1.0 - n * n)
    return np.where(odd, 0.0, out)


def _j(k: np.ndarray, l: int) -> np.ndarray:
    """``J_kl = int_0^pi cos(k theta) P_l(cos theta) sin theta dtheta``, with
    ``P_l(cos theta) = sum_j c_j c_(l-j) cos((l - 2j) theta)``, ``c_j = binom(2j, j) / 4^j``."""
    from math import comb

    c = [comb(2 * i, i) / 4.0 ** i for i in range(l + 1)]
    out = np.zeros(k.shape)
    for i in range(l + 1):
        m = l - 2 * i
        out += c[i] * c[l - i] * 0.5 * (_s(k - m) + _s(k + m))
    return out


def _circle(l_max: int, sigma: np.ndarray) -> np.ndarray:
    k, a = _coefficients()
    damp = np.exp(-0.5 * np.outer(sigma * sigma, k.astype(np.float64) ** 2))  # (sigma, k)
    terms = np.stack([a * _j(k, l) for l in range(l_max + 1)], axis=1)       # (k, l)
    return 2 * np.pi * (damp @ terms)


def _line(l_max: int, sigma: float) -> np.ndarray:
    """Composite Gauss-Legendre over theta in [0, pi] of f P_l(cos theta) sin theta."""
    from numpy.polynomial.legendre import leggauss, legval

    cuts = {0.0, np.pi / 2, np.pi}
    if sigma > 0:
        for j in range(-3, 6):
            for side in (-1, 1):
                cuts.add(float(np.clip(np.pi / 2 + side * sigma * 2.0 ** j, 0.0, np.pi)))
    edges = np.array(sorted(cuts))
    x, w = leggauss(_PANEL_NODES)
    half = 0.5 * np.diff(edges)
    theta = (edges[:-1, None] + half[:, None] * (x[None, :] + 1)).ravel()
    weight = (half[:, None] * w[None, :]).ravel()
    f = reflectance(theta, sigma, "line") * np.sin(theta) * weight
    cos_t = np.cos(theta)
    return np.array([2 * np.pi * np.dot(f, legval(cos_t, np.eye(l + 1)[l])) for l in range(l_max + 1)])


def shade_sh(coeffs, normals, sigma, domain: str = "line") -> np.ndarray:
    """The CDRF under SH lighting, exact in the bands given: ``sum_lm A_l(sigma) L_lm Y_lm(n)``.

    coeffs: (K, C) radiance coefficients (cdrf_bake.model.sh); normals: (..., 3) unit vectors;
    sigma: radians, broadcast to ``normals.shape[:-1] + (C,)``.  Returns (..., C); at sigma = 0 it is
    the irradiance of the truncated lighting (Lambert ambient times pi).  Each distinct sigma costs
    one :func:`zonal` (4 ms in the line domain) up to 64 of them; beyond, the bands come from
    :func:`zonal_spline`.
    """
    from cdrf_bake.model import sh

    c = np.asarray(coeffs, dtype=np.float64)
    l_max = int(round(np.sqrt(c.shape[0]))) - 1
    n = np.asarray(normals, dtype=np.float64)
    s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), n.shape[:-1] + (c.shape[1],))
    values, inverse = np.unique(s, return_inverse=True)
    if values.size <= _EXACT_VALUES:
        weights = zonal(l_max, values, domain)[inverse.reshape(s.shape)]   # (..., C, l_max + 1)
    else:
        weights = zonal_spline(l_max, float(values[-1]), domain)(s)
    return sh.evaluate(c, n, weights)


_EXACT_VALUES = 64      # distinct sigmas shade_sh computes exactly; more: zonal_spline
_SPLINE_NODES = 257


def zonal_spline(l_max: int, sigma_max: float, domain: str = "line"):
    """A callable ``sigma -> A_l(sigma)`` (shape ``sigma.shape + (l_max + 1,)``) for 0 <= sigma <=
    sigma_max: a cubic spline through :func:`zonal` at _SPLINE_NODES sigmas uniform in asinh(sigma),
    within 1e-7 of :func:`zonal` (6e-8 measured up to sigma_max = 50, tests/test_ambient.py); for many
    distinct sigmas at once."""
    from scipy.interpolate import CubicSpline

    u = np.linspace(0.0, np.arcsinh(max(sigma_max, 1e-6)), _SPLINE_NODES)
    spline = CubicSpline(u, zonal(l_max, np.sinh(u), domain), axis=0)
    return lambda sigma: spline(np.arcsinh(np.asarray(sigma, dtype=np.float64)))

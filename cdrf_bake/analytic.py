"""Texture-free approximation of the CDRF: ``cdrf_analytic(n_dot_l, sigma)``.

What it approximates: :func:`cdrf_bake.model.reflectance` (line domain by
default; the circle domain is built from the same pieces), for sigma in
``SIGMA_RANGE`` = [0, 3] radians.

Structure (exact at sigma = 0, the right asymptotics near the terminator)::

    u  = asin(n_dot_l)                 signed angle from the terminator, theta = pi/2 - u
    s1 = |u| / sigma,  s2 = (pi - u) / sigma      distances to the lobe's two ends, in sigmas
    f  = exp(-sigma^2/2) max(n_dot_l, 0)
         + sigma / sqrt(2 pi) * (exp(-s1^2/2) H(s1, sigma^2) + exp(-s2^2/2) H(s2, sigma^2))

The first term is the blurred lit side (a Gaussian blur scales cos by
exp(-sigma^2/2)); each end of the lobe adds a Gaussian-smoothed ramp whose
profile H is a low-order rational function of (s, sigma^2) with a positive
denominator.  H's 12 coefficients were fitted by iteratively reweighted least
squares (a Lawson-style minimax refinement) to the exact model on 2001 n.l x
several hundred sigma values over [0, 3], dense near sigma = 0.  ``asin`` is
Abramowitz & Stegun 4.4.45 (|error| <= 6.7e-5 rad; the fit absorbs it), so the
shader needs only sqrt and exp: 3 exp, 1 sqrt and 2 divisions.

Circle domain: for sigma >= 1 the wrapped Gaussian's Fourier series, exact to
1e-14 with harmonics up to cos 6 theta written as Chebyshev polynomials of
n.l; below 1, the line formula plus the two nearest images (theta -+ 2 pi),
whose ends enter through the same H.

The fit weighted sigma beyond 3 (up to 1e4) too, so the approximation holds for
every sigma >= 0: measured max abs error (float32 numpy evaluation of exactly
the shader's expression sequence; 2001 n.l x 700 sigma over [0, 3] dense near
0, a 20001-point check across the terminator, and sigma up to 1e4) is 7.9e-4
for sigma in [0, 3] (line and circle) and 2.6e-3 for any sigma (line; the
circle uses its exact Fourier series above 1).  A fit restricted to [0, 3]
reached 1.1e-4 there but 5.5e-2 beyond; uniform validity was preferred.
"""

from __future__ import annotations

import numpy as np

SIGMA_RANGE = (0.0, 3.0)
# A&S 4.4.45: acos(a) ~ sqrt(1 - a) (a0 + a1 a + a2 a^2 + a3 a^3), 0 <= a <= 1.
ASIN_COEFFS = (1.5707288, -0.2121144, 0.0742610, -0.0187293)
# H(s, t) = (n00 + n10 s + t (n01 + n02 t)) /
#           (1 + s (d10 + s (d20 + d30 s)) + t (d01 + t (d02 + d03 t)) + s t (d11 + d21 s))
COEFFS = (
    0.9958171537315429, 0.05934111272063065, 0.015402472940628542, 0.40374415633575295,  # n00 n01 n02 n10
    0.3942952368979672, 0.06732060758310032, 0.015402472940628542,  # d01 d02 d03
    1.6013699996239819, 0.5116579248146631, 1.0814879728295592, 0.1631355655152936, 0.2666944352286555,
    # d10 d11 d20 d21 d30
)
# Measured max abs error against reflectance(), float32, sigma in SIGMA_RANGE (tests/test_analytic.py
# re-measures these and fails if they are exceeded); and for every sigma >= 0.
MAX_ERROR = {"line": 7.9e-4, "circle": 7.9e-4}
MAX_ERROR_ALL_SIGMA = {"line": 2.6e-3, "circle": 7.9e-4}
S_CAP = 20.0  # exp(-s^2/2) < 1e-86 beyond: keeps float32 finite
SIGMA_FLOOR = 1e-7  # 1/sigma guard; at sigma below it the ramps vanish (exp(-s^2/2) = 0 for u != 0)
SIGMA_CAP = 1e4  # sigma^6 stays finite in float32; f < 8e-5 beyond, so capping costs less than that


def _ramp(s, t, dt):
    n00, n01, n02, n10, d01, d02, d03, d10, d11, d20, d21, d30 = (dt(c) for c in COEFFS)
    num = n00 + s * n10 + t * (n01 + t * n02)
    den = dt(1) + s * (d10 + s * (d20 + s * d30)) + t * (d01 + t * (d02 + t * d03)) + s * t * (d11 + s * d21)
    return np.exp(dt(-0.5) * s * s) * num / den


def _asin(x, dt):
    a = np.abs(x)
    c0, c1, c2, c3 = (dt(c) for c in ASIN_COEFFS)
    r = dt(np.pi / 2) - np.sqrt(dt(1) - a) * (c0 + a * (c1 + a * (c2 + a * c3)))
    return np.where(x < 0, -r, r)


def _line(x, sigma, dt, extra_ends=()):
    u = _asin(x, dt)
    inv = dt(1) / np.maximum(sigma, dt(SIGMA_FLOOR))
    t = sigma * sigma
    ends = _ramp(np.minimum(np.abs(u) * inv, dt(S_CAP)), t, dt) + _ramp(np.minimum((dt(np.pi) - u) * inv, dt(S_CAP)), t, dt)
    for d in extra_ends:  # distances (radians) of further lobe ends, as functions of u
        ends = ends + _ramp(np.minimum(d(u) * inv, dt(S_CAP)), t, dt)
    return np.exp(dt(-0.5) * t) * np.maximum(x, dt(0)) + sigma * dt(1 / np.sqrt(2 * np.pi)) * ends


# Images theta -+ 2 pi lie in the dark: f_line(phi) for phi = 2 pi -+ theta is its two ends'
# ramps only, at distances phi - pi/2 and phi + pi/2, i.e. (3 pi/2 -+ theta) and (5 pi/2 -+ theta).
_IMAGE_ENDS = (
    lambda u: np.pi + u,          # 3pi/2 - theta, theta = pi/2 - u
    lambda u: 2 * np.pi + u,      # 5pi/2 - theta
    lambda u: 2 * np.pi - u,      # 3pi/2 + theta
    lambda u: 3 * np.pi - u,      # 5pi/2 + theta
)


def _circle_fourier(x, sigma, dt):
    t = sigma * sigma
    x2 = x * x
    c2 = dt(2) * x2 - dt(1)  # cos 2 theta
    c4 = dt(2) * c2 * c2 - dt(1)  # cos 4 theta
    c6 = dt(2) * c2 * c4 - c2  # cos 6 theta
    return (dt(1 / np.pi) + dt(0.5) * np.exp(dt(-0.5) * t) * x
            + dt(2 / (3 * np.pi)) * np.exp(dt(-2) * t) * c2
            - dt(2 / (15 * np.pi)) * np.exp(dt(-8) * t) * c4
            + dt(2 / (35 * np.pi)) * np.exp(dt(-18) * t) * c6)


def analytic(n_dot_l, sigma, domain: str = "line", dtype=np.float64) -> np.ndarray:
    """The shader's cdrf_analytic, evaluated in ``dtype`` (float32 mimics the GPU)."""
    dt = dtype
    x = np.clip(np.asarray(n_dot_l, dtype=dt), dt(-1), dt(1))
    s = np.clip(np.asarray(sigma, dtype=dt), dt(0), dt(SIGMA_CAP))
    if domain == "line":
        f = _line(x, s, dt)
    elif domain == "circle":
        f = np.where(s >= dt(1), _circle_fourier(x, s, dt), _line(x, s, dt, _IMAGE_ENDS))
    else:
        raise ValueError(f"domain must be line or circle (got {domain!r})")
    return np.clip(f, dt(0), dt(1))


def _lit(x: float) -> str:
    s = f"{float(x):.9g}"
    return s if any(c in s for c in ".en") else s + ".0"


def template(domain: str = "line") -> str:
    """Shader template of ``float cdrf_analytic(float n_dot_l, float sigma)`` and its helpers.

    Scalar code only, so the text is the same in GLSL and HLSL; the
    coefficients are written from COEFFS and ASIN_COEFFS.
    """
    if domain not in ("line", "circle"):
        raise ValueError(f"domain must be line or circle (got {domain!r})")
    n00, n01, n02, n10, d01, d02, d03, d10, d11, d20, d21, d30 = map(_lit, COEFFS)
    a0, a1, a2, a3 = map(_lit, ASIN_COEFFS)
    lo, hi = SIGMA_RANGE
    head = f"""// Texture-free CDRF ({domain} domain): max abs error {MAX_ERROR[domain]:.2g} for sigma in [{lo:g}, {hi:g}],
// {MAX_ERROR_ALL_SIGMA[domain]:.2g} for any sigma >= 0 (measured against the exact model; cdrf_bake/analytic.py).
// One end of the clamped-cosine lobe, s = distance from it in sigmas, t = sigma^2.
float cdrf_ramp(float s, float t)
{{
    s = min(s, {_lit(S_CAP)});
    float num = {n00} + s * {n10} + t * ({n01} + t * {n02});
    float den = 1.0 + s * ({d10} + s * ({d20} + s * {d30})) + t * ({d01} + t * ({d02} + t * {d03})) + s * t * ({d11} + s * {d21});
    return exp(-0.5 * s * s) * num / den;
}}

// asin(x) (Abramowitz & Stegun 4.4.45, |error| <= 6.7e-5; the fit absorbs it).
float cdrf_asin(float x)
{{
    float a = abs(x);
    float r = 1.57079633 - sqrt(1.0 - a) * ({a0} + a * ({a1} + a * ({a2} + a * {a3})));
    return x < 0.0 ? -r : r;
}}

float cdrf_analytic_line(float x, float sigma)
{{
    float u = cdrf_asin(x);
    float inv = 1.0 / max(sigma, {_lit(SIGMA_FLOOR)});
    float t = sigma * sigma;
    float ends = cdrf_ramp(abs(u) * inv, t) + cdrf_ramp((3.14159265 - u) * inv, t);
    return exp(-0.5 * t) * max(x, 0.0) + sigma * 0.39894228 * ends;
}}
"""
    if domain == "line":
        body = """
float cdrf_analytic(float n_dot_l, float sigma)
{
    float x = clamp(n_dot_l, -1.0, 1.0);
    return clamp(cdrf_analytic_line(x, clamp(sigma, 0.0, """ + _lit(SIGMA_CAP) + """)), 0.0, 1.0);
}
"""
    else:
        body = """
// Circle domain: Fourier series for sigma >= 1, line formula plus the nearest images below.
float cdrf_analytic(float n_dot_l, float sigma)
{
    float x = clamp(n_dot_l, -1.0, 1.0);
    sigma = clamp(sigma, 0.0, """ + _lit(SIGMA_CAP) + """);
    float t = sigma * sigma;
    float f;
    if (sigma >= 1.0) {
        float c2 = 2.0 * x * x - 1.0;
        float c4 = 2.0 * c2 * c2 - 1.0;
        float c6 = 2.0 * c2 * c4 - c2;
        f = 0.318309886 + 0.5 * exp(-0.5 * t) * x + 0.212206591 * exp(-2.0 * t) * c2
            - 0.0424413182 * exp(-8.0 * t) * c4 + 0.0181891364 * exp(-18.0 * t) * c6;
    } else {
        float u = cdrf_asin(x);
        float inv = 1.0 / max(sigma, """ + _lit(SIGMA_FLOOR) + """);
        float images = cdrf_ramp((3.14159265 + u) * inv, t) + cdrf_ramp((6.28318531 + u) * inv, t)
                     + cdrf_ramp((6.28318531 - u) * inv, t) + cdrf_ramp((9.42477796 - u) * inv, t);
        f = cdrf_analytic_line(x, sigma) + sigma * 0.39894228 * images;
    }
    return clamp(f, 0.0, 1.0);
}
"""
    return head + body

"""Texture-free ``A_l(sigma)``, l = 0..3: the shader side of the CDRF under spherical-harmonic light.

What it approximates: :func:`cdrf_bake.model.ambient.zonal` (exact), the zonal-harmonic coefficients of
the CDRF kernel, so that the snippet's ``cdrf_ambient_sh*`` compute ``E(n) = sum_lm A_l(sigma) L_lm
Y_lm(n)`` (:func:`cdrf_bake.model.ambient.shade_sh`) with a few multiply-adds per band and no texture.
Units: those of ``zonal``: a uniform white sky (``L = 1``) gives ``E = A_0 L_00 Y_00 = A_0``, pi at
sigma = 0, so an absolute error of ``A_0`` divided by pi is relative to the ambient of a uniform sky.

Formulas (``s = min(sigma, SIGMA_CAP)``, radians):

``line``: one rational function of s per band, ``A_l = P_l(s) / Q_l(s) * r^k`` with ``P_l(0) = A_l(0)``
(Ramamoorthi and Hanrahan's pi, 2 pi / 3, pi / 4, 0, printed exactly), ``Q_l(0) = 1``, deg Q = deg P + k
with k = 1 for l = 0 and 3 for l >= 1, and the leading ratio ``p_m / q_n`` set to the exact tail
``lim sigma^k A_l``: ``8 pi / sqrt(2 pi)`` for A_0 (the lobe's 2 / (sigma sqrt(2 pi)) over the
hemisphere), ``-sqrt(2 pi) int_0^pi theta^2 P_l(cos theta) sin theta dtheta`` = 6.18, -1.11, 0.387 for
l = 1, 2, 3.  Every Q is free of roots on s >= 0.  ``r = min(SIGMA_CAP / max(sigma, 1e-30), 1)`` continues
the tails exactly beyond the cap, where s^6 would leave float32; written so that r is exactly 1 below
the cap on any GPU's division.  Degrees (P, Q): (4, 5), then (3, 6).

``circle``: closed forms where they exist.  Only the harmonic k = 1 of the kernel's Fourier series
projects on ``P_1``, so ``A_1 = (2 pi / 3) exp(-sigma^2 / 2)`` exactly; only k = 1 projects on odd
bands at all, so ``A_3 = 0`` exactly; ``A_0`` and ``A_2`` are series in ``q = exp(-2 sigma^2)``
(harmonic 2j damps by ``q^(j^2)``) that converge slowly as q -> 1, approximated as
``A_l(0) + (1 - q) (c_0 + c_1 q + ... + c_5 q^5)``: exact at sigma = 0 (q = 1) and as sigma -> inf
(``c_0 = A_l(inf) - A_l(0)``: ``A_0 -> 4``, f -> 1 / pi; ``A_2 -> 0``) by construction.

Where the coefficients came from: ``bench/fit_ambient.py`` (line: a Sanathanan-Koerner start, then
minimax by Lawson-reweighted nonlinear least squares, scipy ``least_squares``; circle: linear minimax
by Lawson's algorithm; against ``zonal`` on 3630 sigma in [0, 60] and 200 up to 1e5), rounded to 9
significant digits (exact in float32), the tail ratio re-imposed after rounding.

Measured max abs error of the rounded coefficients, float64 and float32 evaluation of the printed
statements (:func:`bands`), against ``zonal`` on 19 000 sigma: 0, 60 from 1e-9 to 1e-2, steps of
5e-4 to 5 and 5e-3 to 50, and 400 from 50 to 1e9 (``bench/fit_ambient.py``, ``measure``):

=======  ====================================  ===============================
domain   sigma in [0, 50]: A_0, A_1, A_2, A_3  sigma > 50
=======  ====================================  ===============================
line     6.6e-5, 1.2e-5, 4.4e-5, 3.8e-5        1.6e-6, 3e-8, 1e-8, 1.1e-7
circle   5.9e-6, 3.5e-7 (f32), 6.3e-6, 0       4e-9 (the 9-digit c_0), 0, 0, 0
=======  ====================================  ===============================

So the worst band error is 2.1e-5 of a uniform sky's ambient (6.6e-5 / pi), line domain, and the
error of E(n) is at most ``sum_l MAX_ERROR[l] |sum_m L_lm Y_lm(n)|`` (:func:`error_bound`).  At
sigma = 0 the float32 result is exactly the float32 of pi, 2 pi / 3, pi / 4, 0; every value is finite
and bounded (|A_l| <= 4) for every float32 sigma >= 0, inf included.  Cost per band, for three sigmas
at once (vec3): line 1 division and 9-10 multiply-adds; circle 1 exp and 6 multiply-adds (A_0 and A_2;
A_1 is 1 exp and 1 multiply).  No branch, loop or table.

One source of truth: each band is a statement list (:func:`_program`) that :func:`template_values`
prints into ``shaders/cdrf_sh_bands.in`` and :func:`bands` executes with numpy in float32 or float64.
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.model.analytic import literal

BANDS = 4                 # l = 0..3
SIGMA_CAP = 1e4           # s^6 = 1e24 finite in float32; the tails continue exactly beyond
SIGMA_FLOOR = 1e-30       # the tail factor's guard: cap / 1e-30 is finite in float32
DOMAINS = ("line", "circle")

# line: (P_1.., Q_1..) per band; P_0 = A_l(0) is printed from ambient.clamped_cosine
LINE = (
    ((6.59919084, 8.40214403, 9.23048957, 7.86250899),
     (2.10227722, 2.13445097, 2.18072548, 0.920821289, 0.784171817)),
    ((-0.751329771, 1.1129017, 1.16555265),
     (-0.358968987, 1.03458255, 0.363089367, 0.421849998, 0.17243049, 0.188452633)),
    ((-0.813396507, 0.636891474, -0.36713935),
     (-1.03183832, 3.22648197, -2.4516994, 2.2654021, -0.588974037, 0.329551671)),
    ((0.000459329707, -0.00223997332, 0.00257280163),
     (-2.21953831, 2.12490703, -0.962811728, 0.240340713, -0.022700952, 0.00665574381)),
)
# circle: c_0.. of A_l = A_l(0) + (1 - q) (c_0 + c_1 q + ...) for l = 0 and 2; c_0 = A_l(inf) - A_l(0)
CIRCLE = {
    0: (0.858407346, -0.0307325759, -0.0271909666, -0.0424208475, 0.0169809691, 0.0107131945),
    2: (-0.785398163, -0.0745406644, -0.0712450195, -0.0834984824, 0.00976774717, 0.0235688093),
}

#: measured max abs error of each band over every sigma >= 0, float64 and float32 (module docstring),
#: rounded up, in the units of ``zonal`` (a uniform white sky: E = A_0 = pi at sigma = 0)
MAX_ERROR = {"line": (6.6e-5, 1.2e-5, 4.4e-5, 3.9e-5), "circle": (5.9e-6, 3.6e-7, 6.3e-6, 0.0)}


def _check_domain(domain: str) -> None:
    if domain not in DOMAINS:
        from cdrf_bake.core.errors import InputError

        raise InputError(f"domain must be one of {', '.join(DOMAINS)} (got {domain!r})")


def _arg(x: float) -> str:
    s = literal(x)
    return f"({s})" if s.startswith("-") else s


def _horner(coeffs, var: str) -> str:
    """``c0 + var * (c1 + var * (...))`` as text."""
    expr = _arg(coeffs[-1])
    for c in reversed(coeffs[:-1]):
        expr = f"{_arg(c)} + {var} * ({expr})"
    return expr


def _program(domain: str) -> list[tuple[int, list[tuple[str, str]], str]]:
    """Per band l: (l, [(name, expr), ...], result expr); every value a vec3 of per-channel sigma.

    Expressions use + - * /, exp, clamp, max and literals: the same in GLSL, HLSL and numpy.
    """
    from cdrf_bake.model.ambient import clamped_cosine

    a_zero = clamped_cosine(BANDS - 1)
    cap = literal(SIGMA_CAP)
    clamp = ("s", f"clamp(sigma, 0.0, {cap})")
    out = []
    for l in range(BANDS):
        if domain == "line":
            num, den = LINE[l]
            tail = "r" if l == 0 else "r * r * r"
            # 1 up to the cap (exactly, whatever the GPU's division), cap / sigma beyond; no division by 0
            lets = [clamp, ("r", f"min({cap} / max(sigma, {literal(SIGMA_FLOOR)}), 1.0)")]
            res = f"({_horner((a_zero[l], *num), 's')}) / (1.0 + s * ({_horner(den, 's')})) * ({tail})"
        elif l == 1:
            lets, res = [clamp], f"{literal(a_zero[1])} * exp(-0.5 * s * s)"
        elif l == 3:
            lets, res = [clamp], "0.0 * s"
        else:
            lets = [clamp, ("e", "exp(-0.5 * s * s)"), ("q", "(e * e) * (e * e)")]
            res = f"{_arg(a_zero[l])} + (1.0 - q) * ({_horner(CIRCLE[l], 'q')})"
        out.append((l, lets, res))
    return out


def band_functions(domain: str = "line") -> str:
    """The neutral template text of ``@vec3 cdrf_sh_a0(@vec3 sigma)`` .. ``cdrf_sh_a3``."""
    _check_domain(domain)
    out = []
    for l, lets, res in _program(domain):
        err = MAX_ERROR[domain][l]
        out += [f"// A_{l}(sigma) per channel ({domain} domain), max abs error {err:.2g}.",
                f"@vec3 cdrf_sh_a{l}(@vec3 sigma)", "{"]
        out += [f"    @vec3 {name} = {expr};" for name, expr in lets]
        out += [f"    return {res};", "}", ""]
    return "\n".join(out).rstrip() + "\n"


def template_values(domain: str = "line") -> dict:
    """The ``{KEY}`` values of the templates cdrf_sh_bands.in and cdrf_ambient_sh*.in."""
    from cdrf_bake.model import sh

    _check_domain(domain)
    values = {f"c{i}": literal(c) for i, c in enumerate(sh.CONSTANTS)}
    values["sh_band_functions"] = band_functions(domain)
    values["sh_domain"] = domain
    values["sh_max_error"] = ", ".join(f"{e:.2g}" for e in MAX_ERROR[domain])
    return values


def _clamp(v, lo, hi):
    return np.minimum(np.maximum(v, lo), hi)


_NS = {"exp": np.exp, "clamp": _clamp, "max": np.maximum, "min": np.minimum, "__builtins__": {}}
_COMPILED: dict = {}


def _compiled(domain: str):
    if domain not in _COMPILED:
        _COMPILED[domain] = [([(n, compile(e, "<sh>", "eval")) for n, e in lets], compile(res, "<sh>", "eval"))
                             for _, lets, res in _program(domain)]
    return _COMPILED[domain]


def bands(sigma, domain: str = "line", dtype=np.float64) -> np.ndarray:
    """``A_0..A_3`` as the shader computes them: shape ``sigma.shape + (4,)`` in ``dtype``.

    Executes the printed statements with numpy; float32 runs every operation in float32 (the GPU up
    to its own exp and division rounding).
    """
    _check_domain(domain)
    dt = np.dtype(dtype).type
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64 (got {np.dtype(dtype)})")
    s = np.asarray(sigma, dtype=dt)
    out = []
    with np.errstate(over="ignore", under="ignore"):  # exp underflow and the unused huge s^k
        for lets, res in _compiled(domain):
            env = {"sigma": s}
            for name, code in lets:
                env[name] = eval(code, _NS, env)
            out.append(np.broadcast_to(np.asarray(eval(res, _NS, env), dtype=dt), s.shape))
    return np.stack(out, axis=-1)


def ambient_sh(coeffs, normals, sigma, domain: str = "line", dtype=np.float64) -> np.ndarray:
    """``cdrf_ambient_sh1/sh/sh3`` (by the number of coefficients: 4, 9 or 16) as the shader computes them.

    coeffs: (K, C) radiance coefficients (cdrf_bake.model.sh order and signs); normals: (..., 3) unit;
    sigma: radians, broadcast to ``normals.shape[:-1] + (C,)``.  Returns (..., C) in ``dtype``: the
    fitted :func:`bands` (the shader's own statements, executed in ``dtype``) times the basis
    :func:`cdrf_bake.model.sh.basis` (computed in float64, rounded to ``dtype``: the shader's basis
    polynomials differ from it only by float32 rounding), summed per band in ``dtype``.
    """
    from cdrf_bake.model import sh

    dt = np.dtype(dtype).type
    c = np.asarray(coeffs, dtype=dt)
    if c.ndim != 2 or c.shape[0] not in (4, 9, 16):
        from cdrf_bake.core.errors import InputError

        raise InputError(f"SH coefficients must be (4, 9 or 16, C): bands 0-1, 0-2 or 0-3 (got {c.shape})")
    l_max = int(round(np.sqrt(c.shape[0]))) - 1
    n = np.asarray(normals, dtype=dt)
    s = np.broadcast_to(np.asarray(sigma, dtype=dt), n.shape[:-1] + (c.shape[1],))
    y = sh.basis(n, l_max).astype(dt)                                   # (..., K)
    a = bands(s, domain, dt)[..., : l_max + 1]                          # (..., C, l_max + 1)
    per_band = np.stack([y[..., sh.band_of(l_max) == l] @ c[sh.band_of(l_max) == l] for l in range(l_max + 1)],
                        axis=-1)                                        # (..., C, l_max + 1)
    return np.sum(a * per_band, axis=-1, dtype=dt)


def error_bound(coeffs, normals, sigma, domain: str = "line") -> np.ndarray:
    """The stated fit error of :func:`ambient_sh` at each point: ``sum_l MAX_ERROR[l] |sum_m L_lm Y_lm(n)|``.

    Same arguments as :func:`ambient_sh`; (..., C) float64.  Float32 rounding is not included.
    """
    from cdrf_bake.model import sh

    _check_domain(domain)
    c = np.asarray(coeffs, dtype=np.float64)
    l_max = int(round(np.sqrt(c.shape[0]))) - 1
    n = np.asarray(normals, dtype=np.float64)
    y, band = sh.basis(n, l_max), sh.band_of(l_max)
    per_band = np.stack([np.abs(y[..., band == l] @ c[band == l]) for l in range(l_max + 1)], axis=-1)
    out = per_band @ np.asarray(MAX_ERROR[domain][: l_max + 1])
    return np.broadcast_to(out, np.broadcast_shapes(out.shape, np.shape(sigma))).copy()

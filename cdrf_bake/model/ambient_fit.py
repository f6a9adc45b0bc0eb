"""Texture-free ``A_l(sigma)``, l = 0..3: the shader side of the CDRF under spherical-harmonic light.

What it approximates: :func:`cdrf_bake.model.ambient.zonal` (exact), the zonal-harmonic coefficients of
the CDRF kernel, so that the snippet's ``cdrf_ambient_sh*`` compute ``E(n) = sum_lm A_l(sigma) L_lm
Y_lm(n)`` (:func:`cdrf_bake.model.ambient.shade_sh`) with a few multiply-adds per band and no texture.
Units: those of ``zonal``: a uniform white sky (``L = 1``) gives ``E = A_0 L_00 Y_00 = A_0``, pi at
sigma = 0, so an absolute error of ``A_0`` divided by pi is relative to the ambient of a uniform sky.

Formulas (``s = min(sigma, SIGMA_CAP)``, radians):

``line``: one rational function of s per band, ``A_l = P_l(s) / Q_l(s) * r^k`` with ``P_l(0) = A_l(0)``
(Ramamoorthi and Hanrahan's pi, 2 pi / 3, pi / 4, 0, printed exactly), ``Q_l(0) = 1``, deg Q = deg P + 1
for l = 0 (``A_0 -> 8 pi / (sigma sqrt(2 pi))``) and deg P + 3 for l >= 1 (``A_l ~ sigma^-3``), every
Q free of roots on s >= 0.  ``r = SIGMA_CAP / max(sigma, SIGMA_CAP)`` and k = 1 (l = 0), 3 (l >= 1)
continue those tails exactly beyond the cap, where s^6 would leave float32.

``circle``: closed forms where they exist.  Only the harmonic k = 1 of the kernel's Fourier series
projects on ``P_1``, so ``A_1 = (2 pi / 3) exp(-sigma^2 / 2)`` exactly; only k = 1 projects on odd
bands at all, so ``A_3 = 0`` exactly; ``A_0`` and ``A_2`` are series in ``q = exp(-2 sigma^2)``
(harmonics 2j damp by ``q^(j^2)``) that converge slowly as q -> 1, approximated as
``A_l(0) + (1 - q) (c_0 + c_1 q + ...)``: exact at sigma = 0 (q = 1) and at sigma -> inf
(``A_0 -> 4``, f -> 1 / pi; ``A_2 -> 0``) by construction.

Where the coefficients came from: :mod:`bench.fit_ambient` (minimax by Lawson-reweighted nonlinear
least squares against ``zonal`` on 3600 sigma in [0, 60] plus 200 up to 1e5), rounded to 9
significant digits (exact in float32).  Measured max abs error: module constant ``MAX_ERROR``
(per domain and band) and the module's tests.

One source of truth: each band is a statement list (:func:`_program`) that :func:`template_values`
prints into ``shaders/cdrf_sh_bands.in`` and :func:`bands` executes with numpy in float32 or float64.
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.model.analytic import literal

BANDS = 4                 # l = 0..3
SIGMA_CAP = 1e4           # s^6 = 1e24 finite in float32; the tails continue exactly beyond
DOMAINS = ("line", "circle")

# line: (P_1.., Q_1..) per band; P_0 = A_l(0) is printed from ambient.clamped_cosine
LINE = (
    ((6.19967072, 8.18433028, 8.75046077, 7.50827871), (1.97504242, 2.06671132, 2.07976711, 0.8765272, 0.74858481)),
    ((-0.81944095, 1.50228978, 1.06436731), (-0.39127244, 1.2166126, 0.32123295, 0.4557009, 0.21700368, 0.17363847)),
    ((-0.94297639, 0.64451493, -0.2960937), (-1.19726162, 3.24453216, -2.81970455, 2.37208898, -0.71110242,
                                             0.28156312)),
    ((3.37148020e-04, -1.64513733e-03, 1.90128551e-03), (-2.54341103, 2.81761674, -1.58167584, 0.498587754,
                                                        -0.0755578414, 0.00905544904)),
)
# circle: c_0.. of A_l = A_l(0) + (1 - q) (c_0 + c_1 q + ...) for l = 0 and 2
CIRCLE = {
    0: (0.858407346, -0.0304950, -0.0337, -0.0458, 0.0084, -0.01252762),
    2: (-0.785398163, 0.0739, 0.06, 0.03, 0.02, -0.02560206),
}

#: measured max abs error of each band (float64 and float32), in the units of ``zonal``
MAX_ERROR = {"line": (1e-3, 1e-3, 1e-3, 1e-3), "circle": (1e-3, 0.0, 1e-3, 0.0)}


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
            lets = [clamp, ("r", f"{cap} / max(sigma, {cap})")]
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
    with np.errstate(over="ignore", under="ignore"):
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
    fitted :func:`bands` times the basis of :func:`cdrf_bake.model.sh.basis`, all in ``dtype``.
    """
    from cdrf_bake.model import sh

    dt = np.dtype(dtype).type
    c = np.asarray(coeffs, dtype=dt)
    if c.ndim != 2 or c.shape[0] not in (4, 9, 16):
        raise ValueError(f"coeffs must be (4|9|16, C) (got {c.shape})")
    l_max = int(round(np.sqrt(c.shape[0]))) - 1
    n = np.asarray(normals, dtype=dt)
    s = np.broadcast_to(np.asarray(sigma, dtype=dt), n.shape[:-1] + (c.shape[1],))
    y = sh.basis(n, l_max).astype(dt)                                   # (..., K)
    a = bands(s, domain, dt)[..., : l_max + 1]                          # (..., C, l_max + 1)
    per_band = np.stack([y[..., sh.band_of(l_max) == l] @ c[sh.band_of(l_max) == l] for l in range(l_max + 1)],
                        axis=-1)                                        # (..., C, l_max + 1)
    return np.sum(a * per_band, axis=-1, dtype=dt)

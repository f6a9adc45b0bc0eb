"""Texture-free approximation of the CDRF: ``cdrf_analytic(n_dot_l, sigma)``.

What it approximates
--------------------
:func:`cdrf_bake.model.cdrf.reflectance` ``f(theta, sigma)``, the clamped-cosine lobe
blurred by a normalized Gaussian of std ``sigma`` (radians), indexed by
``n_dot_l = cos theta``.  ``"line"`` domain (the paper's) by default; a
``"circle"`` (wrapped Gaussian) variant is included.  Designed for
``SIGMA_RANGE`` = [0, 3], finite and bounded for every sigma.

Formula (line)
--------------
An exact identity, not a fit: with ``u = asin(n_dot_l) = pi/2 - theta`` (signed
angle from the terminator) and ``w`` the Faddeeva function,

    f = exp(-sigma^2/2) max(n_dot_l, 0)
        + sigma/sqrt(2 pi) * [exp(-s1^2/2) H(s1, sigma) + exp(-s2^2/2) H(s2, sigma)]
    s1 = |u| / sigma,   s2 = (pi - u) / sigma        (distances to the lobe's two ends)
    H(s, sigma) = sqrt(pi/2) Im w((sigma + i s)/sqrt 2) / sigma

(each end of the lobe is a Gaussian-smoothed ramp; the e^{-sigma^2/2} term is
the blurred lit side).  Only the smooth, bounded profile ``H`` is approximated:

* sigma <= 3.7: a rational function, t = sigma^2,
  ``H = (n00 + n10 s + t (n01 + n02 t)) /
  (1 + s (d10 + s (d20 + d30 s)) + t (d01 + t (d02 + d03 t)) + s t (d11 + d21 s))``
  with ``COEFFS = (n00, n01, n02, n10, d01, d02, d03, d10, d11, d20, d21, d30)``
  (all denominator coefficients positive, so den >= 1; numerator > 0.99).
* sigma > 3.7: the two-pole (4-point Gauss-Hermite) approximant
  ``w(z) ~ (i/sqrt pi) z (z^2 - 5/2) / (z^4 - 3 z^2 + 3/4)``, exact through
  z^-7 of the asymptotic series, so f -> 2 N(theta; sigma) -> 0 correctly.
* ``asin`` is a cubic minimax fit ``acos a ~ sqrt(1-a) (pi/2 + c1 a + c2 a^2 +
  c3 a^3)`` (ASIN_COEFFS, |error| <= 4.5e-5 rad, exact and continuous at 0).

Where the coefficients came from: the 12 H coefficients were found by
backward elimination over (s, sigma^2) monomials (start 12+15 terms) with a
linearized (Sanathanan-Koerner) rational fit of H weighted by its effect on f,
then refined on f itself -- the whole shader expression, asin included -- by
iteratively reweighted nonlinear least squares (Lawson minimax weights,
scipy least_squares) against ``reflectance`` on 1001 n.l x 600 sigma in [0, 3]
(dense near 0) plus 29 sigma in (3, 3.7] at half weight.  Rounded to 9
significant digits (float32-exact) after fitting.

Circle: sigma < 0.4 uses the line formula (the images theta -+ 2 pi add
< 4e-6 there); sigma >= 0.4 the wrapped Gaussian's Fourier series through
cos 8 theta (truncation < 2.2e-6), with cos 2k theta as Chebyshev polynomials
of n.l and exp(-2 k^2 sigma^2) by squaring exp(-sigma^2/2).

Measured max abs error (float64 and float32 evaluation of the shader's exact
expression sequence vs ``reflectance``; 2001 n.l x 601 sigma in [0, 3]
including 0, 1e-7 .. 1e-3 and dense near 0, 200001 n.l at the worst sigma, a
20001-point sweep across the terminator, and sigma from 3 to 3e38):

==========  ======================  =========================================
domain      sigma in [0, 3]         any sigma >= 0
==========  ======================  =========================================
line        2.0e-4 (f64 and f32)    4.3e-4 (just above sigma = 3.7)
circle      1.9e-4 (at sigma 1/3)   1.9e-4 (< 1e-7 above sigma 0.4)
==========  ======================  =========================================

MAX_ERROR / MAX_ERROR_ALL_SIGMA hold these rounded up (2.1e-4 / 4.4e-4 line,
2.0e-4 circle).  The line error equi-ripples at 2.0e-4 over [0, 3]; at sigma
= 0 the result is exactly max(n.l, 0) (float32: 3e-8).  Beyond 3 (line) it is
<= 4.2e-4 on (3, 3.7], 4.3e-4 just above the switch to the asymptote, then
falls like sigma^-8 (1.1e-4 at 4, 2e-8 at 10).  sigma is clamped to
[0, 1e4] (f < 8e-5 beyond, so the cap costs less than that), n.l to [-1, 1]
and the result to [0, 1].

Cost (line): 3 exp, 1 sqrt, 3 divisions, about 50 multiply-adds, no loops,
no tables; the circle adds one exp and ~25 multiply-adds (and skips the line
part above sigma 0.4).  float32 safety: 1/sigma is guarded (sigma >= 1e-7),
s is capped at 20 before squaring, sigma <= 1e4 keeps sigma^6 finite, and
all summed terms are positive (no cancellation).  Caveat: f is continuous
at the terminator but, because H enters through |u|, its slope df/dn.l jumps
there by up to 1.3e-2 (small sigma; 8e-3 near sigma = 1) where the exact f is
smooth -- a 1% kink of the lit-side slope, far below visibility.  A fit that
also penalized it reached a 3e-3 jump at 3e-4 max error; not used.

One source of truth: the shader is the statement list ``_PROGRAM``;
:func:`glsl_body` prints it and :func:`analytic` executes the same statements
with numpy in the requested dtype, so float32 mimics the GPU up to the
GPU's own exp/sqrt/division rounding.
"""

from __future__ import annotations

import numpy as np

SIGMA_RANGE = (0.0, 3.0)

# H(s, t) rational coefficients: n00 n01 n02 n10 | d01 d02 d03 d10 d11 d20 d21 d30
COEFFS = (
    0.997741149, -0.00373712403, 0.00432103818, 0.646807067,
    0.322017622, 0.0518592666, 0.00264809913, 1.88959291, 0.466796879, 1.33491089, 0.101629534, 0.523612009,
)
# acos(a) ~ sqrt(1 - a) (a0 + a1 a + a2 a^2 + a3 a^3), 0 <= a <= 1; a0 = pi/2 exactly.
ASIN_COEFFS = (1.57079633, -0.21330132, 0.07798137, -0.02164139)

SIGMA_SWITCH = 3.7  # line: rational H up to here, two-pole asymptote above
CIRCLE_SWITCH = 0.4  # circle: line formula below, Fourier series at and above
SIGMA_CAP = 1e4  # sigma clamp: sigma^6 finite in float32; f < 8e-5 beyond
S_CAP = 20.0  # exp(-s^2/2) = 0 in float32 beyond; keeps s^3 tiny
SIGMA_FLOOR = 1e-7  # 1/sigma guard; the ramp terms carry a factor sigma, so sigma = 0 is exact

# Measured sup (module docstring) over float64 and float32, rounded up to 2 digits.
MAX_ERROR = {"line": 2.1e-4, "circle": 2.0e-4}
MAX_ERROR_ALL_SIGMA = {"line": 4.4e-4, "circle": 2.0e-4}

DOMAINS = ("line", "circle")


def literal(x: float) -> str:
    """A float literal valid in GLSL and HLSL, exact to float32."""
    s = f"{float(x):.9g}"
    return s if any(c in s for c in ".en") else s + ".0"


def _lit(x: float) -> str:
    """A float literal valid in GLSL and HLSL, exact to float32 (see export.shaders.literal)."""

    return literal(x)


def _arg(x: float) -> str:
    """A literal as an operand: negatives in parentheses."""
    s = _lit(x)
    return f"({s})" if s.startswith("-") else s


def _program(domain: str):
    """The shader as (name, params, statements, comment) functions, last one cdrf_analytic.

    Statements: ("let", name, expr), ("sel", name, cond, a, b) [name = cond ? a : b],
    ("ret_if", cond, expr) and ("ret", expr).  Expressions use only + - * /,
    calls and literals, which mean the same in GLSL, HLSL and Python.
    """
    n00, n01, n02, n10, d01, d02, d03, d10, d11, d20, d21, d30 = map(_arg, COEFFS)
    a0, a1, a2, a3 = map(_arg, ASIN_COEFFS)
    sw, cap, scap, floor = _lit(SIGMA_SWITCH), _lit(SIGMA_CAP), _lit(S_CAP), _lit(SIGMA_FLOOR)
    pi, rsq2, rsq2pi = _lit(np.pi), _lit(np.sqrt(0.5)), _lit(1 / np.sqrt(2 * np.pi))
    funcs = [
        ("cdrf_H_fit", ("s", "t"), [
            ("let", "num", f"{n00} + s * {n10} + t * ({n01} + t * {n02})"),
            ("let", "den", f"1.0 + s * ({d10} + s * ({d20} + s * {d30})) + t * ({d01} + t * ({d02} + t * {d03}))"
                           f" + s * t * ({d11} + s * {d21})"),
            ("ret", "num / den"),
        ], "Ramp profile H(s, sigma), t = sigma^2: rational fit, sigma <= " + sw + "."),
        ("cdrf_H_asym", ("s", "sg"), [
            ("let", "a", f"{rsq2} * max(sg, {sw})"),
            ("let", "b", f"{rsq2} * s"),
            ("let", "p", "a * a - b * b"),
            ("let", "q", "2.0 * a * b"),
            ("let", "nr", "a * (p - 2.5) - b * q"),
            ("let", "ni", "a * q + b * (p - 2.5)"),
            ("let", "dr", "p * (p - 3.0) - q * q + 0.75"),
            ("let", "di", "q * (2.0 * p - 3.0)"),
            ("ret", "0.5 * (nr * dr + ni * di) / ((dr * dr + di * di) * a)"),
        ], "H for sigma > " + sw + ": two-pole approximant of the Faddeeva function at z = (sigma + i s)/sqrt 2."),
        ("cdrf_ramp", ("s", "sg", "t"), [
            ("let", "c", f"min(s, {scap})"),
            ("sel", "h", f"sg > {sw}", "cdrf_H_asym(c, sg)", "cdrf_H_fit(c, t)"),
            ("ret", "exp(-0.5 * c * c) * h"),
        ], "One end of the lobe, s = its distance in sigmas: exp(-s^2/2) H."),
        ("cdrf_line", ("x", "sg"), [
            ("let", "a", "abs(x)"),
            ("let", "r", f"{a0} - sqrt(1.0 - a) * ({a0} + a * ({a1} + a * ({a2} + a * {a3})))"),
            ("sel", "u", "x < 0.0", "-r", "r"),
            ("let", "iv", f"1.0 / max(sg, {floor})"),
            ("let", "t", "sg * sg"),
            ("let", "e", f"cdrf_ramp(abs(u) * iv, sg, t) + cdrf_ramp(({pi} - u) * iv, sg, t)"),
            ("ret", f"exp(-0.5 * t) * max(x, 0.0) + sg * {rsq2pi} * e"),
        ], "Line domain, x = n.l in [-1, 1], sg = sigma >= 0; u = asin(x) (cubic minimax, 4.5e-5 rad)."),
    ]
    clamp_inputs = [
        ("let", "x", "clamp(n_dot_l, -1.0, 1.0)"),
        ("let", "sg", f"clamp(sigma, 0.0, {cap})"),
    ]
    if domain == "line":
        main = clamp_inputs + [("ret", "clamp(cdrf_line(x, sg), 0.0, 1.0)")]
    else:
        k = [_lit(2 / np.pi / (4 * j * j - 1)) for j in (1, 2, 3, 4)]
        main = clamp_inputs + [
            ("ret_if", f"sg < {_lit(CIRCLE_SWITCH)}", "clamp(cdrf_line(x, sg), 0.0, 1.0)"),
            ("let", "e1", "exp(-0.5 * sg * sg)"),
            ("let", "e2", "e1 * e1"),
            ("let", "e4", "e2 * e2"),
            ("let", "e8", "e4 * e4"),
            ("let", "e16", "e8 * e8"),
            ("let", "e32", "e16 * e16"),
            ("let", "c2", "2.0 * x * x - 1.0"),
            ("let", "c4", "2.0 * c2 * c2 - 1.0"),
            ("let", "c6", "c2 * (2.0 * c4 - 1.0)"),
            ("let", "c8", "2.0 * c4 * c4 - 1.0"),
            ("let", "f", f"{_lit(1 / np.pi)} + 0.5 * e1 * x + {k[0]} * e4 * c2 - {k[1]} * e16 * c4"
                         f" + {k[2]} * (e32 * e4) * c6 - {k[3]} * (e32 * e32) * c8"),
            ("ret", "clamp(f, 0.0, 1.0)"),
        ]
    comment = (f"Texture-free CDRF ({domain} domain), n_dot_l in [-1, 1], sigma in radians.")
    return funcs + [("cdrf_analytic", ("n_dot_l", "sigma"), main, comment)]


def _glsl_stmt(st) -> str:
    kind = st[0]
    if kind == "let":
        return f"    float {st[1]} = {st[2]};"
    if kind == "sel":
        return f"    float {st[1]} = ({st[2]}) ? ({st[3]}) : ({st[4]});"
    if kind == "ret_if":
        return f"    if ({st[1]}) return {st[2]};"
    if kind == "ret":
        return f"    return {st[1]};"
    raise AssertionError(kind)


def _check_domain(domain: str) -> None:
    if domain not in DOMAINS:
        from cdrf_bake.core.errors import InputError

        raise InputError(f"domain must be one of {', '.join(DOMAINS)} (got {domain!r})")


def glsl_body(domain: str = "line") -> str:
    """``float cdrf_analytic(float n_dot_l, float sigma)`` with its ``cdrf_*`` helpers.

    Scalar ``float`` code with plain literals only: the same text compiles as
    GLSL 330, GLSL ES 300 (after ``precision highp float;``) and HLSL SM5.
    Coefficients are printed from COEFFS / ASIN_COEFFS.
    """
    _check_domain(domain)
    lo, hi = SIGMA_RANGE
    out = [
        f"// cdrf_analytic ({domain} domain): max abs error {MAX_ERROR[domain]:.2g} for sigma in [{lo:g}, {hi:g}],",
        f"// {MAX_ERROR_ALL_SIGMA[domain]:.2g} for any sigma >= 0 (vs the exact model; generated by cdrf_bake/analytic.py).",
    ]
    for name, params, stmts, comment in _program(domain):
        out.append("")
        out.append(f"// {comment}")
        out.append(f"float {name}(" + ", ".join(f"float {p}" for p in params) + ")")
        out.append("{")
        out += [_glsl_stmt(st) for st in stmts]
        out.append("}")
    return "\n".join(out) + "\n"


def template(domain: str = "line") -> str:
    """The neutral shader template (for export.shaders): identical to :func:`glsl_body`."""
    return glsl_body(domain)


def _clamp(v, lo, hi):
    return np.minimum(np.maximum(v, lo), hi)


def _compile(domain: str):
    """Python callables executing ``_program(domain)`` statement by statement."""
    ns = {"exp": np.exp, "sqrt": np.sqrt, "abs": np.abs, "min": np.minimum, "max": np.maximum,
          "clamp": _clamp, "__builtins__": {}}

    def make(params, stmts):
        code = [(st[0], st[1:-1] if st[0] != "ret" else (), [compile(e, "<cdrf>", "eval") for e in _exprs(st)])
                for st in stmts]

        def fn(*args):
            env = dict(zip(params, args))
            pending = []
            for kind, names, exprs in code:
                vals = [eval(e, ns, env) for e in exprs]
                if kind == "let":
                    env[names[0]] = vals[0]
                elif kind == "sel":
                    env[names[0]] = np.where(vals[0], vals[1], vals[2])
                elif kind == "ret_if":
                    pending.append((vals[0], vals[1]))
                else:  # ret: earlier ret_if win where their condition held
                    res = vals[0]
                    for cond, v in reversed(pending):
                        res = np.where(cond, v, res)
                    return res
            raise AssertionError("function without return")

        return fn

    for name, params, stmts, _ in _program(domain):
        ns[name] = make(params, stmts)
    return ns["cdrf_analytic"]


def _exprs(st):
    kind = st[0]
    if kind == "let":
        return [st[2]]
    if kind == "sel":
        return [st[2], st[3], st[4]]
    return list(st[1:])  # ret_if: cond, expr; ret: expr


_COMPILED: dict = {}


def analytic(n_dot_l, sigma, domain: str = "line", dtype=np.float64) -> np.ndarray:
    """The shader's ``cdrf_analytic`` evaluated with numpy in ``dtype``.

    Broadcasts ``n_dot_l`` against ``sigma`` (radians).  ``dtype=np.float32``
    runs every operation in float32, mimicking the GPU.  Inputs are clamped as
    the shader does (n.l to [-1, 1], sigma to [0, SIGMA_CAP]).
    """
    _check_domain(domain)
    dt = np.dtype(dtype).type
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64 (got {np.dtype(dtype)})")
    fn = _COMPILED.get(domain) or _COMPILED.setdefault(domain, _compile(domain))
    x, s = np.broadcast_arrays(np.asarray(n_dot_l, dtype=dt), np.asarray(sigma, dtype=dt))
    with np.errstate(all="ignore"):  # unselected branches of a select may overflow; never used
        out = fn(x, s)
    return np.asarray(out, dtype=dt).reshape(x.shape)

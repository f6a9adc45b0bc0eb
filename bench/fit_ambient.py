"""Reproduce the coefficients of cdrf_bake/model/ambient_fit.py (not a benchmark: the fit and its measured error).

    PYTHONPATH=$PWD .venv/bin/python bench/fit_ambient.py          # fit, print LINE / CIRCLE, measure

Line bands: ``A_l = P(s) / Q(s)`` with P(0) = A_l(0) and the tail p_m / q_n = lim s^k A_l (:func:`tail`) fixed, deg Q = deg P + 1 (l = 0) or + 3 (l >= 1);
a linearised (Sanathanan-Koerner) start, then minimax by Lawson-reweighted nonlinear least squares
(scipy least_squares) on the absolute error against ``ambient.zonal``.  Circle bands 0 and 2:
``A_l(0) + (1 - q) poly(q)``, q = exp(-2 sigma^2), with poly(0) = A_l(inf) - A_l(0) fixed; linear
minimax by Lawson's algorithm.  Coefficients are rounded to 9 significant digits (float32-exact)
and the rounded set is measured, float64 and float32, on a denser grid than the fit's.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from cdrf_bake.model import ambient_fit
from cdrf_bake.model.ambient import clamped_cosine, zonal

LINE_DEGREES = ((4, 5), (3, 6), (3, 6), (3, 6))   # (deg P, deg Q) per band
CIRCLE_DEGREE = 6                                  # terms of poly(q)


def fit_grid() -> np.ndarray:
    return np.unique(np.concatenate([np.geomspace(1e-6, 1e-2, 30), np.linspace(0, 4, 2001),
                                     np.linspace(4, 60, 1401), np.geomspace(60, 1e5, 200)]))


def check_grid() -> np.ndarray:
    return np.unique(np.concatenate([[0.0], np.geomspace(1e-9, 1e-2, 60), np.linspace(0, 5, 10001),
                                     np.linspace(5, 50, 9001), np.geomspace(50, 1e9, 400)]))


def tail(l: int) -> float:
    """``lim sigma^k A_l`` of the line domain (k = 1 for l = 0, else 3), from f ~ (2 - theta^2 / sigma^2 + ...)
    / (sigma sqrt(2 pi)) (the Gaussian's Taylor series over the lobe): 8 pi / sqrt(2 pi) for l = 0 and
    -sqrt(2 pi) int_0^pi theta^2 P_l(cos theta) sin theta dtheta for l >= 1."""
    from numpy.polynomial.legendre import leggauss, legval

    if l == 0:
        return 8 * np.pi / np.sqrt(2 * np.pi)
    x, w = leggauss(200)
    th = 0.5 * np.pi * (x + 1)
    return -np.sqrt(2 * np.pi) * 0.5 * np.pi * np.sum(w * th ** 2 * legval(np.cos(th), np.eye(l + 1)[l]) * np.sin(th))


def _poly(c, p0, m, k):
    """(P coefficients, Q coefficients) from the free parameters: P(0) = p0, Q(0) = 1, p_m = k q_n."""
    q = np.concatenate([[1.0], c[m - 1:]])
    return np.concatenate([[p0], c[: m - 1], [k * q[-1]]]), q


def _rat(c, s, p0, m, k):
    p, q = _poly(c, p0, m, k)
    return np.polyval(p[::-1], s) / np.polyval(q[::-1], s)


def fit_line(s, y, p0, m, n, k):
    """P / Q with the tail ``p_m / q_n = k`` exact; returns (p_1..p_m, q_1..q_n)."""
    c = np.zeros(m - 1 + n)
    for _ in range(10):  # Sanathanan-Koerner: solve P - y Q = 0 weighted by 1 / |Q_previous|
        qv = np.polyval(_poly(c, p0, m, k)[1][::-1], s)
        cols = [s ** i for i in range(1, m)] + [-y * s ** j for j in range(1, n)] + [k * s ** m - y * s ** n]
        w = 1 / np.abs(qv)
        c = np.linalg.lstsq(np.stack(cols, 1) * w[:, None], (y - p0) * w, rcond=None)[0]
    w = np.ones_like(s)
    for _ in range(40):  # Lawson: reweight by the error until it equi-ripples
        c = least_squares(lambda c: w * (_rat(c, s, p0, m, k) - y), c, method="lm", xtol=1e-15, ftol=1e-15).x
        e = np.abs(_rat(c, s, p0, m, k) - y)
        w = np.maximum(w * np.sqrt(e / e.max()), 1e-6)
        w /= w.max()
    p, q = _poly(c, p0, m, k)
    return p[1:], q[1:]


def fit_circle(s, y, a_zero, a_inf, deg):
    q = np.exp(-2 * s * s)
    # A = a_zero + (1 - q) (c0 + c1 q + ...), c0 = a_inf - a_zero fixed
    c0 = a_inf - a_zero
    mat = np.stack([(1 - q) * q ** i for i in range(1, deg)], 1)
    rhs = y - a_zero - (1 - q) * c0
    w = np.ones_like(q)
    for _ in range(300):
        c = np.linalg.lstsq(mat * np.sqrt(w)[:, None], rhs * np.sqrt(w), rcond=None)[0]
        e = np.abs(mat @ c - rhs)
        w = np.maximum(w * e / e.max(), 1e-12)
        w /= w.sum()
    return (c0, *c)


def rounded(c):
    return tuple(float(f"{x:.9g}") for x in c)


def main() -> None:
    s = fit_grid()
    a_zero = clamped_cosine(3)
    line = zonal(3, s, "line")
    circle = zonal(3, s, "circle")
    fits = []
    for l, (m, n) in enumerate(LINE_DEGREES):
        num, den = fit_line(s, line[:, l], a_zero[l], m, n, tail(l))
        roots = np.roots(np.concatenate([[1.0], den])[::-1])
        assert not np.any((np.abs(roots.imag) < 1e-9) & (roots.real >= 0)), f"band {l}: Q has a root on s >= 0"
        den = rounded(den)
        fits.append((rounded(num[:-1]) + rounded([tail(l) * den[-1]]), den))  # the tail exact after rounding
    circ = {l: rounded(fit_circle(s, circle[:, l], a_zero[l], 4.0 if l == 0 else 0.0, CIRCLE_DEGREE)) for l in (0, 2)}
    print("LINE = (")
    for num, den in fits:
        print(f"    ({num!r},\n     {den!r}),")
    print(")")
    print("CIRCLE = {")
    for l, c in circ.items():
        print(f"    {l}: {c!r},")
    print("}")
    measure(fits, circ)


def measure(line=None, circle=None) -> None:
    """Max abs error of the (given or shipped) coefficients, float64 and float32, on check_grid()."""
    if line is not None:
        ambient_fit.LINE, ambient_fit.CIRCLE = tuple(line), dict(circle)
        ambient_fit._COMPILED.clear()
    s = check_grid()
    for domain in ("line", "circle"):
        exact = zonal(3, s, domain)
        for dt in (np.float64, np.float32):
            got = ambient_fit.bands(s, domain, dt).astype(np.float64)
            err = np.abs(got - exact)
            lo = s <= 50
            print(f"{domain:6s} {np.dtype(dt).name}: max abs error per band, sigma in [0, 50]:",
                  " ".join(f"{e:.3g}" for e in err[lo].max(0)), "| beyond:", " ".join(f"{e:.3g}" for e in err[~lo].max(0)),
                  "| worst sigma:", " ".join(f"{s[lo][i]:.4g}" for i in err[lo].argmax(0)))


if __name__ == "__main__":
    main()

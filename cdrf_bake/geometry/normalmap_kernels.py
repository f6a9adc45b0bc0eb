"""Compiled per-sample loops of the normal map (cdrf_bake.geometry.normalmap), bit for bit its numpy.

Each loop does, per sample or texel, the arithmetic of the numpy code it replaces in the same order
(no fast-math, so no reassociation or fused multiply-add): the frame A + u Bu + v Bv per vector, the
row-wise dot product summed (x + z) + y as np.einsum sums three terms (numpy 2.4 here: measured,
and checked by the test), np.cross's products and
differences, Cramer's rule and the normalisations with the same guards.  tests/test_normalmap.py
compares them with the numpy functions byte for byte.  The loops release the GIL: the bake calls
them on chunks of samples from two threads.
"""

from __future__ import annotations

import math

import numpy as np

from cdrf_bake.core import jit

jit.prepare("the normal map")

from numba import njit  # noqa: E402


@njit(cache=True, nogil=True, inline="always")
def _dot3(a0, a1, a2, b0, b1, b2):
    return (a0 * b0 + a2 * b2) + a1 * b1  # np.einsum("...i,...i->...")'s order on rows of 3 (measured)


@njit(cache=True, nogil=True)
def tangent_coefficients(a, bu, bv, faces, u, v, vals, out):
    """out[i] = to_tangent_space(_unit(vals[i]), *Frames.at(faces[i], u[i], v[i])): (k, 3) float64.

    a, bu, bv: (m, 9) float64 affine frame maps (Frames); faces (k,) int64; u, v (k,) float64;
    vals (k, 3) float64 interpolated source normals."""
    x = np.empty(9)
    for i in range(len(faces)):
        f = faces[i]
        for c in range(9):
            x[c] = (a[f, c] + u[i] * bu[f, c]) + v[i] * bv[f, c]
        for s in range(0, 9, 3):  # N, T, B made unit
            ln = math.sqrt(_dot3(x[s], x[s + 1], x[s + 2], x[s], x[s + 1], x[s + 2]))
            if ln > 1e-300:
                x[s], x[s + 1], x[s + 2] = x[s] / ln, x[s + 1] / ln, x[s + 2] / ln
            else:
                x[s], x[s + 1], x[s + 2] = 0.0, 0.0, 0.0
        n0, n1, n2 = vals[i, 0], vals[i, 1], vals[i, 2]
        ln = math.sqrt(_dot3(n0, n1, n2, n0, n1, n2))
        if ln > 1e-300:
            n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
        else:
            n0, n1, n2 = 0.0, 0.0, 0.0
        m0, m1, m2 = x[0], x[1], x[2]     # the frame's N
        t0, t1, t2 = x[3], x[4], x[5]
        b0, b1, b2 = x[6], x[7], x[8]
        # Cramer's rule on the columns T, B, N (normalmap.to_tangent_space)
        q0, q1, q2 = b1 * m2 - b2 * m1, b2 * m0 - b0 * m2, b0 * m1 - b1 * m0        # B x N
        det = _dot3(t0, t1, t2, q0, q1, q2)
        c0 = _dot3(n0, n1, n2, q0, q1, q2)
        c1 = _dot3(t0, t1, t2, n1 * m2 - n2 * m1, n2 * m0 - n0 * m2, n0 * m1 - n1 * m0)  # T . (n x N)
        c2 = _dot3(t0, t1, t2, b1 * n2 - b2 * n1, b2 * n0 - b0 * n2, b0 * n1 - b1 * n0)  # T . (B x n)
        if abs(det) > 1e-9:
            c0, c1, c2 = c0 / det, c1 / det, c2 / det
        elif _dot3(n0, n1, n2, n0, n1, n2) > 0:
            c0, c1, c2 = 0.0, 0.0, 1.0
        else:
            c0, c1, c2 = 0.0, 0.0, 0.0
        ln = math.sqrt(_dot3(c0, c1, c2, c0, c1, c2))
        if ln > 1e-300:
            out[i, 0], out[i, 1], out[i, 2] = c0 / ln, c1 / ln, c2 / ln
        else:
            out[i, 0], out[i, 1], out[i, 2] = 0.0, 0.0, 0.0


@njit(cache=True, nogil=True)
def encode_rows(flat, out):
    """normalmap.encode on (k, 3) rows: float32 0.5 c / |c| + 0.5, (0.5, 0.5, 1) for zero rows."""
    for i in range(flat.shape[0]):
        x0, x1, x2 = np.float64(flat[i, 0]), np.float64(flat[i, 1]), np.float64(flat[i, 2])
        if not ((abs(x0) + abs(x1)) + abs(x2) > 0):
            x0, x1, x2 = 0.0, 0.0, 1.0
        else:
            ln = math.sqrt(_dot3(x0, x1, x2, x0, x1, x2))
            if ln > 1e-300:
                x0, x1, x2 = x0 / ln, x1 / ln, x2 / ln
            else:
                x0, x1, x2 = 0.0, 0.0, 0.0
        out[i, 0] = np.float32(0.5 * x0 + 0.5)
        out[i, 1] = np.float32(0.5 * x1 + 0.5)
        out[i, 2] = np.float32(0.5 * x2 + 0.5)

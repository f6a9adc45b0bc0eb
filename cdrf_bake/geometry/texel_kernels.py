"""Compiled per-sample loop of the bake's texel lookups (cdrf_bake.geometry.texels), bit for bit its numpy.

:func:`interpolate_into` is :func:`cdrf_bake.geometry.texels.interpolate` fused into one pass: per
sample and channel ((v0 (1 - b1 - b2)) + v1 b1) + v2 b2 in float64, the float32 barycentrics widened
first, in the numpy code's order (no fast-math: no reassociation, no fused multiply-add), instead of
a dozen whole-array passes.  It releases the GIL: the bake calls it on chunks of samples from two
threads.  tests/test_texels_bands.py compares it with the numpy byte for byte.
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.core import jit

jit.prepare("the bake")

from numba import njit  # noqa: E402


@njit(cache=True, nogil=True)
def interpolate_into(values, faces, face, bary, out):
    """out (k, S) float64 = values (n, S) at barycentrics (1 - b1 - b2, b1, b2) of faces[face];
    faces (m, 3) int64, face (k,) int32, bary (k, 2) float32."""
    for i in range(len(face)):
        f = face[i]
        b1 = np.float64(bary[i, 0])
        b2 = np.float64(bary[i, 1])
        w0 = (1.0 - b1) - b2
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        for c in range(values.shape[1]):
            out[i, c] = (values[i0, c] * w0 + values[i1, c] * b1) + values[i2, c] * b2


@njit(cache=True, nogil=True)
def copy_rows(flat, dst, src):
    """flat[dst] = flat[src] for (n, S) rows; no row of ``dst`` is in ``src`` (padding.pad)."""
    for i in range(len(dst)):
        d, s = dst[i], src[i]
        for c in range(flat.shape[1]):
            flat[d, c] = flat[s, c]


@njit(cache=True, nogil=True)
def ray_starts(table, face_normal, faces, lin, h, w, cage, origin, direction):
    """The cage rays of samples ``lin`` (flat indices on an (h, w) grid of centres) on low-poly
    ``faces``: origin P + cage n and direction -n, float32 (k, 3) each, as
    transfer.LowTables.points and Source.rays compute them: u = (j + 0.5)/w, v = 1 - (i + 0.5)/h,
    P = (A + u Bu) + v Bv and n the same map of the normal made unit (|n|^2 summed (x + z) + y, as
    np.einsum sums it), the face's own normal where the interpolated one cancelled."""
    for k in range(len(faces)):
        f = faces[k]
        i = lin[k] // w
        u = (lin[k] - i * w + 0.5) / w
        v = 1.0 - (i + 0.5) / h
        n0 = (table[f, 9] + u * table[f, 12]) + v * table[f, 15]
        n1 = (table[f, 10] + u * table[f, 13]) + v * table[f, 16]
        n2 = (table[f, 11] + u * table[f, 14]) + v * table[f, 17]
        ln = np.sqrt((n0 * n0 + n2 * n2) + n1 * n1)
        if not ln > 0:
            ln = 1.0
        n0, n1, n2 = n0 / ln, n1 / ln, n2 / ln
        if not ((abs(n0) + abs(n1)) + abs(n2) > 0.5):
            n0, n1, n2 = face_normal[f, 0], face_normal[f, 1], face_normal[f, 2]
        p0 = (table[f, 0] + u * table[f, 3]) + v * table[f, 6]
        p1 = (table[f, 1] + u * table[f, 4]) + v * table[f, 7]
        p2 = (table[f, 2] + u * table[f, 5]) + v * table[f, 8]
        origin[k, 0] = np.float32(p0 + cage * n0)
        origin[k, 1] = np.float32(p1 + cage * n1)
        origin[k, 2] = np.float32(p2 + cage * n2)
        direction[k, 0] = np.float32(-n0)
        direction[k, 1] = np.float32(-n1)
        direction[k, 2] = np.float32(-n2)

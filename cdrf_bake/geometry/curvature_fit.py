"""The per-vertex fits of cdrf_bake.geometry.curvature, batched over a chunk of neighbourhoods.

* ``ring_fit``: the finest scale's height field ``z = sum c_ij x^i y^j`` (quadric or quartic) over a
  ring, read through the exact fundamental forms at the origin.
* ``ball_fit``: a world scale's implicit quadric ``F(x) = x^T A x + b.x + c`` fitted to the ball's
  points and normals, read as the level set ``F = 0`` at the centre's projection
  (``implicit_curvature``); exact on spheres, cylinders and planes.

Both weigh neighbours (valid, same side, vertex area for balls), can leave out neighbours across a
crease (``crease_weights``) and work in offsets divided by the neighbourhood size, so they are
scale-free.  Conventions as the driver's: metres, 1/m, outward normals, a sphere H = +1/r.
"""

from __future__ import annotations

import numpy as np

# Unknowns of the height-field fits by order (no constant: the vertex is on the surface).
UNKNOWNS = {2: 5, 4: 14}
# A fit needs this many times more points than unknowns to be trusted.
MIN_RATIO = 1.5
# Refit in the fitted-normal frame where |grad f|^2 exceeds this (start normal off by > 17 deg).
_REFIT_GRAD2 = 0.09
# Implicit quadric ball fit: 10 unknowns; weight of the normal term against the value term
# (offsets in ball radii; measured in docs/design/curvature-research.md).
_IMPLICIT_UNKNOWNS = 10
# Fewest points a ball fit is trusted with (the driver takes the finest value below it; a crease
# filter keeps at least this many).
MIN_BALL_POINTS = 12
_NORMAL_WEIGHT = 1.0
# Crease filter: the kept neighbours must spread over an area, not a line (second moment of the
# offsets, in neighbourhood radii squared).
_CREASE_SPREAD = 0.01
_CREASE_NONE, CREASE_FILTERED, CREASE_FEW, _CREASE_LINE = 0, 1, 2, 3

def _monomials(x: np.ndarray, y: np.ndarray, order: int) -> np.ndarray:
    """(m, K) offsets -> (m, q, K) design, columns fx, fy, fxx/2, fxy, fyy/2, [quartic terms].
    Built by multiplication (``**`` was half the run time)."""
    p = np.empty((x.shape[0], UNKNOWNS[order], x.shape[1]), x.dtype)
    xx, xy, yy = x * x, x * y, y * y
    p[:, 0], p[:, 1], p[:, 2], p[:, 3], p[:, 4] = x, y, xx, xy, yy
    if order == 4:
        p[:, 5], p[:, 6], p[:, 7], p[:, 8] = xx * x, xx * y, x * yy, yy * y
        p[:, 9], p[:, 10], p[:, 11], p[:, 12], p[:, 13] = xx * xx, xx * xy, xx * yy, xy * yy, yy * yy
    return p


def _tangents(n: np.ndarray):
    a = np.where(np.abs(n[:, :1]) < 0.6, np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]]))
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(n, t1)


def _shape(c: np.ndarray):
    """Height-field coefficients (m, q) -> H, k1, k2, |grad f|^2 at the origin (scaled units)."""
    fx, fy = c[:, 0], c[:, 1]
    fxx, fxy, fyy = 2 * c[:, 2], c[:, 3], 2 * c[:, 4]
    e, f, g = 1 + fx * fx, fx * fy, 1 + fy * fy
    w = np.sqrt(1 + fx * fx + fy * fy)
    l, m, n = fxx / w, fxy / w, fyy / w
    det = e * g - f * f  # = w^2 >= 1
    s00, s01 = (g * l - f * m) / det, (g * m - f * n) / det
    s10, s11 = (e * m - f * l) / det, (e * n - f * m) / det
    h = -0.5 * (s00 + s11)  # S = -I^-1 II: convex (surface bending away from n) positive
    k = s00 * s11 - s01 * s10
    d = np.sqrt(np.maximum(h * h - k, 0))
    return h, h + d, h - d, fx * fx + fy * fy


def _orient(start_n, ref_n):
    """Start normals checked against the neighbourhood's: a zero one replaced, a flipped one turned."""
    n = start_n.copy()
    weak = np.linalg.norm(n, axis=1) < 0.5  # zero area normal: take the neighbourhood's
    n[weak] = ref_n[weak]
    n[(n * ref_n).sum(1) < 0] *= -1  # fold-overs, duplicate flipped faces
    n[np.linalg.norm(n, axis=1) < 0.5] = (0.0, 0.0, 1.0)
    return n


def _crease_weights(w, nb_n, n, d, cos_crease, need):
    """w (m, K) without the neighbours across a crease (normal nb_n further than the crease angle
    from the centre's n), where at least `need` of them remain spread over an area, not along a
    line: the crease vertex itself keeps little more than the crease and keeps its unfiltered fit.
    d: the 3 scaled offset arrays (m, K).  Returns (w, state (m,) int8): _CREASE_NONE (nothing
    across a crease), CREASE_FILTERED, CREASE_FEW (spread but fewer than need: a fit with fewer
    unknowns could take them) or _CREASE_LINE (unfiltered: what remains is a line)."""
    keep = w * ((nb_n @ n[:, :, None].astype(np.float32))[..., 0] >= cos_crease)
    kept = (keep > 0).sum(1)
    s = keep.sum(1, dtype=np.float64)
    s[s == 0] = 1.0
    p = np.stack(d, -1).astype(np.float64)  # (m, K, 3)
    mean = np.einsum("mk,mki->mi", keep, p) / s[:, None]
    q = p - mean[:, None]
    cov = np.einsum("mk,mki,mkj->mij", keep, q, q) / s[:, None, None]
    area_like = np.linalg.eigvalsh(cov)[:, 1] >= _CREASE_SPREAD  # the middle of the three: ~0 on a line
    state = np.where(~((keep > 0) != (w > 0)).any(1), _CREASE_NONE,
                     np.where(~area_like, _CREASE_LINE, np.where(kept >= need, CREASE_FILTERED, CREASE_FEW)))
    return np.where((state == CREASE_FILTERED)[:, None], keep, w), state.astype(np.int8)


def ring_fit(coords, all_n, area, ids, idx, cnt, start_n, ref_n, order, crease_n=None, cos_crease=None, refit=True):
    """Height-field fit of one chunk of rings.  coords: 3 contiguous (nv,) float64 columns; ids (m,)
    centre vertices; all_n (nv, 3) float32 vertex normals; area unused (rings weigh points
    uniformly); idx (m, K) neighbour ids padded with the centre; cnt (m,) valid neighbours.
    Returns H, k1, k2 in 1/m, the fitted normals and the crease state of each fit."""
    m, kk = idx.shape
    valid = np.arange(kk)[None, :] < cnt[:, None]
    d = [(c[idx] - c[ids][:, None]).astype(np.float32) for c in coords]
    h = np.sqrt(((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) * valid).sum(1, dtype=np.float64)
                / np.maximum(cnt, 1))  # RMS ring radius
    h[~(h > 0)] = 1.0
    inv = (1.0 / h).astype(np.float32)[:, None]
    d = [dk * inv for dk in d]
    n = _orient(start_n, ref_n)
    t1, t2 = _tangents(n)
    frame = [a.astype(np.float32) for a in (t1, t2, n)]
    x, y, z = [d[0] * a[:, 0:1] + d[1] * a[:, 1:2] + d[2] * a[:, 2:3] for a in frame]
    w = valid.astype(np.float32)
    filtered = np.zeros(m, np.int8)
    if cos_crease is not None:
        w, filtered = _crease_weights(w, crease_n[idx], crease_n[ids], d, cos_crease,
                                      int(np.ceil(MIN_RATIO * UNKNOWNS[order])))
    phi = _monomials(x, y, order)
    pw = phi * w[:, None, :]
    a = (pw @ phi.transpose(0, 2, 1)).astype(np.float64)
    b = (pw @ z[:, :, None])[..., 0].astype(np.float64)
    q = a.shape[-1]
    a += 1e-9 * np.trace(a, axis1=1, axis2=2)[:, None, None] * np.eye(q) + 1e-300 * np.eye(q)
    c = np.linalg.solve(a, b[..., None])[..., 0]
    hh, k1, k2, g2 = _shape(c)
    nf = n - c[:, 0:1] * t1 - c[:, 1:2] * t2
    nf /= np.linalg.norm(nf, axis=1, keepdims=True)
    out = [hh / h, k1 / h, k2 / h, nf, filtered]
    redo = np.flatnonzero(g2 > _REFIT_GRAD2) if refit else ()
    if len(redo):
        sub = ring_fit(coords, all_n, area, ids[redo], idx[redo], cnt[redo], nf[redo], ref_n[redo], order,
                   crease_n, cos_crease, False)
        for o, s in zip(out, sub):
            o[redo] = s
    return out


def _implicit_value_design(x, y, z):
    """(m, K) scaled offsets -> (m, 10, K) design of the value of
    F = a0 x^2 + a1 y^2 + a2 z^2 + a3 xy + a4 xz + a5 yz + a6 x + a7 y + a8 z + a9."""
    return np.stack([x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, np.ones_like(x)], 1)


def _gradient_maps() -> np.ndarray:
    """(3, 10, 4): dF/dx_k = L_k @ (x, y, z, 1) for the coefficients of _implicit_value_design."""
    lk = np.zeros((3, 10, 4))
    for k, (sq, cross) in enumerate(((0, ((3, 1), (4, 2))), (1, ((3, 0), (5, 2))), (2, ((4, 0), (5, 1))))):
        lk[k, sq, k] = 2.0        # d(x_k^2) = 2 x_k
        for col, var in cross:    # d(x_k x_j) = x_j
            lk[k, col, var] = 1.0
        lk[k, 6 + k, 3] = 1.0     # d(x_k) = 1
    return lk


_GRAD = _gradient_maps()


def implicit_curvature(c: np.ndarray):
    """Quadric coefficients (m, 10) -> H, k1, k2 and the unit normal grad F / |grad F| of the level
    set F = 0 at the projection of the origin onto it (three Newton steps along grad F), in the
    units of the offsets; convex (surface bending away from grad F) positive."""
    m = len(c)
    hess = np.empty((m, 3, 3))
    hess[:, 0, 0], hess[:, 1, 1], hess[:, 2, 2] = 2 * c[:, 0], 2 * c[:, 1], 2 * c[:, 2]
    hess[:, 0, 1] = hess[:, 1, 0] = c[:, 3]
    hess[:, 0, 2] = hess[:, 2, 0] = c[:, 4]
    hess[:, 1, 2] = hess[:, 2, 1] = c[:, 5]
    g0, c0 = c[:, 6:9], c[:, 9]
    p = np.zeros((m, 3))
    for _ in range(3):
        hp = (hess @ p[..., None])[..., 0]
        g = hp + g0
        val = c0 + (g0 * p).sum(1) + 0.5 * (hp * p).sum(1)
        p -= (val / np.maximum((g * g).sum(1), 1e-300))[:, None] * g
    g = (hess @ p[..., None])[..., 0] + g0
    gn = np.linalg.norm(g, axis=1)
    # no gradient (a fit with no weight left, e.g. a tiny part's ball): no level set to read; NaN,
    # which the callers count as a failed fit and fill with the finest value
    none = ~(gn > 0)
    gn = np.where(none, 1.0, gn)
    nf = np.where(none[:, None], (0.0, 0.0, 1.0), g / gn[:, None])
    t1, t2 = _tangents(nf)
    ht1, ht2 = (hess @ t1[..., None])[..., 0], (hess @ t2[..., None])[..., 0]
    s11, s12, s22 = (t1 * ht1).sum(1) / gn, (t1 * ht2).sum(1) / gn, (t2 * ht2).sum(1) / gn
    h = np.where(none, np.nan, 0.5 * (s11 + s22))
    d = np.sqrt(0.25 * (s11 - s22) ** 2 + s12 * s12)
    return h, h + d, h - d, nf


def ball_fit(coords, all_n, area, ids, idx, cnt, start_n, ref_n, rho, crease_n=None, cos_crease=None):
    """Implicit quadric fit of one chunk of balls of radius rho (metres): F minimises
    sum_i w_i [F(p_i)^2 + _NORMAL_WEIGHT |grad F(p_i) - n_i|^2] over offsets in ball radii, w_i the
    vertex area of neighbours on the centre's side (a ball reaching the far side of a thin shell
    holds another surface).  Arguments as ring_fit's.  Returns H, k1, k2 in 1/m, the fitted normals
    and the crease state of each fit (_crease_weights)."""
    m, kk = idx.shape
    valid = np.arange(kk)[None, :] < cnt[:, None]
    inv = 1.0 / float(rho)
    d = [((c[idx] - c[ids][:, None]) * inv).astype(np.float32) for c in coords]
    n = _orient(start_n, ref_n)
    nb_n = all_n[idx]
    w = valid * area[idx] * ((nb_n @ n[:, :, None].astype(np.float32))[..., 0] > 0)
    filtered = np.zeros(m, np.int8)
    if cos_crease is not None:
        w, filtered = _crease_weights(w, crease_n[idx], crease_n[ids], d, cos_crease, MIN_BALL_POINTS)
    # value term: the design's Gram; normal term: the gradient is linear in (x, y, z, 1), so its
    # Gram and right-hand side come from the 4x4 and 4x3 weighted moments
    val = _implicit_value_design(*d)
    a = ((val * w[:, None, :]) @ val.transpose(0, 2, 1)).astype(np.float64)
    lin = np.stack([*d, np.ones_like(d[0])], 1)  # (m, 4, K)
    lw = lin * w[:, None, :]
    mom = (lw @ lin.transpose(0, 2, 1)).astype(np.float64)  # (m, 4, 4)
    rhs = (lw @ nb_n).astype(np.float64)                     # (m, 4, 3)
    b = np.zeros((m, _IMPLICIT_UNKNOWNS))
    for k, lk in enumerate(_GRAD):
        a += _NORMAL_WEIGHT * (lk @ mom @ lk.T)
        b += _NORMAL_WEIGHT * (rhs[:, :, k] @ lk.T)
    q = _IMPLICIT_UNKNOWNS
    a += 1e-9 * np.trace(a, axis1=1, axis2=2)[:, None, None] * np.eye(q) + 1e-300 * np.eye(q)
    c = np.linalg.solve(a, b[..., None])[..., 0]
    h, k1, k2, nf = implicit_curvature(c)
    return h * inv, k1 * inv, k2 * inv, nf, filtered



"""Per-corner MikkTSpace tangents of a triangle mesh with UVs: what glTF's TANGENT attribute holds.

A numpy implementation of Morten Mikkelsen's algorithm (mikktspace.c, "Simulation of Wrinkled
Surfaces Revisited", 2008), which is what Blender, Substance, Marmoset, xNormal and the glTF
sample viewer agree on; no maintained Python binding installs here (pymikktspace's sdist fails
under current Cython, PyPI has no other).  Measured against Blender 5.0.1's ``Mesh.calc_tangents``
(docs/design/normal-map-research.md; tests/test_tangents.py keeps a stored reference).

The algorithm, as mikktspace.c with its default angular threshold (180 degrees: no split by
tangent direction):

1. **Weld**: corners with equal position, normal and UV (exact float equality) are one vertex.
2. **Per face**: the UV derivative directions dP/du ("vOs") and dP/dv ("vOt"), unit; a face
   preserves orientation when its UV triangle is counter-clockwise (signed UV area > 0).  A face
   with zero UV area or a zero derivative has no direction of its own and joins any group.
3. **Groups**: at each welded vertex, the faces around it connected across edges (two welded
   vertices, opposite directions) whose orientations agree form one group; a UV seam or a mirror
   line therefore splits the tangent space.
4. **Per corner**: the group's face directions, each projected into the plane of the corner's
   normal and normalised, summed with weight = the face's corner angle (measured in that plane),
   normalised.  The sign w is +1 for an orientation-preserving face, -1 for a mirrored one.

Conventions (glTF 2.0, 3.7.2.1): the bitangent is B = w * cross(N, T); for UVs with origin at the
bottom left (cdrf_bake.core.mesh) and counter-clockwise faces, T = dP/du and B = dP/dv on an
unmirrored chart.  Lengths are whatever the positions are in (metres); T is unit and orthogonal
to the corner's normal.
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.core.errors import InputError

__all__ = ["mikktspace", "split_vertices", "vertex_tangents"]

_EPS = 1e-20  # mikktspace.c's NotZero: |x| > FLT_MIN; in float64 we use a tiny absolute bound


def mikktspace(vertices: np.ndarray, faces: np.ndarray, corner_normals: np.ndarray,
               corner_uv: np.ndarray) -> np.ndarray:
    """(m, 3, 4) float64 MikkTSpace tangent (xyz, unit) and bitangent sign w (+1 or -1) per corner.

    vertices (n, 3); faces (m, 3) int64 counter-clockwise; corner_normals (m, 3, 3) unit normals
    per corner (the normals the renderer interpolates); corner_uv (m, 3, 2), origin bottom left.
    A corner with no tangent direction of its own (all its faces degenerate in UV) takes that of a
    welded twin elsewhere, else any unit vector orthogonal to its normal (mikktspace.c's
    degenerate-triangle epilogue does the same).  Raises InputError for wrong shapes or NaN.
    """
    v, f, n, uv = _check(vertices, faces, corner_normals, corner_uv)
    if len(f) == 0:
        return np.zeros((0, 3, 4))
    p = v[f]                                               # (m, 3, 3) corner positions
    weld = _weld(p, n, uv)                                 # (m, 3) welded vertex per corner
    os_, orient, free = _face_directions(p, uv)
    group = _groups(weld, orient, free)                    # (m, 3) group label per corner
    t = _accumulate(p, n, os_, group)
    t = _fill_degenerate(t, n, weld)
    w = np.where(orient, 1.0, -1.0)
    return np.concatenate([t, np.repeat(w[:, None, None], 3, axis=1)], axis=2)


def _check(vertices, faces, corner_normals, corner_uv):
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    m = len(f)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"tangents: vertices must be (n, 3) and faces (m, 3) (got {v.shape}, {f.shape})")
    if m and (f.min() < 0 or f.max() >= len(v)):
        raise InputError("tangents: a face refers to a vertex that does not exist")
    n = np.asarray(corner_normals, np.float64)
    uv = np.asarray(corner_uv, np.float64)
    if n.shape != (m, 3, 3) or uv.shape != (m, 3, 2):
        raise InputError(f"tangents: corner normals must be (m, 3, 3) and UVs (m, 3, 2) for m = {m} faces "
                         f"(got {n.shape}, {uv.shape})")
    if not (np.isfinite(v).all() and np.isfinite(n).all() and np.isfinite(uv).all()):
        raise InputError("tangents: positions, normals or UVs contain NaN or infinite values")
    return v, f, n, uv


def _weld(p, n, uv) -> np.ndarray:
    """(m, 3) int64: corners with bit-equal position, normal and UV share an index."""
    rows = np.concatenate([p, n, uv], axis=2).reshape(-1, 8)
    # np.unique(rows, axis=0, return_inverse=True)'s labels (the rank of each distinct row in
    # lexicographic order, values compared as floats), by a lexsort: 0.5 s -> 0.02 s on 60k corners
    order = np.lexsort(rows.T[::-1])
    s = rows[order]
    inv = np.empty(len(rows), np.int64)
    inv[order] = np.cumsum(np.r_[True, (s[1:] != s[:-1]).any(axis=1)]) - 1
    return inv.reshape(-1, 3)


def _face_directions(p, uv):
    """Unit dP/du per face (m, 3) (zero where undefined), orientation (m,) bool, free (m,) bool:
    the face has no direction (zero UV area or a zero derivative) and joins any group."""
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    t21, t31 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area = t21[:, 0] * t31[:, 1] - t21[:, 1] * t31[:, 0]  # twice the signed UV area
    vos = t31[:, 1:2] * d1 - t21[:, 1:2] * d2             # eq. 18: area * dP/du
    vot = -t31[:, 0:1] * d1 + t21[:, 0:1] * d2            # eq. 19: area * dP/dv
    orient = area > 0
    los, lot = np.linalg.norm(vos, axis=1), np.linalg.norm(vot, axis=1)
    sign = np.where(orient, 1.0, -1.0)
    ok = np.abs(area) > _EPS
    good_s = ok & (los > _EPS)
    os_ = np.where(good_s[:, None], vos * (sign / np.where(good_s, los, 1.0))[:, None], 0.0)
    free = ~(ok & (los > _EPS) & (lot > _EPS))
    return os_, orient, free


def _groups(weld, orient, free) -> np.ndarray:
    """(m, 3) int64 group per corner: connected fans around each welded vertex (module docstring, 3)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(weld)
    a = weld.reshape(-1)
    b = np.roll(weld, -1, axis=1).reshape(-1)         # half-edge c: corner c -> next corner
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((a > b, hi, lo))               # per undirected edge: a < b first
    key = lo[order] * (a.max() + 1 if len(a) else 1) + hi[order]
    # an edge is shared by exactly two half-edges of opposite direction (manifold, consistent)
    start = np.r_[True, key[1:] != key[:-1]]
    count = np.diff(np.r_[np.flatnonzero(start), len(key)])
    first = np.flatnonzero(start)[count == 2]
    h0, h1 = order[first], order[first + 1]
    pair = (a[h0] == b[h1]) & (b[h0] == a[h1]) & (a[h0] != b[h0])
    h0, h1 = h0[pair], h1[pair]
    f0, f1 = h0 // 3, h1 // 3
    agree = (orient[f0] == orient[f1]) | free[f0] | free[f1]
    h0, h1, f0, f1 = h0[agree], h1[agree], f0[agree], f1[agree]
    # half-edge h0 = (x -> y) in face f0 and h1 = (y -> x) in f1: corner x of f0 ~ corner x of f1, same for y
    nxt0, nxt1 = f0 * 3 + (h0 % 3 + 1) % 3, f1 * 3 + (h1 % 3 + 1) % 3
    i = np.r_[h0, nxt0]
    j = np.r_[nxt1, h1]
    g = coo_matrix((np.ones(len(i)), (i, j)), shape=(3 * m, 3 * m))
    _, label = connected_components(g, directed=False)
    return label.reshape(-1, 3)


def _accumulate(p, n, os_, group) -> np.ndarray:
    """(m, 3, 3) unit tangent per corner: angle-weighted sum of its group's projected face directions."""
    m = len(p)
    t = np.empty((m, 3, 3))
    contrib = np.empty((m, 3, 3))
    for c in range(3):
        nc = n[:, c]
        d = _unit(os_ - (os_ * nc).sum(1, keepdims=True) * nc)
        e1 = _unit(_project(p[:, (c + 2) % 3] - p[:, c], nc))
        e2 = _unit(_project(p[:, (c + 1) % 3] - p[:, c], nc))
        angle = np.arccos(np.clip((e1 * e2).sum(1), -1.0, 1.0))
        contrib[:, c] = angle[:, None] * d
    lab = group.reshape(-1)
    flat = contrib.reshape(-1, 3)
    sums = np.stack([np.bincount(lab, flat[:, k], lab.max() + 1) for k in range(3)], 1)
    t = sums[lab].reshape(m, 3, 3)
    # every corner of a group shares one normal (welded), so the sum stays in its plane
    return _unit(t.reshape(-1, 3)).reshape(m, 3, 3)


def _fill_degenerate(t, n, weld) -> np.ndarray:
    """Corners whose tangent is zero take a welded twin's, else a unit vector orthogonal to n."""
    flat, nf, wf = t.reshape(-1, 3).copy(), n.reshape(-1, 3), weld.reshape(-1)
    zero = ~(np.abs(flat).sum(1) > 0)
    if not zero.any():
        return t
    good = np.flatnonzero(~zero)
    donor = np.full(wf.max() + 1, -1, np.int64)
    donor[wf[good][::-1]] = good[::-1]                # the first good corner of each welded vertex
    d = donor[wf[zero]]
    fill = np.where((d >= 0)[:, None], flat[np.maximum(d, 0)], _any_orthogonal(nf[zero]))
    flat[zero] = fill
    return flat.reshape(t.shape)


def _any_orthogonal(n: np.ndarray) -> np.ndarray:
    """A unit vector orthogonal to each row of n (the axis least aligned with it, projected)."""
    axis = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    return _unit(_project(axis, n))


def _project(x: np.ndarray, n: np.ndarray) -> np.ndarray:
    return x - (x * n).sum(1, keepdims=True) * n


def _unit(x: np.ndarray) -> np.ndarray:
    ln = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.where(ln > _EPS, x / np.where(ln > _EPS, ln, 1.0), 0.0)


def split_vertices(faces: np.ndarray, corner_tangents: np.ndarray, n_vertices: int,
                   tol_deg: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-vertex tangents for an attribute such as glTF's TANGENT: (index (k,) int64 the original
    vertex of each output vertex, faces (m, 3) into them, tangents (k, 4)).

    A vertex keeps its index (the first n_vertices outputs are the vertices themselves, each with
    its first corner's tangent); a corner whose tangent differs from its vertex's by more than
    ``tol_deg`` degrees or in sign gets a copy shared with that vertex's other corners that agree
    (a fan split by a mirror line, or two groups meeting at a vertex).  Vertices no face uses get
    (1, 0, 0, 1).  On the bunny's 20k-face asset 12 of 11 810 vertices split.
    """
    f = np.asarray(faces, np.int64)
    t = np.asarray(corner_tangents, np.float64).reshape(-1, 4)
    flat = f.reshape(-1).copy()
    first = np.full(n_vertices, -1, np.int64)
    first[flat[::-1]] = np.arange(len(flat))[::-1]
    out = np.tile([1.0, 0.0, 0.0, 1.0], (n_vertices, 1))
    used = first >= 0
    out[used] = t[first[used]]
    cos = np.cos(np.radians(tol_deg))

    def agree(a, b):
        return (a[..., :3] * b[..., :3]).sum(-1) >= cos and a[..., 3] == b[..., 3]

    apart = np.flatnonzero(((t[:, :3] * out[flat, :3]).sum(1) < cos) | (t[:, 3] != out[flat, 3]))
    extra, extra_t, copies = [], [], {}  # few corners: a Python loop is fine
    for c in apart:
        vtx = int(flat[c])
        for k in copies.setdefault(vtx, []):
            if agree(extra_t[k - n_vertices], t[c]):
                flat[c] = k
                break
        else:
            copies[vtx].append(n_vertices + len(extra))
            flat[c] = n_vertices + len(extra)
            extra.append(vtx)
            extra_t.append(t[c])
    index = np.r_[np.arange(n_vertices), np.asarray(extra, np.int64)]
    tangents = np.vstack([out, np.reshape(extra_t, (-1, 4))])
    return index, flat.reshape(-1, 3), tangents


def vertex_tangents(positions: np.ndarray, normals: np.ndarray, uv: np.ndarray, faces: np.ndarray,
                    weld_deg: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The TANGENT a glTF client computes for a mesh that lacks it (glTF 2.0, 3.7.2.1): MikkTSpace of the
    per-vertex ``positions`` (k, 3), unit ``normals`` (k, 3) and normal-texture ``uv`` (k, 2, origin
    bottom left) over ``faces`` (m, 3), split per vertex as split_vertices returns it: (index, faces,
    tangents).  cdrf_bake.io.gltf_read.load_asset takes it as its ``tangent_frame``.

    MikkTSpace welds corners by exact equality, so a tool that re-encodes normals per corner (Blender
    stores them in 16-bit per-corner frames: after its round trip the corners of one vertex differ by
    ~0.02 degrees) would split every vertex and give each corner its own face's tangent (measured on
    Spot: up to 31 degrees off).  Corners with bit-equal position and UV whose normals are within
    ``weld_deg`` degrees of the first such corner's are therefore given that corner's normal first: a
    file whose corners agree exactly (the bake's own) gets exactly MikkTSpace."""
    f = np.asarray(faces, np.int64)
    n = np.asarray(normals, np.float64)
    flat = f.reshape(-1)
    key = np.ascontiguousarray(np.c_[np.asarray(positions, np.float64)[flat], np.asarray(uv, np.float64)[flat]])
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    rep = flat[first[inverse.reshape(-1)]]
    close = (n[flat] * n[rep]).sum(-1) >= np.cos(np.radians(weld_deg))
    corner_normals = np.where(close[:, None], n[rep], n[flat]).reshape(-1, 3, 3)
    corner = mikktspace(positions, f, corner_normals, np.asarray(uv, np.float64)[f])
    return split_vertices(f, corner, len(positions))

"""UV checks and quality metrics of a corner UV map: coverage, overlaps, islands, flips, stretch.

:func:`check_uvs` decides whether a mesh's own UVs can be baked into (``--uv keep``) and measures
every atlas the unwrap stage returns; :func:`coverage` also finds the faces xatlas folded over
each other, which the unwrap re-packs.

Conventions: UVs per face corner (m, 3, 2), origin at the bottom left; texel (i, j) of the
resolution² grid (row i from the bottom here) has its centre at ((j + 0.5)/R, (i + 0.5)/R).
Coverage is decided at texel centres with exact integer edge functions (SUB_BITS sub-texel bits)
and a tie rule, so two triangles sharing an edge never both claim a texel: an overlap count is a
real overlap.  Stretch is Sander et al. 2001 (L2 and L-infinity over faces) measured on the input
positions in metres, normalised so that a map with uniform texel density scores 1.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.mesh import Mesh

MIN_RESOLUTION = 16     # the texture size's range, texels a side (the unwrap's and the bake's)
MAX_RESOLUTION = 16384  # largest texel grid a side, supersamples included (llvmpipe's texture limit)
SUB_BITS = 8            # sub-texel fixed-point bits of the coverage rasterizer


@dataclass(frozen=True)
class UVReport:
    """What :func:`check_uvs` measured on a mesh's corner UVs at a resolution² texel grid."""

    resolution: int
    faces: int
    islands: int              # connected across edges whose two corners share their UVs
    mirrored_islands: int     # area-weighted UV orientation opposite to the 3D winding
    flipped_faces: int        # faces whose UV orientation is against their island's
    degenerate_faces: int     # zero UV area (they receive no texel)
    out_of_range_faces: int   # a corner outside [0, 1]
    outside_texels: int       # texel centres covered beyond [0, 1]² (the grid continued)
    nonfinite_faces: int
    covered_texels: int       # texel centres inside at least one face
    overlap_texels: int       # texel centres inside two or more faces
    overlap_faces: int        # faces covering an overlap texel
    max_layers: int
    seconds: float

    @property
    def utilization(self) -> float:
        """Fraction of the resolution² texels covered."""
        return self.covered_texels / self.resolution ** 2

    def problems(self, overlap_tolerance: float = 1e-3, flipped_tolerance: float = 1e-3,
                 outside_tolerance: float = 1e-2) -> list[str]:
        """Why these UVs cannot be baked into (empty when they can), in words for a warning.

        overlap_tolerance: fraction of the covered texels allowed to be covered twice;
        outside_tolerance: to lie outside [0,1]² (a texture holds nothing there: clamped
        sampling reads the edge texel); flipped_tolerance: fraction of faces allowed flipped.
        """
        grid = f"{self.resolution}²"
        if self.nonfinite_faces:
            return [f"{self.nonfinite_faces} faces have NaN or infinite UVs"]
        if self.covered_texels == 0:
            return [f"the UVs cover no texel of {grid}"]
        out = []
        pct = lambda k: f"{100 * k / self.covered_texels:.2g} % of those covered"  # noqa: E731
        if self.outside_texels > outside_tolerance * self.covered_texels:
            out.append(f"{self.out_of_range_faces} faces reach outside the [0,1] UV square "
                       f"({self.outside_texels} texels of the {grid} grid continued, "
                       f"{pct(self.outside_texels)}, tolerance {100 * outside_tolerance:.2g} %)")
        if self.overlap_texels > overlap_tolerance * self.covered_texels:
            out.append(f"the UVs overlap on {self.overlap_texels} texels of {grid} "
                       f"({pct(self.overlap_texels)}, tolerance {100 * overlap_tolerance:.2g} %)")
        if self.flipped_faces > flipped_tolerance * self.faces:
            out.append(f"{self.flipped_faces} faces are flipped against their UV island "
                       f"({100 * self.flipped_faces / self.faces:.2g} %, tolerance "
                       f"{100 * flipped_tolerance:.2g} %)")
        return out

    def as_dict(self) -> dict:
        d = asdict(self)
        d["utilization"] = self.utilization
        return d


def check_uvs(mesh: Mesh, resolution: int, cover: tuple | None = None) -> UVReport:
    """Validity of ``mesh.corner_uv`` for baking into a resolution² texture (see UVReport).

    Exact at texel centres (integer edge functions, SUB_BITS sub-texel bits, a tie rule).
    cover: ``coverage_summary(mesh.corner_uv, resolution)`` when the caller has it (the unwrap).
    Raises InputError when the mesh has no corner UVs or the resolution is not an integer >= 1.
    """
    t0 = time.perf_counter()
    if mesh.corner_uv is None:
        raise InputError("check_uvs: the mesh has no UVs")
    if not (_is_int(resolution) and MIN_RESOLUTION <= resolution <= MAX_RESOLUTION):
        raise InputError(f"--texture-size must be an integer in [{MIN_RESOLUTION}, {MAX_RESOLUTION}] (got {resolution!r})")
    uv = np.asarray(mesh.corner_uv, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    finite = np.isfinite(uv).all(axis=(1, 2))
    a2 = np.where(finite, _signed_area2(np.where(finite[:, None, None], uv, 0.0)), 0.0)
    covered, twice, layers, over, outside = coverage_summary(uv, resolution) if cover is None else cover
    n_isl, label = uv_islands(faces, uv)
    island_sign = np.sign(np.bincount(label, weights=a2, minlength=n_isl))
    flipped = (np.sign(a2) != island_sign[label]) & (a2 != 0)
    return UVReport(
        resolution=int(resolution), faces=len(faces), islands=int(n_isl),
        mirrored_islands=int((island_sign < 0).sum()), flipped_faces=int(flipped.sum()),
        degenerate_faces=int((finite & (a2 == 0)).sum()),
        out_of_range_faces=int((finite & ((uv < 0) | (uv > 1)).any(axis=(1, 2))).sum()),
        outside_texels=int(outside), nonfinite_faces=int((~finite).sum()),
        covered_texels=int(covered), overlap_texels=int(twice), overlap_faces=int(over.sum()),
        max_layers=int(layers), seconds=time.perf_counter() - t0)


def coverage(corner_uv: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Texel-centre coverage of UV triangles on an n x n grid over [0, 1]².

    corner_uv: (m, 3, 2).  Returns counts (n * n,) int32 (row-major from the bottom row) and
    over (m,) bool: faces that cover a texel another face covers too, and outside: texel centres
    of the same grid continued beyond [0, 1]² that faces cover there.  Orientation does not
    matter; zero-area and non-finite faces cover nothing.  Each triangle is cut into one span per
    texel row, its ends solved exactly from the integer edge functions; spans are summed with a
    difference image, so the cost is rows + n², not covered texels.
    """
    m = len(corner_uv)
    tri, py, x0, x1, outside = _spans(corner_uv, n)
    row = py * (n + 1)  # span starts +1, ends -1 in a difference image (bincount: np.add.at is 10x slower)
    diff = np.bincount(row + x0, minlength=n * (n + 1)).astype(np.int32)
    diff -= np.bincount(row + x1 + 1, minlength=n * (n + 1)).astype(np.int32)
    counts = np.cumsum(diff.reshape(n, n + 1), axis=1, dtype=np.int32)[:, :n]
    del diff
    twice = np.zeros((n, n + 1), np.int32)  # twice[y, j]: texels covered twice in row y before j
    np.cumsum(counts > 1, axis=1, dtype=np.int32, out=twice[:, 1:])
    over = np.zeros(m, bool)
    over[tri[twice[py, x1 + 1] > twice[py, x0]]] = True
    return counts.reshape(-1), over, outside


def overlapping(corner_uv: np.ndarray, n: int) -> np.ndarray:
    """(m,) bool: the faces that cover a texel centre of the n x n grid another face covers too.

    The same as ``coverage(corner_uv, n)[1]`` without the n² image: the faces' spans (one per face
    and texel row, the same exact spans) are sorted by row and start, and a span overlaps another
    when it starts at or before the furthest end of the spans before it in its row, or the next
    span of its row starts at or before its end.  Cost: the number of spans, for fine grids.
    """
    return _overlaps(*_spans(corner_uv, n)[:4], len(corner_uv))


def coverage_summary(corner_uv: np.ndarray, n: int) -> tuple[int, int, int, np.ndarray, int]:
    """What :func:`check_uvs` needs of :func:`coverage`: (covered texels, texels covered twice or
    more, the most layers, over (m,) bool, outside), from the spans alone when no two overlap
    (then covered is their total length), from the n² image otherwise."""
    tri, py, x0, x1, outside = _spans(corner_uv, n)
    over = _overlaps(tri, py, x0, x1, len(corner_uv))
    if not over.any():
        return int((x1 - x0 + 1).sum()), 0, int(len(tri) > 0), over, outside
    counts, over, outside = coverage(corner_uv, n)
    return int((counts > 0).sum()), int((counts > 1).sum()), int(counts.max()), over, outside


def _overlaps(tri, py, x0, x1, m: int) -> np.ndarray:
    """(m,) bool: faces with a span (as :func:`_spans` returns them) that overlaps another's."""
    over = np.zeros(m, bool)
    if len(tri) < 2:
        return over
    order = np.lexsort((x0, py))
    tri, py, x0, x1 = tri[order], py[order], x0[order], x1[order]
    w = int(x1.max()) + 2  # rows apart in one key, so one running maximum restarts at every row
    reach = np.maximum.accumulate(py * w + x1)  # furthest end so far, this row's if any
    hit = np.zeros(len(tri), bool)
    hit[1:] = reach[:-1] >= py[1:] * w + x0[1:]          # an earlier span reaches this start
    hit[:-1] |= (py[1:] == py[:-1]) & (x0[1:] <= x1[:-1])  # the next span starts within this one
    over[tri[hit]] = True
    return over


def _spans(corner_uv: np.ndarray, n: int):
    """Per face and texel row of the n x n grid, the covered texel centres: (face, row, first,
    last) int64 arrays of the spans inside [0, 1]², and how many centres faces cover outside it."""
    S = 1 << SUB_BITS
    half = S // 2
    uv = np.asarray(corner_uv, np.float64)
    m = len(uv)
    finite = np.isfinite(uv).all(axis=(1, 2))
    P = np.rint(np.clip(np.where(finite[:, None, None], uv, 0.0), -1.0, 2.0) * (n * S)).astype(np.int64)
    a2 = _signed_area2(P)
    neg = a2 < 0
    P[neg, 1], P[neg, 2] = P[neg, 2].copy(), P[neg, 1].copy()  # every triangle counter-clockwise
    lo, hi = P.min(axis=1), P.max(axis=1)
    i0 = -((half - lo) // S)                                     # first centre >= lo
    i1 = (hi - half) // S                                        # last centre <= hi
    rows = np.where(finite & (a2 != 0) & (i1[:, 0] >= i0[:, 0]), np.maximum(i1[:, 1] - i0[:, 1] + 1, 0), 0)
    tri = np.repeat(np.arange(m), rows)
    py = i0[tri, 1] + np.arange(len(tri)) - np.repeat(np.cumsum(rows) - rows, rows)
    cy = py * S + half
    x0, x1 = i0[tri, 0], i1[tri, 0]
    empty = np.zeros(len(tri), bool)
    for k in range(3):  # inside: e_k(px) = A px + B >= 1 - tie for each edge (integers)
        ax, ay = P[tri, k, 0], P[tri, k, 1]
        dx, dy = P[tri, (k + 1) % 3, 0] - ax, P[tri, (k + 1) % 3, 1] - ay
        tie = (dy < 0) | ((dy == 0) & (dx > 0))  # exactly one of a->b, b->a owns a centre on it
        A = -dy * S
        C = 1 - tie - (dx * (cy - ay) - dy * (half - ax))  # A px >= C
        safe = np.where(A == 0, 1, A)
        x0 = np.where(A > 0, np.maximum(x0, -((-C) // safe)), x0)
        x1 = np.where(A < 0, np.minimum(x1, C // safe), x1)
        empty |= (A == 0) & (C > 0)
    keep = ~empty & (x1 >= x0)
    total = int((x1 - x0 + 1)[keep].sum())
    x0, x1 = np.maximum(x0, 0), np.minimum(x1, n - 1)  # the part inside the unit square
    keep &= (x1 >= x0) & (py >= 0) & (py < n)
    tri, py, x0, x1 = tri[keep], py[keep], x0[keep], x1[keep]
    return tri, py, x0, x1, total - int((x1 - x0 + 1).sum())


def uv_islands(faces: np.ndarray, corner_uv: np.ndarray) -> tuple[int, np.ndarray]:
    """UV islands: faces connected across edges whose two corners carry the same vertex and UV.

    Returns (count, label (m,) int).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, np.int64)
    m = len(f)
    key = np.column_stack([f.reshape(-1).astype(np.float64),
                           np.asarray(corner_uv, np.float64).reshape(-1, 2)])
    _, cid = np.unique(key, axis=0, return_inverse=True)
    a, b = edge_face_pairs(cid.reshape(m, 3))
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(m, m))
    return connected_components(graph, directed=False)


def stretch(vertices: np.ndarray, faces: np.ndarray, corner_uv: np.ndarray) -> tuple[float, float]:
    """Sander et al. 2001 stretch (L2, L-infinity) of a corner UV map; 1 is a uniform density.

    The map is scaled so that total UV area equals total surface area first, so the units of
    positions and UVs do not matter.  Faces of zero UV or zero 3D area are left out.
    """
    l2, linf, a3 = face_stretch(vertices, faces, corner_uv)
    ok = np.isfinite(l2)
    if not ok.any():
        return math.inf, math.inf
    return (math.sqrt(float((l2[ok] ** 2 * a3[ok]).sum() / a3[ok].sum())), float(linf[ok].max()))


def face_stretch(vertices: np.ndarray, faces: np.ndarray,
                 corner_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per face Sander L2 and L-infinity stretch (m,) and 3D areas (m,), normalised as :func:`stretch`.

    L-infinity is the larger singular value of the map from UV to the surface: 4 means a direction
    of that face gets a quarter of the mean texel density.  Faces of zero UV or 3D area get NaN.
    """
    q = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]
    uv = np.asarray(corner_uv, np.float64)
    s, t = uv[..., 0], uv[..., 1]
    A = 0.5 * _signed_area2(uv)
    a3 = 0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1)
    ok = (A != 0) & (a3 > 0) & np.isfinite(A)
    l2, linf = np.full(len(uv), np.nan), np.full(len(uv), np.nan)
    if not ok.any():
        return l2, linf, a3
    q, s, t, A = q[ok], s[ok], t[ok], A[ok]
    Ss = (q[:, 0] * (t[:, 1] - t[:, 2])[:, None] + q[:, 1] * (t[:, 2] - t[:, 0])[:, None]
          + q[:, 2] * (t[:, 0] - t[:, 1])[:, None]) / (2 * A)[:, None]
    St = (q[:, 0] * (s[:, 2] - s[:, 1])[:, None] + q[:, 1] * (s[:, 0] - s[:, 2])[:, None]
          + q[:, 2] * (s[:, 1] - s[:, 0])[:, None]) / (2 * A)[:, None]
    a, b, c = (Ss * Ss).sum(1), (Ss * St).sum(1), (St * St).sum(1)
    big = np.sqrt(np.maximum((a + c + np.sqrt(np.maximum((a - c) ** 2 + 4 * b * b, 0))) / 2, 0))
    norm = math.sqrt(np.abs(A).sum() / a3[ok].sum())  # uv length per surface length overall
    l2[ok], linf[ok] = np.sqrt((a + c) / 2) * norm, big * norm
    return l2, linf, a3


def seam_length(vertices: np.ndarray, faces: np.ndarray, corner_uv: np.ndarray) -> float:
    """Total 3D length of the edges cut in UV: shared by two faces whose corners there differ in UV.

    vertices (n, 3), faces (m, 3), corner_uv (m, 3, 2).  Each pair of faces consecutive around an
    edge (as :func:`edge_face_pairs` pairs them) counts once; mesh boundary edges are not seams.
    """
    f = np.asarray(faces, np.int64)
    uv = np.asarray(corner_uv, np.float64)
    k, fid = np.repeat(np.arange(3), len(f)), np.tile(np.arange(len(f)), 3)  # half-edge: corner, face
    a, b = f[fid, k], f[fid, (k + 1) % 3]
    ua, ub = uv[fid, k], uv[fid, (k + 1) % 3]
    swap = a > b  # every half-edge from its smaller vertex to its larger
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    ua, ub = np.where(swap[:, None], ub, ua), np.where(swap[:, None], ua, ub)
    order = np.lexsort((fid, b, a))
    a, b, ua, ub = a[order], b[order], ua[order], ub[order]
    pair = (a[1:] == a[:-1]) & (b[1:] == b[:-1])
    cut = pair & ((ua[1:] != ua[:-1]).any(axis=1) | (ub[1:] != ub[:-1]).any(axis=1))
    v = np.asarray(vertices, np.float64)
    return float(np.linalg.norm(v[a[1:][cut]] - v[b[1:][cut]], axis=1).sum())


def _signed_area2(uv: np.ndarray) -> np.ndarray:
    """Twice the signed area of (m, 3, 2) triangles, positive counter-clockwise."""
    a, b, c = uv[:, 0], uv[:, 1], uv[:, 2]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])


def edge_face_pairs(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of faces (a, b) that are consecutive around a shared undirected edge."""
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    fid = np.tile(np.arange(len(f)), 3)
    key = e[:, 0] * (int(f.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    ks, fs = key[order], fid[order]
    same = ks[1:] == ks[:-1]
    return fs[:-1][same], fs[1:][same]


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


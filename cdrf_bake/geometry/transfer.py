"""The bake's source lookup (phase 2 of :func:`cdrf_bake.geometry.bake.bake`): a point and smooth
normal on the low poly, then the source values found from there.

``"ray"`` casts from P + cage·n along −n over 2·cage (embree, two threads; the first hit is the
outermost source surface inside the cage), the closest source point where it misses (exact: a few
misses are tested against the faces whose bounding spheres can be nearer than the nearest face
centroid, more build libigl's AABB tree); ``"closest"`` takes the closest point (libigl AABB).
Values are interpolated linearly over the source triangle found.  Rays beat closest points where
the low poly is far from the source (docs/design/bake-research.md, a bumpy sphere under a smooth
cage: p95 error 0.005 vs 0.43 of std(H)).

The default cage is CAGE_FACTOR × the largest distance from the low mesh's vertices and face
centroids to the source (measured with libigl's AABB tree), at least MIN_CAGE_REL × the low
mesh's bounding-box diagonal.  Lengths in metres; the source is centred on its bounding-box
centre for the queries (embree is float32).  Deterministic: chunks run on two threads but write
disjoint rows, and misses are gathered in sample order.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.core.threads import threads
from cdrf_bake.geometry.accel import PINNED, SCENES_LOCK, shared_scene, shared_tree, triangles_digest
from cdrf_bake.geometry.repair import crease_normals, vertex_normals
from cdrf_bake.geometry.raster import centres

TRANSFERS = ("ray", "closest")
NORMALS = ("input", "fitted")  # the asset's normals: the input's own where given, or the source's fitted ones
CREASE_ANGLE = float(np.radians(44.0))  # default crease angle, radians: docs/bake.md "Creases" (measured on the corpus)
CAGE_FACTOR = 2.0         # default cage: this times the largest low -> source distance measured
MIN_CAGE_REL = 1e-4       # ... and at least this fraction of the low mesh's bbox diagonal
BRUTE_FORCE_PAIRS = 3_000_000  # misses x source faces below which no AABB tree is built
_CHUNK = 1 << 13          # samples per transfer chunk (cache-sized gathers, two threads)
_THREADS = 2


def transfer_to_points(points: np.ndarray, normals: np.ndarray | None, source: Mesh, values: np.ndarray,
                       cage: float | None = None, transfer: str = "ray") -> np.ndarray:
    """The bake's source lookup for arbitrary points, e.g. the low poly's (UV-split) vertices.

    points (p, 3) metres; normals (p, 3) unit outward normals (needed by "ray"); values as in
    :func:`cdrf_bake.geometry.bake.bake`.  cage: metres, default CAGE_FACTOR × the largest closest-point distance of the
    points (at least MIN_CAGE_REL × the source's bbox diagonal).  Returns (p, S) float64.
    """
    if transfer not in TRANSFERS:
        raise InputError(f"--transfer must be one of {', '.join(TRANSFERS)} (got {transfer!r})")
    check_mesh(source, "source")
    values = check_values(values, len(source.vertices))
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if not np.isfinite(pts).all():
        raise InputError("transfer points must be finite")
    src = Source(source, values)
    p = pts - src.origin
    if transfer == "closest" or len(p) == 0:
        return src.interpolate(*src.closest(p)) if len(p) else np.zeros((0, values.shape[1]))
    if normals is None:
        raise InputError("ray transfer needs a normal per point")
    nrm = _unit(np.nan_to_num(np.asarray(normals, np.float64)).reshape(-1, 3))
    if len(nrm) != len(p):
        raise InputError(f"ray transfer needs one normal per point ({len(nrm)} normals, {len(p)} points)")
    if cage is None:
        _, _, d = src.closest(p, with_distance=True)
        cage = max(CAGE_FACTOR * float(d.max()), MIN_CAGE_REL * source.bbox_diagonal)
    cage = check_cage(cage)
    i, b = src.rays(p, nrm, cage)
    miss = i < 0
    if miss.any():
        i[miss], b[miss] = src.closest(p[miss])
    return src.interpolate(i, b)


# --- inputs (shared with bake) ------------------------------------------------

def check_mesh(m: Mesh, what: str) -> None:
    """InputError unless ``m`` has faces and finite vertices."""
    if len(m.faces) == 0 or len(m.vertices) == 0:
        raise InputError(f"bake: the {what} mesh has no faces")
    if not np.isfinite(m.vertices).all():
        raise InputError(f"bake: the {what} mesh has non-finite vertex coordinates")


def check_values(values, n: int) -> np.ndarray:
    """Per-vertex values as a contiguous (n, S) float64 array; InputError for a wrong shape or NaN."""
    a = np.asarray(values, np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] != n or a.shape[1] < 1:
        raise InputError(f"bake: values must be (n_source_vertices, S) = ({n}, S) "
                         f"(got shape {np.shape(values)})")
    if not np.isfinite(a).all():
        raise InputError(f"bake: {int((~np.isfinite(a)).sum())} source values are NaN or infinite")
    return np.ascontiguousarray(a)


def check_cage(cage) -> float:
    """The cage half-width as a float, metres; InputError unless it is a positive finite number."""
    real = isinstance(cage, (int, float, np.integer, np.floating)) and not isinstance(cage, bool)
    c = float(cage) if real else np.nan
    if not (np.isfinite(c) and c > 0):
        raise InputError(f"--cage must be a positive length in metres (got {cage!r})")
    return c


# --- the low poly and the source ----------------------------------------------

def _unit(n: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero."""
    ln = np.sqrt(np.einsum("ij,ij->i", n, n))
    return n / np.where(ln > 0, ln, 1.0)[:, None]


class LowTables:
    """Per low-poly face, the affine maps from UV to position and to (unnormalised) smooth
    normal, x = A + u Bu + v Bv, as one (m, 18) row (centred on the source origin): a sample's
    point and normal come from a single gather.  Off the face (ring texels, and GL centres a
    hair outside) the same maps extrapolate the face's plane.  corner_normals: (m, 3, 3) normals
    to interpolate instead of the area-weighted vertex normals (None)."""

    def __init__(self, low: Mesh, corner_uv: np.ndarray, origin: np.ndarray, corner_normals=None):
        v = np.asarray(low.vertices, np.float64) - origin
        f = np.asarray(low.faces, np.int64)
        nrm = vertex_normals(Mesh(v, f))[f] if corner_normals is None else np.asarray(corner_normals, np.float64)
        uv0 = corner_uv[:, 0]
        du1, du2 = corner_uv[:, 1] - uv0, corner_uv[:, 2] - uv0
        det = du1[:, 0] * du2[:, 1] - du2[:, 0] * du1[:, 1]
        det = np.where(det != 0, det, np.inf)  # zero UV area: never rasterized; maps to corner 0
        # barycentric l1, l2 = inv @ (uv - uv0); their gradients in u and v:
        g1 = np.stack([du2[:, 1], -du2[:, 0]], 1) / det[:, None]
        g2 = np.stack([-du1[:, 1], du1[:, 0]], 1) / det[:, None]
        cols = []
        for x in (v[f], nrm):
            x0, e1, e2 = x[:, 0], x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
            bu = g1[:, :1] * e1 + g2[:, :1] * e2
            bv = g1[:, 1:] * e1 + g2[:, 1:] * e2
            cols += [x0 - uv0[:, :1] * bu - uv0[:, 1:] * bv, bu, bv]
        self.face_normal = _unit(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]))
        self.table = np.ascontiguousarray(np.hstack(cols))

    def points(self, faces: np.ndarray, u: np.ndarray, v: np.ndarray):
        """Point (k, 3) and unit normal (k, 3) at UV (u, v) on the planes of faces."""
        t = np.take(self.table, faces, axis=0)
        u, v = u[:, None], v[:, None]
        p = t[:, 0:3] + u * t[:, 3:6] + v * t[:, 6:9]
        n = _unit(t[:, 9:12] + u * t[:, 12:15] + v * t[:, 15:18])
        bad = ~(np.abs(n).sum(1) > 0.5)  # opposite normals cancelled: use the face's own
        if bad.any():
            n[bad] = np.take(self.face_normal, faces[bad], axis=0)
        return p, n


class Source:
    """The source mesh centred on its bbox centre (embree is float32), its values, and lazily
    built query structures: embree scene for rays, libigl AABB for closest points, and a per-face
    dual basis for barycentrics of closest points."""

    def __init__(self, source: Mesh, values: np.ndarray):
        self.origin = source.bounds.mean(0)
        self.V = np.ascontiguousarray(np.asarray(source.vertices, np.float64) - self.origin)
        self.F = np.ascontiguousarray(np.asarray(source.faces, np.int64))
        self.values = values
        self._scene = None
        self._tree = None
        self._frames = None
        self._spheres = None
        self._lock = threading.Lock()

    @property
    def scene(self):
        """The committed embree scene of the source's triangles: shared with every other Source of the
        same triangles while one of them is alive (:func:`shared_scene`)."""
        with self._lock:
            if self._scene is None:
                self._scene = shared_scene(self.V, self.F)
            return self._scene.scene

    def digest(self) -> bytes:
        """Digest of the centred triangles: Sources with equal digests find the same faces and
        barycentrics, whether the mesh is indexed or a triangle soup."""
        return triangles_digest(self.V, self.F)

    def _structures(self):
        """(libigl AABB tree, its V, its F, per-face [a0, g0, g1] dual basis): shared like the scene."""
        with self._lock:
            if self._tree is None:
                self._tree = shared_tree(self.V, self.F)
            t = self._tree
            return t.tree, t.V, t.F, t.frames

    def closest(self, p: np.ndarray, with_distance: bool = False):
        """Closest source point: (face (k,) int64, barycentrics (k, 3)[, distance (k,)]).

        A few points (ray misses: points x faces <= BRUTE_FORCE_PAIRS) are answered without
        building libigl's AABB tree, which costs about 0.14 s per 100k faces."""
        if self._tree is None and 0 < len(p) * len(self.F) <= BRUTE_FORCE_PAIRS:
            return self._closest_brute(p, with_distance)
        tree, V, F, frames = self._structures()
        d2, i, c = tree.squared_distance(V, F, np.ascontiguousarray(p))
        i = np.asarray(i, np.int64).ravel()
        t = np.take(frames, i, axis=0)
        q = c - t[:, 0:3]
        b = np.empty((len(i), 3))
        b[:, 1] = np.einsum("ij,ij->i", q, t[:, 3:6])
        b[:, 2] = np.einsum("ij,ij->i", q, t[:, 6:9])
        b[:, 0] = 1.0 - b[:, 1] - b[:, 2]
        np.clip(b, 0.0, None, out=b)
        s = b.sum(1, keepdims=True)
        b = np.where(s > 0, b / np.where(s > 0, s, 1.0), 1.0 / 3.0)
        return (i, b, np.sqrt(np.maximum(d2, 0.0)).ravel()) if with_distance else (i, b)

    def _closest_brute(self, p: np.ndarray, with_distance: bool):
        """Exact closest points for a few queries without a tree: a face can only be nearer than
        the nearest face centroid (itself a point on its face) if its bounding sphere about its
        centroid reaches that far; only those candidates get the exact point-triangle test."""
        with self._lock:
            if self._spheres is None:
                tri = self.V[self.F]
                cen = tri.mean(1)
                self._spheres = cen, np.sqrt(((tri - cen[:, None]) ** 2).sum(2)).max(1)
        cen, radius = self._spheres
        out_i = np.empty(len(p), np.int64)
        out_b = np.empty((len(p), 3))
        out_d = np.empty(len(p))
        for k, q in enumerate(p):  # a few points (ray misses)
            dc = np.sqrt(_dot(cen - q, cen - q))
            cand = np.flatnonzero(dc - radius <= dc.min())
            b, d = _closest_on_triangles(np.broadcast_to(q, (len(cand), 3)), self.V[self.F[cand]])
            j = int(np.argmin(d))
            out_i[k], out_b[k], out_d[k] = cand[j], b[j], d[j]
        return (out_i, out_b, out_d) if with_distance else (out_i, out_b)

    def rays(self, p: np.ndarray, n: np.ndarray, cage: float):
        """First hit of the rays from p + cage n along -n within 2 cage: (face or -1, barycentrics)."""
        i, u, v = self.cast(np.asarray(p + cage * n, np.float32), np.asarray(-n, np.float32), cage)
        b = np.empty((len(p), 3))
        b[:, 1] = u
        b[:, 2] = v
        b[:, 0] = 1.0 - b[:, 1] - b[:, 2]
        return i, b

    def cast(self, origin: np.ndarray, direction: np.ndarray, cage: float):
        """First hit of the float32 rays (origin, direction) (k, 3) within 2 cage: (face or -1 (k,) int64,
        barycentrics 1 and 2 as embree returns them, float32)."""
        out = self.scene.run(origin, direction, dists=np.full(len(origin), 2 * cage, np.float32), output=1)
        return np.asarray(out["primID"], np.int64), out["u"], out["v"]

    def interpolate(self, i: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(k, S) values at barycentrics b of source faces i."""
        f = np.take(self.F, i, axis=0)
        out = np.take(self.values, f[:, 0], axis=0) * b[:, 0:1]
        out += np.take(self.values, f[:, 1], axis=0) * b[:, 1:2]
        out += np.take(self.values, f[:, 2], axis=0) * b[:, 2:3]
        return out

    def default_cage(self, low: Mesh) -> float:
        """CAGE_FACTOR × the largest distance of low's vertices and face centroids to the source."""
        v = np.asarray(low.vertices, np.float64) - self.origin
        q = np.vstack([v, v[low.faces].mean(1)])
        _, _, d = self.closest(q, with_distance=True)
        return max(CAGE_FACTOR * float(d.max()), MIN_CAGE_REL * low.bbox_diagonal)


@contextmanager
def pinned(mesh: Mesh):
    """While inside, the embree scene and AABB tree of ``mesh``'s triangles (or of its soup's), once any
    Source builds them, are kept even when that Source is gone: the split low poly's vertex lookups
    (a temporary Source of the soup) and the bake's texels (its own Source) then build each once."""
    key = Source(mesh, np.zeros((0, 1))).digest()
    with SCENES_LOCK:
        PINNED.setdefault(key, [])
    try:
        yield
    finally:
        with SCENES_LOCK:
            PINNED.pop(key, None)


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of p (k, 3) on triangles tri (k, 3, 3): (barycentrics (k, 3), distances
    (k,)).  Ericson's region tests (Real-Time Collision Detection, 5.1.5), vectorized."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        out = np.stack([va / den, vb / den, vc / den], 1)  # inside the face
        regions = [  # lowest priority first: the vertex regions win
            ((va <= 0) & (d4 >= d3) & (d5 >= d6), _edge((d4 - d3) / ((d4 - d3) + (d5 - d6)), 1, 2)),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), _edge(d2 / (d2 - d6), 0, 2)),
            ((d6 >= 0) & (d5 <= d6), _edge(np.ones_like(d1), 0, 2)),
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), _edge(d1 / (d1 - d3), 0, 1)),
            ((d3 >= 0) & (d4 <= d3), _edge(np.ones_like(d1), 0, 1)),
            ((d1 <= 0) & (d2 <= 0), _edge(np.zeros_like(d1), 0, 1)),
        ]
    for cond, bary in regions:
        out = np.where(cond[:, None], bary, out)
    out = np.where(np.isfinite(out).all(1, keepdims=True), out, [1.0, 0.0, 0.0])  # degenerate face
    q = out[:, 0:1] * a + out[:, 1:2] * b + out[:, 2:3] * c
    return out, np.sqrt(_dot(p - q, p - q))


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)


def _edge(t: np.ndarray, j0: int, j1: int) -> np.ndarray:
    """Barycentrics (1 - t) at corner j0 and t at corner j1."""
    out = np.zeros((len(t), 3))
    out[:, j0] = 1.0 - t
    out[:, j1] = t
    return out


def hits(lowt: LowTables, src: Source, faces, lin, grid: tuple[int, int], transfer: str, cage: float,
         fallback: bool = True):
    """Where the samples (faces, flat indices ``lin`` on a ``grid`` (h, w) of sample centres,
    cdrf_bake.geometry.raster.centres) of the low poly land on the source: (source face (k,) int32,
    barycentrics 1 and 2 (k, 2) float32, ray hits, misses).  A ray that misses gets the closest point
    (fallback) or face -1.  Barycentrics are kept as embree returns them (float32: exact for ray hits;
    closest points are rounded to float32); barycentric 0 is 1 - b1 - b2 (:meth:`Source.interpolate_at`).
    The same as :func:`cast` over consecutive parts of the samples, then :func:`settle`."""
    k = len(faces)
    face = np.full(k, -1, np.int32)
    bary = np.zeros((k, 2), np.float32)
    missed: list = []
    cast(lowt, src, faces, lin, grid, transfer, cage, face, bary, 0, missed)
    return (face, bary, *settle(src, face, bary, missed, transfer, fallback))


def cast(lowt: LowTables, src: Source, faces, lin, grid: tuple[int, int], transfer: str, cage: float,
         face: np.ndarray, bary: np.ndarray, offset: int, missed: list) -> None:
    """The rays (or closest points) of samples number ``offset`` + [0, k) of a bake (:func:`hits`):
    their source face and barycentrics 1, 2 into ``face`` (k,) int32 and ``bary`` (k, 2) float32;
    each chunk's misses appended to ``missed`` as (sample numbers, points), for :func:`settle`."""
    k = len(faces)
    if k == 0:
        return
    if transfer == "ray":
        src.scene  # build before the threads start
    else:
        src._structures()

    from cdrf_bake.geometry.texel_kernels import ray_starts

    def run(s: slice):
        at, f = np.asarray(lin[s], np.int64), np.asarray(faces[s], np.int64)
        if transfer == "closest":
            p, _ = lowt.points(f, *centres(at, *grid))  # per chunk: 16 B a sample, never all at once
            i, b = src.closest(p)
            face[s], bary[s] = i, b[:, 1:]
            return
        o, d = np.empty((len(f), 3), np.float32), np.empty((len(f), 3), np.float32)
        ray_starts(lowt.table, lowt.face_normal, f, at, grid[0], grid[1], cage, o, d)  # LowTables.points, compiled
        i, bary[s, 0], bary[s, 1] = src.cast(o, d, cage)
        face[s] = i
        miss = np.flatnonzero(i < 0)
        if len(miss):  # their points, as LowTables.points computes them, for the closest-point fallback
            p, _ = lowt.points(f[miss], *centres(at[miss], *grid))
            missed.append((offset + s.start + miss, p))

    slices = [slice(a, min(a + _CHUNK, k)) for a in range(0, k, _CHUNK)]
    if len(slices) == 1:
        run(slices[0])
    else:
        with ThreadPoolExecutor(threads(_THREADS)) as ex:
            list(ex.map(run, slices))


def settle(src: Source, face: np.ndarray, bary: np.ndarray, missed: list, transfer: str,
           fallback: bool = True) -> tuple[int, int]:
    """(ray hits, misses) of the samples :func:`cast` filled into ``face`` and ``bary``; each miss gets
    its closest point (``fallback``: all misses at once, brute force when few, else one AABB tree) or
    face -1."""
    k = len(face)
    if not missed:
        return (k if transfer == "ray" else 0), 0
    missed.sort(key=lambda m: int(m[0][0]))  # threads finish in any order
    idx = np.concatenate([m[0] for m in missed])
    if fallback:
        i, b = src.closest(np.concatenate([m[1] for m in missed]))
        face[idx], bary[idx] = i, b[:, 1:]
    else:
        face[idx] = -1
        bary[idx] = 0.0
    return k - len(idx), len(idx)


def face_parts(positions: np.ndarray, faces: np.ndarray, source: Mesh, source_parts: np.ndarray) -> np.ndarray:
    """(m,) int64 the part of each low-poly face: that of the source face closest to its centroid
    (exact where the low poly is the source; a simplified face spanning two parts takes one)."""
    src = Source(source, np.zeros((len(source.vertices), 1)))
    face, _ = src.closest(positions[faces].mean(1) - src.origin)
    return np.asarray(source_parts, np.int64)[face]


def low_poly_vertices(low: Mesh, source: Mesh, values: np.ndarray, source_normals: np.ndarray, cage: float,
                      transfer: str = "ray", normals: str = "input", corner_label: str = "input",
                      crease_deg: float = 0.0) -> dict:
    """The split low poly's vertices with the source's curvature ``values`` (n, S) and normals looked up
    like the texels: {"positions", "normals", "uv", "faces", "curvature", "uv_material", "material_uv",
    "normals_from"}.

    Vertices are split on both UV sets (cdrf_bake.io.meshfile.split_uv_sets): "uv" is the
    curvature's, "uv_material" (k, 2) the input's own UVs, or None when they are "uv" itself or
    absent; "material_uv" says which: "separate", "shared" (the curvature kept the input's UVs)
    or "none" (the low poly has no input UVs).

    The vertex normals ("normals_from"): with ``normals="input"`` and a source that carries the
    input's own normals (Mesh.corner_normals), those: exactly, split where the input splits them,
    when the low poly is the source itself; looked up with hard edges kept (:func:`_input_normals`)
    when it was simplified; else the source's normals fitted at the finest
    scale ("fitted"): the low poly's own face normals carry the simplifier's bumps (on a 2k-face
    sphere from fast-simplification up to 0.19 rad off the true normal, against 4e-4 rad
    transferred), and n.l drives the shading.  ``corner_label`` names where the source's corner
    normals came from ("crease": :func:`shading_source` split them at hard edges folding more than
    ``crease_deg`` degrees; a corner then gets a vertex of its own only where its normal is more than
    half that from its vertex's, so smooth parts of a scan with a few folds are not split by the
    lookup's own scatter: on the dragon at 20k faces and 40 degrees, 5 153 extra vertices at
    NORMAL_SPLIT_DEG, 1 048 at half the angle; 977 at the default 44).
    """
    from cdrf_bake.io.meshfile import split_uv_sets

    material_uv = ("none" if low.material_uv is None else "shared" if low.uv_sets_shared else "separate")
    s = values.shape[1]
    if normals == "input" and source.corner_normals is not None and _is_source(low, source):
        index, faces, uv, uv_material, nrm = split_uv_sets(low, source.corner_normals)  # exactly as given
        return {"positions": low.vertices[index], "normals": nrm, "faces": faces, "uv": uv,
                "uv_material": uv_material, "curvature": np.asarray(values, np.float64)[index],
                "material_uv": material_uv, "normals_from": corner_label}
    index, faces, uv, uv_material = split_uv_sets(low)
    positions = low.vertices[index]
    low_normals = vertex_normals(low)[index]
    if normals == "input" and source.corner_normals is not None:
        split = NORMAL_SPLIT_DEG if corner_label != "crease" else max(NORMAL_SPLIT_DEG, crease_deg / 2)
        curvature, nrm, faces, extra = _input_normals(positions, faces, low_normals, source, values, cage, transfer,
                                                      split)
        keep = np.r_[np.arange(len(positions)), extra]
        return {"positions": positions[keep], "normals": nrm, "faces": faces, "curvature": curvature,
                "uv": None if uv is None else uv[keep],
                "uv_material": None if uv_material is None else uv_material[keep],
                "material_uv": material_uv, "normals_from": corner_label}
    looked_up = transfer_to_points(positions, low_normals, source, np.c_[values, source_normals], cage=cage,
                                   transfer=transfer)
    nrm = _unit_or(looked_up[:, s:], low_normals)
    return {"positions": positions, "normals": nrm, "uv": uv, "faces": faces, "curvature": looked_up[:, :s],
            "uv_material": uv_material, "material_uv": material_uv, "normals_from": "fitted"}


def shading_source(source: Mesh, smooth: np.ndarray, crease_angle: float | None, own: bool = True,
                   rings: int = 3) -> tuple[Mesh, str, dict]:
    """The source whose corner normals the asset's normals are looked up from, and what they are.

    Returns (mesh, label, stats): the input's own normals (``own`` and the input has them: label
    "input"; they win over any crease angle), else the normals split at edges folding more than
    ``crease_angle`` radians (cdrf_bake.geometry.repair.crease_normals, ``smooth`` (n, 3) away from
    the creases: label "crease"), else the source without corner normals (label "fitted": smooth
    everywhere, or nothing folds).  stats: {"normals_from", "crease_angle_deg", "sharp_edges",
    "split_vertices"}.
    """
    from dataclasses import replace

    deg = None if crease_angle is None else float(np.degrees(crease_angle))
    stats = {"normals_from": "fitted", "crease_angle_deg": deg, "sharp_edges": 0, "split_vertices": 0}
    if own and source.corner_normals is not None:
        return source, "input", {**stats, "normals_from": "input"}
    plain = replace(source, corner_normals=None)
    creases = None if crease_angle is None else crease_normals(plain, crease_angle, smooth, rings)
    if creases is None:
        return plain, "fitted", stats
    return (replace(plain, corner_normals=creases.normals), "crease",
            {**stats, "normals_from": "crease", "sharp_edges": creases.sharp_edges,
             "split_vertices": creases.split_vertices})


NORMAL_NUDGE = 0.01            # a corner's own normal is looked up this far towards its face's centroid
NORMAL_SPLIT_DEG = 2.0         # corners whose looked-up normals differ more than this get vertices of their own


def _is_source(low: Mesh, source: Mesh) -> bool:
    """The low poly is the source itself (nothing was simplified): its values are the source's."""
    return (low.faces.shape == source.faces.shape and low.vertices.shape == source.vertices.shape
            and np.array_equal(low.faces, source.faces) and np.array_equal(low.vertices, source.vertices))


def _split_normals(source: Mesh) -> bool:
    """The input's corner normals differ at some vertex (by more than half a degree): hard edges."""
    corners = source.faces.reshape(-1)
    normals = source.corner_normals.reshape(-1, 3)
    first = np.full(len(source.vertices), -1, np.int64)
    first[corners[::-1]] = np.arange(len(corners))[::-1]  # each vertex's first corner
    return bool(((normals * normals[first[corners]]).sum(1) < np.cos(np.radians(0.5))).any())


def corner_source(source: Mesh, values: np.ndarray) -> tuple[Mesh, np.ndarray]:
    """The source as a triangle soup (3 vertices per face) and its (3m, S + 3) corner values: the
    per-vertex ``values`` (n, S) then the input's corner normals, so a lookup interpolates a face's
    own corner normals (a hard edge is a jump between faces, not a blend)."""
    f = source.faces
    soup = Mesh(source.vertices[f].reshape(-1, 3), np.arange(3 * len(f), dtype=np.int64).reshape(-1, 3))
    return soup, np.c_[np.asarray(values, np.float64)[f].reshape(-1, values.shape[1]),
                       source.corner_normals.reshape(-1, 3)]


def _front(n: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Rows of ``n`` turned round where they face away from ``reference``'s (the low poly's normals)."""
    return n * np.where((n * reference).sum(1) < 0, -1.0, 1.0)[:, None]


def _unit_or(n: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of ``n`` made unit; where one is (near) zero -- opposite normals across a thin part
    cancelled -- the ``fallback`` row."""
    length = np.linalg.norm(n, axis=1)
    ok = length > 1e-6
    return np.where(ok[:, None], n / np.where(ok, length, 1.0)[:, None], fallback)


def _input_normals(positions, faces, low_normals, source: Mesh, values, cage, transfer,
                   split_deg: float = NORMAL_SPLIT_DEG):
    """(curvature (k', S), normals (k', 3), faces (m, 3), extra (k' - k,) int64) of the split low
    poly with the input's own corner normals.

    The source is looked up as a triangle soup carrying per-corner values (:func:`corner_source`):
    each vertex gets the normal found at it, turned round if it faces the back of the low poly (a
    thin part's other side, or a part the repair re-oriented).  Where the input splits its normals
    (hard edges: :func:`_split_normals`), each face corner also looks one up NORMAL_NUDGE of the way
    towards its face's centroid, on its own side of any crease, along its face's normal (a vertex
    normal leans across the crease); a corner whose own normal is more than ``split_deg`` from its vertex's, and faces
    its face (within 60 degrees: a ray that found another surface is not a crease), gets a vertex of
    its own (shared with the vertex's other corners within that angle): ``extra`` lists the vertex
    each new one copies.
    """
    soup, corner_values = corner_source(source, values)
    k, s = len(positions), values.shape[1]
    if not _split_normals(source):  # smooth everywhere: one lookup per vertex, as the fitted normals
        looked = transfer_to_points(positions, low_normals, soup, corner_values, cage=cage, transfer=transfer)
        vertex_n = _front(_unit_or(looked[:, s:], low_normals), low_normals)
        return looked[:, :s], vertex_n, faces, np.zeros(0, np.int64)
    tri = positions[faces]                                           # (m, 3, 3)
    face_n = np.repeat(_unit_or(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), low_normals[faces[:, 0]]),
                       3, axis=0)
    nudged = tri + NORMAL_NUDGE * (tri.mean(1, keepdims=True) - tri)
    looked = transfer_to_points(np.vstack([positions, nudged.reshape(-1, 3)]),
                                np.vstack([low_normals, face_n]), soup, corner_values,
                                cage=cage, transfer=transfer)
    vertex_n = _front(_unit_or(looked[:k, s:], low_normals), low_normals)
    corner_n = _unit_or(looked[k:, s:], face_n)
    flat = faces.reshape(-1).copy()
    cos_split = np.cos(np.radians(split_deg))
    apart = np.flatnonzero(((corner_n * vertex_n[flat]).sum(1) < cos_split) & ((corner_n * face_n).sum(1) > 0.5))
    extra, extra_n, split = [], [], {}  # split: vertex -> [(normal, new index)]; few corners (creases)
    for c in apart:
        v = int(flat[c])
        for normal, new in split.setdefault(v, []):
            if float(normal @ corner_n[c]) >= cos_split:
                flat[c] = new
                break
        else:
            split[v].append((corner_n[c], k + len(extra)))
            flat[c] = k + len(extra)
            extra.append(v)
            extra_n.append(corner_n[c])
    extra = np.asarray(extra, np.int64)
    normals = np.vstack([vertex_n, np.reshape(extra_n, (-1, 3))])
    curvature = looked[:k, :s][np.r_[np.arange(k), extra]]
    return curvature, normals, flat.reshape(-1, 3), extra

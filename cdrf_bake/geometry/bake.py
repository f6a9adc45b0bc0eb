"""Bake per-vertex values of a full-resolution source mesh into a texture on a low poly's UV atlas.

``bake(low, source, values)`` runs five phases (design and measurements:
docs/design/bake-research.md):

1. **Rasterize** the low mesh's UV atlas at the sample centres: which low-poly face covers each
   one.  ``"numpy"``: per (face, texel row) the column span is solved from the three edge
   half-planes, then every candidate is tested exactly; a sample on an edge shared by two faces
   belongs to exactly one of them (top-left rule on canonically ordered edges, evaluated with the
   same arithmetic from both sides), so double coverage measures real UV overlaps.  ``"gl"``:
   moderngl R32I face ids plus an additively blended hit count (Mesa's 8-bit subpixel snapping
   moves ownership on 0.02 % of texels, all on shared edges).  Either way a sample's point and
   normal then come in float64 from its face's affine UV -> 3D map, so both are as precise.
2. **Transfer** each sample's point P and smooth normal n on the low poly to the source:
   ``"ray"`` casts from P + cage·n along −n over 2·cage (embree, two threads; the first hit is the
   outermost source surface inside the cage), the closest source point where it misses (exact:
   a few misses are tested against the faces whose bounding spheres can be nearer than the
   nearest face centroid, more build libigl's AABB tree); ``"closest"`` takes the closest point
   (libigl AABB).  ``values`` are interpolated linearly over the source triangle found.  Rays
   beat closest points where the low poly is far from the source (research, a bumpy sphere
   under a smooth cage: p95 error 0.005 vs 0.43 of std(H)).
3. **Supersample** (``supersample`` N): N×N stratified samples per texel, averaged over the covered
   ones; a texel is covered when any of its samples is.
4. **Ring**: every uncovered texel touching a chart (8-neighbourhood) gets a true value: the
   neighbouring texel's face plane extended to the texel centre and the source looked up there,
   so a bilinear fetch at a chart border never mixes in a copied value (border error p95 0.039 %
   vs 0.46 % for nearest copy alone at 1024², better than 4×4 supersampling at 1/16 the cost).
   A ring texel whose ray misses is left to the padding copy (``ring_misses``).
5. **Pad**: copy the nearest known texel (chessboard distance transform) into every other texel
   (``padding=None``: mip-safe at every level) or into those within ``padding`` texels of a chart
   (chessboard, so the whole N-px square around a chart is filled); the rest is 0.

Conventions (the contract with export and preview, ``cdrf_bake/export/asset.py``):

* lengths in metres; values are whatever the caller passes (mean curvature in 1/m, positive
  convex); the image is float32 (H, W, S), one channel per column of ``values``;
* UVs have their origin at the bottom left; image row 0 is the *top* of the UV square: texel
  (i, j) has its centre at u = (j + 0.5)/W, v = 1 − (i + 0.5)/H, and supersample (a, b) of it at
  u = (jN + b + 0.5)/(NW), v = 1 − (iN + a + 0.5)/(NH);
* where UV triangles overlap, the face later in face order wins (both rasterizers);
* deterministic: same inputs and options, same bytes (chunks run on two threads but write
  disjoint texels; every reduction runs in a fixed order).

The default cage is CAGE_FACTOR × the largest distance from the low mesh's vertices and face
centroids to the source (measured with libigl's AABB tree), at least MIN_CAGE_REL × the low
mesh's bounding-box diagonal.  The pipeline passes 2 × simplify's measured Hausdorff distance.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError, warning
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.repair import vertex_normals

RASTERIZERS = ("auto", "numpy", "gl")
TRANSFERS = ("ray", "closest")
MAX_SIZE = 16384          # texels per side, supersamples included (llvmpipe's texture limit)
MAX_SUPERSAMPLE = 8
CAGE_FACTOR = 2.0         # default cage: this times the largest low -> source distance measured
MIN_CAGE_REL = 1e-4       # ... and at least this fraction of the low mesh's bbox diagonal
MISS_WARN_FRACTION = 0.01  # warn when more rays than this miss the source
AUTO_GL_MIN_SAMPLES = 256 * 256  # "auto" rasterizes smaller grids with numpy (GL set-up dominates)
_CHUNK = 1 << 13          # samples per transfer chunk (cache-sized gathers, two threads)
_THREADS = 2
BRUTE_FORCE_PAIRS = 3_000_000  # misses x source faces below which no AABB tree is built
# 8-neighbours in the order a ring texel looks for its chart: edge neighbours first
_NEIGHBOURS = ((0, -1), (0, 1), (-1, 0), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1))


@dataclass(frozen=True)
class BakeOptions:
    """Options of the bake stage; the CLI and config read their defaults from here.

    size: texture width and height, texels.
    supersample: N, N×N samples per texel averaged over the covered ones (1: the texel centre).
    padding: None fills every uncovered texel from the nearest chart texel (mip-safe); an
        integer N fills those within chessboard distance N of a chart and leaves 0 beyond.
    transfer: "ray" (cage rays along the low-poly normal, closest point where they miss) or
        "closest" (closest point on the source).
    ring: extrapolate a 1-texel ring of true values around every chart (needs padding != 0).
    rasterizer: "numpy", "gl" (moderngl, headless EGL) or "auto": GL for grids of at least
        AUTO_GL_MIN_SAMPLES samples when a context can be made, numpy otherwise.  Measured on
        the 20k-face dragon atlas: GL 0.03 s at 1024² and 0.06 s at 2048² against 0.15-0.22 s
        and 0.49 s for numpy (plus ~0.1 s once per process for the EGL context).  Each is
        deterministic; they differ on texel centres lying on shared edges (~0.02 %).
    """

    size: int = 1024
    supersample: int = 1
    padding: int | None = None
    transfer: str = "ray"
    ring: bool = True
    rasterizer: str = "auto"

    def validate(self) -> "BakeOptions":
        if not (_is_int(self.size) and 4 <= self.size <= MAX_SIZE):
            raise InputError(f"--texture-size must be an integer from 4 to {MAX_SIZE} (got {self.size!r})")
        if not (_is_int(self.supersample) and 1 <= self.supersample <= MAX_SUPERSAMPLE):
            raise InputError(f"--supersample must be an integer from 1 to {MAX_SUPERSAMPLE} "
                             f"(got {self.supersample!r})")
        if self.size * self.supersample > MAX_SIZE:
            raise InputError(f"--texture-size × --supersample must be at most {MAX_SIZE} "
                             f"(got {self.size} × {self.supersample})")
        if self.padding is not None and not (_is_int(self.padding) and self.padding >= 0):
            raise InputError(f"--padding must be a non-negative number of texels, or fill "
                             f"(got {self.padding!r})")
        if self.transfer not in TRANSFERS:
            raise InputError(f"--transfer must be one of {', '.join(TRANSFERS)} (got {self.transfer!r})")
        if not isinstance(self.ring, (bool, np.bool_)):
            raise InputError(f"--ring must be true or false (got {self.ring!r})")
        if self.rasterizer not in RASTERIZERS:
            raise InputError(f"--rasterizer must be one of {', '.join(RASTERIZERS)} "
                             f"(got {self.rasterizer!r})")
        return self


@dataclass(frozen=True)
class BakeStats:
    """What the bake did; texel counts at the output size, lengths in metres, times in seconds."""

    size: int
    supersample: int
    covered_texels: int        # texels with at least one covered sample (before the ring)
    coverage_fraction: float   # covered_texels / size^2
    overlap_texels: int        # covered texels with a sample inside two or more faces
    ring_texels: int           # extrapolated ring around the charts
    ring_misses: int           # ring texels whose ray missed: left to the padding copy
    padded_texels: int         # filled by copying
    lookups: int               # source lookups (samples + ring texels)
    ray_hits: int              # lookups answered by a cage ray ("ray")
    closest_fallbacks: int     # sample rays that missed: answered by the closest point instead
    cage_m: float              # cage half-width (0 for "closest")
    nan_count: int             # NaN in the image (0 by construction)
    padding: int | None        # None: every texel filled
    rasterizer: str            # the one used ("numpy" or "gl")
    transfer: str
    raster_seconds: float
    transfer_seconds: float    # includes building the ray / AABB structures and the ring
    pad_seconds: float
    seconds: float
    texels_per_second: float   # covered_texels / seconds
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["warnings"] = list(self.warnings)
        return d


class BakeResult(NamedTuple):
    image: np.ndarray     # (H, W, S) float32, padded; row 0 = top of the UV square
    coverage: np.ndarray  # (H, W) bool, texels covered by a chart (before ring and padding)
    stats: BakeStats


# --- public entry points -----------------------------------------------------

def bake(low: Mesh, source: Mesh, values: np.ndarray, opts: BakeOptions = BakeOptions(),
         cage: float | None = None, progress=None) -> BakeResult:
    """Bake ``values`` of ``source`` into a texture on ``low``'s UV atlas (module docstring).

    low: the mesh the texture is for, with corner_uv (bottom-left origin; outside [0, 1] is
        not baked).  source: the full-resolution mesh, metres.  values: (n_source_vertices, S)
        or (n_source_vertices,) floats, interpolated linearly over source triangles.
    cage: ray cage half-width in metres (default: module docstring); unused by "closest".
    progress: optional callable(label) called after each phase.
    Neither mesh is modified.  Raises InputError for bad options or inputs.
    """
    opts = opts.validate()
    values = _check_inputs(low, source, values)
    if cage is not None:
        cage = _check_cage(cage)
    corner_uv = np.asarray(low.corner_uv, np.float64)
    n = opts.supersample
    h = w = opts.size
    warnings: list[str] = []
    step = progress or (lambda label: None)

    # 1. rasterize the atlas at the sample grid
    t0 = time.perf_counter()
    fid, overlap, rasterizer = _rasterize(corner_uv, h * n, w * n, opts.rasterizer)
    t_raster = time.perf_counter() - t0
    step("rasterize")

    # 2. transfer every covered sample; 3. average the samples of each texel
    t1 = time.perf_counter()
    src = _Source(source, values)
    lowt = _LowTables(low, corner_uv, src.origin)
    if opts.transfer == "ray":
        cage_m = cage if cage is not None else src.default_cage(low)
    else:
        cage_m = 0.0
    lin = np.flatnonzero(fid.ravel() >= 0)
    faces = fid.ravel()[lin]
    u, v = _centres(lin, h * n, w * n)
    vals, _, hits, misses = _lookup(lowt, src, faces, u, v, opts.transfer, cage_m)
    image, covered, rep = _resolve(vals, lin, faces, h, w, n, values.shape[1])
    overlap_texels = int(_blocks_any(overlap, n).sum())
    step("transfer")

    # 4. the extrapolated ring (a ring ray that misses leaves its texel to the padding copy)
    known = covered.copy()
    ring_texels = ring_misses = 0
    if opts.ring and opts.padding != 0 and covered.any():
        rlin, rface = _ring(covered, rep)
        ru, rv = _centres(rlin, h, w)
        rvals, found, rhits, ring_misses = _lookup(lowt, src, rface, ru, rv, opts.transfer, cage_m,
                                                   fallback=False)
        image.reshape(-1, image.shape[-1])[rlin[found]] = rvals[found]
        known.ravel()[rlin[found]] = True
        ring_texels, hits = int(found.sum()), hits + rhits
    t_transfer = time.perf_counter() - t1
    step("ring")

    # 5. pad
    t2 = time.perf_counter()
    image, padded = _pad(image, known, covered, opts.padding)
    t_pad = time.perf_counter() - t2
    step("pad")

    nan_count = int(np.isnan(image).sum())
    assert nan_count == 0, "bake produced NaN"  # inputs are finite; every division is guarded
    covered_n = int(covered.sum())
    lookups = len(lin) + ring_texels + ring_misses
    warnings += _warnings(corner_uv, covered_n, overlap_texels, misses, len(lin), cage_m, opts.transfer)
    total = t_raster + t_transfer + t_pad
    stats = BakeStats(
        size=opts.size, supersample=n, covered_texels=covered_n,
        coverage_fraction=covered_n / float(h * w), overlap_texels=overlap_texels,
        ring_texels=ring_texels, ring_misses=ring_misses, padded_texels=padded, lookups=lookups,
        ray_hits=hits, closest_fallbacks=misses, cage_m=cage_m, nan_count=nan_count,
        padding=opts.padding, rasterizer=rasterizer, transfer=opts.transfer,
        raster_seconds=t_raster, transfer_seconds=t_transfer, pad_seconds=t_pad, seconds=total,
        texels_per_second=covered_n / total if total > 0 else 0.0, warnings=tuple(warnings))
    return BakeResult(image, covered, stats)


def transfer_to_points(points: np.ndarray, normals: np.ndarray | None, source: Mesh, values: np.ndarray,
                       cage: float | None = None, transfer: str = "ray") -> np.ndarray:
    """The bake's source lookup for arbitrary points, e.g. the low poly's (UV-split) vertices.

    points (p, 3) metres; normals (p, 3) unit outward normals (needed by "ray"); values as in
    ``bake``.  cage: metres, default CAGE_FACTOR × the largest closest-point distance of the
    points (at least MIN_CAGE_REL × the source's bbox diagonal).  Returns (p, S) float64.
    """
    if transfer not in TRANSFERS:
        raise InputError(f"--transfer must be one of {', '.join(TRANSFERS)} (got {transfer!r})")
    _check_mesh(source, "source")
    values = _check_values(values, len(source.vertices))
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if not np.isfinite(pts).all():
        raise InputError("transfer points must be finite")
    src = _Source(source, values)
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
    cage = _check_cage(cage)
    i, b = src.rays(p, nrm, cage)
    miss = i < 0
    if miss.any():
        i[miss], b[miss] = src.closest(p[miss])
    return src.interpolate(i, b)


# --- inputs ------------------------------------------------------------------

def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _check_mesh(m: Mesh, what: str) -> None:
    if len(m.faces) == 0 or len(m.vertices) == 0:
        raise InputError(f"bake: the {what} mesh has no faces")
    if not np.isfinite(m.vertices).all():
        raise InputError(f"bake: the {what} mesh has non-finite vertex coordinates")


def _check_values(values, n: int) -> np.ndarray:
    a = np.asarray(values, np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] != n or a.shape[1] < 1:
        raise InputError(f"bake: values must be (n_source_vertices, S) = ({n}, S) "
                         f"(got shape {np.shape(values)})")
    if not np.isfinite(a).all():
        raise InputError(f"bake: {int((~np.isfinite(a)).sum())} source values are NaN or infinite")
    return np.ascontiguousarray(a)


def _check_cage(cage) -> float:
    real = isinstance(cage, (int, float, np.integer, np.floating)) and not isinstance(cage, bool)
    c = float(cage) if real else np.nan
    if not (np.isfinite(c) and c > 0):
        raise InputError(f"--cage must be a positive length in metres (got {cage!r})")
    return c


def _check_inputs(low: Mesh, source: Mesh, values) -> np.ndarray:
    _check_mesh(low, "low-poly")
    _check_mesh(source, "source")
    if low.corner_uv is None:
        raise InputError("bake: the low-poly mesh has no UVs: unwrap it first (--uv xatlas)")
    uv = np.asarray(low.corner_uv)
    if uv.shape != (len(low.faces), 3, 2):
        raise InputError(f"bake: corner_uv must be (faces, 3, 2) = ({len(low.faces)}, 3, 2) (got {uv.shape})")
    if not np.isfinite(uv).all():
        raise InputError("bake: the low-poly mesh has NaN or infinite UVs")
    return _check_values(values, len(source.vertices))


def _warnings(corner_uv, covered, overlap, misses, lookups, cage, transfer) -> list[str]:
    out = []
    outside = int(((corner_uv < 0) | (corner_uv > 1)).any(axis=(1, 2)).sum())
    if outside:
        out.append(f"bake: {outside} faces have UVs outside [0, 1]; the parts outside are not baked")
    if covered == 0:
        out.append("bake: no texel centre is covered by the UV atlas (faces smaller than a texel?)")
    if overlap:
        out.append(f"bake: {overlap} texels are covered by more than one face (overlapping UVs); "
                   "the face later in face order wins")
    if transfer == "ray" and lookups and misses > MISS_WARN_FRACTION * lookups:
        out.append(f"bake: {misses / lookups:.1%} of cage rays missed the source within {cage:.3g} m "
                   "and used the closest point: pass a larger --cage")
    return [warning("W140", w) for w in out]


# --- 1. rasterization --------------------------------------------------------

def _rasterize(corner_uv: np.ndarray, h: int, w: int, which: str) -> tuple[np.ndarray, np.ndarray, str]:
    """(fid (h, w) int32 face per sample centre or -1, overlap (h, w) bool, rasterizer used)."""
    if which == "gl" or (which == "auto" and h * w >= AUTO_GL_MIN_SAMPLES):
        try:
            return (*_raster_gl(corner_uv, h, w), "gl")
        except DependencyError:
            if which == "gl":
                raise
    return (*_raster_numpy(corner_uv, h, w), "numpy")


def _pixel_triangles(corner_uv: np.ndarray, h: int, w: int) -> np.ndarray:
    """(m, 3, 2) corners in sample units: x = u w, y = (1 - v) h (row 0 at the top)."""
    t = np.empty_like(corner_uv)
    t[..., 0] = corner_uv[..., 0] * w
    t[..., 1] = (1.0 - corner_uv[..., 1]) * h
    return t


def _raster_numpy(corner_uv: np.ndarray, h: int, w: int, chunk: int = 1 << 22):
    """Row-span rasterizer with an exact tie rule; see the module docstring."""
    tri = _pixel_triangles(corner_uv, h, w)
    m = len(tri)
    # edge k joins the two corners other than k, endpoints in lexicographic order so a shared
    # edge is evaluated with identical arithmetic from both faces; sgn makes corner k positive
    opp = np.array([[1, 2], [2, 0], [0, 1]])
    a, b = tri[:, opp[:, 0]], tri[:, opp[:, 1]]
    swap = (a[..., 0] > b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] > b[..., 1]))
    A = np.where(swap[..., None], b, a)
    B = np.where(swap[..., None], a, b)
    ex, ey = B[..., 0] - A[..., 0], B[..., 1] - A[..., 1]
    sgn = np.sign(ex * (tri[..., 1] - A[..., 1]) - ey * (tri[..., 0] - A[..., 0]))
    # a sample exactly on an edge belongs to the face on its "top-left" side only
    owner_pos = (ey < 0) | ((ey == 0) & (ex > 0))
    keep_zero = np.where(sgn > 0, owner_pos, ~owner_pos)
    area_ok = (sgn != 0).all(1)
    lo, hi = tri.min(1), tri.max(1)
    x0 = np.clip(np.ceil(lo[:, 0] - 0.5), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(hi[:, 0] - 0.5), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(lo[:, 1] - 0.5), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(hi[:, 1] - 0.5), -1, h - 1).astype(np.int64)
    ny = np.maximum(y1 - y0 + 1, 0) * area_ok
    fid = np.full(h * w, -1, np.int32)
    overlap = np.zeros(h * w, bool)
    if ny.sum() == 0:
        return fid.reshape(h, w), overlap.reshape(h, w)
    # one entry per (face, sample row): along a row the edge function is C - K x
    rt = np.repeat(np.arange(m), ny)
    ry = y0[rt] + (np.arange(len(rt)) - np.repeat(np.cumsum(ny) - ny, ny))
    py = ry + 0.5
    RC = ex[rt] * (py[:, None] - A[rt, :, 1]) + ey[rt] * A[rt, :, 0]
    RK = ey[rt]
    RS = sgn[rt]
    RZ = keep_zero[rt]
    lo_x = x0[rt].astype(np.float64) - 1.0
    hi_x = x1[rt].astype(np.float64) + 1.0
    for j in range(3):  # column span from the three half-planes (one texel of slack each side)
        c, k = RS[:, j] * RC[:, j], RS[:, j] * RK[:, j]
        with np.errstate(divide="ignore", invalid="ignore"):
            xb = c / k
        hi_x = np.where(k > 0, np.minimum(hi_x, xb), hi_x)
        lo_x = np.where(k < 0, np.maximum(lo_x, xb), lo_x)
        hi_x = np.where((k == 0) & (c < 0), -np.inf, hi_x)
    cx0 = np.maximum(np.ceil(lo_x - 0.5) - 1, x0[rt])             # finite: x0 bounds it
    cx1 = np.minimum(np.floor(hi_x - 0.5) + 1, x1[rt])             # -inf for an empty row
    cn = np.clip(cx1 - cx0 + 1, 0, None).astype(np.int64)
    cx0 = cx0.astype(np.int64)
    csum = np.cumsum(cn)
    bounds = np.searchsorted(csum, np.arange(chunk, csum[-1] + chunk, chunk), side="left") + 1
    for s0, e0 in zip(np.r_[0, bounds[:-1]], np.minimum(bounds, len(cn))):
        c = cn[s0:e0]
        tot = int(c.sum())
        if tot == 0:
            continue
        r = np.repeat(np.arange(s0, e0), c)
        ix = cx0[r] + (np.arange(tot) - np.repeat(np.cumsum(c) - c, c))
        px = ix + 0.5
        inside = np.ones(tot, bool)
        for j in range(3):
            e = (RC[r, j] - RK[r, j] * px) * RS[r, j]
            inside &= (e > 0) | ((e == 0) & RZ[r, j])
        r = r[inside]
        t = rt[r].astype(np.int32)
        lin = ry[r] * w + ix[inside]
        overlap[lin[fid[lin] >= 0]] = True        # covered by an earlier chunk
        fid[lin] = t                              # duplicates: the later face wins
        overlap[lin[fid[lin] != t]] = True        # covered twice within this chunk
    return fid.reshape(h, w), overlap.reshape(h, w)


_GL_VS = """#version 330
in vec2 in_uv;
void main() {
    // row 0 of the framebuffer (the first read back) is v = 1, the top of the UV square
    gl_Position = vec4(in_uv.x * 2.0 - 1.0, 1.0 - in_uv.y * 2.0, 0.0, 1.0);
}
"""

_GL_FS = """#version 330
layout(location = 0) out int face;
layout(location = 1) out float hits;
void main() {
    face = gl_PrimitiveID;
    hits = 1.0;
}
"""

_GL_PROGRAMS: dict = {}


def _raster_gl(corner_uv: np.ndarray, h: int, w: int):
    """moderngl: R32I face id (later primitive wins) + R32F fragment count (additive blend)."""
    try:
        import moderngl
    except ImportError as e:
        raise DependencyError(f"--rasterizer gl needs moderngl (pip install moderngl): {e}") from None
    from cdrf_bake.core.gl import gl_context

    ctx = gl_context()
    prog = _GL_PROGRAMS.get(id(ctx))
    if prog is None:
        prog = _GL_PROGRAMS[id(ctx)] = ctx.program(vertex_shader=_GL_VS, fragment_shader=_GL_FS)
    data = np.ascontiguousarray(corner_uv.reshape(-1, 2), np.float32)  # unindexed: primitive i = face i
    vbo = ctx.buffer(data.tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "2f", "in_uv")])
    tid = ctx.texture((w, h), 1, dtype="i4")
    tcount = ctx.texture((w, h), 1, dtype="f4")
    tid.write(np.full(h * w, -1, np.int32).tobytes())  # glClear of an integer target is undefined
    tcount.write(np.zeros(h * w, np.float32).tobytes())
    fbo = ctx.framebuffer(color_attachments=[tid, tcount])
    try:
        fbo.use()
        ctx.viewport = (0, 0, w, h)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.enable(moderngl.BLEND)  # ignored by the integer attachment, counts on the float one
        ctx.blend_func = moderngl.ONE, moderngl.ONE
        vao.render(moderngl.TRIANGLES)
        fid = np.frombuffer(fbo.read(components=1, dtype="i4", attachment=0), np.int32).reshape(h, w).copy()
        hits = np.frombuffer(fbo.read(components=1, dtype="f4", attachment=1), np.float32).reshape(h, w)
        overlap = hits > 1.5
    finally:
        ctx.disable(moderngl.BLEND)  # the context is shared with the preview: restore its state
        ctx.blend_func = moderngl.DEFAULT_BLENDING
        for o in (vao, vbo, fbo, tid, tcount):
            o.release()
    return fid, overlap


# --- 2. transfer -------------------------------------------------------------

def _unit(n: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero."""
    ln = np.sqrt(np.einsum("ij,ij->i", n, n))
    return n / np.where(ln > 0, ln, 1.0)[:, None]


def _centres(lin: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """UV (bottom-left origin) of the centres of flat sample indices on an (h, w) grid."""
    i, j = np.divmod(lin, w)
    return (j + 0.5) / w, 1.0 - (i + 0.5) / h


class _LowTables:
    """Per low-poly face, the affine maps from UV to position and to (unnormalised) smooth
    normal, x = A + u Bu + v Bv, as one (m, 18) row (centred on the source origin): a sample's
    point and normal come from a single gather.  Off the face (ring texels, and GL centres a
    hair outside) the same maps extrapolate the face's plane."""

    def __init__(self, low: Mesh, corner_uv: np.ndarray, origin: np.ndarray):
        v = np.asarray(low.vertices, np.float64) - origin
        f = np.asarray(low.faces, np.int64)
        nrm = vertex_normals(Mesh(v, f))
        uv0 = corner_uv[:, 0]
        du1, du2 = corner_uv[:, 1] - uv0, corner_uv[:, 2] - uv0
        det = du1[:, 0] * du2[:, 1] - du2[:, 0] * du1[:, 1]
        det = np.where(det != 0, det, np.inf)  # zero UV area: never rasterized; maps to corner 0
        # barycentric l1, l2 = inv @ (uv - uv0); their gradients in u and v:
        g1 = np.stack([du2[:, 1], -du2[:, 0]], 1) / det[:, None]
        g2 = np.stack([-du1[:, 1], du1[:, 0]], 1) / det[:, None]
        cols = []
        for x in (v, nrm):
            x0, e1, e2 = x[f[:, 0]], x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]]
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


class _Source:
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
        with self._lock:
            if self._scene is None:
                try:
                    from embreex import rtcore_scene
                    from embreex.mesh_construction import TriangleMesh
                except ImportError as e:
                    raise DependencyError(f"ray transfer needs embreex (pip install embreex), or use "
                                          f"--transfer closest: {e}") from None
                scene = rtcore_scene.EmbreeScene()
                TriangleMesh(scene=scene, vertices=self.V.astype(np.float32),
                             indices=self.F.astype(np.int32))
                # the first query commits the scene (builds the BVH): once, before the threads
                scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
                self._scene = scene
            return self._scene

    def _structures(self):
        with self._lock:
            if self._tree is None:
                import igl

                tree = igl.AABB()
                tree.init(self.V, self.F)
                a0 = self.V[self.F[:, 0]]
                e0, e1 = self.V[self.F[:, 1]] - a0, self.V[self.F[:, 2]] - a0
                d00, d01, d11 = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
                den = d00 * d11 - d01 * d01
                den = np.where(den > 0, den, np.inf)  # degenerate face: its corner 0
                g0 = (d11[:, None] * e0 - d01[:, None] * e1) / den[:, None]
                g1 = (d00[:, None] * e1 - d01[:, None] * e0) / den[:, None]
                self._frames = np.ascontiguousarray(np.hstack([a0, g0, g1]))
                self._tree = tree
            return self._tree, self._frames

    def closest(self, p: np.ndarray, with_distance: bool = False):
        """Closest source point: (face (k,) int64, barycentrics (k, 3)[, distance (k,)]).

        A few points (ray misses: points x faces <= BRUTE_FORCE_PAIRS) are answered without
        building libigl's AABB tree, which costs about 0.14 s per 100k faces."""
        if self._tree is None and 0 < len(p) * len(self.F) <= BRUTE_FORCE_PAIRS:
            return self._closest_brute(p, with_distance)
        tree, frames = self._structures()
        d2, i, c = tree.squared_distance(self.V, self.F, np.ascontiguousarray(p))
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
        o = (p + cage * n).astype(np.float32)
        out = self.scene.run(o, (-n).astype(np.float32), dists=np.full(len(p), 2 * cage, np.float32), output=1)
        i = np.asarray(out["primID"], np.int64)
        b = np.empty((len(p), 3))
        b[:, 1] = out["u"]
        b[:, 2] = out["v"]
        b[:, 0] = 1.0 - b[:, 1] - b[:, 2]
        return i, b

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


def _lookup(lowt: _LowTables, src: _Source, faces, u, v, transfer: str, cage: float, fallback: bool = True):
    """Source values at the samples (faces, u, v): (values (k, S), found (k,) bool, ray hits,
    misses).  Rays that miss get the closest point (fallback) or are marked not found."""
    k = len(faces)
    out = np.zeros((k, src.values.shape[1]))
    found = np.ones(k, bool)
    if k == 0:
        return out, found, 0, 0
    if transfer == "ray":
        src.scene  # build before the threads start
    else:
        src._structures()
    missed = []

    def run(s: slice):
        p, n = lowt.points(faces[s], u[s], v[s])
        if transfer == "closest":
            out[s] = src.interpolate(*src.closest(p))
            return
        i, b = src.rays(p, n, cage)
        miss = i < 0
        if miss.any():
            missed.append((s.start + np.flatnonzero(miss), p[miss]))
            i[miss], b[miss] = 0, 0.0
        out[s] = src.interpolate(i, b)

    slices = [slice(a, min(a + _CHUNK, k)) for a in range(0, k, _CHUNK)]
    if len(slices) == 1:
        run(slices[0])
    else:
        with ThreadPoolExecutor(_THREADS) as ex:
            list(ex.map(run, slices))
    if not missed:
        return out, found, (k if transfer == "ray" else 0), 0
    missed.sort(key=lambda m: int(m[0][0]))  # threads finish in any order
    idx = np.concatenate([m[0] for m in missed])
    if fallback:  # all misses at once: brute force when few, else one AABB tree
        out[idx] = src.interpolate(*src.closest(np.concatenate([m[1] for m in missed])))
    else:
        found[idx] = False
    return out, found, k - len(idx), len(idx)


# --- 3. supersampling --------------------------------------------------------

def _resolve(vals, lin, faces, h, w, n, s):
    """Average covered samples per texel: (image (h, w, s) float32, covered (h, w), face per texel).

    The face of a texel (for its ring neighbours) is that of its covered sample nearest the
    texel centre, first in row-major order among equals.
    """
    if n == 1:
        image = np.zeros((h * w, s), np.float32)
        image[lin] = vals
        rep = np.full(h * w, -1, np.int64)
        rep[lin] = faces
        return image.reshape(h, w, s), rep.reshape(h, w) >= 0, rep.reshape(h, w)
    fi, fj = np.divmod(lin, w * n)
    texel = (fi // n) * w + fj // n
    cnt = np.bincount(texel, minlength=h * w)
    image = np.zeros((h * w, s), np.float32)
    cov = cnt > 0
    for c in range(s):
        total = np.bincount(texel, vals[:, c], minlength=h * w)
        image[cov, c] = total[cov] / cnt[cov]
    # representative face: rank samples by distance to the texel centre, keep the best per texel
    a, b = fi % n, fj % n
    d = (2 * a + 1 - n) ** 2 + (2 * b + 1 - n) ** 2
    rank = d * (n * n) + a * n + b                  # unique per sample within a texel
    order = np.lexsort((rank, texel))
    first = order[np.r_[True, texel[order][1:] != texel[order][:-1]]]
    rep = np.full(h * w, -1, np.int64)
    rep[texel[first]] = faces[first]
    return image.reshape(h, w, s), cov.reshape(h, w), rep.reshape(h, w)


def _blocks_any(mask: np.ndarray, n: int) -> np.ndarray:
    """(h n, w n) bool -> (h, w): any sample of each texel set."""
    if n == 1:
        return mask
    hn, wn = mask.shape
    return mask.reshape(hn // n, n, wn // n, n).any(axis=(1, 3))


# --- 4. ring and 5. padding --------------------------------------------------

def _ring(covered: np.ndarray, rep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Uncovered texels with a covered 8-neighbour: (flat index, the face to extrapolate)."""
    h, w = covered.shape
    wp = w + 2
    padded = np.full((h + 2) * wp, -1, np.int64)
    padded.reshape(h + 2, wp)[1:-1, 1:-1] = np.where(covered, rep, -1)
    grown = np.zeros((h + 2, wp), bool)
    for di, dj in _NEIGHBOURS:
        grown[1 + di:1 + di + h, 1 + dj:1 + dj + w] |= covered
    cand = np.flatnonzero((grown[1:-1, 1:-1] & ~covered).ravel())
    at = (cand // w + 1) * wp + cand % w + 1      # the same texels in the padded array
    face = np.full(len(cand), -1, np.int64)
    for di, dj in _NEIGHBOURS:
        nb = padded[at + di * wp + dj]
        take = (face < 0) & (nb >= 0)
        face[take] = nb[take]
    return cand, face


def _pad(image: np.ndarray, known: np.ndarray, covered: np.ndarray, padding: int | None) -> tuple[np.ndarray, int]:
    """Copy the nearest known texel (chessboard) into the unknown texels within chessboard
    distance ``padding`` of a covered one (None: all).  Returns (image, texels filled)."""
    from scipy import ndimage

    if padding is None:
        fill = ~known
    else:
        reach = ndimage.maximum_filter(covered.view(np.uint8), size=2 * padding + 1, mode="constant") > 0
        fill = reach & ~known
    if not fill.any() or not known.any():
        return image, 0
    _, (ni, nj) = ndimage.distance_transform_cdt(~known, metric="chessboard", return_indices=True)
    flat = image.reshape(-1, image.shape[-1])
    dst = np.flatnonzero(fill.ravel())
    flat[dst] = np.take(flat, np.take(ni.ravel(), dst) * known.shape[1] + np.take(nj.ravel(), dst), axis=0)
    return image, len(dst)


def low_poly_vertices(low: Mesh, source: Mesh, values: np.ndarray, source_normals: np.ndarray, cage: float,
                      transfer: str = "ray") -> dict:
    """The split low poly's vertices with the source's curvature ``values`` (n, S) and normals looked up
    like the texels: {"positions", "normals", "uv", "faces", "curvature"}.

    The vertex normals are the source's (fitted at the finest scale): the low poly's own face
    normals carry the simplifier's bumps (on a 2k-face sphere from fast-simplification up to
    0.19 rad off the true normal, against 4e-4 rad transferred), and n.l drives the shading.
    """
    from cdrf_bake.io.meshfile import split_seams_index

    index, faces, uv = split_seams_index(low)
    positions = low.vertices[index]
    low_normals = vertex_normals(low)[index]
    s = values.shape[1]
    looked_up = transfer_to_points(positions, low_normals, source, np.c_[values, source_normals], cage=cage,
                                   transfer=transfer)
    normals = looked_up[:, s:]
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-6  # opposite normals across a thin part can cancel: keep the low poly's there
    normals = np.where(ok[:, None], normals / np.where(ok, length, 1.0)[:, None], low_normals)
    return {"positions": positions, "normals": normals, "uv": uv, "faces": faces, "curvature": looked_up[:, :s]}

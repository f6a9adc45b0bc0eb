"""Per-vertex multiscale curvature in world units: mean curvature H and principal k1 >= k2.

Method: one weighted least-squares fit per vertex and scale, batched over
vertices in numpy (the choice and its measurements are in
docs/design/curvature-research.md).

* Finest scale (``scale = 0``): the mesh 3-ring around the vertex, a quartic
  height field ``z = sum c_ij x^i y^j`` for ``1 <= i + j <= 4`` (no constant: the
  vertex is on the surface), read through the exact fundamental forms at the
  origin (``I = [[1+fx^2, fx fy], [fx fy, 1+fy^2]]``, ``II = Hess f / sqrt(1 +
  |grad f|^2)``, ``S = -I^-1 II``); where the start normal is off by more than ~17
  degrees the fit is repeated in the fitted-normal frame.  On clean meshes this
  is 30-100x more accurate than libigl's 2-ring quadric fit.
* World scale ``rho`` (metres): every vertex within ``rho`` (Euclidean ball,
  cKDTree) whose normal faces the same side, weighted by vertex area, and an
  implicit quadric ``F(x) = x^T A x + b.x + c`` (10 unknowns) minimising
  ``sum_i w_i [F(p_i)^2 + |grad F(p_i) - n_i|^2]`` -- linear least squares, with
  ``n_i`` the finest fit's normals (algebraic fitting with normal constraints,
  after Guennebaud and Gross 2007's algebraic spheres, generalised to quadrics).
  A sphere ``(|x - c|^2 - r^2) / 2r``, a cylinder and a plane satisfy both terms
  exactly, so the estimate is exact on them at every rho < r (the height-field
  quadric it replaced was biased by ``(rho kappa)^2 / 4``).  H, k1, k2 are those of
  the level set ``F = 0`` at the vertex's projection onto it (three Newton steps):
  ``S = P Hess F P / |grad F|`` in its tangent plane.  On any other surface a
  scale's value is therefore the curvature of the quadric that best fits the
  surface over the ball, which tends to the surface's own like rho^2.  Unlike
  rings, a ball fixed in world units averages more points as a noisy mesh gets
  finer.

Offsets are divided by the neighbourhood size (RMS ring radius, rho) before
fitting, which makes the estimate exactly scale-free (same relative error for a
1 mm and a 100 m sphere).

Scales without seams: where the smallest world scale's ball holds few points
(expected count pi rho^2 over the local vertex area, below _BLEND_FULL) every
world scale blends towards the finest value with one shared weight per vertex
(a smoothstep, 0 below _BLEND_START points), so the channels of a bake switch
together and smoothly; a scale too small for the mesh nearly everywhere is the
finest value everywhere.

Creases (``crease_angle``): a fit leaves out the neighbours whose angle-weighted
normal is further than the angle from the centre vertex's, where enough remain
spread over an area (not on the crease vertex itself, whose same-normal
neighbours lie along the crease: it keeps its unfiltered fit).

Conventions: lengths in metres, curvature in 1/m; H = (k1 + k2) / 2 is positive
where the surface is convex with respect to its outward (counter-clockwise
winding) normal; a sphere of radius r has H = k1 = k2 = 1/r.

Degenerate neighbourhoods get defined values, never NaN: a vertex whose ring has
too few points for the quartic is fitted with a quadric, one with too few for
that (isolated vertices, slivers) gets 0; a ball holding too few points, or
whose fit at any scale fails, takes the finest-scale value at every scale.  Every
fallback is counted in the stats, and reported in at most one W110 line.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from cdrf_bake.core.errors import InputError, warning
from cdrf_bake.core.threads import cpus, threads
from cdrf_bake.geometry.curvature_fit import (CREASE_FEW, CREASE_FILTERED, GRADIENT, MIN_BALL_POINTS, grid,
                                             voxel_samples)

# Warn when the ball is this large against the curvature it measures (it then reads the shape's
# best-fit quadric over the ball, not the curvature at the vertex).
_LARGE_RHO_KAPPA = 0.5
# Fewer points than this in the smallest ball: the finest value; from there up to _BLEND_FULL
# points every scale blends smoothly from the finest value to its own (one weight per vertex).
_BLEND_START = MIN_BALL_POINTS
_BLEND_FULL = 36
# A scale whose blend weight is 0 at this share of the vertices is below the mesh's resolution:
# it takes the finest value everywhere and does not set the blend (the pipeline merges it).
_BELOW_RESOLUTION = 0.99
# Most points of a ring kept (a vertex of very high valence).
_RING_CAP = 4096
# Sampled balls: grid cells crossed per unit area by a surface, in cells per cell side squared
# (about 1.5 for planes in every direction), which sizes the grid to hold max_neighbours per ball.
_CELLS_PER_AREA = 1.5
# Centres: a scale whose balls hold more than _CENTRES_FROM points is fitted at one vertex per
# cell of _CENTRE_SPACING * rho (when that is under _CENTRES_SHARE of the vertices) and read back
# within _CENTRE_REACH cells.
_CENTRES_FROM = 60
_CENTRE_SPACING = 0.3
_CENTRES_SHARE = 0.6
_CENTRE_REACH = 2.0


@dataclass(frozen=True)
class CurvatureOptions:
    """scales: neighbourhood radii in metres; 0 = the finest the mesh supports.

    max_neighbours: a ball expected to hold more vertices is fitted to one point
    per cell of a grid sized to hold about this many (bounds the cost at large
    scales; a ball still holding more takes an even subset of this many).  rings: ring depth of the finest-scale fit.  crease_angle
    (radians, in (0, pi)): neighbours whose normal is further than this from the
    centre vertex's are left out of its fit, so flat faces next to a hard edge
    read flat; None fits across creases.
    """

    scales: tuple[float, ...] = (0.0,)
    max_neighbours: int = 160
    rings: int = 3
    crease_angle: float | None = None

    def validate(self) -> "CurvatureOptions":
        if not self.scales:
            raise InputError("curvature: give at least one scale (0 = finest)")
        for s in self.scales:
            if not np.isfinite(s) or s < 0:
                raise InputError(f"curvature: scale {s!r} must be a finite length >= 0")
        if len(set(self.scales)) != len(self.scales):
            raise InputError("curvature: scales must be distinct")
        if self.max_neighbours < 16:
            raise InputError("curvature: max_neighbours must be >= 16")
        if not 1 <= self.rings <= 6:
            raise InputError("curvature: rings must be in 1..6")
        a = self.crease_angle
        if a is not None and not (isinstance(a, (int, float)) and np.isfinite(a) and 0 < a < np.pi):
            raise InputError(f"curvature: crease angle {a!r} must be in (0, pi) radians (or None: no creases)")
        return self


@dataclass
class ScaleStats:
    """Diagnostics of one scale; counts are vertices."""

    scale_m: float
    seconds: float = 0.0
    neighbours_median: float = 0.0
    reduced_order: int = 0   # ring too small for the quartic: quadric used
    flat_fallback: int = 0   # too few points for any fit (isolated vertices): 0
    finest_fallback: int = 0  # smallest ball too small (or a fit failed): the finest-scale value
    blended: int = 0         # smallest ball between _BLEND_START and _BLEND_FULL points: part finest
    nonfinite: int = 0       # fits that produced inf/NaN, replaced by the fallback
    large_scale: int = 0     # scale * |H| > 0.5: the ball is large against the shape
    crease_filtered: int = 0  # fits that left out neighbours across a crease
    centres: int = 0         # balls fitted (fewer than the vertices: read back from the centres)
    min_ball_scale_m: float = 0.0  # radius at which a typical ball holds enough vertices to fit
    H_percentiles: dict = field(default_factory=dict)


@dataclass(frozen=True)
class CurvatureResult:
    """Per-vertex curvature at each scale, in the mesh's vertex order.

    scales (S,) metres; mean_curvature, k1, k2 (n, S) 1/m; normals (n, 3) the
    fitted unit normals of the finest fit.
    """

    scales: np.ndarray
    mean_curvature: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    normals: np.ndarray
    stats: list[ScaleStats]
    warnings: list[str]

    def as_dict(self) -> dict:
        return {"scales_m": [float(s) for s in self.scales],
                "per_scale": [asdict(s) for s in self.stats], "warnings": list(self.warnings)}


def _corner_sum(f: np.ndarray, values: np.ndarray, nv: int) -> np.ndarray:
    """(m, 3) per-face vectors summed onto each face's three vertices -> (nv, 3)."""
    idx = f.reshape(-1)
    out = [np.bincount(idx, np.repeat(values[:, k], 3), minlength=nv) for k in range(3)]
    return np.stack(out, 1).astype(np.float64, copy=False)  # (bincount of no faces is int)


def _surface(v: np.ndarray, f: np.ndarray):
    """From one pass over the faces: area-weighted unit vertex normals (n, 3) (0 where no face
    has area), barycentric vertex areas normalised to mean 1 (n,) float32, total area (m^2)."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = _corner_sum(f, fn, len(v))
    length = np.linalg.norm(n, axis=1, keepdims=True)
    normals = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    fa = 0.5 * np.linalg.norm(fn, axis=1)
    a = np.bincount(f.reshape(-1), np.repeat(fa / 3, 3), minlength=len(v))
    mean = a.mean() if len(a) and a.mean() > 0 else 1.0
    return normals, (a / mean).astype(np.float32), float(fa.sum())


def _angle_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Angle-weighted unit vertex normals (n, 3) float32: the bisector at a straight crease however
    its sides are triangulated (area weights lean towards the side with the larger triangles),
    which is what the crease test compares."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.divide(fn, length, out=np.zeros_like(fn), where=length > 0)
    n = np.zeros_like(v)
    for k in range(3):
        a, b = v[f[:, (k + 1) % 3]] - v[f[:, k]], v[f[:, (k + 2) % 3]] - v[f[:, k]]
        cos = (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        w = fn * np.arccos(np.clip(cos, -1, 1))[:, None]
        n += np.stack([np.bincount(f[:, k], w[:, j], minlength=len(v)) for j in range(3)], 1)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0).astype(np.float32)


# --- driver -------------------------------------------------------------------

def _kernels():
    """The compiled loops (numba: imported, and compiled or read from its cache, on first use)."""
    from cdrf_bake.geometry import curvature_kernels
    return curvature_kernels


def _ball_kernels():
    from cdrf_bake.geometry import curvature_balls
    return curvature_balls


def _in_parts(n: int, run, progress=None, parts: int = 16) -> None:
    """run(slice) over range(n) cut into `parts` runs, on every core (the compiled loops release
    the GIL; each writes only its own rows, so the result does not depend on the order);
    progress(fraction done) after each."""
    edges = np.unique(np.linspace(0, n, parts + 1).astype(np.int64))
    slices = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
    with ThreadPoolExecutor(max(1, min(threads(cpus()), len(slices)))) as pool:
        for done, future in enumerate(as_completed([pool.submit(run, part) for part in slices])):
            future.result()
            if progress is not None:
                progress((done + 1) / len(slices))


class CurvatureEstimator:
    """Set up once per mesh (normals, vertex order, adjacency), then evaluate any scale.

    vertices (n, 3) float64 metres, faces (m, 3) int.  Vertices are processed in
    kd-tree order (cache-friendly gathers); results come back in input order.
    progress(fraction) is told how far each evaluation is, from 0 to 1.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
            raise InputError("curvature: vertices must be a finite (n, 3) array")
        if f.size and (f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v)):
            raise InputError("curvature: faces must be (m, 3) indices into the vertices")
        self.perm = cKDTree(v, leafsize=16).indices if len(v) else np.zeros(0, np.int64)
        self.inv = np.empty_like(self.perm)
        self.inv[self.perm] = np.arange(len(self.perm))
        self.v = np.ascontiguousarray(v[self.perm])
        self.f = np.ascontiguousarray(self.inv[f.reshape(-1, 3)])
        self.n0, self.area, self.total_area = _surface(self.v, self.f)
        self._adj = None
        self._finest = {}  # (rings, crease) -> result of the finest fit (every ball falls back on it)
        self._ref = {}     # rings -> ring-averaged normals, the orientation reference of every fit
        self._crease_n = None
        self._local_area = None

    def adjacency(self):
        """Vertex adjacency CSR (indptr int64, indices int32), kd-tree order (cached)."""
        if self._adj is None:
            self._adj = _kernels().adjacency(len(self.v), self.f)
        return self._adj

    def crease_normals(self) -> np.ndarray:
        """(n, 3) float32 angle-weighted normals, kd-tree order (cached): the crease test's."""
        if self._crease_n is None:
            self._crease_n = _angle_normals(self.v, self.f)
        return self._crease_n

    def _crease(self, crease_angle):
        """(crease normals, cos of the angle) as the kernels take them; cos -3 = no crease test."""
        if crease_angle is None:
            return np.zeros((1, 3), np.float32), -3.0
        return self.crease_normals(), float(np.cos(crease_angle))

    def finest(self, rings: int = CurvatureOptions.rings, crease_angle: float | None = None, progress=None):
        """(H, k1, k2, normals, stats) of the ring quartic fit, in kd-tree order (cached)."""
        key = (rings, crease_angle)
        if key not in self._finest:
            self._finest[key] = self._finest_fit(rings, crease_angle, progress)
        elif progress is not None:
            progress(1.0)
        return self._finest[key]

    def _finest_fit(self, rings, crease_angle, progress=None):
        t0 = time.perf_counter()
        nv = len(self.v)
        st = ScaleStats(scale_m=0.0)
        k = _kernels()
        aptr, aind = self.adjacency()
        cn, cos = self._crease(crease_angle)
        out, ref = np.zeros((nv, 6)), np.zeros((nv, 3))
        order, state, count = np.zeros(nv, np.int8), np.zeros(nv, np.int8), np.zeros(nv, np.int64)
        ids = np.arange(nv, dtype=np.int64)
        _in_parts(nv, lambda part: k.ring_fits(self.v, self.n0, aptr, aind, ids[part], rings, cn, cos, _RING_CAP,
                                               out, ref, order, state, count), progress)
        # orientation reference of every fit: normals averaged over the ring, which follows the
        # surface (a ball can straddle both sides of a thin shell and average to nothing)
        self._ref[rings] = ref
        h, k1, k2, n = out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy(), out[:, 3:6].copy()
        flat = order == 0  # too few points for any fit
        bad = ~(np.isfinite(h) & np.isfinite(k1) & np.isfinite(k2)) & ~flat
        flat |= bad
        for o in (h, k1, k2):
            o[flat] = 0.0
        n[flat] = self.n0[flat]
        st.reduced_order, st.flat_fallback, st.nonfinite = int((order == 2).sum()), int(flat.sum()), int(bad.sum())
        st.crease_filtered = int(((state == CREASE_FILTERED) & ~flat).sum())
        st.neighbours_median = float(np.median(count)) if nv else 0.0
        st.seconds = time.perf_counter() - t0
        return h, k1, k2, n, st

    def _ball_fit(self, rho, max_neighbours, rings, crease_angle, progress=None):
        """The implicit quadric fit at radius rho (metres), kd-tree order, where the ball holds
        at least _BLEND_START points: (H, k1, k2, fitted (nv,) bool, stats).

        Cost does not grow with the scale: a ball expected to hold more than max_neighbours
        vertices is fitted to one point per cell of a grid sized to hold about that many (the
        vertex nearest the cell's centroid, with the cell's area), and a scale whose balls hold
        more than _CENTRES_FROM points is fitted at centres _CENTRE_SPACING * rho apart only, read
        back at every vertex by moving least squares (a scale's value is smooth over much less
        than its radius)."""
        t0 = time.perf_counter()
        k = _ball_kernels()
        nv = len(self.v)
        # the finest fit's normals: far closer to the surface's than the mesh's vertex normals
        # (the fit's normal term is then exact to 1e-5 on a 20k-face sphere, 0.1 % with these)
        normals = self.finest(rings, crease_angle)[3]
        ref = self._ref[rings]
        cn, cos = self._crease(crease_angle)
        st = ScaleStats(scale_m=float(rho))
        expected = float(np.median(self.expected_points(rho)))
        pid, parea = np.arange(nv, dtype=np.int64), self.area
        if expected > max_neighbours:
            pid, parea = voxel_samples(self.v, normals, self.area, rho * np.sqrt(_CELLS_PER_AREA * np.pi / max_neighbours))
        cid = np.arange(nv, dtype=np.int64)
        if expected > _CENTRES_FROM:
            few, _ = voxel_samples(self.v, normals, self.area, _CENTRE_SPACING * rho)
            cid = few if len(few) < _CENTRES_SHARE * nv else cid
        pcn = cn[pid] if len(cn) > 1 else cn
        ccn = cn[cid] if len(cn) > 1 else np.zeros((len(cid), 3), np.float32)
        g = grid(self.v[pid], rho)
        out, coef = np.empty((len(cid), 3)), np.empty((len(cid), 10))
        state, count = np.zeros(len(cid), np.int8), np.zeros(len(cid), np.int64)
        cv, cn0, cref = self.v[cid], normals[cid], ref[cid]
        pv, pn = self.v[pid], normals[pid]
        fits = progress if len(cid) == nv or progress is None else (lambda x: progress(0.8 * x))
        _in_parts(len(cid), lambda part: k.ball_fits(
            cv[part], cn0[part], cref[part], ccn[part], cid[part], pv, pn, parea, pcn, pid, *g, rho,
            max_neighbours, cos, GRADIENT, out[part], coef[part], state[part], count[part]), fits)
        ok = (count >= _BLEND_START) & np.isfinite(out).all(1) & (state != CREASE_FEW)
        st.nonfinite = int(((count >= _BLEND_START) & ~np.isfinite(out).all(1)).sum())
        # too few points on this side of a crease (a face vertex by a corner): the finest fit,
        # filtered on its ring, reads that side
        st.crease_filtered = int(((state == CREASE_FILTERED) & ok).sum())
        st.centres = len(cid)
        st.neighbours_median = float(np.median(np.minimum(count, max_neighbours))) if len(count) else 0.0
        if len(cid) == nv:
            h, k1, k2, fitted = out[:, 0], out[:, 1], out[:, 2], ok
        else:
            radius = _CENTRE_REACH * _CENTRE_SPACING * rho
            res, weight = np.zeros((nv, 3)), np.zeros(nv)
            g = grid(cv, radius)
            vcn = cn if len(cn) > 1 else np.zeros((nv, 3), np.float32)
            _in_parts(nv, lambda part: k.interpolate(self.v[part], normals[part], vcn[part], cv, cn0, ccn, cos, coef,
                                                     rho, ok, *g, radius, res[part], weight[part]),
                      None if progress is None else (lambda x: progress(0.8 + 0.2 * x)))
            h, k1, k2, fitted = res[:, 0], res[:, 1], res[:, 2], weight > 0
        st.min_ball_scale_m = self.min_ball_scale(_BLEND_FULL)
        st.seconds = time.perf_counter() - t0
        return h, k1, k2, fitted, st

    def ball(self, rho: float, max_neighbours: int = CurvatureOptions.max_neighbours,
             rings: int = CurvatureOptions.rings, crease_angle: float | None = None):
        """(H, k1, k2, stats) at radius rho (metres) alone, kd-tree order: where the ball holds
        few points the value blends into the finest fit at `rings` (evaluate() blends every
        scale by the smallest one's ball instead)."""
        h, k1, k2, fitted, st = self._ball_fit(rho, max_neighbours, rings, crease_angle)
        t = _blend_weight(self.expected_points(rho)) * fitted
        fh, fk1, fk2, *_ = self.finest(rings, crease_angle)
        out = [_blend(t, x, fx) for x, fx in ((h, fh), (k1, fk1), (k2, fk2))]
        st.finest_fallback, st.blended = int((t == 0).sum()), int(((t > 0) & (t < 1)).sum())
        st.large_scale = int((rho * np.abs(out[0]) > _LARGE_RHO_KAPPA).sum())
        return (*out, st)

    def expected_points(self, rho: float) -> np.ndarray:
        """(n,) the points a ball of radius rho holds around each vertex at the local vertex
        density (pi rho^2 over the ring-averaged vertex area): the count the blend follows.
        Smooth where the mesh grades, unlike the count itself, which steps by whole rows."""
        if self._local_area is None:
            aptr, aind = self.adjacency()
            nv = len(self.v)
            adj = sp.csr_matrix((np.ones(len(aind)), aind, aptr), shape=(nv, nv))
            a = self.area * (self.total_area / max(nv, 1))  # m^2, with the vertex's own
            self._local_area = (adj @ a + a) / (np.diff(aptr) + 1)
        return np.pi * rho * rho / np.maximum(self._local_area, 1e-300)

    def min_ball_scale(self, points: int) -> float:
        """Radius (metres) of a disc holding `points` vertices at the mesh's mean vertex density."""
        return float(np.sqrt(points * self.total_area / max(len(self.v), 1) / np.pi))

    def evaluate(self, opts: CurvatureOptions, step=None, progress=None) -> CurvatureResult:
        """Every scale of opts, in the input vertex order; step(label) is called after each, and
        progress(done, total) as the work goes: done of total vertices of the loop running (the
        finest fit, then each world scale's), which restarts from 0 for each.

        All world scales share one blend weight per vertex towards the finest value, set by the
        smallest resolved scale's ball (its expected point count, and every scale's fit being
        defined there), so the channels of a bake switch together; a scale whose own weight is 0
        nearly everywhere is below the mesh's resolution and is the finest value everywhere."""
        opts = opts.validate()
        nv, ns = len(self.v), len(opts.scales)
        hs, k1s, k2s = (np.zeros((nv, ns)) for _ in range(3))
        if nv == 0:
            return CurvatureResult(np.asarray(opts.scales, np.float64), hs, k1s, k2s,
                                   np.zeros((0, 3)), [ScaleStats(s) for s in opts.scales], [])

        def part():  # a loop's fraction done, as progress(done, total) takes it
            return None if progress is None else (lambda x: progress(int(round(x * nv)), nv))

        fh, fk1, fk2, normals, fst = self.finest(opts.rings, opts.crease_angle, part())
        stats, fits = [], {}
        for j, rho in enumerate(opts.scales):
            if rho == 0:
                hs[:, j], k1s[:, j], k2s[:, j] = fh, fk1, fk2
                stats.append(fst)
            else:
                *fit, st = self._ball_fit(rho, opts.max_neighbours, opts.rings, opts.crease_angle, part())
                fits[j] = fit
                stats.append(st)
            if step is not None:
                step(scale_label(rho))
        # a scale is resolved where its own blend weight is positive on more than 1 % of the
        # vertices; the smallest resolved one sets the weight of all (so a resolved scale never
        # reads as below the resolution)
        own = {j: _blend_weight(self.expected_points(opts.scales[j])) * fits[j][3] for j in fits}
        resolved = [j for j in fits if (own[j] > 0).mean() > 1 - _BELOW_RESOLUTION]
        t = np.zeros(nv)
        if resolved:
            t = own[min(resolved, key=lambda j: opts.scales[j])].copy()
            for j in resolved:
                t *= fits[j][3]
        for j, (h, k1, k2, fitted) in fits.items():
            tj = t if j in resolved else np.zeros(nv)
            hs[:, j], k1s[:, j], k2s[:, j] = _blend(tj, h, fh), _blend(tj, k1, fk1), _blend(tj, k2, fk2)
            st = stats[j]
            st.finest_fallback, st.blended = int((tj == 0).sum()), int(((tj > 0) & (tj < 1)).sum())
            st.large_scale = int((opts.scales[j] * np.abs(hs[:, j]) > _LARGE_RHO_KAPPA).sum())
        for j, st in enumerate(stats):
            st.H_percentiles = {str(p): float(v) for p, v in zip((1, 5, 50, 95, 99),
                                                                  np.percentile(hs[:, j], (1, 5, 50, 95, 99)))}
        back = self.inv
        return CurvatureResult(np.asarray(opts.scales, np.float64), hs[back], k1s[back], k2s[back],
                               normals[back], stats, _warnings(stats, nv, resolved))


def _blend_weight(cnt: np.ndarray) -> np.ndarray:
    """Expected ball point counts -> weight of the ball's own value: 0 below _BLEND_START points,
    1 from _BLEND_FULL, a smoothstep between (no per-vertex switch where the mesh coarsens)."""
    t = np.clip((cnt - _BLEND_START) / (_BLEND_FULL - _BLEND_START), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _blend(t, value, finest):
    """t * value + (1 - t) * finest, exactly finest where t = 0 (value may be undefined there)."""
    return np.where(t > 0, t * np.where(t > 0, value, 0.0) + (1 - t) * finest, finest)


def scale_label(scale_m: float) -> str:
    """How progress and warnings name a scale: "finest scale", "scale 4 mm"."""
    return "finest scale" if scale_m == 0 else f"scale {scale_m * 1e3:g} mm"


def _mm(scale_m: float) -> str:
    return f"{scale_m * 1e3:.3g} mm"


def _warnings(stats: list[ScaleStats], nv: int, resolved: list[int]) -> list[str]:
    """At most one W110 line for all scales: each kind of fallback counted once, not per vertex
    and not per scale; every part names its own scales."""
    parts = []
    fine = [st for st in stats if st.scale_m == 0]
    if fine and fine[0].flat_fallback:
        parts.append(f"at the finest scale {fine[0].flat_fallback} of {nv} vertices have too few neighbours "
                     "for any fit (isolated or sliver) and were set to 0")
    balls = [st for st in stats if st.scale_m > 0]
    below = [st for j, st in enumerate(stats) if st.scale_m > 0 and j not in resolved]
    shared = [stats[j] for j in resolved]
    if below:
        one = len(below) == 1
        parts.append(f"{_scales(below)} {'is' if one else 'are'} below the mesh's resolution (fewer than "
                     f"{_BLEND_START} vertices within the scale nearly everywhere) and "
                     f"{'takes' if one else 'take'} the finest-scale value")
    if shared and (shared[0].finest_fallback or shared[0].blended):
        smallest = min(st.scale_m for st in shared)
        parts.append(f"{shared[0].finest_fallback} of {nv} vertices take the finest-scale value and "
                     f"{shared[0].blended} more blend towards it at {_scales(shared)}, every scale together (fewer than "
                     f"{_BLEND_FULL} vertices within {_mm(smallest)}: the mesh is coarser than the scale; "
                     f"balls need about {shared[0].min_ball_scale_m * 1e3:.3g} mm or more here)")
    large = [st for st in balls if st.large_scale > 0.01 * nv]
    if large:
        parts.append(", ".join(f"{st.large_scale} of {nv} vertices at {_mm(st.scale_m)}" for st in large)
                     + f" have scale*|H| > {_LARGE_RHO_KAPPA}: the scale is large against the shape there "
                     "(or they sit on sharp edges) and reads the quadric fitted over the ball")
    if not parts:
        return []
    return [warning("W110", "curvature: " + "; ".join(parts))]


def _scales(stats: list[ScaleStats]) -> str:
    """"scale 4 mm", "scales 2.17, 1.75 and 1.47 mm"."""
    mm = [f"{st.scale_m * 1e3:.3g}" for st in stats]
    if len(mm) == 1:
        return f"scale {mm[0]} mm"
    return f"scales {', '.join(mm[:-1])} and {mm[-1]} mm"


def curvature(vertices: np.ndarray, faces: np.ndarray,
              opts: CurvatureOptions = CurvatureOptions(), step=None) -> CurvatureResult:
    """Multiscale curvature of a triangle mesh; see the module docstring.

    vertices (n, 3) float64 metres, faces (m, 3) int; step(label) reports each finished scale.
    """
    opts = opts.validate()
    return CurvatureEstimator(vertices, faces).evaluate(opts, step)

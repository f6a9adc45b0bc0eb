"""Local thickness of a source mesh: the distance from each vertex to the opposite surface, by inward rays.

``thickness(source, normals, opts)`` casts, from every source vertex P with unit outward normal n,
``rays`` rays into the surface and returns a robust statistic of their first-hit distances
(metres, one value per vertex).  The texture bake then transfers these per-vertex values to the
low poly's atlas exactly as it transfers curvature (cdrf_bake.geometry.bake.bake), so the thickness
texture shares the curvature's UVs, padding and coverage.

Two estimators (``ThicknessOptions.mode``):

* ``"normal"`` (default): the distance along −n.  One ray along −n and ``rays − 1`` on a ring of
  half-angle ``NORMAL_CONE`` (4°) around it, the ring's phase turned per vertex by the golden
  angle (deterministic jitter: neighbouring vertices probe different directions); the **median**
  of the hits.  The ring makes one bad ray (a bump, a crack, a hole a ray slips through) an outlier
  the median ignores; its 4° bias is cos 4° = 0.9976 at worst (a sphere reads 2r·cos 4° on the
  ring, a slab w/cos 4°), so along −n a sphere gives 2r and a slab its width within 0.25 %.
* ``"cone"``: **cone-averaged** thickness, what Substance's and Marmoset's bakers call thickness:
  the **mean** hit distance over rays spread uniformly in solid angle over a cone of half-angle
  ``CONE_ANGLE`` (30°).  Smoother, and lower than the distance along −n on curved parts (a sphere:
  2r·(1 + cos 30°)/2 = 0.933 · 2r); labelled so in the manifest (``stats.thickness.mode``).

A ray starts ``START_OFFSET`` × the mean edge length inside the surface (so it cannot hit its own
vertex's faces) and reaches ``reach`` (default: the source's bounding-box diagonal, which no
distance inside it can exceed); that offset is added back to its distance.  A vertex needs at least
half its rays to hit (``min_hits``); otherwise -- its rays leave through an opening or a hole --
it is a **miss** and takes the value of the nearest vertex (Euclidean, in the same connected
component) whose rays did hit.  A component none of whose vertices hit anything (an open sheet, a
single plane) gets **0**, which ``KHR_materials_volume`` reads as thin-walled.  The result is
always finite and >= 0; ``ThicknessStats`` counts the misses.

Conventions: metres; normals point outwards (the Mesh's counter-clockwise faces); deterministic
(embree returns the first hit per ray; chunks of rays run on two threads but write disjoint rows;
every reduction runs in a fixed order).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.core.threads import threads

MODES = ("normal", "cone")
NORMAL_CONE = np.radians(4.0)   # "normal": the ring's half-angle around -n
CONE_ANGLE = np.radians(30.0)   # "cone": the cone's half-angle
START_OFFSET = 1e-3             # rays start this many mean edge lengths inside the surface
_CHUNK = 1 << 15                # rays per embree call (two threads, as the bake's transfer)
_THREADS = 2
_GOLDEN = np.pi * (3.0 - np.sqrt(5.0))  # golden angle: the per-vertex ring phase and the cone's spiral


@dataclass(frozen=True)
class ThicknessOptions:
    """Options of the thickness stage (module docstring).

    mode: "normal" (median along -n, a 4 degree ring) or "cone" (mean over a 30 degree cone).
    rays: rays per vertex (>= 1; "normal" uses one along -n and the rest on the ring).
    reach: ray length in metres; None = the source's bounding-box diagonal.
    """

    mode: str = "normal"
    rays: int = 9
    reach: float | None = None

    def validate(self) -> "ThicknessOptions":
        if self.mode not in MODES:
            raise InputError(f"--thickness must be one of {', '.join(MODES)} (got {self.mode!r})")
        if not (isinstance(self.rays, (int, np.integer)) and not isinstance(self.rays, bool) and 1 <= self.rays <= 256):
            raise InputError(f"thickness rays must be an integer from 1 to 256 (got {self.rays!r})")
        if self.reach is not None and not (np.isfinite(self.reach) and self.reach > 0):
            raise InputError(f"thickness reach must be a positive length in metres (got {self.reach!r})")
        return self

    @property
    def min_hits(self) -> int:
        """Hits a vertex needs to be measured (more than half its rays, at least one)."""
        return self.rays // 2 + 1


@dataclass(frozen=True)
class ThicknessStats:
    """What the thickness stage did; lengths in metres, times in seconds."""

    mode: str
    rays_per_vertex: int
    vertices: int
    rays: int
    ray_hits: int
    miss_vertices: int     # fewer than min_hits hits: filled from the nearest measured vertex
    unfilled_vertices: int  # misses in a component with no measured vertex: 0
    reach_m: float
    min_m: float
    median_m: float
    max_m: float
    seconds: float

    def as_dict(self) -> dict:
        return asdict(self)


def thickness(source: Mesh, normals: np.ndarray | None = None,
              opts: ThicknessOptions = ThicknessOptions()) -> tuple[np.ndarray, ThicknessStats]:
    """Per-vertex thickness of ``source`` (module docstring): ((n,) float64 metres >= 0, stats).

    normals: (n, 3) unit outward vertex normals (the curvature stage's fitted ones); None =
    area-weighted vertex normals.  ``source`` is not modified.
    """
    from cdrf_bake.geometry.repair import vertex_normals
    from cdrf_bake.geometry.transfer import Source, check_mesh

    opts = opts.validate()
    check_mesh(source, "source")
    t0 = time.perf_counter()
    n = vertex_normals(source) if normals is None else np.asarray(normals, np.float64)
    if n.shape != source.vertices.shape:
        raise InputError(f"thickness: normals must be (n_vertices, 3) = {source.vertices.shape} (got {n.shape})")
    n = _unit(np.nan_to_num(n))
    reach = float(opts.reach if opts.reach is not None else max(source.bbox_diagonal, 1e-12))
    src = Source(source, np.zeros((len(source.vertices), 1)))
    v, f = src.V, src.F
    offset = START_OFFSET * float(np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1).mean())

    d = _ray_distances(src.scene, v, n, opts, offset, reach)  # (n, rays), inf = miss
    hits = np.isfinite(d)
    measured = hits.sum(1) >= opts.min_hits
    out = np.zeros(len(v))
    if opts.mode == "normal":
        out[measured] = _median_finite(d[measured])
    else:
        out[measured] = np.where(hits[measured], d[measured], 0.0).sum(1) / hits[measured].sum(1)
    out, unfilled = _fill_misses(v, f, out, measured)
    got = out[measured] if measured.any() else np.zeros(1)
    stats = ThicknessStats(
        mode=opts.mode, rays_per_vertex=opts.rays, vertices=len(v), rays=int(d.size), ray_hits=int(hits.sum()),
        miss_vertices=int((~measured).sum()), unfilled_vertices=unfilled, reach_m=reach,
        min_m=float(got.min()), median_m=float(np.median(got)), max_m=float(got.max()),
        seconds=round(time.perf_counter() - t0, 4))
    assert np.isfinite(out).all() and (out >= 0).all()
    return out, stats


def ray_directions(n: np.ndarray, opts: ThicknessOptions) -> np.ndarray:
    """(k, rays, 3) unit inward directions for outward normals n (k, 3) (module docstring)."""
    k, m = len(n), opts.rays
    e1, e2 = _frame(n)
    idx = np.arange(m)
    if opts.mode == "normal":
        theta = np.where(idx == 0, 0.0, NORMAL_CONE)
        phase = (np.arange(k) * _GOLDEN)[:, None]
        phi = phase + 2 * np.pi * np.maximum(idx - 1, 0) / max(m - 1, 1)
    else:  # uniform in solid angle over the cone: cos(theta) uniform in [cos(a), 1], a golden spiral
        cos_t = 1.0 - (idx + 0.5) / m * (1.0 - np.cos(CONE_ANGLE))
        theta = np.arccos(cos_t)
        phi = (np.arange(k) * _GOLDEN)[:, None] + idx * _GOLDEN
    theta = np.broadcast_to(theta, (k, m))
    st, ct = np.sin(theta), np.cos(theta)
    return -(ct[..., None] * n[:, None] + (st * np.cos(phi))[..., None] * e1[:, None]
             + (st * np.sin(phi))[..., None] * e2[:, None])


def _ray_distances(scene, v, n, opts, offset, reach) -> np.ndarray:
    """(n, rays) first-hit distances from each vertex (offset added back), inf where a ray misses."""
    dirs = ray_directions(n, opts).reshape(-1, 3)
    origins = np.repeat(v, opts.rays, axis=0) + offset * dirs
    out = np.full(len(dirs), np.inf)

    def run(sl: slice) -> None:  # chunks write disjoint rows: the result does not depend on the threads
        r = scene.run(origins[sl].astype(np.float32), dirs[sl].astype(np.float32),
                      dists=np.full(len(dirs[sl]), reach, np.float32), output=1)
        hit = np.asarray(r["primID"]) >= 0
        out[sl][hit] = np.asarray(r["tfar"], np.float64)[hit] + offset

    with ThreadPoolExecutor(threads(_THREADS)) as pool:
        list(pool.map(run, [slice(s, s + _CHUNK) for s in range(0, len(dirs), _CHUNK)]))
    return out.reshape(len(v), opts.rays)


def _median_finite(d: np.ndarray) -> np.ndarray:
    """Row medians over the finite entries (every row has at least one)."""
    s = np.sort(d, axis=1)  # inf last
    k = np.isfinite(s).sum(1)
    rows = np.arange(len(s))
    return 0.5 * (s[rows, (k - 1) // 2] + s[rows, k // 2])


def _fill_misses(v, f, values, measured) -> tuple[np.ndarray, int]:
    """Misses take the nearest measured vertex's value in their connected component; a component
    with none stays 0.  Returns (values, vertices left at 0)."""
    miss = ~measured
    if not miss.any():
        return values, 0
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    edges = np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(len(v), len(v)))
    _, comp = connected_components(graph, directed=False)
    has = np.zeros(comp.max() + 1, bool)
    has[comp[measured]] = True
    fill = miss & has[comp]
    if fill.any():
        # one tree over all components, each shifted along x beyond any distance inside another
        span = 4.0 * float(np.ptp(v, axis=0).max() + 1.0)
        shifted = v + (comp * span)[:, None] * np.array([1.0, 0.0, 0.0])
        _, j = cKDTree(shifted[measured]).query(shifted[fill])
        values = values.copy()
        values[fill] = values[measured][j]
    return values, int((miss & ~has[comp]).sum())


def _frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to each unit row of n and to each other."""
    a = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = _unit(np.cross(n, a))
    return e1, np.cross(n, e1)


def _unit(x: np.ndarray) -> np.ndarray:
    ln = np.linalg.norm(x, axis=1, keepdims=True)
    return np.where(ln > 0, x / np.where(ln > 0, ln, 1.0), [[0.0, 0.0, 1.0]])

"""Repair (``repair``) is vectorized numpy/scipy end to end, because the library
versions do not scale: trimesh.repair.fix_winding walks face pairs in Python
(9 s for the 100k-face dragon here) and igl.orient_outward orients by the
centroid, not by volume. Consistent winding is solved as connected components
of the orientation double cover of the manifold-edge face graph, then every
closed part is flipped to positive signed volume.
"""


from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.io.meshes import LoadOptions, LoadResult, load


@dataclass(frozen=True)
class _Topology:
    """Undirected edges of a triangle mesh, built once with one sort of the 3m half-edges.

    Half-edge h = 3 f + j runs from faces[f, j] to faces[f, (j + 1) % 3].
    """

    edge_of_half: np.ndarray     # (3m,) edge id of each half-edge
    forward: np.ndarray          # (3m,) the half-edge runs from the lower to the higher index
    edge_count: np.ndarray       # (e,) faces on each edge
    edge_first: np.ndarray       # (e,) first half-edge of each edge (in sorted order)
    half_sorted: np.ndarray      # (3m,) half-edges sorted by edge

    @staticmethod
    def of(faces: np.ndarray, n_vertices: int) -> "_Topology":
        a = faces.reshape(-1)
        b = faces[:, [1, 2, 0]].reshape(-1)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * np.int64(max(n_vertices, 1)) + hi
        order = np.argsort(key, kind="stable")
        sk = key[order]
        new = np.ones(len(sk), dtype=bool)
        new[1:] = sk[1:] != sk[:-1]
        starts = np.flatnonzero(new)
        edge_of_half = np.empty(len(sk), dtype=np.int64)
        edge_of_half[order] = np.cumsum(new) - 1
        count = np.diff(np.append(starts, len(sk)))
        return _Topology(edge_of_half, a < b, count, starts, order)

    @property
    def boundary_edges(self) -> int:
        return int((self.edge_count == 1).sum())

    @property
    def non_manifold_edges(self) -> int:
        return int((self.edge_count > 2).sum())

    def components(self, n_faces: int) -> tuple[int, np.ndarray]:
        """(count, (m,) label) of the faces connected through shared edges (any number of faces)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        if n_faces == 0:
            return 0, np.zeros(0, dtype=np.int64)
        face = np.arange(3 * n_faces) // 3
        first_face = face[self.half_sorted[self.edge_first]][self.edge_of_half]
        g = coo_matrix((np.ones(3 * n_faces, dtype=np.int8), (face, first_face)), shape=(n_faces, n_faces))
        n, label = connected_components(g, directed=False)
        return int(n), label.astype(np.int64)

    def manifold_pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f1, f2, consistent) for every edge with exactly two faces."""
        two = np.flatnonzero(self.edge_count == 2)
        h1 = self.half_sorted[self.edge_first[two]]
        h2 = self.half_sorted[self.edge_first[two] + 1]
        # neighbours agree when they run along the shared edge in opposite directions
        return h1 // 3, h2 // 3, self.forward[h1] != self.forward[h2]


@dataclass
class MeshStats:
    """What ``inspect`` shows of a mesh as it is (topology by vertex index, no welding)."""

    vertices: int
    faces: int
    bbox_min: list
    bbox_max: list
    bbox_diagonal: float
    components: int
    boundary_edges: int
    non_manifold_edges: int
    has_uv: bool

    def as_dict(self) -> dict:
        return asdict(self)


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """(n, 3) float64 area-weighted unit vertex normals, averaged over coincident positions
    (so vertices split at a UV seam stay smooth); (0, 0, 1) where no face has area."""
    key, inv = np.unique(mesh.vertices, axis=0, return_inverse=True)
    inv = inv.ravel()
    f = inv[mesh.faces]
    fn = np.cross(key[f[:, 1]] - key[f[:, 0]], key[f[:, 2]] - key[f[:, 0]])  # |fn| = 2 area
    n = np.stack([np.bincount(f.ravel(), np.repeat(fn[:, c], 3), len(key)) for c in range(3)], 1)
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    n[ok] /= length[ok, None]
    n[~ok] = (0.0, 0.0, 1.0)
    return n[inv]


#: a crease's faces are flat beside it: each has another edge bending less than this (or only creases)
CREASE_FLAT_DEG = 2.0


class Creases(NamedTuple):
    """Corner normals split at a mesh's hard edges (:func:`crease_normals`).

    normals: (m, 3, 3) float64 unit normal per face corner; sharp_edges: edges that are creases;
    split_vertices: vertices whose faces fall into two or more smooth sectors (each keeps one normal
    per sector); zone: (n,) bool, the vertices given their sector's normal (the split ones and
    ``rings`` rings around them), the others keep the smooth normal they were given.
    """

    normals: np.ndarray
    sharp_edges: int
    split_vertices: int
    zone: np.ndarray


def crease_normals(mesh: Mesh, angle: float, smooth: np.ndarray | None = None, rings: int = 3) -> Creases | None:
    """Corner normals split where the surface folds: None when nothing splits at ``angle``.

    An edge is a crease when its two faces' normals differ by more than ``angle`` (radians) and
    each face is flat beside it (another of its edges bends less than CREASE_FLAT_DEG) or
    faceted (both its other edges bend more than ``angle``): scan noise bends every edge around
    it a little, a CAD part's faces are flat up to the fold (measured on the corpus: docs/bake.md,
    "Creases").  Edges of three or more faces are creases too.  Around each vertex the faces
    joined through non-crease edges form a sector; a corner's normal is the area-weighted mean
    of its sector's face normals (the face normal itself where a sector is one flat face).  Only
    vertices within ``rings`` rings of a split vertex (``zone``) take it; elsewhere a corner
    keeps its vertex's ``smooth`` (n, 3) normal (default :func:`vertex_normals`), so a smooth
    surface with a few folds changes only near them.  A library alternative does not fit:
    trimesh.graph.smooth_shade splits whole connected patches (a crease fading out into a smooth
    region splits nothing) and igl.per_corner_normals compares face normals, not edges.
    """
    v, f = mesh.vertices, mesh.faces
    m = len(f)
    topo = _Topology.of(f, len(v))
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])        # |cross| = 2 area
    length = np.linalg.norm(cross, axis=1)
    unit = cross / np.where(length > 0, length, 1.0)[:, None]
    two = np.flatnonzero(topo.edge_count == 2)
    h1, h2 = topo.half_sorted[topo.edge_first[two]], topo.half_sorted[topo.edge_first[two] + 1]
    bend = np.where(topo.edge_count > 2, np.pi, 0.0)                # non-manifold: a crease; boundary: none
    bend[two] = np.arccos(np.clip(np.einsum("ij,ij->i", unit[h1 // 3], unit[h2 // 3]), -1.0, 1.0))
    # a boundary edge beside a fold says nothing: it is neither flat nor folded
    as_flat = np.where(topo.edge_count == 1, np.pi, bend)[topo.edge_of_half].reshape(m, 3)
    as_fold = bend[topo.edge_of_half].reshape(m, 3)

    def flat_beside(h):
        f, j, k = h // 3, (h + 1) % 3, (h + 2) % 3
        flat = np.minimum(as_flat[f, j], as_flat[f, k]) < np.radians(CREASE_FLAT_DEG)
        return flat | (np.minimum(as_fold[f, j], as_fold[f, k]) > angle)

    sharp = bend > angle
    sharp[two] &= flat_beside(h1) & flat_beside(h2)
    sector = _sectors(f, h1[~sharp[two]], h2[~sharp[two]])
    corner_vertex = f.reshape(-1)
    # the distinct (vertex, sector) pairs, as one sorted int64 key each (np.unique over rows, or numpy
    # 2.4's hashed np.unique of the keys, takes 0.6-0.8 s on the dragon's 300k corners; a sort 0.02 s)
    key = np.sort(corner_vertex.astype(np.int64) * (3 * m) + sector)
    pair_vertex = key[np.r_[True, key[1:] != key[:-1]]] // (3 * m)
    # a vertex on a crease with two sectors or more (not a bow-tie of two fans meeting at a point)
    h = topo.half_sorted[topo.edge_first[np.flatnonzero(sharp)]]
    on_crease = np.zeros(len(v), bool)
    on_crease[corner_vertex[np.r_[h, h - h % 3 + (h % 3 + 1) % 3]]] = True
    split = (np.bincount(pair_vertex, minlength=len(v)) > 1) & on_crease
    if not split.any():
        return None
    summed = np.stack([np.bincount(sector, np.repeat(cross[:, c], 3), 3 * m) for c in range(3)], 1)
    normals = _unit_rows(summed[sector]).reshape(m, 3, 3)
    zone = _dilate(f, split, rings)
    base = vertex_normals(mesh) if smooth is None else np.asarray(smooth, np.float64)
    normals = np.where(zone[f][..., None], normals, base[f])
    return Creases(normals, int(sharp.sum()), int(split.sum()), zone)


def _sectors(faces: np.ndarray, h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """(3m,) label of each corner's sector: corners of one vertex joined across the edges (h1, h2),
    the two half-edges of each smooth edge (half-edge h = 3 f + j runs from corner h to the next)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    corner_vertex = faces.reshape(-1)
    to1, to2 = h1 - h1 % 3 + (h1 % 3 + 1) % 3, h2 - h2 % 3 + (h2 % 3 + 1) % 3  # the corners they run to
    # h1 runs a -> b: its corners are a (h1) and b (to1); h2's are its own two, in either winding
    same = corner_vertex[h1] == corner_vertex[h2]
    rows = np.r_[h1, to1]
    cols = np.r_[np.where(same, h2, to2), np.where(same, to2, h2)]
    n = 3 * len(faces)
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _dilate(faces: np.ndarray, mask: np.ndarray, rings: int) -> np.ndarray:
    """(n,) bool: ``mask`` grown by ``rings`` rings of faces."""
    out = mask.copy()
    for _ in range(rings):
        out[faces[out[faces].any(axis=1)].reshape(-1)] = True
    return out


def _unit_rows(n: np.ndarray) -> np.ndarray:
    """Rows made unit; a zero row becomes (0, 0, 1)."""
    length = np.linalg.norm(n, axis=1)
    ok = length > 0
    out = np.tile([0.0, 0.0, 1.0], (len(n), 1))
    out[ok] = n[ok] / length[ok, None]
    return out


def describe(mesh: Mesh) -> MeshStats:
    """Counts, bounding box (metres), edge-connected components, boundary and non-manifold edges.

    Topology is taken by vertex index as the mesh is: a triangle soup (STL)
    shows every edge as boundary until ``repair`` welds it. ``repair(mesh).report``
    lists what repair would change.
    """
    _check_mesh(mesh)
    topo = _Topology.of(mesh.faces, len(mesh.vertices))
    lo, hi = mesh.bounds
    return MeshStats(len(mesh.vertices), len(mesh.faces), lo.tolist(), hi.tolist(), mesh.bbox_diagonal,
                     topo.components(len(mesh.faces))[0], topo.boundary_edges, topo.non_manifold_edges,
                     mesh.corner_uv is not None)


# --- repair ------------------------------------------------------------------

@dataclass(frozen=True)
class RepairOptions:
    """Options of the repair stage; the CLI reads its defaults from here.

    weld_tolerance: vertices closer than this times the bounding box diagonal
        (of the referenced vertices) are merged; a face narrower than this (height over its longest edge)
        is zero-area. 0 welds exact duplicates only.
    orient: make the winding consistent across each edge-connected patch.
    outward: flip each closed part whose signed volume is negative. Parts are
        judged one by one, so the inner shell of a hollow solid is turned
        outward too; open parts keep the winding of their majority of faces.
    """

    weld_tolerance: float = 1e-7
    orient: bool = True
    outward: bool = True

    def validate(self) -> "RepairOptions":
        t = self.weld_tolerance
        if not (isinstance(t, (int, float, np.floating)) and np.isfinite(t) and 0 <= t < 1e-2):
            raise InputError(f"weld tolerance must be a number from 0 to 0.01 of the bbox diagonal (got {t})")
        return self


@dataclass
class RepairReport:
    """What repair did, and the topology of its result; ``as_dict()`` for JSON.

    zero_area_faces_removed includes faces whose corners welded together;
    duplicate_faces_removed counts faces on the same three vertices as an
    earlier face, in either winding (of which duplicate_faces_opposite were
    wound the other way: double-sided sheets). components are edge-connected;
    closed_components have every edge on exactly two faces and are oriented
    (watertight parts). non_orientable_patches (Moebius-like) keep their winding.
    """

    vertices_in: int
    vertices_out: int
    faces_in: int
    faces_out: int
    weld_distance_m: float
    welded_vertices: int
    zero_area_faces_removed: int
    duplicate_faces_removed: int
    duplicate_faces_opposite: int
    unreferenced_vertices_removed: int
    faces_flipped_for_consistency: int
    parts_reoriented_outward: int
    components: int
    closed_components: int
    boundary_edges: int
    non_manifold_edges: int
    non_orientable_patches: int
    seconds: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def changed(self) -> bool:
        """Whether repair changed anything at all."""
        return bool(self.welded_vertices or self.zero_area_faces_removed or self.duplicate_faces_removed
                    or self.unreferenced_vertices_removed or self.faces_flipped_for_consistency
                    or self.parts_reoriented_outward)


@dataclass(frozen=True)
class RepairResult:
    """The repaired mesh, its report and the maps back to the input mesh.

    to_input:      (n_out,) int64, an input vertex at the same position as each output vertex
                   (the lowest-numbered one it was welded from): out.vertices[i] == in.vertices[to_input[i]]
    from_input:    (n_in,) int64, the output vertex of each input vertex, -1 if it was dropped
    face_to_input: (m_out,) int64, the input face each output face comes from (it may be re-wound)
    """

    mesh: Mesh
    report: RepairReport
    to_input: np.ndarray
    from_input: np.ndarray
    face_to_input: np.ndarray


def repair(mesh: Mesh, opts: RepairOptions = RepairOptions()) -> RepairResult:
    """Weld, drop degenerate/duplicate faces and unreferenced vertices, orient; never mutates ``mesh``.

    Steps, in order: weld vertices within weld_tolerance x bbox diagonal; drop
    faces that collapsed or have zero area; drop duplicate faces (same vertex
    set, either winding; the first is kept); drop unreferenced vertices; make
    winding consistent per patch (keeping the majority's winding); flip closed
    parts with negative volume. Both UV sets (corner_uv, material_uv) and the input's normals
    (corner_normals) follow their faces. Raises
    InputError if ``mesh`` is invalid or nothing is left.
    """
    t0 = time.perf_counter()
    opts.validate()
    _check_mesh(mesh)
    v, f = mesh.vertices, mesh.faces
    n_in, m_in = len(v), len(f)
    referenced = np.zeros(n_in, dtype=bool)
    referenced[f.reshape(-1)] = True  # a stray unreferenced vertex must not widen the tolerance
    distance = opts.weld_tolerance * Mesh(v[referenced], f[:0]).bbox_diagonal

    rep = _weld(v, distance)                            # (n_in,) representative input vertex
    fw = rep[f]
    degenerate = _zero_area(v, fw, distance)
    kept = np.flatnonzero(~degenerate)
    unique, opposite = _first_unique_faces(fw[kept], n_in)
    kept = kept[unique]
    if len(kept) == 0:
        raise InputError(f"repair: all {m_in} faces are degenerate (zero area): nothing is left", code="E104")

    used = np.zeros(n_in, dtype=bool)
    used[fw[kept].reshape(-1)] = True
    to_input = np.flatnonzero(used)
    new_index = np.full(n_in, -1, dtype=np.int64)
    new_index[to_input] = np.arange(len(to_input))
    from_input = new_index[rep]
    faces = new_index[fw[kept]]
    vertices = v[to_input]

    topo = _Topology.of(faces, len(vertices))
    n_comp, comp = topo.components(len(faces))
    flip, flipped, non_orientable, orientable = _consistent_winding(topo, len(faces), opts.orient)
    closed = _closed_components(topo, comp, n_comp, orientable)
    outward = np.zeros(n_comp, dtype=bool)
    if opts.outward:
        outward = closed & (_component_volumes(vertices, faces, flip, comp, n_comp) < 0)
    flip ^= outward[comp]
    faces = np.where(flip[:, None], faces[:, [0, 2, 1]], faces)
    corner_uv = _follow(mesh.corner_uv, kept, flip)
    material_uv = corner_uv if mesh.material_uv is mesh.corner_uv else _follow(mesh.material_uv, kept, flip)
    corner_normals = _follow(mesh.corner_normals, kept, flip)

    n_welded = int((rep != np.arange(n_in)).sum())
    report = RepairReport(
        vertices_in=n_in, vertices_out=len(vertices), faces_in=m_in, faces_out=len(faces),
        weld_distance_m=float(distance), welded_vertices=int(n_welded),
        zero_area_faces_removed=int(degenerate.sum()),
        duplicate_faces_removed=int(m_in - degenerate.sum() - len(kept)),
        duplicate_faces_opposite=int(opposite),
        unreferenced_vertices_removed=int(n_in - n_welded - len(vertices)),
        faces_flipped_for_consistency=int(flipped), parts_reoriented_outward=int(outward.sum()),
        components=n_comp, closed_components=int(closed.sum()),
        boundary_edges=topo.boundary_edges, non_manifold_edges=topo.non_manifold_edges,
        non_orientable_patches=int(non_orientable), seconds=time.perf_counter() - t0,
    )
    return RepairResult(Mesh(vertices, faces, corner_uv, material_uv, corner_normals), report, to_input,
                        from_input, kept)


def load_and_repair(path, load_opts: LoadOptions = LoadOptions(), repair_opts: RepairOptions = RepairOptions(),
                    progress=None) -> tuple[LoadResult, RepairResult]:
    """``load`` then ``repair`` (progress(label), if given, called between); the repair maps refer to
    the loaded mesh's vertices.  Normals from an OBJ's smoothing groups are computed again on the
    repaired mesh (welded, without duplicate faces, consistently wound), since they follow the
    winding where a file's own normals do not."""
    loaded = load(path, load_opts)
    if progress is not None:
        progress("read")
    try:
        repaired = repair(loaded.mesh, repair_opts)
    except InputError as e:
        raise InputError(f"{path}: {e}", code=e.code) from None
    r = repaired.report
    if loaded.face_smoothing is None or not (r.welded_vertices or r.faces_out < r.faces_in
                                             or r.faces_flipped_for_consistency or r.parts_reoriented_outward):
        return loaded, repaired  # the faces, their corners and windings are the loaded ones
    from dataclasses import replace

    from cdrf_bake.io.obj_smoothing import group_normals

    mesh = repaired.mesh
    normals = group_normals(mesh.vertices, mesh.faces, loaded.face_smoothing[repaired.face_to_input])
    return loaded, replace(repaired, mesh=replace(mesh, corner_normals=normals))


def _follow(uv: np.ndarray | None, kept: np.ndarray, flip: np.ndarray) -> np.ndarray | None:
    """Corner values (UVs, normals) of the kept faces, re-wound where the face was flipped."""
    if uv is None:
        return None
    uv = uv[kept]
    return np.where(flip[:, None, None], uv[:, [0, 2, 1]], uv)


def _check_mesh(mesh: Mesh) -> None:
    """InputError unless ``mesh`` honours the Mesh contract."""
    v, f, uv = mesh.vertices, mesh.faces, mesh.corner_uv
    if not (isinstance(v, np.ndarray) and v.ndim == 2 and v.shape[1] == 3 and v.dtype == np.float64):
        raise InputError(f"mesh vertices must be an (n, 3) float64 array (got {getattr(v, 'shape', v)})")
    if not (isinstance(f, np.ndarray) and f.ndim == 2 and f.shape[1] == 3 and np.issubdtype(f.dtype, np.integer)):
        raise InputError(f"mesh faces must be an (m, 3) integer array (got {getattr(f, 'shape', f)})")
    if len(f) == 0:
        raise InputError("mesh has no faces", code="E104")
    if not np.isfinite(v).all():
        raise InputError("mesh has NaN or infinite vertex coordinates", code="E103")
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(f"mesh faces index vertices outside 0..{len(v) - 1}")
    if uv is not None and (not isinstance(uv, np.ndarray) or uv.shape != (len(f), 3, 2)):
        raise InputError(f"mesh corner_uv must be ({len(f)}, 3, 2) (got {getattr(uv, 'shape', uv)})")
    muv = mesh.material_uv
    if muv is not None and (not isinstance(muv, np.ndarray) or muv.shape != (len(f), 3, 2)):
        raise InputError(f"mesh material_uv must be ({len(f)}, 3, 2) (got {getattr(muv, 'shape', muv)})")


def _weld(v: np.ndarray, distance: float) -> np.ndarray:
    """(n,) int64: for each vertex, the lowest index of the vertices within ``distance`` of it
    (transitively). Exact duplicates are grouped by a hash of their coordinates (one sort of
    n integers); near ones by a k-d tree over the distinct positions only, so a triangle soup
    costs little more than an indexed mesh."""
    w = v + 0.0  # -0.0 -> 0.0, so signed zeros group together
    group, lowest, distinct = _exact_groups(w)
    if distance > 0 and len(distinct) > 1:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components
        from scipy.spatial import cKDTree

        pairs = cKDTree(distinct).query_pairs(distance, output_type="ndarray")
        if len(pairs):
            n = len(distinct)
            g = coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
            n_clusters, cluster = connected_components(g, directed=False)
            low = np.full(n_clusters, len(w), dtype=np.int64)
            np.minimum.at(low, cluster, lowest)
            group, lowest = cluster[group], low
    return lowest[group]


def _exact_groups(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(group of each row, lowest row index of each group, (g, 3) distinct rows) of equal rows."""
    bits = w.view(np.uint64)
    h = _mix(_mix(_mix(bits[:, 0]) + bits[:, 1]) + bits[:, 2])
    order = np.argsort(h)
    hs = h[order]
    new = np.ones(len(hs), dtype=bool)
    new[1:] = hs[1:] != hs[:-1]
    starts = np.flatnonzero(new)
    group = np.empty(len(hs), dtype=np.int64)
    group[order] = np.cumsum(new) - 1
    lowest = np.minimum.reduceat(order, starts) if len(order) else order
    if not (w[lowest][group] == w).all():  # a hash collision (about 1 in 10^6 for 4M rows): sort rows
        order = np.lexsort((w[:, 2], w[:, 1], w[:, 0]))
        sw = w[order]
        new[1:] = (sw[1:] != sw[:-1]).any(axis=1)
        starts = np.flatnonzero(new)
        group[order] = np.cumsum(new) - 1
        lowest = np.minimum.reduceat(order, starts)
    return group, lowest, w[lowest]


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finalizer, elementwise on uint64 (wrapping arithmetic)."""
    x = x ^ (x >> np.uint64(30))
    x = x * np.uint64(0xBF58476D1CE4E5B9)
    x = x ^ (x >> np.uint64(27))
    x = x * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _zero_area(v: np.ndarray, f: np.ndarray, distance: float) -> np.ndarray:
    """(m,) bool: corners welded together, or height over the longest edge <= ``distance``."""
    collapsed = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.sqrt(np.maximum.reduce([((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)]))
    return collapsed | (twice_area <= distance * longest)


def _first_unique_faces(f: np.ndarray, n_vertices: int) -> tuple[np.ndarray, int]:
    """(indices of the first face of each vertex set, in order; removed faces of opposite winding)."""
    s = np.sort(f, axis=1)
    if n_vertices < 2_000_000:  # the sorted triple packs into one int64 key
        n = np.int64(n_vertices)
        order = np.argsort((s[:, 0] * n + s[:, 1]) * n + s[:, 2], kind="stable")
    else:
        order = np.lexsort((s[:, 2], s[:, 1], s[:, 0]))
    ss = s[order]  # stable sorts: the first face leads its group
    new = np.ones(len(f), dtype=bool)
    new[1:] = (ss[1:] != ss[:-1]).any(axis=1)
    # winding parity relative to the sorted vertex order: two faces on one set agree iff equal
    parity = ((f[:, 0] > f[:, 1]).astype(np.int8) + (f[:, 1] > f[:, 2]) + (f[:, 0] > f[:, 2])) % 2
    leader = order[new][np.cumsum(new) - 1]          # the kept face of each sorted row
    opposite = int((parity[order][~new] != parity[leader][~new]).sum())
    return np.sort(order[new]), opposite


def _consistent_winding(topo: _Topology, m: int, enabled: bool):
    """(flip mask, faces flipped, non-orientable patches, orientable mask) making winding consistent.

    A patch is a set of faces connected through manifold edges. On the
    orientation double cover (face f as f+ and f-; consistent neighbours link
    f+ with g+, inconsistent ones f+ with g-), f+ and f- fall in different
    components exactly when the patch is orientable, and the component of f+
    tells which of the two windings f belongs to. Each patch keeps the winding
    of its majority of faces.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f1, f2, same = topo.manifold_pairs()
    a = np.concatenate([f1, f1 + m])
    b = np.concatenate([np.where(same, f2, f2 + m), np.where(same, f2 + m, f2)])
    g = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(2 * m, 2 * m))
    _, label = connected_components(g, directed=False)
    plus, minus = label[:m], label[m:]
    orientable = plus != minus
    patch = np.minimum(plus, minus)
    is_low = plus == patch
    n_patch = int(label.max()) + 1
    low_count = np.bincount(patch, weights=is_low & orientable, minlength=n_patch)
    size = np.bincount(patch, weights=orientable, minlength=n_patch)
    keep_low = 2 * low_count >= size
    flip = orientable & (is_low != keep_low[patch])
    if not enabled:
        flip[:] = False
    non_orientable = len(np.unique(patch[~orientable]))
    return flip, int(flip.sum()), non_orientable, orientable


def _closed_components(topo: _Topology, comp: np.ndarray, n_comp: int, orientable: np.ndarray) -> np.ndarray:
    """(c,) bool: every edge of the component is on exactly two faces, and it is orientable."""
    m = len(comp)
    face_ok = (topo.edge_count[topo.edge_of_half] == 2).reshape(m, 3).all(axis=1) & orientable
    bad = np.bincount(comp, weights=~face_ok, minlength=n_comp)
    return bad == 0


def _component_volumes(v, faces, flip, comp, n_comp) -> np.ndarray:
    """(c,) signed volume of each component with ``flip`` applied, m^3."""
    c = v - (v.min(0) + v.max(0)) / 2  # centring keeps the sum well conditioned
    a, b, d = c[faces[:, 0]], c[faces[:, 1]], c[faces[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, d)) / 6.0
    vol = np.where(flip, -vol, vol)
    return np.bincount(comp, weights=vol, minlength=n_comp)

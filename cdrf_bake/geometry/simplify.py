"""Simplify a mesh to a face budget, and measure the geometric error that cost.

Simplifiers (``SimplifyOptions.simplifier``):

* ``"auto"`` (the default) — ``"quality"`` for a mesh with UVs to keep (the input's own UVs,
  ``Mesh.material_uv``, which the asset keeps for the input's material; or ``corner_uv`` with
  ``keep_uv``), ``"fast"`` otherwise.  The stats name the one that ran.
* ``"fast"`` — fast-simplification (Forstmann's quadric-error decimator, Garland & Heckbert 1997),
  in an isolated worker like the others: the extension holds the GIL for the whole decimation,
  which would stall the bake's threads beside it (the curvature), and a worker costs ~0.02 s once
  the pipeline's worker server runs (~0.6 s to start it, paid once per process).  Boundaries are not locked and UVs are lost (the result says so in its
  warnings).  Its output is cleaned: zero-volume "fins" (two faces on the same three vertices
  with opposite orientation) are removed, exact duplicates and zero-area faces dropped,
  unreferenced vertices compacted.
* ``"quality"`` — pymeshlab's quadric edge collapse (VCG) with boundary, normal-flip and
  topology checks, run in an isolated worker (:mod:`cdrf_bake.core.isolate`) because pymeshlab aborts
  the process on some inputs.  Boundary vertices never move.  With corner UVs the mesh is cut
  along its UV seams first, so seams are boundaries too and keep every vertex, and vertices
  survive at their original positions (half-edge collapse), so every output corner keeps its
  exact original UV: no seam is crossed, no texture slides.  pymeshlab's own texture-aware
  filter was measured and rejected: it let faces straddle a seam on a two-chart plane.
  Both UV sets (``corner_uv`` and ``material_uv``) are cut along: each keeps its exact values.
  An input of TWO_STAGE_MIN_FACES or more and over TWO_STAGE_RATIO times its budget is first taken
  to PRE_FACTOR times the budget by
  meshoptimizer's simplifier (:func:`prereduce`: vertices unmoved, boundary and cut-seam vertices
  locked, so every promise above holds), in the same worker; pymeshlab's cost grows with the faces
  it collapses, and on 1.6M faces the one-stage pass took ~10x as long (docs/simplify.md).
* ``"none"`` — the input, unchanged, with zero error.

Budget: ``target_faces`` or ``ratio`` (fraction of faces kept); with neither, DEFAULT_TARGET_FACES
(a game-ready low poly for the bake stage).  A mesh already within the budget is returned as is.

Error: the symmetric Hausdorff distance between input and output surfaces, measured, not
estimated (``geometry.hausdorff``).  Lengths in metres; ``*_rel`` divide by the input's
bounding-box diagonal.  Same input and options, same output.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError, warning
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.hausdorff import hausdorff

SIMPLIFIERS = ("auto", "fast", "quality", "none")
DEFAULT_TARGET_FACES = 20_000  # game-ready low poly; larger meshes of the pipeline bake onto it
MIN_TARGET_FACES = 4           # a tetrahedron
# A face is degenerate when its height is below this fraction of its longest edge: collinear
# to rounding, so its area is noise.
_DEGENERATE = 1e-12
# "quality" on an input of TWO_STAGE_MIN_FACES or more and over TWO_STAGE_RATIO times its budget first
# reduces it with meshoptimizer to PRE_FACTOR times the budget, then runs pymeshlab on that
# (docs/simplify.md: the measurements).  Below the size pymeshlab alone takes a few seconds at most.
TWO_STAGE_MIN_FACES = 200_000
TWO_STAGE_RATIO = 8
PRE_FACTOR = 4
_QUALITY_HINT = "try --simplifier fast, or repair the mesh first"


@dataclass(frozen=True)
class SimplifyOptions:
    """Options of the simplify stage; the CLI and config read their defaults from here.

    simplifier: "auto", "fast", "quality" or "none" (see the module docstring).
    target_faces: face budget of the output (>= 4).
    ratio: fraction of the input's faces kept, 0 < ratio <= 1.  Give at most one of the two;
        with neither the budget is DEFAULT_TARGET_FACES.
    keep_uv: with "quality", keep the corner UVs exact by locking UV seams (see the module
        docstring); False drops them and simplifies freely, for pipelines that unwrap afterwards.
        "fast" always drops them.
    keep_material_uv: with "quality" ("auto" picks it for such a mesh), keep the input's own UVs
        (``Mesh.material_uv``) exact the same way; False drops them.
    hausdorff_samples: points sampled on each surface to measure the error.
    seed: seed of that sampling.
    """

    simplifier: str = "auto"
    target_faces: int | None = None
    ratio: float | None = None
    keep_uv: bool = True
    keep_material_uv: bool = True
    hausdorff_samples: int = 100_000
    seed: int = 0

    def validate(self) -> "SimplifyOptions":
        if self.simplifier not in SIMPLIFIERS:
            raise InputError(f"--simplifier must be one of {', '.join(SIMPLIFIERS)} "
                             f"(got {self.simplifier!r})")
        if self.target_faces is not None and self.ratio is not None:
            raise InputError("give --target-faces or --ratio, not both")
        t = self.target_faces
        if t is not None and not (_is_int(t) and t >= MIN_TARGET_FACES):
            raise InputError(f"--target-faces must be an integer >= {MIN_TARGET_FACES} (got {t!r})")
        if self.ratio is not None and not (_is_real(self.ratio) and 0 < self.ratio <= 1):
            raise InputError(f"--ratio is the fraction of faces kept: a number in (0, 1] "
                             f"(got {self.ratio!r})")
        for name in ("keep_uv", "keep_material_uv"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"{name} must be true or false (got {getattr(self, name)!r})")
        if not (_is_int(self.hausdorff_samples) and self.hausdorff_samples >= 1):
            raise InputError(f"hausdorff_samples must be a positive integer "
                             f"(got {self.hausdorff_samples!r})")
        if not (_is_int(self.seed) and self.seed >= 0):
            raise InputError(f"seed must be a non-negative integer (got {self.seed!r})")
        return self

    def target_for(self, faces_in: int) -> int:
        """The face budget for a mesh of ``faces_in`` faces."""
        if self.ratio is not None:
            return max(MIN_TARGET_FACES, int(round(self.ratio * faces_in)))
        return DEFAULT_TARGET_FACES if self.target_faces is None else int(self.target_faces)

    def uv_to_keep(self, mesh: Mesh) -> bool:
        """``mesh`` has a UV set these options keep (the quality simplifier then locks its seams)."""
        return ((mesh.corner_uv is not None and bool(self.keep_uv))
                or (mesh.material_uv is not None and bool(self.keep_material_uv)))

    def simplifier_for(self, mesh: Mesh) -> str:
        """The simplifier that runs on ``mesh``: "auto" resolved (quality where UVs are kept)."""
        if self.simplifier != "auto":
            return self.simplifier
        return "quality" if self.uv_to_keep(mesh) else "fast"


@dataclass(frozen=True)
class SimplifyStats:
    """What the stage did and the error it reached; lengths in metres."""

    simplifier: str           # the one that ran ("auto" resolved)
    faces_in: int
    faces_out: int
    target_faces: int
    vertices_in: int
    vertices_out: int
    seconds: float            # the simplification, including the worker for "quality"
    hausdorff_max: float
    hausdorff_mean: float
    hausdorff_max_rel: float  # / input bbox diagonal
    hausdorff_mean_rel: float
    hausdorff_samples: int    # per surface (the max also checks vertices, edge midpoints, centroids)
    hausdorff_seconds: float
    uv_kept: bool             # the output has corner UVs
    material_uv_kept: bool = False  # the output has the input's own UVs (Mesh.material_uv)
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["warnings"] = list(self.warnings)
        return d


@dataclass(frozen=True)
class SimplifyResult:
    mesh: Mesh
    stats: SimplifyStats


def simplify(mesh: Mesh, opts: SimplifyOptions | None = None, progress=None) -> SimplifyResult:
    """Simplify ``mesh`` to the budget in ``opts`` and measure the Hausdorff error; progress(label),
    if given, is called after the decimation.

    The input is never modified.  Raises InputError for bad options, DependencyError if the
    simplifier's library is missing, NativeCrash if pymeshlab crashes ("quality").
    """
    opts = (opts or SimplifyOptions()).validate()
    opts = replace(opts, simplifier=opts.simplifier_for(mesh))
    faces_in = len(mesh.faces)
    target = opts.target_for(faces_in)

    # 1. decimate (or not)
    t0 = time.perf_counter()
    out, warnings = _decimate(mesh, target, opts)
    seconds = time.perf_counter() - t0
    if progress is not None:
        progress("decimated")

    # 2. measure what it cost
    t0 = time.perf_counter()
    if out is mesh:
        h_max = h_mean = 0.0
    else:
        h_max, h_mean = hausdorff(mesh, out, opts.hausdorff_samples, opts.seed)
    diag = mesh.bbox_diagonal
    stats = SimplifyStats(
        simplifier=opts.simplifier, faces_in=faces_in, faces_out=len(out.faces), target_faces=target,
        vertices_in=len(mesh.vertices), vertices_out=len(out.vertices), seconds=seconds,
        hausdorff_max=h_max, hausdorff_mean=h_mean,
        hausdorff_max_rel=h_max / diag if diag > 0 else 0.0,
        hausdorff_mean_rel=h_mean / diag if diag > 0 else 0.0,
        hausdorff_samples=opts.hausdorff_samples, hausdorff_seconds=time.perf_counter() - t0,
        uv_kept=out.corner_uv is not None, material_uv_kept=out.material_uv is not None,
        warnings=tuple(warning("W120", w) for w in warnings))
    return SimplifyResult(out, stats)


# --- the simplifiers -------------------------------------------------------------

def _decimate(mesh: Mesh, target: int, opts: SimplifyOptions) -> tuple[Mesh, list[str]]:
    """The simplified mesh (``mesh`` itself when there is nothing to do) and warnings about it."""
    faces_in = len(mesh.faces)
    warnings: list[str] = []
    uv = opts.uv_to_keep(mesh)
    if opts.simplifier == "none":
        return mesh, warnings
    if target >= faces_in:
        return mesh, [f"{faces_in} faces are already within the budget of {target}: nothing to simplify"]
    if opts.simplifier == "fast":
        out = _fast(mesh, target)
        if uv:
            lost = (": the asset loses the input's own UVs and its material's texture"
                    if mesh.material_uv is not None else ": the output has none")
            warnings.append(f"--simplifier fast drops UVs{lost} (--simplifier quality or auto keeps them)")
    elif uv:
        out, locked = _quality_uv(mesh, target)
        if target < 2 * locked:
            warnings.append(f"{locked} vertices on UV seams and boundaries are locked to keep the UVs exact: "
                            f"a budget under ~{2 * locked} faces may cost accuracy "
                            "(--simplifier fast simplifies freely, dropping the UVs)")
    else:
        out = _quality(mesh, target)
    if len(out.faces) == 0:  # tiny or degenerate inputs can collapse to nothing
        return mesh, warnings + [f"--simplifier {opts.simplifier} collapsed the mesh to nothing; "
                                 "it is returned unsimplified"]
    if len(out.faces) > 1.05 * target:
        why = "the simplifier stopped early"
        if opts.simplifier == "quality":
            why = f"boundaries{' and UV seams' if uv else ''} keep all their vertices"
        warnings.append(f"reached {len(out.faces)} faces, not the budget of {target}: {why}")
    return out, warnings


def _fast(mesh: Mesh, target: int) -> Mesh:
    try:
        import fast_simplification
    except ImportError:
        raise DependencyError("--simplifier fast needs fast-simplification: "
                              "pip install fast-simplification") from None
    from cdrf_bake.core.isolate import run_isolated

    del fast_simplification  # the worker imports it; here only its absence is checked
    # in a worker: a crash there is the stage's error, and the extension holds the GIL while it runs,
    # which would stall the bake's other threads (the curvature runs beside it: pipeline.stages.ahead)
    v, f = run_isolated(_fast_worker, np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64),
                        target, stage="simplify", library="fast-simplification")
    v, f, _ = clean(np.asarray(v, np.float64), np.asarray(f, np.int64),
                    drop_fins=not _double_sided(mesh.faces))
    return Mesh(v, f, None)


def _quality(mesh: Mesh, target: int) -> Mesh:
    """pymeshlab in a worker, optimal vertex placement; UVs, if any, are dropped."""
    from cdrf_bake.core.isolate import run_isolated

    v, f = run_isolated(_quality_worker, np.asarray(mesh.vertices, np.float64),
                        np.asarray(mesh.faces, np.int64), target, False, _pre_target(len(mesh.faces), target),
                        stage="simplify", library="pymeshlab", hint=_QUALITY_HINT)
    v, f, _ = clean(v, f, drop_fins=not _double_sided(mesh.faces))
    return Mesh(v, f, None)


def _quality_uv(mesh: Mesh, target: int) -> tuple[Mesh, int]:
    """pymeshlab in a worker with the seams of every UV set locked; returns the mesh and the locked
    vertex count."""
    from cdrf_bake.core.isolate import run_isolated

    # Cut along UV seams: each (vertex, uv, material uv) becomes a vertex, so seams are boundaries,
    # which the decimator locks; the worker returns which cut vertex each output vertex is.
    shared = mesh.material_uv is mesh.corner_uv
    sets = [u for u in (mesh.corner_uv, None if shared else mesh.material_uv) if u is not None]
    stacked = np.concatenate(sets, axis=2)             # (m, 3, 2 per set)
    cut_faces, cut_vertex, cut_uv = _cut_at_seams(mesh.faces, stacked)
    ids, f = run_isolated(_quality_worker, mesh.vertices[cut_vertex], cut_faces, target, True,
                          _pre_target(len(cut_faces), target), stage="simplify", library="pymeshlab",
                          hint=_QUALITY_HINT)
    corners = ids[f]                                   # (m, 3) cut vertex of each corner
    corner_sets = cut_uv[corners]                      # exact: survivors never move
    welded, faces = np.unique(cut_vertex[corners], return_inverse=True)
    v, f, uv = clean(mesh.vertices[welded], faces.reshape(-1, 3), corner_sets,
                     drop_fins=not _double_sided(mesh.faces))
    out = [np.ascontiguousarray(uv[..., 2 * i:2 * i + 2]) for i in range(len(sets))]
    corner_uv = out.pop(0) if mesh.corner_uv is not None else None
    material_uv = corner_uv if shared else (out.pop(0) if mesh.material_uv is not None else None)
    return Mesh(v, f, corner_uv, material_uv), _boundary_vertex_count(cut_faces)


def _pre_target(faces_in: int, target: int) -> int | None:
    """The budget of the quality pass's first stage (:func:`prereduce`), None for one stage."""
    big = faces_in >= TWO_STAGE_MIN_FACES and faces_in > TWO_STAGE_RATIO * target
    return PRE_FACTOR * target if big else None


def _fast_worker(vertices: np.ndarray, faces: np.ndarray, target: int):
    """fast-simplification's decimator; runs in the isolated worker."""
    import fast_simplification

    # writable copies: the extension takes no read-only buffer (as pickle may deliver them)
    return fast_simplification.simplify(np.array(vertices, np.float64), np.array(faces, np.int64),
                                        target_count=target)


def _quality_worker(vertices: np.ndarray, faces: np.ndarray, target: int, keep_positions: bool,
                    pre_target: int | None = None):
    """pymeshlab quadric edge collapse; runs in the isolated worker.

    Returns (vertices, faces), or with keep_positions (input index of each output vertex,
    faces): vertices then stay where they were (no optimal placement), so attributes of the
    input vertices, such as UVs, stay exact.  With pre_target, :func:`prereduce` first takes
    the mesh to about that many faces.
    """
    try:
        import pymeshlab
    except ImportError:
        raise DependencyError("--simplifier quality needs pymeshlab: pip install pymeshlab") from None
    index = np.arange(len(vertices))
    reduced = prereduce(vertices, faces, pre_target) if pre_target is not None and pre_target < len(faces) else ()
    if len(reduced):  # (a degenerate input it collapses to nothing goes to pymeshlab whole)
        index, faces = np.unique(reduced, return_inverse=True)
        vertices, faces = vertices[index], faces.reshape(-1, 3)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces.astype(np.int32),
                               v_scalar_array=index.astype(np.float64)))  # exact in its doubles
    try:
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=int(target), qualitythr=0.3, preserveboundary=True, preservenormal=True,
            preservetopology=True, optimalplacement=not keep_positions, planarquadric=True,
            autoclean=False)  # its cleaning merges coincident vertices: it would weld the cut seams

    except pymeshlab.PyMeshLabException as e:
        detail = " ".join(str(e).split())
        raise InputError(f"simplify: pymeshlab refused the mesh ({detail}); {_QUALITY_HINT}") from None
    out = ms.current_mesh()
    f = out.face_matrix().astype(np.int64)
    if keep_positions:
        return np.rint(out.vertex_scalar_array()).astype(np.int64), f
    return out.vertex_matrix().astype(np.float64), f


def prereduce(vertices: np.ndarray, faces: np.ndarray, target: int) -> np.ndarray:
    """meshoptimizer's quadric simplifier (zeux): the faces, (k, 3) int64 into ``vertices``, of a
    mesh of about ``target`` faces whose vertices are a subset of the input's, unmoved; boundary
    vertices (of ``faces``: the cut seams too) are locked, as the quality pass locks them.

    The first stage of "quality" on a large input: a few times faster than pymeshlab per collapse,
    it leaves pymeshlab a mesh a few times its budget (docs/simplify.md has the measurements).
    """
    try:
        import meshoptimizer as mo
    except ImportError:
        raise DependencyError("--simplifier quality needs meshoptimizer for large inputs: "
                              "pip install meshoptimizer") from None
    import ctypes

    index = np.ascontiguousarray(faces.reshape(-1), np.uint32)
    positions = np.ascontiguousarray(vertices, np.float32)
    lock = np.zeros(len(vertices), np.uint8)
    lock[_boundary_vertices(faces)] = 1
    out = np.zeros_like(index)
    # The binding takes a lock only with attributes: one, of weight 0.  It declares no argument
    # types for this function (0.2.30a0), so every scalar goes as the C type it is.
    size = ctypes.c_size_t
    n = mo.simplify_with_attributes(
        out, index, positions, np.zeros((len(vertices), 1), np.float32), np.zeros(1, np.float32),
        index_count=size(len(index)), vertex_count=size(len(positions)), vertex_positions_stride=size(12),
        vertex_attributes_stride=size(4), attribute_count=size(1), vertex_lock=lock,
        target_index_count=size(3 * int(target)), target_error=ctypes.c_float(1.0),  # no error limit
        options=ctypes.c_uint(0))
    return out[:n].reshape(-1, 3).astype(np.int64)


def _cut_at_seams(faces: np.ndarray, corner_uv: np.ndarray):
    """Split vertices along UV seams.

    corner_uv: (m, 3, 2 s), s UV sets side by side.  Returns cut_faces (m, 3) into cut vertices,
    cut_vertex (k,) the input vertex of each cut vertex, cut_uv (k, 2 s) its UVs.  Corners sharing
    a vertex and identical UVs share a cut vertex.
    """
    width = corner_uv.shape[-1]
    keys = np.column_stack([faces.reshape(-1).astype(np.float64), corner_uv.reshape(-1, width)])
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    cut_faces = inverse.reshape(-1, 3).astype(np.int64)
    return cut_faces, unique[:, 0].astype(np.int64), unique[:, 1:].copy()


def _boundary_vertex_count(faces: np.ndarray) -> int:
    """Vertices on an edge used by one face only."""
    return len(_boundary_vertices(faces))


def _boundary_vertices(faces: np.ndarray) -> np.ndarray:
    """Sorted indices of the vertices on an edge used by one face only."""
    n = int(faces.max(initial=0)) + 1
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1).astype(np.int64)
    keys, counts = np.unique(edges[:, 0] * n + edges[:, 1], return_counts=True)  # one int per edge
    lone = keys[counts == 1]
    return np.unique(np.concatenate([lone // n, lone % n]))


# --- cleaning ----------------------------------------------------------------------

def clean(vertices: np.ndarray, faces: np.ndarray, corner_uv: np.ndarray | None = None,
          drop_fins: bool = True):
    """Remove what decimators leave behind; returns new (vertices, faces, corner_uv).

    Drops degenerate faces (a repeated index, or height below 1e-12 of the longest edge),
    all but the first of faces repeated with the same orientation, then vertices no face uses.
    With drop_fins, also both faces of every zero-volume fin (same three vertices, opposite
    orientations: keeping one would leave two boundary edges and a non-manifold one); callers
    turn it off for inputs that are double-sided on purpose (leaves, cloth), whose pairs are
    not artefacts.
    """
    keep = ~_degenerate(vertices, faces)
    keep &= ~_fins_and_repeats(faces, drop_fins)
    faces = faces[keep]
    if corner_uv is not None:
        corner_uv = corner_uv[keep]
    used, inverse = np.unique(faces.reshape(-1), return_inverse=True)
    return vertices[used], inverse.reshape(-1, 3).astype(np.int64), corner_uv


def _double_sided(faces: np.ndarray) -> bool:
    """Does any face appear twice with opposite orientations (a deliberately two-sided sheet)?"""
    repeat, fin = _repeats_and_fins(faces)
    return bool(np.any(fin & ~repeat))


def _degenerate(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest2 = np.max([np.einsum("ij,ij->i", e, e) for e in (b - a, c - b, a - c)], axis=0)
    f0, f1, f2 = faces.T
    repeated = (f0 == f1) | (f1 == f2) | (f0 == f2)
    # height = twice_area / longest edge <= eps * longest edge
    return repeated | (twice_area <= _DEGENERATE * longest2)


def _fins_and_repeats(faces: np.ndarray, drop_fins: bool = True) -> np.ndarray:
    """Mask of faces to drop: later same-orientation copies, and both faces of opposite pairs."""
    if not drop_fins:
        return _repeats_and_fins(faces, fins=False)[0]
    repeat, fin = _repeats_and_fins(faces)
    return repeat | fin


def _repeats_and_fins(faces: np.ndarray, fins: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(later same-orientation copies of a face, faces of a vertex set left in two orientations
    by the copies' removal) as masks; the second is None without ``fins``."""
    if len(faces) == 0:
        return np.zeros(0, bool), np.zeros(0, bool)
    # orientation-preserving canonical form: rotate the smallest index first
    first = np.argmin(faces, axis=1)
    rotated = np.take_along_axis(faces, (first[:, None] + np.arange(3)) % 3, axis=1)
    _, oriented_first = np.unique(_row_keys(rotated), return_index=True)
    repeat = np.ones(len(faces), bool)
    repeat[oriented_first] = False                    # later copies of one oriented face
    if not fins:
        return repeat, None
    # after dropping repeats, a vertex set seen twice means two orientations: a fin
    _, unoriented, counts = np.unique(_row_keys(np.sort(faces, axis=1)), return_inverse=True,
                                      return_counts=True)
    distinct = np.zeros(counts.shape, np.int64)
    np.add.at(distinct, unoriented[~repeat], 1)
    return repeat, distinct[unoriented] > 1


def _row_keys(rows: np.ndarray) -> np.ndarray:
    """One key per row of non-negative int ``rows`` (m, 3), equal exactly when the rows are: the
    indices packed into one int64 while they fit in 21 bits (1-D np.unique is ~10x faster than
    axis=0), else the rows' bytes."""
    rows = np.ascontiguousarray(rows, np.int64)
    n = int(rows.max(initial=0)) + 1
    if n <= 1 << 21:
        return (rows[:, 0] * n + rows[:, 1]) * n + rows[:, 2]
    return rows.view(np.dtype((np.void, rows.itemsize * rows.shape[1]))).reshape(-1)


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _is_real(x) -> bool:
    real = isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
    return real and bool(np.isfinite(x))

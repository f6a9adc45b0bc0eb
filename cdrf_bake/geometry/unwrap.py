"""UV unwrap: one non-overlapping atlas of the low-poly mesh, packed for a square texture.

Charts and packing are xatlas 0.0.11 (jpcy/xatlas; charts by region growing on normal deviation,
roundness and straightness costs, LSCM/planar/ortho parametrization, rasterized packing), run in
an isolated worker (:mod:`cdrf_bake.core.isolate`) because it segfaults on some valid meshes.  What this
module adds is measured in ``docs/design/bake-research.md`` ("Unwrap"):

* Normalisation: xatlas sees positions centred and scaled so the mean face area is 1.  It drops
  faces of area <= FLT_EPSILON in its input units (a 5 mm sphere in metres loses every face) and
  misjudges chart sizes at metre scale.  The UVs do not depend on where the mesh sits or its units.
* Crash avoidance (jpcy/xatlas#146): xatlas grows a "planar" chart across edges whose normals agree
  to 1 - dot < 1e-4; when such a region is a large curved surface it crashes in packing (a whole
  closed part: the subdivision-6 icosphere) or folds into one overlapping chart.  A numpy predictor
  finds that region first; when it fires xatlas gets positions jittered by JITTER of the mean edge
  (seeded, so deterministic).  Face order is kept by xatlas, so the UVs map back to the unjittered
  mesh.  A crash anyway is retried once with the jitter, then reported as NativeCrash (E500).
  Measured: the subdivision-6 icosphere (81 920 faces) gets 8 charts, 0 overlapping texels and
  L2 1.005 in 45 s on the shared 2-core box; unwrap the simplified mesh instead where possible.
* Parts: xatlas charts each mesh of an atlas as a task of its own thread pool, and growing charts
  costs more than linearly in the faces, so a mesh of 1.5 PART_FACES faces or more is given to
  xatlas as :func:`part_count` spatial parts (:func:`partition`: recursive median splits of the
  face centroids along the longest axis), charted separately and packed together into the one
  atlas; the parts' UVs are mapped back to the mesh's corners in its own face order.  The part
  count depends on the face count only, so the atlas is the same on every machine (and xatlas's
  result does not depend on its thread count).  The part borders become chart borders.  Measured
  on the dragon's 20k-face low poly: xatlas CPU 0.53x with 4 parts (docs/unwrap-and-bake.md).
* Squashed faces: a face whose L-infinity stretch exceeds STRETCH_MAX in xatlas's layout (small
  faces that LSCM lays out nearly flat, up to 8-20x: 1-60 faces of a corpus mesh) is laid out
  again as an isometric triangle at the atlas's mean density, re-packed as a chart of its own.
* Exact atlas size: with ``texels_per_unit=None`` the charts are packed once at xatlas's own
  scale, then re-packed as a UV mesh for ``resolution``, starting at the density that makes the
  first atlas's longer side R, shrunk by 3 % per try until everything fits one resolution² atlas
  (1-3 packs; trying higher densities once one fits gained nothing on Spot, the dragon and LPS).
* Overlap repair: xatlas leaves a few texels where a chart boundary folds over itself (0-20 on
  corpus meshes).  Faces covering a texel twice on a grid OVERLAP_FINE times finer than the atlas
  are detached into charts of their own (a UV-mesh material each) and re-packed, a second round
  on the final grid if any remain: 0 overlaps on every mesh measured.
* ``method="keep"`` reuses the input's corner UVs when :func:`~cdrf_bake.geometry.uvcheck.check_uvs`
  finds them bakeable (texels outside [0,1]², overlapping texels and flipped faces within the
  tolerances, some texel covered), else unwraps with xatlas and says why in a warning.  Kept UVs
  are returned as they are, so they may reach outside [0,1] within that tolerance (with a warning).

The input's own UVs (``Mesh.material_uv``, which its material's textures use) are never touched:
xatlas replaces ``corner_uv`` only, so the asset carries both sets (the material's and the
curvature's); ``method="keep"`` returns the mesh as it is, one set serving both.

Conventions: UVs per face corner, origin at the bottom left, every xatlas uv in [0,1].  Coverage,
overlaps and stretch are measured by :mod:`cdrf_bake.geometry.uvcheck` (its docstring has the
texel grid and the tie rule).  Output is byte-identical across runs (xatlas is deterministic
given the same float32 input, which normalisation and the seeded jitter make sure of).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, NamedTuple

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError, NativeCrash, warning
from cdrf_bake.core.isolate import keep_alive, run_isolated
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.unwrap_parts import part_count, partition, relay, stretched
from cdrf_bake.geometry.uvcheck import (
    MAX_RESOLUTION,
    MIN_RESOLUTION,
    UVReport,
    check_uvs,
    coverage,
    coverage_summary,
    edge_face_pairs,
    overlapping,
    stretch,
)

METHODS = ("xatlas", "keep")
# xatlas joins faces into one planar chart across edges with 1 - dot(n0, n1) below this.
PLANAR_EPS = 1e-4
# The predictor fires when such a region has this many faces and spans this many degrees of
# normal: corpus meshes have 3-40-face regions, the crashing icospheres all of their faces, and
# a truly flat region (0 degrees) is the planar chart xatlas is right to make.
PLANAR_MIN_FACES = 256
PLANAR_MIN_SPREAD_DEG = 10.0
JITTER = 0.01          # of the mean edge: 1e-4 still crashes, 1e-3 makes 3 300 charts in 140 s
OVERLAP_FINE = 4       # overlap detection grid, times finer than the atlas ...
MAX_FINE_GRID = 4096   # ... up to this many texels a side
FIT_SHRINK = 0.97      # density factor per re-pack try until one atlas holds every chart
FIT_TRIES = 40
REPAIR_ROUNDS = 2
_CRASH_HINT = "try --target-faces lower (a coarser mesh), or --uv keep with UVs of your own"


@dataclass(frozen=True)
class UnwrapOptions:
    """Options of the unwrap stage; the CLI and config read their defaults from here.

    method: "xatlas", or "keep" to reuse the input's corner UVs when :func:`check_uvs` finds them
        valid (else xatlas, with a warning saying why).
    resolution: side of the square texture the atlas is packed for, texels.
    padding: texels between charts.
    texels_per_unit: texels per metre; None fills exactly one resolution² atlas.  A density that
        needs more than one atlas is an InputError.
    brute_force: xatlas's exhaustive packing: a few points more utilization for 3-10x the time.
    max_chart_area ... max_iterations: xatlas ChartOptions with xatlas's defaults.  Areas and
        lengths are in units of the normalised mesh: max_chart_area in mean face areas,
        max_boundary_length in square roots of it (0 = unlimited).
    keep_overlap_tolerance: fraction of covered texels allowed to be covered twice (method keep).
    keep_flipped_tolerance: fraction of faces allowed flipped against their island (method keep).
    keep_outside_tolerance: fraction of covered texels allowed outside [0,1]² (method keep; the
        texture holds nothing there, clamped sampling reads its edge: Spot's own UVs have 0.13 %).
    seed: seed of the crash-avoiding jitter.
    """

    method: str = "xatlas"
    resolution: int = 1024
    padding: int = 4
    texels_per_unit: float | None = None
    brute_force: bool = False
    max_chart_area: float = 0.0
    max_boundary_length: float = 0.0
    normal_deviation_weight: float = 2.0
    roundness_weight: float = 0.01
    straightness_weight: float = 6.0
    normal_seam_weight: float = 4.0
    texture_seam_weight: float = 0.5
    max_cost: float = 2.0
    max_iterations: int = 1
    keep_overlap_tolerance: float = 1e-3
    keep_flipped_tolerance: float = 1e-3
    keep_outside_tolerance: float = 1e-2
    seed: int = 0

    def validate(self) -> "UnwrapOptions":
        if self.method not in METHODS:
            raise InputError(f"--uv must be one of {', '.join(METHODS)} (got {self.method!r})")
        r = self.resolution
        if not (_is_int(r) and MIN_RESOLUTION <= r <= MAX_RESOLUTION):
            raise InputError(f"--texture-size must be an integer in [{MIN_RESOLUTION}, "
                             f"{MAX_RESOLUTION}] (got {r!r})")
        if not (_is_int(self.padding) and 0 <= self.padding <= r // 8):
            raise InputError(f"--chart-padding must be an integer in [0, texture size / 8 = {r // 8}] "
                             f"(got {self.padding!r})")
        t = self.texels_per_unit
        if t is not None and not (_is_real(t) and t > 0):
            raise InputError(f"--texels-per-unit must be a positive number of texels per metre, "
                             f"or omitted to fill one atlas (got {t!r})")
        if not isinstance(self.brute_force, (bool, np.bool_)):
            raise InputError(f"--brute-force must be true or false (got {self.brute_force!r})")
        for name in _CHART_FLOATS:
            value = getattr(self, name)
            if not (_is_real(value) and value >= 0):
                raise InputError(f"--{_flag(name)} must be a finite number >= 0 (got {value!r})")
        if not (_is_int(self.max_iterations) and 0 <= self.max_iterations <= 100):
            raise InputError(f"--max-iterations must be an integer in [0, 100] "
                             f"(got {self.max_iterations!r})")
        for name in ("keep_overlap_tolerance", "keep_flipped_tolerance", "keep_outside_tolerance"):
            value = getattr(self, name)
            if not (_is_real(value) and 0 <= value <= 1):
                raise InputError(f"--{_flag(name)} is a fraction in [0, 1] (got {value!r})")
        if not (_is_int(self.seed) and self.seed >= 0):
            raise InputError(f"--seed must be a non-negative integer (got {self.seed!r})")
        return self

    def chart_options(self) -> dict:
        """The xatlas ChartOptions attributes."""
        return {name: getattr(self, name) for name in _CHART_FLOATS + ("max_iterations",)}


_CHART_FLOATS = ("max_chart_area", "max_boundary_length", "normal_deviation_weight",
                 "roundness_weight", "straightness_weight", "normal_seam_weight",
                 "texture_seam_weight", "max_cost")


@dataclass(frozen=True)
class UnwrapStats:
    """What the stage did and the quality of the atlas it returned."""

    method: str                  # "xatlas" or "keep": what produced the UVs
    fallback: str                # why method keep fell back to xatlas, or ""
    faces: int
    charts: int                  # xatlas charts (method keep: UV islands)
    atlas_width: int             # texels
    atlas_height: int
    atlas_count: int
    utilization: float           # covered texel centres / resolution²
    stretch_l2: float            # Sander L2, 1 = uniform texel density
    stretch_linf: float          # Sander L-infinity: the worst face
    flipped_faces: int           # against their chart's orientation
    mirrored_charts: int         # whole charts mirrored against the 3D winding (harmless)
    overlap_texels: int          # measured on the resolution² grid
    degenerate_uv_faces: int
    jittered: bool               # xatlas saw the crash-avoiding jitter
    crash_retried: bool          # xatlas crashed once and was retried with the jitter
    detached_faces: int          # faces re-packed as charts of their own (overlaps, relaid faces)
    relaid_faces: int            # of those, faces laid out again as isometric triangles (stretch)
    parts: int                   # meshes the charts were computed on (see partition)
    packs: int                   # xatlas packing runs (chart + re-packs)
    seconds: float
    xatlas_seconds: float        # wall time in xatlas workers
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["warnings"] = list(self.warnings)
        return d


class UnwrapResult(NamedTuple):
    mesh: Mesh          # the input's vertices and faces with corner_uv set
    stats: UnwrapStats


def unwrap(mesh: Mesh, opts: UnwrapOptions = UnwrapOptions(),
           progress: Callable[[str], None] | None = None) -> UnwrapResult:
    """Corner UVs for ``mesh``: its own (method keep, when valid) or a fresh xatlas atlas.

    mesh: vertices (n, 3) float64 metres, faces (m, 3); its corner_uv is read by method keep.
    progress: called with a short status line ("xatlas 12 s") about every 0.5 s during xatlas.
    Returns the same vertices and faces with corner_uv (m, 3, 2) float64 in [0, 1], bottom-left
    origin (material_uv, the input's own UVs, as it was), and the stats.  The input is not modified.  Raises InputError for bad options or an
    empty mesh, DependencyError without xatlas, NativeCrash if xatlas crashes after the retry.
    """
    opts = opts.validate()
    t0 = time.perf_counter()
    if len(mesh.faces) == 0:
        raise InputError("unwrap: the mesh has no faces")
    warnings: list[str] = []

    # 1. method keep: the input's UVs when they are bakeable
    fallback = ""
    if opts.method == "keep":
        if mesh.corner_uv is None:
            fallback = "the input has no UVs"
        else:
            report = check_uvs(mesh, opts.resolution)
            fallback = "; ".join(report.problems(opts.keep_overlap_tolerance,
                                                 opts.keep_flipped_tolerance,
                                                 opts.keep_outside_tolerance))
            if not fallback:
                if report.out_of_range_faces:
                    warnings.append(f"--uv keep: {report.out_of_range_faces} faces reach outside "
                                    f"the [0,1] UV square ({report.outside_texels} texels, within "
                                    "tolerance); they sample the texture's edge there")
                return UnwrapResult(mesh, _stats(mesh, mesh.corner_uv, report, "keep", "",
                                                 report.islands, (opts.resolution,) * 2, 1,
                                                 _Run(), warnings, t0))
        warnings.append(f"--uv keep: {fallback}; unwrapping with xatlas instead")

    # 2. xatlas on normalised (and, where it would crash, jittered) positions
    run = _Run(progress)
    corner_uv, charts, size, atlas_count, cover = _xatlas_atlas(mesh, opts, run, warnings)
    report = check_uvs(dataclasses.replace(mesh, corner_uv=corner_uv), opts.resolution, cover)
    if report.degenerate_faces:
        warnings.append(f"{report.degenerate_faces} faces have zero UV area and receive no texel")
    if report.overlap_texels:
        warnings.append(f"the atlas still overlaps on {report.overlap_texels} texels")
    out = dataclasses.replace(mesh, corner_uv=corner_uv)
    return UnwrapResult(out, _stats(mesh, corner_uv, report, "xatlas", fallback, charts, size,
                                    atlas_count, run, warnings, t0))


# --- the xatlas driver --------------------------------------------------------------

@dataclass
class _Run:
    """Bookkeeping of the xatlas calls of one unwrap."""

    progress: Callable[[str], None] | None = None
    jittered: bool = False
    crash_retried: bool = False
    detached: int = 0
    relaid: int = 0
    parts: int = 1
    packs: int = 0
    seconds: float = 0.0

    def call(self, fn, *args):
        heartbeat = None
        if self.progress is not None:
            progress = self.progress
            base = self.seconds

            def heartbeat(t: float) -> None:
                progress(f"xatlas {base + t:.0f} s")

        t0 = time.perf_counter()
        try:
            return run_isolated(fn, *args, stage="unwrap", library="xatlas", heartbeat=heartbeat)
        finally:
            self.seconds += time.perf_counter() - t0


def _xatlas_atlas(mesh: Mesh, opts: UnwrapOptions, run: _Run, warnings: list[str]):
    """(corner_uv (m, 3, 2) in [0, 1], charts, (width, height), atlas_count, coverage of corner_uv
    at the resolution or None) from xatlas."""
    if importlib.util.find_spec("xatlas") is None:
        raise DependencyError("unwrap needs xatlas: pip install xatlas==0.0.11")
    faces = np.ascontiguousarray(mesh.faces, np.uint32)
    positions, scale = normalise(mesh.vertices, mesh.faces)
    region, spread = planar_region(positions, mesh.faces)
    jittered = jitter(positions, mesh.faces, opts.seed)
    k = part_count(len(faces))
    parts = partition(positions, mesh.faces, k) if k > 1 else None
    run.parts = k
    R = opts.resolution

    # 1. charts (and a first pack), jittered when the predictor fires, retried once on a crash
    pack = {"padding": opts.padding, "bruteForce": bool(opts.brute_force)}
    if opts.texels_per_unit is not None:
        pack.update(resolution=R, texels_per_unit=float(opts.texels_per_unit / scale))
    run.jittered = region >= PLANAR_MIN_FACES and spread >= PLANAR_MIN_SPREAD_DEG
    if run.jittered:
        warnings.append(f"xatlas got positions jittered by {100 * JITTER:g} % of the mean edge: a "
                        f"near-planar region of {region} faces spanning {spread:.0f}° would crash "
                        "it or fold into one chart")
    try:
        first = run.call(_xatlas_chart, jittered if run.jittered else positions, faces,
                         opts.chart_options(), pack, parts)
    except NativeCrash as e:
        if run.jittered:
            raise NativeCrash(f"{e}; {_CRASH_HINT}") from None
        run.jittered = run.crash_retried = True
        try:
            first = run.call(_xatlas_chart, jittered, faces, opts.chart_options(), pack, parts)
        except NativeCrash as e2:
            raise NativeCrash(f"{e2}, also when retried with positions jittered by "
                              f"{100 * JITTER:g} % of an edge; {_CRASH_HINT}") from None
        warnings.append(f"xatlas crashed and was retried with positions jittered by "
                        f"{100 * JITTER:g} % of the mean edge")
    run.packs += 1
    _check_order(first, mesh.faces)
    corner = first["uvs"][first["indices"]].astype(np.float64)
    size = np.array([first["width"], first["height"]], np.float64)
    if first["width"] == 0 or first["height"] == 0 or not np.isfinite(corner).all():
        raise InputError(f"unwrap: xatlas made no atlas ({first['chart_count']} charts) even on the "
                         "normalised mesh: are the faces degenerate?")
    if opts.texels_per_unit is not None and first["atlas_count"] > 1:
        raise InputError(_too_dense(opts, first["atlas_count"]))

    # 2. re-pack: detach overlapping faces; fill one R² atlas exactly unless the density is fixed
    texel_uv = first["uvs"].astype(np.float32) * size.astype(np.float32)
    index = first["indices"]
    detach = np.zeros(len(faces), bool)
    fit = opts.texels_per_unit is None
    result = {"corner_uv": corner * size / R, **{k: first[k] for k in
                                                   ("width", "height", "atlas_count", "chart_count")}}
    grid = int(size.max())
    current = corner * size / grid
    # density of the first re-pack per texel of the last: the first atlas's longer side R
    tpu0 = R / size.max() if fit else 1.0
    cover = None
    # faces xatlas laid out nearly flat get a triangle of their own (a part's charts differ from
    # the whole mesh's, and a different layout can squash a few small faces)
    squashed = stretched(mesh.vertices, mesh.faces, corner)
    if squashed.any():
        texel_uv, index = relay(texel_uv, index, squashed, mesh.vertices, mesh.faces)
        detach |= squashed
    for _ in range(REPAIR_ROUNDS):
        over = overlapping(current, min(OVERLAP_FINE * grid, MAX_FINE_GRID))
        if not over.any() and not fit and not squashed.any():
            break
        detach |= over
        for padding in _paddings(opts.padding if fit else None, opts.padding):
            result = run.call(_xatlas_repack, texel_uv, index, detach, padding, R, tpu0,
                              bool(opts.brute_force), fit)
            run.packs += result["packs"]
            if result["atlas_count"] == 1:
                break
        if result["atlas_count"] > 1:
            raise InputError(_too_dense(opts, result["atlas_count"]) if not fit else
                             f"unwrap: {result['chart_count']} charts do not fit one {R}² atlas even with "
                             f"--chart-padding 0; raise --texture-size or lower --target-faces")
        if padding != opts.padding and not any("chart padding" in w for w in warnings):
            warnings.append(f"{result['chart_count']} charts fit one {R}² atlas only with the "
                            f"chart padding lowered from {opts.padding} to {padding} texels; raise "
                            "--texture-size for the full padding")
        texel_uv, index, tpu0 = result["texel_uv"], result["indices"], 1.0
        grid = R
        current = np.clip(np.asarray(result["corner_uv"], np.float64), 0.0, 1.0)
        cover = coverage_summary(current, R)  # what check_uvs measures: computed once
        if not cover[3].any():
            break
    run.detached, run.relaid = int(detach.sum()), int(squashed.sum())
    corner_uv = np.clip(np.asarray(result["corner_uv"], np.float64), 0.0, 1.0)
    if cover is not None and not np.array_equal(corner_uv, current):
        cover = None
    return corner_uv, int(result["chart_count"]), (R, R), int(result["atlas_count"]), cover


def _paddings(start: int | None, fixed: int) -> list[int]:
    """Chart paddings to try: the one asked for, then halving to 0 (fit mode); just ``fixed`` otherwise.

    Every chart takes at least (1 + 2 padding)² texels, so many small charts (CAD models) cannot
    fit a small texture at the asked padding however far the density shrinks."""
    if start is None:
        return [fixed]
    out = [start]
    while out[-1] > 0:
        out.append(out[-1] // 2)
    return out


def _check_order(out: dict, faces: np.ndarray) -> None:
    """xatlas keeps face order and corner order; everything here relies on it."""
    vm, idx = out["vmapping"], out["indices"]
    if idx.shape != faces.shape or not np.array_equal(vm[idx], faces):
        raise AssertionError("xatlas did not keep the face order")


def _too_dense(opts: UnwrapOptions, atlases: int) -> str:
    return (f"--texels-per-unit {opts.texels_per_unit:g} needs {atlases} atlases of "
            f"{opts.resolution}²; lower it, raise --texture-size, or omit it to fill one atlas")


def normalise(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, float]:
    """Positions centred on the bbox centre and scaled so the mean face area is 1; the scale.

    Returns ((n, 3) float32, scale: normalised units per metre).
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    mean = float(area.mean())
    if not mean > 0:
        raise InputError("unwrap: every face has zero area")
    scale = 1.0 / math.sqrt(mean)
    centre = 0.5 * (v.min(0) + v.max(0))
    return ((v - centre) * scale).astype(np.float32), scale


def jitter(positions: np.ndarray, faces: np.ndarray, seed: int = 0) -> np.ndarray:
    """positions + seeded Gaussian noise of JITTER times the mean edge, float32."""
    v = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    edges = np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=2)
    noise = np.random.default_rng(seed).normal(scale=JITTER * float(edges.mean()), size=v.shape)
    return (v + noise).astype(np.float32)


def planar_region(positions: np.ndarray, faces: np.ndarray) -> tuple[int, float]:
    """The largest region xatlas would grow as one planar chart: (faces, normal spread in degrees).

    Faces are joined across manifold-or-not edges whose normals agree to 1 - dot < PLANAR_EPS;
    the spread is the largest angle between a face normal of the region and the region's mean
    normal (180 when the normals cancel, as on a closed surface).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.asarray(positions, np.float64)
    f = np.asarray(faces, np.int64)
    m = len(f)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    a, b = edge_face_pairs(f)
    close = 1.0 - (n[a] * n[b]).sum(1) < PLANAR_EPS
    graph = coo_matrix((np.ones(int(close.sum())), (a[close], b[close])), shape=(m, m))
    _, label = connected_components(graph, directed=False)
    sizes = np.bincount(label)
    big = int(np.argmax(sizes))
    normals = n[label == big]
    mean = normals.sum(0)
    if np.linalg.norm(mean) < 1e-6 * len(normals):
        return int(sizes[big]), 180.0
    cos = normals @ (mean / np.linalg.norm(mean))
    return int(sizes[big]), float(np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0))))


# --- xatlas workers (run in the isolated process) ---------------------------------------

def _xatlas_chart(positions: np.ndarray, faces: np.ndarray, chart: dict, pack: dict,
                  parts: list[np.ndarray] | None = None) -> dict:
    """Chart and pack a mesh with xatlas; the output mesh (as one) and atlas figures.

    parts: face indices of the parts (see :func:`partition`) given to xatlas as meshes of their own,
    charted in its thread pool and packed together into one atlas; None gives it one mesh.  The
    output is in the input's face and corner order either way: ``uvs[indices]`` are the corner UVs
    and ``vmapping[indices] == faces``.
    """
    import xatlas

    co, po = xatlas.ChartOptions(), xatlas.PackOptions()
    for k, v in chart.items():
        setattr(co, k, v)
    for k, v in pack.items():
        setattr(po, k, v)
    positions = np.ascontiguousarray(positions, np.float32)
    faces = np.asarray(faces, np.int64)
    selections = [np.arange(len(faces))] if parts is None else [np.asarray(p, np.int64) for p in parts]
    used = []
    atlas = keep_alive(xatlas.Atlas())  # never destroyed in the worker: its Destroy can hang
    for sel in selections:
        verts, local = np.unique(faces[sel].reshape(-1), return_inverse=True)
        used.append(verts)
        atlas.add_mesh(positions[verts], np.ascontiguousarray(local.reshape(-1, 3), np.uint32))
    atlas.generate(co, po, False)
    vmapping, indices, uvs = [], np.zeros(faces.shape, np.int64), []
    offset = 0
    for i, (sel, verts) in enumerate(zip(selections, used)):
        vm, idx, uv = atlas.get_mesh(i)
        vmapping.append(verts[np.asarray(vm, np.int64)])
        indices[sel] = np.asarray(idx, np.int64).reshape(-1, 3) + offset
        uvs.append(np.asarray(uv, np.float32))
        offset += len(uv)
    return {"vmapping": np.concatenate(vmapping), "indices": indices,
            "uvs": np.concatenate(uvs), "width": int(atlas.width),
            "height": int(atlas.height), "atlas_count": int(atlas.atlas_count),
            "chart_count": int(atlas.chart_count)}


def _xatlas_repack(texel_uv: np.ndarray, indices: np.ndarray, detach: np.ndarray, padding: int,
                   resolution: int, texels_per_unit: float, brute_force: bool, fit: bool) -> dict:
    """Re-pack charts given as a UV mesh, the ``detach`` faces as charts of their own.

    texel_uv (k, 2) float32 and indices (m, 3): the charts, in texels of the previous pack.
    fit: shrink texels_per_unit by FIT_SHRINK until one resolution² atlas holds everything.
    Returns corner_uv (m, 3, 2) float64 over the resolution² square, the packed UV mesh
    (texel_uv, indices) for another round, and the atlas figures.
    """
    import xatlas

    idx = np.array(indices, np.int64)
    uv = np.asarray(texel_uv, np.float32)
    det = np.flatnonzero(detach)
    extra = uv[idx[det]].reshape(-1, 2)
    idx[det] = len(uv) + np.arange(3 * len(det)).reshape(-1, 3)
    uv = np.ascontiguousarray(np.concatenate([uv, extra]))
    # xatlas separates overlapping charts only when their materials differ
    material = np.zeros((len(idx), 1), np.uint32)
    material[det, 0] = 1 + np.arange(len(det), dtype=np.uint32)
    def pack(tpu: float):
        po = xatlas.PackOptions()
        po.padding, po.resolution, po.texels_per_unit = padding, resolution, tpu
        po.bruteForce = brute_force
        atlas = keep_alive(xatlas.Atlas())  # never destroyed in the worker: its Destroy can hang
        atlas.add_uv_mesh(uv, np.ascontiguousarray(idx, np.uint32), material)
        atlas.generate(xatlas.ChartOptions(), po, False)
        return atlas

    tpu = float(texels_per_unit)
    atlas, tries = pack(tpu), 1
    while fit and atlas.atlas_count > 1 and tries < FIT_TRIES:
        tpu *= FIT_SHRINK
        atlas, tries = pack(tpu), tries + 1
    vmapping, out_idx, out_uv = atlas.get_mesh(0)
    vmapping, out_idx = np.asarray(vmapping, np.int64), np.asarray(out_idx, np.int64)
    if not np.array_equal(vmapping[out_idx], idx):
        raise AssertionError("xatlas did not keep the face order when re-packing")
    size = np.array([atlas.width, atlas.height], np.float64)
    out_uv = np.asarray(out_uv, np.float64)
    return {"corner_uv": out_uv[out_idx] * size / resolution, "indices": out_idx,
            "texel_uv": (out_uv * size).astype(np.float32),
            "width": int(atlas.width), "height": int(atlas.height),
            "atlas_count": int(atlas.atlas_count), "chart_count": int(atlas.chart_count),
            "packs": tries, "texels_per_unit": tpu}


def _stats(mesh: Mesh, corner_uv: np.ndarray, report: UVReport, method: str, fallback: str,
           charts: int, size: tuple[int, int], atlas_count: int, run: _Run, warnings: list[str],
           t0: float) -> UnwrapStats:
    l2, linf = stretch(mesh.vertices, mesh.faces, corner_uv)
    return UnwrapStats(
        method=method, fallback=fallback, faces=len(mesh.faces), charts=int(charts),
        atlas_width=int(size[0]), atlas_height=int(size[1]), atlas_count=int(atlas_count),
        utilization=report.utilization, stretch_l2=l2, stretch_linf=linf,
        flipped_faces=report.flipped_faces, mirrored_charts=report.mirrored_islands,
        overlap_texels=report.overlap_texels, degenerate_uv_faces=report.degenerate_faces,
        jittered=run.jittered, crash_retried=run.crash_retried, detached_faces=run.detached,
        relaid_faces=run.relaid, parts=run.parts,
        packs=run.packs, seconds=time.perf_counter() - t0, xatlas_seconds=run.seconds,
        warnings=tuple(warning("W130", w) for w in warnings))


def _flag(name: str) -> str:
    return name.replace("_", "-")


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool)


def _is_real(x) -> bool:
    real = isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool)
    return real and bool(np.isfinite(x))

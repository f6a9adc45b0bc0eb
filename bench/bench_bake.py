"""Benchmark: covered texels per second of the full bake (rasterize + transfer + ring + pad).

The Stanford dragon (corpus, 100k faces) is the source, with its finest-scale mean curvature;
the low poly is the dragon fast-simplified to 20k faces with xatlas UVs; the cage is 2 × the
measured Hausdorff distance of the simplification, as the pipeline passes it.  Measured at 1024²
and 2048², best of 5, against peers timed in the same run on a sample of the same texel points
and extrapolated to every covered texel:

* trimesh loop: ``trimesh.proximity.closest_point`` called per texel, then barycentric
  interpolation (the straightforward approach with trimesh).  This is a per-texel query against
  an AABB tree, but not only that: trimesh 5.2 (proximity.nearby_faces) bounds each query by the
  nearest vertex from a ``scipy.spatial.cKDTree`` that it rebuilds over every vertex on *every
  call*, then queries its cached R-tree of triangle bounding boxes (``mesh.triangles_tree``,
  rtree/libspatialindex) with the box out to that vertex and tests the candidates exactly.  The
  rebuilt k-d tree dominates a single-point call, so this peer overstates what a per-texel
  loop must cost; hence the next one;
* libigl AABB loop: the plain per-texel AABB closest-point loop -- ``igl.AABB`` built once on the
  source (outside the timing), ``squared_distance`` called per texel, then the same barycentric
  interpolation;
* trimesh batched / libigl AABB batched: the same two calls made once on the whole sample.

A peer's time is its set-up (trimesh's mesh and caches, libigl's tree: timed once) plus its
seconds per texel times the covered texels.  The peers only look up and interpolate (closest
point); ours also rasterizes, casts the cage rays, rings and pads, so the ratio against the
whole bake is conservative; the ratio against our transfer phase alone is printed too.

    python bench/bench_bake.py [--sizes 1024,2048] [--repeat 5] [--peer-samples 200]

``--stages OLD_CHECKOUT`` instead measures the pipeline's bake, thickness and normal_map stages
(cdrf_bake.pipeline.stages, in run.py's order, the normal map decided as a default bake decides
it) on the corpus dragon at 2048², three scales, --units cm, in this checkout and in another one
(e.g. /work/main), alternating, each in a child process of its own with the stages upstream of the
bake (load, curvature, simplify, unwrap) read from a stage cache: wall and CPU seconds per stage,
and this checkout's time over the other's per round (CPU time is the steadier on a shared machine).

    python bench/bench_bake.py --stages /work/main [--rounds 2] [--thickness]

The machine is shared: the load average before and after each measurement is printed.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

sys.path.insert(0, str(ROOT / "bench"))
if __name__ == "__main__" and "--stage-child" in sys.argv:  # --stages: the code of the checkout measured
    sys.path.insert(0, sys.argv[sys.argv.index("--stage-child") + 1])

from _machine import describe, load  # noqa: E402
from cdrf_bake.geometry import bake as B  # noqa: E402
from cdrf_bake.geometry.raster import centres, rasterize  # noqa: E402
from cdrf_bake.geometry.transfer import LowTables  # noqa: E402
from cdrf_bake.geometry.curvature import curvature  # noqa: E402
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.repair import load_and_repair  # noqa: E402
from cdrf_bake.geometry.simplify import SimplifyOptions, simplify  # noqa: E402


def dragon():
    from corpus import CORPUS

    _, rep = load_and_repair(CORPUS / "lm_dragon.obj")
    return rep.mesh


def atlas(mesh: Mesh) -> Mesh:
    """The product's xatlas unwrap (positions normalised, overlaps re-packed, exact-size atlas)."""
    from cdrf_bake.geometry.unwrap import unwrap

    return unwrap(mesh).mesh


def texel_points(low: Mesh, source: Mesh, size: int) -> np.ndarray:
    """The covered texels' points on the low poly (what every method must look up)."""
    fid, _, _ = rasterize(np.asarray(low.corner_uv, float), size, size, "numpy")
    lin = np.flatnonzero(fid.ravel() >= 0)
    u, v = centres(lin, size, size)
    origin = source.bounds.mean(0)
    p, _ = LowTables(low, np.asarray(low.corner_uv, float), origin).points(fid.ravel()[lin], u, v)
    return p + origin


def _trimesh(source: Mesh, pts: np.ndarray):
    """trimesh's mesh with its caches (triangles, R-tree of triangle bounds) built; and the seconds that took."""
    import trimesh

    t = time.perf_counter()
    tm = trimesh.Trimesh(source.vertices, source.faces, process=False)
    trimesh.proximity.closest_point(tm, pts[:1])
    return tm, time.perf_counter() - t


def peer_loop(source: Mesh, values: np.ndarray, pts: np.ndarray) -> tuple[float, float]:
    """(set-up s, s per texel): trimesh closest point called per texel, then barycentric interpolation."""
    import trimesh

    tm, setup = _trimesh(source, pts)
    t = time.perf_counter()
    for p in pts:
        c, _, tri = trimesh.proximity.closest_point(tm, p[None])
        b = trimesh.triangles.points_to_barycentric(tm.triangles[tri], c)
        _ = (values[source.faces[tri[0]]] * b[0][:, None]).sum(0)
    return setup, (time.perf_counter() - t) / len(pts)


def peer_batched(source: Mesh, values: np.ndarray, pts: np.ndarray) -> tuple[float, float]:
    import trimesh

    tm, setup = _trimesh(source, pts)
    t = time.perf_counter()
    c, _, tri = trimesh.proximity.closest_point(tm, pts)
    b = trimesh.triangles.points_to_barycentric(tm.triangles[tri], c)
    _ = np.einsum("kc,kcs->ks", b, values[source.faces[tri]])
    return setup, (time.perf_counter() - t) / len(pts)


def _igl_tree(source: Mesh):
    """libigl's AABB tree over the source triangles, (tree, V, F, seconds to build it)."""
    import igl

    t = time.perf_counter()
    v = np.ascontiguousarray(source.vertices, np.float64)
    f = np.ascontiguousarray(source.faces, np.int64)
    tree = igl.AABB()
    tree.init(v, f)
    return tree, v, f, time.perf_counter() - t


def _interpolate(v, f, values, c, tri):
    """values (n_vertices, S) at closest points c (k, 3) on faces tri (k,): barycentric, (k, S)."""
    import trimesh

    b = trimesh.triangles.points_to_barycentric(v[f[tri]], c)
    return np.einsum("kc,kcs->ks", b, values[f[tri]])


def peer_aabb_loop(source: Mesh, values: np.ndarray, pts: np.ndarray) -> tuple[float, float]:
    """(set-up s, s per texel): libigl's AABB tree built once, queried per texel, then barycentric interpolation."""
    tree, v, f, setup = _igl_tree(source)
    vals = values.reshape(len(v), -1)
    tree.squared_distance(v, f, pts[:1])
    t = time.perf_counter()
    for p in pts:
        _, tri, c = tree.squared_distance(v, f, p[None])
        _ = _interpolate(v, f, vals, c, tri)
    return setup, (time.perf_counter() - t) / len(pts)


def peer_aabb_batched(source: Mesh, values: np.ndarray, pts: np.ndarray) -> tuple[float, float]:
    tree, v, f, setup = _igl_tree(source)
    vals = values.reshape(len(v), -1)
    t = time.perf_counter()
    _, tri, c = tree.squared_distance(v, f, pts)
    _ = _interpolate(v, f, vals, c, tri)
    return setup, (time.perf_counter() - t) / len(pts)


STAGE_CONFIG = dict(texture_size=2048, target_faces=20000, sigma0="4mm,2.5mm,1.5mm", units="cm")


def stage_child(cache: str, thickness: bool) -> None:
    """--stages' child: the bake, thickness and normal_map stages of the dragon, as JSON
    {stage: [wall s, cpu s]} on stdout, with the checkout's measured errors."""
    import json
    from dataclasses import replace

    from cdrf_bake.pipeline.cache import StageCache
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve
    from cdrf_bake.pipeline.stages import Stages

    plan = resolve(BakeConfig(**STAGE_CONFIG))
    if thickness:
        from cdrf_bake.geometry.thickness import ThicknessOptions

        plan = replace(plan, thickness=ThicknessOptions())
    from corpus import CORPUS

    st = Stages(CORPUS / "lm_dragon.obj", cache=StageCache(cache))
    st.CACHED = ("load", "curvature", "simplify", "unwrap")  # the rest computed every time
    st.unwrap(plan), st.curvature(plan)
    import numba  # a real run's curvature stage has imported it and run its JIT (~0.6 s the first call in a
    numba.njit(lambda: 0)()  # process); here the curvature comes from the cache: start numba outside the timing
    out = {}

    def timed(name, f):
        t, c = time.perf_counter(), time.process_time()
        r = f()
        out[name] = [round(time.perf_counter() - t, 3), round(time.process_time() - c, 3)]
        return r

    timed("bake", lambda: st.bake(plan))
    if thickness:
        timed("thickness", lambda: (st.thickness(plan), st.thickness_bake(plan)))
    tuned, _ = timed("normal_map", lambda: st.decide_normal_map(plan))  # the map's bake happens inside
    measured = st.error(tuned, "lut", also_analytic=True)
    out["errors"] = {k: round(measured[k], 5) for k in ("cdrf_p99", "curvature_p99", "geometric_p99", "total_p99")}
    out["normal_map"].append("normal" in tuned.outputs)
    import resource

    out["errors"]["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024  # upstream included
    print(json.dumps(out))


def stages(other: str, rounds: int, thickness: bool) -> None:
    """--stages: this checkout against ``other``, alternating (module docstring)."""
    import json
    import subprocess
    import tempfile

    cache = str(Path(tempfile.gettempdir()) / "cdrf_bench_bake_stages")
    trees = {"this": str(ROOT), "other": str(Path(other).resolve())}
    names = ("bake", "thickness", "normal_map") if thickness else ("bake", "normal_map")
    print(describe())
    print(f"dragon {STAGE_CONFIG}; this = {trees['this']}, other = {trees['other']}")
    print("\n| round | checkout | " + " | ".join(f"{n} wall / cpu s" for n in names) + " | errors |")
    print("|---|---|" + "---|" * len(names) + "---|")
    for r in range(rounds):
        got = {}
        for who, tree in trees.items():
            before = load()
            cmd = [sys.executable, __file__, "--stage-child", tree, "--cache", cache] + (["--thickness"] if thickness else [])
            p = subprocess.run(cmd, capture_output=True, text=True, cwd=tree)
            if p.returncode:
                sys.exit(f"{who} failed: {p.stderr[-2000:]}")
            got[who] = json.loads(p.stdout.strip().splitlines()[-1])
            cells = " | ".join(f"{got[who][n][0]:.2f} / {got[who][n][1]:.2f}" for n in names)
            print(f"| {r + 1} | {who} [{before} -> {load()}] | {cells} | {got[who]['errors']} |", flush=True)
        ratio = " | ".join(f"{got['this'][n][0] / got['other'][n][0]:.2f} / {got['this'][n][1] / got['other'][n][1]:.2f}"
                           for n in names)
        print(f"| {r + 1} | this / other | {ratio} |  |", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1024,2048")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--peer-samples", type=int, default=200)
    ap.add_argument("--rasterizers", default="auto,numpy")
    ap.add_argument("--stages", metavar="OTHER_CHECKOUT", help="the pipeline stages against another checkout")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--thickness", action="store_true", help="--stages: the thickness map too")
    ap.add_argument("--stage-child", help=argparse.SUPPRESS)
    ap.add_argument("--cache", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.stage_child:
        return stage_child(args.cache, args.thickness)
    if args.stages:
        return stages(args.stages, args.rounds, args.thickness)

    print(describe())
    print(f"[{load()}] {os.cpu_count()} cores", flush=True)
    src = dragon()
    t = time.perf_counter()
    h = curvature(src.vertices, src.faces).mean_curvature
    print(f"source: dragon {len(src.faces)} faces, curvature {time.perf_counter() - t:.2f} s", flush=True)
    s = simplify(src, SimplifyOptions(target_faces=20_000))
    t = time.perf_counter()
    low = atlas(s.mesh)
    cage = 2 * s.stats.hausdorff_max
    print(f"low: {len(low.faces)} faces, xatlas {time.perf_counter() - t:.2f} s; cage 2 x Hausdorff = "
          f"{cage:.3g} m ({cage / src.bbox_diagonal:.2e} of the diagonal)", flush=True)
    rng = np.random.default_rng(0)

    print("\n| size | method | covered texels | s | M covered texels/s | ratio | phases (s) |")
    print("|---|---|---|---|---|---|---|")
    for size in (int(x) for x in args.sizes.split(",")):
        B.bake(low, src, h, B.BakeOptions(size=64))  # warm up GL context and imports
        print(f"[{load()}] {size}²: cdrf-bake, best of {args.repeat} per rasterizer", flush=True)
        ours = {}
        for rast in args.rasterizers.split(","):
            best = None
            for _ in range(args.repeat):
                r = B.bake(low, src, h, B.BakeOptions(size=size, rasterizer=rast), cage=cage)
                if best is None or r.stats.seconds < best.seconds:
                    best = r.stats
            ours[rast] = best
        pts = texel_points(low, src, size)
        sample = pts[rng.choice(len(pts), min(args.peer_samples, len(pts)), replace=False)]
        big = pts[rng.choice(len(pts), min(20 * args.peer_samples, len(pts)), replace=False)]
        print(f"[{load()}] {size}²: peers on {len(sample)} (trimesh loop) and {len(big)} (others) texels", flush=True)
        peers = {"trimesh closest_point per texel": peer_loop(src, h, sample),
                 "trimesh closest_point batched": peer_batched(src, h, big),
                 "libigl AABB per texel": peer_aabb_loop(src, h, big),
                 "libigl AABB batched": peer_aabb_batched(src, h, big)}
        print(f"[{load()}] {size}²: done", flush=True)
        n = ours[next(iter(ours))].covered_texels
        fastest = min(st.seconds for st in ours.values())
        for rast, st in ours.items():
            ph = f"raster {st.raster_seconds:.3f} transfer {st.transfer_seconds:.3f} pad {st.pad_seconds:.3f}"
            print(f"| {size}² | cdrf-bake ({st.rasterizer}, {st.transfer}) | {st.covered_texels} | {st.seconds:.3f} | "
                  f"{st.texels_per_second / 1e6:.2f} | {fastest / st.seconds:.2f} | {ph}; "
                  f"{st.closest_fallbacks} fallbacks |", flush=True)
        total = {}
        for name, (setup, per) in peers.items():
            total[name] = setup + per * n
            print(f"| {size}² | {name} (extrapolated) | {n} | {total[name]:.2f} | {n / total[name] / 1e6:.4f} | "
                  f"{fastest / total[name]:.2e} | transfer only: set-up {setup:.3f} + {per * 1e6:.1f} us/texel |",
                  flush=True)
        transfer = min(st.transfer_seconds for st in ours.values())
        whole = ", ".join(f"{total[k] / fastest:.{0 if total[k] > 10 * fastest else 2}f}x for {k}" for k in total)
        alone = ", ".join(f"{total[k] / transfer:.{0 if total[k] > 10 * transfer else 2}f}x" for k in total)
        print(f"|  | [{load()}] |  |  |  | time peer / whole cdrf-bake bake: {whole}; against our transfer "
              f"phase alone ({transfer:.3f} s): {alone} |  |", flush=True)


if __name__ == "__main__":
    main()

"""cdrf-bake's unwrap against xatlas called directly, same meshes, same run.

    python bench/bench_unwrap.py [--repeat 1] [--resolution 1024] [--padding 4] [--variants | --parts | --overlap]

Meshes: Spot (examples/data), the corpus Stanford dragon fast-simplified to 20k faces, the
LeePerrySmith head (17.7k faces) when the corpus is there, and a 5k-face analytic sphere of radius
5 mm.  For each, one markdown row per method:

* ``unwrap``: :func:`cdrf_bake.geometry.unwrap.unwrap` with default options (normalisation, crash
  predictor, isolated worker, overlap repair, exact resolution² re-pack);
* ``xatlas direct``: ``xatlas.Atlas`` in-process on the raw float32 positions in metres with
  ``PackOptions(resolution, padding)``, which is what calling the peer without this module gives.

Quality is measured the same way for both (:func:`cdrf_bake.geometry.uvcheck.check_uvs` on the atlas's own
square grid max(width, height), Sander L2 stretch on the metre positions).  "time ratio" is the
unwrap time over the direct time: the cost of normalisation, predictor, isolation and re-packing
("in xatlas s" is the wall time of unwrap's xatlas workers, "packs" its packing runs).
Times are the best of --repeat.

``--variants`` measures xatlas's chart options on the everyday bake's own low poly instead (the
corpus dragon simplified as ``bake --target-faces 20000`` does, 2048², unwrap in-process so that
xatlas's CPU time is this process's): each variant's wall and CPU time, charts, utilization,
stretch and overlaps, with ratios against the defaults in the same run; then the isolated
worker's own cost (the fork server's start, an empty call, the unwrap isolated against
in-process).

``--parts`` measures the unwrap in parts (:func:`cdrf_bake.geometry.unwrap.partition`) against one
mesh on the bakes' own low polys (the corpus dragon, bunny and head simplified as ``bake
--target-faces 20000`` does, 2048²), in-process so that xatlas's CPU time is this process's, the
two interleaved --repeat times (best of): wall and CPU time with their K-part / one-part ratios,
and the quality of each atlas side by side (charts, seam length of the K-part atlas relative to
the one-part atlas, L2 and L∞ stretch, utilization, overlapping texels after the repair, faces
relaid for stretch).

``--overlap`` measures what running the unwrap beside the curvature stage would save: the dragon's
three-scale curvature on the 100k-face source then the unwrap of its low poly, against the unwrap
submitted to a thread (its xatlas runs in the isolated worker's process) while the curvature runs;
wall times, their ratio, and whether both results are bit for bit the same.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _machine import describe, load  # noqa: E402
from cdrf_bake.core.isolate import run_isolated  # noqa: E402
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.repair import load_and_repair  # noqa: E402
from cdrf_bake.geometry.simplify import SimplifyOptions, simplify  # noqa: E402
from cdrf_bake.geometry.unwrap import UnwrapOptions, _xatlas_chart, unwrap  # noqa: E402
from cdrf_bake.geometry.uvcheck import check_uvs, seam_length, stretch  # noqa: E402

CORPUS = ROOT.parent / "shared" / "corpus"


def meshes() -> dict[str, Mesh]:
    out = {"spot": load_and_repair(ROOT / "examples" / "data" / "spot.obj")[1].mesh}
    dragon = CORPUS / "lm_dragon.obj"
    if dragon.is_file():
        full = load_and_repair(dragon)[1].mesh
        out["dragon → 20k"] = simplify(full, SimplifyOptions(simplifier="fast", target_faces=20_000,
                                                             hausdorff_samples=1000)).mesh
    lps = CORPUS / "LeePerrySmith" / "LeePerrySmith.obj"
    if lps.is_file():
        out["LeePerrySmith"] = load_and_repair(lps)[1].mesh
    import surfaces

    v, f, *_ = surfaces.sphere(r=0.005, faces=5000)
    out["sphere r = 5 mm"] = Mesh(v, f)
    return out


def direct(mesh: Mesh, resolution: int, padding: int):
    t0 = time.perf_counter()
    out = _xatlas_chart(mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32), {},
                        {"resolution": resolution, "padding": padding})
    seconds = time.perf_counter() - t0
    w, h = out["width"], out["height"]
    n = max(w, h, 1)
    corner = out["uvs"][out["indices"]].astype(np.float64) * np.array([w, h]) / n
    corner = np.where(np.isfinite(corner), corner, 0.0)
    report = check_uvs(Mesh(mesh.vertices, mesh.faces, corner), n)
    size = f"{w}×{h}" + (f" ×{out['atlas_count']}" if out["atlas_count"] > 1 else "")
    return seconds, out["chart_count"], size, report, stretch(mesh.vertices, mesh.faces, corner)[0]


# (label, UnwrapOptions changes) measured by --variants; the first is the reference
VARIANTS = (("defaults", {}), ("max_iterations 0", {"max_iterations": 0}), ("max_iterations 2", {"max_iterations": 2}),
            ("max_cost 4", {"max_cost": 4.0}), ("max_iterations 0, max_cost 4", {"max_iterations": 0, "max_cost": 4.0}))


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def bake_low_poly() -> Mesh:
    """The corpus dragon's low poly as the everyday bake makes it (--units cm, --target-faces 20000)."""
    from cdrf_bake.io.meshes import LoadOptions

    full = load_and_repair(CORPUS / "lm_dragon.obj", LoadOptions(units="cm"))[1].mesh
    return simplify(full, SimplifyOptions(target_faces=20_000, hausdorff_samples=100_000)).mesh


def variants(resolution: int, padding: int, repeat: int) -> None:
    mesh = bake_low_poly()
    base = UnwrapOptions(resolution=resolution, padding=padding)
    print(f"dragon low poly: {len(mesh.faces)} faces, {resolution}², padding {padding}, in-process, "
          f"best of {repeat} [{load()}]\n")
    print("| variant | wall s | CPU s | CPU ratio | charts | utilization | L2 stretch | L∞ stretch | overlap texels "
          "| detached faces |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    os.environ["CDRF_BAKE_ISOLATE"] = "0"
    ref = None
    for label, change in VARIANTS:
        runs = []
        for _ in range(repeat):
            c = _cpu()
            st = unwrap(mesh, dataclasses.replace(base, **change)).stats
            runs.append((st.seconds, _cpu() - c, st))
        wall, cpu, st = min(runs, key=lambda r: r[1])
        ref = ref or cpu
        print(f"| {label} | {wall:.2f} | {cpu:.2f} | {cpu / ref:.2f} | {st.charts} | {st.utilization:.4f} "
              f"| {st.stretch_l2:.4f} | {st.stretch_linf:.2f} | {st.overlap_texels} | {st.detached_faces} |", flush=True)
    del os.environ["CDRF_BAKE_ISOLATE"]
    print(f"\nisolated worker [{load()}]:")
    t0 = time.perf_counter()
    run_isolated(len, [], stage="bench")
    print(f"  fork server start + first call: {time.perf_counter() - t0:.3f} s")
    empty = []
    for _ in range(5):
        t0 = time.perf_counter()
        run_isolated(len, [], stage="bench")
        empty.append(time.perf_counter() - t0)
    print(f"  empty call: {min(empty) * 1000:.0f} ms (best of 5)")
    iso = min((unwrap(mesh, base).stats for _ in range(repeat)), key=lambda s: s.seconds)
    os.environ["CDRF_BAKE_ISOLATE"] = "0"
    inproc = min((unwrap(mesh, base).stats for _ in range(repeat)), key=lambda s: s.seconds)
    del os.environ["CDRF_BAKE_ISOLATE"]
    print(f"  unwrap isolated {iso.seconds:.2f} s ({iso.packs} packs) against in-process "
          f"{inproc.seconds:.2f} s: ratio {iso.seconds / inproc.seconds:.2f} [{load()}]")


def bake_low_polys() -> dict[str, Mesh]:
    """The low polys of the dragon (``--units cm``), bunny and head as ``bake --target-faces 20000``
    makes them."""
    from cdrf_bake.io.meshes import LoadOptions

    out = {}
    for name, path, units in (("dragon", "lm_dragon.obj", "cm"), ("bunny", "cj_stanford-bunny.obj", None),
                              ("head", "LeePerrySmith/LeePerrySmith.obj", None)):
        if (CORPUS / path).is_file():  # the dragon as the everyday bake loads it, the others by default
            load_opts = LoadOptions(units=units) if units else LoadOptions()
            full = load_and_repair(CORPUS / path, load_opts)[1].mesh
            out[name] = simplify(full, SimplifyOptions(target_faces=20_000, hausdorff_samples=1000)).mesh
    return out


def parts(resolution: int, padding: int, repeat: int) -> None:
    import cdrf_bake.geometry.unwrap as uw

    opts = UnwrapOptions(resolution=resolution, padding=padding)
    default_count = uw.part_count
    print(f"{resolution}², padding {padding}, in-process, one part and K parts interleaved, best of "
          f"{repeat} (by CPU) [{load()}]\n")
    print("| mesh | faces | parts | wall s | CPU s | wall ratio | CPU ratio | charts | seam length | L2 stretch "
          "| L∞ stretch | utilization | overlap texels | relaid faces |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    os.environ["CDRF_BAKE_ISOLATE"] = "0"
    try:
        for name, mesh in bake_low_polys().items():
            k = default_count(len(mesh.faces))
            runs: dict[int, list] = {1: [], k: []}
            for _ in range(repeat):
                for count in runs:
                    uw.part_count = lambda n, count=count: count
                    t0, c0 = time.perf_counter(), _cpu()
                    res = unwrap(mesh, opts)
                    runs[count].append((time.perf_counter() - t0, _cpu() - c0, res))
            best = {count: min(r, key=lambda x: x[1]) for count, r in runs.items()}
            seam1 = seam_length(mesh.vertices, mesh.faces, best[1][2].mesh.corner_uv)
            for count, (wall, cpu, res) in best.items():
                st = res.stats
                seam = seam_length(mesh.vertices, mesh.faces, res.mesh.corner_uv)
                print(f"| {name if count == 1 else ''} | {st.faces if count == 1 else ''} | {count} | {wall:.2f} "
                      f"| {cpu:.2f} | {wall / best[1][0]:.2f} | {cpu / best[1][1]:.2f} | {st.charts} "
                      f"| {seam / seam1:.3f} | {st.stretch_l2:.4f} | {st.stretch_linf:.2f} | {st.utilization:.4f} "
                      f"| {st.overlap_texels} | {st.relaid_faces} |", flush=True)
    finally:
        uw.part_count = default_count
        del os.environ["CDRF_BAKE_ISOLATE"]
    print(f"\n[{load()}]")


def overlap(repeat: int) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from cdrf_bake.geometry.curvature import CurvatureEstimator, CurvatureOptions
    from cdrf_bake.io.meshes import LoadOptions

    src = load_and_repair(CORPUS / "lm_dragon.obj", LoadOptions(units="cm"))[1].mesh
    low = bake_low_poly()
    copts = CurvatureOptions(scales=(0.004, 0.0025, 0.0015), crease_angle=math.radians(44))
    uopts = UnwrapOptions(resolution=2048)
    run_isolated(len, [], stage="bench")  # the fork server, started outside the timings

    def curvature():
        return CurvatureEstimator(src.vertices, src.faces, copts.chunk).evaluate(copts)

    print(f"dragon: curvature on {len(src.faces)} faces (three scales), unwrap of {len(low.faces)} faces at 2048²\n")
    print("| run | curvature s | unwrap s | sequential s | overlapped s | ratio | same results | load |")
    print("|---|---|---|---|---|---|---|---|")
    for k in range(repeat):
        t0 = time.perf_counter()
        c = curvature()
        tc = time.perf_counter() - t0
        u = unwrap(low, uopts)
        seq = time.perf_counter() - t0
        t0 = time.perf_counter()
        with ThreadPoolExecutor(1) as pool:
            pending = pool.submit(unwrap, low, uopts)
            c2 = curvature()
            u2 = pending.result()
        par = time.perf_counter() - t0
        same = (np.array_equal(u.mesh.corner_uv, u2.mesh.corner_uv)
                and np.array_equal(c.mean_curvature, c2.mean_curvature))
        print(f"| {k + 1} | {tc:.2f} | {seq - tc:.2f} | {seq:.2f} | {par:.2f} | {par / seq:.2f} | {same} | {load()} |",
              flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--resolution", type=int, default=None, help="default 1024; 2048 with --variants")
    ap.add_argument("--padding", type=int, default=4)
    ap.add_argument("--variants", action="store_true", help="xatlas options on the dragon's bake low poly")
    ap.add_argument("--overlap", action="store_true", help="the unwrap beside the curvature, against after it")
    ap.add_argument("--parts", action="store_true", help="K parts against one mesh on the bakes' low polys")
    args = ap.parse_args()
    if args.parts:
        print(describe())
        parts(args.resolution or 2048, args.padding, max(args.repeat, 1))
        return
    if args.overlap:
        print(describe())
        overlap(max(args.repeat, 2))
        return
    if args.variants:
        print(describe())
        variants(args.resolution or 2048, args.padding, args.repeat)
        return
    args.resolution = args.resolution or 1024
    opts = UnwrapOptions(resolution=args.resolution, padding=args.padding)
    print(describe())
    print(f"[{load()}]", flush=True)
    run_isolated(len, [], stage="bench")  # start the fork server outside the timings
    print(f"resolution {args.resolution}, padding {args.padding}, best of {args.repeat}")
    print()
    print("| mesh | faces | method | s | in xatlas s | packs | charts | atlas | utilization | L2 stretch "
          "| overlap texels | degenerate UV faces | time ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, mesh in meshes().items():
        ours = min((unwrap(mesh, opts) for _ in range(args.repeat)), key=lambda r: r.stats.seconds).stats
        peer = min((direct(mesh, args.resolution, args.padding) for _ in range(args.repeat)),
                   key=lambda r: r[0])
        t, charts, size, report, l2 = peer
        failed = report.degenerate_faces > 0.01 * report.faces  # dropped faces: no usable atlas
        ratio = "peer failed" if failed else f"{ours.seconds / t:.2f}x"
        print(f"| {name} | {ours.faces} | unwrap | {ours.seconds:.2f} | {ours.xatlas_seconds:.2f} "
              f"| {ours.packs} | {ours.charts} "
              f"| {ours.atlas_width}×{ours.atlas_height} | {ours.utilization:.2f} "
              f"| {ours.stretch_l2:.3f} | {ours.overlap_texels} | {ours.degenerate_uv_faces} "
              f"| {ratio} |")
        print(f"| | | xatlas direct | {t:.2f} | {t:.2f} | 1 | {charts} | {size} | {report.utilization:.2f} "
              f"| {l2:.3f} | {report.overlap_texels} | {report.degenerate_faces} | 1 |", flush=True)
    print(f"[{load()}]")


if __name__ == "__main__":
    main()

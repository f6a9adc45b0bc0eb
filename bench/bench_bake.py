"""Benchmark: covered texels per second of the full bake (rasterize + transfer + ring + pad).

The Stanford dragon (corpus, 100k faces) is the source, with its finest-scale mean curvature;
the low poly is the dragon fast-simplified to 20k faces with xatlas UVs; the cage is 2 × the
measured Hausdorff distance of the simplification, as the pipeline passes it.  Measured at 1024²
and 2048², best of 5, against peers timed in the same run on a sample of the same texel points
and extrapolated to every covered texel:

* trimesh loop: ``trimesh.proximity.closest_point`` called per texel, then barycentric
  interpolation (the straightforward approach);
* trimesh batched: the same function called once on the whole sample.

    python bench/bench_bake.py [--sizes 1024,2048] [--repeat 5] [--peer-samples 200]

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

from cdrf_bake import bake as B  # noqa: E402
from cdrf_bake.curvature import curvature  # noqa: E402
from cdrf_bake.mesh import Mesh, load_and_repair  # noqa: E402
from cdrf_bake.simplify import SimplifyOptions, simplify  # noqa: E402


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def dragon():
    from corpus import CORPUS

    _, rep = load_and_repair(CORPUS / "lm_dragon.obj")
    return rep.mesh


def atlas(mesh: Mesh) -> Mesh:
    """The product's xatlas unwrap (positions normalised, overlaps re-packed, exact-size atlas)."""
    from cdrf_bake.unwrap import unwrap

    return unwrap(mesh).mesh


def texel_points(low: Mesh, source: Mesh, size: int) -> np.ndarray:
    """The covered texels' points on the low poly (what every method must look up)."""
    fid, _, _ = B._rasterize(np.asarray(low.corner_uv, float), size, size, "numpy")
    lin = np.flatnonzero(fid.ravel() >= 0)
    u, v = B._centres(lin, size, size)
    origin = source.bounds.mean(0)
    p, _ = B._LowTables(low, np.asarray(low.corner_uv, float), origin).points(fid.ravel()[lin], u, v)
    return p + origin


def peer_loop(source: Mesh, values: np.ndarray, pts: np.ndarray) -> float:
    """Seconds per texel: trimesh closest point called per texel, then barycentric interpolation."""
    import trimesh

    tm = trimesh.Trimesh(source.vertices, source.faces, process=False)
    trimesh.proximity.closest_point(tm, pts[:1])  # build trimesh's caches outside the timing
    t = time.perf_counter()
    for p in pts:
        c, _, tri = trimesh.proximity.closest_point(tm, p[None])
        b = trimesh.triangles.points_to_barycentric(tm.triangles[tri], c)
        _ = (values[source.faces[tri[0]]] * b[0][:, None]).sum(0)
    return (time.perf_counter() - t) / len(pts)


def peer_batched(source: Mesh, values: np.ndarray, pts: np.ndarray) -> float:
    import trimesh

    tm = trimesh.Trimesh(source.vertices, source.faces, process=False)
    trimesh.proximity.closest_point(tm, pts[:1])
    t = time.perf_counter()
    c, _, tri = trimesh.proximity.closest_point(tm, pts)
    b = trimesh.triangles.points_to_barycentric(tm.triangles[tri], c)
    _ = np.einsum("kc,kcs->ks", b, values[source.faces[tri]])
    return (time.perf_counter() - t) / len(pts)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1024,2048")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--peer-samples", type=int, default=200)
    ap.add_argument("--rasterizers", default="auto,numpy")
    args = ap.parse_args(argv)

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
        per_loop = peer_loop(src, h, sample)
        per_batch = peer_batched(src, h, big)
        n = ours[next(iter(ours))].covered_texels
        ref = max(st.texels_per_second for st in ours.values())
        for rast, st in ours.items():
            ph = f"raster {st.raster_seconds:.3f} transfer {st.transfer_seconds:.3f} pad {st.pad_seconds:.3f}"
            print(f"| {size}² | cdrf-bake ({st.rasterizer}, {st.transfer}) | {st.covered_texels} | {st.seconds:.3f} | "
                  f"{st.texels_per_second / 1e6:.2f} | {st.texels_per_second / ref:.2f} | {ph}; "
                  f"{st.closest_fallbacks} fallbacks |", flush=True)
        for name, per in (("trimesh closest_point per texel", per_loop), ("trimesh closest_point batched", per_batch)):
            print(f"| {size}² | {name} (extrapolated) | {n} | {per * n:.1f} | {1 / per / 1e6:.4f} | "
                  f"{1 / per / ref:.2e} | transfer only |", flush=True)
        print(f"|  | [{load()}] |  |  |  | cdrf-bake is {ref * per_loop:.0f}x the per-texel loop, "
              f"{ref * per_batch:.0f}x batched trimesh |  |", flush=True)


if __name__ == "__main__":
    main()

"""Benchmark: the thickness map (cdrf_bake.geometry.thickness) -- accuracy on analytic shapes, and its cost
on a corpus scan.

Accuracy (relative error of the per-vertex thickness against the exact one, median / p95 / max):

* a sphere of radius r (icosphere, 20k faces): 2r along -n; the cone variant against its closed form
  2r (1 + cos 30 deg)/2;
* a 4 mm slab 10 cm across (its vertices 1 cm or more from the rim): its width;
* noisy spheres: radial noise of 0.2, 0.5 and 1 % of r per vertex, with the curvature stage's fitted
  normals (what the pipeline passes) and with the faces' area-weighted normals;
* spheres with a hole (a cap removed, 0.1 r to 0.4 r across): how many vertices miss, and the error
  after they take the nearest measured vertex's value;

Cost: the Stanford bunny of the corpus (cj_stanford-bunny.obj, 69k faces, open base), loaded and repaired as
a bake does, its fitted normals from the curvature estimator: seconds of ``thickness`` (best of
--repeat), rays per second and microseconds per source face; then the thickness bake onto the bunny
simplified to 10k faces and unwrapped at --size (the pipeline's transfer with its cage): seconds per
million covered texels, and the bytes of thickness.exr (half) and of the thickness PNG.

    python bench/bench_thickness.py [--repeat 3] [--size 1024]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from _machine import describe, load  # noqa: E402
from cdrf_bake.core.mesh import Mesh  # noqa: E402
from cdrf_bake.geometry.thickness import CONE_ANGLE, ThicknessOptions, thickness  # noqa: E402

R = 0.01


def _fitted_normals(v, f):
    from cdrf_bake.geometry.curvature import CurvatureEstimator, CurvatureOptions

    est = CurvatureEstimator(np.asarray(v, np.float64), np.asarray(f, np.int64), 2048)
    return est.evaluate(CurvatureOptions(scales=(0.0,)).validate()).normals


def _row(name, rel, extra=""):
    a = np.abs(rel)
    print(f"  {name:<44} median {np.median(rel):+.4f}  p95 {np.percentile(a, 95):.4f}  max {a.max():.4f}  {extra}")


def accuracy():
    import trimesh

    print("accuracy (relative error of the thickness)")
    s = trimesh.creation.icosphere(subdivisions=5, radius=R)
    v, f = np.asarray(s.vertices), np.asarray(s.faces, np.int64)
    t, _ = thickness(Mesh(v, f))
    _row(f"sphere {len(f)} faces, normal", t / (2 * R) - 1)
    t, _ = thickness(Mesh(v, f), opts=ThicknessOptions(mode="cone", rays=16))
    _row("sphere, cone (vs 2r(1+cos30)/2)", t / (R * (1 + np.cos(CONE_ANGLE))) - 1)
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.004)).subdivide_to_size(0.005)
    t, _ = thickness(Mesh(np.asarray(box.vertices), np.asarray(box.faces, np.int64)))
    inner = (np.abs(box.vertices[:, :2]) < 0.04).all(1)
    _row(f"slab 4 mm, {inner.sum()} inner vertices", t[inner] / 0.004 - 1)
    for amp in (0.002, 0.005, 0.01):
        vn = v * (1 + amp * np.random.default_rng(1).standard_normal(len(v)))[:, None]
        t, _ = thickness(Mesh(vn, f), _fitted_normals(vn, f))
        _row(f"sphere, {amp:.1%} r noise, fitted normals", t / (2 * R) - 1)
        t, _ = thickness(Mesh(vn, f))
        _row(f"sphere, {amp:.1%} r noise, face normals", t / (2 * R) - 1)
    for cap in (0.05, 0.1, 0.2):
        keep = (s.triangles_center / R)[:, 2] < np.cos(cap)
        m = Mesh(v, f[keep])
        used = np.unique(m.faces)
        t, st = thickness(m)
        t1, st1 = thickness(m, opts=ThicknessOptions(rays=1))
        _row(f"sphere, hole {2 * np.sin(cap):.1f} r across", t[used] / (2 * R) - 1,
             f"misses {st.miss_vertices} (1 ray: {st1.miss_vertices})")


def cost(repeat: int, size: int):
    from corpus import CORPUS

    from cdrf_bake.geometry.bake import BakeOptions, bake
    from cdrf_bake.geometry.repair import load_and_repair
    from cdrf_bake.geometry.simplify import SimplifyOptions, simplify
    from cdrf_bake.geometry.unwrap import unwrap
    from cdrf_bake.io.textures import encode_thickness_png, write_thickness_exr

    _, rep = load_and_repair(CORPUS / "cj_stanford-bunny.obj")
    src = rep.mesh
    normals = _fitted_normals(src.vertices, src.faces)
    print(f"\ncost: the corpus bunny, {len(src.faces)} faces, {len(src.vertices)} vertices ({load()})")
    for mode, rays in (("normal", 9), ("cone", 9), ("cone", 32)):
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            t, st = thickness(src, normals, ThicknessOptions(mode=mode, rays=rays))
            best = min(best, time.perf_counter() - t0)
        print(f"  thickness {mode:<6} {rays:>2} rays: {best:.3f} s, {st.rays / best / 1e6:.2f} M rays/s, "
              f"{best / len(src.faces) * 1e6:.2f} us per source face; misses {st.miss_vertices}, "
              f"median {st.median_m * 1000:.2f} mm of a {src.bbox_diagonal * 1000:.0f} mm diagonal")
    t, _ = thickness(src, normals)
    simp = simplify(src, SimplifyOptions(simplifier="fast", target_faces=10000).validate())
    low = unwrap(simp.mesh).mesh
    cage = 2 * simp.stats.hausdorff_max
    best, res = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = bake(low, src, t, BakeOptions(size=size).validate(), cage=cage)
        best = min(best, time.perf_counter() - t0)
    n = res.stats.covered_texels
    print(f"  thickness bake {size}^2: {best:.3f} s for {n} covered texels = {best / n * 1e6:.2f} s per 1M texels "
          f"({load()})")
    with tempfile.TemporaryDirectory() as d:
        write_thickness_exr(Path(d) / "t.exr", res.image, res.coverage, "normal")
        exr = (Path(d) / "t.exr").stat().st_size
    png, factor = encode_thickness_png(res.image, res.coverage)
    print(f"  bytes: thickness.exr {exr}, thickness PNG {len(png)} (full scale {factor * 1000:.2f} mm)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--size", type=int, default=1024)
    a = ap.parse_args(argv)
    print(describe())
    accuracy()
    cost(a.repeat, a.size)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Curvature speed and accuracy against trimesh's ball measure and libigl's quadric fit, one run.

    python bench/bench_curvature.py [--faces 100000] [--big 1000000] [--trimesh-samples 2000]

Meshes (tests/surfaces.py): a decimated irregular unit sphere and a jittered torus at --faces,
a 1 % normal-noise sphere for the world scale 0.1 r, and a jittered icosphere at --big faces
for the 1M-face figure.  Errors are |H - H_exact| / H_exact, median / p95 / max.  trimesh's
discrete_mean_curvature_measure is timed on --trimesh-samples vertices and extrapolated to the
whole mesh (it takes tens of seconds per 100k faces); libigl runs on every vertex.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import surfaces as S  # noqa: E402
from cdrf_bake.curvature import CurvatureEstimator, CurvatureOptions  # noqa: E402


def stats(err):
    return f"{100 * np.median(err):.3f} / {100 * np.percentile(err, 95):.3f} / {100 * err.max():.2f} %"


def timed(fn, repeat=2):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def igl_fit(v, f, radius, ring=True):
    import igl

    _, _, p1, p2, _ = igl.principal_curvature(v, f, radius, ring)
    return np.abs(0.5 * (p1 + p2))


def trimesh_measure(v, f, rho, samples):
    mesh = trimesh.Trimesh(v, f, process=False)
    idx = np.random.default_rng(0).choice(len(v), min(samples, len(v)), replace=False)
    t = time.perf_counter()
    h = trimesh.curvature.discrete_mean_curvature_measure(mesh, v[idx], rho) / (np.pi * rho ** 2)
    return (time.perf_counter() - t) * len(v) / len(idx), idx, h


def row(name, seconds, faces, err):
    per = seconds * 1e5 / faces
    print(f"| {name} | {stats(err)} | {seconds:.2f} | {per:.2f} |")
    return per


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--faces", type=int, default=100_000)
    ap.add_argument("--big", type=int, default=1_000_000)
    ap.add_argument("--trimesh-samples", type=int, default=2000)
    a = ap.parse_args()
    print("| method | H error median / p95 / max | s | s per 100k faces |\n|---|---|---|---|")

    for label, make in (("sphere (decimated)", S.sphere), ("torus (jittered)", S.torus)):
        v, f, h, *_ = make(faces=a.faces)
        print(f"| **{label}, {len(f)} faces, finest scale** | | | |")
        t, he = timed(lambda: CurvatureEstimator(v, f).evaluate(CurvatureOptions()).mean_curvature[:, 0])
        mine = row("cdrf-bake 3-ring quartic", t, len(f), S.relative_error(he, h))
        t, hi = timed(lambda: igl_fit(v, f, 2))
        peer = row("libigl principal_curvature (2-ring)", t, len(f), S.relative_error(hi, h))
        edge = np.linalg.norm(v[f] - v[np.roll(f, 1, 1)], axis=2).mean()
        t, idx, ht = trimesh_measure(v, f, 2 * edge, a.trimesh_samples)
        tm = row(f"trimesh ball measure r = 2 edges (extrapolated)", t, len(f), S.relative_error(ht, h[idx]))
        print(f"| ratio time libigl / ours = {peer / mine:.2f}, trimesh / ours = {tm / mine:.1f} | | | |")

    v, f, h, *_ = S.sphere(faces=a.faces)
    vn = S.normal_noise(v, f, 0.01)
    print(f"| **noisy sphere (1 % edge), {len(f)} faces, scale 0.1 r** | | | |")
    est = CurvatureEstimator(vn, f)
    est.finest()
    t, res = timed(lambda: est.ball(0.1))
    mine = row("cdrf-bake quadric ball (scale only, set-up shared)", t, len(f), S.relative_error(res[0][est.inv], h))
    edge = np.linalg.norm(vn[f] - vn[np.roll(f, 1, 1)], axis=2).mean()
    t, hi = timed(lambda: igl_fit(vn, f, int(round(0.1 / edge)), False), 1)
    peer = row(f"libigl ball radius {0.1 / edge:.0f} edges", t, len(f), S.relative_error(hi, h))
    t, hi8 = timed(lambda: igl_fit(vn, f, 8), 1)
    row("libigl 8-ring", t, len(f), S.relative_error(hi8, h))
    t, idx, ht = trimesh_measure(vn, f, 0.1, a.trimesh_samples // 4)
    tm = row("trimesh ball measure r = 0.1 (extrapolated)", t, len(f), S.relative_error(ht, h[idx]))
    print(f"| ratio time libigl ball / ours = {peer / mine:.2f}, trimesh / ours = {tm / mine:.1f} | | | |")

    sub = int(round(np.log(a.big / 20) / np.log(4)))
    ico = trimesh.creation.icosphere(subdivisions=sub)
    rng = np.random.default_rng(0)
    vb = ico.vertices + rng.normal(scale=0.05 * ico.edges_unique_length.mean(), size=ico.vertices.shape)
    vb /= np.linalg.norm(vb, axis=1, keepdims=True)
    fb = np.asarray(ico.faces, np.int64)
    print(f"| **jittered icosphere, {len(fb)} faces** | | | |")
    t0 = time.perf_counter()
    est = CurvatureEstimator(vb, fb)
    hb, *_ = est.finest()
    t_fine = time.perf_counter() - t0
    row("cdrf-bake finest (incl. set-up)", t_fine, len(fb), np.abs(hb - 1))
    t, res = timed(lambda: est.ball(0.02), 1)
    row("cdrf-bake ball 0.02 r", t, len(fb), S.relative_error(res[0], 1.0))
    print(f"\nper 1M faces: finest {t_fine * 1e6 / len(fb):.1f} s, ball {t * 1e6 / len(fb):.1f} s")


if __name__ == "__main__":
    main()

"""fast-simplification against pymeshlab's quadric collapse on a 100k-face mesh, measured in one run.

    python bench/bench_simplify.py [--mesh PATH] [--ratios 0.5,0.1,0.02] [--repeat 1]

For each ratio (fraction of faces kept) prints, as a markdown table, the faces reached, the
simplification time (best of --repeat; "quality" includes its isolated worker), the measured
symmetric Hausdorff error (max and mean, relative to the bounding-box diagonal) and the time
ratio quality / fast.  A second table measures what isolating pymeshlab costs: the same
"quality" call in-process (CDRF_BAKE_ISOLATE=0) and in the worker.  The mesh is read with
trimesh.load(process=False) and welded by exact position.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe, load  # noqa: E402
from cdrf_bake.core.isolate import run_isolated  # noqa: E402
from cdrf_bake.core.mesh import Mesh  # noqa: E402
from cdrf_bake.geometry.simplify import SimplifyOptions, _quality_worker, simplify  # noqa: E402

DRAGON = Path(__file__).resolve().parents[2] / "shared" / "corpus" / "lm_dragon.obj"


def read(path: Path) -> Mesh:
    m = trimesh.load(path, process=False, force="mesh")
    v, inverse = np.unique(np.asarray(m.vertices, np.float64), axis=0, return_inverse=True)
    return Mesh(v, inverse.reshape(-1)[np.asarray(m.faces, np.int64)])


def best(opts: SimplifyOptions, mesh: Mesh, repeat: int):
    runs = [simplify(mesh, opts) for _ in range(repeat)]
    return min(runs, key=lambda r: r.stats.seconds)


def isolation_cost(mesh: Mesh, target: int, repeat: int) -> list[tuple[str, float]]:
    args = (mesh.vertices, mesh.faces, target, False)
    rows = []
    for label, isolate in (("in-process", False), ("isolated worker", True)):
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            run_isolated(_quality_worker, *args, stage="bench", isolate=isolate)
            times.append(time.perf_counter() - t0)
        rows.append((label, min(times)))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", type=Path, default=DRAGON)
    ap.add_argument("--ratios", default="0.5,0.1,0.02")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    print(describe())
    print(f"[{load()}]", flush=True)
    mesh = read(args.mesh)
    ratios = [float(r) for r in args.ratios.split(",")]
    run_isolated(len, [], stage="bench")  # start the fork server outside the timings

    print(f"mesh: {args.mesh.name}, {len(mesh.faces)} faces, {len(mesh.vertices)} vertices, "
          f"bbox diagonal {mesh.bbox_diagonal:.4g}")
    print()
    print("| ratio | simplifier | faces out | seconds | Hausdorff max / diag | Hausdorff mean / diag "
          "| measure s | quality / fast time |")
    print("|---|---|---|---|---|---|---|---|")
    for ratio in ratios:
        fast = best(SimplifyOptions(simplifier="fast", ratio=ratio), mesh, args.repeat).stats
        quality = best(SimplifyOptions(simplifier="quality", ratio=ratio), mesh, args.repeat).stats
        for s in (fast, quality):
            speed = f"{quality.seconds / fast.seconds:.1f}x" if s is quality else ""
            print(f"| {ratio:g} | {s.simplifier} | {s.faces_out} | {s.seconds:.2f} "
                  f"| {s.hausdorff_max_rel:.2e} | {s.hausdorff_mean_rel:.2e} "
                  f"| {s.hausdorff_seconds:.2f} | {speed} |")

    target = int(round(ratios[len(ratios) // 2] * len(mesh.faces)))
    print()
    print(f"isolation cost, quality to {target} faces (best of {max(args.repeat, 1)}):")
    print()
    print("| pymeshlab run | seconds |")
    print("|---|---|")
    rows = isolation_cost(mesh, target, max(args.repeat, 1))
    for label, t in rows:
        print(f"| {label} | {t:.2f} |")
    print(f"| worker overhead | {rows[1][1] - rows[0][1]:+.2f} |")
    print(f"[{load()}]")


if __name__ == "__main__":
    main()

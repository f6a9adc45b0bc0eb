"""End-to-end `cdrf-bake bake` on the corpus dragon (100k faces -> 20k, 2048^2, three scales), per stage.

Issue 19's target: <= 10 s on a 2-core machine (issue 4's was 30 s).  Prints the wall time of the
real command and the per-stage breakdown from its manifest, each stage's share of the wall time (the simplify and the unwrap run beside the curvature: their rows
are the waits after it, their own seconds printed below),
what is left over (interpreter start-up, imports, writing the manifest), and the child's peak RSS
as KB per input face above the interpreter's baseline (cdrf_bake.pipeline.jobs models a batch's
memory with it).
There is no peer for the whole command (no other tool bakes CDRF assets), so no ratio
is printed here; the per-stage peers (curvature vs libigl/trimesh, the LUT vs scipy
quadrature, transfer vs a per-texel AABB closest-point loop) are measured in
bench_curvature.py, bench_lut.py and bench_bake.py.  The machine is shared: the load
average before and after each run is printed.

    python bench/bench_bake_e2e.py [MESH] [--texture-size 2048] [--repeat 1]
    python bench/bench_bake_e2e.py /work/big/dragon_loop2_1600k.ply --units file   # a big scan, defaults
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _machine import describe, load  # noqa: E402
from cdrf_bake.pipeline.jobs import BASELINE_B  # noqa: E402
from cdrf_bake.pipeline.run import STAGES  # noqa: E402

DRAGON = ROOT.parent / "shared" / "corpus" / "lm_dragon.obj"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("mesh", nargs="?", default=str(DRAGON))
    ap.add_argument("--texture-size", default="2048")
    ap.add_argument("--target-faces", default="20000")
    ap.add_argument("--sigma0", default="4mm,2.5mm,1.5mm", help="three distinct values -> three scales")
    ap.add_argument("--units", default="cm", help="the dragon read as a 14 cm figurine, so mm scales resolve "
                    "('file': the default preset on the file as it is, e.g. a big scan)")
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    print(describe())
    mesh = str(Path(a.mesh).resolve())
    for k in range(a.repeat):
        print(f"[{load()}] run {k + 1} ...", flush=True)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            cmd = [sys.executable, "-m", "cdrf_bake", "bake", mesh, "-o", tmp, "--json", "--no-cache"]  # every stage
            if a.units != "file":
                cmd += ["--texture-size", a.texture_size, "--target-faces", a.target_faces,
                        "--sigma0", a.sigma0, "--units", a.units]
            with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
                p = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=ROOT)  # this checkout's package
                _, status, usage = os.wait4(p.pid, 0)  # the child's own peak RSS, not the largest so far
                wall = time.perf_counter() - t0
                if os.waitstatus_to_exitcode(status) != 0:
                    err.seek(0)
                    sys.exit(f"bake failed: {err.read().decode(errors='replace')}")
            m = json.loads((Path(tmp) / "manifest.json").read_text())
        faces = m["stats"]["simplify"]["faces_in"]
        peak = usage.ru_maxrss * 1024  # bytes (Linux reports KiB)
        print(f"  peak RSS {peak / 2**30:.2f} GB: {(peak - BASELINE_B) / faces / 1024:.2f} KB per input face above "
              f"the {BASELINE_B / 2**20:.0f} MiB baseline (cdrf_bake.pipeline.jobs), {faces} faces")
        t = m["timings"]
        print(f"[{load()}] run {k + 1}: wall {wall:.1f} s (stages {sum(t.values()):.1f} s, the rest is start-up and "
              f"imports); issue 19's target <= 10 s: {'met' if wall <= 10 else 'NOT met'}")
        print("\n| stage | s | share of wall |\n|---|---|---|")
        for stage, s in sorted(t.items(), key=lambda kv: STAGES.index(kv[0]) if kv[0] in STAGES else len(STAGES)):
            print(f"| {stage} | {s:.2f} | {100 * s / wall:.1f} % |")
        rest = wall - sum(t.values())
        print(f"| other (start-up, imports, manifest) | {rest:.2f} | {100 * rest / wall:.1f} % |")
        print(f"| **wall** | {wall:.2f} | 100 % |\n")
        beside = m["stats"].get("beside_curvature")
        if beside:  # their timings above are the waits after the curvature
            print("  beside the curvature (own seconds): " + ", ".join(f"{n} {s:.2f}" for n, s in beside["seconds"].items()))
        b = m["stats"]["bake"]
        print(f"  bake: {b['covered_texels']} covered texels, {b['texels_per_second'] / 1e6:.2f} M texels/s; "
              f"simplify {m['stats']['simplify']['faces_in']} -> {m['stats']['simplify']['faces_out']} faces; "
              f"scales {m['options']['scales_m']}")
        for w in m["warnings"]:
            print(f"  warning: {w}")


if __name__ == "__main__":
    main()

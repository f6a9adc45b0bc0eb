"""The dragon bake's file stages and measurements (export, preview, measure, the normal map's decision)
of this checkout against another one (e.g. a `git worktree` of main), alternately in one run.

    python bench/bench_file_stages.py --against ../main [--repeat 4]

Each run is the real ``bake`` (the corpus dragon, 100k -> 20k faces, 2048^2, three scales, as
bench_bake_e2e.py) in a child process, in-process (no supervisor), with the compute stages (load,
curvature, simplify, unwrap, bake, normal map, LUT) read from a stage cache that both checkouts
share: its key is pinned to a constant instead of the source's hash, so editing io/, render/ or
analysis/ does not miss it.  That is valid only when the two checkouts compute the same stage
results (the script says so; the first run fills the cache, ~30 s).  The measurement ("error") and
its surface samples are never cached, so measure and normal_map (the decision measures two
candidates) are recomputed every run; export and preview write their files every run.  Prints
each run's seconds from the manifest, then the median per stage and this / against; the files
of the last two runs are compared byte for byte.  The machine is shared: the load average is
printed with each run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _machine import describe, load  # noqa: E402

DRAGON = ROOT.parent / "shared" / "corpus" / "lm_dragon.obj"
ARGS = ["--units", "cm", "--sigma0", "4mm,2.5mm,1.5mm", "--texture-size", "2048", "--target-faces", "20000", "--json"]
STAGES = ("export", "preview", "measure", "normal_map")
CHILD = r"""
import contextlib, io, json, os, sys
import cdrf_bake.pipeline.cache as cache
cache.environment = lambda: "bench_file_stages: pinned"  # both checkouts share the compute stages
import cdrf_bake.pipeline.stages as stages
stages.Stages.CACHED = tuple(s for s in stages.Stages.CACHED if s not in ("error", "samples"))
from cdrf_bake.cli.main import main
with contextlib.redirect_stdout(io.StringIO()):
    code = main(["bake", sys.argv[1], "-o", sys.argv[2], *sys.argv[3:]])
print(json.dumps(json.load(open(os.path.join(sys.argv[2], "manifest.json")))["timings"]))
sys.exit(code)
"""


def run(checkout: Path, mesh: Path, out: Path, cache_dir: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(checkout), "XDG_CACHE_HOME": str(cache_dir), "CDRF_BAKE_ISOLATE": "0"}
    p = subprocess.run([sys.executable, "-c", CHILD, str(mesh), str(out), *ARGS], capture_output=True, text=True,
                       env=env, cwd=checkout)
    if p.returncode != 0:
        sys.exit(f"bake with {checkout} failed: {p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--against", required=True, help="another checkout of cdrf-bake (its folder)")
    ap.add_argument("--mesh", default=str(DRAGON))
    ap.add_argument("--repeat", type=int, default=4)
    a = ap.parse_args()
    print(describe())
    trees = {"this": ROOT, "against": Path(a.against).resolve()}
    seconds = {k: {s: [] for s in STAGES} for k in trees}
    with tempfile.TemporaryDirectory() as tmp:
        cache_dir = Path(tmp) / "cache"
        print(f"[{load()}] filling the shared stage cache (one bake with this checkout) ...", flush=True)
        run(ROOT, Path(a.mesh), Path(tmp) / "fill", cache_dir)
        print("\n| run | tree | load | " + " | ".join(STAGES) + " |\n|---|---|---|" + "---|" * len(STAGES))
        for k in range(a.repeat):
            for name, tree in trees.items():
                out = Path(tmp) / f"{name}{k}"
                t = run(tree, Path(a.mesh), out, cache_dir)
                for s in STAGES:
                    seconds[name][s].append(t.get(s, 0.0))
                print(f"| {k + 1} | {name} | {load()} | " + " | ".join(f"{t.get(s, 0.0):.2f}" for s in STAGES) + " |",
                      flush=True)
        last = a.repeat - 1
        names = sorted(p.name for p in (Path(tmp) / f"this{last}").iterdir() if p.name != "manifest.json")
        differ = [n for n in names if (Path(tmp) / f"this{last}" / n).read_bytes()
                  != (Path(tmp) / f"against{last}" / n).read_bytes()]
    print("\n| stage | this s (median) | against s (median) | this / against |\n|---|---|---|---|")
    for s in STAGES:
        m, o = statistics.median(seconds["this"][s]), statistics.median(seconds["against"][s])
        print(f"| {s} | {m:.2f} | {o:.2f} | {m / o if o else float('nan'):.2f} |")
    print(f"\nfiles of the last runs: {len(names) - len(differ)} of {len(names)} byte-identical"
          + (f"; differ: {', '.join(differ)}" if differ else ""))


if __name__ == "__main__":
    main()

"""Wall time of one bake with `cdrf-bake batch --threads-per-bake 1` against `--threads-per-bake 2`, in one run.

The corpus dragon (lm_dragon.obj, 100k faces, watertight) at the default preset (``--quality`` to change it),
baked by a one-asset batch into a fresh OUTDIR each time, with a fresh empty stage cache (a fresh
XDG_CACHE_HOME whose cdrf-bake/numba and cdrf-bake/scatter folders link to the user's: every stage
is computed, numba's compilation is not paid), in the order T1 T2 T2 T1 per repeat (ABBA: a load
that drifts during the run weighs on both alike).  Printed: each run's wall, the bake child's own
seconds and the CPU seconds of its whole process tree, the load average around it, the medians per
T and the ratios T1/T2; and whether the
two thread counts' outputs are byte-identical (every file but manifest.json, whose timings differ).
No assertions (speed goes here, not to tests/).

    python bench/bench_threads.py [--repeat 2] [--quality draft] [--mesh PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _machine import describe, load  # noqa: E402

CORPUS = ROOT.parent / "shared" / "corpus"
if not CORPUS.is_dir():
    CORPUS = Path("/work/shared/corpus")


def bake(manifest: Path, out: Path, threads: int, cache: Path) -> tuple[float, float, float, dict[str, bytes]]:
    """(wall seconds, the asset's own seconds, CPU seconds of the whole process tree, {file: bytes} of
    its OUTDIR) of one batch run."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cdrf-bake"
    (cache / "cdrf-bake").mkdir(parents=True)
    for kept in ("numba", "scatter"):
        (base / kept).mkdir(parents=True, exist_ok=True)
        (cache / "cdrf-bake" / kept).symlink_to(base / kept, target_is_directory=True)
    env = {**os.environ, "XDG_CACHE_HOME": str(cache), "PYTHONPATH": str(ROOT)}
    env.pop("NUMBA_CACHE_DIR", None)
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "cdrf_bake", "batch", str(manifest), "-o", str(out), "--json",
                        "--threads-per-bake", str(threads)], capture_output=True, text=True, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    if p.returncode != 0:
        raise SystemExit(f"exit {p.returncode}: {p.stderr.strip()[-400:]}")
    asset = json.loads(p.stdout.splitlines()[-1])["assets"][0]
    assert asset["cached"] == [], asset["cached"]
    folder = out / "dragon"
    files = {q.relative_to(folder).as_posix(): q.read_bytes() for q in sorted(folder.rglob("*")) if q.is_file()}
    return wall, asset["seconds"], cpu, files


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--quality", default=None)
    ap.add_argument("--mesh", default=str(CORPUS / "lm_dragon.obj"))
    args = ap.parse_args()
    print(describe())
    with tempfile.TemporaryDirectory(prefix="cdrf-bench-threads-") as tmp:
        tmp = Path(tmp)
        manifest = tmp / "dragon.toml"
        manifest.write_text(("[defaults]\n" + f'quality = "{args.quality}"\n' if args.quality else "") +
                            f'[[asset]]\nname = "dragon"\ninput = "{Path(args.mesh).as_posix()}"\n')
        walls: dict[int, list[float]] = {1: [], 2: []}
        cpus: dict[int, list[float]] = {1: [], 2: []}
        outputs: dict[int, dict[str, bytes]] = {}
        k = 0
        for _ in range(args.repeat):
            for t in (1, 2, 2, 1):
                k += 1
                before = load()
                wall, own, cpu, files = bake(manifest, tmp / f"out{k}", t, tmp / f"cache{k}")
                walls[t].append(wall)
                cpus[t].append(cpu)
                outputs.setdefault(t, files)
                print(f"T={t}: wall {wall:6.2f} s, bake {own:6.2f} s, CPU {cpu:6.2f} s   ({before} -> {load()})",
                      flush=True)
        m1, m2 = statistics.median(walls[1]), statistics.median(walls[2])
        print(f"median wall: T=1 {m1:.2f} s, T=2 {m2:.2f} s; T1/T2 = {m1 / m2:.3f}")
        c1, c2 = statistics.median(cpus[1]), statistics.median(cpus[2])
        print(f"median CPU:  T=1 {c1:.2f} s, T=2 {c2:.2f} s; T1/T2 = {c1 / c2:.3f}")
        a, b = outputs[1], outputs[2]
        same = sorted(a) == sorted(b) and all(a[n] == b[n] for n in a if n != "manifest.json")
        print(f"outputs T=1 vs T=2: {'byte-identical' if same else 'DIFFERENT'} ({len(a) - 1} files + manifest.json)")


if __name__ == "__main__":
    main()

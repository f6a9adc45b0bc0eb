"""Per-asset overhead of `cdrf-bake batch --scheduler` (Dask) against the local batch, in one run.

Issue 22's target: the cluster path costs <= 10 % per asset over a local `-j N` batch on the
corpus at `--quality draft`.  One manifest of six small-to-medium corpus meshes (one of them Bob,
whose .mtl and texture travel with it) with `quality = "draft"`, baked alternately by

    cdrf-bake batch MANIFEST -j N --json                    (local: one supervised child per asset)
    cdrf-bake batch MANIFEST --scheduler local:N --json     (a LocalCluster of N one-thread workers)

into fresh OUTDIRs each time, each run with a fresh empty stage cache (a fresh XDG_CACHE_HOME, which
the bake children of both paths inherit -- `no_cache` is not a manifest key), so both paths compute
every stage and write its cache entries; its cdrf-bake/numba and cdrf-bake/scatter folders are
links to the user's, so neither path pays numba's compilation (a farm worker pays it once).  With
`--scheduler tcp://` the external workers keep their own environment and stage cache: point their
XDG_CACHE_HOME at an empty folder, or expect cached stages from the second run on (the `cached`
column says).

Printed: the wall of each run; the sum of the per-asset seconds (each bake child's own time); the
cluster's start-up measured on its own (a LocalCluster of N workers started and a Client connected
until N workers answer, as `cluster.connect()` does; for tcp:// only the Client's connect); the
cluster's wall without that start-up (its steady state); the ratios cluster/local of all three; the
steady-state overhead per asset in seconds; each task's wait (submission to start on its worker);
the bytes per asset that travel (the input and the files it refers to, as cluster.payload() carries
them; the OUTDIR's files that come back); and the load average around each run.  No assertions
(speed goes here, not to tests/).

    python bench/bench_cluster.py [--workers 2] [--repeat 1]
    python bench/bench_cluster.py --scheduler tcp://HOST:8786      # an external cluster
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
from cdrf_bake.pipeline.batch import Asset  # noqa: E402
from cdrf_bake.pipeline.cluster import payload  # noqa: E402

CORPUS = ROOT.parent / "shared" / "corpus"
if not CORPUS.is_dir():
    CORPUS = Path("/work/shared/corpus")
# (name, corpus path, units): small-to-medium meshes; units as tests/test_corpus_bake.py sets them
# (the file's own unit, but millimetres for the .unitsmm. STL -- none of these)
ASSETS = [
    ("igl_bunny", "igl_bunny.off", None),                     # 7k faces, watertight
    ("bob", "keenan_bob/bob_tri.obj", None),                  # 11k faces + its .mtl and texture
    ("fandisk", "cj_fandisk.obj", None),                      # 13k faces, CAD edges
    ("cl_dragon", "cl_dragon.obj", None),                     # 10k faces, boundary + non-manifold
    ("duck", "trimesh_Duck.glb", None),                       # 4k faces, textured GLB
    ("bunny_res2", "trimesh_bunny_stanford_res2.ply", None),  # 16k faces, ASCII PLY
]


def write_manifest(folder: Path) -> Path:
    lines = ['[defaults]', 'quality = "draft"', '']
    for name, rel, units in ASSETS:
        lines += ['[[asset]]', f'name = "{name}"', f'input = "{(CORPUS / rel).as_posix()}"']
        if units:
            lines.append(f'units = "{units}"')
        lines.append('')
    path = folder / "bench_cluster.toml"
    path.write_text("\n".join(lines))
    return path


def carried_bytes() -> dict[str, tuple[int, int]]:
    """{asset: (bytes of the input, bytes of the files it refers to)} as a task carries them."""
    out = {}
    for name, rel, _ in ASSETS:
        spec, blobs = payload(Asset(name, CORPUS / rel, Path("out") / name, {}))
        sizes = [len(blobs[d]) for _, d in spec["files"]]
        out[name] = (sizes[0], sum(sizes[1:]))
    return out


def run_batch(manifest: Path, outroot: Path, extra: list[str], cache: Path) -> dict:
    """One `cdrf-bake batch --json` run with the empty stage cache ``cache``: wall, the final batch
    event, the per-asset events."""
    cmd = [sys.executable, "-m", "cdrf_bake", "batch", str(manifest), "-o", str(outroot), "--json", *extra]
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cdrf-bake"
    (cache / "cdrf-bake").mkdir(parents=True)
    for kept in ("numba", "scatter"):  # compiled kernels and scattering tables stay warm: only stages are cold
        (base / kept).mkdir(parents=True, exist_ok=True)
        (cache / "cdrf-bake" / kept).symlink_to(base / kept, target_is_directory=True)
    env = {**os.environ, "XDG_CACHE_HOME": str(cache)}
    env.pop("NUMBA_CACHE_DIR", None)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    events = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
    last = next((e for e in reversed(events) if e.get("event") == "batch"), {})
    if p.returncode != 0:
        print(f"  ! exit {p.returncode}: {p.stderr.strip()[-400:]}")
    return {"wall": wall, "batch": last, "assets": {a["name"]: a for a in last.get("assets", [])}}


def startup(scheduler: str, workers: int) -> float:
    """Seconds to a connected Client with its workers answering, by cluster.connect() itself."""
    import warnings

    from cdrf_bake.pipeline.cluster import connect

    warnings.filterwarnings("ignore", message="Port .* is already in use")  # the dashboard moves to a free port
    t0 = time.perf_counter()
    with connect(scheduler) as client:
        client.wait_for_workers(workers if scheduler.startswith("local:") else 1)
        return time.perf_counter() - t0


def outdir_bytes(outroot: Path) -> dict[str, int]:
    if not outroot.is_dir():
        return {}
    return {d.name: sum(f.stat().st_size for f in d.rglob("*") if f.is_file())
            for d in sorted(outroot.iterdir()) if d.is_dir()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", type=int, default=2, help="-j of the local batch and N of local:N (default 2)")
    ap.add_argument("--scheduler", default=None, help="tcp://HOST:PORT of an external cluster (default local:N)")
    ap.add_argument("--repeat", type=int, default=1, help="local/cluster pairs, alternated (default 1)")
    args = ap.parse_args()
    scheduler = args.scheduler or f"local:{args.workers}"
    print(describe(("numpy", "trimesh", "distributed", "dask")))
    carried = carried_bytes()
    with tempfile.TemporaryDirectory(prefix="bench-cluster-") as tmp:
        tmp = Path(tmp)
        manifest = write_manifest(tmp)
        print(f"{len(ASSETS)} corpus assets, quality draft, no stage cache; local -j {args.workers} "
              f"vs --scheduler {scheduler}")
        rows = []
        for i in range(args.repeat):
            before = load()
            up = startup(scheduler, args.workers)
            local = run_batch(manifest, tmp / f"local{i}", ["-j", str(args.workers)], tmp / f"cache-local{i}")
            out_b = outdir_bytes(tmp / f"local{i}")
            clus = run_batch(manifest, tmp / f"cluster{i}", ["--scheduler", scheduler], tmp / f"cache-cluster{i}")
            rows.append((local, clus, up, out_b))
            sl = sum(a.get("seconds", 0) for a in local["assets"].values())
            sc = sum(a.get("seconds", 0) for a in clus["assets"].values())
            n = len(ASSETS)
            steady = clus["wall"] - up
            print(f"run {i + 1}: {before} -> {load()}")
            print(f"  wall: local {local['wall']:.2f} s, cluster {clus['wall']:.2f} s "
                  f"(ratio {clus['wall'] / local['wall']:.3f})")
            print(f"  cluster start-up (to {args.workers} workers answering, measured alone): {up:.2f} s; "
                  f"cluster wall without it {steady:.2f} s (ratio {steady / local['wall']:.3f}, "
                  f"overhead {(steady - local['wall']) / n:+.2f} s per asset)")
            print(f"  sum of per-asset seconds: local {sl:.2f} s, cluster {sc:.2f} s (ratio {sc / sl:.3f})")
            statuses = {a["status"] for r in (local, clus) for a in r["assets"].values()}
            print(f"  statuses: {sorted(statuses)}; cluster retries {clus['batch'].get('retries')}")
            print(f"  {'asset':<11} {'local s':>8} {'cluster s':>9} {'waited s':>8} {'input B':>9} "
                  f"{'refs B':>8} {'output B':>9} {'cached':>6}  worker")
            for name, _, _ in ASSETS:
                a, c = local["assets"].get(name, {}), clus["assets"].get(name, {})
                ib, rb = carried[name]
                print(f"  {name:<11} {a.get('seconds', float('nan')):>8.2f} {c.get('seconds', float('nan')):>9.2f} "
                      f"{c.get('waited') or 0:>8.2f} {ib:>9} {rb:>8} {out_b.get(name, 0):>9} "
                      f"{len(c.get('cached') or []):>6}  {c.get('worker', '-')}")
        if args.repeat > 1:
            walls = [(c["wall"] - up) / lo["wall"] for lo, c, up, _ in rows]
            print(f"steady-state wall ratio over {args.repeat} runs: min {min(walls):.3f}, max {max(walls):.3f}")


if __name__ == "__main__":
    main()

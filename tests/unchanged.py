"""The outputs that must not change when code only moves: a handful of real commands and the sha256 of
every file they write (manifests and the fit's JSON excepted: they carry timings).

    python tests/unchanged.py --record     # write tests/golden/outputs.json from this tree (do it before a move)
    python tests/unchanged.py              # compare this tree's outputs with it

tests/test_unchanged.py runs the same check in the suite.  The hashes depend on the libraries that
compute them (numpy, OpenEXR, Mesa ...), so the golden file records their versions beside the hashes;
the check names any version that differs before it compares.

They also depend on the machine: with the same libraries, an AMD EPYC with AVX-512 writes other curvature
bytes (and so other GLB, USD, normal-map and preview bytes) than the machine of the first recordings --
31 of the 60 files, measured on 2026-12-24; the other 29 match.  The golden file therefore holds one
recording per machine (``recordings``: ``machine``, a description from :func:`machine`, and ``files``);
a tree's outputs must equal one recording's, every file.  ``--record`` replaces this machine's recording
(or adds it) and keeps the others: record on a tree whose outputs you trust, and where a change
legitimately moves a file that does not depend on the machine, carry it into the other recordings
(``--carry FILE ...``: their value becomes this machine's).
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden" / "outputs.json"
SPOT = ROOT / "examples" / "data" / "spot.obj"
SCAN = ROOT.parent / "shared" / "corpus" / "igl_bunny.off"  # the corpus's decimated Stanford scan

# (name, argv): {out} is the run's folder.  Every bake runs with --no-cache so its stages compute.
COMMANDS = [
    ("spot-default", ["bake", str(SPOT), "-o", "{out}/spot", "--no-cache"]),
    ("scan-final", ["bake", str(SCAN), "-o", "{out}/scan", "--quality", "final", "--units", "cm",
                    "--target-faces", "3000", "--texture-size", "512", "--no-cache"]),
    ("grey", ["bake", str(SPOT), "-o", "{out}/grey", "--sigma0", "3cm", "--texture-size", "512",
              "--preview-size", "256x128", "--no-cache"]),
    ("textures-only", ["bake", str(SPOT), "-o", "{out}/textures", "--outputs", "textures",
                       "--texture-size", "512", "--no-cache"]),
    ("batch", ["batch", str(ROOT / "examples" / "batch.toml"), "-o", "{out}/batch", "-j", "2"]),
    ("lut", ["lut", "-o", "{out}/lut/generic.exr"]),
    ("lut-material", ["lut", "-o", "{out}/lut/marble.exr", "--sigma0", "2mm", "--min-radius", "1mm"]),
    ("shader-glsl", ["shader", "--lang", "glsl", "--lut", "{out}/lut/generic.exr", "-o", "{out}/shader/cdrf.glsl"]),
    ("shader-hlsl", ["shader", "--lang", "hlsl", "--lut", "{out}/lut/marble.exr", "-o", "{out}/shader/cdrf.hlsl"]),
    ("fit", ["fit", "--material", "marble", "--simulate", "--photons", "100000", "--no-cache",
             "--save-reference", "{out}/fit/reference.csv", "--plot", "{out}/fit/fit.png"]),
]
SKIP = {"manifest.json"}  # timings and the cache's word; everything else is compared
LIBRARIES = ("numpy", "scipy", "trimesh", "libigl", "pymeshlab", "fast-simplification", "xatlas", "OpenEXR",
             "usd-core", "moderngl", "pillow", "embreex", "numba", "matplotlib")


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "absent"
    return out


def machine() -> str:
    """What tells the machines' bytes apart: the CPU's model name and whether numpy dispatches AVX-512."""
    name = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as f
        avx512 = bool(f.get("AVX512F"))
    except ImportError:
        avx512 = False
    return f"{name}, {'AVX-512' if avx512 else 'no AVX-512'}"


def recordings(golden: dict) -> list[dict]:
    """The golden file's recordings (a file of one recording, ``files`` at the top, reads as one)."""
    if "recordings" in golden:
        return golden["recordings"]
    return [{"machine": "the machine of the recordings before 2026-12-24 (not named)", "files": golden["files"]}]


def compare(golden: dict, got: dict[str, str]) -> tuple[str, list[str]]:
    """(the machine of the recording ``got`` is closest to, the files that differ from it): an empty list
    when ``got`` equals one recording in every file."""
    best = None
    for rec in recordings(golden):
        want = rec["files"]
        bad = sorted(k for k in set(want) | set(got) if want.get(k) != got.get(k))
        if best is None or len(bad) < len(best[1]):
            best = (rec["machine"], bad)
    return best


def argv_of(args: list[str], out: Path) -> list[str]:
    return [a.replace("{out}", str(out)) for a in args]


def hashes(out: Path) -> dict[str, str]:
    """sha256 of every file below ``out`` (relative POSIX path -> hex), manifests excepted."""
    result = {}
    for p in sorted(out.rglob("*")):
        if p.is_file() and p.name not in SKIP and not p.name.endswith(".cdrf-lock"):
            result[p.relative_to(out).as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return result


def run(out: Path, runner=None) -> dict[str, str]:
    """Run COMMANDS into ``out``; ``runner(argv) -> exit code`` (default: the CLI in a child process)."""
    if runner is None:
        def runner(argv):
            return subprocess.run([sys.executable, "-m", "cdrf_bake", *argv], cwd=ROOT,
                                  stdout=subprocess.DEVNULL).returncode
    for name, args in COMMANDS:
        for d in args:
            if "{out}" in d and d.endswith((".exr", ".glsl", ".hlsl", ".csv", ".png")):
                Path(d.replace("{out}", str(out))).parent.mkdir(parents=True, exist_ok=True)
        rc = runner(argv_of(args, out))
        if rc != 0:
            raise RuntimeError(f"{name}: exit {rc}")
    return hashes(out)


def main() -> int:
    import tempfile

    record = "--record" in sys.argv
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["XDG_CACHE_HOME"] = str(Path(tmp) / "cache")
        got = run(Path(tmp) / "out")
    if record:
        old = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {"recordings": []}
        here = machine()
        carry = sys.argv[sys.argv.index("--carry") + 1:] if "--carry" in sys.argv else []
        others = [r for r in recordings(old) if r["machine"] != here]
        for r in others:
            for k in carry:
                r["files"][k] = got[k]
        doc = {"versions": versions(), "recordings": [*others, {"machine": here, "files": got}]}
        GOLDEN.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(got)} files for {here} in {GOLDEN} ({len(others)} other recordings kept"
              + (f", {len(carry)} files carried into them)" if carry else ")"))
        return 0
    name, bad = compare(json.loads(GOLDEN.read_text()), got)
    print(f"{len(got)} files, {len(bad)} differ from the recording of {name}" + "".join(f"\n  {k}" for k in bad))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

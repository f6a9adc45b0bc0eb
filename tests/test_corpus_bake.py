"""Every mesh of ../shared/corpus through the real ``cdrf-bake bake``, two processes at a time.

Each file either bakes -- exit 0, OUT/manifest.json lists outputs whose sha256 match the
files, the GLB passes the Khronos glTF-Validator, the EXRs read back finite -- or fails with
one ``cdrf-bake: error[Ennn]: `` line and a non-zero exit, leaving no OUT folder.  Either way:
no traceback, no death by signal, no ``.cdrf-stage*`` or other stray entry beside OUT (each run's
working folder is OUT's parent, so a file written to the current folder shows up too), and every
stderr line is one of cdrf-bake's own (``cdrf-bake: warning[W...`` / ``error[E...``), no raw
library noise.  Only the known corrupt file may be refused.

Small settings (draft, 500 faces, 128^2 texture, no preview, GLB only) keep the whole corpus
within about 1.5 min on two cores; the table of every file is in the assertion message.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from corpus import CORPUS, corpus_files

ROOT = Path(__file__).resolve().parents[1]
REFUSED = {"corrupt/utf8mangled_duck.glb"}  # bytes UTF-8-mangled at the source (MANIFEST.tsv)
FLAGS = ["--quality", "draft", "--target-faces", "500", "--texture-size", "128", "--no-preview", "--formats", "glb"]
ERROR_LINE = re.compile(r"^cdrf-bake: error\[E\d{3}\]: ")
WARNING_LINE = re.compile(r"^cdrf-bake: warning\[W(?!100)\d{3}\]: ")  # W100 = a warning nobody coded: a bug
# Nothing may be left beside OUT.  cdrf_bake/outdir.py keeps PARENT/.NAME.cdrf-lock by design (never
# unlinked, see its docstring); if that is accepted, allow it here: {".out.cdrf-lock"}.
ALLOWED_BESIDE_OUT = {".out.cdrf-lock"}  # the lock beside OUTDIR is kept by design (cdrf_bake.pipeline.outdir)

pytestmark = pytest.mark.skipif(not CORPUS.is_dir(), reason=f"corpus folder {CORPUS} is absent")


def bake(path: Path, work: Path) -> dict:
    """One ``cdrf-bake bake`` of ``path`` into ``work/out``, run in ``work``; what it did and left."""
    rel = path.relative_to(CORPUS).as_posix()
    work.mkdir(parents=True)
    units = ["--units", "mm"] if "unitsmm" in path.name else []
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "cdrf_bake", "bake", str(path), "-o", "out", *FLAGS, *units],
                       cwd=work, env=env, capture_output=True, text=True, timeout=600)
    return {"file": rel, "seconds": time.perf_counter() - t0, "code": p.returncode, "stderr": p.stderr,
            "out": work / "out", "left": sorted(e.name for e in work.iterdir())}


def problems(r: dict) -> list[str]:
    """What is wrong with one run (empty: it baked, or failed as a refused file should)."""
    bad, lines = [], r["stderr"].splitlines()
    if "Traceback" in r["stderr"]:
        bad.append("traceback on stderr")
    if r["code"] < 0:
        bad.append(f"killed by signal {-r['code']}")
    noise = [ln for ln in lines if not (WARNING_LINE.match(ln) or ERROR_LINE.match(ln))]
    if noise:
        bad.append(f"{len(noise)} stderr line(s) not cdrf-bake's own, first: {noise[0][:160]!r}")
    if r["code"] == 0:
        if set(r["left"]) - ALLOWED_BESIDE_OUT != {"out"}:
            bad.append(f"beside OUT: {r['left']}")
        bad += check_outputs(r["out"])
    else:
        errors = [ln for ln in lines if ERROR_LINE.match(ln)]
        if len(errors) != 1 or not lines or lines[-1] != errors[0]:
            bad.append(f"failed without exactly one error line last: {lines[-3:]}")
        if set(r["left"]) - ALLOWED_BESIDE_OUT:
            bad.append(f"a failed run left {r['left']}")
    return bad


def check_outputs(out: Path) -> list[str]:
    """OUT holds what its manifest lists, byte for byte; the GLB validates; the EXRs are finite."""
    from cdrf_bake.io.exr import read_exr
    from cdrf_bake.io.validate import validate_gltf

    manifest = json.loads((out / "manifest.json").read_text())
    listed = {o["file"]: o["sha256"] for o in manifest["outputs"].values()}
    bad = [f"{name}: sha256 differs from the manifest" for name, digest in listed.items()
           if not (out / name).is_file() or hashlib.sha256((out / name).read_bytes()).hexdigest() != digest]
    extra = sorted(e.name for e in out.iterdir() if e.name not in listed and e.name != "manifest.json")
    if extra:
        bad.append(f"in OUT but not in the manifest: {extra}")
    glbs = [n for n in listed if n.endswith(".glb")]
    if len(glbs) != 1:
        bad.append(f"expected one GLB, the manifest lists {glbs}")
    for name in glbs:
        report = validate_gltf(out / name)
        if report["numErrors"]:
            bad.append(f"{name}: glTF-Validator {report['numErrors']} errors, first "
                       f"{[m for m in report['messages'] if m['severity'] == 0][:1]}")
    for name in (n for n in listed if n.endswith(".exr")):
        channels, _ = read_exr(out / name)
        if not all(np.isfinite(c).all() for c in channels.values()):
            bad.append(f"{name}: NaN or inf in a channel")
    return bad


def faces(r: dict) -> str:
    if r["code"] != 0:
        return "-"
    sim = json.loads((r["out"] / "manifest.json").read_text())["stats"]["simplify"]
    return f"{sim['faces_in']}->{sim['faces_out']}"


def test_every_corpus_mesh_bakes_or_fails_with_one_line(tmp_path):
    from cdrf_bake.core.errors import DependencyError

    files = corpus_files()
    assert len(files) >= 20, f"{len(files)} meshes in {CORPUS}"

    def bake_and_check(k: int, path: Path) -> dict:
        """One bake and its checks, in the pool's thread: the validator's node process of one file
        overlaps the other thread's bake (it mostly waits)."""
        r = bake(path, tmp_path / f"{k:02d}")
        try:
            r["problems"] = problems(r)
        except DependencyError as e:
            r["missing"] = e
        return r

    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(lambda ip: bake_and_check(*ip), enumerate(files)))

    rows, failures = [], []
    for r in runs:
        if "missing" in r:  # no node / gltf-validator: CI installs them, so there it fails
            if os.environ.get("CI"):
                pytest.fail(f"CI is missing the glTF validator ({r['missing']}): fix scripts/install.sh")
            pytest.skip(str(r["missing"]))
        bad = r["problems"]
        warnings = sum(bool(WARNING_LINE.match(ln)) for ln in r["stderr"].splitlines())
        rows.append(f"{r['file']:<50} {r['seconds']:6.1f} s  exit {r['code']:<3} faces {faces(r):<14} "
                    f"warnings {warnings}" + (f"  PROBLEM: {'; '.join(bad)}" if bad else ""))
        failures += [r["file"]] if bad else []
    refused = {r["file"] for r in runs if r["code"] != 0}
    table = "\n".join(rows)
    print(table)
    assert not failures and refused == REFUSED, (
        f"problems in {failures}; refused {sorted(refused)}, expected {sorted(REFUSED)}\n{table}")

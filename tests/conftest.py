"""Suite-wide set-up: tests/ on sys.path (for helpers.py and the other helper modules), a fresh
$XDG_CACHE_HOME, the CI tool check, the longest files first, and the session's shared bake of
Spot (spot_bake)."""

import json
import os
import shutil
import sys
from pathlib import Path

import tempfile

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from helpers import BLENDER_PYTHON, ROOT, SPOT, SPOT_SMALL, run  # noqa: E402  (tests/ is on sys.path from here on)

# The simulator caches results (and numba its compiled code) under $XDG_CACHE_HOME: tests use a
# fresh one, inherited by the CLI subprocesses, so a user's cache can neither help nor hide a bug.
os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="cdrf-test-cache-")
# numba's compiled photon kernels (cdrf_bake.physics.scatter) are shared by the session's xdist
# workers: still fresh for each run, but compiled once, not once per worker (a few seconds of CPU).
# numba checks the source file's stamp, so a changed kernel is recompiled all the same.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID")
os.environ["NUMBA_CACHE_DIR"] = (os.path.join(tempfile.gettempdir(), f"cdrf-test-numba-{_RUN}") if _RUN
                                 else os.path.join(os.environ["XDG_CACHE_HOME"], "cdrf-bake", "numba"))

# Tests skip only where a tool is genuinely absent; CI installs every tool, so there a
# missing one is an install bug and fails the run instead of skipping.  The npm tools are found
# in .tools/node_modules/.bin (where scripts/install.sh --test pins them) or on PATH; bpy (Blender
# as a module) in its own venv, .tools/blender (or CDRF_BLENDER_PYTHON).
REQUIRED_TOOLS = ("glslangValidator", "spirv-cross", "gltf-transform", "gltfpack")

# With ``-n 2 --dist loadfile`` (scripts/test.sh) each file runs whole on one worker, and the run
# lasts until its last file ends: the longest files go first (longest processing time first), the
# rest in their usual order.  xdist's own order (most tests first) would leave the one- or
# few-test files of a minute's CPU each (corpus_bake, unchanged) for the end.  Slowest first, by
# CPU seconds of the file alone on the 2-core machine, its whole process tree (measured for issue 16):
# corpus_bake 157 (two bakes at a time, 84 s wall), fit 73, unchanged 66, portable 46, atomic 36 (and
# its waits: 43 s wall), tradeoff 38, unwrap 29, curvature 31, batch 32, cache 31, properties 29,
# pipeline 29, scatter 27, quality 22, codes 24, scatter_mitsuba 24, bake 23, interop 21, simplify 20.
SLOW_FIRST = ("test_corpus_bake.py", "test_fit.py", "test_unchanged.py", "test_portable.py", "test_atomic.py",
              "test_tradeoff.py", "test_unwrap.py", "test_curvature.py", "test_batch.py", "test_cache.py",
              "test_properties.py", "test_pipeline.py", "test_scatter.py", "test_quality.py", "test_codes.py",
              "test_scatter_mitsuba.py", "test_bake.py", "test_interop.py", "test_simplify.py")


def pytest_configure(config):
    if os.environ.get("CI"):
        local = ROOT / ".tools" / "node_modules" / ".bin"
        missing = [t for t in REQUIRED_TOOLS if shutil.which(t) is None and not (local / t).is_file()]
        missing += [] if BLENDER_PYTHON.is_file() else [f"bpy ({BLENDER_PYTHON})"]
        if missing:
            raise pytest.UsageError(f"CI is missing {', '.join(missing)}: fix scripts/install.sh")
    if hasattr(config.option, "loadscopereorder"):  # xdist: keep the file order set below
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    rank = {name: k for k, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(SLOW_FIRST)))  # stable: files stay whole


@pytest.fixture(scope="session")
def spot_bake(tmp_path_factory):
    """One bake of the bundled Spot at SPOT_SMALL with a fresh stage cache, shared by the session:
    (OUTDIR, cache folder, the --json events).  Read it only; a test that changes it works on a
    copy (shutil.copytree of both folders)."""
    base = tmp_path_factory.mktemp("spot_bake")
    out, cache = base / "out", base / "cache"
    p = run("bake", SPOT, "-o", out, *SPOT_SMALL, "--cache-dir", cache, "--json")
    assert p.returncode == 0, p.stderr
    return out, cache, [json.loads(line) for line in p.stdout.splitlines()]


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    """The program with OUTDIR's steps wrapped for kills and jitter (outdir_helpers.DRIVER)."""
    from outdir_helpers import DRIVER

    p = tmp_path_factory.mktemp("driver") / "driver.py"
    p.write_text(DRIVER)
    return p


@pytest.fixture(scope="module")
def old_outdir(tmp_path_factory):
    """OUTDIR as it was before a killed run (outdir_helpers.make_old_outdir)."""
    from outdir_helpers import make_old_outdir

    return make_old_outdir(tmp_path_factory.mktemp("old"))

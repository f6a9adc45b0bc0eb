"""Suite-wide set-up: tests/ on sys.path (for helpers.py and the other helper modules), this checkout
on every child's PYTHONPATH, a fresh $XDG_CACHE_HOME, one numba cache for the run (warmed by a small
bake while the xdist workers collect), the CI tool check, the longest files first, and the session's
shared bake of Spot (spot_bake)."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import tempfile

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from helpers import BLENDER_PYTHON, ROOT, SPOT, SPOT_SMALL, run  # noqa: E402  (tests/ is on sys.path from here on)

# Every child (`cdrf-bake`, `python -m cdrf_bake`, a script in a temporary folder) imports this
# checkout's cdrf_bake, not whichever one the venv's editable install points at (in a worktree that is
# another checkout: its code would be tested, and its numba kernels compiled a second time).
os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])
# The simulator caches results (and numba its compiled code) under $XDG_CACHE_HOME: tests use a
# fresh one, inherited by the CLI subprocesses, so a user's cache can neither help nor hide a bug.
os.environ["XDG_CACHE_HOME"] = _CACHE_HOME = tempfile.mkdtemp(prefix="cdrf-test-cache-")
# numba's compiled kernels (curvature, texels, normal map, photons) are shared by the run: the
# controller (or the lone pytest process) makes the folder and the xdist workers and every CLI child
# inherit it, so each kernel compiles once per run, not once per process (the geometry kernels are
# ~28 s of CPU).  Still fresh for each run: numba checks only the stamp of a kernel's own source
# file, not of the kernels it inlines from other files.  See pytest_configure for the warm-up.
NUMBA_RUN_ENV = "CDRF_TEST_NUMBA_CACHE"
_OWNS_NUMBA_CACHE = NUMBA_RUN_ENV not in os.environ
if _OWNS_NUMBA_CACHE:
    os.environ[NUMBA_RUN_ENV] = tempfile.mkdtemp(prefix="cdrf-test-numba-")
os.environ["NUMBA_CACHE_DIR"] = os.environ[NUMBA_RUN_ENV]
WARM_DONE = Path(os.environ[NUMBA_RUN_ENV]) / "warm-up.done"
WARM_UP_ENV = "CDRF_TEST_WARM_UP"
# The warm-up: one small bake of Spot, which compiles every geometry kernel a bake uses, written to
# the shared cache while the workers collect; the marker is written whatever the bake did (a test
# that needs a kernel the bake did not compile compiles it itself, as before).
WARM_UP = """
import sys
from pathlib import Path
try:
    from cdrf_bake.cli.main import main
    main(sys.argv[2:])
finally:
    Path(sys.argv[1]).write_text("done")
"""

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


def _warm_numba(config) -> None:
    """On the controller of an xdist run: compile the bake's kernels in a child while the workers
    start and collect (they wait for it before their first test, _wait_for_warm_up)."""
    if hasattr(config, "workerinput") or not _OWNS_NUMBA_CACHE or not getattr(config.option, "numprocesses", None):
        return
    work = Path(tempfile.mkdtemp(prefix="cdrf-test-warm-"))
    env = {**os.environ, "XDG_CACHE_HOME": str(work / "cache"), "CDRF_BAKE_ISOLATE": "0"}
    # 20 cm: balls of more than _CENTRES_FROM points, so the centres' kernels compile too (22 kernels, ~36 s)
    argv = ["bake", str(SPOT), "-o", str(work / "out"), *SPOT_SMALL, "--sigma0", "20cm", "--no-cache"]
    os.environ[WARM_UP_ENV] = str(WARM_DONE)  # inherited by the workers, started after this hook
    config._cdrf_warm = (subprocess.Popen([sys.executable, "-c", WARM_UP, str(WARM_DONE), *argv], cwd=work, env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL), work)


def pytest_collection_finish(session):
    """An xdist worker waits for the controller's warm-up (at most 5 min) before its first test."""
    if os.environ.get(WARM_UP_ENV) and os.environ.get("PYTEST_XDIST_WORKER"):
        deadline = time.monotonic() + 300
        while not Path(os.environ[WARM_UP_ENV]).exists() and time.monotonic() < deadline:
            time.sleep(0.2)


def pytest_unconfigure(config):
    shutil.rmtree(_CACHE_HOME, ignore_errors=True)
    warm = getattr(config, "_cdrf_warm", None)
    if warm is not None:
        proc, work = warm
        proc.kill()
        proc.wait()
        shutil.rmtree(work, ignore_errors=True)
    if _OWNS_NUMBA_CACHE and not hasattr(config, "workerinput"):
        shutil.rmtree(os.environ[NUMBA_RUN_ENV], ignore_errors=True)


def pytest_configure(config):
    _warm_numba(config)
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

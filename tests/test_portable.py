"""The Windows and macOS paths, run on Linux by forcing each one: the msvcrt lock (over a fake
msvcrt), the os.replace swap under SIGKILL at each step, spawned workers (isolation and the
scatter pool), and no POSIX-only module imported at module level.  See docs/portability.md."""

from __future__ import annotations

import ast
import errno
import fcntl
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import cdrf_bake.core.isolate as isolate
import cdrf_bake.pipeline.outdir as od
from cdrf_bake.core.errors import InputError, NativeCrash, WriteError
from cdrf_bake.core.isolate import run_isolated
from outdir_helpers import (NOISE, ROOT, TESTS, abort_noisily, bake, classify, consistent, fake_msvcrt, fresh_copy,
                            snapshot, timed_out_waiting, waits_until_released)

PACKAGE = ROOT / "cdrf_bake"
POSIX_ONLY = {"fcntl", "termios", "pwd", "grp", "resource", "pty"}


def one_error_line(p, code: str) -> str:
    """The one error line, last on stderr (after the run's warnings, if any), no traceback."""
    assert "Traceback" not in p.stderr, p.stderr
    lines = p.stderr.strip().splitlines()
    errors = [ln for ln in lines if "error[" in ln]
    assert errors == [lines[-1]] and f"error[{code}]" in lines[-1], p.stderr
    assert all(ln.startswith("cdrf-bake: warning[") for ln in lines[:-1]), p.stderr
    return lines[-1]


# --- no POSIX-only import at module level --------------------------------------------------------

def test_no_module_imports_a_posix_only_module_at_module_level():
    """Windows has no fcntl, termios, pwd, grp, resource: they may be imported only inside the
    function that uses them, on the platform that has them."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in tree.body:  # module level only (a lazy import inside a function is fine)
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            found += [f"{path.relative_to(ROOT)}: {n}" for n in names if n.split(".")[0] in POSIX_ONLY]
    assert not found, found


# --- the lock through msvcrt -------------------------------------------------------------------

@pytest.fixture
def msvcrt_lock(monkeypatch):
    """The Windows lock backend, over a fake msvcrt; fcntl is hidden, so nothing falls back to flock."""
    fake = fake_msvcrt(od.HOLDER_BYTES)
    monkeypatch.setitem(sys.modules, "msvcrt", fake)
    monkeypatch.setitem(sys.modules, "fcntl", None)  # `import fcntl` now raises ImportError
    monkeypatch.setattr(od, "LOCK_BACKEND", "msvcrt")
    return fake


HOLD = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    import outdir_helpers
    import cdrf_bake.pipeline.outdir as od
    from pathlib import Path
    sys.modules["msvcrt"] = outdir_helpers.fake_msvcrt(od.HOLDER_BYTES)
    od.LOCK_BACKEND = "msvcrt"
    with od.locked(Path(sys.argv[1])):
        print("held", flush=True)
        time.sleep(float(sys.argv[2]))
""")


def hold_lock(out: Path, seconds: float) -> subprocess.Popen:
    """Another process holding ``out``'s lock through the msvcrt backend for ``seconds``."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD.format(tests=str(TESTS)), str(out), str(seconds)],
                            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.stdout.readline() == "held\n"
    return proc


def test_msvcrt_lock_writes_the_holder_and_releases(msvcrt_lock, tmp_path):
    out = tmp_path / "out"
    with od.locked(out):
        assert od.lock_path(out).read_text() == f"pid {os.getpid()} on {socket.gethostname()}\n"
    with od.locked(out, timeout=0):  # released: taken again at once
        pass
    assert od.lock_path(out).exists()  # never deleted


def test_msvcrt_lock_waits_names_the_holder_and_times_out(msvcrt_lock, tmp_path):
    out = tmp_path / "out"
    holder = hold_lock(out, 60)
    try:
        seen = []
        t0 = time.monotonic()
        with pytest.raises(WriteError) as e:
            with od.locked(out, timeout=0.5, on_wait=seen.append):
                pass
        assert 0.5 <= time.monotonic() - t0 < 5
        assert seen == [f"pid {holder.pid} on {socket.gethostname()}"]
        assert e.value.code == "E301" and f"pid {holder.pid}" in str(e.value)
    finally:
        holder.kill()
        holder.wait()
    with od.locked(out, timeout=0):  # the holder died: the OS dropped its lock
        pass


def test_msvcrt_lock_without_timeout_waits_until_released(msvcrt_lock, tmp_path):
    out = tmp_path / "out"
    holder = hold_lock(out, 1.0)
    seen = []
    t0 = time.monotonic()
    with od.locked(out, on_wait=seen.append):
        waited = time.monotonic() - t0  # taken only once the holder let go, ~1 s after "held"
    holder.wait()
    assert len(seen) == 1 and waited > 0.5
    assert od.lock_path(out).read_text().startswith(f"pid {os.getpid()} on ")


def test_msvcrt_lock_on_the_command_line(driver, old_outdir, tmp_path):
    """The bake with the Windows lock: a waiting line naming the holder, E301 after --lock-timeout;
    without it, the bake waits and goes on when the holder lets go.  The holder here takes the
    same byte with fcntl.lockf (what the fake msvcrt uses); an flock would not stop it."""
    out = fresh_copy(old_outdir, tmp_path / "out")
    env = {"LOCK_BACKEND": "msvcrt"}
    fd = os.open(od.lock_path(out), os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # the POSIX lock does not stop the Windows path
    os.write(fd, b"pid 12345 on testhost\n")
    try:
        assert bake(driver, out, "marble", "--lock-timeout", "0", env=env).returncode == 0
        os.lseek(fd, od._Msvcrt.MSVCRT_LOCK_AT, os.SEEK_SET)
        fcntl.lockf(fd, fcntl.LOCK_EX, 1, 0, os.SEEK_CUR)
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, b"pid 12345 on testhost\n")
        p = bake(driver, out, "skin1", "--lock-timeout", "0.5", env=env)
        assert p.returncode == 4, p.stderr
        timed_out_waiting(p)
        proc = bake(driver, out, "skin1", env=env, background=True)
        waits_until_released(proc, fd)
        fd = None
        assert classify(out, {}) == "complete"
        assert od.lock_path(out).exists()
    finally:
        if fd is not None:
            os.close(fd)


# --- the swap through os.replace -----------------------------------------------------------------

NO_RENAMEAT2 = {"NO_RENAMEAT2": "1"}
# where a run is killed -> what OUTDIR is right after: the old folder, the new, or missing (killed
# between the fallback's first two steps: the old folder is complete beside it, under its old- name).
# The steps before the swap are the same with renameat2 (tests/test_atomic.py); the last is here.
FALLBACK_POINTS = {"after-sync": "untouched", "after-set_aside": "missing", "after-exchange_by_replace": "complete",
                   "after-swap_in": "complete"}


def beside(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir())


@pytest.mark.parametrize("point", sorted(FALLBACK_POINTS))
def test_sigkill_at_each_step_of_the_replace_swap(driver, old_outdir, tmp_path, point):
    out = fresh_copy(old_outdir, tmp_path / "out")
    before = snapshot(out)
    p = bake(driver, out, "skin1", env={**NO_RENAMEAT2, "KILL_AT": point})
    assert p.returncode == -signal.SIGKILL, (p.returncode, p.stderr)
    if FALLBACK_POINTS[point] == "missing":
        assert not out.exists()
        old = [n for n in beside(out) if n.startswith(".out.cdrf-old-")]
        assert len(old) == 1 and snapshot(out.parent / old[0]) == before
        od.clean_leftovers(out)  # what the next lock holder does first: the old folder goes back
        assert classify(out, before) == "untouched"
    else:
        assert classify(out, before) == FALLBACK_POINTS[point], (point, snapshot(out))
    # the next run cleans what the killed one left beside OUTDIR and completes
    p = bake(driver, out, "skin1", env=NO_RENAMEAT2)
    assert p.returncode == 0, p.stderr
    assert classify(out, before) == "complete"
    assert beside(out) == [".out.cdrf-lock", "out"]


def test_first_run_killed_with_the_replace_swap(driver, old_outdir, tmp_path):
    out = tmp_path / "new"
    p = bake(driver, out, "skin1", env={**NO_RENAMEAT2, "KILL_AT": "after-sync"})
    assert p.returncode == -signal.SIGKILL
    assert not out.exists()
    p = bake(driver, out, "skin1", env={**NO_RENAMEAT2, "KILL_AT": "after-swap_in"})
    assert p.returncode == -signal.SIGKILL
    assert consistent(out) is not None  # appeared complete in one step


@pytest.fixture
def no_renameat2(monkeypatch):
    def missing(*a):
        raise OSError(errno.ENOSYS, "no renameat2")

    monkeypatch.setattr(od, "renameat2", missing)


def staged(out: Path, text: str) -> Path:
    stage = od.new_stage(out)
    (stage / "a.txt").write_text(text)
    return stage


def test_replace_swap_puts_outdir_back_when_its_second_step_fails(no_renameat2, tmp_path):
    out = tmp_path / "out"
    od.swap_in(staged(out, "one"), out)
    with pytest.raises(WriteError) as e:
        od.swap_in(tmp_path / ".out.cdrf-stage-gone", out)  # the stage vanished: step 2 fails
    assert e.value.code == "E300"
    assert (out / "a.txt").read_text() == "one" and beside(out) == ["out"]


def test_replace_swap_done_when_the_old_folder_cannot_take_the_stage_name(no_renameat2, tmp_path, monkeypatch):
    """Windows: renaming a folder fails while a file in it is open.  If that hits the third step,
    the new OUTDIR is already in place: the swap succeeds and the old folder is deleted where it is."""
    out = tmp_path / "out"
    od.swap_in(staged(out, "one"), out)
    replace = os.replace

    def busy(src, dst):
        if Path(src).name.startswith(".out.cdrf-old-"):
            raise PermissionError(errno.EACCES, "The process cannot access the file")
        replace(src, dst)

    monkeypatch.setattr(os, "replace", busy)
    od.swap_in(staged(out, "two"), out)
    assert (out / "a.txt").read_text() == "two" and beside(out) == ["out"]


def test_leftovers_an_old_folder_goes_back_only_where_outdir_is_missing(tmp_path):
    out = tmp_path / "out"
    old = tmp_path / ".out.cdrf-old-1-aa"
    stage = tmp_path / ".out.cdrf-stage-1-bb"
    for d in (old, stage):
        d.mkdir()
        (d / "a.txt").write_text(d.name)
    assert od.clean_leftovers(out) == [stage.name]  # killed between the first two steps
    assert (out / "a.txt").read_text() == old.name and beside(out) == ["out"]
    old.mkdir()  # killed after the second step: OUTDIR is the new folder, the old one goes
    assert od.clean_leftovers(out) == [old.name]
    assert (out / "a.txt").read_text() == old.name and beside(out) == ["out"]


def test_renameat2_is_tried_on_linux_only(monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "platform", "win32")
    monkeypatch.setattr(od, "_renameat2", None)
    with pytest.raises(OSError) as e:
        od.renameat2(tmp_path / "a", tmp_path / "b", od.RENAME_EXCHANGE)
    assert e.value.errno == errno.ENOSYS


# --- workers spawned ---------------------------------------------------------------------------------

def checksum(a, scale=1.0):
    return float(a.sum() * scale), a.dtype.str, a.shape


def pid():
    return os.getpid()


def segfault():
    import ctypes

    ctypes.string_at(0)


def raise_input_error(name):
    raise InputError(f"{name}: 3 vertices are NaN")


def sleep(seconds):
    time.sleep(seconds)


@pytest.mark.parametrize("platform, worker, pool", [
    ("linux", "forkserver", "fork"), ("win32", "spawn", "spawn"), ("darwin", "spawn", "spawn")])
def test_start_methods_per_platform(monkeypatch, platform, worker, pool):
    monkeypatch.delenv(isolate.ISOLATE_ENV, raising=False)
    monkeypatch.setattr(isolate, "PLATFORM", platform)
    assert isolate._start_method(None) == worker and isolate.pool_start_method() == pool


@pytest.fixture
def spawned(monkeypatch):
    """Workers started the Windows way, by spawn."""
    monkeypatch.delenv(isolate.ISOLATE_ENV, raising=False)
    monkeypatch.setattr(isolate, "PLATFORM", "win32")
    assert isolate._start_method(None) == "spawn"


def test_spawned_worker_crashes_are_one_line_errors(spawned):
    with pytest.raises(NativeCrash) as e:
        run_isolated(abort_noisily, stage="simplify", library="pymeshlab")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("simplify: pymeshlab crashed (SIGABRT)"), msg
    assert msg.endswith(f"it printed: {NOISE}") and e.value.code == "E500"
    with pytest.raises(NativeCrash, match=r"^simplify: libigl crashed \(SIGSEGV\) in an isolated worker"):
        run_isolated(segfault, stage="simplify", library="libigl")
    with pytest.raises(InputError, match="^bunny.obj: 3 vertices are NaN$"):
        run_isolated(raise_input_error, "bunny.obj", stage="simplify")


def test_spawned_worker_results_are_identical(spawned):
    a = np.random.default_rng(3).standard_normal(1_000_003)
    assert run_isolated(checksum, a, stage="simplify", scale=2.0) == checksum(a, scale=2.0)
    assert run_isolated(pid, stage="simplify") != os.getpid()


def test_spawned_worker_timeout_says_where_it_hung(spawned):
    with pytest.raises(NativeCrash, match=r"^simplify: xatlas did not finish within 2 s") as e:
        run_isolated(sleep, 60, stage="simplify", library="xatlas", timeout=2.0)
    assert "it was in sleep (test_portable.py:" in str(e.value)


def test_windows_crash_codes_are_named():
    assert isolate._how(0xC0000005) == "0xC0000005, access violation"
    assert isolate._how(0xC00000FD) == "0xC00000FD, stack overflow"
    assert isolate._how(0xC0000135) == "0xC0000135, an unhandled exception"
    assert isolate._how(3) == "exit status 3" and isolate._how(-signal.SIGSEGV) == "SIGSEGV"


def test_spawned_bake_crash_is_one_line_and_outdir_as_it_was(driver, old_outdir, tmp_path):
    out = fresh_copy(old_outdir, tmp_path / "out")
    before = snapshot(out)
    p = bake(driver, out, "skin1", "--simplifier", "quality", "--no-cache",
             env={"PLATFORM": "win32", "CRASH_SIMPLIFY": "1"})
    assert p.returncode == 6
    line = one_error_line(p, "E500")
    assert "simplify: pymeshlab crashed (SIGABRT)" in line and NOISE in line, line
    assert snapshot(out) == before and beside(out) == [".out.cdrf-lock", "out"]


def test_spawned_bake_writes_the_same_files(driver, tmp_path):
    """The quality simplifier (pymeshlab) and xatlas run in spawned workers: same bytes."""
    outs = {}
    for platform in ("linux", "win32"):
        out = tmp_path / platform
        p = bake(driver, out, "skin1", "--simplifier", "quality", "--no-cache", env={"PLATFORM": platform})
        assert p.returncode == 0, p.stderr
        outs[platform] = {k: v for k, v in snapshot(out).items() if k != "manifest.json"}
    assert outs["linux"] == outs["win32"] and outs["linux"]


def test_spawned_scatter_pool_gives_the_same_tally(monkeypatch):
    from cdrf_bake.physics import scatter

    # two chunks make a pool of two; small chunks keep the photon walks (albedo 0.99) short
    monkeypatch.setattr(scatter, "CHUNK", 2000)
    args = dict(sigma_s=2000.0, sigma_a=20.0, g=0.3, photons=2 * scatter.CHUNK, seed=5, cache=False)
    one = scatter.flat_reflectance(**args, workers=1)
    monkeypatch.setattr(isolate, "PLATFORM", "win32")
    assert isolate.pool_start_method() == "spawn"
    two = scatter.flat_reflectance(**args, workers=2)
    assert _tally(one) == _tally(two)


def _tally(t) -> dict:
    from dataclasses import asdict

    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(t).items() if "second" not in k}


# --- the stage cache without uids ----------------------------------------------------------------

def test_stage_cache_hits_where_there_are_no_uids(monkeypatch, tmp_path):
    from cdrf_bake.pipeline.cache import StageCache

    cache = StageCache(tmp_path)
    cache.put("k", {"v": 1})
    monkeypatch.delattr(os, "getuid")
    assert cache.get("k") == (True, {"v": 1})


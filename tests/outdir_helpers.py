"""Helpers shared by tests/test_atomic.py and tests/test_portable.py: a driver that runs the CLI
in-process with cdrf_bake.pipeline.outdir's steps wrapped (to SIGKILL it around any step), and
views of OUTDIR (snapshot, consistency, old/new/mixed).  Also the stand-ins the driver can put in
place to run the Windows paths on Linux: a fake ``msvcrt`` and a worker that aborts."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
SPOT = ROOT / "examples" / "data" / "spot.obj"
SMALL = ("--quality", "draft", "--target-faces", "500", "--texture-size", "64", "--no-preview", "--formats", "glb")

# Runs cdrf_bake.cli.main in-process with cdrf_bake.pipeline.outdir's steps wrapped: KILL_AT=before-X/after-X
# SIGKILLs the process around step X; JITTER=S sleeps up to S seconds (seeded by JITTER_SEED) before
# each file write and each step, so two runs interleave out of step.  To run the other platforms'
# paths here: NO_RENAMEAT2=1 makes renameat2 missing (the os.replace swap), LOCK_BACKEND=msvcrt locks
# through fake_msvcrt(), PLATFORM=win32 makes the isolated workers spawn; CRASH_SIMPLIFY=1 makes the
# quality simplifier's worker abort.
DRIVER = textwrap.dedent(f"""
    import errno, os, random, signal, sys, time
    sys.path.insert(0, {str(TESTS)!r})
    import cdrf_bake.core.files as files
    import cdrf_bake.core.isolate as isolate
    import cdrf_bake.pipeline.outdir as od
    from cdrf_bake.cli.main import main

    point, jitter = os.environ.get("KILL_AT", ""), float(os.environ.get("JITTER", "0"))
    rng = random.Random(os.environ.get("JITTER_SEED", "0"))

    def wrap(owner, name):
        fn = getattr(owner, name)
        def wrapped(*a, **k):
            if jitter:
                time.sleep(rng.uniform(0, jitter))
            if point == "before-" + name:
                os.kill(os.getpid(), signal.SIGKILL)
            r = fn(*a, **k)
            if point == "after-" + name:
                os.kill(os.getpid(), signal.SIGKILL)
            return r
        setattr(owner, name, wrapped)

    def missing(*a):
        raise OSError(errno.ENOSYS, "renameat2 is not available")

    if os.environ.get("NO_RENAMEAT2"):
        od.renameat2 = missing
    if os.environ.get("LOCK_BACKEND"):
        import outdir_helpers
        sys.modules["msvcrt"] = outdir_helpers.fake_msvcrt()
        od.LOCK_BACKEND = os.environ["LOCK_BACKEND"]
    if os.environ.get("PLATFORM"):
        isolate.PLATFORM = os.environ["PLATFORM"]
    if os.environ.get("CRASH_SIMPLIFY"):
        import cdrf_bake.geometry.simplify as simplify
        import outdir_helpers
        simplify._quality_worker = outdir_helpers.abort_noisily
    for n in ("new_stage", "carry_over", "sync", "swap_in", "renameat2", "exchange_by_replace", "set_aside",
              "clean_leftovers"):
        wrap(od, n)
    for n in ("write_bytes", "write_text"):
        wrap(files, n)
    sys.exit(main(sys.argv[1:]))
""")


def bake(driver, out, material, *extra, env=None, background=False):
    cmd = [sys.executable, str(driver), "bake", str(SPOT), "-o", str(out), "--material", material, *SMALL, *extra]
    e = {**os.environ, **(env or {})}
    if background:
        return subprocess.Popen(cmd, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(cmd, env=e, capture_output=True, text=True)


def snapshot(out: Path) -> dict[str, str]:
    """name -> sha256 of every file in OUTDIR (empty if it does not exist)."""
    if not out.exists():
        return {}
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())}


def consistent(out: Path) -> dict | None:
    """OUTDIR's manifest if every output it lists is there with its sha256 and nothing else of
    ours is (only the carried-over notes.txt may be beside them), else None."""
    try:
        m = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    files = snapshot(out)
    listed = {o["file"]: o["sha256"] for o in m["outputs"].values()}
    extra = set(files) - set(listed) - {"manifest.json", "notes.txt"}
    ok = all(files.get(f) == sha for f, sha in listed.items()) and not extra
    return m if ok else None


def make_old_outdir(base: Path) -> Path:
    """A marble bake of Spot with a user's notes.txt in it (the 'as it was' state), and skin1's
    stages cached (so the killed runs are quick); both bakes in-process (nothing is killed here)."""
    from helpers import run

    out = base / "out"
    p = run("bake", SPOT, "-o", out, "--material", "marble", *SMALL)
    assert p.returncode == 0, p.stderr
    (out / "notes.txt").write_text("the user's own file\n")
    warm = run("bake", SPOT, "-o", base / "warm", "--material", "skin1", *SMALL)
    assert warm.returncode == 0, warm.stderr
    return out


def fresh_copy(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


def classify(out: Path, before: dict[str, str]) -> str:
    if snapshot(out) == before:
        return "untouched"
    m = consistent(out)
    if m is not None and m["options"]["material"] == "skin1" and (out / "notes.txt").exists():
        return "complete"
    return "mixed"


# --- stand-ins for Windows ------------------------------------------------------------------------

# msvcrt's constants, as on Windows
LK_UNLCK, LK_LOCK, LK_NBLCK, LK_RLCK, LK_NBRLCK = 0, 1, 2, 3, 4


def fake_msvcrt(holder_bytes: int = 200) -> types.ModuleType:
    """A module with msvcrt's ``locking`` over POSIX record locks (``fcntl.lockf`` of ``nbytes``
    from the current position), failing like Windows: OSError(EACCES) when another process holds
    the bytes.  Windows locks are mandatory, so locking any of the first ``holder_bytes`` (which
    waiters read for the holder's name) is refused as the bug it would be there."""
    import fcntl

    def locking(fd: int, mode: int, nbytes: int) -> None:
        at = os.lseek(fd, 0, os.SEEK_CUR)
        if at < holder_bytes:
            raise AssertionError(f"locking bytes {at}..{at + nbytes}: a waiter could not read the holder's line")
        if mode == LK_UNLCK:
            fcntl.lockf(fd, fcntl.LOCK_UN, nbytes, 0, os.SEEK_CUR)
        elif mode == LK_NBLCK:
            try:
                fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB, nbytes, 0, os.SEEK_CUR)
            except (BlockingIOError, PermissionError):
                raise OSError(errno.EACCES, "Permission denied") from None
        else:
            raise NotImplementedError(f"fake msvcrt.locking mode {mode}")

    m = types.ModuleType("msvcrt", "stand-in for Windows' msvcrt (tests/outdir_helpers.py)")
    m.locking = locking
    m.LK_UNLCK, m.LK_LOCK, m.LK_NBLCK, m.LK_RLCK, m.LK_NBRLCK = LK_UNLCK, LK_LOCK, LK_NBLCK, LK_RLCK, LK_NBRLCK
    return m


NOISE = "libfoo: assertion `mesh.is_valid()` failed"


def abort_noisily(*args, **kwargs):
    """A native library's death, for isolated workers: a last line on stderr, then SIGABRT."""
    sys.stderr.write(NOISE + "\n")
    sys.stderr.flush()
    os.abort()


def timed_out_waiting(p) -> None:
    """A run that met a held lock: it said it waits (naming the holder, pid 12345), then E301."""
    lines = p.stderr.strip().splitlines()
    assert lines[0].startswith("cdrf-bake: waiting for another cdrf-bake") and "pid 12345" in lines[0]
    assert "error[E301]" in lines[-1] and len(lines) == 2, p.stderr


def waits_until_released(proc, fd: int) -> None:
    """``proc`` (a background bake) says once that it waits, still waits 0.5 s later, and finishes
    (exit 0, no second notice) once the holder closes ``fd``, its lock."""
    import time

    first = proc.stderr.readline()
    assert first.startswith("cdrf-bake: waiting for another cdrf-bake") and "pid 12345" in first, first
    time.sleep(0.5)
    assert proc.poll() is None  # still waiting
    os.close(fd)
    rest = proc.stderr.read()
    assert proc.wait() == 0 and "waiting" not in rest, rest

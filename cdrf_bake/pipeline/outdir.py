"""OUTDIR as one unit: a bake replaces the whole folder at once, or leaves it as it was.

A run writes every output and the manifest into a staging folder *beside* OUTDIR
(``PARENT/.NAME.cdrf-stage-<pid>-<random>``: same filesystem, outside the folder being
replaced), then swaps it in with one ``renameat2(RENAME_EXCHANGE)`` (``RENAME_NOREPLACE`` when
OUTDIR does not exist yet) and deletes the swapped-out old folder.  A reader of OUTDIR, Make or
Ninja sees the old complete folder or the new complete one, never a mix, whenever the run is
killed (SIGKILL included).  Where renameat2 is missing (not Linux, or a filesystem without it)
the fallback renames the old folder away and the new one in: no mixed state either, but for
microseconds OUTDIR does not exist.  Measured in docs/design/robustness-research.md §1.

Entries in OUTDIR that the previous bake did not write (a user's notes, a depfile put there) are
carried into the new folder as hard links, so nothing already on disk is lost.

Concurrent runs on one OUTDIR take turns: ``locked`` holds ``flock`` on ``PARENT/.NAME.cdrf-lock``
(never deleted: unlinking a lock lets a waiter lock a dead inode) for the whole run.  The kernel
drops it the moment its holder dies, so a killed run never leaves a stale lock; leftover staging
folders of killed runs are removed by the next lock holder (only it can know none is live).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import os
import secrets
import shutil
import socket
import time
from pathlib import Path
from typing import Callable, Iterator

from cdrf_bake.core.errors import WriteError

AT_FDCWD = -100
RENAME_NOREPLACE, RENAME_EXCHANGE = 1, 2
_NO_RENAMEAT2 = (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EPERM)


def _prefix(outdir: Path) -> str:
    return f".{outdir.name}.cdrf-"


def lock_path(outdir: Path) -> Path:
    return outdir.parent / f"{_prefix(outdir)}lock"


@contextlib.contextmanager
def locked(outdir: Path, timeout: float | None = None,
           on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold the lock of ``outdir`` for the block; wait for another holder (forever, or ``timeout``
    seconds, then WriteError).  ``on_wait`` is called once with the holder's "pid N on HOST"."""
    path = lock_path(outdir)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise WriteError(f"cannot write {outdir}: cannot create its lock {path.name}: {e.strerror or e}",
                         code="E300") from None
    try:
        if not _try_lock(fd):
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
            if on_wait is not None:
                on_wait(holder)
            if timeout is None:
                fcntl.flock(fd, fcntl.LOCK_EX)
            else:
                deadline = time.monotonic() + timeout
                while not _try_lock(fd):
                    if time.monotonic() >= deadline:
                        raise WriteError(f"cannot write {outdir}: another cdrf-bake ({holder}) is writing it; "
                                         f"gave up after --lock-timeout {timeout:g} s", code="E301")
                    time.sleep(0.05)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False


def clean_leftovers(outdir: Path) -> list[str]:
    """Remove staging and old folders that killed runs left beside ``outdir`` (call under the lock)."""
    gone = []
    prefix = _prefix(outdir)
    for p in outdir.parent.glob(prefix + "*"):
        rest = p.name[len(prefix):]
        if rest.startswith(("stage-", "old-")) and p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
            gone.append(p.name)
    return gone


def new_stage(outdir: Path) -> Path:
    """A fresh empty staging folder beside ``outdir``."""
    stage = outdir.parent / f"{_prefix(outdir)}stage-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        stage.mkdir()
    except OSError as e:
        raise WriteError(f"cannot write beside {outdir}: {e.strerror or e}", code="E300") from None
    return stage


def carry_over(outdir: Path, stage: Path, ours: set[str]) -> list[str]:
    """Hard-link every entry of ``outdir`` not named in ``ours`` (and not already staged) into
    ``stage``; folders are recreated with their files linked.  Returns the names carried."""
    if not outdir.is_dir():
        return []
    carried = []
    for entry in sorted(os.listdir(outdir)):
        if entry in ours or (stage / entry).exists():
            continue
        src, dst = outdir / entry, stage / entry
        try:
            if src.is_dir() and not src.is_symlink():
                shutil.copytree(src, dst, symlinks=True, copy_function=_link_or_copy)
            else:
                _link_or_copy(src, dst)
        except OSError as e:
            raise WriteError(f"cannot keep {src} in the new {outdir}: {e.strerror or e}", code="E300") from None
        carried.append(entry)
    return carried


def _link_or_copy(src, dst) -> None:
    if os.path.islink(src):
        os.symlink(os.readlink(src), dst)
        return
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def sync(folder: Path) -> None:
    """fsync every file in ``folder`` and the folder itself (power-cut safety before the swap)."""
    for p in folder.rglob("*"):
        if p.is_file() and not p.is_symlink():
            fd = os.open(p, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def swap_in(stage: Path, outdir: Path) -> None:
    """Make ``stage`` the folder ``outdir`` in one step; delete what ``outdir`` held."""
    old = None
    try:
        if os.path.lexists(outdir):
            try:
                renameat2(stage, outdir, RENAME_EXCHANGE)
                old = stage
            except OSError as e:
                if e.errno not in _NO_RENAMEAT2:
                    raise
                old = outdir.parent / f"{_prefix(outdir)}old-{os.getpid()}-{secrets.token_hex(4)}"
                os.rename(outdir, old)
                os.rename(stage, outdir)
        else:
            try:
                renameat2(stage, outdir, RENAME_NOREPLACE)
            except OSError as e:
                if e.errno not in _NO_RENAMEAT2:
                    raise
                os.rename(stage, outdir)
    except OSError as e:
        raise WriteError(f"cannot write {outdir}: {e.strerror or e}", code="E300") from None
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


_renameat2 = None


def renameat2(src: Path, dst: Path, flags: int) -> None:
    """Linux renameat2(2); OSError(ENOSYS) where the C library lacks it."""
    global _renameat2
    if _renameat2 is None:
        libc = ctypes.CDLL(None, use_errno=True)
        _renameat2 = getattr(libc, "renameat2", False)
        if _renameat2:
            _renameat2.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    if not _renameat2:
        raise OSError(errno.ENOSYS, "renameat2 is not available")
    if _renameat2(AT_FDCWD, os.fsencode(src), AT_FDCWD, os.fsencode(dst), flags) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err), str(dst))

"""OUTDIR as one unit: a bake replaces the whole folder at once, or leaves it as it was.

A run writes every output and the manifest into a staging folder *beside* OUTDIR
(``PARENT/.NAME.cdrf-stage-<pid>-<random>``: same filesystem, outside the folder being
replaced), then swaps it in with one ``renameat2(RENAME_EXCHANGE)`` (``RENAME_NOREPLACE`` when
OUTDIR does not exist yet) and deletes the swapped-out old folder.  A reader of OUTDIR, Make or
Ninja sees the old complete folder or the new complete one, never a mix, whenever the run is
killed (SIGKILL included).  Where renameat2 is missing (Windows, macOS, a Linux filesystem
without it) the fallback is three ``os.replace`` steps, each atomic on POSIX and Windows: OUTDIR
to ``.NAME.cdrf-old-...``, the stage to OUTDIR, the old folder to the stage's name.  No mixed state
either, but between the first two steps (microseconds) OUTDIR does not exist; a run killed
exactly there leaves the old folder complete under its ``old-`` name, and the next lock holder
puts it back.  Measured in docs/design/robustness-research.md §1; platforms in docs/portability.md.

Entries in OUTDIR that the previous bake did not write (a user's notes, a depfile put there) are
carried into the new folder as hard links, so nothing already on disk is lost.

Concurrent runs on one OUTDIR take turns: ``locked`` holds a lock on ``PARENT/.NAME.cdrf-lock``
(never deleted: unlinking a lock lets a waiter lock a dead inode) for the whole run: ``flock`` on
POSIX, ``msvcrt.locking`` of one byte past the holder's line on Windows (Windows locks are
mandatory, so the locked byte must not be one a waiter reads).  The operating system drops the
lock the moment its holder dies, so a killed run never leaves a stale lock; leftover staging
folders of killed runs are removed by the next lock holder (only it can know none is live).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import secrets
import shutil
import socket
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

from cdrf_bake.core.errors import WriteError

AT_FDCWD = -100
RENAME_NOREPLACE, RENAME_EXCHANGE = 1, 2
_NO_RENAMEAT2 = (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EPERM)
HOLDER_BYTES = 200  # the holder's "pid N on HOST" line is read from the first bytes of the lock file
POLL_S = 0.05  # seconds between attempts while waiting with a timeout (or without a blocking lock)
# How the lock is taken: "flock" (POSIX) or "msvcrt" (Windows).  Tests set "msvcrt" on Linux
# with a stand-in msvcrt module; nothing else should change it.
LOCK_BACKEND = "msvcrt" if os.name == "nt" else "flock"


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
    backend = _BACKENDS[LOCK_BACKEND]
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_BINARY", 0), 0o644)
    except OSError as e:
        raise WriteError(f"cannot write {outdir}: cannot create its lock {path.name}: {e.strerror or e}",
                         code="E300") from None
    held = False
    try:
        if not backend.try_lock(fd):
            holder = _read_at(fd, 0, HOLDER_BYTES).decode("utf-8", "replace").strip() or "another process"
            if on_wait is not None:
                on_wait(holder)
            if timeout is None and backend.wait is not None:
                backend.wait(fd)
            else:
                deadline = None if timeout is None else time.monotonic() + timeout
                while not backend.try_lock(fd):
                    if deadline is not None and time.monotonic() >= deadline:
                        raise WriteError(f"cannot write {outdir}: another cdrf-bake ({holder}) is writing it; "
                                         f"gave up after --lock-timeout {timeout:g} s", code="E301")
                    time.sleep(POLL_S)
        held = True
        os.ftruncate(fd, 0)
        _write_at(fd, 0, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
        yield
    finally:
        if held:
            backend.unlock(fd)
        os.close(fd)  # releases the lock too, should the unlock have failed


def _read_at(fd: int, offset: int, n: int) -> bytes:
    os.lseek(fd, offset, os.SEEK_SET)  # not os.pread: Windows has none
    return os.read(fd, n)


def _write_at(fd: int, offset: int, data: bytes) -> None:
    os.lseek(fd, offset, os.SEEK_SET)
    os.write(fd, data)


class _Flock:
    """POSIX: ``flock`` of the whole file, released by the kernel when the holder's fd closes."""

    @staticmethod
    def try_lock(fd: int) -> bool:
        import fcntl

        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            return False

    @staticmethod
    def wait(fd: int) -> None:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX)

    @staticmethod
    def unlock(fd: int) -> None:
        pass  # closing the fd releases it


class _Msvcrt:
    """Windows: ``msvcrt.locking`` of one byte at MSVCRT_LOCK_AT, past the holder's line.

    Windows byte-range locks are mandatory (a locked byte cannot be read through another handle),
    so the lock sits beyond the bytes a waiter reads; a lock may lie beyond the end of the file.
    ``LK_NBLCK`` fails with EACCES while another process holds it (as the ``filelock`` package
    tests too); its blocking mode gives up after 10 s, so waiting is a polling loop.  The lock is
    released explicitly before the fd closes (Windows frees a closed file's locks only eventually).
    """

    MSVCRT_LOCK_AT = 1 << 20
    wait = None

    @classmethod
    def try_lock(cls, fd: int) -> bool:
        import msvcrt

        os.lseek(fd, cls.MSVCRT_LOCK_AT, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
            return True
        except OSError as e:
            if e.errno in (errno.EACCES, errno.EDEADLK):
                return False
            raise

    @classmethod
    def unlock(cls, fd: int) -> None:
        import msvcrt

        os.lseek(fd, cls.MSVCRT_LOCK_AT, os.SEEK_SET)
        with contextlib.suppress(OSError):
            msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)


_BACKENDS = {"flock": _Flock, "msvcrt": _Msvcrt}


def clean_leftovers(outdir: Path) -> list[str]:
    """Remove staging and old folders that killed runs left beside ``outdir`` (call under the lock);
    returns their names.  An ``old-`` folder while OUTDIR is missing is the previous OUTDIR, set
    aside by a fallback swap killed before its second step: it is put back, not removed."""
    gone = []
    prefix = _prefix(outdir)
    for p in sorted(outdir.parent.glob(prefix + "*")):
        rest = p.name[len(prefix):]
        if not (rest.startswith(("stage-", "old-")) and p.is_dir() and not p.is_symlink()):
            continue
        if rest.startswith("old-") and not os.path.lexists(outdir):
            with contextlib.suppress(OSError):
                os.replace(p, outdir)
            continue  # put back (or, if that failed, kept for the next run to try)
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
    """fsync every file in ``folder`` and the folder itself (power-cut safety before the swap).

    Windows flushes a file only through a handle open for writing and cannot open a folder: there
    files are opened read-write and the folder is not synced (NTFS journals its entries)."""
    windows = os.name == "nt"
    for p in folder.rglob("*"):
        if p.is_file() and not p.is_symlink():
            _fsync(p, (os.O_RDWR | os.O_BINARY) if windows else os.O_RDONLY)
    if not windows:
        _fsync(folder, os.O_RDONLY)


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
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
            except OSError as e:
                if e.errno not in _NO_RENAMEAT2:
                    raise
                exchange_by_replace(stage, outdir)
            old = stage  # after either exchange the old folder has the stage's name
        else:
            try:
                renameat2(stage, outdir, RENAME_NOREPLACE)
            except OSError as e:
                if e.errno not in _NO_RENAMEAT2:
                    raise
                os.replace(stage, outdir)
    except OSError as e:
        raise WriteError(f"cannot write {outdir}: {e.strerror or e}", code="E300") from None
    if old is not None and os.path.lexists(old):
        shutil.rmtree(old, ignore_errors=True)


def exchange_by_replace(stage: Path, outdir: Path) -> None:
    """The exchange of ``stage`` and ``outdir`` where renameat2 is missing, in three ``os.replace``
    steps (each atomic on POSIX and Windows).  OUTDIR is missing only between the first two; a
    failed second step puts OUTDIR back, a run killed there leaves it to :func:`clean_leftovers`."""
    aside = set_aside(outdir)
    try:
        os.replace(stage, outdir)
    except OSError:
        with contextlib.suppress(OSError):
            os.replace(aside, outdir)
        raise
    try:
        os.replace(aside, stage)
    except OSError:  # Windows: a file in the old folder is open; the swap itself is done
        shutil.rmtree(aside, ignore_errors=True)


def set_aside(outdir: Path) -> Path:
    """Rename ``outdir`` to a fresh ``.NAME.cdrf-old-<pid>-<random>`` beside it; return that path."""
    aside = outdir.parent / f"{_prefix(outdir)}old-{os.getpid()}-{secrets.token_hex(4)}"
    os.replace(outdir, aside)
    return aside


_renameat2 = None


def renameat2(src: Path, dst: Path, flags: int) -> None:
    """Linux renameat2(2); OSError(ENOSYS) elsewhere, or where the C library lacks it."""
    global _renameat2
    if _renameat2 is None:
        _renameat2 = False
        if sys.platform.startswith("linux"):
            libc = ctypes.CDLL(None, use_errno=True)
            _renameat2 = getattr(libc, "renameat2", False)
        if _renameat2:
            _renameat2.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    if not _renameat2:
        raise OSError(errno.ENOSYS, "renameat2 is not available")
    if _renameat2(AT_FDCWD, os.fsencode(src), AT_FDCWD, os.fsencode(dst), flags) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err), str(dst))

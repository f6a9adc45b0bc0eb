"""The crash supervisor: a command whose native code can crash runs in a child process, and a
signal death there becomes one line naming the stage that was running.

A native library that crashes in-process (a signal in embree, libigl, OpenEXR, usd-core or
moderngl; xatlas and pymeshlab already run in isolated workers, cdrf_bake.core.isolate) would end
the program with no message.  The supervisor, which imports nothing heavy, re-runs the program as
``python -m cdrf_bake ARGV`` and waits.  The child records the name of each stage as it starts in a
file the supervisor names (``stage_recorder``, the stage-file protocol); if the child dies by a
signal the supervisor calls the caller's clean-up, then reports E501 (exit 6) with that stage.

On Linux the child dies with its supervisor (``PR_SET_PDEATHSIG``), so killing the supervisor
stops the work; other platforms have no such call and skip it (a killed supervisor there leaves
the child running to its end).  A batch's bake child (the supervisor) dies with the batch or the
Dask worker that started it (``watch_parent``).  CDRF_BAKE_ISOLATE=0 runs the command in-process.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Callable, Collection

SUPERVISED_ENV = "CDRF_BAKE_SUPERVISED"  # set in the child: the supervisor's pid
STAGE_FILE_ENV = "CDRF_BAKE_STAGE_FILE"  # set in the child: where it records the running stage
PARENT_ENV = "CDRF_BAKE_PARENT_PID"  # set by cdrf-bake batch in a bake child: the pid it must not outlive
PARENT_POLL_S = 0.5  # seconds between checks of the parent where there is no pidfd


def entry(main: Callable[[list[str]], int], argv: list[str], supervised: Collection[str],
          clean_up: Callable[[list[str]], None] | None = None) -> int:
    """Run ``main(argv)``: in-process, or in a supervised child when argv's command is one of
    ``supervised`` (and CDRF_BAKE_ISOLATE is not off).  ``clean_up(argv)`` runs after a child
    died by a signal, before the error line (a bake removes its staging folder there)."""
    command = next((a for a in argv if not a.startswith("-")), None)
    if os.environ.get(SUPERVISED_ENV):
        die_with_parent()
        code = main(argv)
        quick_exit(code)
    watch_parent()
    if command not in supervised:
        return main(argv)
    from cdrf_bake.core.isolate import ISOLATE_ENV, env_flag

    if not env_flag(ISOLATE_ENV, True):
        return main(argv)
    return supervise(argv, clean_up)


def supervise(argv: list[str], clean_up: Callable[[list[str]], None] | None = None) -> int:
    """Run ``python -m cdrf_bake ARGV`` as a child and return its exit code, or 6 after a signal death."""
    import signal
    import subprocess
    import tempfile

    fd, stage_file = tempfile.mkstemp(prefix="cdrf-bake-stage-")
    os.close(fd)
    env = {**os.environ, SUPERVISED_ENV: str(os.getpid()), STAGE_FILE_ENV: stage_file}
    try:
        proc = subprocess.Popen([sys.executable, "-m", "cdrf_bake", *argv], env=env)
        forward = lambda signum, frame: proc.send_signal(signum)  # noqa: E731
        signal.signal(signal.SIGTERM, forward)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C reaches the child itself
        code = proc.wait()
        stage = ""
        with contextlib.suppress(OSError):
            stage = Path(stage_file).read_text().strip()
    finally:
        os.unlink(stage_file)
    if code >= 0:
        return code
    if clean_up is not None:
        clean_up(argv)
    try:
        name = signal.Signals(-code).name
    except ValueError:
        name = f"signal {-code}"
    if getattr(sys.stderr, "isatty", lambda: False)():
        sys.stderr.write("\r\x1b[K")  # the child's progress line (cdrf_bake.core.progress), if it left one
    stopped = {signal.SIGTERM, signal.SIGINT} | ({signal.SIGKILL} if hasattr(signal, "SIGKILL") else set())
    if -code in stopped:
        why = " (out of memory? the kernel kills with SIGKILL)" if name == "SIGKILL" else ""
        sys.stderr.write(f"cdrf-bake: error[E501]: {argv[0] if argv else 'bake'} was stopped by {name}{why} in stage "
                         f"{stage or 'start-up'}; OUTDIR is as it was\n")
    else:
        sys.stderr.write(f"cdrf-bake: error[E501]: stage {stage or 'start-up'}: the bake process died by {name} "
                         "in native code (embree, libigl, OpenEXR, usd-core or moderngl); OUTDIR is as it was. "
                         "Please report it with the input\n")
    return 6


def stage_recorder() -> Callable[[dict], None]:
    """An event callback for the child: writes the name of each stage as it starts to the file
    the supervisor reads, so a signal death in native code names its stage (no-op unsupervised)."""
    path = os.environ.get(STAGE_FILE_ENV)

    def record(event: dict) -> None:
        if path and event.get("event") == "stage" and event.get("status") == "start":
            with contextlib.suppress(OSError):
                Path(path).write_text(event["stage"])
    return record


def quick_exit(code: int) -> None:
    """End the supervised child now with ``code``, stdout and stderr flushed: its outputs are closed and
    renamed into place, its workers joined, and nothing of ours runs at exit, so the interpreter's
    teardown (freeing a bake's arrays, the libraries' finalizers: 0.1-0.2 s) is skipped -- the
    supervisor is waiting for it."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code if isinstance(code, int) else 1)


def die_with_parent() -> None:
    """Linux: SIGKILL this process when its supervisor dies (PR_SET_PDEATHSIG).  Elsewhere: nothing."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
        if str(os.getppid()) != os.environ.get(SUPERVISED_ENV):  # the supervisor died before prctl
            os._exit(6)


def watch_parent() -> None:
    """A bake child of a batch (PARENT_ENV: its parent's pid) ends with its process group when that
    parent dies, so a Dask worker SIGKILLed mid-bake leaves no bake running.  (PR_SET_PDEATHSIG would
    fire when the parent *thread* that started it ends: a Dask pool thread.)  A daemon thread waits for
    the parent to end (a pidfd where there is one; else it polls os.getppid() every PARENT_POLL_S)."""
    text = os.environ.pop(PARENT_ENV, "")
    if not text.isdigit():
        return
    parent = int(text)

    def orphaned() -> None:
        import signal

        if os.getpgrp() == os.getpid():  # our own group (batch._start): the supervised bake and its workers
            with contextlib.suppress(OSError):
                os.killpg(0, signal.SIGKILL)
        os._exit(6)

    def wait() -> None:
        import select
        import time

        with contextlib.suppress(AttributeError, OSError):
            fd = os.pidfd_open(parent)
            if os.getppid() == parent:
                select.select([fd], [], [])
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        orphaned()

    if os.getppid() != parent:  # it died before we looked
        orphaned()
    import threading

    threading.Thread(target=wait, name="cdrf-parent-watch", daemon=True).start()


def signal_group(proc, sig: int) -> None:
    """``sig`` to a child's process group (one started with ``start_new_session``); to the child alone if it
    has none.  A browser's or a bake's own children hold its pipes and files too: this reaches them."""
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError, AttributeError):  # AttributeError: no killpg (Windows)
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)

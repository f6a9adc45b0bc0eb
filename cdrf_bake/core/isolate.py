"""Run a native-library call in a child process, so that its crash is an error, not our death.

pymeshlab aborts the process on some inputs, libigl segfaults on others, and xatlas 0.0.11
segfaults on some valid meshes.  :func:`run_isolated` runs one picklable top-level function in a
worker process and hands back its result; when the worker dies by a signal or exits without a
result, the parent raises :class:`~cdrf_bake.core.errors.NativeCrash` (exit 6, E500) naming the stage,
the library and the signal, and carries on.

Conventions:

* Start method: ``forkserver`` on Linux, ``spawn`` elsewhere (Windows has no fork; on macOS
  ``spawn`` is Python's default, forking there being unsafe once system frameworks are loaded).
  The fork server is itself started by exec, before any stage has imported moderngl/EGL or
  started threads, so each worker is forked from a small clean process (numpy preloaded), never
  from the parent: forking the parent after EGL or threads can deadlock or crash.  Measured on
  the 2-core dev box: ~10 ms per call once the server runs (it starts once, ~0.18 s, on first
  use), against ~0.2 s per call for ``spawn`` (a fresh interpreter importing numpy); the worker
  then imports the native library itself (pymeshlab ~0.15-0.3 s).  Workers inherit the
  environment, and the stderr, the server was started with.  Either way the call is pickled by
  reference, so ``fn`` must be a top-level function of an importable module.  The parent's
  ``__main__`` is not re-imported in the worker (see :func:`_start_without_main`), so scripts need
  no ``if __name__ == "__main__"`` guard and pay nothing for their own imports.
  :func:`pool_start_method` gives pools of plain workers (the scatter simulator's) ``fork`` on
  Linux, ``spawn`` elsewhere.
* A worker that crashes on Windows exits with an NTSTATUS code (``0xC0000005``, an access
  violation), not a signal; the message names it the same way.
* Data: the call and its result go through pickle files in a private temporary folder (protocol
  5: numpy buffers are written without an extra copy; no pipe can fill up and deadlock, and a
  result written before a crash at interpreter exit still counts).  A 400 MB array costs ~0.45 s
  each way.
* Output: the worker's stdout and stderr (fd 1 and 2, where native libraries write) go to a log
  file, whose last line is quoted in the crash message; with ``CDRF_BAKE_DEBUG=1`` they pass
  through to the terminal instead (stdout redirected to stderr, so ``--json`` output stays clean).
* ``CDRF_BAKE_ISOLATE=0`` (or ``isolate=False``) runs the function in-process, for debugging and
  profiling; exceptions then propagate unchanged.  ``CDRF_BAKE_ISOLATE=spawn`` forces ``spawn``.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import re
import signal
import sys
import tempfile
import time
import traceback
import types
from pathlib import Path
from typing import Any, Callable

from cdrf_bake.core.errors import CdrfError, NativeCrash

ISOLATE_ENV = "CDRF_BAKE_ISOLATE"
# The platform start methods are chosen for; tests set "win32" or "darwin" to run those paths here.
PLATFORM = sys.platform
DEBUG_ENV = "CDRF_BAKE_DEBUG"
# Imported once by the fork server, so workers start with them loaded.  Native libraries are left
# out: they load in the worker, and the server never holds state a crash could have corrupted.
PRELOAD = ("numpy", "cdrf_bake.core.errors", "cdrf_bake.core.isolate")
_OFF = ("0", "false", "no", "off")
HEARTBEAT_S = 0.5  # seconds between heartbeat calls while waiting for a worker
_kept: list = []     # what an isolated worker holds until its os._exit (keep_alive)
_in_worker = False   # set in the worker process: keep_alive holds objects there


class WorkerError(RuntimeError):
    """A Python exception other than a CdrfError in an isolated worker: a bug, not bad input.

    The message names the stage; ``__cause__`` holds the worker's traceback as text.
    """


class _RemoteTraceback(Exception):
    """The worker's formatted traceback, chained as the cause of the parent's exception."""

    def __str__(self) -> str:
        return "\n" + self.args[0]


def run_isolated(fn: Callable[..., Any], /, *args: Any, stage: str, library: str = "a native library",
                 hint: str = "", timeout: float | None = None, isolate: bool | None = None,
                 heartbeat: Callable[[float], None] | None = None, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a worker process; return its result.

    fn: a picklable top-level function (its module must be importable by the worker).
    stage: the pipeline stage, first word of every error message ("simplify").
    library: the native library the call may crash in, named in the crash message.
    hint: what the user can do instead, appended to the crash message ("try --simplifier fast").
    timeout: seconds before the worker is killed and NativeCrash raised, naming the Python
        function it was stuck in (faulthandler dump); None waits forever.
    isolate: False runs in-process; None (default) reads CDRF_BAKE_ISOLATE (default on).
    heartbeat: called with the seconds elapsed about every HEARTBEAT_S while the parent waits
        for the worker, for progress display of calls that report none themselves (xatlas);
        never called in-process.  An exception it raises stops the worker and propagates.

    Raises the CdrfError the worker raised (same class and message); WorkerError for any
    other exception in the worker; NativeCrash if the worker died by a signal, exited
    without a result, or timed out.  The keywords stage, library, hint, timeout, isolate and
    heartbeat are run_isolated's own: they are never passed on to ``fn``.
    """
    method = _start_method(isolate)
    if method is None:
        return fn(*args, **kwargs)
    if getattr(fn, "__module__", None) == "__main__":
        raise TypeError(f"run_isolated({stage}): {getattr(fn, '__name__', fn)} is defined in __main__, "
                        "which the worker does not import; move it to an importable module")
    with tempfile.TemporaryDirectory(prefix="cdrf-isolate-") as tmp:
        job = Path(tmp)
        try:
            _dump(job / "call.pkl", (fn, args, kwargs))
        except (pickle.PicklingError, TypeError, AttributeError) as e:
            raise TypeError(f"run_isolated({stage}): the call cannot be pickled ({e}); "
                            "pass a top-level function and picklable arguments") from None
        capture = not env_flag(DEBUG_ENV, default=False)
        proc = _context(method).Process(target=_worker_main, args=(str(job), capture, timeout),
                                        name=f"cdrf-bake-{stage}")
        _start_without_main(proc)
        try:
            _join(proc, timeout, heartbeat)
        finally:
            timed_out = proc.exitcode is None
            if timed_out:  # past the timeout, or the parent was interrupted
                proc.kill()
                proc.join()
        return _collect(job, proc.exitcode, timed_out, stage, library, hint, timeout)


# --- the worker ---------------------------------------------------------------

def keep_alive(obj):
    """``obj``, held until the isolated worker exits when called in one, so that its native destructor
    never runs: the worker ends with ``os._exit`` and the OS frees everything.  For a library whose
    teardown can hang (xatlas's Destroy joins a thread pool that missed its wake-up: a CI run waited
    on it forever).  In-process (isolation off) nothing is held and the object is freed as usual."""
    if _in_worker:
        _kept.append(obj)
    return obj


def _worker_main(job: str, capture: bool, timeout: float | None = None) -> None:
    """Entry point of the worker process: load the call, run it, write the outcome, exit."""
    import faulthandler

    global _in_worker
    _in_worker = True

    folder = Path(job)
    _redirect_output(folder / "output.log" if capture else None)
    (folder / "started").touch()
    if not capture:  # debugging: a crash prints the Python stack that led into native code
        faulthandler.enable()
    if timeout is not None:  # just before the parent gives up, write where the worker is stuck
        faulthandler.dump_traceback_later(max(0.5 * timeout, timeout - 1.0), exit=False)
    try:
        fn, args, kwargs = _load(folder / "call.pkl")
        outcome: tuple = ("ok", fn(*args, **kwargs))
    except BaseException as e:  # noqa: BLE001 - everything is reported to the parent
        outcome = ("error", _describe(e))
    try:
        _dump_atomic(folder / "result.pkl", outcome)
    except Exception as e:  # noqa: BLE001 - an unpicklable result, a full disk
        _dump_atomic(folder / "result.pkl", ("error", _describe(e)))
    sys.stdout.flush()
    sys.stderr.flush()
    # Skip interpreter teardown: native libraries' static destructors are one more chance to crash.
    os._exit(0)


def _redirect_output(log: Path | None) -> None:
    """Point fd 1 and 2 at ``log`` (fd 1 at fd 2 when None), where native code writes too."""
    sys.stdout.flush()
    sys.stderr.flush()
    if log is None:
        os.dup2(2, 1)
        return
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)


def _describe(e: BaseException) -> dict:
    """What the parent needs to re-raise ``e``: the instance if it pickles, else its names."""
    try:
        pickled = pickle.dumps(e, protocol=pickle.HIGHEST_PROTOCOL)
        pickle.loads(pickled)
    except Exception:  # noqa: BLE001 - exceptions with odd constructors
        pickled = None
    return {"module": type(e).__module__, "name": type(e).__qualname__, "message": str(e),
            "traceback": traceback.format_exc(), "pickled": pickled}


# --- the parent ---------------------------------------------------------------

def _collect(job: Path, exitcode: int | None, timed_out: bool, stage: str, library: str,
             hint: str, timeout: float | None) -> Any:
    """Turn the worker's outcome into a return value or an exception."""
    result = job / "result.pkl"
    if result.exists():  # written atomically: complete even if the worker crashed after it
        status, value = _load(result)
        if status == "ok":
            return value
        _raise_worker_error(value, stage)
    tail = _last_line(job / "output.log")
    said = f"; it printed: {tail}" if tail else ""
    advice = f"; {hint}" if hint else ""
    if timed_out:
        where = _stuck_at(job / "output.log")
        raise NativeCrash(f"{stage}: {library} did not finish within {timeout:g} s and was "
                          f"stopped{where or said}{advice}")
    if not (job / "started").exists():  # died in multiprocessing's bootstrap, before our code
        raise WorkerError(f"{stage}: the isolated worker failed to start ({_how(exitcode)}; its "
                          "error is printed above)")
    raise NativeCrash(f"{stage}: {library} crashed ({_how(exitcode)}) in an isolated worker; "
                      f"the input triggers a bug in it{said}{advice}")


def _raise_worker_error(info: dict, stage: str) -> None:
    cause = _RemoteTraceback(info["traceback"])
    exc = None
    if info["pickled"] is not None:
        try:
            exc = pickle.loads(info["pickled"])
        except Exception:  # noqa: BLE001 - the class is not importable here
            exc = None
    if exc is None:
        exc = _rebuild_cdrf_error(info)
    if isinstance(exc, CdrfError):
        raise exc from cause
    raise WorkerError(f"{stage}: {info['name']}: {info['message']} (in the isolated worker; "
                      f"{DEBUG_ENV}=1 shows its traceback)") from cause


def _rebuild_cdrf_error(info: dict) -> CdrfError | None:
    """The CdrfError subclass named in ``info`` with its message, or None if it is not one."""
    module = sys.modules.get(info["module"])
    cls = getattr(module, info["name"], None) if module else None
    if isinstance(cls, type) and issubclass(cls, CdrfError):
        try:
            return cls(info["message"])
        except Exception:  # noqa: BLE001
            return None
    return None


# Windows exception codes a crashed worker exits with (NTSTATUS), by what they mean.
NTSTATUS = {0xC0000005: "access violation", 0xC000001D: "illegal instruction",
            0xC0000094: "integer division by zero", 0xC00000FD: "stack overflow",
            0xC0000374: "heap corruption", 0xC0000409: "stack buffer overrun"}


def _how(exitcode: int | None) -> str:
    """'SIGSEGV', 'SIGKILL, out of memory?', '0xC0000005, access violation', 'exit status 3',
    'exited without a result'."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"{name}, out of memory?" if name == "SIGKILL" else name
    if exitcode is not None and exitcode >= 0xC0000000:  # Windows: an exception code (unsigned)
        return f"0x{exitcode:08X}, {NTSTATUS.get(exitcode, 'an unhandled exception')}"
    if exitcode:
        return f"exit status {exitcode}"
    return "exited without a result"


def _last_line(log: Path, limit: int = 200) -> str:
    """Last non-blank line of the worker's output, shortened to one readable line."""
    try:
        with open(log, "rb") as f:
            f.seek(max(0, os.fstat(f.fileno()).st_size - 4096))
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return ""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        return ""
    line = " ".join(lines[-1].split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _stuck_at(log: Path) -> str:
    """'; it was in fn (file.py:12)' from a faulthandler dump in the log, or ''."""
    try:
        text = log.read_text("utf-8", "replace")
    except OSError:
        return ""
    dump = text.rsplit("(most recent call first):", 1)
    frame = re.search(r'File "([^"]+)", line (\d+) in (\S+)', dump[-1]) if len(dump) == 2 else None
    return f"; it was in {frame[3]} ({Path(frame[1]).name}:{frame[2]})" if frame else ""


# --- plumbing ------------------------------------------------------------------

def _join(proc, timeout: float | None, heartbeat: Callable[[float], None] | None) -> None:
    """``proc.join(timeout)``, calling ``heartbeat(elapsed)`` every HEARTBEAT_S meanwhile."""
    if heartbeat is None:
        proc.join(timeout)
        return
    t0 = time.monotonic()
    while True:
        elapsed = time.monotonic() - t0
        left = None if timeout is None else timeout - elapsed
        if left is not None and left <= 0:
            return
        proc.join(HEARTBEAT_S if left is None else min(HEARTBEAT_S, left))
        if proc.exitcode is not None:
            return
        heartbeat(time.monotonic() - t0)


def _start_without_main(proc) -> None:
    """Start ``proc`` without the worker re-importing the parent's ``__main__``.

    multiprocessing re-runs the main script in every spawn/forkserver child so that functions
    defined there unpickle.  Our calls are pickled by us and name importable modules, so that
    import is pure cost (a script importing trimesh adds ~0.9 s per call) and a hazard (an
    unguarded script would run again in the worker).  The parent's __main__ is hidden for the
    instant multiprocessing reads it.
    """
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        proc.start()
    finally:
        sys.modules["__main__"] = main


def _start_method(isolate: bool | None) -> str | None:
    """'forkserver', 'spawn', or None to run in-process."""
    setting = os.environ.get(ISOLATE_ENV, "").strip().lower()
    if isolate is False or (isolate is None and setting in _OFF):
        return None
    if setting in ("spawn", "forkserver"):
        return setting
    linux = PLATFORM.startswith("linux") and "forkserver" in multiprocessing.get_all_start_methods()
    return "forkserver" if linux else "spawn"


def pool_start_method() -> str:
    """'fork' on Linux (children inherit what the parent compiled), else 'spawn': for pools of
    plain workers, whose functions must then be top-level in an importable module."""
    linux = PLATFORM.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()
    return "fork" if linux else "spawn"


def _context(method: str):
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        from multiprocessing import forkserver

        if getattr(forkserver._forkserver, "_forkserver_pid", None) is None:  # not started yet
            ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def env_flag(name: str, default: bool) -> bool:
    """An on/off environment variable: unset or empty gives ``default``; 0/false/no/off is off."""
    value = os.environ.get(name, "").strip().lower()
    return default if not value else value not in _OFF


def _dump(path: Path, obj: Any) -> None:
    with open(path, "wb") as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)


def _dump_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(".tmp")
    _dump(tmp, obj)
    os.replace(tmp, path)


def _load(path: Path) -> Any:
    with open(path, "rb") as f:
        return pickle.load(f)

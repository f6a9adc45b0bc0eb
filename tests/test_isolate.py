"""run_isolated: native crashes become one-line NativeCrash errors and the parent lives on."""

import ctypes
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from cdrf_bake.core.errors import CdrfError, DependencyError, InputError, NativeCrash
from cdrf_bake.core.isolate import WorkerError, run_isolated

ROOT = Path(__file__).resolve().parents[1]
NOISE = "libfoo: assertion `mesh.is_valid()` failed"


# --- worker functions: top level, so the worker can import them ----------------------

def abort_noisily():
    sys.stderr.write("some earlier chatter\n")
    sys.stderr.write(NOISE + "\n")
    sys.stderr.flush()
    os.abort()


def segfault():
    ctypes.string_at(0)


def exit_nonzero():
    os._exit(3)


def raise_input_error(name):
    raise InputError(f"{name}: 3 vertices are NaN")


def raise_dependency_error():
    raise DependencyError("libfoo is missing: pip install libfoo")


def raise_bug():
    return {}["missing"]


def big_array(n):
    return np.arange(n, dtype=np.float64)


def checksum(a, scale=1.0):
    return float(a.sum() * scale), a.dtype.str, a.shape


def pid():
    return os.getpid()


def sleep(seconds):
    time.sleep(seconds)


def chatter_then_return():
    print("stdout chatter from a native library", flush=True)
    sys.stderr.write(NOISE + "\n")
    return 42


# --- crashes ---------------------------------------------------------------------------

def assert_one_line(e):
    msg = str(e)
    assert "\n" not in msg and msg.startswith("simplify: "), msg


def test_abort_is_a_native_crash_naming_stage_library_signal_and_last_line():
    with pytest.raises(NativeCrash) as e:
        run_isolated(abort_noisily, stage="simplify", library="pymeshlab")
    assert_one_line(e.value)
    assert "pymeshlab crashed (SIGABRT)" in str(e.value)
    assert str(e.value).endswith(f"it printed: {NOISE}")
    assert e.value.exit_code == 6 and e.value.code == "E500"


def test_segfault_is_a_native_crash_and_the_parent_carries_on():
    with pytest.raises(NativeCrash, match=r"^simplify: libigl crashed \(SIGSEGV\)") as e:
        run_isolated(segfault, stage="simplify", library="libigl", hint="try --simplifier fast")
    assert_one_line(e.value)
    assert str(e.value).endswith("; try --simplifier fast")
    assert run_isolated(big_array, 3, stage="simplify").tolist() == [0.0, 1.0, 2.0]


def test_nonzero_exit_without_result_is_a_native_crash():
    with pytest.raises(NativeCrash, match=r"crashed \(exit status 3\)"):
        run_isolated(exit_nonzero, stage="simplify", library="xatlas")


def test_timeout_kills_the_worker():
    t0 = time.perf_counter()
    # 4 s: the worker dumps where it is 1 s before the parent gives up, which a loaded machine's slow
    # worker start must not eat (at 1 s the dump came too late under load)
    with pytest.raises(NativeCrash, match=r"^simplify: xatlas did not finish within 4 s") as e:
        run_isolated(sleep, 60, stage="simplify", library="xatlas", timeout=4.0)
    assert time.perf_counter() - t0 < 50  # killed, not waited for (the call sleeps 60 s)
    assert_one_line(e.value)
    assert "it was in sleep (test_isolate.py:" in str(e.value)  # where it hung


# --- exceptions --------------------------------------------------------------------------

@pytest.mark.parametrize("fn, args, cls, message", [
    (raise_input_error, ("bunny.obj",), InputError, "bunny.obj: 3 vertices are NaN"),
    (raise_dependency_error, (), DependencyError, "libfoo is missing: pip install libfoo"),
])
def test_cdrf_errors_come_back_as_the_same_class_and_message(fn, args, cls, message):
    with pytest.raises(CdrfError) as e:
        run_isolated(fn, *args, stage="simplify")
    assert type(e.value) is cls and str(e.value) == message


def test_other_exceptions_become_a_worker_error_naming_the_stage():
    with pytest.raises(WorkerError) as e:
        run_isolated(raise_bug, stage="simplify")
    assert_one_line(e.value)
    assert "KeyError: 'missing'" in str(e.value)
    assert "raise_bug" in str(e.value.__cause__)  # the worker's traceback, for CDRF_BAKE_DEBUG


def test_unpicklable_call_is_refused_in_the_parent():
    with pytest.raises(TypeError, match="cannot be pickled"):
        run_isolated(lambda: 1, stage="simplify")


# --- data ----------------------------------------------------------------------------------

def test_big_arrays_both_ways():
    n = 20_000_000  # 160 MB
    out = run_isolated(big_array, n, stage="simplify")
    assert out.dtype == np.float64 and out.shape == (n,) and out[-1] == n - 1
    total, dtype, shape = run_isolated(checksum, out, stage="simplify", scale=2.0)
    assert total == 2.0 * out.sum() and dtype == "<f8" and shape == (n,)


# --- modes and output ---------------------------------------------------------------------

def test_runs_in_a_child_unless_switched_off(monkeypatch):
    assert run_isolated(pid, stage="simplify") != os.getpid()
    assert run_isolated(pid, stage="simplify", isolate=False) == os.getpid()
    monkeypatch.setenv("CDRF_BAKE_ISOLATE", "0")
    assert run_isolated(pid, stage="simplify") == os.getpid()
    with pytest.raises(KeyError):  # in-process, exceptions propagate unchanged
        run_isolated(raise_bug, stage="simplify")


def test_worker_output_is_captured_unless_debugging(monkeypatch, capfd):
    # spawn: the worker inherits this test's captured fds (forkserver workers inherit the server's)
    monkeypatch.setenv("CDRF_BAKE_ISOLATE", "spawn")
    assert run_isolated(chatter_then_return, stage="simplify") == 42
    out, err = capfd.readouterr()
    assert "chatter" not in out and NOISE not in err
    monkeypatch.setenv("CDRF_BAKE_DEBUG", "1")
    assert run_isolated(chatter_then_return, stage="simplify") == 42
    out, err = capfd.readouterr()
    assert out == "" and NOISE in err and "stdout chatter" in err  # stdout kept clean for --json


def test_a_script_survives_a_crash_and_needs_no_main_guard(tmp_path):
    """A real parent process: crash contained, quiet terminal, and an unguarded script is not re-run."""
    script = tmp_path / "pipeline.py"
    script.write_text(textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from cdrf_bake.core.errors import NativeCrash
        from cdrf_bake.core.isolate import run_isolated
        import test_isolate
        print("script body ran")
        try:
            run_isolated(test_isolate.abort_noisily, stage="unwrap", library="xatlas")
        except NativeCrash as e:
            print("caught:", e)
        print("result:", run_isolated(test_isolate.pid, stage="unwrap") > 0)
    """))
    env = {k: v for k, v in os.environ.items() if not k.startswith("CDRF_BAKE")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.count("script body ran") == 1
    assert "caught: unwrap: xatlas crashed (SIGABRT)" in p.stdout
    assert "result: True" in p.stdout
    assert NOISE not in p.stderr and "some earlier chatter" not in p.stderr


def test_functions_from_main_are_refused_in_the_parent():
    def local():
        return 1
    local.__module__ = "__main__"
    with pytest.raises(TypeError, match="defined in __main__"):
        run_isolated(local, stage="simplify")


# --- keep_alive: a native destructor that can hang never runs in the worker ---------------

class _Marks:
    """Writes its file when it is destroyed (as a native object's destructor would run)."""

    def __init__(self, path):
        self.path = path

    def __del__(self):
        Path(self.path).write_text("destroyed")


def make_and_drop(path, keep):
    from cdrf_bake.core.isolate import keep_alive

    obj = _Marks(path)
    if keep:
        keep_alive(obj)
    del obj
    return Path(path).exists()


def test_keep_alive_holds_an_object_until_the_worker_exits(tmp_path):
    # in the worker, a kept object is never destroyed (the worker ends by os._exit); one not kept is
    assert run_isolated(make_and_drop, str(tmp_path / "kept"), True, stage="test") is False
    assert not (tmp_path / "kept").exists()
    assert run_isolated(make_and_drop, str(tmp_path / "dropped"), False, stage="test") is True
    # in-process, keep_alive holds nothing: the object is freed as usual
    assert run_isolated(make_and_drop, str(tmp_path / "inproc"), True, stage="test", isolate=False) is True

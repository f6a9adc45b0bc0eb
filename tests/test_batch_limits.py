"""`cdrf-bake batch --threads-per-bake / --memory-per-bake`, and a bake child dying with its parent
(cdrf_bake.core.threads, cdrf_bake.pipeline.limits, cdrf_bake.core.supervise.watch_parent).

Real bakes of the bundled Spot at tiny settings, in-process through ``cli_main(["batch", ...])``.
Oracles: the bytes of a bake with the other thread count (each run with a cache of its own, so every
stage is computed), the environment a child really got, the threads a pool really ran on, /proc's
own VmRSS of a process tree, and /proc's list of processes after a parent's SIGKILL.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cdrf_bake.cli.main import main as cli_main
from cdrf_bake.core.errors import InputError
from cdrf_bake.core import threads as T
from cdrf_bake.pipeline import batch as B
from cdrf_bake.pipeline import cluster as C
from cdrf_bake.pipeline import limits as L
from helpers import ROOT, SPOT

TINY = {"target_faces": 500, "texture_size": 64, "preview": False, "formats": "glb", "quality": "draft"}
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}


def _manifest(folder: Path, batch: dict | None = None, name: str = "spot") -> Path:
    text = "[defaults]\n" + B.to_toml(TINY) + ("[batch]\n" + B.to_toml(batch) if batch else "")
    text += "\n[[asset]]\n" + B.to_toml({"input": str(SPOT), "name": name})
    (folder / "batch.toml").write_text(text)
    return folder / "batch.toml"


def _batch(*args) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli_main(["batch", *map(str, args)])
    return code, out.getvalue(), err.getvalue()


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _without_timings(data: bytes) -> dict:
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items()
                    if k not in ("timings", "cached") and not k.endswith(("seconds", "_per_second"))}
        return [strip(v) for v in x] if isinstance(x, list) else x
    return strip(json.loads(data))


# --- sizes, threads --------------------------------------------------------------------------

def test_sizes_parse_in_both_unit_families():
    assert L.parse_size("2GiB") == 2 * 1024**3
    assert L.parse_size("1500MB") == 1_500_000_000
    assert L.parse_size("1.5g") == 1_500_000_000
    assert L.parse_size(" 64 mib ") == 64 * 2**20
    assert L.parse_size("3000000") == 3_000_000
    for bad in ("lots", "2 GiBs", "-1GB", "", "0.5MiB", "1e9"):
        with pytest.raises(InputError, match="memory-per-bake"):
            L.parse_size(bad)


def test_threads_come_from_the_variable_or_the_pools_default(monkeypatch):
    monkeypatch.delenv(T.THREADS_ENV, raising=False)
    assert T.threads(2) == 2 and T.threads(0) == 1 and T.given_threads() is None
    monkeypatch.setenv(T.THREADS_ENV, "3")
    assert T.threads(2) == 3 and T.threads(16) == 3
    monkeypatch.setenv(T.THREADS_ENV, "zero")
    assert T.threads(5) == 5
    env = T.thread_env(4)
    assert {env[k] for k in (T.THREADS_ENV, "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")} == {"4"}


@pytest.mark.parametrize("n", [1, 2])
def test_the_curvature_pool_runs_on_exactly_t_threads(monkeypatch, n):
    """_in_parts over 16 slices, each waiting at a barrier of n: with T=n it finishes (n threads
    at once) and the slices ran on n distinct threads; a pool of more would still pass the barrier,
    so the count is the oracle."""
    from cdrf_bake.geometry import curvature

    monkeypatch.setenv(T.THREADS_ENV, str(n))
    seen, barrier = set(), threading.Barrier(n, timeout=10)

    def run(part: slice) -> None:
        seen.add(threading.get_ident())
        barrier.wait()
    curvature._in_parts(16 * n, run)
    assert len(seen) == n


def test_worker_default_shares_the_threads_among_its_bakes():
    assert L.worker_threads(8, 1) == 8 and L.worker_threads(8, 8) == 1 and L.worker_threads(8, 3) == 2
    assert L.worker_threads(1, 4) == 1


def test_the_child_gets_the_thread_variables(tmp_path, monkeypatch):
    """The child's real environment (a stand-in child that dumps it): every variable T, and the parent pid."""
    dump = tmp_path / "env.json"
    dump_env = f"import json, os; open({str(dump)!r}, 'w').write(json.dumps(dict(os.environ)))"
    monkeypatch.setattr(B, "bake_argv", lambda a: [sys.executable, "-c", dump_env])
    code, out, _ = _batch(_manifest(tmp_path, {"threads_per_bake": 3}), "--json")
    env = json.loads(dump.read_text())
    assert {k: env[k] for k in T.thread_env(3)} == T.thread_env(3)
    assert env["CDRF_BAKE_PARENT_PID"] == str(os.getpid())
    assert json.loads(out.splitlines()[-1])["threads_per_bake"] == 3
    code, out, _ = _batch(_manifest(tmp_path, {"threads_per_bake": 3}), "--json", "--threads-per-bake", "1")
    assert json.loads(dump.read_text())["OMP_NUM_THREADS"] == "1"  # the flag wins over [batch]


@pytest.mark.parametrize("table, fragment", [({"threads_per_bake": 0}, "threads_per_bake must be an integer"),
                                             ({"threads_per_bake": "2"}, "threads_per_bake must be an integer"),
                                             ({"memory_per_bake": 4}, "memory_per_bake must be a size"),
                                             ({"memory_per_bake": "lots"}, "is not a size")])
def test_bad_limits_in_the_manifest_are_one_coded_line(tmp_path, table, fragment):
    code, out, err = _batch(_manifest(tmp_path, table))
    assert code == 2 and fragment in err and err.count("\n") == 1 and "error[E10" in err
    assert not (tmp_path / "out").exists()


def test_bad_limit_flags_are_one_coded_line(tmp_path):
    for args in (("--threads-per-bake", "0"), ("--memory-per-bake", "12 parsecs")):
        code, out, err = _batch(_manifest(tmp_path), *args)
        assert code == 2 and err.startswith("cdrf-bake: error[E100]") and err.count("\n") == 1, err


# --- byte-identical whatever T; the memory limit ------------------------------------------------

@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """Spot baked with T=1, T=2 and a memory limit far above its need: each with a fresh stage cache."""
    root = tmp_path_factory.mktemp("limits")
    manifest = _manifest(root)
    runs = {}
    for label, args in (("t1", ["--threads-per-bake", "1"]), ("t2", ["--threads-per-bake", "2"]),
                        ("roomy", ["--memory-per-bake", "16GiB"])):
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("XDG_CACHE_HOME", str(root / f"cache-{label}"))  # numba's own cache stays (conftest)
            code, out, err = _batch(manifest, "-o", root / label, "--json", *args)
        assert code == 0, err
        runs[label] = (json.loads(out.splitlines()[-1]), _files(root / label / "spot"))
    return runs


def test_outputs_are_byte_identical_for_one_and_two_threads(baked):
    (s1, f1), (s2, f2) = baked["t1"], baked["t2"]
    assert s1["assets"][0]["cached"] == [] == s2["assets"][0]["cached"]  # every stage computed both times
    assert sorted(f1) == sorted(f2) and len(f1) >= 5
    for name in f1:
        if name == "manifest.json":
            assert _without_timings(f1[name]) == _without_timings(f2[name])
        else:
            assert f1[name] == f2[name], name


def test_a_memory_limit_far_above_the_need_changes_nothing(baked):
    summary, files = baked["roomy"]
    assert summary["memory_per_bake"] == 16 * 2**30 and summary["assets"][0]["status"] == "ok"
    # its tree's peak, sampled: above the interpreter with numpy alone, far below the limit; unsampled without one
    assert 150 * 2**20 < summary["assets"][0]["memory_peak"] < 4 * 2**30
    assert "memory_peak" not in baked["t1"][0]["assets"][0]
    ref = baked["t1"][1]
    assert sorted(files) == sorted(ref)
    assert all(files[n] == ref[n] for n in files if n != "manifest.json")


def test_a_bake_above_its_memory_limit_is_killed_and_crashed(tmp_path):
    """100 MiB: below the interpreter with numpy and trimesh alone (~400 MiB at the peak of a tiny
    bake): the tree is killed, the asset is crashed with E502 naming the limit and a peak above it,
    its OUTDIR is not written, the batch exits 1."""
    code, out, err = _batch(_manifest(tmp_path), "--memory-per-bake", "100MiB", "--json")
    assert code == 1, err
    r = json.loads(out.splitlines()[-1])["assets"][0]
    assert r["status"] == "crashed" and r["error_code"] == "E502" and r["exit_code"] == -signal.SIGKILL, r
    assert "--memory-per-bake 100 MiB" in r["error"]
    peak = float(r["error"].split("the bake used ")[1].split(" MiB")[0])
    assert peak > 100 and round(r["memory_peak"] / 2**20) == peak
    assert not (tmp_path / "out" / "spot").exists()


def test_tree_rss_sums_the_children_as_proc_counts_them(tmp_path):
    """A child holding 200 MiB with a grandchild holding 100 MiB: tree_rss of the child equals the sum
    of their VmRSS (read from /proc/PID/status, another file than tree_rss reads) within 5 %."""
    script = textwrap.dedent("""
        import subprocess, sys, time
        import numpy as np
        a = np.ones(200 * 2**18)  # 200 MiB of float64, touched
        kid = subprocess.Popen([sys.executable, "-c", "import numpy as np, sys, time; b = np.ones(100 * 2**18); "
                                "print('ready', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
        kid.stdout.readline()
        print(kid.pid, flush=True)
        time.sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        kid = int(p.stdout.readline())

        def vm_rss(pid: int) -> int:
            line = next(ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith("VmRSS:"))
            return int(line.split()[1]) * 1024
        want = vm_rss(p.pid) + vm_rss(kid)
        got = L.tree_rss([p.pid])[p.pid]
        assert want > 300 * 2**20 and abs(got - want) < 0.05 * want, (got, want)
        assert L.tree_pids(p.pid) == [kid]
    finally:
        L.kill_tree(p.pid)
        p.wait(10)


# --- the orphan --------------------------------------------------------------------------------

def _group(pgid: int) -> list[int]:
    """The live (not zombie) processes of process group ``pgid``."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError):
                text = (d / "stat").read_text()
                fields = text[text.rfind(")") + 2:].split()
                if int(fields[2]) == pgid and fields[0] != "Z":
                    out.append(int(d.name))
    return out


def test_a_bake_child_dies_with_its_sigkilled_parent(tmp_path):
    """A parent runs run_child on a thread of its own (as a Dask worker does on its pool) and is
    SIGKILLed while the bake runs: the bake's whole process group (the supervisor and its bake) is
    gone within a few seconds, not left to finish."""
    manifest = _manifest(tmp_path)
    script = textwrap.dedent(f"""
        import sys, threading, time
        from pathlib import Path
        from cdrf_bake.pipeline import batch as B
        asset = B.with_config(B.load_manifest({str(manifest)!r})[0], Path({str(tmp_path)!r}))
        threading.Thread(target=B.run_child, args=(asset, Path({str(tmp_path)!r})), daemon=True).start()
        time.sleep(120)
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], env=ENV, start_new_session=True)
    try:
        deadline, child = time.monotonic() + 60, None
        while child is None or len(_group(child)) < 2:  # the supervisor and its supervised bake
            assert time.monotonic() < deadline and parent.poll() is None
            kids = [int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit() and
                    _ppid(int(d.name)) == parent.pid]
            child = kids[0] if kids else None
            time.sleep(0.05)
        time.sleep(0.5)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 5
        while _group(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _group(child) == []
        assert not (tmp_path / "out" / "spot").exists()  # it was killed, not left to finish
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(parent.pid, signal.SIGKILL)
        if child is not None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child, signal.SIGKILL)


def _ppid(pid: int) -> int | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(text[text.rfind(")") + 2:].split()[1])


# --- on a cluster ------------------------------------------------------------------------------

class _Client:
    def __init__(self, resources: list[dict | None]):
        self.workers = {f"tcp://127.0.0.1:{i}": {"resources": r} for i, r in enumerate(resources)}

    def scheduler_info(self, n_workers: int = 5):
        assert n_workers == -1  # every worker, not the first five
        return {"workers": self.workers}


def test_one_bake_per_worker_only_when_every_worker_declares_the_resource():
    assert C.bakes_per_worker(_Client([{"cdrf-bake": 1}] * 7)) == "resource"
    assert C.bakes_per_worker(_Client([{"cdrf-bake": 1}] * 6 + [{}])) == "threads"
    assert C.bakes_per_worker(_Client([None, {"GPU": 1}])) == "threads"
    assert C.bakes_per_worker(_Client([])) == "threads"


def test_a_task_shares_its_workers_threads_among_the_bakes_it_may_run(monkeypatch):
    distributed = pytest.importorskip("distributed")

    class Worker:
        class state:
            nthreads = 4
            total_resources = {"cdrf-bake": 2}
    monkeypatch.setattr(distributed, "get_worker", lambda: Worker)
    assert L.task_limits({"resource": True}, "cdrf-bake") == (T.thread_env(2), None)    # 2 bakes at once
    assert L.task_limits({"resource": False}, "cdrf-bake") == (T.thread_env(1), None)   # one per thread
    assert L.task_limits({"threads": 3, "memory": 5 << 30}, "cdrf-bake") == (T.thread_env(3), 5 << 30)


def test_on_a_local_cluster_a_bake_above_its_limit_is_crashed_not_retried(tmp_path):
    """local:1 declares the resource (one bake per worker); the bake killed for its memory is the
    task's result, not a dead worker: crashed, E502, 0 retries."""
    pytest.importorskip("distributed")
    p = subprocess.run([sys.executable, "-m", "cdrf_bake", "batch", str(_manifest(tmp_path)), "--scheduler", "local:1",
                        "--memory-per-bake", "100MiB", "--json"], capture_output=True, text=True, env=ENV, timeout=300)
    assert p.returncode == 1, p.stderr
    summary = json.loads(p.stdout.splitlines()[-1])
    r = summary["assets"][0]
    assert summary["bakes_per_worker"] == "resource" and summary["memory_per_bake"] == 100 * 2**20
    assert r["status"] == "crashed" and r["error_code"] == "E502" and r["retries"] == 0, r
    assert not (tmp_path / "out" / "spot").exists()


def test_the_default_jobs_count_each_bake_at_most_the_memory_limit():
    """Four 10M-face scans (predicted 400 MiB + 1536 B x 1e7 = 14.7 GiB each) with 20 GiB available:
    -j 1 unlimited (16 GiB / 14.7 GiB); with a 4 GiB limit each counts 4 GiB, so -j 4 (16 / 4)."""
    from cdrf_bake.pipeline import jobs as J

    sizes = [(f"scan{i}", 10_000_000, "header") for i in range(4)]
    assert J.choose_jobs(sizes, 4, 20 * 2**30).jobs == 1
    c = J.choose_jobs(sizes, 4, 20 * 2**30, limit=4 * 2**30)
    assert c.jobs == 4 and c.needed_b == 4 * 4 * 2**30 and c.largest[2] == 4 * 2**30
    assert J.choose_jobs(sizes, 4, 20 * 2**30, limit=6 * 2**30).jobs == 2  # floor(16 / 6)

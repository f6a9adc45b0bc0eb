"""OUTDIR is replaced whole or not at all: SIGKILL at every publish step and at random times,
two concurrent runs, the lock, leftovers of killed runs, foreign files kept (cdrf_bake.pipeline.outdir)."""

from __future__ import annotations

import errno
import fcntl
import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

from outdir_helpers import (SMALL, SPOT, bake, classify, consistent, fresh_copy, snapshot, timed_out_waiting,
                            waits_until_released)
from helpers import run

KILL_POINTS = ("after-new_stage", "before-carry_over", "after-sync", "after-renameat2", "after-swap_in")


@pytest.mark.parametrize("point", KILL_POINTS)
def test_sigkill_at_each_publish_step_leaves_the_old_or_the_new_outdir(driver, old_outdir, tmp_path, point):
    out = fresh_copy(old_outdir, tmp_path / "out")
    before = snapshot(out)
    p = bake(driver, out, "skin1", env={"KILL_AT": point})
    assert p.returncode == -signal.SIGKILL, (p.returncode, p.stderr)
    state = classify(out, before)
    expect = "untouched" if point in ("after-new_stage", "before-carry_over", "after-sync") else "complete"
    assert state == expect, (point, state, snapshot(out))
    # the next run cleans what the killed one left beside OUTDIR and completes
    assert bake(driver, out, "skin1").returncode == 0
    assert classify(out, before) == "complete"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.cdrf-lock", "out"]


def test_first_run_killed_leaves_no_outdir(driver, old_outdir, tmp_path):
    out = tmp_path / "new"
    p = bake(driver, out, "skin1", env={"KILL_AT": "after-sync"})
    assert p.returncode == -signal.SIGKILL
    assert not out.exists()
    p = bake(driver, out, "skin1", env={"KILL_AT": "after-renameat2"})
    assert p.returncode == -signal.SIGKILL
    assert consistent(out) is not None  # appeared complete in one step


def test_sigkill_at_random_times(old_outdir, tmp_path):
    """The real program (supervisor and bake child) killed at seeded random moments of a run."""
    exe = [sys.executable, "-m", "cdrf_bake", "bake", str(SPOT), "--material", "skin1", *SMALL]
    out0 = fresh_copy(old_outdir, tmp_path / "probe")
    t0 = time.perf_counter()
    assert subprocess.run(exe + ["-o", str(out0)], capture_output=True).returncode == 0
    duration = time.perf_counter() - t0
    rng = random.Random(7)
    states = []
    for k in range(6):
        out = fresh_copy(old_outdir, tmp_path / f"out{k}")
        before = snapshot(out)
        proc = subprocess.Popen(exe + ["-o", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.05, duration))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        time.sleep(0.3)  # the bake child dies with its supervisor (PR_SET_PDEATHSIG)
        s1 = snapshot(out)
        time.sleep(1.0)
        assert snapshot(out) == s1, "a killed run went on writing OUTDIR"
        states.append(classify(out, before))
    assert "mixed" not in states, states


def test_two_concurrent_runs_never_corrupt_outdir(driver, old_outdir, tmp_path):
    """Jittered writes and steps (0-0.2 s each) so the runs interleave out of step: the lock makes
    them take turns; the second says it waits; OUTDIR ends consistent with one run's manifest."""
    for trial in range(2):
        out = fresh_copy(old_outdir, tmp_path / f"out{trial}")
        runs = [bake(driver, out, mat, "--json", env={"JITTER": "0.2", "JITTER_SEED": f"{trial}{k}"},
                     background=True)
                for k, mat in enumerate(("apple", "cream"))]
        results = [(p.wait(), *p.communicate()) for p in runs]
        assert [r[0] for r in results] == [0, 0], results
        waited = ["waiting" in r[1] for r in results]
        assert any(waited), "one run should have waited for the other"
        m = consistent(out)
        assert m is not None and m["options"]["material"] in ("apple", "cream")
        assert (out / "notes.txt").read_text() == "the user's own file\n"


def test_lock_timeout_and_waiting_message(old_outdir, tmp_path):
    from cdrf_bake.pipeline.outdir import lock_path

    out = fresh_copy(old_outdir, tmp_path / "out")
    fd = os.open(lock_path(out), os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    os.pwrite(fd, b"pid 12345 on testhost\n", 0)
    try:
        p = run("bake", SPOT, "-o", out, *SMALL, "--lock-timeout", "0.5")
        assert p.returncode == 4 and "Traceback" not in p.stderr
        timed_out_waiting(p)
        # the next run waits, says so once, and goes on when the holder lets go
        proc = subprocess.Popen([sys.executable, "-m", "cdrf_bake", "bake", str(SPOT), "-o", str(out), *SMALL],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        waits_until_released(proc, fd)
        fd = None
        assert consistent(out)["options"]["material"] == "marble"
    finally:
        if fd is not None:
            os.close(fd)


def test_swap_fallback_without_renameat2(tmp_path, monkeypatch):
    """Where renameat2 is missing, the two-rename fallback still replaces OUTDIR whole."""
    import cdrf_bake.pipeline.outdir as od

    def missing(*a):
        raise OSError(errno.ENOSYS, "no renameat2")

    monkeypatch.setattr(od, "renameat2", missing)
    out = tmp_path / "out"
    for version in ("one", "two"):
        stage = od.new_stage(out)
        (stage / "a.txt").write_text(version)
        od.swap_in(stage, out)
        assert (out / "a.txt").read_text() == version and not stage.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # the old folder went


def test_renameat2_exchanges_and_refuses(tmp_path):
    import cdrf_bake.pipeline.outdir as od

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("a")
    (b / "x").write_text("b")
    od.renameat2(a, b, od.RENAME_EXCHANGE)
    assert (a / "x").read_text() == "b" and (b / "x").read_text() == "a"
    with pytest.raises(OSError) as e:
        od.renameat2(a, b, od.RENAME_NOREPLACE)
    assert e.value.errno == errno.EEXIST


def test_stale_outputs_go_foreign_files_stay(tmp_path):
    """An output the new bake does not write (a format dropped) leaves OUTDIR; the user's files stay."""
    out = tmp_path / "out"
    p = run("bake", SPOT, "-o", out, *SMALL[:-1], "glb,usda")
    assert p.returncode == 0, p.stderr
    (out / "mine").mkdir()
    (out / "mine" / "keep.txt").write_text("keep")
    p = run("bake", SPOT, "-o", out, *SMALL)
    assert p.returncode == 0, p.stderr
    assert not (out / "spot.usda").exists() and (out / "spot.glb").exists()
    assert (out / "mine" / "keep.txt").read_text() == "keep"
    m = json.loads((out / "manifest.json").read_text())
    assert all((out / o["file"]).exists() for o in m["outputs"].values())

"""Resource limits of a batch's bakes: ``--memory-per-bake`` and ``--threads-per-bake``.

Memory: the batch samples the resident memory of each bake child's whole process tree (the child,
its supervised bake, their isolated workers: the processes descending from it or in its process
group) every ``MEMORY_POLL_S`` from /proc, and a tree above the limit has its process group
SIGKILLed: that asset is ``crashed`` with an E502 error naming the limit and the peak seen, and is
never run again (on a cluster too: the task returns that result).  Summed RSS counts pages that
forked workers share once per process, so it errs high; a spike shorter than a sampling interval
can pass unseen (a hard cap is the job of the machine: cgroups, ``ulimit -v``, the farm's own).
Linux only (/proc); elsewhere the limit is refused up front.

Threads: cdrf_bake.core.threads (the pools read CDRF_BAKE_THREADS); ``worker_threads`` is the
default on a Dask worker.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import time
from pathlib import Path

from cdrf_bake.core.errors import InputError

MEMORY_POLL_S = 0.25    # seconds between samples of a bake's memory
PROC = Path("/proc")
_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9, "gb": 10**9, "t": 10**12,
          "tb": 10**12, "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}
_SIZE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([A-Za-z]*)\s*$")
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def parse_size(text: str, where: str = "--memory-per-bake") -> int:
    """Bytes of ``text``: a number and an optional unit (B, KB/MB/GB/TB = powers of 1000, KiB/MiB/GiB/TiB
    = powers of 1024; case-insensitive): '2GiB' -> 2147483648, '1500MB' -> 1500000000.  InputError (E100)
    for anything else or below 1 MiB."""
    m = _SIZE.match(str(text))
    unit = m[2].lower() if m else ""
    if not m or unit not in _UNITS:
        raise InputError(f"{where} {text!r} is not a size: give a number and a unit, e.g. 2GiB or 1500MB")
    size = int(float(m[1]) * _UNITS[unit])
    if size < 2**20:
        raise InputError(f"{where} {text!r} is below 1 MiB: no bake fits (a bake of a tiny mesh holds ~400 MiB)")
    return size


def check_memory_limit(where: str = "--memory-per-bake") -> None:
    """InputError (E100) where the memory of a process tree cannot be read (no /proc)."""
    if not (PROC / "self" / "stat").exists():
        raise InputError(f"{where} needs /proc (Linux) to read a bake's memory; it is not available here")


def human(size: int) -> str:
    """'1.5 GiB', '812 MiB': a size for messages."""
    return f"{size / 2**30:.2f} GiB" if size >= 2**30 else f"{size / 2**20:.0f} MiB"


def _table() -> dict[int, tuple[int, int, int]]:
    """{pid: (parent pid, process group, resident bytes)} of every process /proc shows."""
    out = {}
    for entry in os.scandir(PROC):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"{entry.path}/stat", "rb") as f:
                text = f.read()
        except OSError:  # gone meanwhile, or not ours to read
            continue
        fields = text[text.rfind(b")") + 2:].split()  # after "pid (comm) ": state ppid pgrp ... rss (field 24)
        try:
            out[int(entry.name)] = (int(fields[1]), int(fields[2]), int(fields[21]) * _PAGE)
        except (IndexError, ValueError):
            continue
    return out


def _children(table: dict[int, tuple[int, int, int]]) -> dict[int, list[int]]:
    """{pid: its children's pids} of a _table()."""
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    return children


def tree_rss(roots: list[int]) -> dict[int, int]:
    """{root: summed resident bytes of the root, its descendants and the processes of its process group}
    for each pid of ``roots`` (one pass over /proc); 0 for a root that is gone."""
    table = _table()
    children = _children(table)
    out = {}
    for root in roots:
        # its group holds orphans of the tree reparented to init; its descendants may have left the group
        seen = {pid for pid, (_, pgrp, _) in table.items() if pgrp == root} | ({root} if root in table else set())
        todo = list(seen)
        while todo:
            for child in children.get(todo.pop(), []):
                if child not in seen:
                    seen.add(child)
                    todo.append(child)
        out[root] = sum(table[pid][2] for pid in seen)
    return out


def tree_pids(root: int) -> list[int]:
    """The pids of ``root``'s descendants (for a SIGKILL of those outside its process group)."""
    children = _children(_table())
    out, todo = [], list(children.get(root, []))
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


class MemoryWatch:
    """Kills the bake children whose process tree holds more than ``limit`` bytes: ``check`` samples
    at most every MEMORY_POLL_S (one pass over /proc for all of them) and marks a killed child's
    ``over`` = (limit, peak seen); each child's ``peak`` is its largest sample."""

    def __init__(self, limit: int):
        self.limit, self._next = int(limit), 0.0

    def check(self, children) -> None:
        """``children``: objects with ``proc`` (a Popen or None), ``over`` and ``peak`` (batch._Child)."""
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + MEMORY_POLL_S
        live = [c for c in children if c.proc is not None and c.over is None and c.proc.poll() is None]
        if not live:
            return
        rss = tree_rss([c.proc.pid for c in live])
        for c in live:
            c.peak = max(c.peak or 0, rss[c.proc.pid])
            if rss[c.proc.pid] > self.limit:
                c.over = (self.limit, rss[c.proc.pid])
                kill_tree(c.proc.pid)


def kill_tree(pid: int) -> None:
    """SIGKILL the process group of ``pid`` (a child started in a session of its own) and every
    descendant of it, also those that left the group."""
    descendants = tree_pids(pid)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pid, signal.SIGKILL)
    for p in descendants:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(p, signal.SIGKILL)


def over_message(limit: int, peak: int) -> str:
    """The error of a bake killed for its memory (its Result's error, without "cdrf-bake: ")."""
    return (f"error[E502]: the bake used {human(peak)} (its process tree's resident memory), above "
            f"--memory-per-bake {human(limit)}: killed, not run again; give it more memory or bake it alone")


def worker_threads(nthreads: int, bakes_at_once: int) -> int:
    """The default --threads-per-bake on a Dask worker of ``nthreads`` threads running at most
    ``bakes_at_once`` bakes at a time: its threads shared among them, at least 1."""
    return max(1, nthreads // max(1, bakes_at_once))


def task_limits(limits: dict | None, resource: str) -> tuple[dict[str, str], int | None]:
    """On a Dask worker, for a bake task's ``limits`` ({"threads", "memory", "resource": the task takes
    one ``resource``}): (the bake child's environment, cdrf_bake.core.threads.thread_env; its memory
    limit in bytes or None).  threads None: the worker's threads / the bakes it may run at once
    (``worker_threads``: its ``resource`` amount when the task takes one, else one per thread).  The
    variables are set even then: a Dask nanny's OMP_NUM_THREADS=1 would otherwise reach the bake."""
    limits = limits or {}
    threads = limits.get("threads")
    if threads is None:
        try:
            from distributed import get_worker

            worker = get_worker()
            nthreads = int(worker.state.nthreads)
            amount = worker.state.total_resources.get(resource) if limits.get("resource") else None
        except (ImportError, ValueError, AttributeError):  # not on a worker (a test calling it directly)
            nthreads, amount = 1, None
        threads = worker_threads(nthreads, int(amount) if amount else nthreads)
    from cdrf_bake.core.threads import thread_env

    return thread_env(threads), limits.get("memory")

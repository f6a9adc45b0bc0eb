"""How many threads a bake's pools use: every pool reads ``threads(default)``.

A lone bake sizes each pool itself (``default``: the CPUs this process may use, ``cpus()``, or a
pool's own fixed count).  ``cdrf-bake batch --threads-per-bake T`` sets ``CDRF_BAKE_THREADS=T`` in
each bake child's environment (``thread_env``), and then every pool of ours uses T threads, and so
do the numeric libraries that read the usual variables: OpenMP, MKL, OpenBLAS (numpy/scipy's BLAS),
numba's and macOS Accelerate.  Three pools size themselves from the machine and read no variable
we set: embree's BVH build (TBB), xatlas's chart pool (std::thread) and OpenUSD's work pool (its
PXR_WORK_THREAD_LIMIT prints a banner on stderr); they are short phases of a bake
(docs/batch-and-cache.md).  No pool's result depends on its thread count: each
writes disjoint rows or pieces cut independently of it, so the outputs are byte-identical for any T.
"""

from __future__ import annotations

import os

THREADS_ENV = "CDRF_BAKE_THREADS"
# the variables the numeric libraries read for their pool sizes (set to T beside THREADS_ENV)
LIBRARY_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS")


def cpus() -> int:
    """The CPUs this process may use (its affinity mask where the platform has one), at least 1."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def threads(default: int) -> int:
    """The threads of a pool whose lone-bake size is ``default``: CDRF_BAKE_THREADS when it is set
    to a positive integer, else ``default`` (at least 1)."""
    given = given_threads()
    return given if given is not None else max(1, int(default))


def given_threads() -> int | None:
    """CDRF_BAKE_THREADS as a positive int, or None when unset or not one (then the pools size themselves)."""
    text = os.environ.get(THREADS_ENV, "").strip()
    return int(text) if text.isdigit() and int(text) > 0 else None


def thread_env(n: int) -> dict[str, str]:
    """The environment variables that make a bake child use ``n`` threads in every pool."""
    return {THREADS_ENV: str(n), **{name: str(n) for name in LIBRARY_ENV}}

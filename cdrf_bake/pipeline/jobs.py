"""How many bakes ``cdrf-bake batch`` runs at once: no more than the cores, and no more than the
free memory holds at the biggest asset's predicted peak, so a batch of big scans does not run the
machine out of memory.

Model: a bake's peak resident memory is ``BASELINE_B + BYTES_PER_FACE * faces`` (faces: the input's
triangles, estimated from its header or bytes without loading it, cdrf_bake.io.mesh_size).  The
default ``-j`` is ``min(cores, floor(MEMORY_SHARE * available / biggest predicted peak))``, at
least 1; available: MemAvailable of /proc/meminfo (the kernel's estimate of what can be allocated
without swapping), read once when the batch starts.  An explicit ``-j`` is obeyed; when its bakes
at once (the ``-j`` largest assets) are predicted to need more than the available memory, one
W200 warning says so.  With ``--memory-per-bake`` (``limit``) a bake counts at most the limit: one
predicted above it is killed there (cdrf_bake.pipeline.limits), so it never holds more.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass

from cdrf_bake.core.errors import warning as _warning

# Peak RSS of a bake of a tiny mesh: the interpreter with numpy, scipy, trimesh, pymeshlab, xatlas,
# embree and the GL context loaded.  Measured: `/usr/bin/time -v cdrf-bake bake` of a 1280-face
# icosphere (--quality draft --texture-size 64, preview on), "Maximum resident set size": 391 MiB
# (2026-12-24, this machine's Python 3.12 venv); rounded up.
BASELINE_B = 400 * 2**20
# The bake's peak RSS per input triangle above the baseline: (peak RSS of a whole bake - BASELINE_B)
# / faces, default preset (bench/bench_bake_e2e.py MESH --units file prints it).  Measured
# 2026-12-24 on the corpus dragon Loop-subdivided: 1.50 KB/face at 1.6M faces (2.8 GB), 1.34 KB/face
# at 9.9M (13.0 GB); the larger, rounded up.
BYTES_PER_FACE = 1536
MEMORY_SHARE = 0.8  # of the available memory the batch plans to use (the rest: page cache, the desktop)
MEMINFO = "/proc/meminfo"


def predicted_peak(faces: int, limit: int | None = None) -> int:
    """Bytes a bake of ``faces`` input triangles is predicted to hold at its peak; at most ``limit``
    (--memory-per-bake: above it the bake is killed), when given."""
    peak = BASELINE_B + BYTES_PER_FACE * max(int(faces), 0)
    return peak if limit is None else min(peak, int(limit))


def available_memory(meminfo: str | os.PathLike | None = None) -> int | None:
    """MemAvailable of ``meminfo`` (default MEMINFO) in bytes, or None where there is no such file
    (not Linux) or field."""
    try:
        with open(meminfo or MEMINFO, encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    value, unit = line.split()[1:3]
                    return int(value) * {"kB": 1024, "mB": 2**20, "B": 1}.get(unit, 1024)
    except (OSError, ValueError, IndexError):
        return None
    return None


@dataclass(frozen=True)
class JobsChoice:
    """The -j of a batch and why: ``as_dict`` is the batch summary's ``jobs_choice``.

    jobs: bakes at once.  given: -j was given (else the default).  limited_by: "cores", "memory",
    "given" or "assets" (fewer assets than slots).  cores: the default's core bound.  available_b:
    the memory available (None: unknown, the cores alone decide).  largest: (name, faces, predicted
    peak bytes, how the faces were counted) of the asset with the biggest predicted peak.
    needed_b: predicted peak of the ``jobs`` largest assets at once.  warning: the W200 text, or "".
    """

    jobs: int
    given: bool
    limited_by: str
    cores: int
    available_b: int | None
    largest: tuple
    needed_b: int
    warning: str = ""

    def as_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        """``jobs: 2 at once (memory: 21.3 GB available, 3 at once would need ...)``: the summary's line."""
        name, faces, peak, how = self.largest
        why = {"given": "-j given", "cores": f"{self.cores} cores", "assets": "one per asset",
               "memory": "memory"}[self.limited_by]
        mem = ("memory unknown" if self.available_b is None else
               f"{_gb(self.available_b)} available, the largest asset {name} ({faces} faces, {how}) "
               f"predicted {_gb(peak)}")
        return f"jobs: {self.jobs} at once ({why}; {mem})"


def _gb(b: int) -> str:
    return f"{b / 2**30:.1f} GB"


def choose_jobs(sizes: list[tuple[str, int, str]], cores: int, available: int | None,
                given: int | None = None, limit: int | None = None) -> JobsChoice:
    """The -j for assets of ``sizes`` (name, faces, how counted), ``cores`` CPUs and ``available``
    bytes (None: unknown); ``given``: the user's -j, obeyed (warned about when predicted too big);
    ``limit``: --memory-per-bake in bytes (each bake counted at most that), or None."""
    peaks = sorted(((predicted_peak(f, limit), name, f, how) for name, f, how in sizes), reverse=True)
    top = peaks[0] if peaks else (predicted_peak(0, limit), "-", 0, "none")
    largest = (top[1], top[2], top[0], top[3])
    slots = max(1, min(cores, len(sizes) or 1))
    by_memory = None if available is None else max(1, math.floor(MEMORY_SHARE * available / top[0]))
    if given is not None:
        jobs, limited = given, "given"
    elif by_memory is not None and by_memory < slots:
        jobs, limited = by_memory, "memory"
    else:
        jobs, limited = slots, "assets" if len(sizes) < cores else "cores"
    needed = sum(p[0] for p in peaks[:jobs]) if peaks else top[0]
    warning = ""
    if given is not None and available is not None and needed > available:
        default = min(by_memory, slots) if by_memory is not None else slots
        warning = _warning("W200", f"-j {given} may run out of memory: its {min(given, len(peaks))} largest bakes "
                           f"at once are predicted to need {_gb(needed)} ({_gb(BASELINE_B)} + "
                           f"{BYTES_PER_FACE / 1024:g} KB per face each), {_gb(available)} is available; the "
                           f"default here would be -j {default}")
    return JobsChoice(jobs, given is not None, limited, cores, available, largest, needed, warning)


def asset_sizes(assets) -> list[tuple[str, int, str]]:
    """(name, estimated faces, how) of each asset (cdrf_bake.pipeline.batch.Asset); an unreadable
    input counts 0 faces (its bake fails on its own)."""
    from cdrf_bake.io.mesh_size import estimate_faces

    out = []
    for a in assets:
        try:
            faces, how = estimate_faces(a.input)
        except OSError:
            faces, how = 0, "unreadable"
        out.append((a.name, faces, how))
    return out

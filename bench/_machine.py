"""The machine line every bench script prints first, and the load average it prints around each measurement.

    from _machine import describe, load
    print(describe())   # CPU model, cores, RAM, Python and the versions of the packages measured
    print(load())       # "load 1.02 0.87 0.55" (os.getloadavg(): 1, 5, 15 min)

The scripts in bench/ run with bench/ first on sys.path, so ``import _machine`` works from a checkout.
"""

from __future__ import annotations

import os
import platform
from importlib import metadata

# distribution names (as pip knows them) of the packages the benchmarks measure or compare against
PACKAGES = ("numpy", "scipy", "trimesh", "rtree", "embreex", "libigl", "mpmath", "moderngl", "xatlas",
            "fast_simplification", "pymeshlab", "numba", "mitsuba")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ram_gib() -> float | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return None


def versions(packages=PACKAGES) -> dict[str, str]:
    """Installed versions of ``packages`` (missing ones left out)."""
    out = {}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def describe(packages=PACKAGES) -> str:
    """One line: CPU model, logical cores, RAM, OS, Python and package versions."""
    ram = _ram_gib()
    pk = ", ".join(f"{k} {v}" for k, v in versions(packages).items())
    return (f"machine: {_cpu_model()}, {os.cpu_count()} cores, "
            f"{f'{ram:.1f} GiB RAM' if ram else 'RAM unknown'}, {platform.system()} {platform.release()}; "
            f"Python {platform.python_version()}; {pk}")


def load() -> str:
    """The 1, 5 and 15 minute load averages (the machine may be shared)."""
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


if __name__ == "__main__":
    print(describe())
    print(load())

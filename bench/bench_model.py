"""Closed-form reflectance() against scipy quadrature of the same integral, measured in one run.

    python bench/bench_model.py [--n 400]

Prints time per evaluation and max abs error of both against mpmath (tests/oracle.py) on n
random (theta, sigma) points, and the ratio (bench_lut.py does the same for whole tables).  The quadrature peer is scipy.integrate.quad of
cos t * N(theta - t; sigma) over [-pi/2, pi/2] with breakpoints at the Gaussian's centre and +-2, +-8 sigma.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy import integrate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe, load  # noqa: E402
from cdrf_bake.model.cdrf import reflectance  # noqa: E402
from oracle import f_line  # noqa: E402


def quad_line(theta: float, sigma: float) -> float:
    if sigma == 0:
        return max(np.cos(theta), 0.0)
    g = lambda t: np.cos(t) * np.exp(-0.5 * ((theta - t) / sigma) ** 2) / (sigma * np.sqrt(2 * np.pi))
    # breakpoints where the Gaussian lives, so quad cannot step over a narrow one
    pts = [p for p in theta + sigma * np.array([-8, -2, 0, 2, 8]) if -np.pi / 2 < p < np.pi / 2]
    return integrate.quad(g, -np.pi / 2, np.pi / 2, points=pts or None, epsabs=1e-13, epsrel=1e-13, limit=200)[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=400)
    n = ap.parse_args().n
    print(describe())
    print(f"[{load()}]", flush=True)
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, np.pi, n)
    sigma = np.concatenate([10 ** rng.uniform(-6, 0, n // 2), rng.uniform(0, 3, n - n // 2)])
    truth = np.array([f_line(t, s) for t, s in zip(theta, sigma)])

    reflectance(theta[:8], sigma[:8])  # warm up the import
    reps = 200
    t0 = time.perf_counter()
    for _ in range(reps):
        ours = reflectance(theta, sigma)
    t_ours = (time.perf_counter() - t0) / (reps * n)

    t0 = time.perf_counter()
    peer = np.array([quad_line(t, s) for t, s in zip(theta, sigma)])
    t_quad = (time.perf_counter() - t0) / n

    big = 1_000_000
    t0 = time.perf_counter()
    reflectance(np.linspace(0, np.pi, big), 0.3)
    t_big = time.perf_counter() - t0

    print(f"points: {n} random (theta in [0, pi], sigma log-uniform 1e-6..1 and uniform 0..3)")
    print(f"{'method':<28}{'us / eval':>12}{'max abs error':>16}")
    print(f"{'closed form (wofz)':<28}{t_ours * 1e6:>12.3f}{np.abs(ours - truth).max():>16.2e}")
    print(f"{'scipy.integrate.quad':<28}{t_quad * 1e6:>12.3f}{np.abs(peer - truth).max():>16.2e}")
    print(f"speed ratio quad / closed form: {t_quad / t_ours:.0f}x")
    print(f"1M evaluations, closed form: {t_big:.3f} s; a 256x256 LUT: {t_big * 65536 / big * 1e3:.1f} ms")
    print(f"[{load()}]")


if __name__ == "__main__":
    main()

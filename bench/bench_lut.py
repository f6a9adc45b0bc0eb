"""Baking the generic LUT with the closed form against building the same table with scipy quadrature, one run.

    python bench/bench_lut.py [--sizes 256x64,512x128] [--sigma-max 3] [--samples 2000] [--check 300] [--repeat 5]

Ours: ``cdrf_bake.model.lut.bake_generic(LutOptions(width, height, sigma_max), measure=False)``, best of
--repeat.  The peer fills the same texels (n.l = -1 + 2 i / (W - 1), sigma = j / (H - 1) sigma_max,
lut.py's axes) with bench_model's ``quad_line`` (scipy.integrate.quad with breakpoints at the
Gaussian), one call per texel; it is timed on --samples random texels of the table and
extrapolated to all W x H.  Both tables are checked against mpmath (tests/oracle.py ``f_line``)
on the first --check of those texels: max abs error of the float64 table values, before any
half/float storage rounding (which is the same for both).  The machine is shared: the load average before
and after each measurement is printed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from _machine import describe, load  # noqa: E402
from bench_model import quad_line  # noqa: E402
from cdrf_bake.model.lut import LutOptions, bake_generic  # noqa: E402
from oracle import f_line  # noqa: E402


def texel_angles(i, j, width, height, v_max):
    """(theta, sigma) in radians held by texel (column i, row j) of a generic table."""
    ndl = -1 + 2 * np.asarray(i) / (width - 1)
    return np.arccos(np.clip(ndl, -1, 1)), np.asarray(j) / (height - 1) * v_max


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="256x64,512x128", help="WxH, comma separated")
    ap.add_argument("--sigma-max", type=float, default=3.0)
    ap.add_argument("--samples", type=int, default=2000, help="texels timed with quad")
    ap.add_argument("--check", type=int, default=300, help="of those, texels checked against mpmath")
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    print(describe())
    print(f"[{load()}]", flush=True)
    bake_generic(LutOptions(width=16, height=16, sigma_max=a.sigma_max), measure=False)  # warm up imports
    rows = []
    for size in a.sizes.split(","):
        w, h = (int(x) for x in size.lower().split("x"))
        opts = LutOptions(width=w, height=h, sigma_max=a.sigma_max)

        print(f"\n{w}x{h}, sigma_max {a.sigma_max}: closed form, best of {a.repeat} [{load()}]", flush=True)
        best, lut = np.inf, None
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            lut = bake_generic(opts, measure=False)
            best = min(best, time.perf_counter() - t0)

        rng = np.random.default_rng(0)
        lin = rng.choice(w * h, min(a.samples, w * h), replace=False)
        j, i = np.divmod(lin, w)
        theta, sigma = texel_angles(i, j, w, h, lut.v_max)
        print(f"  {best * 1e3:.2f} ms; quad on {len(lin)} texels [{load()}]", flush=True)
        t0 = time.perf_counter()
        peer = np.array([quad_line(t, s) for t, s in zip(theta, sigma)])
        t_quad = (time.perf_counter() - t0) / len(lin) * w * h
        k = min(a.check, len(lin))
        print(f"  {t_quad:.2f} s extrapolated; mpmath on {k} of those texels [{load()}]", flush=True)
        truth = np.array([f_line(t, s) for t, s in zip(theta[:k], sigma[:k])])
        err_ours = np.abs(lut.table[j[:k], i[:k], 0] - truth).max()
        err_quad = np.abs(peer[:k] - truth).max()
        rows.append((w, h, best, err_ours, t_quad, err_quad, len(lin), k))
        print(f"  done [{load()}]", flush=True)

    print(f"\n| table | method | s | max abs error vs mpmath ({rows[0][7]} texels) | time quad / closed form |")
    print("|---|---|---|---|---|")
    for w, h, t_ours, e_ours, t_quad, e_quad, n, _ in rows:
        print(f"| {w}×{h} | closed form (`bake_generic`) | {t_ours:.4f} | {e_ours:.1e} | 1 |")
        print(f"| {w}×{h} | `scipy.integrate.quad` per texel (extrapolated from {n}) | {t_quad:.2f} | {e_quad:.1e} "
              f"| {t_quad / t_ours:.0f}× |")
    print(f"[{load()}]")


if __name__ == "__main__":
    main()

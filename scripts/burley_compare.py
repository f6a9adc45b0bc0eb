"""Measurements behind docs/model.md's Burley section (cdrf_bake.model.burley):

1. ``penner``: the CDRF of the Burley marginal (ours) against Penner's ring integral of R itself
   (GPU Pro 2, 2011: D(theta) = int cos(theta + x)+ R(2 r sin(x/2)) dx / int R(2 r sin(x/2)) dx on a
   ring of radius r = 1/kappa), summed with N midpoints as a bake would; and the same two
   pre-integrations for a Gaussian profile, where they should agree.
2. ``fit``: how close one Gaussian per channel, and K Gaussians per channel (non-negative weights, widths
   on a geometric ladder), come to the Burley material table: RMS and max over the table.
3. ``table``: bake time and measured error of the Burley material table beside the d'Eon skin table of
   the same size, in the same run.
4. ``mixture``: the six Gaussians (width / d, weight) whose CDRFs sum to the Burley marginal's f(theta, b),
   b = |kappa| d, least squares over b <= MIXTURE_B_MAX: cdrf_bake.model.burley.GAUSSIANS_PER_D, the form its
   ambient light takes (cdrf_bake.model.ambient_profile); prints them and their error.

    python scripts/burley_compare.py [penner|fit|table|mixture|all] [--d 0.757mm,0.325mm,0.202mm]

The default d is HDRP's built-in skin (SkinDiffusionProfile.asset: scatteringDistance (0.749, 0.322, 0.2)
x multiplier 1.0105, in mm).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cdrf_bake.core.units import parse_lengths
from cdrf_bake.model import lut as L
from cdrf_bake.model.burley import BurleyProfile, reflectance_scaled
from cdrf_bake.model.cdrf import DEON_SKIN, reflectance

HDRP_SKIN_MM = "0.757mm,0.325mm,0.202mm"


def _burley_R(r, d):
    return (np.exp(-r / d) + np.exp(-r / (3 * d))) / (8 * np.pi * d * r)


def _gauss_R(r, s):
    return np.exp(-r * r / (2 * s * s)) / (2 * np.pi * s * s)


def penner(profile_R, length, kappa, theta, n):
    """Penner's ring integral with n midpoints on [-pi, pi] (x = 0 is never a sample)."""
    x = -np.pi + (np.arange(n) + 0.5) * (2 * np.pi / n)
    w = profile_R(np.abs(2.0 / kappa * np.sin(x / 2)), length)
    lobe = np.maximum(np.cos(theta[:, None] + x[None, :]), 0.0)
    return (lobe * w).sum(axis=1) / w.sum()


def run_penner(d: float) -> None:
    theta = np.linspace(0, np.pi, 181)
    lam = np.maximum(np.cos(theta), 0)
    print(f"Burley d = {d * 1e3:g} mm; max |difference| over theta in [0, pi] (circle domain)")
    print("| radius | kappa d | ours - Lambert | Penner N=64 - ours | N=1024 | N=16384 | N=262144 | Penner N=262144 - Lambert |")
    print("|---|---|---|---|---|---|---|---|")
    for radius in (1e-3, 2e-3, 5e-3, 2e-2):
        kappa = 1 / radius
        ours = reflectance_scaled(theta, kappa * d, "circle")
        tables = {n: penner(_burley_R, d, kappa, theta, n) for n in (64, 1024, 16384, 262144)}
        cols = [np.abs(t - ours).max() for t in tables.values()]
        far = np.abs(tables[262144] - lam).max()
        print(f"| {radius * 1e3:g} mm | {kappa * d:.3g} | {np.abs(ours - lam).max():.3g} | "
              + " | ".join(f"{c:.3g}" for c in cols) + f" | {far:.3g} |")
    s = np.sqrt(7) * d
    print(f"\nGaussian sigma = sqrt(7) d = {s * 1e3:.3g} mm: Penner's ring of R against our wrapped Gaussian CDRF")
    print("| radius | sigma kappa | ours - Lambert | Penner N=16384 - ours |")
    print("|---|---|---|---|")
    for radius in (1e-3, 2e-3, 5e-3, 2e-2):
        kappa = 1 / radius
        ours = reflectance(theta, s * kappa, "circle")
        pen = penner(_gauss_R, s, kappa, theta, 16384)
        print(f"| {radius * 1e3:g} mm | {s * kappa:.3g} | {np.abs(ours - lam).max():.3g} | {np.abs(pen - ours).max():.3g} |")


def _table(fn, kappa_max, w=256, h=64):
    theta = np.arccos(np.clip(2 * L.nodes(w) - 1, -1, 1))[None, :]
    kappa = (L.nodes(h) * kappa_max)[:, None]
    return fn(theta, kappa)


def run_fit(d_m, kappa_max: float, domain: str) -> None:
    from scipy.optimize import minimize_scalar, nnls

    model = BurleyProfile("burley", d_m)
    target = _table(lambda t, k: model.reflectance(t, k, domain), kappa_max)
    print(f"Burley d = {', '.join(f'{v * 1e3:g}' for v in d_m)} mm, table |kappa| <= {kappa_max:g} 1/m, "
          f"{domain} domain, 256 x 64 nodes")
    print("| channel | model | sigma / d | RMS | max |")
    print("|---|---|---|---|---|")
    for c, d in enumerate(d_m):
        y = target[..., c]

        def rms(s):
            return np.sqrt(np.mean((_table(lambda t, k: reflectance(t, s * k, domain), kappa_max) - y) ** 2))

        best = minimize_scalar(rms, bounds=(0.05 * d, 10 * d), method="bounded", options={"xatol": 1e-4 * d})
        g = _table(lambda t, k: reflectance(t, best.x * k, domain), kappa_max)
        print(f"| {'RGB'[c]} | 1 Gaussian | {best.x / d:.3f} | {np.sqrt(np.mean((g - y) ** 2)):.2e} | "
              f"{np.abs(g - y).max():.2e} |")
        print(f"| {'RGB'[c]} | 1 Gaussian, sigma = sqrt(7) d | 2.646 | {rms(np.sqrt(7) * d):.2e} | "
              f"{np.abs(_table(lambda t, k: reflectance(t, np.sqrt(7) * d * k, domain), kappa_max) - y).max():.2e} |")
        for k_count in (2, 4, 6):
            widths = d * np.geomspace(0.1, 12, 24)
            cols = np.stack([_table(lambda t, k: reflectance(t, s * k, domain), kappa_max).ravel() for s in widths], 1)
            best_fit = None
            for start in range(0, len(widths) - k_count + 1):  # the best window of k_count neighbouring widths
                sel = np.arange(start, len(widths), max(1, (len(widths) - start) // k_count))[:k_count]
                wts, _ = nnls(cols[:, sel], y.ravel())
                res = cols[:, sel] @ wts - y.ravel()
                r = float(np.sqrt(np.mean(res ** 2)))
                if best_fit is None or r < best_fit[0]:
                    best_fit = (r, float(np.abs(res).max()), widths[sel] / d)
            print(f"| {'RGB'[c]} | {k_count} Gaussians (sigma / d {', '.join(f'{v:.2g}' for v in best_fit[2])}) | "
                  f"| {best_fit[0]:.2e} | {best_fit[1]:.2e} |")


def run_table(d_m, kappa_max: float) -> None:
    model = BurleyProfile("burley", d_m)
    rows = []
    for name, m in (("Burley", model), ("d'Eon skin (6 Gaussians)", DEON_SKIN)):
        for _ in range(2):  # the second run is the one timed (scipy imported)
            exact = L.exact_fn("curvature", kappa_max, "line", m)
            t0 = time.perf_counter()
            table = exact(L.nodes(512), L.nodes(128))
            dt = time.perf_counter() - t0
        err = L.measure_error(table, exact, "half")
        rows.append((name, dt, err))
    print(f"512 x 128 half material tables, |kappa| <= {kappa_max:g} 1/m, line domain")
    print("| model | bake | max error | RMS error |")
    print("|---|---|---|---|")
    for name, dt, err in rows:
        print(f"| {name} | {dt * 1e3:.0f} ms | {err['max_error']:.2e} | {err['rms_error']:.2e} |")


MIXTURE_B_MAX = 3.0  # b = |kappa| d: a 1 mm sphere of d = 3 mm; the fit's error grows slowly beyond
MIXTURE_K = 6


def run_mixture() -> None:
    """Fit MIXTURE_K Gaussians (log widths and softmax weights, Levenberg-Marquardt from a geometric ladder) to
    the Burley f on 91 theta x 36 b nodes; print the constants and the max error up to b = 3 and 10."""
    from scipy.optimize import least_squares

    theta = np.linspace(0.0, np.pi, 91)[:, None]
    b = np.concatenate([np.linspace(0.0, 0.2, 11), np.geomspace(0.2, MIXTURE_B_MAX, 25)])[None, :]
    y = reflectance_scaled(theta, b).ravel()
    k = MIXTURE_K

    def split(q):
        w = np.exp(q[k:] - q[k:].max())
        return np.exp(q[:k]), w / w.sum()

    def res(q):
        s, w = split(q)
        return np.stack([reflectance(theta, si * b).ravel() for si in s], 1) @ w - y

    best = None
    for lo in (0.05, 0.1, 0.2):
        for hi in (4.0, 6.0, 8.0):
            r = least_squares(res, np.r_[np.log(np.geomspace(lo, hi, k)), np.zeros(k)], method="lm", max_nfev=2000)
            if best is None or np.abs(r.fun).max() < np.abs(best.fun).max():
                best = r
    s, w = split(best.x)
    print("GAUSSIANS_PER_D = (" + ", ".join(f"({float(a)!r}, {float(c)!r})" for a, c in zip(s, w)) + ")")
    for top in (MIXTURE_B_MAX, 10.0):
        bb = np.geomspace(1e-3, top, 60)[None, :]
        err = sum(wi * reflectance(theta, si * bb) for si, wi in zip(s, w)) - reflectance_scaled(theta, bb)
        print(f"max |error| over theta, b <= {top:g}: {np.abs(err).max():.2e}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", nargs="?", default="all", choices=("penner", "fit", "table", "mixture", "all"))
    ap.add_argument("--d", default=HDRP_SKIN_MM, help="Burley d per channel with units")
    ap.add_argument("--kappa-max", type=float, default=1000.0, help="1/m (default: radius 1 mm)")
    ap.add_argument("--domain", default="line", choices=("line", "circle"))
    a = ap.parse_args()
    d_m = parse_lengths(a.d, "--d")
    if a.what in ("penner", "all"):
        run_penner(d_m[0])
    if a.what in ("fit", "all"):
        run_fit(d_m, a.kappa_max, a.domain)
    if a.what in ("table", "all"):
        run_table(d_m, a.kappa_max)
    if a.what in ("mixture", "all"):
        run_mixture()


if __name__ == "__main__":
    main()

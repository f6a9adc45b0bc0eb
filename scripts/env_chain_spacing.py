"""How to space the environment chain's levels in sigma: the error of the blend between levels alone.

    .venv/bin/python scripts/env_chain_spacing.py [--domain line] [--levels 31] [--maps studio,sunrise,forest,city]

E(n, sigma) of each map (averaged to 128 x 256) at 300 random normals on 220 values of sigma in
[0, 50] (dense near 0) by the brute-force pixel sum (ambient_reference's kernel table); a cubic
spline in sqrt(sigma) through them stands in for E between; for each candidate spacing the levels'
E is blended linearly in the spacing's own coordinate, as the shader does, and compared with E at
every sigma: max and RMS of the error / the mean over the normals.  docs/model.md quotes the output
(the choice: uniform in log(1 + sigma / 0.2), cdrf_bake.model.ambient_env.KNEE).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))


def dense_e(maps, normals, sigmas, domain):
    """name -> (S, N, C) E at every sigma."""
    from cdrf_bake.model import ambient_reference
    from cdrf_bake.model.sh import equirect_directions

    h, w = maps[0].shape[:2]
    dirs, omega = equirect_directions(h, w)
    ang = np.arccos(np.clip(normals @ dirs.reshape(-1, 3).T, -1, 1))
    lights = [m.reshape(-1, 3) * omega.reshape(-1, 1) for m in maps]
    out = np.zeros((len(maps), len(sigmas), len(normals), 3))
    for i, s in enumerate(sigmas):
        theta, f = ambient_reference.kernel_table(s, domain)
        k = np.interp(ang, theta, f)
        for j, light in enumerate(lights):
            out[j, i] = k @ light
    return out


def blend_error(sigmas, e, nodes, g) -> tuple[float, float]:
    from scipy.interpolate import CubicSpline

    spline = CubicSpline(np.sqrt(sigmas), e, axis=0)
    at_nodes = spline(np.sqrt(nodes))
    x, xn = g(sigmas), g(nodes)
    i = np.clip(np.searchsorted(xn, x, side="right") - 1, 0, len(nodes) - 2)
    t = ((x - xn[i]) / (xn[i + 1] - xn[i]))[:, None, None]
    approx = at_nodes[i] * (1 - t) + at_nodes[i + 1] * t
    r = np.abs(approx - e) / e.mean(axis=1, keepdims=True)
    return float(r.max()), float(np.sqrt((r ** 2).mean()))


def main(argv=None) -> int:
    from cdrf_bake.model import ambient_reference
    from env_chain_error import load, unit_normals

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--domain", default="line", choices=("line", "circle"))
    ap.add_argument("--levels", type=int, default=31)
    ap.add_argument("--maps", default="studio,sunrise,forest,city")
    a = ap.parse_args(argv)
    names = a.maps.split(",")
    maps = [ambient_reference.downsample(load(m), 4) for m in names]
    sigmas = np.concatenate([np.linspace(0, 1, 101) ** 2, np.linspace(1, np.sqrt(50), 120)[1:] ** 2])
    e = dense_e(maps, unit_normals(300, 1), sigmas, a.domain)
    top = 50.0
    spacings = {"sqrt": (np.sqrt, np.square), "cube root": (np.cbrt, lambda x: x ** 3)}
    for c in (0.1, 0.2, 0.5):
        spacings[f"log(1 + s/{c})"] = (lambda s, c=c: np.log1p(s / c), lambda x, c=c: c * np.expm1(x))
    print(f"domain {a.domain}, {a.levels} levels, maps {a.maps} (128 x 256), 300 normals, {len(sigmas)} sigmas")
    for name, (g, inv) in spacings.items():
        nodes = inv(np.linspace(0, g(np.array(top)), a.levels))
        nodes[0], nodes[-1] = 0.0, top
        errs = [blend_error(sigmas, e[j], nodes, g) for j in range(len(names))]
        print(f"{name:16s} max {max(m for m, _ in errs):.4f}  rms {np.sqrt(np.mean([r * r for _, r in errs])):.5f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

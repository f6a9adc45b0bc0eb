"""Can an engine's standard prefiltered chain stand in for the CDRF's?  The best single lobe per sigma.

    .venv/bin/python scripts/env_lobe_fit.py [--maps studio,sunrise,forest,courtyard] [--normals 128]
        [--domain line] [--factor 4] [--l-max 12]

For each sigma the CDRF kernel's zonal coefficients A_l(sigma), l = 0..l_max (cdrf_bake.model.ambient.zonal),
are matched by least squares, s * Ahat_l(p) ~ A_l(sigma) over the lobe parameter p and a free scale s
(the best case: a shader would have to know s(sigma)), by three families of unit-integral lobes:

* ggx: the Karis / UE4 split-sum prefilter with N = V = R, the lobe D(h) (n . l) on n . l > 0 with
  h the half vector (n . h = cos(theta / 2)), alpha = roughness^2, roughness in (0, 1]; at
  roughness 1 it is exactly the clamped cosine (D constant);
* powcos: the clamped power cosine max(cos theta, 0)^p, p in [0.01, 1000] (Phong-style chains);
* vmf: the von Mises-Fisher lobe exp(kappa (cos theta - 1)), kappa in [0, 1000], which alone of the
  three reaches past the terminator;

and, for reference, lambert: the irradiance itself (sigma = 0's kernel) unscaled, i.e. Lambert ambient.
Each lobe's E(n) = s * sum over the map's pixels of L K(angle) domega (the same pixel sum as
ambient_reference.convolve) is compared with the CDRF's ambient_reference.convolve at random normals:
max and RMS of |E_lobe - E| / mean(E) over the maps (averaged down by --factor) and channels.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))
SIGMAS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 20.0, 50.0)


def theta_grid() -> np.ndarray:
    from cdrf_bake.model.ambient_reference import TABLE_NODES

    return np.linspace(0.0, np.pi, TABLE_NODES)


def families(theta: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name -> (parameters (P,), kernels (P, T) on theta, each of unit integral over the sphere)."""
    c = np.cos(theta)
    upper = (c > 0)[None, :]
    rough = np.linspace(0.02, 1.0, 197)
    alpha2 = (rough ** 4)[:, None]
    nh = np.cos(theta / 2)[None, :]
    ggx = np.where(upper, alpha2 / (np.pi * (nh * nh * (alpha2 - 1) + 1) ** 2) * c[None, :], 0.0)
    p = np.geomspace(0.01, 1000, 241)[:, None]
    powcos = np.where(upper, np.clip(c, 0, None)[None, :] ** p, 0.0)
    kappa = np.concatenate([[0.0], np.geomspace(0.01, 1000, 240)])[:, None]
    vmf = np.exp(kappa * (c[None, :] - 1))
    out = {"ggx": (rough, ggx), "powcos": (p[:, 0], powcos), "vmf": (kappa[:, 0], vmf)}
    return {k: (par, ker / _integral(theta, ker)[:, None]) for k, (par, ker) in out.items()}


def _integral(theta: np.ndarray, k: np.ndarray, weight=None) -> np.ndarray:
    """2 pi int k w sin theta dtheta by the trapezoid rule on theta (TABLE_NODES nodes)."""
    w = np.sin(theta) if weight is None else np.sin(theta) * weight
    return 2 * np.pi * np.trapezoid(k * w[None, :], theta, axis=1)


def zonal_of(theta: np.ndarray, kernels: np.ndarray, l_max: int) -> np.ndarray:
    """(P, l_max + 1) zonal coefficients of tabulated kernels."""
    from numpy.polynomial.legendre import legval

    c = np.cos(theta)
    return np.stack([_integral(theta, kernels, legval(c, np.eye(l + 1)[l])) for l in range(l_max + 1)], axis=1)


def best_fit(target: np.ndarray, zhat: np.ndarray) -> tuple[int, float, float]:
    """(index, scale, residual): least squares of s zhat[i] ~ target over i and s."""
    s = zhat @ target / np.einsum("pl,pl->p", zhat, zhat)
    res = np.linalg.norm(zhat * s[:, None] - target[None, :], axis=1)
    i = int(np.argmin(res))
    return i, float(s[i]), float(res[i] / np.linalg.norm(target))


def pixel_sum(image, normals, theta, kernel) -> np.ndarray:
    """sum over pixels of L(omega) K(angle(n, omega)) domega: (N, C) (ambient_reference.convolve's sum)."""
    from cdrf_bake.model.sh import equirect_directions

    h, w, c = image.shape
    dirs, omega = equirect_directions(h, w)
    ang = np.arccos(np.clip(normals @ dirs.reshape(-1, 3).T, -1, 1))
    return np.interp(ang, theta, kernel) @ (image.reshape(-1, c) * omega.reshape(-1, 1))


def main(argv=None) -> int:
    from cdrf_bake.model import ambient_reference
    from cdrf_bake.model.ambient import zonal
    from env_chain_error import load, relative_errors, unit_normals

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", default="studio,sunrise,forest,courtyard")
    ap.add_argument("--normals", type=int, default=128)
    ap.add_argument("--domain", default="line", choices=("line", "circle"))
    ap.add_argument("--factor", type=int, default=4)
    ap.add_argument("--l-max", type=int, default=12)
    a = ap.parse_args(argv)
    theta = theta_grid()
    fam = families(theta)
    zh = {k: zonal_of(theta, ker, a.l_max) for k, (_, ker) in fam.items()}
    maps = [ambient_reference.downsample(load(m), a.factor) for m in a.maps.split(",")]
    normals = unit_normals(a.normals, 3)
    lambert = [pixel_sum(m, normals, theta, np.clip(np.cos(theta), 0, None)) for m in maps]
    print(f"domain {a.domain}; maps {a.maps} averaged by {a.factor}; {a.normals} normals; fit on l = 0..{a.l_max}")
    print("sigma | family: parameter, scale, zonal residual, max / rms error over the maps")
    for sigma in SIGMAS:
        target = zonal(a.l_max, sigma, a.domain)
        refs = [ambient_reference.convolve(m, normals, sigma, a.domain) for m in maps]
        cells = []
        for name, (params, kernels) in fam.items():
            i, s, res = best_fit(target, zh[name])
            e = np.stack([relative_errors(r, s * pixel_sum(m, normals, theta, kernels[i])) for m, r in zip(maps, refs)])
            cells.append(f"{name} {params[i]:.3g} x{s:.3f} res {res:.3f}: {e.max():.3f} / {np.sqrt((e ** 2).mean()):.3f}")
        e = np.stack([relative_errors(r, lam) for r, lam in zip(refs, lambert)])
        cells.append(f"lambert: {e.max():.3f} / {np.sqrt((e ** 2).mean()):.3f}")
        print(f"{sigma:5.2f} | " + " | ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

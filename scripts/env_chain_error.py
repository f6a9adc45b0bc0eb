"""The stated error of the CDRF environment chain, measured on real HDR environments.

    .venv/bin/python scripts/env_chain_error.py [--maps studio,sunrise,...] [--normals 256]
        [--domain line] [--height 32] [--levels 32] [--reference-factor 1] [--per-sigma]

Builds cdrf_bake.model.ambient_env's chain of each map (default: Blender's CC0 studio lights, used
for measurement only) and compares its lookup (ambient_env.sample, the shader's mirror) with the
brute-force ambient_reference.convolve of the map at full resolution (--reference-factor 1), at
random unit normals and sigma in [0, SIGMA_MAX] (fixed values from 0 up, plus random ones), and past
it (the tail).  Error = |lookup - reference| / the mean of the reference over the normals, per sigma
and channel; it prints the max and RMS per map and over all.  docs/model.md quotes the output.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
STUDIO = ROOT / ".tools/blender/lib/python3.11/site-packages/bpy/5.0/datafiles/studiolights/world"
MAPS = ("studio", "sunrise", "sunset", "forest", "courtyard", "city", "interior", "night")
FIXED_SIGMAS = (0.0, 0.003, 0.01, 0.03, 0.07, 0.15, 0.3, 0.6, 1.0, 1.4, 2.0, 3.0, 5.0, 10.0, 25.0, 50.0)
TAIL_SIGMAS = (60.0, 100.0, 1000.0)


def load(name: str) -> np.ndarray:
    from cdrf_bake.io.exr import read_exr

    channels, _ = read_exr(STUDIO / f"{name}.exr")
    # the files hold a few slightly negative pixels (compression; at most 2.5e-7 of the flux): clamped
    return np.maximum(np.stack([channels[c] for c in "RGB"], axis=-1).astype(np.float64), 0.0)


def unit_normals(n: int, seed: int) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def relative_errors(reference: np.ndarray, approx: np.ndarray) -> np.ndarray:
    """|approx - reference| / mean over the normals, per channel: (N, C)."""
    return np.abs(approx - reference) / reference.mean(axis=0, keepdims=True)


def measure_map(image, chain, normals, sigmas, domain: str, factor: int) -> dict[float, np.ndarray]:
    from cdrf_bake.model import ambient_env, ambient_reference

    ref_img = ambient_reference.downsample(image, factor) if factor > 1 else image
    out = {}
    for s in sigmas:
        ref = ambient_reference.convolve(ref_img, normals, s, domain)
        out[float(s)] = relative_errors(ref, ambient_env.sample(chain, normals, s))
    return out


def main(argv=None) -> int:
    from cdrf_bake.model import ambient_env

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", default=",".join(MAPS))
    ap.add_argument("--normals", type=int, default=256)
    ap.add_argument("--random-sigmas", type=int, default=8)
    ap.add_argument("--domain", default="line", choices=("line", "circle"))
    ap.add_argument("--height", type=int, default=ambient_env.LEVEL_HEIGHT)
    ap.add_argument("--levels", type=int, default=ambient_env.LEVELS)
    ap.add_argument("--source-height", type=int, default=ambient_env.SOURCE_HEIGHT)
    ap.add_argument("--reference-factor", type=int, default=1, help="downsample the reference map (1: full)")
    ap.add_argument("--per-sigma", action="store_true")
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args(argv)
    opts = ambient_env.EnvChainOptions(levels=a.levels, height=a.height, domain=a.domain,
                                       source_height=a.source_height)
    rng = np.random.default_rng(a.seed)
    sigmas = sorted(FIXED_SIGMAS + tuple(np.round(ambient_env.SIGMA_MAX * rng.random(a.random_sigmas) ** 2, 4)))
    normals = unit_normals(a.normals, a.seed)
    print(f"domain {a.domain}, {a.levels} levels of {a.height} x {2 * a.height}, source <= {a.source_height} rows, "
          f"{a.normals} normals, sigma {sigmas}, reference factor {a.reference_factor}")
    inside, tails = [], []
    for name in a.maps.split(","):
        image = load(name)
        t = time.perf_counter()
        chain = ambient_env.build_chain(image, opts)
        built = time.perf_counter() - t
        errs = measure_map(image, chain, normals, sigmas + list(TAIL_SIGMAS), a.domain, a.reference_factor)
        e_in = np.stack([errs[s] for s in sigmas])
        e_tail = np.stack([errs[s] for s in TAIL_SIGMAS])
        inside.append(e_in)
        tails.append(e_tail)
        worst = sigmas[int(np.argmax(e_in.max(axis=(1, 2))))]
        print(f"{name:10s} build {built:5.1f} s  max {e_in.max():.4f} (sigma {worst})  rms {np.sqrt((e_in ** 2).mean()):.5f}"
              f"  tail max {e_tail.max():.4f}")
        if a.per_sigma:
            for s in sigmas + list(TAIL_SIGMAS):
                print(f"    sigma {s:8.4f}: max {errs[s].max():.4f} rms {np.sqrt((errs[s] ** 2).mean()):.5f}")
    e = np.stack(inside)
    print(f"ALL sigma in [0, {ambient_env.SIGMA_MAX:g}]: max {e.max():.4f}  rms {np.sqrt((e ** 2).mean()):.5f}; "
          f"tail {TAIL_SIGMAS}: max {np.stack(tails).max():.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

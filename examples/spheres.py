"""Lambert (top row) above CDRF (bottom row) on spheres of radius 1, 2, 4, 8 and 16 mm.

    python examples/spheres.py -o spheres.png [--tile 128]

Bakes the generic LUT, renders each sphere with the generated GLSL snippet on
the headless GL reference renderer (cdrf_bake.render.reference), light from the side,
and writes a PNG of 5 x 2 tiles (tile x tile pixels each) tonemapped with
gamma 2.2.  Every sphere fills its tile the same way (orthographic, framed to
its radius), so only the curvature differs: light wraps past the terminator on
the small spheres and the large ones approach Lambert.
"""

from __future__ import annotations

import argparse

import numpy as np

from cdrf_bake.model.shaders import ShaderOptions, generate
from cdrf_bake.model.lut import LutOptions, bake_generic
from cdrf_bake.render.reference import render_sphere

RADII_MM = (1.0, 2.0, 4.0, 8.0, 16.0)
# Marble-like material length: 2 mm (sigma0 of the CDRF, metres).  A plausible
# value for white marble, whose diffusion mean free path is a few millimetres.
SIGMA0_M = 2.0e-3
LIGHT = (1.0, 0.0, 0.3)  # towards the light: from the right, slightly in front
BACKGROUND = 0.02  # linear grey behind the spheres


def tonemap(f: np.ndarray) -> np.ndarray:
    """Linear radiance to 8-bit sRGB-ish (gamma 2.2)."""
    return np.round(255 * np.clip(f, 0, 1) ** (1 / 2.2)).astype(np.uint8)


def render(tile: int) -> np.ndarray:
    """(2 tile, 5 tile) uint8 image, row 0 at the top."""
    lut = bake_generic(LutOptions())
    snippet = generate(ShaderOptions("glsl"), (lut,))
    rows = []
    for func in ("lambert", "eval"):
        tiles = []
        for r_mm in RADII_MM:
            s = render_sphere(snippet, lut, r_mm * 1e-3, SIGMA0_M, LIGHT, (tile, tile), func=func)
            tiles.append(np.where(s.mask, s.image, BACKGROUND)[::-1])  # GL row 0 is the bottom
        rows.append(np.concatenate(tiles, axis=1))
    return tonemap(np.concatenate(rows, axis=0))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default="spheres.png", help="PNG to write (default spheres.png)")
    ap.add_argument("--tile", type=int, default=128, help="pixels per sphere tile (default 128)")
    args = ap.parse_args(argv)
    from PIL import Image

    Image.fromarray(render(args.tile)).save(args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()

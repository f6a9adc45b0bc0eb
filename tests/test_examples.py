"""examples/spheres.py runs and shows light wrapping past the terminator on the small spheres."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "spheres.py"
TILE = 96
RADII = 5


def test_spheres_example(tmp_path):
    from PIL import Image

    out = tmp_path / "spheres.png"
    proc = subprocess.run([sys.executable, str(EXAMPLE), "-o", str(out), "--tile", str(TILE)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    img = np.asarray(Image.open(out).convert("L"), dtype=float)
    assert img.shape == (2 * TILE, RADII * TILE)
    # Past the terminator: the horizontal line through each sphere's centre at
    # x = -0.8 r .. -0.4 r (the light comes from +x, slightly in front; n.l < 0
    # there).  The image spans 1.1 r either side of the centre in each tile.
    xs = np.arange(TILE)
    x_r = ((xs + 0.5) / TILE * 2 - 1) * 1.1
    cols = (x_r >= -0.8) & (x_r <= -0.4)
    centre = TILE // 2

    def dark_side(row: int, k: int) -> float:
        return float(img[row * TILE + centre, k * TILE + xs[cols]].mean())

    lambert = [dark_side(0, k) for k in range(RADII)]
    cdrf = [dark_side(1, k) for k in range(RADII)]
    assert max(lambert) <= 1.0  # Lambert is black past the terminator
    assert cdrf[0] > 100 and cdrf[1] > 80  # 1 and 2 mm: f ~ 0.2 there, ~120 after gamma 2.2
    assert all(a > b for a, b in zip(cdrf, cdrf[1:]))  # wrap shrinks as the radius grows
    # the lit side agrees with Lambert on the largest sphere (sigma = 0.125)
    lit = ((x_r >= 0.3) & (x_r <= 0.6))
    big = [float(img[row * TILE + centre, 4 * TILE + xs[lit]].mean()) for row in (0, 1)]
    assert abs(big[0] - big[1]) < 10

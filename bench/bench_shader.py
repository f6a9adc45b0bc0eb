"""LUT fetch against the texture-free analytic shader: time per frame and error, same run.

    python bench/bench_shader.py [--size 2048]

Renders a size x size grid of (n.l, sigma in [0, 3]) with cdrf_eval (one bilinear fetch of a
512 x 128 half LUT) and with cdrf_analytic on the headless GL driver (Mesa llvmpipe here, so
the numbers are CPU rasterizer numbers; on a GPU both are far faster and the fetch is usually
cheaper still), and prints the median of 5 frames and the max abs error against reflectance().
A frame here includes building the program, uploading the LUT and reading back the float
framebuffer, the same for both, so the ratio understates the difference in shading cost.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import describe, load  # noqa: E402
from cdrf_bake.core.gl import gl_context  # noqa: E402
from cdrf_bake.render import reference  # noqa: E402
from cdrf_bake.model.shaders import ShaderOptions, generate  # noqa: E402
from cdrf_bake.model.lut import LutOptions, bake_generic  # noqa: E402
from cdrf_bake.model.cdrf import reflectance  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=2048)
    n = ap.parse_args().size
    print(describe())
    print(f"[{load()}]", flush=True)
    lut = bake_generic(LutOptions(), measure=False)
    snippet = generate(ShaderOptions("glsl"), (lut,))
    ctx = gl_context()
    print(f"renderer: {ctx.info['GL_RENDERER']}; grid {n}x{n}; LUT {lut.width}x{lut.height} {lut.precision}")
    print(f"{'shader':<16}{'ms / frame':>12}{'max abs error':>16}")
    times = {}
    for func in ("eval", "analytic"):
        frames = []
        for _ in range(5):
            t0 = time.perf_counter()
            g = reference.render_grid(snippet, lut, func, (n, n), v_max=3.0)
            frames.append(time.perf_counter() - t0)
        exact = reflectance(np.arccos(g.n_dot_l)[None, :], g.v[:, None])
        times[func] = float(np.median(frames))
        print(f"{'cdrf_' + func:<16}{times[func] * 1e3:>12.1f}{np.abs(g.image - exact).max():>16.2e}")
    print(f"analytic / LUT time ratio: {times['analytic'] / times['eval']:.2f}")
    print(f"[{load()}]")


if __name__ == "__main__":
    main()

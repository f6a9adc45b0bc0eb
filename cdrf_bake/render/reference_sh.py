"""SH harness: the snippet's ``cdrf_ambient_sh*`` and ``cdrf_sh_bands`` rendered on a real GL driver.

The GPU tests (tests/test_ambient_gpu.py) compare every pixel with the exact
:func:`cdrf_bake.model.ambient.shade_sh` and :func:`cdrf_bake.model.ambient.zonal`.  Sources:
``shaders/reference_sh.frag`` and ``shaders/reference_sh.hlsl`` (HLSL through SPIR-V, as
:func:`cdrf_bake.render.reference.hlsl_to_glsl`); drawing and readback are those of
:mod:`cdrf_bake.render.reference` (one fullscreen triangle, RGBA32F, row 0 at the bottom).

Conventions
-----------
* A unit sphere seen orthographically; the image spans ``[-SPHERE_MARGIN, SPHERE_MARGIN]`` on both
  axes (x right, y up), pixel (x, y) at ``p = ((x + 0.5) / W * 2 - 1) * margin`` (and y alike).
  ``view = 1``: the front, normal ``(p, +sqrt(1 - |p|^2))``; ``view = -1``: the back (z <= 0), so two
  renders cover every normal.  :func:`sphere_normals` is the same geometry in float64.
* ``sigma_map``: (H, W, 3) per-pixel, per-channel sigma (radians), read exactly (RGBA32F,
  texelFetch / Load): any pattern of sigmas, e.g. 0, tiny, 1 and 30 side by side.
* ``coeffs``: (K, 3) RGB radiance coefficients, K <= 16 (missing bands are 0), order and signs of
  :mod:`cdrf_bake.model.sh`, printed into the shader as float32-exact literals.
* Output: E in rgb and coverage in a; ``func="bands"`` writes ``cdrf_sh_bands(sigma_map[..., 0])``
  at every pixel instead.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.analytic import literal
from cdrf_bake.render.gl_helpers import shader_text
from cdrf_bake.render.reference import _draw, combined_samplers, hlsl_to_glsl

#: func -> (the shader's SH_ token, coefficients it reads)
SH_FUNCS = {"sh1": ("SH1", 4), "sh2": ("SH2", 9), "sh3": ("SH3", 16), "bands": ("BANDS", 0)}
SPHERE_MARGIN = 1.05  # image half-extent in sphere radii


class ShRender(NamedTuple):
    """image: (H, W, 4) float32 (E in rgb or the four bands); mask: (H, W) bool coverage;
    normals: (H, W, 3) float64 unit normals on covered pixels, NaN elsewhere."""

    image: np.ndarray
    mask: np.ndarray
    normals: np.ndarray


def sphere_normals(size: tuple[int, int], view: float = 1.0, covered: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) float64 normal at each pixel centre; NaN off the sphere except on ``covered``
    pixels (the GPU's mask), which get the nearest rim normal when float32 put them inside."""
    w, h = size
    x = ((np.arange(w) + 0.5) / w * 2 - 1) * SPHERE_MARGIN
    y = ((np.arange(h) + 0.5) / h * 2 - 1) * SPHERE_MARGIN
    x, y = np.broadcast_arrays(x[None, :], y[:, None])
    rho2 = x * x + y * y
    n = np.stack([x, y, view * np.sqrt(np.clip(1 - rho2, 0, None))], axis=-1)
    n /= np.maximum(np.sqrt(rho2), 1)[..., None]
    inside = rho2 <= 1 if covered is None else covered
    return np.where(inside[..., None], n, np.nan)


def _vec3_list(coeffs: np.ndarray, lang: str) -> str:
    ctor = "vec3" if lang == "glsl" else "float3"
    return ", ".join(f"{ctor}(" + ", ".join(literal(float(v)) for v in row) + ")" for row in coeffs)


def render_sh(snippet: str, func: str, coeffs, sigma_map, view: float = 1.0, lang: str = "glsl") -> ShRender:
    """Evaluate ``func`` of the ``lang`` snippet at every pixel (see the module docstring).

    func: "sh1", "sh2", "sh3" (cdrf_ambient_sh1 / sh / sh3 on the sphere) or "bands" (cdrf_sh_bands).
    coeffs: (K, 3), K in 1..16; sigma_map: (H, W, 3) radians, >= 0 (inf allowed: the tails).
    """
    if func not in SH_FUNCS:
        raise InputError(f"func must be one of {', '.join(SH_FUNCS)} (got {func!r})")
    if lang not in ("glsl", "hlsl"):
        raise InputError(f"lang must be glsl or hlsl (got {lang!r})")
    if view not in (1.0, -1.0):
        raise InputError(f"view must be 1 (front) or -1 (back) (got {view!r})")
    c = np.asarray(coeffs, np.float64)
    if c.ndim != 2 or c.shape[1] != 3 or not 1 <= c.shape[0] <= 16 or not np.all(np.isfinite(c)):
        raise InputError(f"coeffs must be (K <= 16, 3) and finite (got {c.shape})")
    full = np.zeros((16, 3))
    full[: c.shape[0]] = c
    sig = np.ascontiguousarray(np.asarray(sigma_map, np.float32))
    if sig.ndim != 3 or sig.shape[2] != 3 or np.any(np.isnan(sig)) or np.any(sig < 0):
        raise InputError(f"sigma_map must be (H, W, 3), >= 0 and not NaN (got {sig.shape})")
    h, w = sig.shape[:2]
    fields = dict(func=SH_FUNCS[func][0], coeffs=_vec3_list(full, lang), snippet=snippet, w=literal(w),
                  h=literal(h), margin=literal(SPHERE_MARGIN), view=literal(view))
    if lang == "glsl":
        source = shader_text("reference_sh.frag", **fields)
        units = {"sigma_map": 1}
    else:
        source = hlsl_to_glsl(shader_text("reference_sh.hlsl", **fields))
        units = dict.fromkeys(combined_samplers(source), 1)  # spirv-cross names it after the texture
    rgba = np.concatenate([sig, np.zeros((h, w, 1), np.float32)], axis=-1)

    def inputs(ctx):
        return {1: ctx.texture((w, h), 4, np.ascontiguousarray(rgba).tobytes(), dtype="f4", alignment=1)}

    out = _draw(source, (w, h), None, [], extra=(inputs, units))
    if func == "bands":
        return ShRender(out, np.ones((h, w), bool), np.full((h, w, 3), np.nan))
    mask = out[..., 3] > 0.5
    return ShRender(out, mask, sphere_normals((w, h), view, mask))

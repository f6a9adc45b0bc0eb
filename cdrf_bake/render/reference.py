"""Shader test harness: the generated snippets rendered on a real GL driver (moderngl, headless EGL).

It exists so that the shader text, not just its Python model, is tested: every
render here is compared by the tests with :func:`cdrf_bake.model.cdrf.reflectance`
(tests/test_gpu.py, bench/bench_shader.py, examples/spheres.py).  The product
preview of a baked asset is :mod:`cdrf_bake.render.preview`; both share
:mod:`cdrf_bake.render.gl_helpers`.  The GLSL and HLSL sources are files in
``shaders/``: ``fullscreen.vert``, ``reference_grid.frag``, ``reference_grid.hlsl``
and ``reference_sphere.frag``.

Conventions
-----------
* One fullscreen triangle (no vertex buffer) drawn into an RGBA32F framebuffer,
  read back exactly as float32.  Image row 0 of every returned array is the
  framebuffer's bottom row, ``gl_FragCoord.y = 0.5``; pixel centres sit at
  ``(x + 0.5, y + 0.5)``.
* Grid (:func:`render_grid`): pixel (x, y) of a W x H grid evaluates
  ``n_dot_l = -1 + 2 (x + 0.5) / W`` and ``v = v_max (y + 0.5) / H``, where v is
  sigma (radians; ``func="eval"`` or ``"analytic"``) or |curvature| (1/m;
  ``func="profile"``).  :func:`grid_coords` gives the same values in float64.
* Sphere (:func:`render_sphere`): orthographic camera looking down -z at a
  sphere of radius r centred at the origin; the image spans ``[-1.1 r, 1.1 r]``
  on both axes, x to the right and y up.  Each fragment intersects its ray
  with the sphere (the stable form ``disc = r^2 - |o - (o.d) d|^2``), takes the
  analytic normal and a directional light ``l`` (towards the light), and
  writes linear ``f`` (no tonemap) with the coverage in the second channel.
  ``sigma = sigma0 / r`` is computed in the shader from uniforms.  The same
  pixel geometry in float64 gives ``theta`` for the comparison.
* LUTs: uploaded by :func:`cdrf_bake.render.gl_helpers.lut_texture` (row 0 is
  texture row 0, LINEAR, clamp-to-edge, no mipmaps).
* Glue (:func:`render_glue`): pixel (x, y) reads its own inputs with texelFetch
  (HLSL ``Load``): ``texel[y, x]`` uploaded as a 16-bit normalised RGBA texture (the
  curvature PNG's own storage: the shader sees ``png / 65535``) and ``params[y, x]``
  (RGBA32F: channel_scale in rgb, n_dot_l in a); the per-asset png_scale,
  png_offset and sigma0_m are literals of the shader.  Output: the function's vec3.
* HLSL (:func:`hlsl_to_glsl`): a complete pixel shader is compiled with
  glslangValidator to SPIR-V and cross-compiled with spirv-cross to GLSL 330;
  the combined samplers spirv-cross creates are found by name and bound to the
  LUT.  SV_Position arrives with GL's lower-left origin, so an HLSL grid's rows
  match the GLSL grid's.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError, ShaderError
from cdrf_bake.core.gl import gl_context
from cdrf_bake.model.analytic import literal
from cdrf_bake.model.lut import Lut
from cdrf_bake.render.gl_helpers import lut_texture, program, read_rgba32f, set_uniforms, shader_text


FUNCS = ("eval", "analytic", "profile", "transmission")
GLUE_FUNCS = ("png", "channel", "sigma", "shade", "profile")
SPHERE_FUNCS = ("eval", "analytic", "lambert")
SPHERE_MARGIN = 1.1  # image half-extent in sphere radii


class GridRender(NamedTuple):
    """image: (H, W) float32, or (H, W, 3) for func="profile"/"transmission"; n_dot_l: (W,), v: (H,) float64."""

    image: np.ndarray
    n_dot_l: np.ndarray
    v: np.ndarray


class SphereRender(NamedTuple):
    """image: (H, W) float32 linear f; mask: (H, W) bool coverage; theta: (H, W) float64 (NaN off the sphere)."""

    image: np.ndarray
    mask: np.ndarray
    theta: np.ndarray
    sigma: float


def grid_coords(v_max: float, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(n_dot_l (W,), v (H,)) at the pixel centres of a W x H grid, float64."""
    w, h = size
    return -1.0 + 2.0 * (np.arange(w) + 0.5) / w, v_max * (np.arange(h) + 0.5) / h


def render_grid(snippet: str, lut: Lut | None, func: str = "eval", size: tuple[int, int] = (512, 256),
                lang: str = "glsl", v_max: float | None = None) -> GridRender:
    """Evaluate ``func`` of the ``lang`` snippet at every pixel of a grid (see the module docstring).

    func: "eval" (cdrf_eval on a generic LUT), "analytic" (cdrf_analytic, no
    LUT needed), "profile" (cdrf_eval_profile on a material LUT) or "transmission"
    (cdrf_transmission at thickness v with the snippet's CDRF_TRANSMISSION_* values, no LUT).
    v_max: top of the v axis; defaults to ``lut.v_max``.
    """
    if func not in FUNCS:
        raise InputError(f"func must be one of {', '.join(FUNCS)} (got {func!r})")
    if lang not in ("glsl", "hlsl"):
        raise InputError(f"lang must be glsl or hlsl (got {lang!r})")
    textured = func not in ("analytic", "transmission")
    if textured and lut is None:
        raise InputError(f"func={func!r} needs a LUT")
    if lut is None and v_max is None:
        raise InputError(f"func={func!r} without a LUT needs v_max")
    v_max = float(lut.v_max if v_max is None else v_max)
    w, h = size
    fields = dict(func=func.upper(), snippet=snippet, w=literal(w), h=literal(h), v_max=literal(v_max))
    if lang == "glsl":
        source = shader_text("reference_grid.frag", **fields)
        samplers = ["lut"] if textured else []
    else:
        source = hlsl_to_glsl(shader_text("reference_grid.hlsl", **fields))
        samplers = combined_samplers(source)
    out = _draw(source, size, lut if textured else None, samplers)
    image = out[..., :3] if func in ("profile", "transmission") else out[..., 0]
    return GridRender(image, *grid_coords(v_max, size))


def render_glue(snippet: str, func: str, png: np.ndarray, params: np.ndarray, png_scale, png_offset,
                sigma0_m, lut: Lut | None = None, lang: str = "glsl") -> np.ndarray:
    """Evaluate one glue function of the ``lang`` snippet per pixel (see the module docstring).

    func: "png" (cdrf_png_curvature), "channel" (cdrf_channel_curvature of texel.rgb),
    "sigma" (cdrf_sigma of texel.rgb), "shade" (cdrf_shade_png; needs the generic ``lut``) or "profile"
    (cdrf_shade_profile_png; needs a material model's table as ``lut``, and a snippet that has it).
    png: (H, W, 4) uint16, the curvature PNG's texels; params: (H, W, 4) float, channel_scale
    (rgb) and n_dot_l (a); png_scale, png_offset, sigma0_m: 3 floats each.
    Returns (H, W, 3) float32, row y = params row y.
    """
    if func not in GLUE_FUNCS:
        raise InputError(f"func must be one of {', '.join(GLUE_FUNCS)} (got {func!r})")
    if lang not in ("glsl", "hlsl"):
        raise InputError(f"lang must be glsl or hlsl (got {lang!r})")
    if func in ("shade", "profile") and lut is None:
        raise InputError(f"func={func!r} needs a LUT")
    png, params = np.asarray(png), np.asarray(params, np.float32)
    if png.dtype != np.uint16 or png.ndim != 3 or png.shape[2] != 4 or params.shape != png.shape:
        raise InputError(f"png must be (H, W, 4) uint16 and params of the same shape (got {png.dtype} "
                         f"{png.shape}, {params.shape})")
    vec = lambda v: ", ".join(literal(float(x)) for x in v)  # noqa: E731
    fields = dict(func=func.upper(), snippet=snippet, png_scale=vec(png_scale), png_offset=vec(png_offset),
                  sigma_zero=vec(sigma0_m))
    if lang == "glsl":
        source = shader_text("reference_glue.frag", **fields)
        units = {"texel": 1, "params": 2, "lut": 0}
    else:
        source = hlsl_to_glsl(shader_text("reference_glue.hlsl", **fields))
        units = {}
        for name in combined_samplers(source):  # spirv-cross names them after the texture
            found = [t for t in ("texel", "params", "lut") if t in name]
            units[name] = {"texel": 1, "params": 2, "lut": 0}[found[0]]
    h, w = png.shape[:2]

    def inputs(ctx):
        a = ctx.texture((w, h), 4, np.ascontiguousarray(png).tobytes(), dtype="nu2", alignment=1)
        b = ctx.texture((w, h), 4, np.ascontiguousarray(params).tobytes(), dtype="f4", alignment=1)
        return {1: a, 2: b}
    out = _draw(source, (w, h), lut if func in ("shade", "profile") else None, [], extra=(inputs, units))
    return out[..., :3]


def sphere_theta(light_dir, size: tuple[int, int], covered: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float64 angle between the sphere normal and the light at each pixel centre.

    The framing is relative to the radius, so the geometry does not depend on it.
    NaN off the sphere, except on ``covered`` pixels (the GPU's mask), which get
    the normal of the nearest rim point when float32 rounding put them inside.
    """
    w, h = size
    x = ((np.arange(w) + 0.5) / w * 2 - 1) * SPHERE_MARGIN
    y = ((np.arange(h) + 0.5) / h * 2 - 1) * SPHERE_MARGIN
    x, y = np.broadcast_arrays(x[None, :], y[:, None])
    rho2 = x * x + y * y
    n = np.stack([x, y, np.sqrt(np.clip(1 - rho2, 0, None))], axis=-1)
    n /= np.maximum(np.sqrt(rho2), 1)[..., None]
    theta = np.arccos(np.clip(n @ np.asarray(light_dir, float), -1, 1))
    inside = rho2 <= 1 if covered is None else covered
    return np.where(inside, theta, np.nan)


def render_sphere(snippet: str, lut: Lut | None, radius_m: float, sigma0_m: float, light_dir,
                  size: tuple[int, int] = (256, 256), func: str = "eval") -> SphereRender:
    """Orthographic render of a sphere of radius ``radius_m`` lit from unit vector ``light_dir``.

    func: "eval" (cdrf_eval on a generic LUT), "analytic" or "lambert".
    Returns the image, the GPU's coverage, theta on every covered pixel
    (:func:`sphere_theta`) and sigma0 / r.
    """
    if func not in SPHERE_FUNCS:
        raise InputError(f"func must be one of {', '.join(SPHERE_FUNCS)} (got {func!r})")
    if not (radius_m > 0 and sigma0_m >= 0):
        raise InputError(f"radius must be > 0 and sigma0 >= 0 (got {radius_m}, {sigma0_m})")
    l = np.asarray(light_dir, float)
    l = l / np.linalg.norm(l)
    source = shader_text("reference_sphere.frag", func=func.upper(), snippet=snippet, margin=literal(SPHERE_MARGIN))
    uniforms = {"size": tuple(map(float, size)), "radius": radius_m, "sigma0": sigma0_m, "light_dir": tuple(l)}
    textured = func == "eval"
    out = _draw(source, size, lut if textured else None, ["lut"] if textured else [], uniforms)
    mask = out[..., 1] > 0.5
    return SphereRender(out[..., 0], mask, sphere_theta(l, size, mask), sigma0_m / radius_m)


def _draw(fragment: str, size: tuple[int, int], lut: Lut | None, samplers: list[str],
          uniforms: dict | None = None, extra=None) -> np.ndarray:
    """Run ``fragment`` over a fullscreen triangle; (H, W, 4) float32, row 0 at the bottom.

    The LUT is bound to unit 0 and every name in ``samplers``; extra: (make, units), where
    make(ctx) gives more textures by unit and units maps sampler names to their units.
    """
    ctx = gl_context()  # first: a missing moderngl is its DependencyError
    import moderngl

    prog = program(ctx, shader_text("fullscreen.vert"), fragment)
    res = []
    try:
        set_uniforms(prog, uniforms or {})
        if lut is not None:
            tex = lut_texture(ctx, lut)
            res.append(tex)
            tex.use(0)
            set_uniforms(prog, dict.fromkeys(samplers, 0))
        if extra is not None:
            make, units = extra
            for unit, tex in make(ctx).items():
                res.append(tex)
                tex.use(unit)
            set_uniforms(prog, {k: v for k, v in units.items() if k in prog})
        color = ctx.renderbuffer(size, 4, dtype="f4")
        fbo = ctx.framebuffer(color_attachments=[color])
        vao = ctx.vertex_array(prog, [])
        res += [color, fbo, vao]
        fbo.use()
        ctx.viewport = (0, 0, *size)
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        vao.render(moderngl.TRIANGLES, vertices=3)
        return read_rgba32f(fbo, size)
    finally:
        for r in reversed(res):
            r.release()
        prog.release()


# --- HLSL through SPIR-V ---------------------------------------------------

def combined_samplers(glsl: str) -> list[str]:
    """Names of the sampler2D uniforms in cross-compiled GLSL (e.g. SPIRV_Cross_Combined...)."""
    return re.findall(r"uniform\s+(?:\w+\s+)?sampler2D\s+(\w+)\s*;", glsl)


def hlsl_to_glsl(hlsl_fragment_source: str) -> str:
    """Cross-compile a complete HLSL pixel shader (entry ``main``) to GLSL 330.

    glslangValidator -D -V -S frag -e main --auto-map-bindings --auto-map-locations
    makes SPIR-V; spirv-cross --version 330 --no-es turns it into GLSL that
    moderngl runs.  Texture/sampler pairs become combined sampler2D uniforms,
    listed by :func:`combined_samplers`.  spirv-cross drops the SPIR-V
    upper-left origin for GLSL 330, so SV_Position has GL's lower-left origin
    here and an HLSL grid's rows come out as the GLSL grid's.
    """
    tools = {t: shutil.which(t) for t in ("glslangValidator", "spirv-cross")}
    missing = [t for t, p in tools.items() if p is None]
    if missing:
        raise DependencyError(f"HLSL preview needs {' and '.join(missing)} on PATH (apt install glslang-tools spirv-cross)")
    with tempfile.TemporaryDirectory(prefix="cdrf-hlsl-") as tmp:
        src, spv = Path(tmp) / "shader.hlsl", Path(tmp) / "shader.spv"
        src.write_text(hlsl_fragment_source)
        _run([tools["glslangValidator"], "-D", "-V", "-S", "frag", "-e", "main",
              "--auto-map-bindings", "--auto-map-locations", "-o", str(spv), str(src)], "glslangValidator")
        return _run([tools["spirv-cross"], "--version", "330", "--no-es", str(spv)], "spirv-cross")


def _run(cmd: list[str], name: str) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise ShaderError(f"{name} failed (exit {proc.returncode}):\n{proc.stdout}{proc.stderr}")
    return proc.stdout

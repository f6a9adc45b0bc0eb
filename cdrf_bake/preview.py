"""Reference renderer and asset preview: the generated snippets on a real GL driver (moderngl, headless EGL).

It exists so that the shader text, not just its Python model, is tested: every
render here is compared by the tests with :func:`cdrf_bake.model.reflectance`.
The second half (:func:`render_asset`, :func:`load_asset`, :func:`tonemap`) draws
a baked asset, Lambert beside CDRF, for ``cdrf-bake preview``; its conventions
are in the comment that opens that section.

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
* LUTs (:func:`lut_texture`): ``lut.table`` row 0 is texture row 0 (t near 0),
  stored as half ('f2') or float ('f4') as ``lut.precision`` says, LINEAR
  filtering, clamp-to-edge, no mipmaps: the sampling :mod:`cdrf_bake.lut`
  documents and :func:`cdrf_bake.lut.sample_bilinear` emulates.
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
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .errors import DependencyError, InputError
from .errors import ShaderError
from .export.shaders import literal
from .lut import Lut

FUNCS = ("eval", "analytic", "profile")
SPHERE_FUNCS = ("eval", "analytic", "lambert")
SPHERE_MARGIN = 1.1  # image half-extent in sphere radii

_VERTEX = """#version 330
void main() {
    vec2 p = vec2((gl_VertexID << 1) & 2, gl_VertexID & 2);
    gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}
"""

_GLSL_GRID = """#version 330
{decl}
layout(location = 0) out vec4 frag;
{snippet}
void main() {{
    float n_dot_l = -1.0 + 2.0 * gl_FragCoord.x / {w};
    float v = {v_max} * gl_FragCoord.y / {h};
    frag = {expr};
}}
"""

_HLSL_GRID = """{decl}
{snippet}
float4 main(float4 pos : SV_Position) : SV_Target
{{
    float n_dot_l = -1.0 + 2.0 * pos.x / {w};
    float v = {v_max} * pos.y / {h};
    return {expr};
}}
"""

_GRID_EXPR = {
    ("glsl", "eval"): "vec4(cdrf_eval(lut, n_dot_l, v), 0.0, 0.0, 1.0)",
    ("glsl", "analytic"): "vec4(cdrf_analytic(n_dot_l, v), 0.0, 0.0, 1.0)",
    ("glsl", "profile"): "vec4(cdrf_eval_profile(lut, n_dot_l, v), 1.0)",
    ("hlsl", "eval"): "float4(cdrf_eval(lut, lut_sampler, n_dot_l, v), 0.0, 0.0, 1.0)",
    ("hlsl", "analytic"): "float4(cdrf_analytic(n_dot_l, v), 0.0, 0.0, 1.0)",
    ("hlsl", "profile"): "float4(cdrf_eval_profile(lut, lut_sampler, n_dot_l, v), 1.0)",
}

_GLSL_SPHERE = """#version 330
uniform sampler2D lut;
uniform vec2 size;         // framebuffer size, pixels
uniform float radius;      // sphere radius, m
uniform float sigma0;      // material length, m
uniform vec3 light_dir;    // unit vector towards the light
layout(location = 0) out vec4 frag;
{snippet}
void main() {{
    vec2 p = (gl_FragCoord.xy / size * 2.0 - 1.0) * ({margin} * radius);
    vec3 o = vec3(p, 2.0 * radius);          // ray origin, camera plane in front of the sphere
    vec3 d = vec3(0.0, 0.0, -1.0);
    float b = dot(o, d);
    vec3 perp = o - b * d;                   // stable discriminant (Ray Tracing Gems ch. 7)
    float disc = radius * radius - dot(perp, perp);
    if (disc < 0.0) {{ frag = vec4(0.0); return; }}
    vec3 n = (o + (-b - sqrt(disc)) * d) / radius;
    float n_dot_l = dot(n, light_dir);
    float sigma = sigma0 / radius;
    frag = vec4({expr}, 1.0, 0.0, 1.0);
}}
"""

_SPHERE_EXPR = {
    "eval": "cdrf_eval(lut, n_dot_l, sigma)",
    "analytic": "cdrf_analytic(n_dot_l, sigma)",
    "lambert": "max(n_dot_l, 0.0)",
}


class GridRender(NamedTuple):
    """image: (H, W) float32, or (H, W, 3) for func="profile"; n_dot_l: (W,), v: (H,) float64."""

    image: np.ndarray
    n_dot_l: np.ndarray
    v: np.ndarray


class SphereRender(NamedTuple):
    """image: (H, W) float32 linear f; mask: (H, W) bool coverage; theta: (H, W) float64 (NaN off the sphere)."""

    image: np.ndarray
    mask: np.ndarray
    theta: np.ndarray
    sigma: float


_CTX = None


def gl_context():
    """The process's standalone EGL context (created once)."""
    global _CTX
    if _CTX is None:
        try:
            import moderngl
        except ImportError as e:
            raise DependencyError(f"the GPU preview needs moderngl (pip install moderngl): {e}") from None
        try:
            _CTX = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as e:  # moderngl/glcontext raise plain Exceptions
            raise DependencyError(f"no headless OpenGL 3.3 context through EGL (install libegl1/Mesa): {e}") from None
    return _CTX


def lut_texture(ctx, lut: Lut):
    """Upload ``lut.table`` as a LINEAR, clamp-to-edge, mipmap-free texture; row 0 is texture row 0."""
    import moderngl

    h, w, c = lut.table.shape
    if c not in (1, 3):
        raise InputError(f"a LUT has 1 or 3 channels (got {c})")
    dtype = {"half": "f2", "float": "f4"}[lut.precision]
    data = np.ascontiguousarray(lut.table.astype(np.float16 if dtype == "f2" else np.float32))
    tex = ctx.texture((w, h), c, data.tobytes(), dtype=dtype, alignment=1)
    tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    tex.repeat_x = tex.repeat_y = False
    return tex


def grid_coords(v_max: float, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(n_dot_l (W,), v (H,)) at the pixel centres of a W x H grid, float64."""
    w, h = size
    return -1.0 + 2.0 * (np.arange(w) + 0.5) / w, v_max * (np.arange(h) + 0.5) / h


def render_grid(snippet: str, lut: Lut | None, func: str = "eval", size: tuple[int, int] = (512, 256),
                lang: str = "glsl", v_max: float | None = None) -> GridRender:
    """Evaluate ``func`` of the ``lang`` snippet at every pixel of a grid (see the module docstring).

    func: "eval" (cdrf_eval on a generic LUT), "analytic" (cdrf_analytic, no
    LUT needed) or "profile" (cdrf_eval_profile on a material LUT).
    v_max: top of the v axis; defaults to ``lut.v_max``.
    """
    if func not in FUNCS:
        raise InputError(f"func must be one of {', '.join(FUNCS)} (got {func!r})")
    if lang not in ("glsl", "hlsl"):
        raise InputError(f"lang must be glsl or hlsl (got {lang!r})")
    if func != "analytic" and lut is None:
        raise InputError(f"func={func!r} needs a LUT")
    v_max = float(lut.v_max if v_max is None else v_max)
    w, h = size
    fields = dict(snippet=snippet, w=literal(w), h=literal(h), v_max=literal(v_max), expr=_GRID_EXPR[lang, func])
    textured = func != "analytic"
    if lang == "glsl":
        source = _GLSL_GRID.format(decl="uniform sampler2D lut;" if textured else "", **fields)
        samplers = ["lut"] if textured else []
    else:
        decl = "Texture2D lut : register(t0);\nSamplerState lut_sampler : register(s0);" if textured else ""
        source = hlsl_to_glsl(_HLSL_GRID.format(decl=decl, **fields))
        samplers = combined_samplers(source)
    out = _draw(source, size, lut if textured else None, samplers)
    image = out[..., :3] if func == "profile" else out[..., 0]
    return GridRender(image, *grid_coords(v_max, size))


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
    source = _GLSL_SPHERE.format(snippet=snippet, margin=literal(SPHERE_MARGIN), expr=_SPHERE_EXPR[func])
    uniforms = {"size": tuple(map(float, size)), "radius": radius_m, "sigma0": sigma0_m, "light_dir": tuple(l)}
    textured = func == "eval"
    out = _draw(source, size, lut if textured else None, ["lut"] if textured else [], uniforms)
    mask = out[..., 1] > 0.5
    return SphereRender(out[..., 0], mask, sphere_theta(l, size, mask), sigma0_m / radius_m)


def _draw(fragment: str, size: tuple[int, int], lut: Lut | None, samplers: list[str],
          uniforms: dict | None = None) -> np.ndarray:
    """Run ``fragment`` over a fullscreen triangle; (H, W, 4) float32, row 0 at the bottom."""
    import moderngl

    ctx = gl_context()
    try:
        prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=fragment)
    except moderngl.Error as e:
        raise ShaderError(f"GL rejected the shader:\n{e}") from None
    res = []
    try:
        for name, value in (uniforms or {}).items():
            if name in prog:
                prog[name].value = value
        if lut is not None:
            tex = lut_texture(ctx, lut)
            res.append(tex)
            tex.use(0)
            for name in samplers:
                if name in prog:
                    prog[name].value = 0
        color = ctx.renderbuffer(size, 4, dtype="f4")
        fbo = ctx.framebuffer(color_attachments=[color])
        vao = ctx.vertex_array(prog, [])
        res += [color, fbo, vao]
        fbo.use()
        ctx.viewport = (0, 0, *size)
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        vao.render(moderngl.TRIANGLES, vertices=3)
        data = fbo.read(components=4, dtype="f4", alignment=1)
        return np.frombuffer(data, np.float32).reshape(size[1], size[0], 4).copy()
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


# --- asset preview -----------------------------------------------------------
#
# ``cdrf-bake preview ASSET``: the baked asset (cdrf_bake.export.asset) drawn
# with the generated GLSL snippet, its generic LUT and its curvature texture.
#
# * World space is the asset's: metres, the input's up axis.  The camera looks
#   along ``view_dir`` at the centre of the asset's bounding sphere (centre =
#   bounding-box midpoint, radius = farthest vertex from it) and frames that
#   sphere grown by ASSET_MARGIN on the panel's shorter axis: orthographic, or
#   perspective with ``fov_deg`` on the shorter axis (the grown sphere's
#   silhouette cone is exactly that wide).  Screen right = view x up, screen up
#   = the asset's up axis made orthogonal to the view (Y or Z; another world
#   axis when looking along it).
# * Pixel (row i, column j) of a pw x h panel, row 0 at the TOP (an ordinary
#   image, unlike the reference renders above), has screen coordinates
#   sx = -1 + 2 (j + 0.5) / pw, sy = 1 - 2 (i + 0.5) / h.  Its ray is
#   orthographic: eye + sx hx right + sy hy up along forward (hx, hy: half the
#   view in metres); perspective: from eye along forward + sx tx right + sy ty
#   up (tx, ty: tangents of the half fields of view).  ``Camera`` holds these.
# * Shading per fragment: n = the interpolated vertex normal, normalised (and
#   negated on back faces, so open meshes shade from both sides); n.l with the
#   unit ``light_dir`` (from the surface towards the light); the curvature
#   texture sampled bilinearly at the fragment's UV; per channel c
#   sigma_c = sigma0_m[c] |curvature[channel_scale[c]]| and
#   f = cdrf_eval_rgb(lut, n.l, sigma) (shader "lut"), or per channel the
#   texture-free f_c = cdrf_analytic(n.l, sigma_c) (shader "analytic"; its
#   domain is the LUT's, else asset.lut["domain"], else "line").  Lambert is
#   max(n.l, 0).  Radiance is
#   linear, unit light, no tonemap; background 0 with a coverage mask.  No
#   antialiasing: a pixel is covered or not, so every covered value is one
#   fragment's, comparable with a CPU ray cast.
# * The curvature image (H, W, S) is an ordinary image (row 0 = top of the UV
#   square, v = 1); it is flipped on upload so that texture t = v.
# * ``render_asset(..., camera=c)`` draws with a camera framed elsewhere (e.g.
#   from another low poly of the same object), so that two renders are
#   pixel-aligned (cdrf_bake.compare).  View direction, projection and field of
#   view are the camera's; the light is opts.light_dir, else the same
#   camera-relative default.  Geometry outside the camera's near / far planes
#   is clipped: make_camera leaves a margin of the framed radius on each side.

LAYOUTS = ("figure1", "cdrf")
SHADERS = ("lut", "analytic")
ASSET_MARGIN = 1.1  # the bounding sphere's radius times this fills the shorter axis
MAX_PREVIEW_SIZE = 4096  # the render holds ~100 bytes per panel pixel (five RGBA32F targets + readback)
_UP_AXES = {"Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
# Default view per up axis: the front (glTF / Maya look down -z; Blender's front view looks along +y).
_FRONT = {"Y": (0.0, 0.0, -1.0), "Z": (0.0, 1.0, 0.0)}
# Default light in camera coordinates (right, up, towards the camera): from the side, slightly in
# front, as examples/spheres.py, so the terminator (where CDRF and Lambert differ most) is in view.
_LIGHT_CAMERA = (1.0, 0.0, 0.3)


@dataclass(frozen=True)
class PreviewOptions:
    """Options of the preview stage; the CLI reads its defaults from here.

    light_dir: (3,) world direction from the surface towards the light; None =
        from the camera's right, slightly in front (camera frame (1, 0, 0.3)).
    view_dir: (3,) world direction the camera looks along; None = the front
        view for the asset's up axis: (0, 0, -1) for Y-up, (0, 1, 0) for Z-up.
    ortho: orthographic instead of perspective.
    fov_deg: perspective field of view on the panel's shorter axis, degrees.
    size: (width, height) of the whole image in pixels; "figure1" splits the
        width into two panels, so it must be even.
    layout: "figure1" (Lambert | CDRF side by side, same camera and light, as
        the paper's Figure 1) or "cdrf" (the CDRF panel alone).
    exposure: multiplies radiance before the PNG tonemap (not the linear image).
    """

    light_dir: tuple[float, float, float] | None = None
    view_dir: tuple[float, float, float] | None = None
    ortho: bool = False
    fov_deg: float = 30.0
    size: tuple[int, int] = (1024, 512)
    layout: str = "figure1"
    exposure: float = 1.0

    def validate(self, size_flag: str = "--size") -> "PreviewOptions":
        """InputError naming the flag; size_flag is how the caller spells the size option."""
        for flag, v in (("--light-dir", self.light_dir), ("--view-dir", self.view_dir)):
            if v is not None:
                _unit(v, flag)
        if self.layout not in LAYOUTS:
            raise InputError(f"--layout must be {' or '.join(LAYOUTS)} (got {self.layout!r})")
        try:
            w, h = self.size
            ok = all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) and 8 <= n <= MAX_PREVIEW_SIZE
                     for n in (w, h))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputError(f"{size_flag} must be WxH with integers from 8 to {MAX_PREVIEW_SIZE} (got {self.size!r})")
        if self.layout == "figure1" and w % 2:
            raise InputError(f"{size_flag} width must be even for --layout figure1 (two panels; got {w})")
        if not (isinstance(self.fov_deg, (int, float)) and np.isfinite(self.fov_deg) and 1 <= self.fov_deg <= 150):
            raise InputError(f"--fov must be from 1 to 150 degrees (got {self.fov_deg!r})")
        if not (isinstance(self.exposure, (int, float)) and np.isfinite(self.exposure) and self.exposure > 0):
            raise InputError(f"--exposure must be a positive number (got {self.exposure!r})")
        if not isinstance(self.ortho, bool):
            raise InputError(f"--ortho is a flag (got {self.ortho!r})")
        return self

    @property
    def panels(self) -> tuple[str, ...]:
        """Panel names left to right."""
        return ("lambert", "cdrf") if self.layout == "figure1" else ("cdrf",)

    @property
    def panel_size(self) -> tuple[int, int]:
        """(width, height) of one panel, pixels."""
        w, h = self.size
        return w // len(self.panels), h


class Camera(NamedTuple):
    """The preview camera (see the conventions above); vectors (3,) float64, world, metres."""

    eye: np.ndarray
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    ortho: bool
    half_extent: tuple[float, float]  # ortho: (hx, hy) metres; perspective: (tx, ty) tangents
    near: float
    far: float
    centre: np.ndarray  # bounding sphere centre
    radius: float       # bounding sphere radius, metres

    def matrix(self) -> np.ndarray:
        """(4, 4) float64 projection @ view: world (metres) to OpenGL clip space, column vectors."""
        view = np.eye(4)
        view[0, :3], view[1, :3], view[2, :3] = self.right, self.up, -self.forward
        view[:3, 3] = -view[:3, :3] @ self.eye
        hx, hy = self.half_extent
        n, f = self.near, self.far
        proj = np.zeros((4, 4))
        proj[0, 0], proj[1, 1] = 1 / hx, 1 / hy
        if self.ortho:
            proj[2, 2], proj[2, 3], proj[3, 3] = -2 / (f - n), -(f + n) / (f - n), 1.0
        else:
            proj[2, 2], proj[2, 3], proj[3, 2] = -(f + n) / (f - n), -2 * f * n / (f - n), -1.0
        return proj @ view


class PreviewRender(NamedTuple):
    """A preview render; every image has row 0 at the top.

    image:   (H, W, 3) float32 linear radiance of the whole layout (panels left to right)
    mask:    (H, W) bool coverage of the whole layout
    panels:  panel names left to right ("lambert", "cdrf")
    Per panel pixel ((H, Wp) = opts.panel_size[::-1]; 0 off the mask), the same in every panel:
    normal:  (H, Wp, 3) float32 unit world normal the fragment shaded with
    n_dot_l: (H, Wp) float32
    sigma:   (H, Wp, 3) float32 per-channel sigma (radians) given to cdrf_eval
    position: (H, Wp, 3) float64 world position of the fragment, metres
    camera, light_dir (3,), view_dir (3,): what was used (unit, world)
    stats:   covered pixels, sigma range, pixels whose sigma passed the LUT's
             v_max (the LUT clamps there), seconds
    """

    image: np.ndarray
    mask: np.ndarray
    panels: tuple[str, ...]
    normal: np.ndarray
    n_dot_l: np.ndarray
    sigma: np.ndarray
    position: np.ndarray
    camera: Camera
    light_dir: np.ndarray
    view_dir: np.ndarray
    stats: dict


_ASSET_VERTEX = """#version 330
uniform mat4 mvp;
in vec3 in_position;   // world position minus the bounding-sphere centre, metres
in vec3 in_normal;
in vec2 in_uv;         // bottom-left origin
out vec3 v_pos;
out vec3 v_normal;
out vec2 v_uv;
void main() {
    v_pos = in_position;
    v_normal = in_normal;
    v_uv = in_uv;
    gl_Position = mvp * vec4(in_position, 1.0);
}
"""

_ASSET_FRAGMENT = """#version 330
uniform sampler2D lut;
uniform sampler2D curvature;   // rgb: curvature (1/m) of the scale each shading channel uses; t = v
uniform vec3 light_dir;        // unit, towards the light
uniform vec3 sigma0;           // metres, per channel
in vec3 v_pos;
in vec3 v_normal;
in vec2 v_uv;
layout(location = 0) out vec4 out_cdrf;      // rgb f, a coverage
layout(location = 1) out vec4 out_lambert;   // rgb max(n.l, 0), a coverage
layout(location = 2) out vec4 out_normal;    // xyz n, w n.l
layout(location = 3) out vec4 out_position;  // xyz v_pos
layout(location = 4) out vec4 out_sigma;     // xyz sigma
{snippet}
void main() {{
    float len = length(v_normal);
    vec3 n;
    if (len > 1e-20) {{
        n = v_normal / len;
        if (!gl_FrontFacing) n = -n;
    }} else {{
        n = normalize(cross(dFdx(v_pos), dFdy(v_pos)));   // faces the viewer by construction
    }}
    float n_dot_l = dot(n, light_dir);
    vec3 kappa = texture(curvature, v_uv).rgb;
    vec3 sigma = sigma0 * abs(kappa);
    out_cdrf = vec4({cdrf}, 1.0);
    out_lambert = vec4(vec3(max(n_dot_l, 0.0)), 1.0);
    out_normal = vec4(n, n_dot_l);
    out_position = vec4(v_pos, 1.0);
    out_sigma = vec4(sigma, 1.0);
}}
"""

# The CDRF expression of each shader variant ("analytic" needs no table: GL then drops the lut sampler).
_ASSET_CDRF = {
    "lut": "cdrf_eval_rgb(lut, n_dot_l, sigma)",
    "analytic": "vec3(cdrf_analytic(n_dot_l, sigma.r), cdrf_analytic(n_dot_l, sigma.g), "
                "cdrf_analytic(n_dot_l, sigma.b))",
}


def _unit(v, flag: str) -> np.ndarray:
    """v as a unit (3,) float64 vector, or InputError naming ``flag``."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{flag} must be three finite numbers x,y,z (got {v!r})")
    n = float(np.linalg.norm(a))
    if not n > 1e-12:
        raise InputError(f"{flag} must not be the zero vector (got {v!r})")
    return a / n


def make_camera(positions: np.ndarray, opts: PreviewOptions, up_axis: str = "Y") -> tuple[Camera, np.ndarray]:
    """The camera framing ``positions`` ((k, 3) metres) and the unit light direction, both world."""
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    centre = (lo + hi) / 2
    radius = float(np.sqrt(((positions - centre) ** 2).sum(axis=1).max()))
    if not radius > 0:
        raise InputError("the asset has no extent: every vertex is at one point")
    forward = _unit(opts.view_dir if opts.view_dir is not None else _FRONT.get(up_axis, _FRONT["Y"]), "--view-dir")
    candidates = [_UP_AXES.get(up_axis, _UP_AXES["Y"]), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)]
    up0 = next(np.asarray(c) for c in candidates if abs(np.dot(c, forward)) < 0.999)
    right = np.cross(forward, up0)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    pw, ph = opts.panel_size
    aspect = pw / ph
    reach = ASSET_MARGIN * radius
    if opts.ortho:
        short = reach
        distance = 3.0 * radius
        near, far = radius, 5.0 * radius
    else:
        half = np.radians(opts.fov_deg) / 2
        short = float(np.tan(half))
        distance = reach / np.sin(half)
        near, far = (distance - radius) / 2, distance + 2 * radius
    half_extent = (short * aspect, short) if aspect >= 1 else (short, short / aspect)
    camera = Camera(centre - distance * forward, forward, right, up, bool(opts.ortho),
                    (float(half_extent[0]), float(half_extent[1])), float(near), float(far), centre, radius)
    return camera, light_for(camera, opts)


def light_for(camera: Camera, opts: PreviewOptions) -> np.ndarray:
    """(3,) unit world light: ``opts.light_dir``, else _LIGHT_CAMERA in the camera's (right, up, -forward)."""
    if opts.light_dir is not None:
        return _unit(opts.light_dir, "--light-dir")
    frame = np.stack([camera.right, camera.up, -camera.forward])
    return _unit(np.array(_LIGHT_CAMERA) @ frame, "--light-dir")


def _check_camera(camera, opts: PreviewOptions) -> Camera:
    """A camera given to render_asset: a Camera framed for the panel's aspect ratio."""
    if not isinstance(camera, Camera):
        raise InputError("camera must be a preview.Camera, e.g. another render's .camera "
                         f"(got {type(camera).__name__})")
    pw, ph = opts.panel_size
    hx, hy = camera.half_extent
    if not (hx > 0 and hy > 0 and abs(hx / hy - pw / ph) <= 1e-9 * (pw / ph)):
        raise InputError(f"the camera was framed for an aspect ratio of {hx / hy:.6g}, the panel is {pw}x{ph}: "
                         "render at the size the camera was made for")
    return camera


def _check_asset(asset, curvature_image, lut: Lut | None) -> np.ndarray:
    """Validate the render inputs; the (H, W, 3) float32 texture of the scales the channels use."""
    from .export.asset import ExportAsset

    if not isinstance(asset, ExportAsset):
        raise InputError(f"render_asset needs an ExportAsset (got {type(asset).__name__})")
    k = len(asset.positions)
    faces = np.asarray(asset.faces)
    if k == 0 or faces.size == 0:
        raise InputError("the asset has no triangles to preview")
    for name, a, cols in (("positions", asset.positions, 3), ("normals", asset.normals, 3), ("uv", asset.uv, 2)):
        a = np.asarray(a)
        if a.shape != (k, cols) or not np.all(np.isfinite(a)):
            raise InputError(f"asset {name} must be a finite ({k}, {cols}) array (got shape {a.shape})")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= k:
        raise InputError(f"asset faces must be (m, 3) indices below {k}")
    img = np.asarray(curvature_image, dtype=np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise InputError(f"the curvature image must be (H, W, S) (got shape {np.shape(curvature_image)})")
    cs = tuple(int(c) for c in asset.channel_scale)
    if len(cs) != 3 or min(cs) < 0 or max(cs) >= img.shape[2]:
        raise InputError(f"channel_scale {cs} needs scales the curvature image does not have ({img.shape[2]})")
    if not np.all(np.isfinite(img[..., list(cs)])):
        raise InputError("the curvature image holds NaN or inf")
    s0 = np.asarray(asset.sigma0_m, dtype=np.float64)
    if s0.shape != (3,) or not np.all(np.isfinite(s0)) or np.any(s0 < 0):
        raise InputError(f"sigma0_m must be three finite lengths >= 0 (got {asset.sigma0_m})")
    if lut is not None and lut.v_axis != "sigma":
        raise InputError("the preview needs the generic LUT (v axis sigma), not a material table")
    return np.ascontiguousarray(img[..., list(cs)])


def render_asset(asset, curvature_image: np.ndarray, lut: Lut | None,
                 opts: PreviewOptions = PreviewOptions(), *, camera: Camera | None = None,
                 shader: str = "lut") -> PreviewRender:
    """Render ``asset`` (an ExportAsset) headless with the GLSL snippet, ``lut`` and its curvature texture.

    curvature_image: (H, W, S) float32 (or (H, W) for S = 1) curvature per
        texel, 1/m, row 0 = top of the UV square (cdrf_bake.export.asset).
    lut: the generic table (v axis sigma), e.g. cdrf_bake.lut.read_lut; may be
        None with ``shader="analytic"``.
    camera: draw with this camera (e.g. another render's ``.camera``) instead
        of framing the asset's bounding box; opts.view_dir, ortho and fov_deg
        are then the camera's, and the panel must have the aspect it was
        framed for.  None = make_camera(asset.positions, opts).
    shader: "lut" (cdrf_eval_rgb on the table) or "analytic" (the
        texture-free cdrf_analytic per channel; nothing clamps, so
        stats["sigma_clamped_pixels"] is 0).
    Conventions: see the comment block above PreviewOptions.
    """
    import time

    opts.validate()
    if shader not in SHADERS:
        raise InputError(f"shader must be {' or '.join(SHADERS)} (got {shader!r})")
    if shader == "lut" and lut is None:
        raise InputError('shader="lut" needs a LUT (pass the generic table, or shader="analytic")')
    t0 = time.perf_counter()
    texture = _check_asset(asset, curvature_image, lut)
    positions = np.asarray(asset.positions, dtype=np.float64)
    if camera is None:
        camera, light = make_camera(positions, opts, asset.up_axis)
    else:
        camera = _check_camera(camera, opts)
        light = light_for(camera, opts)
    snippet = _asset_snippet(asset, lut)
    source = _ASSET_FRAGMENT.format(snippet=snippet, cdrf=_ASSET_CDRF[shader])
    out = _draw_asset(source, asset, positions, texture, lut if shader == "lut" else None, camera, light,
                      opts.panel_size)
    cdrf, lambert, normal, position, sigma = out
    mask = cdrf[..., 3] > 0.5
    panel = {"cdrf": cdrf[..., :3], "lambert": lambert[..., :3]}
    image = np.concatenate([panel[p] for p in opts.panels], axis=1)
    pos = np.where(mask[..., None], position[..., :3].astype(np.float64) + camera.centre, 0.0)
    sig = sigma[..., :3]
    clamped = int(np.any(sig > lut.v_max, axis=-1)[mask].sum()) if shader == "lut" else 0
    stats = {
        "covered_pixels": int(mask.sum()),
        "sigma_min": float(sig[mask].min()) if mask.any() else 0.0,
        "sigma_max": float(sig[mask].max()) if mask.any() else 0.0,
        "sigma_clamped_pixels": clamped,
        "seconds": time.perf_counter() - t0,
    }
    return PreviewRender(image, np.concatenate([mask] * len(opts.panels), axis=1), opts.panels,
                         normal[..., :3], normal[..., 3], sig, pos, camera, light, camera.forward, stats)


def _asset_snippet(asset, lut: Lut | None) -> str:
    """The GLSL snippet: ranges and domain from ``lut``; without one, the LUT stage defaults and
    asset.lut["domain"] (default "line"), which is all cdrf_analytic needs."""
    from .export.shaders import ShaderOptions, generate

    if lut is not None:
        return generate(ShaderOptions("glsl"), (lut,))
    domain = (asset.lut or {}).get("domain", "line")
    if domain == "line":
        return generate(ShaderOptions("glsl"))
    # generate takes the domain from a table: a 2 x 2 one of that domain, never sampled
    from .lut import LutOptions, bake_generic

    return generate(ShaderOptions("glsl"), (bake_generic(LutOptions(width=2, height=2, domain=domain).validate(),
                                                         measure=False),))


def _draw_asset(source: str, asset, positions: np.ndarray, texture: np.ndarray, lut: Lut | None,
                camera: Camera, light: np.ndarray, size: tuple[int, int]) -> list[np.ndarray]:
    """Rasterize the asset with ``source``; the five (H, W, 4) float32 targets, row 0 at the top.

    Uniforms and samplers are set only where the program has them: GL drops
    what a variant does not read (the lut sampler of the analytic shader).
    """
    ctx = gl_context()  # first: a missing moderngl is its DependencyError
    import moderngl

    try:
        prog = ctx.program(vertex_shader=_ASSET_VERTEX, fragment_shader=source)
    except moderngl.Error as e:
        raise ShaderError(f"GL rejected the preview shader:\n{e}") from None
    pw, ph = size
    res = [prog]

    def setu(name, value):
        if name in prog:
            prog[name].value = value

    try:
        # the vertices are uploaded relative to the camera's centre, so is the eye; GL reads column-major
        mvp = camera._replace(eye=camera.eye - camera.centre).matrix()
        prog["mvp"].write(mvp.T.astype("f4").tobytes())
        setu("light_dir", tuple(float(x) for x in light))
        setu("sigma0", tuple(float(s) for s in asset.sigma0_m))
        # positions relative to the centre keep float32 exact for assets far from the origin
        verts = np.hstack([positions - camera.centre, asset.normals, asset.uv]).astype("f4")
        vbo = ctx.buffer(np.ascontiguousarray(verts).tobytes())
        ibo = ctx.buffer(np.ascontiguousarray(asset.faces, dtype="u4").tobytes())
        res += [vbo, ibo]
        vao = ctx.vertex_array(prog, [(vbo, "3f 3f 2f", "in_position", "in_normal", "in_uv")], ibo,
                               index_element_size=4)
        res.append(vao)
        if lut is not None and "lut" in prog:
            lut_tex = lut_texture(ctx, lut)
            res.append(lut_tex)
            lut_tex.use(0)
            prog["lut"].value = 0
        th, tw, _ = texture.shape
        curv_tex = ctx.texture((tw, th), 3, np.ascontiguousarray(texture[::-1]).tobytes(), dtype="f4", alignment=1)
        curv_tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        curv_tex.repeat_x = curv_tex.repeat_y = False
        res.append(curv_tex)
        curv_tex.use(1)
        setu("curvature", 1)
        colors = [ctx.renderbuffer((pw, ph), 4, dtype="f4") for _ in range(5)]
        depth = ctx.depth_renderbuffer((pw, ph))
        fbo = ctx.framebuffer(color_attachments=colors, depth_attachment=depth)
        res += [*colors, depth, fbo]
        fbo.use()
        ctx.viewport = (0, 0, pw, ph)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)
        try:
            vao.render(moderngl.TRIANGLES)
        finally:
            ctx.disable(moderngl.DEPTH_TEST)
        return [np.frombuffer(fbo.read(components=4, dtype="f4", attachment=i, alignment=1), np.float32)
                .reshape(ph, pw, 4)[::-1].copy() for i in range(5)]
    finally:
        for r in reversed(res):
            r.release()


# --- tonemap and files -------------------------------------------------------

def tonemap(image: np.ndarray, exposure: float = 1.0) -> np.ndarray:
    """(H, W, 3) linear radiance -> uint8 sRGB: multiply by ``exposure``, clamp to [0, 1],
    encode with the sRGB transfer function (IEC 61966-2-1), round.  NaN becomes 0."""
    x = np.clip(np.nan_to_num(np.asarray(image, dtype=np.float64) * exposure, nan=0.0), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def write_png(path, rgb8: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image (row 0 at the top) as an 8-bit PNG, atomically."""
    from PIL import Image

    from .files import atomic_path

    a = np.asarray(rgb8)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"write_png needs an (H, W, 3) uint8 image (got {a.dtype} {a.shape})")
    with atomic_path(path, ".png") as tmp:
        Image.fromarray(np.ascontiguousarray(a), "RGB").save(tmp, format="PNG")


def write_linear(path, render: PreviewRender) -> None:
    """Write the linear radiance as a float EXR: R, G, B, and A = coverage (1 covered, 0 not)."""
    from .export.exr import write_exr

    channels = {c: render.image[..., i] for i, c in enumerate("RGB")}
    channels["A"] = render.mask.astype(np.float32)
    attrs = {"cdrf:preview_panels": " | ".join(render.panels), "cdrf:light_dir": list(render.light_dir),
             "cdrf:view_dir": list(render.view_dir), "cdrf:radiance": "linear, unit directional light, no tonemap"}
    write_exr(path, channels, attrs, precision="float")


# --- reading a baked asset back ----------------------------------------------
#
# The glTF layout of docs/design/bake-plan.md: one node, one mesh, one primitive
# (POSITION, NORMAL, TEXCOORD_0 with v stored as 1 - v, _CURVATURE, indices,
# mode 4), material 0 with extras.cdrf = ExportAsset.cdrf_params(), and the
# curvature EXR (R, G, B = scales 0..2, A = coverage) and LUT sidecars named
# relative to the .glb in extras.cdrf.textures.  The node's only transform is
# the -90 degree X rotation export/gltf.py gives a Z-up asset (read back as
# up_axis "Z"; vertex data is the asset's own).  Read with this small reader of
# the JSON and BIN chunks (no scene-graph library: the layout is fixed).

_GLB_MAGIC = b"glTF"
_CHUNK_JSON, _CHUNK_BIN = 0x4E4F534A, 0x004E4942
_COMPONENTS = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_TYPES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_Z_UP_ROTATION = (-0.7071067811865476, 0.0, 0.0, 0.7071067811865476)  # quaternion xyzw: -90 degrees about X


def load_asset(path) -> tuple:
    """(ExportAsset, curvature image (H, W, S) float32, Lut) of a baked asset.

    path: an output folder (its manifest.json maps role "glb" to the file under
    "outputs") or a .glb / .gltf file.  The curvature image is the sidecar EXR's
    scales (R, G, B, then scale3.Y, ...; as many as it holds, at least up to the
    highest channel_scale), row 0 = top of the UV square; the LUT is the sidecar
    LUT.  Any problem is one InputError naming the file.
    """
    p = Path(path)
    glb = _asset_file(p)
    try:
        doc, blobs = _read_container(glb)
        asset = _asset_from_gltf(doc, blobs)
    except InputError as e:
        raise InputError(f"{glb}: {e}") from None
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as e:
        raise InputError(f"{glb}: not a cdrf-bake glTF asset ({type(e).__name__}: {e})") from None
    image = _read_curvature_exr(glb, asset)
    lut_name = asset.textures.get("lut")
    if not lut_name:
        raise InputError(f"{glb}: extras.cdrf.textures names no lut sidecar")
    from .lut import read_lut

    lut = read_lut(glb.parent / lut_name)
    return asset, image, lut


def _asset_file(p: Path) -> Path:
    """The .glb / .gltf behind ``p`` (a file, or a folder with manifest.json)."""
    import json

    if p.is_dir():
        manifest = p / "manifest.json"
        try:
            outputs = json.loads(manifest.read_text())["outputs"]
            entry = next(outputs[role] for role in ("glb", "gltf") if role in outputs)
        except FileNotFoundError:
            raise InputError(f"{p} is a folder without manifest.json: pass the .glb itself") from None
        except StopIteration:
            raise InputError(f"{manifest}: the bake wrote no glTF asset (the preview reads glb or gltf; "
                             "bake with --formats glb)") from None
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise InputError(f"{manifest}: no outputs.glb entry ({type(e).__name__}: {e})") from None
        name = (entry.get("path") or entry.get("file")) if isinstance(entry, dict) else entry
        if not isinstance(name, str) or not name:
            raise InputError(f"{manifest}: outputs.glb is not a file name ({entry!r})")
        p = p / name
    if p.suffix.lower() not in (".glb", ".gltf"):
        raise InputError(f"{p}: the preview reads a .glb or .gltf asset or an output folder")
    if not p.is_file():
        raise InputError(f"cannot read {p}: no such file")
    return p


def _read_container(path: Path) -> tuple[dict, list[bytes]]:
    """(glTF JSON, the bytes of each buffer) of a .glb or a .gltf."""
    import base64
    import json
    import struct

    data = path.read_bytes()
    if path.suffix.lower() == ".glb" or data[:4] == _GLB_MAGIC:
        if len(data) < 20 or data[:4] != _GLB_MAGIC:
            raise InputError("not a GLB file (bad magic)")
        version, length = struct.unpack_from("<II", data, 4)
        if version != 2 or length > len(data):
            raise InputError(f"GLB version {version}, length {length} of {len(data)} bytes: truncated or not glTF 2")
        chunks, off = {}, 12
        while off + 8 <= length:
            size, kind = struct.unpack_from("<II", data, off)
            if off + 8 + size > length:
                raise InputError("truncated GLB chunk")
            chunks.setdefault(kind, data[off + 8: off + 8 + size])
            off += 8 + size
        if _CHUNK_JSON not in chunks:
            raise InputError("GLB without a JSON chunk")
        doc = json.loads(chunks[_CHUNK_JSON].decode("utf-8"))
        glb_bin = chunks.get(_CHUNK_BIN)
    else:
        doc, glb_bin = json.loads(data.decode("utf-8")), None
    blobs = []
    for i, buf in enumerate(doc.get("buffers", [])):
        uri = buf.get("uri")
        if uri is None:
            if glb_bin is None:
                raise InputError(f"buffer {i} has no uri and there is no GLB BIN chunk")
            blob = glb_bin
        elif uri.startswith("data:"):
            blob = base64.b64decode(uri.split(",", 1)[1])
        else:
            try:
                blob = (path.parent / uri).read_bytes()
            except OSError as e:
                raise InputError(f"cannot read buffer {uri}: {e.strerror or e}") from None
        if len(blob) < int(buf["byteLength"]):
            raise InputError(f"buffer {i} holds {len(blob)} of its {buf['byteLength']} bytes")
        blobs.append(blob)
    return doc, blobs


def _accessor(doc: dict, blobs: list[bytes], index: int) -> np.ndarray:
    """(count, components) array of accessor ``index`` (float64 for floats, int64 for integers)."""
    acc = doc["accessors"][index]
    if "sparse" in acc or "bufferView" not in acc:
        raise InputError(f"accessor {index}: sparse or buffer-less accessors are not in the cdrf-bake layout")
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(_COMPONENTS[acc["componentType"]])
    ncomp, count = _TYPES[acc["type"]], int(acc["count"])
    stride = int(view.get("byteStride") or dtype.itemsize * ncomp)
    start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
    blob = blobs[view["buffer"]]
    end = start + (count - 1) * stride + dtype.itemsize * ncomp if count else start
    if count < 0 or end > int(view.get("byteOffset", 0)) + int(view["byteLength"]) or end > len(blob):
        raise InputError(f"accessor {index} reaches past its buffer")
    raw = np.ndarray((count, ncomp), dtype, buffer=blob, offset=start, strides=(stride, dtype.itemsize))
    return raw.astype(np.float64 if dtype.kind == "f" else np.int64)


def _asset_from_gltf(doc: dict, blobs: list[bytes]):
    from .export.asset import ExportAsset

    nodes = [n for n in doc.get("nodes", []) if "mesh" in n]
    if len(nodes) != 1:
        raise InputError(f"expected one mesh node, found {len(nodes)}")
    node = nodes[0]
    up_axis = "Y"
    if "rotation" in node and np.allclose(node["rotation"], _Z_UP_ROTATION, atol=1e-6):
        up_axis = "Z"  # export/gltf.py turns a Z-up asset upright with this node rotation; the data is as baked
    elif "rotation" in node or any(k in node for k in ("matrix", "translation", "scale")):
        raise InputError("the mesh node has a transform other than the Z-up rotation cdrf-bake writes")
    mesh = doc["meshes"][node["mesh"]]
    if len(mesh["primitives"]) != 1:
        raise InputError(f"expected one primitive, found {len(mesh['primitives'])}")
    prim = mesh["primitives"][0]
    if prim.get("mode", 4) != 4:
        raise InputError(f"primitive mode {prim['mode']} is not triangles (4)")
    attrs = prim["attributes"]
    missing = [a for a in ("POSITION", "NORMAL", "TEXCOORD_0") if a not in attrs]
    if missing:
        raise InputError(f"the primitive lacks {', '.join(missing)}")
    positions = _accessor(doc, blobs, attrs["POSITION"])
    k = len(positions)
    normals = _accessor(doc, blobs, attrs["NORMAL"])
    uv = _accessor(doc, blobs, attrs["TEXCOORD_0"])
    if positions.shape != (k, 3) or normals.shape != (k, 3) or uv.shape != (k, 2):
        raise InputError("POSITION, NORMAL (VEC3) and TEXCOORD_0 (VEC2) must have one value per vertex")
    uv = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])  # glTF stores 1 - v
    faces = (_accessor(doc, blobs, prim["indices"]) if "indices" in prim else np.arange(k)[:, None]).reshape(-1)
    if faces.size % 3 or (faces.size and (faces.min() < 0 or faces.max() >= k)):
        raise InputError(f"indices must be triangles of vertices below {k}")
    material = doc["materials"][prim.get("material", 0)]
    cdrf = (material.get("extras") or {}).get("cdrf")
    if not isinstance(cdrf, dict):
        raise InputError("material has no extras.cdrf block: not written by cdrf-bake")
    if cdrf.get("schema") != "cdrf-bake/1":
        raise InputError(f"extras.cdrf schema {cdrf.get('schema')!r} is not cdrf-bake/1")
    scales = tuple(float(s) for s in cdrf["scales_m"])
    curvature = _accessor(doc, blobs, attrs["_CURVATURE"]) if "_CURVATURE" in attrs else np.zeros((k, len(scales)))
    return ExportAsset(
        positions=positions, normals=normals, uv=uv, faces=faces.reshape(-1, 3), curvature=curvature,
        scales_m=scales,
        sigma0_m=tuple(float(s) for s in cdrf["sigma0_m"]),
        channel_scale=tuple(int(i) for i in cdrf["channel_scale"]),
        material=str(cdrf.get("material", "custom")),
        up_axis=up_axis,
        textures={str(a): str(b) for a, b in dict(cdrf.get("textures", {})).items()},
        png_decode=tuple((float(a), float(b)) for a, b in cdrf.get("png_decode", [])),
        lut=dict(cdrf.get("lut", {})),
        name=str(node.get("name") or mesh.get("name") or "mesh"),
    )


def _read_curvature_exr(glb: Path, asset) -> np.ndarray:
    """(H, W, S) float32 from the curvature EXR sidecar (export/textures.py): R, G, B = scales
    0..2, scale3.Y, ... beyond; A (coverage) is not needed to shade."""
    from .export.exr import read_exr

    name = asset.textures.get("curvature_exr")
    if not name:
        raise InputError(f"{glb}: extras.cdrf.textures names no curvature_exr sidecar "
                         "(the preview reads the float texture)")
    path = glb.parent / name
    channels, _ = read_exr(path)
    names = [("R", "G", "B")[c] if c < 3 else f"scale{c}.Y" for c in range(max(1, len(asset.scales_m)))]
    needed = names[: max(asset.channel_scale) + 1]
    missing = [c for c in needed if c not in channels]
    if missing:
        raise InputError(f"{path}: curvature EXR lacks channel {', '.join(missing)} "
                         f"(channel_scale {tuple(asset.channel_scale)} of {len(asset.scales_m)} scales)")
    present = names[: next((i for i, c in enumerate(names) if c not in channels), len(names))]
    shapes = {channels[c].shape for c in present}
    if len(shapes) != 1:
        raise InputError(f"{path}: curvature EXR channels differ in size")
    return np.stack([channels[c].astype(np.float32) for c in present], axis=-1)

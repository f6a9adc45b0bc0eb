"""The asset preview of ``cdrf-bake preview`` (the product): a baked asset drawn Lambert beside
CDRF on a headless GL driver (moderngl, EGL), tonemapped to a PNG or written as a linear EXR.

It reads a baked asset (:class:`cdrf_bake.io.asset.ExportAsset`, e.g. from
:func:`cdrf_bake.io.gltf_read.load_asset`) and draws it with the generated GLSL snippet, its
generic LUT and its curvature texture; :mod:`cdrf_bake.analysis.compare` renders two
assets with one camera to compare them pixel by pixel.  The shader test harness is
:mod:`cdrf_bake.render.reference`; both share :mod:`cdrf_bake.render.gl_helpers`.  The
sources are ``shaders/asset.vert`` and ``shaders/asset.frag``.

Conventions
-----------
* World space is the asset's: metres, the input's up axis.  The camera looks
  along ``view_dir`` at the centre of the asset's bounding sphere (centre =
  bounding-box midpoint, radius = farthest vertex from it) and frames that
  sphere grown by ASSET_MARGIN on the panel's shorter axis: orthographic, or
  perspective with ``fov_deg`` on the shorter axis (the grown sphere's
  silhouette cone is exactly that wide).  Screen right = view x up, screen up
  = the asset's up axis made orthogonal to the view (Y or Z; another world
  axis when looking along it).
* Pixel (row i, column j) of a pw x h panel, row 0 at the TOP (an ordinary
  image, unlike the reference renders, whose row 0 is the framebuffer's bottom),
  has screen coordinates sx = -1 + 2 (j + 0.5) / pw, sy = 1 - 2 (i + 0.5) / h.
  Its ray is orthographic: eye + sx hx right + sy hy up along forward (hx, hy:
  half the view in metres); perspective: from eye along forward + sx tx right +
  sy ty up (tx, ty: tangents of the half fields of view).  ``Camera`` holds these.
* Shading per fragment: n = the interpolated vertex normal, normalised (and
  negated on back faces, so open meshes shade from both sides) -- or, when the
  asset has a normal map (``asset.normal_map`` with ``asset.tangents``), the
  map's normal as a glTF renderer decodes it: normalize(c_x T + c_y B + c_z N)
  with c = 2 rgb - 1 fetched bilinearly (stored as the asset stores it, 16-bit)
  and T, B = w N x T (per vertex), N interpolated and each normalised
  (cdrf_bake.geometry.normalmap.decode); n.l with the
  unit ``light_dir`` (from the surface towards the light); the curvature
  texture sampled bilinearly at the fragment's UV; per channel c
  sigma_c = sigma0_m[c] |curvature[channel_scale[c]]| and
  f = cdrf_eval_rgb(lut, n.l, sigma) (shader "lut"; a material model's table, v axis curvature:
  cdrf_eval_profile_rgb(lut, n.l, |curvature|)), or per channel the
  texture-free f_c = cdrf_analytic(n.l, sigma_c) (shader "analytic"; its
  domain is the LUT's, else asset.lut["domain"], else "line"); a model with a transmission term and a
  ``thickness`` map adds its T (cdrf_bake.render.preview_thickness).  Lambert is
  max(n.l, 0).  Radiance is linear, unit light, no tonemap; background 0 with
  a coverage mask.  No
  antialiasing: a pixel is covered or not, so every covered value is one
  fragment's, comparable with a CPU ray cast.
* Environment light (``opts.env``: a built-in name or a lat-long .hdr/.exr,
  cdrf_bake.io.envmap; placement, SH projection and background in
  cdrf_bake.render.envlight): the map's radiance SH to band ``env_bands``
  (L2 by default), times ``env_intensity``, world frame; per fragment the
  snippet's ``cdrf_ambient_sh`` (``_sh1``, ``_sh3``) at the fragment's n and
  per-channel sigma for CDRF, at sigma = 0 for Lambert, each divided by pi:
  the radiance of an albedo-1 surface, so a white Lambert sphere in a uniform
  sky of radiance L shows L, as a surface facing the unit directional light
  shows 1.  Not clamped: SH ringing may dip below 0 opposite a strong light
  (the PNG clamps).  With an environment the directional light shines only
  when ``light_dir`` is given (an environment already lights the asset; a
  default side light would double it), and adds to the ambient.  Uncovered
  pixels show the environment along the camera ray (``env_background``;
  still 0 in ``mask``).
* UVs are the asset's, bottom-left origin (v = 1 at the top of the UV square).
  The curvature image (H, W, S) is an ordinary image (row 0 = top of the UV
  square, v = 1); it is flipped on upload so that texture t = v.
* ``render_asset(..., camera=c)`` draws with a camera framed elsewhere (e.g.
  from another low poly of the same object), so that two renders are
  pixel-aligned (cdrf_bake.analysis.compare).  View direction, projection and field of
  view are the camera's; the light is opts.light_dir, else the same
  camera-relative default.  Geometry outside the camera's near / far planes
  is clipped: make_camera leaves a margin of the framed radius on each side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.gl import gl_context
from cdrf_bake.model.lut import Lut
from cdrf_bake.render.gl_helpers import linear_clamp, lut_texture, program, read_rgba32f, set_uniforms, shader_text
from cdrf_bake.render.preview_thickness import VARIANT as _TRANSMISSION, bind_thickness, transmission_shading

LAYOUTS = ("figure1", "cdrf")
ENV_BANDS = (1, 2, 3)  # the snippet's cdrf_ambient_sh1, cdrf_ambient_sh, cdrf_ambient_sh3
_ENV_FUNCTION = {1: "SH1", 2: "SH2", 3: "SH3"}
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
    env: None, or the environment light: a built-in name (cdrf_bake.io.envmap.BUILTINS) or a
        lat-long .hdr/.exr path; with it, the directional light only if light_dir is given.
    env_intensity: multiplies the environment's radiance (>= 0).
    env_rotate: degrees the map turns about the up axis (a light at longitude phi is seen at phi + this).
    env_bands: SH bands of the projection, 1 to 3 (4, 9 or 16 coefficients).
    env_background: uncovered pixels show the environment (else 0).
    """

    light_dir: tuple[float, float, float] | None = None
    view_dir: tuple[float, float, float] | None = None
    ortho: bool = False
    fov_deg: float = 30.0
    size: tuple[int, int] = (1024, 512)
    layout: str = "figure1"
    exposure: float = 1.0
    env: str | None = None
    env_intensity: float = 1.0
    env_rotate: float = 0.0
    env_bands: int = 2
    env_background: bool = True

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
        self._validate_env()
        return self

    def _validate_env(self) -> None:
        if self.env is not None and not (isinstance(self.env, str) and self.env.strip()):
            raise InputError(f"--env must be a built-in name or a file (got {self.env!r})")
        if not (isinstance(self.env_intensity, (int, float)) and np.isfinite(self.env_intensity)
                and self.env_intensity >= 0):
            raise InputError(f"--env-intensity must be a number >= 0 (got {self.env_intensity!r})")
        if not (isinstance(self.env_rotate, (int, float)) and np.isfinite(self.env_rotate)):
            raise InputError(f"--env-rotate must be a finite number of degrees (got {self.env_rotate!r})")
        if self.env_bands not in ENV_BANDS or isinstance(self.env_bands, bool):
            raise InputError(f"--env-bands must be 1, 2 or 3 (got {self.env_bands!r})")
        if not isinstance(self.env_background, bool):
            raise InputError(f"--no-env-background is a flag (got {self.env_background!r})")

    @property
    def light_on(self) -> bool:
        """The directional light shines: always without an environment, with one only if light_dir is given."""
        return self.env is None or self.light_dir is not None

    @property
    def panels(self) -> tuple[str, ...]:
        """Panel names left to right."""
        return ("lambert", "cdrf") if self.layout == "figure1" else ("cdrf",)

    @property
    def panel_size(self) -> tuple[int, int]:
        """(width, height) of one panel, pixels."""
        w, h = self.size
        return w // len(self.panels), h


ENV_FLAGS = ("env", "env_intensity", "env_rotate", "env_bands", "env_background")  # option names, as fields


def env_fields(values: dict) -> dict:
    """PreviewOptions fields from the option table's env values (flag text, None = not given), e.g.
    ``{"env": "sky", "env_intensity": "2"}``; InputError naming the flag."""
    out = {}
    for name in ENV_FLAGS:
        v = values.get(name)
        if v is None:
            continue
        if name in ("env_intensity", "env_rotate") and isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                raise InputError(f"--{name.replace('_', '-')} must be a number (got {v!r})") from None
        out[name] = v
    return out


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
             v_max (the LUT clamps there), seconds; with an environment "env":
             its name, bands, intensity, rotation, whether the light shone; for a
             model with a transmission term "transmission" (preview_thickness)
    env_sh:  (count(bands), 3) float64 world-frame radiance SH the shader got
             (times env_intensity), None without an environment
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
    env_sh: np.ndarray | None = None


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
    """Validate the render inputs; the (H, W, 3) float32 texture of the scales the channels use (may be a
    view of ``curvature_image``)."""
    from cdrf_bake.io.asset import ExportAsset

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
    texture = img if cs == tuple(range(img.shape[2])) else img[..., list(cs)]  # no copy when the scales are in order
    if not np.all(np.isfinite(texture)):
        raise InputError("the curvature image holds NaN or inf")
    s0 = np.asarray(asset.sigma0_m, dtype=np.float64)
    if s0.shape != (3,) or not np.all(np.isfinite(s0)) or np.any(s0 < 0):
        raise InputError(f"sigma0_m must be three finite lengths >= 0 (got {asset.sigma0_m})")
    if lut is not None and lut.v_axis != "sigma" and lut.sigma0_m is not None:
        raise InputError("the preview reads a material table of a material model (an asset's extras.cdrf.profile), "
                         "not one of a single sigma0: give the generic LUT (v axis sigma)")
    return texture


def render_asset(asset, curvature_image: np.ndarray, lut: Lut | None,
                 opts: PreviewOptions = PreviewOptions(), *, camera: Camera | None = None,
                 shader: str = "lut", environment=None, thickness=None) -> PreviewRender:
    """Render ``asset`` (an ExportAsset) headless with the GLSL snippet, ``lut`` and its curvature texture.

    curvature_image: (H, W, S) float32 (or (H, W) for S = 1) curvature per
        texel, 1/m, row 0 = top of the UV square (cdrf_bake.io.asset).
    lut: the generic table (v axis sigma), e.g. cdrf_bake.model.lut.read_lut; may be
        None with ``shader="analytic"``.
    camera: draw with this camera (e.g. another render's ``.camera``) instead
        of framing the asset's bounding box; opts.view_dir, ortho and fov_deg
        are then the camera's, and the panel must have the aspect it was
        framed for.  None = make_camera(asset.positions, opts).
    shader: "lut" (cdrf_eval_rgb on the table) or "analytic" (the
        texture-free cdrf_analytic per channel; nothing clamps, so
        stats["sigma_clamped_pixels"] is 0).
    environment: a cdrf_bake.io.envmap.Environment lighting the asset
        instead of loading ``opts.env`` (which may then be None).
    thickness: (H, W) metres on the curvature's UVs, row 0 = top: the CDRF panel adds the transmission
        term of the table's model, if it has one (stats["transmission"] says what was shaded).
    Conventions: see the module docstring.
    """
    import time

    opts.validate()
    if shader not in SHADERS:
        raise InputError(f"shader must be {' or '.join(SHADERS)} (got {shader!r})")
    if shader == "lut" and lut is None:
        raise InputError('shader="lut" needs a LUT (pass the generic table, or shader="analytic")')
    from cdrf_bake.render import envlight

    t0 = time.perf_counter()
    texture = _check_asset(asset, curvature_image, lut)
    positions = np.asarray(asset.positions, dtype=np.float64)
    if camera is None:
        camera, light = make_camera(positions, opts, asset.up_axis)
    else:
        camera = _check_camera(camera, opts)
        light = light_for(camera, opts)
    env = environment if environment is not None else envlight.load(opts.env)
    env_sh, world_from_map = None, None
    if env is not None:
        world_from_map = envlight.frame(asset.up_axis, opts.env_rotate)
        env_sh = envlight.project(env.image, world_from_map, opts.env_bands, opts.env_intensity)
    light_on = env is None or opts.light_dir is not None
    snippet = _asset_snippet(asset, lut)
    # a material model's table (v axis curvature): cdrf_eval_profile_rgb at each channel's |curvature|
    variant = "PROFILE" if shader == "lut" and lut.v_axis == "curvature" else shader.upper()
    trans = transmission_shading(lut if variant == "PROFILE" else None, thickness)
    # under an environment, a Gaussian-sum model's ambient through its Gaussians and albedo factor
    mixed = env_sh is not None and variant == "PROFILE" and envlight.mixture(lut) is not None
    source = shader_text("asset.frag", variant=_TRANSMISSION if trans.shaded else variant, snippet=snippet,
                         normal="VERTEX" if asset.normal_map is None else "MAP", env_profile="#define ENV_PROFILE"
                         if mixed else "", env="NONE" if env_sh is None else _ENV_FUNCTION[opts.env_bands])
    out = _draw_asset(source, asset, positions, texture, lut if shader == "lut" else None, camera, light,
                      opts.panel_size, env_sh, 1.0 if light_on else 0.0, thickness if trans.shaded else None)
    cdrf, lambert, normal, position, sigma = out
    mask = cdrf[..., 3] > 0.5
    panel = {"cdrf": cdrf[..., :3], "lambert": lambert[..., :3]}
    if env is not None and opts.env_background:
        sky = (opts.env_intensity * envlight.lookup(env.image, envlight.camera_rays(camera, opts.panel_size),
                                                    world_from_map)).astype(np.float32)
        panel = {k: np.where(mask[..., None], v, sky) for k, v in panel.items()}
    image = np.concatenate([panel[p] for p in opts.panels], axis=1)
    pos = np.where(mask[..., None], position[..., :3].astype(np.float64) + camera.centre, 0.0)
    sig = sigma[..., :3]
    s0 = np.asarray(asset.sigma0_m, np.float64)  # a material table's v axis is |kappa| = sigma / sigma0
    over = sig if variant != "PROFILE" else np.where(s0 > 0, sig / np.maximum(s0, 1e-300), 0.0)
    clamped = int(np.any(over > lut.v_max, axis=-1)[mask].sum()) if shader == "lut" else 0
    stats = {
        "covered_pixels": int(mask.sum()),
        "sigma_min": float(sig[mask].min()) if mask.any() else 0.0,
        "sigma_max": float(sig[mask].max()) if mask.any() else 0.0,
        "sigma_clamped_pixels": clamped,
        "seconds": time.perf_counter() - t0,
    }
    if env is not None:
        stats["env"] = {"name": env.name, "bands": opts.env_bands, "intensity": opts.env_intensity,
                        "rotate_deg": opts.env_rotate, "up_axis": asset.up_axis, "light": light_on,
                        "clamped_texels": env.clamped, **({"model": "gaussians"} if mixed else {})}
    if trans.stats is not None:  # a model with a transmission term: what the CDRF panel shaded
        stats["transmission"] = trans.stats
    return PreviewRender(image, np.concatenate([mask] * len(opts.panels), axis=1), opts.panels,
                         normal[..., :3], normal[..., 3], sig, pos, camera, light, camera.forward, stats, env_sh)


def _asset_snippet(asset, lut: Lut | None) -> str:
    """The GLSL snippet: ranges and domain from ``lut``; without one, the LUT stage defaults and
    asset.lut["domain"] (default "line"), which is all cdrf_analytic needs."""
    from cdrf_bake.model.shaders import ShaderOptions, generate

    if lut is not None:
        return generate(ShaderOptions("glsl"), (lut,))
    domain = (asset.lut or {}).get("domain", "line")
    if domain == "line":
        return generate(ShaderOptions("glsl"))
    # generate takes the domain from a table: a 2 x 2 one of that domain, never sampled
    from cdrf_bake.model.lut import LutOptions, bake_generic

    return generate(ShaderOptions("glsl"), (bake_generic(LutOptions(width=2, height=2, domain=domain).validate(),
                                                         measure=False),))


def _draw_asset(source: str, asset, positions: np.ndarray, texture: np.ndarray, lut: Lut | None,
                camera: Camera, light: np.ndarray, size: tuple[int, int], env_sh: np.ndarray | None = None,
                light_scale: float = 1.0, thickness: np.ndarray | None = None) -> list[np.ndarray]:
    """Rasterize the asset with ``source``; the five (H, W, 4) float32 targets, row 0 at the top.

    env_sh: (K, 3) radiance SH for the ``env_sh`` uniform array (a variant with ENV_SH*); light_scale:
    1 with the directional light, 0 without; thickness: (H, W) metres for the transmission variant.

    Uniforms and samplers are set only where the program has them: GL drops
    what a variant does not read (the lut sampler of the analytic shader).
    """
    ctx = gl_context()  # first: a missing moderngl is its DependencyError
    import moderngl

    prog = program(ctx, shader_text("asset.vert"), source, "the preview shader")
    pw, ph = size
    res = [prog]
    try:
        # the vertices are uploaded relative to the camera's centre, so is the eye; GL reads column-major
        mvp = camera._replace(eye=camera.eye - camera.centre).matrix()
        prog["mvp"].write(mvp.T.astype("f4").tobytes())
        set_uniforms(prog, {"light_dir": tuple(float(x) for x in light), "light_scale": float(light_scale),
                            "sigma0": tuple(float(s) for s in asset.sigma0_m)})
        if env_sh is not None:
            prog["env_sh"].write(np.ascontiguousarray(env_sh, dtype="f4").tobytes())
        # positions relative to the centre keep float32 exact for assets far from the origin
        tangents = (np.tile([1.0, 0.0, 0.0, 1.0], (len(positions), 1)) if asset.tangents is None
                    else np.asarray(asset.tangents, np.float64))
        verts = np.hstack([positions - camera.centre, asset.normals, asset.uv, tangents]).astype("f4")
        vbo = ctx.buffer(np.ascontiguousarray(verts).tobytes())
        ibo = ctx.buffer(np.ascontiguousarray(asset.faces, dtype="u4").tobytes())
        res += [vbo, ibo]
        names = ["in_position", "in_normal", "in_uv", "in_tangent"]
        layout = " ".join(f"{n}f" if name in prog else f"{n * 4}x" for n, name in zip((3, 3, 2, 4), names))
        vao = ctx.vertex_array(prog, [(vbo, layout, *[name for name in names if name in prog])], ibo,
                               index_element_size=4)
        res.append(vao)
        if lut is not None and "lut" in prog:
            lut_tex = lut_texture(ctx, lut)
            res.append(lut_tex)
            lut_tex.use(0)
            prog["lut"].value = 0
        th, tw, _ = texture.shape  # an ordinary image: flipped so that its top row is texture t = 1
        curv_tex = linear_clamp(ctx.texture((tw, th), 3, np.ascontiguousarray(texture[::-1]),  # the array's buffer:
                                            dtype="f4", alignment=1))  # no bytes copy
        res.append(curv_tex)
        curv_tex.use(1)
        set_uniforms(prog, {"curvature": 1})
        if asset.normal_map is not None and "normal_map" in prog:  # as the asset stores it: 16-bit
            from cdrf_bake.io.textures import stored_normal_map

            nh, nw, _ = asset.normal_map.shape
            rgb = stored_normal_map(asset.normal_map[::-1], np.float32)  # flipped, contiguous
            normal_tex = linear_clamp(ctx.texture((nw, nh), 3, rgb, dtype="f4", alignment=1))
            res.append(normal_tex)
            normal_tex.use(2)
            set_uniforms(prog, {"normal_map": 2})
        if thickness is not None:
            res.append(bind_thickness(ctx, prog, thickness))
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
        return [read_rgba32f(fbo, size, i)[::-1].copy() for i in range(5)]  # row 0 at the top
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

    from cdrf_bake.core.files import atomic_path

    a = np.asarray(rgb8)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"write_png needs an (H, W, 3) uint8 image (got {a.dtype} {a.shape})")
    with atomic_path(path, ".png") as tmp:
        Image.fromarray(np.ascontiguousarray(a), "RGB").save(tmp, format="PNG")


def write_linear(path, render: PreviewRender) -> None:
    """Write the linear radiance as a float EXR: R, G, B, and A = coverage (1 covered, 0 not)."""
    from cdrf_bake.io.exr import write_exr

    channels = {c: render.image[..., i] for i, c in enumerate("RGB")}
    channels["A"] = render.mask.astype(np.float32)
    attrs = {"cdrf:preview_panels": " | ".join(render.panels), "cdrf:light_dir": list(render.light_dir),
             "cdrf:view_dir": list(render.view_dir), "cdrf:radiance": "linear, unit directional light, no tonemap"}
    write_exr(path, channels, attrs, precision="float")

"""The preview's environment light (``preview --env``): the map placed in the asset's world, its
spherical-harmonic projection and the background seen through the preview camera.

Conventions
-----------
* The map (cdrf_bake.io.envmap, layout of cdrf_bake.model.sh) has its own frame: row 0 = +Y, the
  centre column = +X, longitude from +X towards +Z.  In the world, the map's up is the asset's up
  axis: for a Y-up asset map and world axes coincide; for a Z-up asset map (x, y, z) is world
  (x, -z, y) (the glTF convention turned back: map +Z, the front, is world -Y, the side a Z-up
  front view looks at).  ``rotate_deg`` then turns the map about the world's up axis so that a light
  at longitude ``phi`` is seen at ``phi + rotate_deg`` (from +X towards the front, +Z in Y-up).
  :func:`frame` is that map-to-world rotation, (3, 3), world = frame @ map.
* SH: ``L_lm = intensity sum_pixels L(p) Y_lm(frame @ d_p) omega_p`` (cdrf_bake.model.sh.basis,
  exact pixel solid angles), (count(bands), 3) float64 in the world frame, what the shader's
  ``cdrf_ambient_sh*`` take.  Projecting the rotated directions rotates the SH exactly (rotations
  keep each band), with no resampling of the map.
* Background: each uncovered pixel shows ``intensity L`` along its camera ray (the preview's
  documented rays), read bilinearly from the full map (wrapping in longitude, clamped at the poles):
  the environment itself, not its SH projection.
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.model import sh

_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # map (x, y, z) -> world (x, -z, y)


def load(spec: str | None):
    """The environment ``spec`` names (cdrf_bake.io.envmap.load_env), None without one."""
    if spec is None:
        return None
    from cdrf_bake.io.envmap import load_env

    return load_env(spec)


def mixture(lut):
    """The material model of a material table (v axis curvature) whose ambient goes through its Gaussians
    (cdrf_bake.model.ambient_profile.mixture is not None), or None: a generic table, Burley's continuum."""
    from cdrf_bake.model.ambient_profile import mixture as gaussians

    model = getattr(lut, "profile", None) if lut is not None and lut.v_axis == "curvature" else None
    return model if model is not None and gaussians(model) is not None else None


def frame(up_axis: str = "Y", rotate_deg: float = 0.0) -> np.ndarray:
    """(3, 3) map-to-world rotation: world = frame @ map (see the module docstring)."""
    a = np.radians(float(rotate_deg))
    c, s = np.cos(a), np.sin(a)
    turn = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # about map +Y: +X towards +Z by a
    return (_Z_UP if up_axis == "Z" else np.eye(3)) @ turn


def project(image: np.ndarray, world_from_map: np.ndarray, bands: int = 2, intensity: float = 1.0) -> np.ndarray:
    """(count(bands), 3) float64 radiance SH of the lat-long ``image`` (H, W, 3) in the world frame."""
    return intensity * sh.project_equirect(image, bands, world_from_map)


def lookup(image: np.ndarray, world_dirs: np.ndarray, world_from_map: np.ndarray) -> np.ndarray:
    """(..., 3) float64 radiance of ``image`` along unit world directions, bilinear (see the docstring)."""
    h, w, _ = image.shape
    d = np.asarray(world_dirs, dtype=np.float64) @ world_from_map  # map = frame^T world
    phi = np.arctan2(d[..., 2], d[..., 0])
    elev = np.arcsin(np.clip(d[..., 1], -1.0, 1.0))
    x = (phi + np.pi) / (2 * np.pi) * w - 0.5          # column c has its centre at phi = 2 pi (c + 0.5) / W - pi
    y = (np.pi / 2 - elev) / np.pi * h - 0.5           # row r at elevation pi / 2 - pi (r + 0.5) / H
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    img = np.asarray(image, dtype=np.float64)

    def at(yy, xx):
        return img[np.clip(yy, 0, h - 1).astype(np.int64), np.mod(xx, w).astype(np.int64)]

    return ((1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1))
            + fy * ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1)))


def camera_rays(camera, size: tuple[int, int], ortho_fov_deg: float = 30.0) -> np.ndarray:
    """(H, W, 3) unit world directions of the preview camera's pixel rays (row 0 at the top).

    An orthographic camera's rays are parallel (one colour of background): its background is seen
    through a perspective camera of ``ortho_fov_deg`` on the shorter axis instead.
    """
    pw, ph = size
    sx = -1 + 2 * (np.arange(pw) + 0.5) / pw
    sy = 1 - 2 * (np.arange(ph) + 0.5) / ph
    sx, sy = np.broadcast_arrays(sx[None, :], sy[:, None])
    if camera.ortho:
        t = float(np.tan(np.radians(ortho_fov_deg) / 2))
        tx, ty = (t * pw / ph, t) if pw >= ph else (t, t * ph / pw)
    else:
        tx, ty = camera.half_extent
    d = camera.forward + sx[..., None] * tx * camera.right + sy[..., None] * ty * camera.up
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


CHECK_SAMPLES = 128   # covered pixels the check integrates (about 20 ms each at 64 x 128)
CHECK_HEIGHT = 64     # the brute force's map height: the map reduced by whole factors down to this


def check(render, image: np.ndarray, domain: str = "line", samples: int = CHECK_SAMPLES, model=None,
          sigma0_m=None) -> dict:
    """``preview --check``: a preview's ambient pixels against two CPU references, at the normals and
    sigma the GPU shaded with (render: a PreviewRender with env_sh and the light off).  model: the material
    model a ``stats["env"]["model"] == "gaussians"`` render shaded the ambient through (:func:`mixture`), with
    the asset's ``sigma0_m`` (the render's sigma is sigma0 |kappa|): the references are then the model's
    (cdrf_bake.model.ambient_profile.ambient over each).

    Both at ``samples`` covered CDRF pixels evenly spaced in raster order:

    * ``shade_sh``: cdrf_bake.model.ambient.shade_sh on the same SH (exact A_l(sigma)): what the
      snippet's fitted functions approximate; max abs difference.
    * ``brute_force``: the kernel integrated over every texel of the map (the map reduced by whole
      factors, solid-angle weighted, to at most CHECK_HEIGHT rows; model.ambient_reference.convolve_per_point): max
      and RMS, the SH truncation.
      ``lambert_rms``: the Lambert panel (sigma = 0) against the same CDRF integral, for scale.
    Values in the preview's units (radiance of an albedo-1 surface, times the intensity).
    """
    from cdrf_bake.model.ambient import shade_sh
    from cdrf_bake.model.ambient_reference import convolve_per_point, downsample

    stats = render.stats["env"]
    if render.env_sh is None or stats["light"]:
        raise ValueError("check needs an environment render without the directional light")
    width = render.image.shape[1] // len(render.panels)
    cdrf_at = render.panels.index("cdrf") * width
    mask = render.mask[:, cdrf_at:cdrf_at + width]
    normals = render.normal[mask].astype(np.float64)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    sigma = render.sigma[mask].astype(np.float64)
    cdrf = render.image[:, cdrf_at:cdrf_at + width][mask].astype(np.float64)
    out = {"pixels": int(mask.sum()), "bands": stats["bands"]}
    if not mask.any():
        return out
    pick = np.unique(np.linspace(0, len(normals) - 1, min(samples, len(normals))).astype(np.int64))
    if stats.get("model") == "gaussians":
        from cdrf_bake.model.ambient_profile import ambient

        s0 = np.asarray(sigma0_m, dtype=np.float64)
        kappa = np.where(s0 > 0, sigma[pick] / np.where(s0 > 0, s0, 1.0), 0.0)

        def through(one):  # the model's ambient from a one-Gaussian reference at the picked points
            return ambient(model, kappa, one)
    else:
        def through(one):
            return one(sigma[pick])
    exact = through(lambda s: shade_sh(render.env_sh, normals[pick], s, domain)) / np.pi
    out["shade_sh_max"] = float(np.abs(cdrf[pick] - exact).max())
    h = image.shape[0]
    factor = min(f for f in range(1, h + 1) if h % f == 0 and h // f <= CHECK_HEIGHT) if h > CHECK_HEIGHT else 1
    small = downsample(image, factor) if factor > 1 else np.asarray(image, dtype=np.float64)
    ref = through(lambda s: convolve_per_point(small, normals[pick] @ frame_of(render), s, domain))
    ref *= stats["intensity"] / np.pi
    diff = cdrf[pick] - ref
    out.update(samples=len(pick), map=[small.shape[1], small.shape[0]], brute_force_max=float(np.abs(diff).max()),
               brute_force_rms=float(np.sqrt(np.mean(diff ** 2))), reference_mean=float(ref.mean()))
    if "lambert" in render.panels:
        at = render.panels.index("lambert") * width
        lam = render.image[:, at:at + width][mask].astype(np.float64)[pick]
        out["lambert_rms"] = float(np.sqrt(np.mean((lam - ref) ** 2)))
    return out


def frame_of(render) -> np.ndarray:
    """The map-to-world rotation a preview render used (its stats' up axis and rotation)."""
    stats = render.stats["env"]
    return frame(stats.get("up_axis", "Y"), stats["rotate_deg"])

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


def frame(up_axis: str = "Y", rotate_deg: float = 0.0) -> np.ndarray:
    """(3, 3) map-to-world rotation: world = frame @ map (see the module docstring)."""
    a = np.radians(float(rotate_deg))
    c, s = np.cos(a), np.sin(a)
    turn = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # about map +Y: +X towards +Z by a
    return (_Z_UP if up_axis == "Z" else np.eye(3)) @ turn


def project(image: np.ndarray, world_from_map: np.ndarray, bands: int = 2, intensity: float = 1.0) -> np.ndarray:
    """(count(bands), 3) float64 radiance SH of the lat-long ``image`` (H, W, 3) in the world frame."""
    h, w, _ = image.shape
    dirs, omega = sh.equirect_directions(h, w)
    y = sh.basis(dirs @ world_from_map.T, bands) * omega[..., None]
    return intensity * np.einsum("hwk,hwc->kc", y, np.asarray(image, dtype=np.float64))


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

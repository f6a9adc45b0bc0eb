"""Real spherical harmonics up to band 3, and distant lighting stored as their coefficients.

Conventions (those of three.js's ``SphericalHarmonics3`` and of Ramamoorthi and Hanrahan's
irradiance paper, extended to band 3; most engines' probes use them or differ only in order):

* coefficient ``i = l (l + 1) + m`` for ``m = -l .. l``: band 0 is index 0, band 1 indices 1-3
  (``y, z, x``), band 2 indices 4-8 (``xy, yz, 3z^2 - 1, xz, x^2 - y^2``), band 3 indices 9-15;
* real and orthonormal over the unit sphere, every constant positive (the Condon-Shortley phase is
  folded in, as the tests check against scipy's complex ``sph_harm_y``);
* directions are unit vectors in the scene's own axes (glTF: +Y up); nothing here prefers an axis.

A distant light ``L(omega)`` has radiance coefficients ``L_lm = int L(omega) Y_lm(omega) domega``
(:func:`project_equirect` for a latitude-longitude map); band ``l`` of any zonal kernel then scales
by its zonal coefficient (cdrf_bake.model.ambient).

Latitude-longitude maps (equirectangular, the layout of .hdr/.exr environments and of three.js's
``equirectUv``): row 0 is the top (+Y), column ``c`` at longitude ``phi = 2 pi (c + 0.5) / W - pi``
measured from +X towards +Z, so direction ``(cos e cos phi, sin e, cos e sin phi)`` at elevation
``e``.  Each pixel's solid angle is exact for its latitude band, ``dphi (sin e_top - sin e_bottom)``.
"""

from __future__ import annotations

import numpy as np

L_MAX = 3


def count(l_max: int) -> int:
    """Coefficients in bands 0..l_max: ``(l_max + 1)^2``."""
    return (l_max + 1) ** 2


def _check_l_max(l_max) -> None:
    if not (isinstance(l_max, (int, np.integer)) and 0 <= l_max <= L_MAX):
        from cdrf_bake.core.errors import InputError

        raise InputError(f"SH bands must be 0 to {L_MAX} (got {l_max!r})")


#: the constants of each basis function, in coefficient order (see the module docstring)
CONSTANTS = (
    0.5 / np.sqrt(np.pi),
    *(np.sqrt(3 / (4 * np.pi)),) * 3,
    0.5 * np.sqrt(15 / np.pi), 0.5 * np.sqrt(15 / np.pi), 0.25 * np.sqrt(5 / np.pi),
    0.5 * np.sqrt(15 / np.pi), 0.25 * np.sqrt(15 / np.pi),
    0.25 * np.sqrt(35 / (2 * np.pi)), 0.5 * np.sqrt(105 / np.pi), 0.25 * np.sqrt(21 / (2 * np.pi)),
    0.25 * np.sqrt(7 / np.pi), 0.25 * np.sqrt(21 / (2 * np.pi)), 0.25 * np.sqrt(105 / np.pi),
    0.25 * np.sqrt(35 / (2 * np.pi)),
)


def basis(dirs, l_max: int = 2) -> np.ndarray:
    """``Y_i(dir)`` for i < count(l_max): shape ``dirs.shape[:-1] + (count(l_max),)``.

    dirs: (..., 3) unit vectors (not renormalised here).
    """
    _check_l_max(l_max)
    d = np.asarray(dirs, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    polys = [np.ones_like(x), y, z, x,
             x * y, y * z, 3 * z * z - 1, x * z, x * x - y * y,
             y * (3 * x * x - y * y), x * y * z, y * (5 * z * z - 1), z * (5 * z * z - 3),
             x * (5 * z * z - 1), z * (x * x - y * y), x * (x * x - 3 * y * y)]
    k = count(l_max)
    return np.stack([c * p for c, p in zip(CONSTANTS[:k], polys[:k])], axis=-1)


def band_of(l_max: int) -> np.ndarray:
    """The band ``l`` of each coefficient: (count(l_max),) int."""
    return np.concatenate([np.full(2 * l + 1, l) for l in range(l_max + 1)])


def equirect_directions(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre directions (H, W, 3) and exact solid angles (H, W) of a latitude-longitude map."""
    rows = np.arange(height)
    e_top = np.pi / 2 - np.pi * rows / height
    e_bottom = np.pi / 2 - np.pi * (rows + 1) / height
    e = 0.5 * (e_top + e_bottom)
    phi = 2 * np.pi * (np.arange(width) + 0.5) / width - np.pi
    ce = np.cos(e)[:, None]
    dirs = np.stack(np.broadcast_arrays(ce * np.cos(phi)[None, :], np.sin(e)[:, None], ce * np.sin(phi)[None, :]),
                    axis=-1)
    omega = (2 * np.pi / width) * (np.sin(e_top) - np.sin(e_bottom))
    return dirs, np.broadcast_to(omega[:, None], (height, width)).copy()


def project_equirect(image, l_max: int = 2, world_from_map=None) -> np.ndarray:
    """Radiance coefficients ``L_lm`` of a latitude-longitude map: (count(l_max), C) float64.

    image: (H, W) or (H, W, C) radiance, linear, finite and >= 0 (checked by the readers);
    world_from_map: None, or a (3, 3) rotation placing the map in another frame (world = R @ map):
    the coefficients are then the world's (each pixel's direction rotated, the map not resampled).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    dirs, omega = equirect_directions(img.shape[0], img.shape[1])
    if world_from_map is not None:
        dirs = dirs @ np.asarray(world_from_map, dtype=np.float64).T
    y = basis(dirs, l_max) * omega[..., None]
    return np.einsum("hwk,hwc->kc", y, img)


def evaluate(coeffs, dirs, band_weights=None) -> np.ndarray:
    """``sum_i w_l(i) c_i Y_i(dir)``: shape ``dirs.shape[:-1] + (C,)``.

    coeffs: (K, C) with K = count(l_max); band_weights: None (1 for every band), (l_max + 1,), or
    per point and channel ``dirs.shape[:-1] + (C, l_max + 1)``.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    k = c.shape[0]
    l_max = int(round(np.sqrt(k))) - 1
    if count(l_max) != k:
        raise ValueError(f"{k} coefficients is not a whole number of bands")
    y = basis(dirs, l_max)                                    # (..., K)
    if band_weights is None:
        return y @ c
    w = np.asarray(band_weights, dtype=np.float64)
    if w.ndim == 1:
        return y @ (c * w[band_of(l_max)][:, None])
    wk = w[..., band_of(l_max)]                               # (..., C, K)
    return np.einsum("...k,kc,...ck->...c", y, c, wk)

"""Brute-force reference: the CDRF integrated over a whole environment map, no SH, no fit.

For a normal ``n`` and blur ``sigma`` the shaded value under distant light ``L`` is

    E(n) = int L(omega) f(angle(n, omega), sigma) domega

(the CDRF's kernel, cdrf_bake.model.cdrf.reflectance, as a zonal kernel; at ``sigma = 0`` the
irradiance).  Here it is a sum over every pixel of a latitude-longitude map (cdrf_bake.model.sh's
layout and exact pixel solid angles) -- the oracle the SH functions, the environment-map path and the
Lambert / three-normal heuristics are measured against.

Accuracy: ``f`` is tabulated per ``sigma`` on ``TABLE_NODES`` angles in [0, pi] (a node at pi / 2,
where the clamped cosine turns over) from the closed form and interpolated linearly: below 1e-8
away from the terminator at sigma = 0, and below 5e-5 within one node of it.  The map's own
quadrature (one point per pixel) dominates and is second order: on a band-limited sky the error is
1.5e-4 of the mean at 64 x 128 and a quarter of that at 128 x 256 (tests/test_ambient_reference.py);
on Blender's CC0 courtyard map (a small bright sun) 64 x 128 and 128 x 256 differ by 1.2e-3 of the
mean at sigma = 0, 2e-4 at sigma = 1.

Cost: one arccos and one interpolation per (normal, pixel) pair, in chunks of ``CHUNK`` pairs;
4096 normals against a 64 x 128 map take about a second per distinct sigma.
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.model.cdrf import reflectance
from cdrf_bake.model.sh import equirect_directions

TABLE_NODES = 32768 + 1          # odd: pi / 2 is a node
CHUNK = 1 << 22                  # (normal, pixel) pairs per block


def kernel_table(sigma: float, domain: str = "line") -> tuple[np.ndarray, np.ndarray]:
    """(theta, f(theta, sigma)) on TABLE_NODES angles in [0, pi]."""
    theta = np.linspace(0.0, np.pi, TABLE_NODES)
    return theta, reflectance(theta, float(sigma), domain)


def downsample(image, factor: int) -> np.ndarray:
    """A lat-long map reduced by an integer ``factor`` in both axes, each block the solid-angle
    weighted mean of its pixels (so the integral of every light is kept)."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    h, w, c = img.shape
    if factor < 1 or h % factor or w % factor:
        raise ValueError(f"factor {factor} does not divide the map's {h} x {w}")
    _, omega = equirect_directions(h, w)
    weighted = (img * omega[..., None]).reshape(h // factor, factor, w // factor, factor, c).sum(axis=(1, 3))
    area = omega.reshape(h // factor, factor, w // factor, factor).sum(axis=(1, 3))
    return weighted / area[..., None]


def _pixels(image, normals) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pixel directions (P, 3), radiance times solid angle (P, C), normals (N, 3)) of a lat-long map."""
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    h, w, c = img.shape
    dirs, omega = equirect_directions(h, w)
    light = img.reshape(-1, c) * omega.reshape(-1, 1)
    return dirs.reshape(-1, 3), light, np.asarray(normals, dtype=np.float64).reshape(-1, 3)


def convolve(image, normals, sigma, domain: str = "line") -> np.ndarray:
    """``E(n)`` for every normal: (N, C) float64.

    image: (H, W, C) or (H, W) lat-long radiance; normals: (N, 3) unit vectors; sigma: radians,
    a scalar or one per channel (C,).
    """
    dirs, light, n = _pixels(image, normals)
    c = light.shape[1]
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (c,))
    out = np.zeros((n.shape[0], c))
    step = max(1, CHUNK // dirs.shape[0])
    for value in np.unique(sig):
        channels = np.flatnonzero(sig == value)
        theta_t, f_t = kernel_table(value, domain)
        for lo in range(0, n.shape[0], step):
            cos = np.clip(n[lo: lo + step] @ dirs.T, -1.0, 1.0)
            f = np.interp(np.arccos(cos), theta_t, f_t)
            out[lo: lo + step, channels] = f @ light[:, channels]
    return out


def convolve_per_point(image, normals, sigma, domain: str = "line", nodes: int = 4097) -> np.ndarray:
    """:func:`convolve` with a sigma of its own for every normal and channel: (N, C) float64.

    sigma: (N, C) radians.  Each (point, channel) gets its kernel tabulated on ``nodes`` angles
    (linear interpolation: below 2e-5 at sigma >= 0.01, the clamped cosine's own kink at sigma = 0
    below 1e-3 of it within one node of the terminator); for many equal sigmas use :func:`convolve`.
    """
    dirs, light, n = _pixels(image, normals)
    c = light.shape[1]
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n.shape[0], c))
    theta = np.linspace(0.0, np.pi, nodes)
    step_theta = np.pi / (nodes - 1)
    out = np.zeros((n.shape[0], c))
    block = max(1, CHUNK // (4 * dirs.shape[0]))
    for lo in range(0, n.shape[0], block):
        t = np.arccos(np.clip(n[lo: lo + block] @ dirs.T, -1.0, 1.0)) / step_theta   # (B, P) in nodes
        i0 = np.minimum(t.astype(np.int64), nodes - 2)
        frac = t - i0
        rows = np.arange(i0.shape[0])[:, None]
        for ch in range(c):
            table = reflectance(theta[None, :], sig[lo: lo + block, ch, None], domain)      # (B, nodes)
            f = table[rows, i0] * (1 - frac) + table[rows, i0 + 1] * frac
            out[lo: lo + block, ch] = f @ light[:, ch]
    return out

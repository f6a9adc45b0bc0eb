"""The analytic UV sphere the preview and compare tests render: radius R = 4 mm (64 x 40, 4992
faces, analytic vertex normals), its curvature 1/R at every vertex, sigma0 = 2, 1, 0.5 mm in R, G, B
(sigma = 0.5, 0.25, 0.125 rad); and a constant curvature texture."""

from __future__ import annotations

import numpy as np

from cdrf_bake.io.asset import ExportAsset

R = 4e-3
SIGMA0 = (2e-3, 1e-3, 0.5e-3)
N_LON, N_LAT = 64, 40


def uv_sphere(r: float, n_lon: int = N_LON, n_lat: int = N_LAT):
    """Positions, analytic normals, UVs (u = longitude, v = latitude, bottom-left), CCW faces.

    Longitude 0 faces +z and grows towards +x; latitude grows towards +y (north = v = 1).
    """
    lon = np.linspace(0, 2 * np.pi, n_lon + 1)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    n = np.stack([np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)], -1).reshape(-1, 3)
    uv = np.stack([lo / (2 * np.pi), (la + np.pi / 2) / np.pi], -1).reshape(-1, 2)
    idx = np.arange((n_lat + 1) * (n_lon + 1)).reshape(n_lat + 1, n_lon + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1)[1:].reshape(-1, 3),    # no triangle on the south pole row
                            np.stack([a, c, d], -1)[:-1].reshape(-1, 3)])  # nor on the north pole row
    return n * r, n, uv, faces


def sphere_asset(r: float = R, offset=(0.0, 0.0, 0.0), **kw) -> ExportAsset:
    p, n, uv, f = uv_sphere(r)
    fields = dict(curvature=np.full((len(p), 1), 1 / r), scales_m=(0.0,), sigma0_m=SIGMA0, channel_scale=(0, 0, 0))
    fields.update(kw)
    return ExportAsset(p + np.asarray(offset), n, uv, f, **fields)


def constant_texture(value: float, shape=(32, 64, 1)) -> np.ndarray:
    return np.full(shape, value, np.float32)

"""Analytic test surfaces with their exact curvature at every vertex.

Each generator returns (vertices (n,3) float64, faces (m,3) int64, H, k1, k2),
curvatures in 1/length with outward normals (convex positive).  Vertices lie on
the exact surface (reprojected after jitter or decimation), so the oracle is the
analytic value at that very point.
"""

from __future__ import annotations

import functools

import numpy as np
import trimesh


def _compact(v, f):
    used = np.unique(f)
    remap = -np.ones(len(v), np.int64)
    remap[used] = np.arange(len(used))
    return v[used], remap[f].astype(np.int64)


def _decimate(v, f, faces):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(v, f))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=faces, qualitythr=0.3, preservenormal=True,
                                                optimalplacement=True, planarquadric=False)
    m = ms.current_mesh()
    return m.vertex_matrix().copy(), m.face_matrix().astype(np.int64)


def _jittered_icosphere(faces, axes, seed, finer=2.0):
    """Icosphere with `finer` times the faces, jittered, decimated to `faces` (irregular).

    The decimation costs seconds at 100k faces and several tests ask for the same mesh (a sphere of
    any radius is the unit one scaled), so each (faces, axes, seed, finer) is made once per process;
    the caller gets its own copies."""
    v, f = _jittered_icosphere_once(int(faces), tuple(float(a) for a in axes), int(seed), float(finer))
    return v.copy(), f.copy()


@functools.lru_cache(maxsize=16)
def _jittered_icosphere_once(faces, axes, seed, finer):
    sub = int(np.ceil(np.log(finer * faces / 20) / np.log(4)))
    ico = trimesh.creation.icosphere(subdivisions=sub)
    a = np.asarray(axes, float)
    v = ico.vertices * a
    edge = np.linalg.norm(v[ico.edges_unique[:, 0]] - v[ico.edges_unique[:, 1]], axis=1).mean()
    v = v + np.random.default_rng(seed).normal(scale=0.08 * edge, size=v.shape)
    v /= np.sqrt(((v / a) ** 2).sum(1))[:, None]
    v, f = _decimate(v, ico.faces, faces)
    v /= np.sqrt(((v / a) ** 2).sum(1))[:, None]
    return _compact(v, f)


def sphere(r=1.0, faces=20_000, seed=0):
    v, f = _jittered_icosphere(faces, (1, 1, 1), seed)
    k = np.full(len(v), 1 / r)
    return v * r, f, k, k.copy(), k.copy()


def hemisphere(r=1.0, faces=20_000, seed=0):
    """Open upper hemisphere (z > 0) of a decimated sphere: boundary along the equator."""
    v, f = _jittered_icosphere(2 * faces, (1, 1, 1), seed, finer=1.5)
    v, f = _compact(v, f[(v[f][:, :, 2] > 0).all(1)])
    k = np.full(len(v), 1 / r)
    return v * r, f, k, k.copy(), k.copy()


def random_sphere(r=1.0, faces=20_000, seed=0):
    """Convex hull of random points on the sphere: very irregular (slivers)."""
    p = np.random.default_rng(seed).normal(size=(faces // 2 + 2, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    h = trimesh.convex.convex_hull(p)
    k = np.full(len(h.vertices), 1 / r)
    return np.asarray(h.vertices) * r, np.asarray(h.faces, np.int64), k, k.copy(), k.copy()


def ellipsoid(axes=(1.0, 0.7, 0.5), faces=20_000, seed=0):
    a = np.asarray(axes, float)
    v, f = _jittered_icosphere(faces, a, seed)
    a2 = (a ** 2).prod()
    s = ((v ** 2) / a ** 4).sum(1)
    h = ((a ** 2).sum() - (v ** 2).sum(1)) / (2 * a2 * s ** 1.5)
    k = 1 / (a2 * s ** 2)
    d = np.sqrt(np.maximum(h * h - k, 0))
    return v, f, h, h + d, h - d


def _grid(nu, nv, jit, rng, wrap_u, wrap_v):
    """Jittered parametric grid in [0,1)^2 with random diagonals -> (u, w, faces)."""
    iu, iv = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    u = (iu + rng.uniform(-jit, jit, iu.shape) * (wrap_u or 1)) / (nu if wrap_u else nu - 1)
    w = (iv + rng.uniform(-jit, jit, iv.shape) * (wrap_v or 1)) / (nv if wrap_v else nv - 1)
    if not wrap_u:
        u = np.clip(u, 0, 1)
    if not wrap_v:
        w = np.clip(w, 0, 1)
    cu, cv = (nu if wrap_u else nu - 1), (nv if wrap_v else nv - 1)
    i, j = np.meshgrid(np.arange(cu), np.arange(cv), indexing="ij")
    i, j = i.ravel(), j.ravel()
    idx = lambda a, b: (a % nu) * nv + (b % nv)  # noqa: E731
    a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
    flip = rng.random(len(a)) < 0.5
    f1 = np.where(flip[:, None], np.c_[a, b, c], np.c_[a, b, d])
    f2 = np.where(flip[:, None], np.c_[a, c, d], np.c_[b, c, d])
    return u.ravel(), w.ravel(), np.r_[f1, f2].astype(np.int64)


def torus(ring=1.0, tube=0.375, faces=20_000, seed=0, jitter=0.3):
    rng = np.random.default_rng(seed)
    nv = int(round(np.sqrt(faces / 2 * tube / ring)))
    nu = int(round(faces / 2 / nv))
    u, w, f = _grid(nu, nv, jitter, rng, True, True)
    u, w = 2 * np.pi * u, 2 * np.pi * w
    v = np.c_[(ring + tube * np.cos(w)) * np.cos(u), (ring + tube * np.cos(w)) * np.sin(u), tube * np.sin(w)]
    k1 = np.full(len(v), 1 / tube)
    k2 = np.cos(w) / (ring + tube * np.cos(w))
    return v, f, (k1 + k2) / 2, k1, k2


def cylinder(r=1.0, length=2.0, faces=20_000, seed=0, jitter=0.3):
    """Open cylinder along z (boundary at both ends): H = 1/(2r), k1 = 1/r, k2 = 0."""
    rng = np.random.default_rng(seed)
    nv = int(round(np.sqrt(faces / 2 * length / (2 * np.pi * r))))
    nu = int(round(faces / 2 / max(nv - 1, 1)))
    u, w, f = _grid(nu, nv, jitter, rng, True, False)
    u = 2 * np.pi * u
    v = np.c_[r * np.cos(u), r * np.sin(u), length * (w - 0.5)]
    n = len(v)
    return v, f, np.full(n, 0.5 / r), np.full(n, 1 / r), np.zeros(n)


def plane(size=1.0, faces=20_000, seed=0, jitter=0.3):
    """Flat square in z = 0 with a boundary: every curvature is 0."""
    rng = np.random.default_rng(seed)
    n = int(round(np.sqrt(faces / 2))) + 1
    u, w, f = _grid(n, n, jitter, rng, False, False)
    v = np.c_[size * u, size * w, np.zeros_like(u)]
    z = np.zeros(len(v))
    return v, f, z, z.copy(), z.copy()


def normal_noise(v, f, fraction=0.01, seed=1):
    """Move each vertex of an origin-centred sphere along its radius by N(0, fraction * mean edge)."""
    edge = np.linalg.norm(v[f] - v[np.roll(f, 1, 1)], axis=2).mean()
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    return v + n * np.random.default_rng(seed).normal(scale=fraction * edge, size=(len(v), 1))


def relative_error(estimate, exact):
    """|estimate - exact| / |exact| (exact must be nonzero)."""
    return np.abs(estimate - exact) / np.abs(exact)

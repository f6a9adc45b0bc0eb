"""A tangent-space normal map of the source on the low poly's atlas (glTF ``normalTexture``).

Each covered texel holds the source surface's normal, found by the same transfer as the curvature
(:func:`cdrf_bake.geometry.bake.bake`: a cage ray -- along the asset's own interpolated normal, the
frame's N, as the measurement's truth casts it, where the curvature casts along the low poly's
area-weighted vertex normals -- the source's
unit normals interpolated over the face it hits and renormalised), expressed in the low poly's
tangent frame at that sample and encoded RGB = 0.5 n + 0.5 (linear: glTF 2.0 3.9.3).

The frame is what a glTF renderer builds (the Khronos sample viewer, three.js): per vertex the
normal N, the MikkTSpace tangent T (:mod:`cdrf_bake.geometry.tangents`) and B = w N x T; the three
interpolated linearly over the face and each normalised.  The texel's coefficients c solve
[T B N] c = n_source (the frame need not be orthogonal), made unit, so that the renderer's
normalize(c_x T + c_y B + c_z N) is the source's normal again (:func:`decode`).  +Y is B
(OpenGL / glTF / MikkTSpace convention; a DirectX engine flips G).  A low poly that is its own
source bakes c = (0, 0, 1), RGB (0.5, 0.5, 1), everywhere.

The frame's inputs are the asset's own: its split vertices (one normal, UV and tangent each), so
the map is only valid with the normals and tangents it was baked against (:class:`NormalMap`
carries the tangents for the TANGENT attribute).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.core.threads import threads
from cdrf_bake.geometry.bake import BakeOptions, BakeStats, bake
from cdrf_bake.geometry.tangents import mikktspace
from cdrf_bake.geometry.transfer import corner_source

__all__ = ["Frames", "NormalMap", "bake_normal_map", "decode", "encode", "to_tangent_space"]

_ENCODE_ROWS = 1 << 16  # texels per block of encode (cache-sized temporaries)


class NormalMap(NamedTuple):
    image: np.ndarray     # (H, W, 3) float32 in [0, 1]: RGB = 0.5 c + 0.5, row 0 = top of the UV square
    coverage: np.ndarray  # (H, W) bool, texels covered by a chart
    tangents: np.ndarray  # (m, 3, 4) float64 MikkTSpace tangent and sign per low-poly corner
    stats: BakeStats


class Frames:
    """Per low-poly face, the affine UV -> (N, T, B) maps, x = A + u Bu + v Bv per vector (unnormalised,
    as a rasterizer interpolates them); :meth:`at` normalises each.  Off a face (ring texels) the maps
    extrapolate its plane, as the bake's point and normal do."""

    def __init__(self, corner_uv: np.ndarray, corner_normals: np.ndarray, tangents: np.ndarray):
        n = np.asarray(corner_normals, np.float64)
        t = tangents[..., :3]
        b = tangents[..., 3:] * np.cross(n, t)                      # per vertex, as the sample viewer does
        table = _affine(np.asarray(corner_uv, np.float64), np.concatenate([n, t, b], axis=2))
        self.a, self.bu, self.bv = (np.ascontiguousarray(table[:, i]) for i in range(3))  # (m, 9) each

    def at(self, faces: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit (N, T, B), each (k, 3), at UV (u, v) on faces (k,)."""
        x = self.a[faces]                                           # A + u Bu + v Bv, in place
        x += u[:, None] * self.bu[faces]
        x += v[:, None] * self.bv[faces]
        return _unit(x[:, 0:3]), _unit(x[:, 3:6]), _unit(x[:, 6:9])


def _affine(corner_uv: np.ndarray, corner_x: np.ndarray) -> np.ndarray:
    """(m, 3, D) rows [A, Bu, Bv] of x(u, v) = A + u Bu + v Bv over each face's UV triangle."""
    uv0 = corner_uv[:, 0]
    du1, du2 = corner_uv[:, 1] - uv0, corner_uv[:, 2] - uv0
    det = du1[:, 0] * du2[:, 1] - du2[:, 0] * du1[:, 1]
    det = np.where(det != 0, det, np.inf)  # zero UV area: never rasterized; its corner 0's value
    g1 = np.stack([du2[:, 1], -du2[:, 0]], 1) / det[:, None]      # gradients of barycentrics 1, 2
    g2 = np.stack([-du1[:, 1], du1[:, 0]], 1) / det[:, None]
    x0, e1, e2 = corner_x[:, 0], corner_x[:, 1] - corner_x[:, 0], corner_x[:, 2] - corner_x[:, 0]
    bu = g1[:, :1] * e1 + g2[:, :1] * e2
    bv = g1[:, 1:] * e1 + g2[:, 1:] * e2
    return np.stack([x0 - uv0[:, :1] * bu - uv0[:, 1:] * bv, bu, bv], axis=1)


def to_tangent_space(n: np.ndarray, nn: np.ndarray, t: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k, 3) unit coefficients c with normalize(c_x t + c_y b + c_z nn) = n; (0, 0, 0) where n is zero
    (a ring lookup that found nothing) and c = (0, 0, 1) where the frame is degenerate."""
    # Cramer's rule on the columns T, B, N (3.4x a batched np.linalg.solve on 2M texels, within 1e-15)
    bxn = np.cross(b, nn)
    det = _dot(t, bxn)
    ok = np.abs(det) > 1e-9
    c = np.stack([_dot(n, bxn), _dot(t, np.cross(n, nn)), _dot(t, np.cross(b, n))], axis=1)
    c = np.where(ok[:, None], c / np.where(ok, det, 1.0)[:, None], 0.0)
    c[~ok & (_dot(n, n) > 0)] = (0.0, 0.0, 1.0)
    return _unit(c)


def encode(c: np.ndarray) -> np.ndarray:
    """(..., 3) unit tangent-space normals -> float32 RGB in [0, 1] (0.5 c + 0.5); zero vectors (padding
    left empty) -> (0.5, 0.5, 1), the unperturbed normal."""
    c = np.asarray(c)
    flat = c.reshape(-1, 3)
    out = np.empty(flat.shape, np.float32)

    from cdrf_bake.geometry.normalmap_kernels import encode_rows

    def run(s: slice) -> None:  # rows are independent: blocks on two threads write disjoint rows
        encode_rows(flat[s], out[s])  # zero rows (padding left empty): the unperturbed normal

    blocks = [slice(a, a + _ENCODE_ROWS) for a in range(0, len(flat), _ENCODE_ROWS)]
    with ThreadPoolExecutor(threads(2)) as ex:
        list(ex.map(run, blocks))
    return out.reshape(c.shape)


def decode(frames: Frames, faces: np.ndarray, u: np.ndarray, v: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """(k, 3) unit world normals a glTF renderer shades with: normalize(c_x T + c_y B + c_z N), c = 2 rgb - 1."""
    nn, t, b = frames.at(np.asarray(faces), np.asarray(u, np.float64), np.asarray(v, np.float64))
    c = 2.0 * np.asarray(rgb, np.float64) - 1.0
    return _unit(c[:, :1] * t + c[:, 1:2] * b + c[:, 2:3] * nn)


def bake_normal_map(low: Mesh, corner_normals: np.ndarray, source: Mesh, source_normals: np.ndarray | None = None,
                    opts: BakeOptions = BakeOptions(), cage: float | None = None, progress=None,
                    texels=None) -> NormalMap:
    """Bake the source's normals into a tangent-space normal map on ``low``'s atlas (module docstring).

    low: the asset's mesh with corner_uv (bottom-left origin), metres; corner_normals (m, 3, 3) unit: the
    normals the asset exports (the frame's N).  source: the full-resolution mesh; source_normals (n, 3)
    unit per source vertex, or None to take ``source.corner_normals`` (hard edges kept: a lookup
    interpolates a face's own corner normals, cdrf_bake.geometry.transfer.corner_source).
    opts, cage, progress, texels: as :func:`cdrf_bake.geometry.bake.bake` (supersamples average the unit
    tangent-space normals, then renormalise; texels: the curvature bake's lookups, used when the rays
    are the same: cast along ``corner_normals`` on the same atlas and source triangles).  Raises InputError for bad inputs.
    """
    if low.corner_uv is None:
        raise InputError("normal map: the low-poly mesh has no UVs: unwrap it first (--uv xatlas)")
    m = len(low.faces)
    cn = np.asarray(corner_normals, np.float64)
    if cn.shape != (m, 3, 3):
        raise InputError(f"normal map: corner normals must be (faces, 3, 3) = ({m}, 3, 3) (got {cn.shape})")
    src, values = _source_normals(source, source_normals)
    tangents = mikktspace(low.vertices, low.faces, cn, low.corner_uv)
    frames = Frames(low.corner_uv, cn, tangents)

    from cdrf_bake.geometry.normalmap_kernels import tangent_coefficients

    def per_sample(faces, u, v, vals):  # to_tangent_space(_unit(vals), *frames.at(faces, u, v)), compiled
        out = np.empty((len(faces), 3))
        tangent_coefficients(frames.a, frames.bu, frames.bv, faces, u, v, np.ascontiguousarray(vals), out)
        return out

    # rays along the asset's own normals (the frame's N), as the measurement's truth casts them: the
    # low poly's vertex normals can point elsewhere by degrees where it is coarse, and over a cage of
    # millimetres that is another source point
    baked = bake(low, src, values, opts, cage=cage, progress=progress, per_sample=per_sample, ray_normals=cn,
                 texels=texels)
    return NormalMap(encode(baked.image), baked.coverage, tangents, baked.stats)


def _source_normals(source: Mesh, source_normals) -> tuple[Mesh, np.ndarray]:
    """The mesh and the (vertices, 3) values the lookup interpolates: per-vertex normals, or the
    input's corner normals on a triangle soup."""
    if source_normals is not None:
        nrm = np.asarray(source_normals, np.float64)
        if nrm.shape != (len(source.vertices), 3):
            raise InputError(f"normal map: source normals must be (vertices, 3) = ({len(source.vertices)}, 3) "
                             f"(got {nrm.shape})")
        return source, nrm
    if source.corner_normals is None:
        raise InputError("normal map: the source has no normals: pass its fitted normals")
    soup, values = corner_source(source, np.zeros((len(source.vertices), 1)))
    return soup, values[:, 1:]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product over the last axis."""
    return np.einsum("...i,...i->...", a, b)


def _unit(x: np.ndarray) -> np.ndarray:
    ln = np.sqrt(_dot(x, x))[..., None]  # einsum: 7x np.linalg.norm on millions of rows
    return np.where(ln > 1e-300, x / np.where(ln > 1e-300, ln, 1.0), 0.0)

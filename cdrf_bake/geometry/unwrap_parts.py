"""The unwrap's parts and relaid faces: what :mod:`cdrf_bake.geometry.unwrap` gives xatlas as
separate meshes, and the faces it lays out again after xatlas.

* :func:`partition` cuts a mesh into :func:`part_count` spatially compact parts (recursive median
  splits of the face centroids along the longest axis, ties broken by face index), which the
  unwrap gives xatlas as meshes of one atlas: xatlas charts each in a task of its own thread
  pool, and growing charts costs more than linearly in the faces.
* :func:`stretched` finds the faces xatlas laid out nearly flat (L-infinity stretch above
  STRETCH_MAX), :func:`relay` gives them isometric triangles of their own in the UV mesh that
  the unwrap re-packs.

Conventions: faces (m, 3) in the mesh's order, face index arrays sorted int64; UV meshes in
texels, (k, 2) float32 vertices and (m, 3) corner indices.
"""

from __future__ import annotations

import math

import numpy as np

from cdrf_bake.geometry.uvcheck import face_stretch

# Charts are computed per part of about PART_FACES faces (xatlas charts each mesh of one atlas in
# its own task, and growing charts costs more than linearly in the faces), at most MAX_PARTS;
# meshes below 1.5 PART_FACES stay one mesh.  Measured on the dragon's 20k-face low poly
# (docs/unwrap-and-bake.md): xatlas CPU 0.53x at 4 parts, 0.42x at 8, with more charts and seams.
PART_FACES = 5000
MAX_PARTS = 16
STRETCH_MAX = 2.0      # L-infinity stretch of a face above which it is laid out again on its own


def part_count(faces: int) -> int:
    """Parts the chart computation is split into for a mesh of ``faces`` faces (1: one mesh).

    From the face count only, never the core count: the atlas must not depend on the machine."""
    return int(min(MAX_PARTS, max(1, round(faces / PART_FACES))))


def partition(positions: np.ndarray, faces: np.ndarray, parts: int) -> list[np.ndarray]:
    """Face indices (sorted, int64) of ``parts`` spatially compact parts covering every face once.

    Recursive median split of the face centroids along the longest axis of their bounding box,
    each side getting faces in proportion to the parts it will hold; ties in the coordinate are
    broken by face index, so the parts depend on the positions and face order only.
    """
    centroid = np.asarray(positions, np.float64)[np.asarray(faces, np.int64)].mean(axis=1)
    out: list[np.ndarray] = []

    def split(idx: np.ndarray, k: int) -> None:
        if k == 1 or len(idx) < 2:
            out.append(np.sort(idx))
            return
        c = centroid[idx]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        order = idx[np.lexsort((idx, c[:, axis]))]
        left = len(idx) * (k // 2) // k
        split(order[:left], k // 2)
        split(order[left:], k - k // 2)

    split(np.arange(len(faces), dtype=np.int64), max(1, int(parts)))
    return out


def stretched(vertices: np.ndarray, faces: np.ndarray, corner_uv: np.ndarray) -> np.ndarray:
    """(m,) bool: faces whose L-infinity stretch exceeds STRETCH_MAX (NaN, zero area, is not)."""
    linf = face_stretch(vertices, faces, corner_uv)[1]
    return np.nan_to_num(linf, nan=0.0) > STRETCH_MAX


def relay(texel_uv: np.ndarray, index: np.ndarray, faces_mask: np.ndarray, vertices: np.ndarray,
           faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The UV mesh (texel_uv (k, 2), index (m, 3)) with the masked faces laid out as isometric
    triangles of their own (new UV vertices) at the atlas's mean texel density, each at its first
    corner's old place, counter-clockwise; the other faces unchanged."""
    uv = np.asarray(texel_uv, np.float64)[index]
    q = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]
    area3 = 0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1)
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area2 = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    density = math.sqrt(area2.sum() / area3.sum())  # texels per metre
    q = q[faces_mask]
    e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
    l1 = np.linalg.norm(e1, axis=1)
    x = (e2 * e1).sum(1) / l1
    y = np.sqrt(np.maximum((e2 * e2).sum(1) - x * x, 0.0))
    tri = np.zeros((len(q), 3, 2))
    tri[:, 1, 0], tri[:, 2, 0], tri[:, 2, 1] = l1, x, y
    tri = tri * density + uv[faces_mask, :1]
    out = np.array(index, np.int64)
    out[faces_mask] = len(texel_uv) + np.arange(3 * len(q)).reshape(-1, 3)
    return np.concatenate([np.asarray(texel_uv, np.float32), tri.reshape(-1, 2).astype(np.float32)]), out

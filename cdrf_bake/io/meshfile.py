"""Write a Mesh as OBJ, PLY, STL, OFF or GLB (via trimesh), atomically.

Corner UVs become per-vertex UVs by splitting vertices where their corners
disagree (a UV seam), which is what those formats store.  Positions are metres,
as everywhere inside: OBJ/PLY/STL/OFF carry no unit, glTF is metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.files import atomic_path
from cdrf_bake.core.mesh import Mesh

FORMATS = (".obj", ".ply", ".stl", ".off", ".glb")


def split_seams(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(vertices, faces, uv) with one vertex per distinct (position, UV) corner; uv None without UVs."""
    index, faces, uv = split_seams_index(mesh)
    return mesh.vertices[index], faces, uv


def split_seams_index(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(index (k,), faces (m, 3), uv (k, 2) | None): split vertex i is ``mesh.vertices[index[i]]``.

    Split vertices come in the order of their first use by the faces, so the
    output is stable; without UVs nothing is split.  Only ``corner_uv`` splits
    (see :func:`split_uv_sets` for both UV sets).
    """
    index, faces, (uv,) = _split(mesh.faces, len(mesh.vertices), [mesh.corner_uv])
    return index, faces, uv


def split_uv_sets(mesh: Mesh, normals: np.ndarray | None = None):
    """(index (k,), faces (m, 3), uv (k, 2) | None, uv_material (k, 2) | None), split on both UV sets.

    A vertex is split wherever its corners disagree in ``corner_uv`` or in ``material_uv`` (the
    input's own UVs), so each split vertex has one value of each.  uv_material is None when the
    mesh has no material UVs or they are the curvature's (``Mesh.uv_sets_shared``: one set then).
    Order as :func:`split_seams_index`; with one set the two agree.  With corner ``normals``
    (m, 3, 3) vertices split where those differ too (hard edges), and a fifth item, (k, 3) normals.
    """
    material = None if mesh.material_uv is None or mesh.uv_sets_shared else mesh.material_uv
    index, faces, split = _split(mesh.faces, len(mesh.vertices), [mesh.corner_uv, material, normals])
    return (index, faces, *split) if normals is not None else (index, faces, *split[:2])


def _split(faces: np.ndarray, n_vertices: int, sets: list) -> tuple[np.ndarray, np.ndarray, list]:
    """Split vertices where any of the corner ``sets`` (each (m, 3, c) or None: UVs, normals) disagree."""
    given = [u for u in sets if u is not None]
    if not given:
        return np.arange(n_vertices), faces, [None] * len(sets)
    corners = np.column_stack([faces.reshape(-1, 1).astype(np.float64)] + [u.reshape(3 * len(faces), -1) for u in given])
    key, first, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # keep the file order of first use: stable output
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    key = key[order]
    out, col = [], 1
    for u in sets:
        width = 0 if u is None else u.shape[-1]
        out.append(None if u is None else key[:, col:col + width])
        col += width
    return key[:, 0].astype(np.int64), rank[inverse.reshape(-1)].reshape(-1, 3), out


def write_mesh(path: str | Path, mesh: Mesh) -> Path:
    """Write ``mesh`` to ``path``; the format comes from the suffix."""
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise InputError(f"{path}: mesh output must end in {', '.join(FORMATS)}")
    v, f, uv = split_seams(mesh)
    tm = trimesh.Trimesh(v, f, process=False)
    if uv is not None and suffix in (".obj", ".glb", ".ply"):
        tm.visual = trimesh.visual.TextureVisuals(uv=uv)
    with atomic_path(path) as tmp:
        data = tm.export(file_type=suffix[1:])
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return path

"""Per-vertex fields (curvature) on a mesh, written as .npz for code or .ply for MeshLab/Blender.

.npz arrays: vertices (n, 3) float64 metres, faces (m, 3) int64, mean_curvature, k1, k2
(n, S) float64 1/m, scales (S,) float64 metres.  The zip members carry a fixed
timestamp so the same input gives byte-identical files (np.savez stamps the clock).

.ply (binary little-endian, via trimesh): vertex properties mean_curvature_<j>,
k1_<j>, k2_<j> for scale j of `scales` (in order), and `quality` = the mean
curvature at the first scale, which MeshLab colours by directly.  PLY positions
are float32; use .npz for full precision.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.files import atomic_path

FORMATS = (".npz", ".ply")


def write_fields(path: str | Path, vertices: np.ndarray, faces: np.ndarray,
                 fields: dict[str, np.ndarray], scales: np.ndarray) -> Path:
    """Write vertices, faces, (n, S) fields and their scales to .npz or .ply (by suffix)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise InputError(f"{path}: output must end in {' or '.join(FORMATS)}")
    arrays = {"vertices": np.asarray(vertices, np.float64), "faces": np.asarray(faces, np.int64),
              **{k: np.asarray(v, np.float64) for k, v in fields.items()},
              "scales": np.asarray(scales, np.float64)}
    with atomic_path(path) as tmp:
        if suffix == ".npz":
            _write_npz(tmp, arrays)
        else:
            _write_ply(tmp, arrays, fields)
    return path


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())


def _write_ply(path: Path, arrays: dict[str, np.ndarray], fields: dict[str, np.ndarray]) -> None:
    import trimesh

    mesh = trimesh.Trimesh(arrays["vertices"], arrays["faces"], process=False)
    for name, values in fields.items():
        for j in range(values.shape[1]):
            mesh.vertex_attributes[f"{name}_{j}"] = np.ascontiguousarray(values[:, j], np.float64)
    first = next(iter(fields.values()))
    mesh.vertex_attributes["quality"] = np.ascontiguousarray(first[:, 0], np.float32)
    path.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding="binary", include_attributes=True))

"""The binary side of a glTF file for :mod:`cdrf_bake.io.gltf_read`: the container (.glb chunks, or a
.gltf's buffers by URI), buffer views (EXT_meshopt_compression / KHR_meshopt_compression decoded with
the ``meshoptimizer`` package), accessors (any componentType, normalized integers as
KHR_mesh_quantization uses them, byteStride, sparse) and KHR_draco_mesh_compression primitives (DracoPy).

A file reference (buffer or image URI, sidecar name) is read only when it is a relative path inside
the asset's folder: absolute paths, ``..`` and URI schemes other than ``data:`` are refused
(:func:`local_file`).
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError
from cdrf_bake.io.gltf import _CHUNK_BIN, _CHUNK_JSON, _COMPONENTS, _GLB_MAGIC, _GLB_VERSION, _TYPES

_MESHOPT = ("EXT_meshopt_compression", "KHR_meshopt_compression")
DRACO = "KHR_draco_mesh_compression"
_NORMALIZE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0, 5125: 4294967295.0}
_MAX_COUNT = 1 << 28  # elements per accessor: refuse a count that would need gigabytes


def local_file(folder: Path, name: str, what: str) -> Path:
    """The file a relative reference names inside ``folder``, by the input rule of cdrf_bake.io.refs
    (symlinks followed); InputError for an absolute path, one that escapes (``..``, a symlink out),
    a URI with a scheme (``file:``, ``http:``) or a drive letter."""
    from cdrf_bake.io.refs import check

    ref = check(Path(folder) / "asset", name, what) if name and not name.startswith("data:") else None
    if ref is None or ref.refused or ref.path is None:
        why = ref.refused if ref is not None and ref.refused else "not a file name"
        raise InputError(f"{what} {name!r} is not a relative path inside the asset's folder ({why}; "
                         "absolute paths, '..' and URI schemes are not read)")
    return ref.path


def data_uri(uri: str) -> bytes:
    head, _, body = uri.partition(",")
    return base64.b64decode(body) if head.endswith(";base64") else unquote(body).encode("latin-1")


def read_container(path: Path) -> tuple[dict, list]:
    """(glTF JSON, the bytes of each buffer; None for a buffer without data, e.g. a meshopt fallback)."""
    data = path.read_bytes()
    if path.suffix.lower() == ".glb" or data[:4] == _GLB_MAGIC:
        if len(data) < 20 or data[:4] != _GLB_MAGIC:
            raise InputError("not a GLB file (bad magic)")
        version, length = struct.unpack_from("<II", data, 4)
        if version != _GLB_VERSION or length > len(data):
            raise InputError(f"GLB version {version}, length {length} of {len(data)} bytes: truncated or not glTF 2")
        chunks, off = {}, 12
        while off + 8 <= length:
            size, kind = struct.unpack_from("<II", data, off)
            if off + 8 + size > length:
                raise InputError("truncated GLB chunk")
            chunks.setdefault(kind, data[off + 8: off + 8 + size])
            off += 8 + size
        if _CHUNK_JSON not in chunks:
            raise InputError("GLB without a JSON chunk")
        doc = json.loads(chunks[_CHUNK_JSON].decode("utf-8"))
        glb_bin = chunks.get(_CHUNK_BIN)
    else:
        doc, glb_bin = json.loads(data.decode("utf-8")), None
    blobs = []
    for i, buf in enumerate(doc.get("buffers", [])):
        uri = buf.get("uri")
        if uri is None:  # only buffer 0 may be the GLB's BIN chunk; others hold no data (meshopt fallbacks)
            blob = glb_bin if i == 0 else None
            if blob is None:
                blobs.append(None)
                continue
        elif uri.startswith("data:"):
            blob = data_uri(uri)
        else:
            file = local_file(path.parent, unquote(uri), "buffer uri")
            try:
                blob = file.read_bytes()
            except OSError as e:
                raise InputError(f"cannot read buffer {uri}: {e.strerror or e}") from None
        if len(blob) < int(buf["byteLength"]):
            raise InputError(f"buffer {i} holds {len(blob)} of its {buf['byteLength']} bytes")
        blobs.append(blob)
    return doc, blobs


# --- buffer views and accessors -----------------------------------------------------

class GltfData:
    """The document's buffer views (decompressed on first use) and accessors."""

    def __init__(self, doc: dict, blobs: list) -> None:
        self.doc, self.blobs, self._views = doc, blobs, {}

    def blob(self, index: int):
        blob = self.blobs[index]
        if blob is None:
            raise InputError(f"buffer {index} holds no data (a meshopt fallback buffer or no uri)")
        return blob

    def view(self, index: int) -> bytes:
        """The bytes of buffer view ``index`` (meshopt-decoded when the view is compressed)."""
        if index not in self._views:
            view = self.doc["bufferViews"][index]
            ext = next((view["extensions"][k] for k in _MESHOPT if k in (view.get("extensions") or {})), None)
            if ext is not None:
                self._views[index] = _meshopt(self.blob(int(ext["buffer"])), ext)
            else:
                blob, off, n = self.blob(int(view["buffer"])), int(view.get("byteOffset", 0)), int(view["byteLength"])
                if off < 0 or n < 0 or off + n > len(blob):
                    raise InputError(f"bufferView {index} reaches past its buffer")
                self._views[index] = bytes(memoryview(blob)[off: off + n])
        return self._views[index]

    def elements(self, view_index: int, offset: int, count: int, dtype: np.dtype, ncomp: int,
                 packed: bool = False) -> np.ndarray:
        """(count, ncomp) ``dtype`` elements from a view at ``offset`` (its byteStride unless ``packed``)."""
        view = self.doc["bufferViews"][view_index]
        data = self.view(view_index)
        size = dtype.itemsize * ncomp
        stride = size if packed else int(view.get("byteStride") or size)
        end = offset + (count - 1) * stride + size if count else offset
        if not 0 <= count <= _MAX_COUNT or offset < 0 or stride < size or end > len(data):
            raise InputError(f"an accessor reaches past bufferView {view_index}")
        return np.ndarray((count, ncomp), dtype, buffer=data, offset=offset, strides=(stride, dtype.itemsize)).copy()

    def accessor(self, index: int, floats: bool = True) -> np.ndarray:
        """(count, components) of accessor ``index``: float64 (normalized integers mapped to [-1, 1] /
        [0, 1] as KHR_mesh_quantization says) or, with floats=False, int64 (indices)."""
        acc = self.doc["accessors"][index]
        ctype, ncomp, count = int(acc["componentType"]), _TYPES[acc["type"]], int(acc["count"])
        dtype = np.dtype(_COMPONENTS[ctype])
        if "bufferView" in acc:
            raw = self.elements(int(acc["bufferView"]), int(acc.get("byteOffset", 0)), count, dtype, ncomp)
        elif 0 <= count <= _MAX_COUNT:
            raw = np.zeros((count, ncomp), dtype)
        else:
            raise InputError(f"accessor {index} has count {count}")
        sparse = acc.get("sparse")
        if sparse:
            n, ind, val = int(sparse["count"]), sparse["indices"], sparse["values"]
            where = self.elements(int(ind["bufferView"]), int(ind.get("byteOffset", 0)), n,
                                  np.dtype(_COMPONENTS[int(ind["componentType"])]), 1, packed=True)[:, 0]
            values = self.elements(int(val["bufferView"]), int(val.get("byteOffset", 0)), n, dtype, ncomp, packed=True)
            if n and (where.min() < 0 or where.max() >= count):
                raise InputError(f"accessor {index}: a sparse index is out of range")
            raw[where.astype(np.int64)] = values
        return _numbers(raw, ctype, bool(acc.get("normalized")), floats)


def _numbers(raw: np.ndarray, ctype: int, normalized: bool, floats: bool) -> np.ndarray:
    if raw.dtype.kind == "f":
        with np.errstate(invalid="ignore"):  # a NaN in the file is refused by the caller, not warned about here
            return raw.astype(np.float64)
    if normalized:  # glTF 2.0 section 3.11: signed c / (2^(n-1) - 1) clamped at -1, unsigned c / (2^n - 1)
        return np.maximum(raw.astype(np.float64) / _NORMALIZE[ctype], -1.0)
    return raw.astype(np.float64 if floats else np.int64)


def _meshopt(blob, ext: dict) -> bytes:
    """The decoded bytes of an EXT_meshopt_compression / KHR_meshopt_compression view (count x byteStride)."""
    try:
        import meshoptimizer as mo
    except ImportError:
        raise DependencyError("reading an EXT_meshopt_compression buffer needs meshoptimizer: "
                              "pip install meshoptimizer") from None
    off, n = int(ext.get("byteOffset", 0)), int(ext["byteLength"])
    count, stride, mode = int(ext["count"]), int(ext["byteStride"]), ext.get("mode")
    source = bytes(memoryview(blob)[off: off + n])
    if off < 0 or len(source) != n:
        raise InputError("an EXT_meshopt_compression view reaches past its buffer")
    filters = {"OCTAHEDRAL": (mo.decode_filter_oct, (4, 8)), "QUATERNION": (mo.decode_filter_quat, (8,)),
               "EXPONENTIAL": (mo.decode_filter_exp, tuple(range(4, 257, 4)))}
    kind = ext.get("filter", "NONE")
    if kind != "NONE" and (mode != "ATTRIBUTES" or kind not in filters or stride not in filters[kind][1]):
        # the C filters trust the stride (a wrong one writes past the buffer): check it as the spec states it
        raise InputError(f"EXT_meshopt_compression filter {kind!r} with mode {mode!r} and byteStride {stride} "
                         "is not supported")
    try:
        if mode == "ATTRIBUTES":
            out = mo.decode_vertex_buffer(count, stride, source, dtype=np.dtype(f"V{stride}"))  # raw bytes
            if kind != "NONE":
                out = filters[kind][0](out, count, stride)
            return out.tobytes()
        if mode in ("TRIANGLES", "INDICES"):
            decode = mo.decode_index_buffer if mode == "TRIANGLES" else mo.decode_index_sequence
            return decode(count, stride, source).view(np.uint8)[: count * stride].tobytes()
    except (ValueError, RuntimeError) as e:
        raise InputError(f"cannot decode an EXT_meshopt_compression view ({e})") from None
    raise InputError(f"EXT_meshopt_compression mode {mode!r} is not ATTRIBUTES, TRIANGLES or INDICES")


def texture_transform(uv: np.ndarray, transform: dict | None) -> np.ndarray:
    """(k, 2) glTF-frame UVs (top-left origin) with a KHR_texture_transform applied: T * R * S (its README's
    worked example fixes the rotation's sense)."""
    if not transform:
        return uv
    ox, oy = (float(v) for v in transform.get("offset", (0.0, 0.0)))
    sx, sy = (float(v) for v in transform.get("scale", (1.0, 1.0)))
    r = float(transform.get("rotation", 0.0))
    u, v = uv[:, 0] * sx, uv[:, 1] * sy
    return np.column_stack([np.cos(r) * u + np.sin(r) * v + ox, -np.sin(r) * u + np.cos(r) * v + oy])


def draco_primitive(data: GltfData, prim: dict) -> tuple[dict, np.ndarray]:
    """({attribute: (n, c) float64}, (m, 3) int64 faces) of a KHR_draco_mesh_compression primitive."""
    try:
        import DracoPy
    except ImportError:
        raise DependencyError("reading a Draco-compressed primitive needs DracoPy: pip install DracoPy") from None
    ext = prim["extensions"][DRACO]
    try:
        mesh = DracoPy.decode(data.view(int(ext["bufferView"])))
    except Exception as e:  # DracoPy raises its own exception classes
        raise InputError(f"cannot decode a KHR_draco_mesh_compression primitive ({e})") from None
    attrs = {}
    for name, uid in ext["attributes"].items():
        found = mesh.get_attribute_by_unique_id(int(uid))
        if found is None:
            raise InputError(f"the Draco data holds no attribute {uid} ({name})")
        values = np.asarray(found["data"])
        values = values.reshape(len(values), -1)
        acc = data.doc["accessors"][prim["attributes"][name]] if name in prim["attributes"] else {}
        attrs[name] = _numbers(values, int(acc.get("componentType", 5126)), bool(acc.get("normalized")), True)
    return attrs, np.asarray(mesh.faces, np.int64).reshape(-1, 3)

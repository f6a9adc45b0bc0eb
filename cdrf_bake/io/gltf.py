"""glTF 2.0 for a baked ExportAsset, both ways: the writer (.glb, or .gltf with a .bin sidecar,
by suffix) and the reader the preview uses to load a baked asset back.

Both speak one fixed layout (docs/asset-schema.md is the reference), with the constants below
shared by the two halves:

* one scene, one node named ``asset.name`` (with a -90 degree rotation about X when the
  asset is Z-up: glTF is Y-up; vertex data stays as given), one mesh, one primitive;
* attributes POSITION (min/max), NORMAL, TEXCOORD_0 (glTF v = 1 - our bottom-left v),
  _CURVATURE (FLOAT SCALAR/VEC2/VEC3/VEC4: mean curvature in 1/m at the first 1..4
  scales); UNSIGNED_INT indices; mode TRIANGLES; material 0;
* material 0: white pbrMetallicRoughness fallback (metallic 0, roughness 0.5) and
  ``extras.cdrf`` = ``asset.cdrf_params()`` plus ``curvature_png_texture``, the index of
  the texture holding the embedded 16-bit curvature PNG.  No core material slot takes
  curvature, so that texture is referenced only from extras and the validator reports it
  as UNUSED_OBJECT (an info).  The EXR curvature and the LUT are sidecars named in
  ``extras.cdrf.textures`` by relative URI.

Writing (:func:`write_gltf`, :func:`build_gltf`, :func:`glb_bytes`) is direct JSON + one
binary buffer (no library): every view 4-byte aligned, chunks padded (JSON with spaces,
BIN with zeros), keys in a fixed order, so the same asset gives the same bytes.

Reading (:func:`load_asset`) is a small reader of the JSON and BIN chunks (no scene-graph
library: the layout is fixed).  It accepts what the writer writes: the node's only
transform may be the Z-up rotation (read back as up_axis "Z"; vertex data is the asset's
own), TEXCOORD_0's v is turned back to bottom-left, and the curvature EXR (R, G, B =
scales 0..2, scale3.Y, ...; A = coverage) and LUT sidecars are found relative to the file.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path
from urllib.parse import quote

import numpy as np

from cdrf_bake import __version__
from cdrf_bake.core.errors import InputError
from cdrf_bake.core.files import atomic_path, check_output
from cdrf_bake.io.asset import ExportAsset
from cdrf_bake.io.validate import check_asset, plain_params

SUFFIXES = (".glb", ".gltf")
MAX_SCALES = 4  # _CURVATURE is at most a VEC4; extras.cdrf.scales_m still lists every scale

# --- the glTF 2.0 constants both halves use ----------------------------------
_GLB_MAGIC, _GLB_VERSION = b"glTF", 2
_CHUNK_JSON, _CHUNK_BIN = 0x4E4F534A, 0x004E4942  # "JSON", "BIN\0" little-endian
_FLOAT, _UINT = 5126, 5125
# accessor componentType -> numpy dtype (the writer uses FLOAT and UNSIGNED_INT)
_COMPONENTS = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", _UINT: "<u4", _FLOAT: "<f4"}
# accessor type -> components per element, and back
_TYPES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_TYPE_OF = {n: t for t, n in _TYPES.items()}
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_LINEAR, _CLAMP_TO_EDGE = 9729, 33071
_TRIANGLES = 4
# Z-up -> Y-up: quaternion (x, y, z, w) rotating -90 degrees about X, (x, y, z) -> (x, z, -y)
_Z_UP_ROTATION = (-0.7071067811865476, 0.0, 0.0, 0.7071067811865476)


# --- writing -------------------------------------------------------------------
class _Buffer:
    """One binary buffer built view by view, each view starting on a 4-byte boundary."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []

    def add(self, data: bytes, target: int | None = None) -> int:
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        pad = -len(data) % 4
        self.parts.append(data + b"\0" * pad)
        self.size += len(data) + pad
        self.views.append(view)
        return len(self.views) - 1

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def _add_accessor(doc: dict, buf: _Buffer, array: np.ndarray, target: int, min_max: bool = False) -> int:
    """Append an accessor for a (n,) or (n, c) float32 / uint32 array; return its index."""
    array = np.ascontiguousarray(array)
    columns = 1 if array.ndim == 1 else array.shape[1]
    acc = {"bufferView": buf.add(array.tobytes(), target),
           "componentType": _FLOAT if array.dtype == np.float32 else _UINT,
           "count": int(array.shape[0]), "type": _TYPE_OF[columns]}
    if min_max:  # the float32 values themselves, so the validator's exact comparison holds
        acc["min"] = [float(v) for v in np.atleast_1d(array.min(axis=0))]
        acc["max"] = [float(v) for v in np.atleast_1d(array.max(axis=0))]
    doc["accessors"].append(acc)
    return len(doc["accessors"]) - 1


def build_gltf(asset: ExportAsset, curvature_png: bytes | None) -> tuple[dict, bytes]:
    """The glTF JSON document (buffer 0 without ``uri``) and its binary buffer."""
    check_asset(asset)
    doc: dict = {"asset": {"version": "2.0", "generator": f"cdrf-bake {__version__}"},
                 "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"name": asset.name, "mesh": 0}],
                 "meshes": [], "materials": [], "accessors": []}
    if asset.up_axis == "Z":
        doc["nodes"][0]["rotation"] = list(_Z_UP_ROTATION)
    buf = _Buffer()
    f32 = np.float32
    uv = np.asarray(asset.uv, dtype=np.float64)
    curvature = np.asarray(asset.curvature, dtype=f32)[:, :MAX_SCALES]
    attributes = {
        "POSITION": _add_accessor(doc, buf, np.asarray(asset.positions, dtype=f32), _ARRAY_BUFFER, min_max=True),
        "NORMAL": _add_accessor(doc, buf, np.asarray(asset.normals, dtype=f32), _ARRAY_BUFFER),
        "TEXCOORD_0": _add_accessor(doc, buf, np.c_[uv[:, 0], 1.0 - uv[:, 1]].astype(f32), _ARRAY_BUFFER),
        "_CURVATURE": _add_accessor(doc, buf, curvature[:, 0] if curvature.shape[1] == 1 else curvature, _ARRAY_BUFFER),
    }
    indices = _add_accessor(doc, buf, np.asarray(asset.faces, dtype=np.uint32).reshape(-1), _ELEMENT_ARRAY_BUFFER)
    doc["meshes"].append({"name": asset.name, "primitives": [
        {"attributes": attributes, "indices": indices, "material": 0, "mode": _TRIANGLES}]})

    cdrf = plain_params(asset)
    if curvature_png is not None:
        if not curvature_png.startswith(b"\x89PNG\r\n\x1a\n"):
            raise InputError("the curvature PNG passed to write_gltf is not a PNG (bad signature)")
        doc["images"] = [{"name": "curvature", "mimeType": "image/png", "bufferView": buf.add(curvature_png)}]
        doc["samplers"] = [{"magFilter": _LINEAR, "minFilter": _LINEAR, "wrapS": _CLAMP_TO_EDGE, "wrapT": _CLAMP_TO_EDGE}]
        doc["textures"] = [{"name": "curvature_png", "sampler": 0, "source": 0}]
        cdrf["curvature_png_texture"] = 0
    doc["materials"].append({
        "name": f"cdrf_{asset.material}",
        "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.5},
        "extras": {"cdrf": cdrf}})
    doc["buffers"] = [{"byteLength": buf.size}]
    doc["bufferViews"] = buf.views
    return doc, buf.bytes()


def _json_bytes(doc: dict) -> bytes:
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    """A GLB container: 12-byte header, JSON chunk (space-padded), BIN chunk (zero-padded)."""
    text = _json_bytes(doc)
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    return (struct.pack("<4sII", _GLB_MAGIC, _GLB_VERSION, total) + struct.pack("<II", len(text), _CHUNK_JSON) + text
            + struct.pack("<II", len(blob), _CHUNK_BIN) + blob)


def write_gltf(path, asset: ExportAsset, curvature_png: bytes | None) -> list[Path]:
    """Write ``asset`` to ``path`` (.glb, or .gltf + a .bin of the same stem); return the files written.

    curvature_png: the bytes of the 16-bit curvature PNG to embed (None: no image).
    """
    path = check_output(path, SUFFIXES)
    doc, blob = build_gltf(asset, curvature_png)
    if path.suffix.lower() == ".glb":
        data = glb_bytes(doc, blob)
        with atomic_path(path) as tmp:
            tmp.write_bytes(data)
        return [path]
    bin_path = check_output(path.with_suffix(".bin"))
    doc["buffers"][0]["uri"] = quote(bin_path.name)
    text = _json_bytes(doc)
    with atomic_path(bin_path) as tmp_bin, atomic_path(path) as tmp_json:  # both complete before either is renamed
        tmp_bin.write_bytes(blob)
        tmp_json.write_bytes(text)
    return [path, bin_path]


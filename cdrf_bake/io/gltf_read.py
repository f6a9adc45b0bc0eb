"""The reader of a baked glTF asset (.glb, or .gltf with its .bin): :func:`load_asset`, which the
preview uses to load a baked asset back.  The writer is :mod:`cdrf_bake.io.gltf`.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.io.asset import ExportAsset
from cdrf_bake.io.gltf import (_CHUNK_BIN, _CHUNK_JSON, _COMPONENTS, _GLB_MAGIC, _GLB_VERSION, _TRIANGLES, _TYPES,
                               _Z_UP_ROTATION, SUFFIXES)


def load_asset(path) -> tuple:
    """(ExportAsset, curvature image (H, W, S) float32, Lut) of a baked asset.

    path: an output folder (its manifest.json maps role "glb" to the file under
    "outputs") or a .glb / .gltf file.  The curvature image is the sidecar EXR's
    scales (R, G, B, then scale3.Y, ...; as many as it holds, at least up to the
    highest channel_scale), row 0 = top of the UV square; the LUT is the sidecar
    LUT.  Any problem is one InputError naming the file.
    """
    p = Path(path)
    glb = _asset_file(p)
    try:
        doc, blobs = _read_container(glb)
        asset = _asset_from_gltf(doc, blobs)
    except InputError as e:
        raise InputError(f"{glb}: {e}") from None
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as e:
        raise InputError(f"{glb}: not a cdrf-bake glTF asset ({type(e).__name__}: {e})") from None
    image = _read_curvature_exr(glb, asset)
    lut_name = asset.textures.get("lut")
    if not lut_name:
        raise InputError(f"{glb}: extras.cdrf.textures names no lut sidecar")
    from cdrf_bake.io.lutfile import read_lut

    lut = read_lut(glb.parent / lut_name)
    return asset, image, lut


def _asset_file(p: Path) -> Path:
    """The .glb / .gltf behind ``p`` (a file, or a folder with manifest.json)."""
    if p.is_dir():
        manifest = p / "manifest.json"
        try:
            outputs = json.loads(manifest.read_text())["outputs"]
            entry = next(outputs[role] for role in ("glb", "gltf") if role in outputs)
        except FileNotFoundError:
            raise InputError(f"{p} is a folder without manifest.json: pass the .glb itself") from None
        except StopIteration:
            raise InputError(f"{manifest}: the bake wrote no glTF asset (the preview reads glb or gltf; "
                             "bake with --formats glb)") from None
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise InputError(f"{manifest}: no outputs.glb entry ({type(e).__name__}: {e})") from None
        name = (entry.get("path") or entry.get("file")) if isinstance(entry, dict) else entry
        if not isinstance(name, str) or not name:
            raise InputError(f"{manifest}: outputs.glb is not a file name ({entry!r})")
        p = p / name
    if p.suffix.lower() not in SUFFIXES:
        raise InputError(f"{p}: the preview reads a .glb or .gltf asset or an output folder")
    if not p.is_file():
        raise InputError(f"cannot read {p}: no such file")
    return p


def _read_container(path: Path) -> tuple[dict, list[bytes]]:
    """(glTF JSON, the bytes of each buffer) of a .glb or a .gltf."""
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
        if uri is None:
            if glb_bin is None:
                raise InputError(f"buffer {i} has no uri and there is no GLB BIN chunk")
            blob = glb_bin
        elif uri.startswith("data:"):
            blob = base64.b64decode(uri.split(",", 1)[1])
        else:
            try:
                blob = (path.parent / uri).read_bytes()
            except OSError as e:
                raise InputError(f"cannot read buffer {uri}: {e.strerror or e}") from None
        if len(blob) < int(buf["byteLength"]):
            raise InputError(f"buffer {i} holds {len(blob)} of its {buf['byteLength']} bytes")
        blobs.append(blob)
    return doc, blobs


def _read_accessor(doc: dict, blobs: list[bytes], index: int) -> np.ndarray:
    """(count, components) array of accessor ``index`` (float64 for floats, int64 for integers)."""
    acc = doc["accessors"][index]
    if "sparse" in acc or "bufferView" not in acc:
        raise InputError(f"accessor {index}: sparse or buffer-less accessors are not in the cdrf-bake layout")
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = np.dtype(_COMPONENTS[acc["componentType"]])
    ncomp, count = _TYPES[acc["type"]], int(acc["count"])
    stride = int(view.get("byteStride") or dtype.itemsize * ncomp)
    start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
    blob = blobs[view["buffer"]]
    end = start + (count - 1) * stride + dtype.itemsize * ncomp if count else start
    if count < 0 or end > int(view.get("byteOffset", 0)) + int(view["byteLength"]) or end > len(blob):
        raise InputError(f"accessor {index} reaches past its buffer")
    raw = np.ndarray((count, ncomp), dtype, buffer=blob, offset=start, strides=(stride, dtype.itemsize))
    return raw.astype(np.float64 if dtype.kind == "f" else np.int64)


def _asset_from_gltf(doc: dict, blobs: list[bytes]) -> ExportAsset:
    """The ExportAsset of a document in the layout above (KeyError etc. where it is not)."""
    nodes = [n for n in doc.get("nodes", []) if "mesh" in n]
    if len(nodes) != 1:
        raise InputError(f"expected one mesh node, found {len(nodes)}")
    node = nodes[0]
    up_axis = "Y"
    if "rotation" in node and np.allclose(node["rotation"], _Z_UP_ROTATION, atol=1e-6):
        up_axis = "Z"  # build_gltf turns a Z-up asset upright with this node rotation; the data is as baked
    elif "rotation" in node or any(k in node for k in ("matrix", "translation", "scale")):
        raise InputError("the mesh node has a transform other than the Z-up rotation cdrf-bake writes")
    mesh = doc["meshes"][node["mesh"]]
    if len(mesh["primitives"]) != 1:
        raise InputError(f"expected one primitive, found {len(mesh['primitives'])}")
    prim = mesh["primitives"][0]
    if prim.get("mode", _TRIANGLES) != _TRIANGLES:
        raise InputError(f"primitive mode {prim['mode']} is not triangles ({_TRIANGLES})")
    attrs = prim["attributes"]
    missing = [a for a in ("POSITION", "NORMAL", "TEXCOORD_0") if a not in attrs]
    if missing:
        raise InputError(f"the primitive lacks {', '.join(missing)}")
    positions = _read_accessor(doc, blobs, attrs["POSITION"])
    k = len(positions)
    normals = _read_accessor(doc, blobs, attrs["NORMAL"])
    uv = _read_accessor(doc, blobs, attrs["TEXCOORD_0"])
    if positions.shape != (k, 3) or normals.shape != (k, 3) or uv.shape != (k, 2):
        raise InputError("POSITION, NORMAL (VEC3) and TEXCOORD_0 (VEC2) must have one value per vertex")
    uv = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])  # glTF stores 1 - v
    faces = (_read_accessor(doc, blobs, prim["indices"]) if "indices" in prim else np.arange(k)[:, None]).reshape(-1)
    if faces.size % 3 or (faces.size and (faces.min() < 0 or faces.max() >= k)):
        raise InputError(f"indices must be triangles of vertices below {k}")
    material = doc["materials"][prim.get("material", 0)]
    cdrf = (material.get("extras") or {}).get("cdrf")
    if not isinstance(cdrf, dict):
        raise InputError("material has no extras.cdrf block: not written by cdrf-bake")
    if cdrf.get("schema") != "cdrf-bake/1":
        raise InputError(f"extras.cdrf schema {cdrf.get('schema')!r} is not cdrf-bake/1")
    scales = tuple(float(s) for s in cdrf["scales_m"])
    curvature = _read_accessor(doc, blobs, attrs["_CURVATURE"]) if "_CURVATURE" in attrs else np.zeros((k, len(scales)))
    return ExportAsset(
        positions=positions, normals=normals, uv=uv, faces=faces.reshape(-1, 3), curvature=curvature,
        scales_m=scales,
        sigma0_m=tuple(float(s) for s in cdrf["sigma0_m"]),
        channel_scale=tuple(int(i) for i in cdrf["channel_scale"]),
        material=str(cdrf.get("material", "custom")),
        up_axis=up_axis,
        textures={str(a): str(b) for a, b in dict(cdrf.get("textures", {})).items()},
        png_decode=tuple((float(a), float(b)) for a, b in cdrf.get("png_decode", [])),
        lut=dict(cdrf.get("lut", {})),
        name=str(node.get("name") or mesh.get("name") or "mesh"),
    )


def _read_curvature_exr(glb: Path, asset: ExportAsset) -> np.ndarray:
    """(H, W, S) float32 from the curvature EXR sidecar (cdrf_bake.io.textures): R, G, B = scales
    0..2, scale3.Y, ... beyond; A (coverage) is not needed to shade."""
    from cdrf_bake.io.exr import read_exr

    name = asset.textures.get("curvature_exr")
    if not name:
        raise InputError(f"{glb}: extras.cdrf.textures names no curvature_exr sidecar "
                         "(the preview reads the float texture)")
    path = glb.parent / name
    channels, _ = read_exr(path)
    names = [("R", "G", "B")[c] if c < 3 else f"scale{c}.Y" for c in range(max(1, len(asset.scales_m)))]
    needed = names[: max(asset.channel_scale) + 1]
    missing = [c for c in needed if c not in channels]
    if missing:
        raise InputError(f"{path}: curvature EXR lacks channel {', '.join(missing)} "
                         f"(channel_scale {tuple(asset.channel_scale)} of {len(asset.scales_m)} scales)")
    present = names[: next((i for i, c in enumerate(names) if c not in channels), len(names))]
    shapes = {channels[c].shape for c in present}
    if len(shapes) != 1:
        raise InputError(f"{path}: curvature EXR channels differ in size")
    return np.stack([channels[c].astype(np.float32) for c in present], axis=-1)

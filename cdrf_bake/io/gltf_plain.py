"""A plain glTF for trimesh, made from one written by an optimiser: what the mesh reader
(cdrf_bake.io.mesh_gltf) hands trimesh when a file uses what trimesh does not read.

gltf-transform ``optimize`` and gltfpack write EXT_meshopt_compression buffers, KHR_mesh_quantization
accessors (normalized or integer positions, normals and UVs under a node scale) and
KHR_texture_transform on the material's textures (gltfpack's UV dequantisation).  trimesh 4/5 reads
none of the three: a meshopt fallback buffer holds no data, and quantized UVs come out unscaled.
:func:`plain_glb` rewrites such a file as plain data: every mesh primitive's attributes as float32
(meshopt decoded with zeux's ``meshoptimizer``, normalized integers mapped as the glTF spec says,
sparse and strided accessors resolved; Draco primitives decoded with DracoPy), indices as uint32, a
texture transform applied to the UV set its texture samples (and then removed), image views copied.
Skins, morph targets and animations are left out (the bake reads the scene at rest).
"""

from __future__ import annotations

import copy

import numpy as np

from cdrf_bake.io.gltf import _ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER, _Buffer, _add_accessor, glb_bytes
from cdrf_bake.io.gltf_data import DRACO, GltfData, draco_primitive, texture_transform

MESHOPT = ("EXT_meshopt_compression", "KHR_meshopt_compression")
TRANSFORM = "KHR_texture_transform"
REWRITTEN = (*MESHOPT, "KHR_mesh_quantization", TRANSFORM)  # a file using any of these is rewritten
_DROPPED = (*REWRITTEN, DRACO)
_MATERIAL_TEXTURES = (("pbrMetallicRoughness", "baseColorTexture"), ("pbrMetallicRoughness", "metallicRoughnessTexture"),
                      (None, "normalTexture"), (None, "occlusionTexture"), (None, "emissiveTexture"))


def needs_plain(tree: dict) -> bool:
    """Whether trimesh needs the file rewritten (it uses meshopt, quantization or texture transforms)."""
    return bool(set(tree.get("extensionsUsed") or ()) & set(REWRITTEN))


def _texture_infos(material: dict):
    """The material's core textureInfos (base colour first: its UV set is the one the bake keeps)."""
    for group, key in _MATERIAL_TEXTURES:
        holder = (material.get(group) or {}) if group else material
        info = holder.get(key)
        if isinstance(info, dict):
            yield info


def _uv_transforms(material: dict | None) -> dict[int, dict]:
    """{TEXCOORD set: the KHR_texture_transform its first texture applies}, those textureInfos rewritten
    to name the set without the extension (the transform moves into the UV data)."""
    found: dict[int, dict] = {}
    for info in _texture_infos(material or {}):
        ext = info.get("extensions") or {}
        transform = ext.pop(TRANSFORM, None)
        if not ext:
            info.pop("extensions", None)
        if transform is None:
            continue
        n = int(transform.get("texCoord", info.get("texCoord", 0)))
        info["texCoord"] = n
        found.setdefault(n, transform)
    return found


def plain_glb(tree: dict, blobs: list) -> bytes:
    """GLB bytes of ``tree`` (its buffers' bytes in ``blobs``, None for a meshopt fallback) in plain data."""
    data = GltfData(tree, blobs)
    doc = {k: copy.deepcopy(v) for k, v in tree.items()
           if k not in ("accessors", "bufferViews", "buffers", "animations", "skins")}
    doc["accessors"] = []
    buf = _Buffer()
    transforms = [_uv_transforms(m) for m in doc.get("materials", [])]
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            ext = prim.get("extensions") or {}
            if DRACO in ext:
                attrs, faces = draco_primitive(data, prim)
                del ext[DRACO]
            else:
                attrs = {name: data.accessor(int(i)) for name, i in prim.get("attributes", {}).items()}
                faces = data.accessor(int(prim["indices"]), floats=False) if "indices" in prim else None
            by_set = transforms[int(prim["material"])] if "material" in prim and transforms else {}
            out = {}
            for name, values in sorted(attrs.items()):
                if name.startswith(("JOINTS_", "WEIGHTS_")):
                    continue  # skins are not read
                if name.startswith("TEXCOORD_") and int(name[9:]) in by_set:
                    values = texture_transform(values, by_set[int(name[9:])])
                array = values.astype(np.float32)
                out[name] = _add_accessor(doc, buf, array[:, 0] if array.shape[1] == 1 else array, _ARRAY_BUFFER,
                                          min_max=name == "POSITION")
            prim["attributes"] = out
            if faces is not None:
                prim["indices"] = _add_accessor(doc, buf, faces.reshape(-1).astype(np.uint32), _ELEMENT_ARRAY_BUFFER)
            prim.pop("targets", None)
            if not ext:
                prim.pop("extensions", None)
    for image in doc.get("images", []):
        if "bufferView" in image:
            image["bufferView"] = buf.add(data.view(int(image["bufferView"])))
    for node in doc.get("nodes", []):
        for key in ("skin", "weights"):
            node.pop(key, None)
    for key in ("extensionsUsed", "extensionsRequired"):
        if key in doc:
            doc[key] = [e for e in doc[key] if e not in _DROPPED]
            if not doc[key]:
                del doc[key]
    doc["buffers"] = [{"byteLength": buf.size}]
    doc["bufferViews"] = buf.views
    return glb_bytes(doc, buf.bytes())

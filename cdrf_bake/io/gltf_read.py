"""The reader of a baked glTF asset: :func:`load_asset`, which ``cdrf-bake preview`` uses, for the file
cdrf-bake wrote (:mod:`cdrf_bake.io.gltf`, layout in docs/asset-schema.md) and for what real tools
make of it (gltf-transform, gltfpack, Blender's import -> export).

What it reads:

* any scene / node hierarchy (TRS or matrix, parents): each node's world matrix is applied to its
  mesh's positions, and its inverse transpose to the normals (renormalised; winding flipped under a
  mirror).  When every mesh node's world linear part is the Z-up rotation cdrf-bake writes for a Z-up
  asset times a uniform scale (gltfpack's dequantisation adds the scale and a translation), the
  rotation is taken out again: the data come back in the asset's own Z-up frame, up_axis "Z", so the
  preview frames them as it frames the unprocessed asset.  Otherwise everything is applied, up_axis "Y".
* every triangle primitive (mode 4, strips 5 and fans 6) whose material carries ``extras.cdrf``,
  concatenated (tools split and merge primitives); indices optional.
* accessors of any componentType, normalized integers (KHR_mesh_quantization), byteStride, sparse
  accessors; buffer views compressed with EXT_meshopt_compression / KHR_meshopt_compression (the
  ``meshoptimizer`` package, zeux's decoder: ATTRIBUTES / TRIANGLES / INDICES modes and the
  OCTAHEDRAL, QUATERNION and EXPONENTIAL filters); KHR_draco_mesh_compression primitives (DracoPy).
* the curvature texture found by its material slot (the contract of schema cdrf-bake/2):
  ``KHR_materials_diffuse_transmission.diffuseTransmissionTexture``, else
  ``KHR_materials_transmission.transmissionTexture`` (written with a thickness map), else
  ``KHR_materials_volume.thicknessTexture`` (unless ``extras.cdrf.thickness`` says that slot is the
  thickness map's), else ``extras.cdrf.curvature_texture`` (schema 2) or
  ``curvature_png_texture`` (schema 1); its texCoord set is the curvature UVs, with the slot's
  KHR_texture_transform (offset, rotation, scale, texCoord override) applied.  glTF v is turned back
  to our bottom-left v after the transform.  When the curvature reads TEXCOORD_1, TEXCOORD_0 is the
  input's own UV set (ExportAsset.uv_material), with the baseColorTexture's transform applied.
* the curvature image: the EXR sidecar named in ``extras.cdrf.textures`` when it is beside the file
  (float, :func:`_read_curvature_exr`), else that texture's image (a bufferView, a data: URI or a
  relative URI; decoded by :mod:`cdrf_bake.io.image_read`, 16-bit PNG exactly) decoded with
  ``extras.cdrf.png_decode``: curvature_c = offset_c + scale_c * value_c, value in [0, 1].
* the normal map: ``material.normalTexture`` (decoded as above, RGB in [0, 1]) with the TANGENT attribute
  it was baked against (transformed with the node: T by its linear part, w flipped under a mirror); the
  texture must read the curvature's UVs (the same set and KHR_texture_transform, else an InputError).
  Without TANGENT (a tool dropped it) the caller's ``tangent_frame`` rebuilds MikkTSpace tangents, as
  glTF's clients must; without that, or without normalTexture, the file reads as without a normal map.
* :func:`embedded_thickness`: the thickness map behind ``KHR_materials_volume.thicknessTexture`` when
  ``extras.cdrf.thickness`` is there (G x its factor_m, metres), for the preview's transmission term.
* the LUT: the sidecar when it is beside the file, else rebuilt from ``extras.cdrf.lut`` (the generic
  table's size, v_max and domain; stored precision "half" unless the mapping names another), equal
  to the sidecar's values.

A buffer, image or sidecar reference that is absolute, climbs out with ``..`` or has a scheme other
than ``data:`` is refused, not read.  Any problem is one InputError naming the file.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.io.asset import ExportAsset, SourceMaterial
from cdrf_bake.io.gltf import _TRIANGLES, _Z_UP_ROTATION, SUFFIXES
from cdrf_bake.io.gltf_data import DRACO, GltfData, data_uri, draco_primitive, local_file, read_container, \
    texture_transform

SCHEMAS = ("cdrf-bake/1", "cdrf-bake/2")
_STRIP, _FAN = 5, 6
_TRANSFORM = "KHR_texture_transform"
# the material slots that carry the curvature texture, in the order readers look (docs/asset-schema.md)
# diffuse transmission first: every tool that keeps it keeps its texCoord right (prune renumbers a UV set
# and the slot with it); only Blender, which drops diffuse transmission, gets the volume slot's texCoord wrong
# with a thickness map (extras.cdrf.thickness) the volume slot holds the thickness and the curvature is also
# behind the transmission slot, which Blender keeps with its texCoord
_SLOTS = (("KHR_materials_diffuse_transmission", "diffuseTransmissionTexture"),
          ("KHR_materials_transmission", "transmissionTexture"),
          ("KHR_materials_volume", "thicknessTexture"))
_TEXTURE_KEYS = ("curvature_texture", "curvature_png_texture", "curvature_texcoord")  # tools renumber these
_IMAGE_EXTENSIONS = ("EXT_texture_webp", "EXT_texture_avif", "KHR_texture_basisu")
_ZUP_TOL = 1e-5  # a world rotation this close to the Z-up one is it (tools store float32 quaternions)


def load_asset(path, tangent_frame=None) -> tuple:
    """(ExportAsset, curvature image (H, W, S) float32, Lut) of a baked asset.

    path: an output folder (its manifest.json maps role "glb" to the file under "outputs") or a
    .glb / .gltf file.  The curvature image is the sidecar EXR's scales (R, G, B, then scale3.Y, ...;
    as many as it holds, at least up to the highest channel_scale) or the embedded texture's decoded
    channels (one per png_decode pair), row 0 = top of the UV square; the LUT is the sidecar's or the
    one rebuilt from extras.cdrf.lut.  Any problem is one InputError naming the file.

    tangent_frame: what rebuilds the normal map's MikkTSpace frame when the file has a normalTexture but
    no TANGENT (Blender's glTF export writes none unless asked; gltf-transform and gltfpack keep it), as
    glTF tells clients to: cdrf_bake.geometry.tangents.vertex_tangents (io cannot import geometry, so the
    caller hands it in; ``cdrf-bake preview`` does).  None: such a file reads as without a normal map.
    """
    glb = asset_file(Path(path))
    try:
        doc, blobs = read_container(glb)
        data = GltfData(doc, blobs)
        asset, texture = _asset_from_gltf(doc, data)
        image = _curvature_image(glb, doc, data, asset, texture)
        asset = _normal_map(glb, doc, data, asset, tangent_frame)
        lut = _lut(glb, asset)
    except InputError as e:
        raise InputError(f"{glb}: {e}", code=e.code) from None
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, RuntimeError, OverflowError,
            struct.error, zlib.error, np.linalg.LinAlgError) as e:
        raise InputError(f"{glb}: not a cdrf-bake glTF asset ({type(e).__name__}: {e})") from None
    return asset, image, lut


# --- files -----------------------------------------------------------------------

def asset_file(p: Path) -> Path:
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


# --- scene graph -------------------------------------------------------------------

def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


_R_ZUP = _quat_matrix(_Z_UP_ROTATION)  # (x, y, z) -> (x, z, -y): Z-up data made Y-up


def _local_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], float).reshape(4, 4).T  # glTF stores it column-major
    m = np.eye(4)
    m[:3, :3] = _quat_matrix(node.get("rotation", (0, 0, 0, 1))) * np.asarray(node.get("scale", (1, 1, 1)), float)
    m[:3, 3] = node.get("translation", (0, 0, 0))
    return m


def _mesh_nodes(doc: dict) -> list[tuple[int, np.ndarray]]:
    """(node index, 4 x 4 world matrix) of every node with a mesh in the default scene (all roots if none)."""
    nodes = doc.get("nodes", [])
    if doc.get("scenes"):
        roots = doc["scenes"][int(doc.get("scene", 0))].get("nodes", [])
    else:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    found, stack, visits = [], [(int(r), np.eye(4), ()) for r in reversed(roots)], 0
    while stack:
        i, parent, path = stack.pop()
        visits += 1
        if i in path or visits > 1_000_000:
            raise InputError(f"node {i} is its own ancestor (a cycle in the node hierarchy)")
        world = parent @ _local_matrix(nodes[i])
        if not np.isfinite(world).all():
            raise InputError(f"node {i}'s transform is not finite numbers")
        if "mesh" in nodes[i]:
            found.append((i, world))
        stack.extend((int(c), world, path + (i,)) for c in reversed(nodes[i].get("children", [])))
    return found


def _frame(worlds: list[np.ndarray]) -> tuple[str, list[np.ndarray]]:
    """("Z", the matrices with the Z-up rotation taken out) when every world matrix is the Z-up
    rotation times a uniform scale (plus any translation), else ("Y", the matrices as they are)."""
    out = []
    for m in worlds:
        det = float(np.linalg.det(m[:3, :3]))
        s = np.cbrt(det) if det > 0 else 0.0
        if not (s > 0 and np.allclose(m[:3, :3] / s, _R_ZUP, rtol=0, atol=_ZUP_TOL)):
            return "Y", worlds
        z = np.eye(4)
        z[:3, :3] = s * np.eye(3)  # what is left is the uniform scale: snapped, not 1e-8 of rotation noise
        z[:3, 3] = _R_ZUP.T @ m[:3, 3]
        out.append(z)
    return "Z", out


def _transformed(m: np.ndarray, positions: np.ndarray, normals: np.ndarray | None, faces: np.ndarray):
    """Positions, normals (inverse transpose, renormalised) and faces (reversed under a mirror) under ``m``;
    the arrays as they are when ``m`` is the identity."""
    if np.allclose(m, np.eye(4), rtol=0, atol=1e-12):
        return positions, normals, faces
    lin = m[:3, :3]
    det = float(np.linalg.det(lin))
    if not np.isfinite(m).all() or abs(det) < 1e-300:
        raise InputError("a mesh node's world transform is singular or not finite")
    positions = positions @ lin.T + m[:3, 3]
    if normals is not None:
        normals = normals @ np.linalg.inv(lin)
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True).clip(1e-300)
    return positions, normals, (faces[:, ::-1] if det < 0 else faces)


# --- primitives ------------------------------------------------------------------------

def _triangles(prim: dict, data: GltfData, k: int, draco_faces) -> np.ndarray:
    """(m, 3) int64 triangles of a mode 4 / 5 / 6 primitive (strips and fans unrolled, degenerate ones dropped)."""
    mode = int(prim.get("mode", _TRIANGLES))
    if draco_faces is not None:
        idx = draco_faces.reshape(-1)
    elif "indices" in prim:
        idx = data.accessor(int(prim["indices"]), floats=False)[:, 0]
    else:
        idx = np.arange(k)
    if mode == _TRIANGLES:
        if idx.size % 3:
            raise InputError(f"a triangle primitive has {idx.size} indices, not a multiple of 3")
        tri = idx.reshape(-1, 3)
    else:
        t = np.arange(max(idx.size - 2, 0))
        if mode == _STRIP:  # glTF: triangle i is (i, i+1, i+2), with the first two swapped on odd i
            tri = np.stack([idx[t + (t % 2)], idx[t + 1 - (t % 2)], idx[t + 2]], axis=1)
        else:
            tri = np.stack([idx[t + 1], idx[t + 2], np.full_like(t, idx[0] if idx.size else 0)], axis=1)
        tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    if tri.size and (tri.min() < 0 or tri.max() >= k):
        raise InputError(f"indices must be triangles of vertices below {k}")
    return tri.astype(np.int64)


def _vertex_normals(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, for a primitive whose NORMAL a tool dropped."""
    fn = np.cross(positions[faces[:, 1]] - positions[faces[:, 0]], positions[faces[:, 2]] - positions[faces[:, 0]])
    n = np.zeros_like(positions)
    for c in range(3):
        np.add.at(n, faces[:, c], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True).clip(1e-300)


def _slot(material: dict, cdrf: dict) -> tuple[int | None, int, dict | None]:
    """(curvature texture index or None, its TEXCOORD_n, its KHR_texture_transform or None)."""
    ext = material.get("extensions") or {}
    for name, key in _SLOTS:
        info = (ext.get(name) or {}).get(key)
        if name == "KHR_materials_volume" and "thickness" in cdrf:
            continue  # the thickness map's slot, not the curvature's
        if isinstance(info, dict) and "index" in info:
            transform = (info.get("extensions") or {}).get(_TRANSFORM)
            texcoord = int(info.get("texCoord", 0))
            if name == "KHR_materials_volume" and "curvature_texcoord" in cdrf:
                # only Blender drops diffuse transmission, and Blender 5.0 writes thicknessTexture without its
                # texCoord (an exporter typo, `tex_ccord`): the set the bake named wins there
                texcoord = int(cdrf["curvature_texcoord"])
            if transform is not None:
                texcoord = int(transform.get("texCoord", texcoord))
            return int(info["index"]), texcoord, transform
    texcoord = int(cdrf.get("curvature_texcoord", 0))
    for key in ("curvature_texture", "curvature_png_texture"):  # schema 2 extras, then schema 1's
        if cdrf.get(key) is not None:
            return int(cdrf[key]), texcoord, None
    return None, texcoord, None


def _uv(attrs: dict, n: int, transform: dict | None, k: int) -> np.ndarray:
    """(k, 2) bottom-left UVs of TEXCOORD_n with a KHR_texture_transform applied in glTF's top-left frame."""
    name = f"TEXCOORD_{n}"
    if name not in attrs:
        raise InputError(f"the primitive lacks {name}, the curvature texture's UV set (tools drop a UV set that "
                         "no material slot uses: a cdrf-bake/1 asset keeps its curvature only from extras)")
    uv = attrs[name]
    if uv.shape != (k, 2):
        raise InputError(f"{name} must be one VEC2 per vertex")
    uv = texture_transform(uv, transform)
    return np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])


def _base_color_transform(material: dict) -> dict | None:
    """The KHR_texture_transform of the baseColorTexture when it reads TEXCOORD_0 (gltfpack's dequantisation
    of the input's own UVs lives there)."""
    info = (material.get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
    transform = (info.get("extensions") or {}).get(_TRANSFORM)
    if transform and int(transform.get("texCoord", info.get("texCoord", 0))) == 0:
        return transform
    return None


def _read_part(data: GltfData, prim: dict, cdrf: dict, material: dict) -> dict:
    """One primitive's arrays in its mesh's frame: positions, normals (None if absent), uv, uv0, curvature, faces."""
    draco_attrs, draco_faces = draco_primitive(data, prim) if DRACO in (prim.get("extensions") or {}) else ({}, None)
    attrs = {name: draco_attrs[name] if name in draco_attrs else data.accessor(int(i))
             for name, i in prim["attributes"].items()
             if name in draco_attrs or name in ("POSITION", "NORMAL", "TANGENT", "_CURVATURE")
             or name.startswith("TEXCOORD_")}
    if "POSITION" not in attrs:
        raise InputError("the primitive lacks POSITION")
    positions = attrs["POSITION"]
    k = len(positions)
    normals = attrs.get("NORMAL")
    if positions.shape != (k, 3) or (normals is not None and normals.shape != (k, 3)):
        raise InputError("POSITION and NORMAL must be one VEC3 per vertex")
    texture, texcoord, transform = _slot(material, cdrf)
    curvature = attrs.get("_CURVATURE")
    if curvature is not None and len(curvature) != k:
        raise InputError("_CURVATURE must have one value per vertex")
    tangents = attrs.get("TANGENT")
    if tangents is not None and tangents.shape != (k, 4):
        raise InputError("TANGENT must be one VEC4 per vertex")
    return {"positions": positions, "normals": normals, "tangents": tangents, "uv": _uv(attrs, texcoord, transform, k),
            "uv0": _uv(attrs, 0, _base_color_transform(material), k)
            if texcoord != 0 and "TEXCOORD_0" in attrs else None,
            "curvature": curvature, "faces": _triangles(prim, data, k, draco_faces), "texture": texture,
            "texcoord": texcoord}


def _cdrf_primitives(doc: dict) -> list[tuple]:
    """(node index, world matrix, primitive, material, extras.cdrf) of every triangle primitive (modes 4-6)
    whose material carries extras.cdrf, in scene order."""
    found = []
    for node_index, world in _mesh_nodes(doc):
        for prim in doc["meshes"][int(doc["nodes"][node_index]["mesh"])]["primitives"]:
            if int(prim.get("mode", _TRIANGLES)) not in (_TRIANGLES, _STRIP, _FAN) or prim.get("material") is None:
                continue
            material = doc["materials"][int(prim["material"])]
            cdrf = (material.get("extras") or {}).get("cdrf")
            if isinstance(cdrf, dict):
                found.append((node_index, world, prim, material, cdrf))
    return found


def _asset_from_gltf(doc: dict, data: GltfData) -> tuple[ExportAsset, int | None]:
    """(the ExportAsset, the index of its curvature texture or None) of a document."""
    items = _cdrf_primitives(doc)
    if not items:
        raise InputError("no triangle primitive has a material with an extras.cdrf block: not written by cdrf-bake "
                         "(gltfpack keeps extras only with -ke, Blender only with export_extras=True)")
    node_index, _, _, material, cdrf = items[0]
    if cdrf.get("schema") not in SCHEMAS:
        raise InputError(f"extras.cdrf schema {cdrf.get('schema')!r} is not one of {', '.join(SCHEMAS)}")
    same = {k: v for k, v in cdrf.items() if k not in _TEXTURE_KEYS}
    if any({k: v for k, v in item[4].items() if k not in _TEXTURE_KEYS} != same for item in items):
        raise InputError("the file holds primitives of different cdrf-bake assets (their extras.cdrf differ): "
                         "the preview reads one")
    scales = tuple(float(s) for s in cdrf["scales_m"])
    up_axis, worlds = _frame([item[1] for item in items])
    parts = []
    for (_, _, prim, mat, block), world in zip(items, worlds):
        part = _read_part(data, prim, block, mat)
        part["positions"], part["normals"], part["faces"] = _transformed(world, part["positions"], part["normals"],
                                                                         part["faces"])
        if part["normals"] is None:
            part["normals"] = _vertex_normals(part["positions"], part["faces"])
        part["tangents"] = _transformed_tangents(world, part["tangents"])
        parts.append(part)
    starts = np.cumsum([0] + [len(p["positions"]) for p in parts])
    width = max([p["curvature"].shape[1] for p in parts if p["curvature"] is not None], default=len(scales))
    curvature = np.concatenate([p["curvature"] if p["curvature"] is not None and p["curvature"].shape[1] == width
                                else np.zeros((len(p["positions"]), width)) for p in parts])
    uv0 = [p["uv0"] for p in parts]
    if not all(np.isfinite(p[a]).all() for p in parts for a in ("positions", "normals", "uv")):
        raise InputError("POSITION, NORMAL or the curvature UVs hold NaN or infinite values")
    node, pbr = doc["nodes"][node_index], material.get("pbrMetallicRoughness") or {}
    base = tuple(float(v) for v in pbr.get("baseColorFactor", (1.0, 1.0, 1.0, 1.0)))
    asset = ExportAsset(
        positions=np.concatenate([p["positions"] for p in parts]),
        normals=np.concatenate([p["normals"] for p in parts]),
        uv=np.concatenate([p["uv"] for p in parts]),
        faces=np.concatenate([p["faces"] + s for p, s in zip(parts, starts)]).reshape(-1, 3),
        curvature=curvature, scales_m=scales,
        sigma0_m=tuple(float(s) for s in cdrf["sigma0_m"]),
        channel_scale=tuple(int(i) for i in cdrf["channel_scale"]),
        material=str(cdrf.get("material", "custom")),
        up_axis=up_axis,
        textures={str(a): str(b) for a, b in dict(cdrf.get("textures", {})).items()},
        png_decode=tuple((float(a), float(b)) for a, b in cdrf.get("png_decode", [])),
        lut=dict(cdrf.get("lut", {})),
        name=str(node.get("name") or doc["meshes"][int(node["mesh"])].get("name") or "mesh"),
        uv_material=None if any(u is None for u in uv0) else np.concatenate(uv0),
        source_material=SourceMaterial(name=str(material.get("name", "")), base_color=base,
                                       metallic=float(pbr.get("metallicFactor", 1.0)),
                                       roughness=float(pbr.get("roughnessFactor", 1.0))),
        color=tuple(float(c) for c in cdrf.get("color", base[:3])),
        tangents=None if any(p["tangents"] is None for p in parts) else np.concatenate([p["tangents"] for p in parts]),
        profile=cdrf.get("profile") if isinstance(cdrf.get("profile"), dict) else None,
    )
    return asset, parts[0]["texture"]


def _transformed_tangents(m: np.ndarray, tangents: np.ndarray | None) -> np.ndarray | None:
    """(k, 4) float64 tangents under ``m``: xyz by its linear part (renormalised), w by the sign of its
    determinant (the bitangent w N x T is a surface direction: a mirror flips the cross product)."""
    if tangents is None:
        return None
    t = np.asarray(tangents, np.float64)
    lin = m[:3, :3]
    xyz = t[:, :3] @ lin.T
    xyz /= np.linalg.norm(xyz, axis=1, keepdims=True).clip(1e-300)
    w = np.where(t[:, 3] < 0, -1.0, 1.0) * (1.0 if np.linalg.det(lin) > 0 else -1.0)
    if not np.isfinite(xyz).all():
        raise InputError("TANGENT holds NaN or infinite values")
    return np.c_[xyz, w]


def _normal_map(glb: Path, doc: dict, data: GltfData, asset: ExportAsset, tangent_frame=None) -> ExportAsset:
    """``asset`` with its normal map (material.normalTexture, RGB in [0, 1], row 0 = top) and the frame it was
    baked in: the file's TANGENT, else (a tool dropped it) the one ``tangent_frame`` rebuilds, else none of
    them (the file reads as without a normal map)."""
    from dataclasses import replace

    items = _cdrf_primitives(doc)
    slot = items[0][3].get("normalTexture")
    if slot is None or (asset.tangents is None and tangent_frame is None):
        return replace(asset, tangents=None)
    for _, _, _, material, cdrf in items:
        _check_normal_slot(material, cdrf)
    if asset.tangents is None:
        asset = _rebuilt_tangents(asset, tangent_frame)
    from cdrf_bake.io.image_read import decode_image

    rgba = decode_image(*_image_bytes(doc, data, glb.parent, int(slot["index"])))
    return replace(asset, normal_map=rgba[..., :3].astype(np.float32))


def _check_normal_slot(material: dict, cdrf: dict) -> None:
    """InputError unless material.normalTexture reads the curvature's UVs: the same TEXCOORD_n (a tool may
    renumber both) and the same KHR_texture_transform (gltfpack gives both its UV dequantisation), since
    the asset carries one UV set for the two maps."""
    slot = material.get("normalTexture") or {}
    _, texcoord, transform = _slot(material, cdrf)  # the curvature's UV set in this file
    own = (slot.get("extensions") or {}).get(_TRANSFORM)
    own_texcoord = int((own or {}).get("texCoord", slot.get("texCoord", 0)))
    if own_texcoord != texcoord or not np.allclose(_transform_terms(own), _transform_terms(transform),
                                                   rtol=1e-6, atol=1e-9):
        raise InputError(f"material.normalTexture reads TEXCOORD_{own_texcoord}"
                         f"{' with a KHR_texture_transform' if own else ''}, not the curvature's UVs "
                         f"(TEXCOORD_{texcoord}{' with its KHR_texture_transform' if transform else ''}) "
                         "it was baked with")


def _transform_terms(transform: dict | None) -> np.ndarray:
    """(offset u, offset v, rotation, scale u, scale v) of a KHR_texture_transform; None is the identity."""
    t = transform or {}
    return np.r_[np.asarray(t.get("offset", (0.0, 0.0)), float), float(t.get("rotation", 0.0)),
                 np.asarray(t.get("scale", (1.0, 1.0)), float)]


def _rebuilt_tangents(asset: ExportAsset, tangent_frame) -> ExportAsset:
    """``asset`` with the tangents a file without TANGENT implies: glTF 2.0 (3.7.2.1) has clients compute
    MikkTSpace from the positions, normals and the normal texture's UVs.  ``tangent_frame(positions,
    normals, uv, faces) -> (index (k',), faces (m, 3), tangents (k', 4))`` computes it and splits vertices
    whose corners disagree (cdrf_bake.geometry.tangents.vertex_tangents; passed in, as io sits below
    geometry); every per-vertex array follows ``index``."""
    index, faces, tangents = tangent_frame(asset.positions, asset.normals, asset.uv, asset.faces)
    return asset.with_vertices(index, np.asarray(faces, np.int64), tangents=np.asarray(tangents, np.float64))


# --- the curvature image and the LUT ---------------------------------------------------

def _curvature_image(glb: Path, doc: dict, data: GltfData, asset: ExportAsset, texture: int | None) -> np.ndarray:
    """The EXR sidecar's scales when it is beside the file, else the curvature texture decoded with png_decode."""
    name = asset.textures.get("curvature_exr")
    exr = local_file(glb.parent, name, "extras.cdrf.textures curvature_exr") if name else None
    if exr is not None and exr.is_file():
        return _read_curvature_exr(exr, asset)
    if texture is None:
        if exr is not None:
            raise InputError(f"{exr} (the curvature EXR sidecar) is missing and the material holds no curvature "
                             "texture")
        raise InputError("extras.cdrf.textures names no curvature_exr sidecar and the material holds no "
                         "curvature texture")
    from cdrf_bake.io.image_read import decode_image

    rgba = decode_image(*_image_bytes(doc, data, glb.parent, texture))
    if not asset.png_decode:
        raise InputError("extras.cdrf.png_decode is empty: the curvature texture cannot be decoded")
    image = np.stack([offset + scale * rgba[..., c] for c, (scale, offset) in enumerate(asset.png_decode[:3])], -1)
    if max(asset.channel_scale) >= image.shape[2]:
        raise InputError(f"the curvature texture holds {image.shape[2]} scales but channel_scale "
                         f"{tuple(asset.channel_scale)} needs {max(asset.channel_scale) + 1} (the EXR sidecar has them)")
    return image.astype(np.float32)


def embedded_thickness(glb: Path) -> np.ndarray | None:
    """The thickness map embedded in the .glb / .gltf ``glb``: (H, W) float64 metres, row 0 = top, the image behind
    the first extras.cdrf material's ``KHR_materials_volume.thicknessTexture``, its G x extras.cdrf.thickness.factor_m
    (asset-schema.md#thickness-map); None without extras.cdrf.thickness or that slot (the volume slot is then the
    curvature's).  Unchecked values; InputError, KeyError, IndexError, TypeError or ValueError on a bad file."""
    doc, blobs = read_container(glb)
    _, _, _, material, cdrf = _cdrf_primitives(doc)[0]
    info = cdrf.get("thickness")
    slot = ((material.get("extensions") or {}).get("KHR_materials_volume") or {}).get("thicknessTexture")
    if not isinstance(info, dict) or not isinstance(slot, dict):
        return None
    from cdrf_bake.io.image_read import decode_image

    rgba = decode_image(*_image_bytes(doc, GltfData(doc, blobs), glb.parent, int(slot["index"])))
    return rgba[..., 1] * float(info["factor_m"])


def _image_bytes(doc: dict, data: GltfData, folder: Path, index: int) -> tuple[bytes, str]:
    """(encoded bytes, mimeType) of texture ``index``'s image (its source, else an EXT_texture_webp-like source)."""
    textures = doc.get("textures") or []
    if not 0 <= index < len(textures):
        raise InputError(f"the curvature texture {index} is not among the file's {len(textures)} textures "
                         "(a tool dropped or renumbered it)")
    tex = textures[index]
    ext = tex.get("extensions") or {}
    source = tex.get("source")
    if source is None:
        source = next((ext[k]["source"] for k in _IMAGE_EXTENSIONS if k in ext), None)
    if source is None:
        raise InputError(f"texture {index} has no image source")
    image = doc["images"][int(source)]
    mime = str(image.get("mimeType", ""))
    if "bufferView" in image:
        return data.view(int(image["bufferView"])), mime
    uri = image.get("uri")
    if not isinstance(uri, str):
        raise InputError(f"image {source} has neither a bufferView nor a uri")
    if uri.startswith("data:"):
        return data_uri(uri), mime
    file = local_file(folder, unquote(uri), "image uri")
    try:
        return file.read_bytes(), mime
    except OSError as e:
        raise InputError(f"cannot read image {file}: {e.strerror or e}") from None


def _read_curvature_exr(path: Path, asset: ExportAsset) -> np.ndarray:
    """(H, W, S) float32 from the curvature EXR sidecar (cdrf_bake.io.textures): R, G, B = scales
    0..2, scale3.Y, ... beyond; A (coverage) is not needed to shade."""
    from cdrf_bake.io.exr import read_exr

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


def _lut(glb: Path, asset: ExportAsset):
    """The LUT sidecar when it is beside the file, else the table rebuilt from extras.cdrf.lut."""
    name = asset.textures.get("lut")
    path = local_file(glb.parent, name, "extras.cdrf.textures lut") if name else None
    if path is not None and path.is_file():
        from cdrf_bake.io.lutfile import read_lut

        return read_lut(path)
    try:
        return rebuild_lut(asset.lut, asset.profile)
    except InputError as e:
        missing = f"{path} (the LUT sidecar) is missing" if path is not None else "extras.cdrf.textures names no lut"
        raise InputError(f"{missing} and {e}") from None


def rebuild_lut(mapping: dict, profile: dict | None = None):
    """The generic Lut (cdrf_bake.model.lut) that ``mapping`` describes (extras.cdrf.lut: v_axis "sigma",
    width, height, v_max, domain; precision "half" unless given), its values rounded as the EXR
    sidecar stores them, so it equals the sidecar read back; a material table (v_axis "curvature")
    from the material model ``profile`` (extras.cdrf.profile) the same way."""
    from dataclasses import replace

    from cdrf_bake.model.lut import LutOptions, bake_generic, quantize

    missing = [k for k in ("v_axis", "width", "height", "v_max", "domain") if k not in (mapping or {})]
    if missing:
        raise InputError(f"extras.cdrf.lut lacks {', '.join(missing)} to rebuild the LUT from")
    precision = str(mapping.get("precision", "half"))
    if mapping["v_axis"] == "curvature" and profile is not None:
        from cdrf_bake.model.lut import bake_material
        from cdrf_bake.model.profiles import from_dict

        opts = LutOptions(width=int(mapping["width"]), height=int(mapping["height"]), domain=str(mapping["domain"]),
                          precision=precision)
        lut = bake_material(from_dict(profile, "extras.cdrf.profile"), float(mapping["v_max"]), opts, measure=False)
        return replace(lut, table=quantize(lut.table, precision), stats={})
    if mapping["v_axis"] != "sigma":
        raise InputError(f"extras.cdrf.lut is a {mapping['v_axis']!r} table: only the generic (sigma) table, or a "
                         "material table with its extras.cdrf.profile, is rebuilt from its mapping")
    opts = LutOptions(width=int(mapping["width"]), height=int(mapping["height"]), sigma_max=float(mapping["v_max"]),
                      domain=str(mapping["domain"]), precision=precision)
    lut = bake_generic(opts, measure=False)
    return replace(lut, table=quantize(lut.table, precision), stats={})

"""A glTF scene rig written from numpy for the scene-graph tests (test_scene_graph, test_normalmap_pipeline):
named nodes with TRS, a parent scale, a mirroring node, a mesh of two primitives and an empty camera
node, over analytic parts (spheres whose exact normal is the radius direction, a box whose exact hard
normals are its face normals)."""

from __future__ import annotations

import json
import struct

import numpy as np
import trimesh

# a quick bake of the rig: draft, 64² textures, assets only
FAST = ("--quality", "draft", "--texture-size", "64", "--outputs", "assets", "--formats", "glb,usda",
        "--units", "m", "--sigma0", "1mm")


def sphere(r, subdivisions=2):
    s = trimesh.creation.icosphere(subdivisions, radius=r)
    v = np.asarray(s.vertices)
    return v, np.asarray(s.faces), v / np.linalg.norm(v, axis=1, keepdims=True)


def box(size):
    """A box with a vertex per face corner: its normals are the face normals (hard edges)."""
    b = trimesh.creation.box((size, size, size))
    tri = np.asarray(b.vertices)[b.faces]
    normals = np.repeat(np.asarray(b.face_normals), 3, axis=0)
    return tri.reshape(-1, 3), np.arange(3 * len(b.faces)).reshape(-1, 3), normals


def trs_matrix(node) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    if "matrix" in node:
        return np.asarray(node["matrix"], np.float64).reshape(4, 4).T
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(node.get("rotation", [0, 0, 0, 1])).as_matrix() @ np.diag(node.get("scale", [1, 1, 1]))
    m[:3, 3] = node.get("translation", [0, 0, 0])
    return m


def glb(nodes, meshes_parts, roots) -> bytes:
    """A GLB: ``meshes_parts`` a list of meshes, each a list of (positions, faces, normals) primitives."""
    blob, views, accessors, meshes = bytearray(), [], [], []

    def add(array, target, kind):
        nonlocal blob
        data = np.ascontiguousarray(array).tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data), "target": target})
        blob += data + b"\0" * (-len(data) % 4)
        acc = {"bufferView": len(views) - 1, "componentType": 5126 if array.dtype == np.float32 else 5125,
               "count": len(array), "type": kind}
        if kind == "VEC3" and target == 34962 and not accessors or kind == "VEC3" and target == 34962:
            acc["min"], acc["max"] = array.min(0).tolist(), array.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1
    for parts in meshes_parts:
        prims = []
        for v, f, n in parts:
            pos = add(v.astype(np.float32), 34962, "VEC3")
            acc_n = add(n.astype(np.float32), 34962, "VEC3")
            accessors[acc_n].pop("min", None), accessors[acc_n].pop("max", None)
            ind = add(f.astype(np.uint32).reshape(-1), 34963, "SCALAR")
            prims.append({"attributes": {"POSITION": pos, "NORMAL": acc_n}, "indices": ind})
        meshes.append({"name": f"mesh{len(meshes)}", "primitives": prims})
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": roots}], "nodes": nodes,
           "meshes": meshes, "accessors": accessors, "bufferViews": views,
           "buffers": [{"byteLength": len(blob)}], "cameras": [{"type": "perspective",
                                                                "perspective": {"yfov": 0.8, "znear": 0.01}}]}
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(blob), b"BIN\0") + bytes(blob)
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


SPHERE, BOX = sphere(0.05), box(0.06)
NODES = [
    {"name": "Rig", "translation": [0.1, 0.0, 0.0], "scale": [0.5, 0.5, 0.5], "children": [1, 2, 3]},
    {"name": "Ball", "mesh": 0, "translation": [0.0, 0.2, 0.0], "rotation": [0.0, 0.0, 0.2588190451, 0.9659258263]},
    {"name": "Mirror", "mesh": 1, "translation": [0.0, -0.2, 0.0], "scale": [-1.0, 1.0, 1.0]},
    {"name": "Pair", "mesh": 2, "translation": [0.0, 0.0, 0.3]},
    {"name": "Eye", "camera": 0, "translation": [0.0, 0.0, 2.0]},
]
PAIR = [(SPHERE[0] * 0.5 + [0.1, 0, 0], SPHERE[1], SPHERE[2]), (SPHERE[0] * 0.5 - [0.1, 0, 0], SPHERE[1], SPHERE[2])]

"""The input's scene graph and normals kept in the asset (issue 16: node names, transforms, normals
where given, in glTF and USD).

Oracles are the inputs themselves, written here from numpy: a glTF scene (named nodes with TRS,
a parent scale, a mirroring node, a mesh of two primitives, an empty camera node) of analytic
parts -- spheres whose exact normal is the radius direction, a box whose exact (hard) normals are
its face normals -- and a USD stage of the same kind authored with pxr.  With nothing to simplify
every output node's local transform, every part's local positions and every corner's normal must
be the input's; simplified, each part stays under its own node and a cube keeps its hard edges.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh

from cdrf_bake.io.validate import check_usd, validate_gltf
from helpers import run
from scene_rig import BOX, FAST, NODES, PAIR, SPHERE, box, glb, sphere, trs_matrix


@pytest.fixture(scope="module")
def scene_bake(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scene")
    (tmp / "rig.glb").write_bytes(glb(NODES, [[SPHERE], [BOX], PAIR], [0, 4]))
    p = run("bake", tmp / "rig.glb", "-o", tmp / "out", *FAST, "--simplifier", "none")
    assert p.returncode == 0, p.stderr
    return tmp / "out"


def _read_glb(path):
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    blob = data[20 + n + 8:]

    def accessor(i):
        a = doc["accessors"][i]
        view = doc["bufferViews"][a["bufferView"]]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[a["type"]]
        dtype = np.float32 if a["componentType"] == 5126 else np.uint32
        start = view.get("byteOffset", 0) + a.get("byteOffset", 0)
        return np.frombuffer(blob, dtype, a["count"] * width, start).reshape(a["count"], width).astype(np.float64)
    return doc, accessor


# --- glTF in, glTF and USD out ------------------------------------------------------------------

def test_gltf_nodes_keep_their_names_parents_and_transforms(scene_bake):
    doc, _ = _read_glb(scene_bake / "rig.glb")
    names = [n["name"] for n in doc["nodes"]]
    assert sorted(names) == ["Ball", "Mirror", "Pair", "Rig"]  # the camera's empty node is not geometry
    by_name = {n["name"]: n for n in doc["nodes"]}
    assert [doc["nodes"][i]["name"] for i in doc["scenes"][0]["nodes"]] == ["Rig"]
    assert sorted(doc["nodes"][c]["name"] for c in by_name["Rig"].get("children", [])) == ["Ball", "Mirror", "Pair"]
    for source in NODES[:4]:
        assert np.allclose(trs_matrix(by_name[source["name"]]), trs_matrix(source), atol=1e-7), source["name"]
    assert "mesh" not in by_name["Rig"]
    assert len(doc["meshes"][by_name["Pair"]["mesh"]]["primitives"]) == 2  # one primitive per input primitive
    report = validate_gltf(scene_bake / "rig.glb")
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report


def test_each_part_keeps_its_local_positions_and_exact_normals(scene_bake):
    """Local coordinates as the input wrote them, normals per corner as given: the spheres' radial
    normals, the box's hard face normals (under a mirroring node: winding and normals both right)."""
    doc, accessor = _read_glb(scene_bake / "rig.glb")
    by_name = {n["name"]: n for n in doc["nodes"]}
    expected = {"Ball": [SPHERE], "Mirror": [BOX], "Pair": PAIR}
    for name, parts in expected.items():
        prims = doc["meshes"][by_name[name]["mesh"]]["primitives"]
        for prim, (v_in, _, n_in) in zip(prims, parts):
            v = accessor(prim["attributes"]["POSITION"])
            n = accessor(prim["attributes"]["NORMAL"])
            f = accessor(prim["indices"]).astype(np.int64).reshape(-1, 3)
            assert np.allclose(np.unique(np.round(v, 6), axis=0), np.unique(np.round(v_in, 6), axis=0), atol=1e-6)
            tri = v[f]
            face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            face_n /= np.linalg.norm(face_n, axis=1, keepdims=True)
            if name == "Mirror":  # hard edges: every corner has its face's normal
                assert np.einsum("mkc,mc->mk", n[f], face_n).min() > 1 - 1e-6
            else:  # a sphere's exact normal is the radius direction, as the input gives it
                from scipy.spatial import cKDTree

                d, i = cKDTree(v_in).query(v)
                assert d.max() < 1e-6
                assert np.einsum("ij,ij->i", n, n_in[i]).min() > 1 - 1e-6
                assert np.einsum("mkc,mc->mk", n[f], face_n).min() > 0.9  # outward winding
    assert len(accessor(doc["meshes"][by_name["Mirror"]["mesh"]]["primitives"][0]["attributes"]["POSITION"])) == 24


def test_usd_asset_has_the_same_prims_transforms_and_world_positions(scene_bake):
    from pxr import Usd, UsdGeom

    path = scene_bake / "rig.usda"
    assert check_usd(path) == []
    stage = Usd.Stage.Open(str(path))
    root = stage.GetDefaultPrim().GetPath()
    for name, parent in (("Rig", root), ("Ball", "Rig"), ("Mirror", "Rig"), ("Pair", "Rig")):
        prim = stage.GetPrimAtPath(f"{root}/Rig" if name == "Rig" else f"{root}/Rig/{name}")
        assert prim.IsValid(), name
        source = next(n for n in NODES if n["name"] == name)
        local = np.array(UsdGeom.Xformable(prim).GetLocalTransformation(), np.float64).T
        assert np.allclose(local, trs_matrix(source), atol=1e-7), name
    assert stage.GetPrimAtPath(f"{root}/Rig/Ball").IsA(UsdGeom.Mesh)
    pair = [c for c in stage.GetPrimAtPath(f"{root}/Rig/Pair").GetChildren() if c.IsA(UsdGeom.Mesh)]
    assert len(pair) == 2
    # world positions: the input's composed transforms applied to its own local positions
    ball = UsdGeom.Mesh(stage.GetPrimAtPath(f"{root}/Rig/Ball"))
    world = np.array(ball.ComputeLocalToWorldTransform(Usd.TimeCode.Default()), np.float64).T
    pts = np.asarray(ball.GetPointsAttr().Get(), np.float64) @ world[:3, :3].T + world[:3, 3]
    expected_world = trs_matrix(NODES[0]) @ trs_matrix(NODES[1])
    v_in = SPHERE[0] @ expected_world[:3, :3].T + expected_world[:3, 3]
    assert np.allclose(np.unique(np.round(pts, 6), axis=0), np.unique(np.round(v_in, 6), axis=0), atol=2e-6)


def test_the_assets_world_is_the_inputs_in_our_reader_and_preview(scene_bake, tmp_path):
    """load_asset composes the written nodes back to the bake's world positions (metres)."""
    from cdrf_bake.io.gltf_read import load_asset

    asset = load_asset(scene_bake / "rig.glb")[0]
    world = []
    for node, parts in ((1, [SPHERE]), (2, [BOX]), (3, PAIR)):
        m = trs_matrix(NODES[0]) @ trs_matrix(NODES[node])
        world += [v @ m[:3, :3].T + m[:3, 3] for v, _, _ in parts]
    world = np.concatenate(world)
    assert np.allclose(asset.positions.min(0), world.min(0), atol=1e-6)
    assert np.allclose(asset.positions.max(0), world.max(0), atol=1e-6)
    p = run("preview", scene_bake / "rig.glb", "-o", tmp_path / "p.png", "--size", "64x32")
    assert p.returncode == 0, p.stderr


def test_simplified_parts_stay_under_their_own_nodes(tmp_path):
    """Two 5k-face spheres as nodes Left and Right, simplified together to 600 faces: every face the
    simplifier left lands under the node its part came from (within a radius of that sphere)."""
    v, f, n = sphere(0.05, subdivisions=4)
    nodes = [{"name": "Left", "mesh": 0, "translation": [-0.2, 0, 0]},
             {"name": "Right", "mesh": 0, "translation": [0.2, 0, 0], "scale": [2.0, 2.0, 2.0]}]
    (tmp_path / "two.glb").write_bytes(glb(nodes, [[(v, f, n)]], [0, 1]))
    p = run("bake", tmp_path / "two.glb", "-o", tmp_path / "out", *FAST, "--target-faces", "600",
            "--simplifier", "fast")
    assert p.returncode == 0, p.stderr
    doc, accessor = _read_glb(tmp_path / "out" / "two.glb")
    total = 0
    for node in doc["nodes"]:
        prim = doc["meshes"][node["mesh"]]["primitives"][0]
        local = accessor(prim["attributes"]["POSITION"])
        r = np.linalg.norm(local, axis=1)  # local frame: the sphere of radius 0.05 about the origin
        assert np.abs(r - 0.05).max() < 0.005, node["name"]
        normals = accessor(prim["attributes"]["NORMAL"])  # the input's radial normals, looked up
        assert np.einsum("ij,ij->i", normals, local / r[:, None]).min() > 0.99
        uv_split = len(np.unique(np.round(local, 9), axis=0))
        assert len(local) < 1.5 * uv_split  # smooth normals split no vertex (only the curvature's UV seams do)
        total += len(accessor(prim["indices"])) // 3
    assert sorted(n["name"] for n in doc["nodes"]) == ["Left", "Right"]
    assert 500 <= total <= 700


def test_a_simplified_cube_keeps_its_hard_edges(tmp_path):
    """A 3 072-face cube with hard normals (OBJ vn), simplified to ~300 faces: the asset's corner normals
    stay the cube's face normals (split at the edges), where fitted normals round every edge off."""
    b = trimesh.creation.box((0.1, 0.1, 0.1)).subdivide().subdivide().subdivide()
    fn = np.asarray(b.face_normals)
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in b.vertices]
    lines += [f"vn {x:.0f} {y:.0f} {z:.0f}" for x, y, z in fn]
    lines += [f"f {a + 1}//{i + 1} {c + 1}//{i + 1} {d + 1}//{i + 1}" for i, (a, c, d) in enumerate(b.faces)]
    (tmp_path / "cube.obj").write_text("\n".join(lines) + "\n")
    angles = {}
    for normals in ("input", "fitted"):
        out = tmp_path / normals
        # fitted normals with --crease-angle off: smooth across the edges (with creases on they split too)
        p = run("bake", tmp_path / "cube.obj", "-o", out, *FAST, "--target-faces", "300", "--simplifier", "quality",
                "--normals", normals, *(("--crease-angle", "off") if normals == "fitted" else ()))
        assert p.returncode == 0, p.stderr
        doc, accessor = _read_glb(out / "cube.glb")
        prim = doc["meshes"][0]["primitives"][0]
        v, n = accessor(prim["attributes"]["POSITION"]), accessor(prim["attributes"]["NORMAL"])
        f = accessor(prim["indices"]).astype(np.int64).reshape(-1, 3)
        centroid = v[f].mean(1)
        axis = np.argmax(np.abs(centroid), axis=1)  # the cube face a face lies on: its true normal
        truth = np.zeros_like(centroid)
        truth[np.arange(len(f)), axis] = np.sign(centroid[np.arange(len(f)), axis])
        cos = np.clip(np.einsum("mkc,mc->mk", n[f], truth), -1, 1)
        angles[normals] = np.degrees(np.arccos(cos)).reshape(-1)
    assert np.percentile(angles["input"], 99) < 1.0 and angles["input"].max() < 5.0
    assert angles["fitted"].max() > 30.0  # the smooth normals lean across the edges: the test can fail


# --- USD in -------------------------------------------------------------------------------------

def test_usd_input_prims_become_nodes_with_the_stage_unit_and_up_axis_above_them(tmp_path):
    """A Z-up centimetre stage /World (translate) / Arm (rotate) / Hand (a box with faceVarying hard
    normals): the GLB has World > Arm > Hand with the prims' own transforms, the root carrying the
    unit (0.01) and the Z-up rotation, and the Hand's corner normals exactly the box's."""
    from pxr import Gf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(tmp_path / "arm.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    world = UsdGeom.Xform.Define(stage, "/World")
    world.AddTranslateOp().Set(Gf.Vec3d(5, 0, 0))
    arm = UsdGeom.Xform.Define(stage, "/World/Arm")
    arm.AddRotateZOp().Set(30.0)
    hand = UsdGeom.Mesh.Define(stage, "/World/Arm/Hand")
    v, f, n = box(6.0)
    hand.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(v.astype(np.float32)))
    hand.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(f)))
    hand.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.reshape(-1).astype(np.int32)))
    hand.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(n.astype(np.float32)))
    hand.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    stage.SetDefaultPrim(world.GetPrim())
    stage.Save()
    p = run("bake", tmp_path / "arm.usda", "-o", tmp_path / "out", *FAST[:-2], "--simplifier", "none")
    assert p.returncode == 0, p.stderr
    doc, accessor = _read_glb(tmp_path / "out" / "arm.glb")
    names = {n["name"]: i for i, n in enumerate(doc["nodes"])}
    assert sorted(names) == ["Arm", "Hand", "World"]
    assert doc["nodes"][names["World"]]["children"] == [names["Arm"]]
    assert doc["nodes"][names["Arm"]]["children"] == [names["Hand"]]
    rz = np.eye(4)
    rz[:2, :2] = [[np.cos(np.pi / 6), -np.sin(np.pi / 6)], [np.sin(np.pi / 6), np.cos(np.pi / 6)]]
    assert np.allclose(trs_matrix(doc["nodes"][names["Arm"]]), rz, atol=1e-7)
    z_up = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], np.float64)  # glTF +Y from USD +Z
    translate = np.eye(4)
    translate[0, 3] = 5.0
    assert np.allclose(trs_matrix(doc["nodes"][names["World"]]), z_up @ np.diag([0.01, 0.01, 0.01, 1]) @ translate,
                       atol=1e-7)
    prim = doc["meshes"][doc["nodes"][names["Hand"]]["mesh"]]["primitives"][0]
    vo, no = accessor(prim["attributes"]["POSITION"]), accessor(prim["attributes"]["NORMAL"])
    fo = accessor(prim["indices"]).astype(np.int64).reshape(-1, 3)
    assert np.allclose(np.unique(np.round(vo, 5), axis=0), np.unique(np.round(v, 5), axis=0), atol=1e-5)
    tri = vo[fo]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    face_n /= np.linalg.norm(face_n, axis=1, keepdims=True)
    assert np.einsum("mkc,mc->mk", no[fo], face_n).min() > 1 - 1e-6
    report = validate_gltf(tmp_path / "out" / "arm.glb")
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report

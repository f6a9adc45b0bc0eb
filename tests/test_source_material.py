"""Issue 16, "keep the artist's asset": a bake keeps the input's material (factors and its base
colour image, as the input's own bytes) and its UVs (ExportAsset.uv_material), beside the
curvature's own xatlas atlas (ExportAsset.uv).

Oracles are independent of the loader: the image bytes are cut from the GLB's binary chunk (or
read from the OBJ's map file) here, the factors read from the glTF JSON or written into the .mtl
here, and the input's UVs are trimesh's own read of the file, matched to the asset's faces by
their corner positions (no simplification), or to each vertex by position (the quality
simplifier keeps the surviving vertices where they were).
"""

from __future__ import annotations

import io
import json
import pickle
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from cdrf_bake.geometry.uvcheck import check_uvs
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.io.meshes import load
from cdrf_bake.pipeline.options import BakeConfig
from cdrf_bake.pipeline.plan import resolve
from cdrf_bake.pipeline.run import build_asset
from cdrf_bake.pipeline.stages import Stages

from corpus import CORPUS

SPOT = Path(__file__).resolve().parents[1] / "examples" / "data" / "spot.obj"
DUCK = CORPUS / "trimesh_Duck.glb"


# --- fixtures -------------------------------------------------------------------------

def _png(seed: int = 0, size: int = 16) -> bytes:
    """A small deterministic RGB PNG."""
    from PIL import Image

    rgb = np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


def _textured_box(size: float = 0.1) -> trimesh.Trimesh:
    """A box whose 36 corners each have their own UV (every face its own patch of the square)."""
    from PIL import Image

    box = trimesh.creation.box((size, size, size))
    f = np.asarray(box.faces)
    v = np.asarray(box.vertices)[f.reshape(-1)]
    cell = np.arange(len(f))
    origin = np.c_[cell % 4, cell // 4] / 4.0 + 0.02
    uv = (origin[:, None, :] + np.array([[0.0, 0.0], [0.2, 0.0], [0.0, 0.2]])[None]).reshape(-1, 2)
    material = trimesh.visual.material.PBRMaterial(
        name="paint", baseColorFactor=[0.9, 0.5, 0.25, 1.0], metallicFactor=0.1, roughnessFactor=0.7,
        baseColorTexture=Image.open(io.BytesIO(_png())))
    return trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))


def _glb_parts(path: Path) -> tuple[dict, bytes]:
    """(JSON, BIN chunk) of a GLB, read here."""
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n])
    start = 20 + n
    length = struct.unpack_from("<I", data, start)[0]
    return tree, data[start + 8:start + 8 + length]


def _glb_image(path: Path, index: int = 0) -> bytes:
    """The encoded bytes of image ``index`` of a GLB (its bufferView in the BIN chunk)."""
    tree, binary = _glb_parts(path)
    view = tree["bufferViews"][tree["images"][index]["bufferView"]]
    start = view.get("byteOffset", 0)
    return binary[start:start + view["byteLength"]]


def _asset(path: Path, **options):
    """The ExportAsset of a draft bake of ``path`` (no LUT, no files), and its Stages."""
    plan = resolve(BakeConfig(quality="draft", preview=False, **options))
    st = Stages(path)
    loaded, _ = st.load(plan)
    _, geo = st.bake(plan)
    return build_asset(path, plan, st.layout(plan), geo, None, loaded.info, {}), st, plan


def _input_corners(path: Path):
    """trimesh's own read: (face positions (m, 3, 3), corner UVs (m, 3, 2)) of every part, world space."""
    scene = trimesh.load_scene(str(path), process=False)
    pos, uvs = [], []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        g = scene.geometry[name]
        v = trimesh.transform_points(np.asarray(g.vertices, np.float64), transform)
        pos.append(v[g.faces])
        uvs.append(np.asarray(g.visual.uv, np.float64)[g.faces])
    return np.concatenate(pos), np.concatenate(uvs)


def _uv_error_by_face(asset, path: Path) -> tuple[float, int]:
    """(largest |uv_material - input UV| over the asset's corners, faces matched): each asset face is
    matched to the input face on the same three positions, each corner to the corner at its position."""
    pos, uvs = _input_corners(path)
    by_key = {}
    for p, t in zip(pos, uvs):
        by_key.setdefault(tuple(sorted(map(tuple, p))), {tuple(c): u for c, u in zip(p, t)})
    worst, matched = 0.0, 0
    for face in asset.faces:
        corners = asset.positions[face]
        table = by_key.get(tuple(sorted(map(tuple, corners))))
        assert table is not None, "an asset face is no input face (nothing is simplified here)"
        expected = np.array([table[tuple(c)] for c in corners])
        worst = max(worst, float(np.abs(asset.uv_material[face] - expected).max()))
        matched += 1
    return worst, matched


def _overlaps(asset, resolution: int = 512) -> int:
    uv = asset.uv[asset.faces]
    return check_uvs(Mesh(asset.positions, asset.faces, uv), resolution).overlap_texels


# --- load -----------------------------------------------------------------------------

def test_load_keeps_the_glb_material_and_its_image_bytes(tmp_path):
    path = tmp_path / "box.glb"
    path.write_bytes(_textured_box().export(file_type="glb"))
    tree, _ = _glb_parts(path)
    pbr = tree["materials"][0]["pbrMetallicRoughness"]
    loaded = load(path)
    m = loaded.info.source_material
    assert m.name == "paint"
    assert m.base_color == tuple(pbr["baseColorFactor"])  # the file's floats, not trimesh's 8 bits
    assert (m.metallic, m.roughness) == (pbr["metallicFactor"], pbr["roughnessFactor"])
    assert m.base_color_image == _glb_image(path) and m.base_color_mime == "image/png"
    assert loaded.mesh.material_uv is loaded.mesh.corner_uv is not None
    assert loaded.info.as_dict()["source_material"]["base_color_texture"]["bytes"] == len(_glb_image(path))
    back = pickle.loads(pickle.dumps(loaded))  # the stage cache pickles load results
    assert back.info.source_material == m and back.mesh.material_uv is back.mesh.corner_uv


def _textured_spot(folder, mtl: str, png: bytes):
    """The bundled Spot as folder/spot.obj with a material "hide" (``mtl``: its lines before map_Kd)
    whose map_Kd is ``png``."""
    shutil.copy(SPOT, folder / "spot.obj")
    obj = folder / "spot.obj"
    obj.write_text("mtllib spot.mtl\nusemtl hide\n" + obj.read_text())
    (folder / "spot.mtl").write_text("newmtl hide\n" + mtl + "map_Kd hide.png\n")
    (folder / "hide.png").write_bytes(png)
    return obj


def test_load_reads_an_obj_mtl_and_its_map_file(tmp_path):
    obj = _textured_spot(tmp_path, "Kd 0.9 0.8 0.7\nd 0.5\nNs 250\n", _png(1))
    m = load(obj).info.source_material
    assert m.name == "hide" and m.base_color == (0.9, 0.8, 0.7, 0.5) and m.metallic == 0.0
    assert m.roughness == pytest.approx(1 - np.sqrt(0.25))  # Blender's Ns mapping
    assert m.base_color_image == (tmp_path / "hide.png").read_bytes() and m.base_color_mime == "image/png"


def test_an_obj_without_mtl_has_no_material():
    loaded = load(SPOT)
    assert loaded.info.source_material is None and loaded.mesh.material_uv is not None


def _glb_json(path):
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])

    def view(i):
        v = doc["bufferViews"][i]
        return data[20 + n + 8 + v.get("byteOffset", 0):][:v["byteLength"]]
    return doc, view


def test_every_material_is_kept_on_its_own_parts(tmp_path):
    """Two parts with a material each (factors and a PNG of their own): the asset has both
    materials, each image byte-identical, each primitive bound to its part's, and no warning."""
    from PIL import Image

    from helpers import run

    big = trimesh.creation.icosphere(subdivisions=2, radius=0.05)  # 320 faces
    small = trimesh.creation.box((0.02, 0.02, 0.02))             # 12 faces
    small.apply_translation((0.2, 0, 0))
    colors = {"skin": [0.8, 0.6, 0.5, 1.0], "button": [0.1, 0.1, 0.1, 1.0]}
    for mesh, name in ((big, "skin"), (small, "button")):
        uv = np.random.default_rng(0).random((len(mesh.vertices), 2))
        mesh.visual = trimesh.visual.TextureVisuals(uv=uv, material=trimesh.visual.material.PBRMaterial(
            name=name, baseColorFactor=colors[name], baseColorTexture=Image.open(io.BytesIO(_png(len(name))))))
    path = tmp_path / "two.glb"
    path.write_bytes(trimesh.Scene([small, big]).export(file_type="glb"))
    info = load(path).info
    assert info.source_material.name == "skin"  # the one covering the most faces: the fallback's colour
    assert sorted(m.name for m in info.part_materials) == ["button", "skin"]
    assert not [w for w in info.warnings if getattr(w, "code", "") == "W106"]
    p = run("bake", path, "-o", tmp_path / "out", "--quality", "draft", "--texture-size", "64", "--formats", "glb,usda",
            "--outputs", "assets", "--simplifier", "none")
    assert p.returncode == 0, p.stderr
    _every_material_in_usd(tmp_path / "out" / "two.usda", colors)
    doc, view = _glb_json(tmp_path / "out" / "two.glb")
    by_name = {m["name"]: m for m in doc["materials"]}
    assert sorted(by_name) == ["button", "skin"]
    for name, m in by_name.items():
        pbr = m["pbrMetallicRoughness"]
        assert np.allclose(pbr["baseColorFactor"], colors[name], atol=0.5 / 255)  # trimesh writes 8-bit factors
        image = doc["images"][doc["textures"][pbr["baseColorTexture"]["index"]]["source"]]
        assert view(image["bufferView"]) == _png(len(name))
        assert m["extensions"]["KHR_materials_volume"]["thicknessTexture"]["index"] == m["extras"]["cdrf"]["curvature_texture"]
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            faces = doc["accessors"][prim["indices"]]["count"] // 3
            assert doc["materials"][prim["material"]]["name"] == ("skin" if faces == 320 else "button")


def _every_material_in_usd(path, colors):
    """One Material per input material, bound to its part's Mesh, its image a sidecar of its own."""
    from pxr import Usd, UsdGeom, UsdShade

    from cdrf_bake.io.validate import check_usd

    assert check_usd(path) == []
    stage = Usd.Stage.Open(str(path))
    seen = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
        surface = UsdShade.Shader(material.GetPrim().GetChild("PreviewSurface"))
        texture = UsdShade.Shader(material.GetPrim().GetChild("basecolor"))
        file = texture.GetInput("file").Get().resolvedPath
        faces = len(UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get())
        seen[faces] = (str(material.GetPath()), Path(file).read_bytes(), surface.GetInput("diffuseColor").HasConnectedSource())
    assert sorted(seen) == [12, 320] and seen[12][0] != seen[320][0]
    assert seen[320][1] == _png(len("skin")) and seen[12][1] == _png(len("button"))
    assert all(connected for _, _, connected in seen.values())


def test_a_texture_without_uvs_keeps_only_the_factors(tmp_path):
    """A part with UVs keeps its texture (the input's UVs stay with the parts that have them); a part
    whose textured material has no UVs keeps that material's factors only, with a warning."""
    from PIL import Image

    a, b = trimesh.creation.box((0.1, 0.1, 0.1)), trimesh.creation.box((0.05, 0.05, 0.05))
    b.apply_translation((0.3, 0, 0))
    paint = trimesh.visual.material.PBRMaterial(name="paint", baseColorTexture=Image.open(io.BytesIO(_png())))
    a.visual = trimesh.visual.TextureVisuals(uv=np.zeros((8, 2)), material=paint)
    b.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        name="lacquer", baseColorTexture=Image.open(io.BytesIO(_png(1)))))
    path = tmp_path / "partial.glb"
    path.write_bytes(trimesh.Scene([a, b]).export(file_type="glb"))
    loaded = load(path)
    info = loaded.info
    kept = {m.name: m for m in info.part_materials if m is not None}
    assert kept["paint"].base_color_image == _png()
    assert kept["lacquer"].base_color_image is None
    assert any(getattr(w, "code", "") == "W106" and "no UVs" in w and "lacquer" in w for w in info.warnings)
    assert loaded.mesh.corner_uv is None and loaded.mesh.material_uv is not None  # the curvature's are made


def test_a_texture_on_another_uv_set_keeps_only_the_factors(tmp_path):
    """trimesh reads TEXCOORD_0 only: a baseColorTexture on TEXCOORD_1 cannot be sampled."""
    path = tmp_path / "box.glb"
    path.write_bytes(_textured_box().export(file_type="glb"))
    tree, binary = _glb_parts(path)
    tree["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"] = 1
    text = json.dumps(tree).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(binary), b"BIN\0") + binary
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    info = load(path).info
    assert info.source_material.name == "paint" and info.source_material.base_color_image is None
    assert [w for w in info.warnings if "TEXCOORD_1" in w and getattr(w, "code", "") == "W106"]


# --- the asset ------------------------------------------------------------------------

def test_box_asset_keeps_material_and_uvs_and_unwraps_the_curvature(tmp_path):
    path = tmp_path / "box.glb"
    path.write_bytes(_textured_box().export(file_type="glb"))
    asset, st, _ = _asset(path)
    tree, _ = _glb_parts(path)
    assert asset.source_material.base_color_image == _glb_image(path)
    assert asset.color == tuple(tree["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"][:3])
    assert asset.uv_material.shape == asset.uv.shape and asset.curvature_texcoord == 1
    worst, matched = _uv_error_by_face(asset, path)
    assert matched == 12 and worst == 0.0
    assert st.unwrap(resolve(BakeConfig(quality="draft", preview=False))).stats.method == "xatlas"
    assert _overlaps(asset) == 0
    assert not np.allclose(asset.uv, asset.uv_material)  # the curvature has its own atlas


@pytest.mark.skipif(not DUCK.is_file(), reason="needs the shared corpus")
def test_duck_keeps_its_texture_and_uvs():
    """Duck.glb (4212 faces, under the default budget: nothing is simplified)."""
    asset, st, plan = _asset(DUCK, target_faces=20000)
    assert st.simplify(plan).stats.faces_out == st.simplify(plan).stats.faces_in
    m = asset.source_material
    assert m.base_color_image == _glb_image(DUCK) and m.base_color_mime == "image/png"
    assert (m.base_color, m.metallic, m.roughness) == ((1.0, 1.0, 1.0, 1.0), 0.0, 1.0)  # glTF defaults where silent
    worst, matched = _uv_error_by_face(asset, DUCK)
    assert matched == len(asset.faces) > 4000 and worst == 0.0
    assert _overlaps(asset) == 0


def test_simplified_spot_keeps_the_input_uvs_at_every_vertex(tmp_path):
    """Spot at --target-faces 2000: the default simplifier keeps UVs (quality, seams locked), so each
    vertex sits where an input vertex was and carries one of that vertex's own UVs."""
    obj = _textured_spot(tmp_path, "Kd 0.9 0.8 0.7\n", _png(2))
    asset, st, plan = _asset(obj, target_faces=2000)
    stats = st.simplify(plan).stats
    assert stats.simplifier == "quality" and stats.material_uv_kept and stats.faces_out < 2500
    assert asset.source_material.base_color_image == (tmp_path / "hide.png").read_bytes()
    assert asset.color == (0.9, 0.8, 0.7)
    pos, uvs = _input_corners(obj)
    at = {}
    for p, u in zip(pos.reshape(-1, 3), uvs.reshape(-1, 2)):
        at.setdefault(tuple(p), []).append(u)
    err = [np.abs(np.array(at[tuple(p)]) - u).max(axis=1).min() for p, u in zip(asset.positions, asset.uv_material)]
    assert len(err) == len(asset.positions) and max(err) == 0.0
    assert _overlaps(asset) == 0


def test_uv_keep_serves_both_and_fast_drops_the_texture(tmp_path):
    obj = _textured_spot(tmp_path, "", _png(3))
    kept, st, plan = _asset(obj, uv="keep", target_faces=3000)
    assert st.unwrap(plan).stats.method == "keep"
    assert kept.uv_material is None and kept.curvature_texcoord == 0
    assert kept.source_material.base_color_image is not None  # sampled with uv, the input's own
    fast, st, plan = _asset(obj, simplifier="fast", target_faces=2000)
    assert fast.uv_material is None and fast.source_material.base_color_image is None
    assert any("loses the input's own UVs and its material's texture" in w for w in st.simplify(plan).stats.warnings)


def test_fallback_colour_is_the_presets_flat_reflectance_or_grey():
    from cdrf_bake.model import materials

    asset, _, _ = _asset(SPOT, target_faces=2000, material="jade")
    assert asset.source_material is None
    assert asset.color == tuple(materials.get("jade").fitted["flat_reflectance"])
    custom, _, _ = _asset(SPOT, target_faces=2000, sigma0="3mm")
    assert custom.color == materials.FALLBACK_COLOR == (0.8, 0.8, 0.8)

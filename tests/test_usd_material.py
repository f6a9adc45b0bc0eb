"""Issue 16, "keep the artist's asset", for USD inputs: the bound UsdPreviewSurface of a usda / usdc /
usdz becomes LoadInfo.source_material (cdrf_bake.io.usd_material), its texture read only where
cdrf_bake.io.refs allows.

Oracles are independent of the reader: the stages are authored here with pxr, the factors are the
float32 values authored (USD stores float inputs as float32), the image bytes are the PNG written
here (or cut from a .usdz with zipfile, or from a GLB's binary chunk).
"""

from __future__ import annotations

import io
import json
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest

from helpers import run

from cdrf_bake.core.errors import code_of
from cdrf_bake.io.meshes import LoadOptions, load

from corpus import CORPUS

pxr = pytest.importorskip("pxr")

DUCK = CORPUS / "trimesh_Duck.glb"


def f32(*x) -> tuple:
    """The floats USD hands back for float32 inputs authored as ``x``."""
    return tuple(float(np.float32(v)) for v in x)


def _png(rgb=(200, 30, 10), size=4) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (size, size), rgb).save(buf, format="PNG")
    return buf.getvalue()


def _stage(path: Path, quads: int = 1, root: str = ""):
    """A stage at ``path`` with <root>/Quad: ``quads`` unit quads in a row (4 * quads points, primvars:st
    per vertex); ``root`` (an Xform, the defaultPrim) holds the materials too."""
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.1)
    if root:
        stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, root).GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, f"{root}/Quad")
    pts = [(x + i, y, 0.0) for i in range(quads) for x, y in ((0, 0), (1, 0), (1, 1), (0, 1))]
    mesh.CreatePointsAttr(pts)
    mesh.CreateFaceVertexCountsAttr([4] * quads)
    mesh.CreateFaceVertexIndicesAttr(list(range(4 * quads)))
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set([(x / quads + i / quads, y) for i in range(quads) for x, y in ((0, 0), (1, 0), (1, 1), (0, 1))])
    return stage, mesh


def _material(stage, name: str, shader_id: str = "UsdPreviewSurface", **inputs):
    """<defaultPrim>/Looks/<name> with a surface shader of ``shader_id`` whose float / int / color3f inputs
    are ``inputs``."""
    from pxr import Gf, Sdf, UsdShade

    root = stage.GetDefaultPrim().GetPath() if stage.GetDefaultPrim() else "/"
    material = UsdShade.Material.Define(stage, f"{str(root).rstrip('/')}/Looks/{name}")
    surface = UsdShade.Shader.Define(stage, material.GetPath().AppendChild("Surface"))
    surface.CreateIdAttr(shader_id)
    for key, value in inputs.items():
        if isinstance(value, tuple):
            surface.CreateInput(key, Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*value))
        elif isinstance(value, int):
            surface.CreateInput(key, Sdf.ValueTypeNames.Int).Set(value)
        else:
            surface.CreateInput(key, Sdf.ValueTypeNames.Float).Set(value)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    return material, surface


def _texture(stage, material, surface, file: str, varname: str = "st", scale=None, fallback=None):
    """A UsdUVTexture of ``file`` read with a UsdPrimvarReader_float2 of ``varname``, into diffuseColor
    (rgb) and roughness (r: a texture-driven input)."""
    from pxr import Gf, Sdf, UsdShade

    base = material.GetPath()
    tex = UsdShade.Shader.Define(stage, base.AppendChild("Texture"))
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(file)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    for key, value in (("scale", scale), ("fallback", fallback)):
        if value is not None:
            tex.CreateInput(key, Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*value))
    reader = UsdShade.Shader.Define(stage, base.AppendChild("Reader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set(varname)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).ConnectToSource(tex.ConnectableAPI(), "r")
    return tex


def _bind(prim, material):
    from pxr import UsdShade

    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def _textured(path: Path, file: str, root: str = "", **kw):
    """A quad at ``path`` bound to "paint": metallic 0.25, opacity 0.5, its diffuse a texture of ``file``."""
    stage, mesh = _stage(path, root=root)
    material, surface = _material(stage, "paint", metallic=0.25, opacity=0.5)
    _texture(stage, material, surface, file, **kw)
    _bind(mesh.GetPrim(), material)
    stage.Save()
    return path


def _codes(warnings, code):
    return [str(w) for w in warnings if code_of(w) == code]


# --- factors ----------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_values_become_the_factors(tmp_path, suffix):
    stage, mesh = _stage(tmp_path / f"q{suffix}")
    material, _ = _material(stage, "clay", diffuseColor=(0.8, 0.4, 0.2), opacity=0.6, metallic=0.3, roughness=0.7)
    _bind(mesh.GetPrim(), material)
    stage.Save()
    info = load(tmp_path / f"q{suffix}").info
    m = info.source_material
    assert m.name == "clay"
    assert m.base_color == f32(0.8, 0.4, 0.2, 0.6)
    assert (m.metallic, m.roughness) == f32(0.3, 0.7)
    assert m.base_color_image is None and m.base_color_mime == ""
    assert info.as_dict()["source_material"]["base_color"] == list(f32(0.8, 0.4, 0.2, 0.6))
    assert not _codes(info.warnings, "W105") and not _codes(info.warnings, "W106")


def test_unauthored_inputs_are_usdpreviewsurface_defaults_and_specular_workflow_has_no_metal(tmp_path):
    stage, mesh = _stage(tmp_path / "q.usda")
    material, _ = _material(stage, "bare", metallic=0.9, useSpecularWorkflow=1)
    _bind(mesh.GetPrim(), material)
    stage.Save()
    m = load(tmp_path / "q.usda").info.source_material
    assert m.base_color == (0.18, 0.18, 0.18, 1.0) and (m.metallic, m.roughness) == (0.0, 0.5)  # the spec


def test_a_mesh_without_a_binding_has_no_material(tmp_path):
    stage, _ = _stage(tmp_path / "q.usda")
    _material(stage, "unbound", diffuseColor=(1.0, 0.0, 0.0))
    stage.Save()
    assert load(tmp_path / "q.usda").info.source_material is None


def test_a_surface_that_is_no_usdpreviewsurface_is_no_material(tmp_path):
    stage, mesh = _stage(tmp_path / "q.usda")
    material, _ = _material(stage, "fancy", shader_id="ND_standard_surface_surfaceshader", base=0.8)
    _bind(mesh.GetPrim(), material)
    stage.Save()
    info = load(tmp_path / "q.usda").info
    assert info.source_material is None
    assert _codes(info.warnings, "W106") == ["q.usda: material 'fancy' has a ND_standard_surface_surfaceshader "
                                             "shader, not a UsdPreviewSurface: not kept"]


def test_geomsubsets_count_their_faces_and_the_largest_material_is_kept(tmp_path):
    """3 quads (6 triangles): one bound to "button" by a materialBind subset, the prim to "skin"."""
    from pxr import UsdShade

    stage, mesh = _stage(tmp_path / "q.usda", quads=3)
    skin, _ = _material(stage, "skin", diffuseColor=(0.9, 0.7, 0.6))
    button, _ = _material(stage, "button", diffuseColor=(0.1, 0.1, 0.1))
    _bind(mesh.GetPrim(), skin)
    subset = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).CreateMaterialBindSubset("b", [2])
    _bind(subset.GetPrim(), button)
    stage.Save()
    info = load(tmp_path / "q.usda").info
    assert info.source_material.name == "skin" and info.source_material.base_color == f32(0.9, 0.7, 0.6, 1.0)
    assert _codes(info.warnings, "W106") == ["q.usda /Quad: 2 materials: the asset keeps one, 'skin' (4 faces); "
                                             "2 faces use others and get it too"]
    # the subset's material wins when it covers more: two of the three quads
    subset.GetIndicesAttr().Set([0, 2])
    stage.Save()
    assert load(tmp_path / "q.usda").info.source_material.name == "button"


# --- textures ---------------------------------------------------------------------------

def test_a_diffuse_texture_gives_its_bytes_and_its_scale(tmp_path):
    png = _png()
    (tmp_path / "tex").mkdir()
    (tmp_path / "tex" / "albedo.png").write_bytes(png)
    loaded = load(_textured(tmp_path / "q.usda", "./tex/albedo.png", scale=(0.5, 0.25, 1.0, 0.75)))
    m = loaded.info.source_material
    assert m.base_color_image == png and m.base_color_mime == "image/png"
    assert m.base_color == f32(0.5, 0.25, 1.0, 0.5 * 0.75)  # opacity x the scale's alpha
    assert (m.metallic, m.roughness) == (0.25, 0.5)  # roughness reads the texture: UsdPreviewSurface's default
    assert loaded.mesh.material_uv is not None
    assert not _codes(loaded.info.warnings, "W105") and not _codes(loaded.info.warnings, "W106")


def test_a_jpeg_texture_keeps_its_bytes_and_a_tga_becomes_png(tmp_path):
    from PIL import Image

    rgb = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    Image.fromarray(rgb).save(tmp_path / "a.jpg", quality=90)
    m = load(_textured(tmp_path / "j.usda", "a.jpg")).info.source_material
    assert m.base_color_image == (tmp_path / "a.jpg").read_bytes() and m.base_color_mime == "image/jpeg"
    Image.fromarray(rgb).save(tmp_path / "a.tga")
    m = load(_textured(tmp_path / "t.usda", "a.tga")).info.source_material
    assert m.base_color_mime == "image/png"
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(m.base_color_image))), rgb)  # TGA is lossless


def test_a_texture_relative_to_a_referenced_layer(tmp_path):
    """The texture path is relative to the layer that authored it (sub/part.usda), not to the root."""
    png = _png((1, 2, 3))
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "look.png").write_bytes(png)
    (tmp_path / "look.png").write_bytes(_png((4, 5, 6)))  # beside the root: not the one
    _textured(tmp_path / "sub" / "part.usda", "./look.png", root="/Asset")
    (tmp_path / "root.usda").write_text('#usda 1.0\n(\n    defaultPrim = "Root"\n    metersPerUnit = 0.1\n)\n'
                                        'def Xform "Root" (\n    references = @./sub/part.usda@</Asset>\n)\n{\n}\n')
    m = load(tmp_path / "root.usda").info.source_material
    assert m.name == "paint" and m.base_color_image == png


def test_a_usdz_texture_is_read_from_inside_the_package(tmp_path):
    from pxr import UsdUtils

    png = _png((9, 99, 199))
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "albedo.png").write_bytes(png)
    _textured(tmp_path / "src" / "q.usda", "./albedo.png")
    assert UsdUtils.CreateNewUsdzPackage(str(tmp_path / "src" / "q.usda"), str(tmp_path / "q.usdz"))
    with zipfile.ZipFile(tmp_path / "q.usdz") as z:
        inner = [n for n in z.namelist() if n.endswith(".png")]
        packed = z.read(inner[0])
    assert packed == png and not (tmp_path / "albedo.png").exists()
    (tmp_path / "src" / "albedo.png").write_bytes(b"not the packed one")  # nothing beside is read
    m = load(tmp_path / "q.usdz").info.source_material
    assert m.name == "paint" and m.base_color_image == png and m.base_color_mime == "image/png"


def test_a_usdz_relative_path_the_package_lacks_is_missing_even_beside_it(tmp_path):
    from pxr import Sdf

    _textured(tmp_path / "layer.usda", "./beside.png")
    (tmp_path / "beside.png").write_bytes(_png())
    writer = Sdf.ZipFileWriter.CreateNew(str(tmp_path / "q.usdz"))
    writer.AddFile(str(tmp_path / "layer.usda"), "layer.usda")
    writer.Save()
    info = load(tmp_path / "q.usdz").info
    assert info.source_material.base_color_image is None
    assert _codes(info.warnings, "W105") == ["USD asset './beside.png' not read: no such file beside the input; "
                                             "the asset keeps the material's factors without it"]


@pytest.mark.parametrize("suffix", [".usda", ".usdz"])
@pytest.mark.parametrize("file", ["/etc/hostname", "../secret.png", "file:///etc/hostname"])
def test_a_refused_texture_warns_once_and_keeps_the_factors(tmp_path, suffix, file):
    from pxr import Sdf

    (tmp_path / "in").mkdir()
    (tmp_path / "secret.png").write_bytes(_png())
    layer = _textured(tmp_path / "in" / "q.usda", file, scale=(0.5, 0.5, 0.5, 1.0), fallback=(0.2, 0.3, 0.4, 1.0))
    path = layer
    if suffix == ".usdz":
        path = tmp_path / "in" / "q.usdz"
        writer = Sdf.ZipFileWriter.CreateNew(str(path))
        writer.AddFile(str(layer), "q.usda")
        writer.Save()
    info = load(path).info
    m = info.source_material
    assert m.base_color_image is None and m.base_color_mime == ""
    assert m.base_color == f32(0.2, 0.3, 0.4, 0.5)  # the texture's fallback (what USD shows without it)
    why = {"/etc/hostname": "an absolute path; pass --allow-refs DIR to allow a folder",
           "../secret.png": f"it resolves outside the input's folder {(tmp_path / 'in').resolve()}; "
                            "pass --allow-refs DIR to allow a folder",
           "file:///etc/hostname": "a file: URI (outside every --allow-refs folder); "
                                   "pass --allow-refs DIR to allow a folder"}[file]
    assert _codes(info.warnings, "W105") == [f"USD asset {file!r} not read: {why}"]


def test_allow_refs_lets_a_texture_outside_the_folder_be_read(tmp_path):
    (tmp_path / "in").mkdir()
    png = _png((5, 6, 7))
    (tmp_path / "shared.png").write_bytes(png)
    path = _textured(tmp_path / "in" / "q.usda", "../shared.png")
    info = load(path, LoadOptions(allow_refs=(str(tmp_path),))).info
    assert info.source_material.base_color_image == png and not _codes(info.warnings, "W105")


def test_a_missing_or_broken_texture_warns_and_keeps_the_factors(tmp_path):
    info = load(_textured(tmp_path / "q.usda", "./absent.png", scale=(0.5, 0.25, 0.125, 1.0))).info
    assert info.source_material.base_color_image is None
    assert info.source_material.base_color == (0.5, 0.25, 0.125, 0.5)  # the scale: no fallback authored
    assert _codes(info.warnings, "W105") == ["USD asset './absent.png' not read: no such file beside the input; "
                                             "the asset keeps the material's factors without it"]
    (tmp_path / "broken.png").write_bytes(_png()[:30])
    info = load(_textured(tmp_path / "b.usda", "./broken.png")).info
    assert info.source_material.base_color_image is None
    assert _codes(info.warnings, "W105") == ["USD asset './broken.png' not read: not an image Pillow decodes; "
                                             "the asset keeps the material's factors without it"]


def test_a_texture_on_another_primvar_keeps_only_the_factors(tmp_path):
    (tmp_path / "a.png").write_bytes(_png())
    info = load(_textured(tmp_path / "q.usda", "a.png", varname="uv2", scale=(0.5, 0.5, 0.5, 1.0))).info
    assert info.source_material.base_color_image is None and info.source_material.base_color == (0.5, 0.5, 0.5, 0.5)
    assert _codes(info.warnings, "W106") == ["q.usda: material 'paint': its diffuse texture reads primvar 'uv2', "
                                             "not the mesh's UVs 'st': only its factors are kept"]


# --- round trip -------------------------------------------------------------------------

def _glb_base_color_image(path: Path) -> bytes:
    """The encoded bytes of the image of the first material's baseColorTexture of a GLB, cut here."""
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n])
    binary = data[20 + n + 8:]
    texture = tree["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["index"]
    view = tree["bufferViews"][tree["images"][tree["textures"][texture]["source"]]["bufferView"]]
    start = view.get("byteOffset", 0)
    return binary[start:start + view["byteLength"]]


def test_duck_through_usd_keeps_its_texture_and_factors(tmp_path):
    """Duck.glb -> .usda (with its basecolor.png sidecar) -> bake again: the second asset's GLB holds
    the Duck's own image bytes, and the factors are the Duck's glTF factors."""
    small = ("--quality", "draft", "--texture-size", "64", "--no-preview", "--sigma0", "5mm")
    p = run("bake", DUCK, "-o", tmp_path / "a", *small, "--formats", "usda")
    assert p.returncode == 0, p.stderr
    usda = tmp_path / "a" / "trimesh_Duck.usda"
    image = _glb_base_color_image(DUCK)
    assert (tmp_path / "a" / "basecolor.png").read_bytes() == image
    p = run("bake", usda, "-o", tmp_path / "b", *small, "--formats", "glb")
    assert p.returncode == 0, p.stderr
    assert "W105" not in p.stderr and "W106" not in p.stderr
    assert _glb_base_color_image(tmp_path / "b" / "trimesh_Duck.glb") == image
    m = load(usda).info.source_material
    duck = json.loads(DUCK.read_bytes()[20:20 + struct.unpack_from("<I", DUCK.read_bytes(), 12)[0]])
    pbr = duck["materials"][0]["pbrMetallicRoughness"]
    assert m.base_color == tuple(pbr.get("baseColorFactor", (1.0, 1.0, 1.0, 1.0)))
    assert (m.metallic, m.roughness) == (pbr.get("metallicFactor", 1.0), pbr.get("roughnessFactor", 1.0))
    assert m.base_color_image == image
    info = json.loads((tmp_path / "b" / "manifest.json").read_text())["stats"]["load"]["info"]
    assert info["source_material"]["base_color_texture"]["bytes"] == len(image)


BLENDER_USD_EXPORT = """
import sys
import bpy
src, *outs = sys.argv[1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
for out in outs:
    bpy.ops.wm.usd_export(filepath=out, export_materials=True, generate_preview_surface=True,
                          export_textures_mode="NEW", relative_paths=True)
"""


def test_blenders_usd_export_of_the_duck_keeps_its_texture_bytes(tmp_path):
    """A third party's USD: Blender 5 imports Duck.glb and exports .usda (texture in textures/) and .usdz
    (texture packed); either reads back with the Duck's own PNG bytes and glTF factors."""
    import os
    import subprocess

    from helpers import BLENDER_PYTHON

    if not BLENDER_PYTHON.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"CI is missing {BLENDER_PYTHON} (bpy): fix scripts/install.sh")
        pytest.skip(f"bpy (Blender as a Python module) is not installed in {BLENDER_PYTHON}")
    outs = [tmp_path / "usda" / "duck.usda", tmp_path / "usdz" / "duck.usdz"]
    for out in outs:
        out.parent.mkdir()  # Blender writes into existing folders only
    p = subprocess.run([str(BLENDER_PYTHON), "-c", BLENDER_USD_EXPORT, str(DUCK), *map(str, outs)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and all(o.is_file() for o in outs), p.stderr[-2000:]
    image = _glb_base_color_image(DUCK)
    for out in outs:
        info = load(out).info
        m = info.source_material
        assert m.name == "blinn3_fx"  # Blender's prim name for glTF's "blinn3-fx"
        assert m.base_color_image == image and m.base_color_mime == "image/png"
        assert m.base_color == (1.0, 1.0, 1.0, 1.0) and (m.metallic, m.roughness) == (0.0, 1.0)
        assert info.has_uv and not _codes(info.warnings, "W105") and not _codes(info.warnings, "W106")

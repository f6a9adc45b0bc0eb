"""glTF and USD exporters: real validators (Khronos glTF-Validator, UsdValidation as usdchecker
runs it), read-back through trimesh and pxr, determinism, and bad paths."""

import json
import os
import struct
import zlib

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError, WriteError
from cdrf_bake.io.asset import ExportAsset, SourceMaterial
from cdrf_bake.io.exr import write_exr
from cdrf_bake.io.gltf import build_gltf, glb_bytes, write_gltf
from cdrf_bake.io.usd import read_cdrf_params, write_usd
from cdrf_bake.io.validate import check_usd, usd_issues
from helpers import validated

R = 0.01  # sphere radius, m
TEXTURES = {"curvature_exr": "curvature.exr", "curvature_png": "curvature.png", "lut": "lut.exr"}
LUT = {"v_axis": "sigma", "v_max": 3.0, "width": 512, "height": 128, "domain": "line",
       "u_map": "texel i holds n_dot_l = -1 + 2 i / (W - 1)", "v_map": "row j holds sigma = v_max * j / (H - 1)"}


def uv_sphere(nlat=24, nlon=42):
    """A latitude-longitude sphere of radius R split at its seam: 1932 faces, no degenerate one."""
    t, p = np.meshgrid(np.linspace(0, np.pi, nlat + 1), np.linspace(0, 2 * np.pi, nlon + 1), indexing="ij")
    n = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    uv = np.stack([p / (2 * np.pi), 1 - t / np.pi], -1).reshape(-1, 2)
    i = np.arange(n.shape[0]).reshape(nlat + 1, nlon + 1)
    a, b, c, d = i[:-1, :-1], i[:-1, 1:], i[1:, :-1], i[1:, 1:]
    faces = np.concatenate([np.stack([a, c, d], -1)[1:].reshape(-1, 3), np.stack([a, d, b], -1)[:-1].reshape(-1, 3)])
    return n * R, n / np.linalg.norm(n, axis=1, keepdims=True), uv, faces


def make_asset(scales=3, up_axis="Y", textures=TEXTURES) -> ExportAsset:
    pos, nrm, uv, faces = uv_sphere()
    # mean curvature 1/r at every scale, perturbed per vertex and scale so that a
    # mix-up of vertices or columns shows
    curvature = (1 / R) * (1 + 0.01 * np.arange(scales) * nrm[:, 2:3])
    return ExportAsset(pos, nrm, uv, faces, curvature, scales_m=tuple(0.001 * j for j in range(scales)),
                       sigma0_m=(0.0022, 0.0018, 0.0015), channel_scale=(0, min(1, scales - 1), min(2, scales - 1)),
                       material="marble", up_axis=up_axis, textures=dict(textures),
                       png_decode=tuple((200.0, -100.0) for _ in range(min(scales, 3))), lut=LUT, name="sphere")


def png16(w=8, h=4) -> bytes:
    """A valid 16-bit RGBA PNG made with zlib."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    rows = b"".join(b"\0" + bytes((x * 7 + y) % 256 for x in range(w * 8)) for y in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 6, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


@pytest.fixture
def sidecars(tmp_path):
    """The sidecar files the asset names, written beside it (small real EXRs and a PNG)."""
    write_exr(tmp_path / "curvature.exr", {c: np.full((4, 8), 100.0) for c in "RGBA"}, {})
    write_exr(tmp_path / "lut.exr", {"Y": np.linspace(0, 1, 32).reshape(4, 8)}, {})
    (tmp_path / "curvature.png").write_bytes(png16())
    return tmp_path


def read_glb(path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    magic, version, total = struct.unpack_from("<4sII", data)
    assert (magic, version, total) == (b"glTF", 2, len(data)) and total % 4 == 0
    n_json, kind = struct.unpack_from("<II", data, 12)
    assert kind == 0x4E4F534A and n_json % 4 == 0
    n_bin, kind = struct.unpack_from("<II", data, 20 + n_json)
    assert kind == 0x004E4942 and n_bin % 4 == 0
    return json.loads(data[20:20 + n_json]), data[28 + n_json:28 + n_json + n_bin]


def accessor(doc, blob, name) -> np.ndarray:
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"][name]]
    view = doc["bufferViews"][acc["bufferView"]]
    assert view["byteOffset"] % 4 == 0
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    a = np.frombuffer(blob, np.float32, acc["count"] * width, view["byteOffset"] + acc.get("byteOffset", 0))
    return a.reshape(acc["count"], width)


# --- glTF --------------------------------------------------------------------------------------

def material_asset(mime="image/png", **kw) -> ExportAsset:
    """tests/uvsphere's sphere with the input's own UVs (mirrored in u, so they differ from the
    curvature's) and its material: a base colour factor, metallic, roughness and a small image."""
    from uvsphere import sphere_asset

    image = base_color_image(mime)
    a = sphere_asset(textures=dict(TEXTURES), png_decode=((200.0, -100.0),), lut=LUT, name="sphere", **kw)
    uv_material = np.c_[1.0 - a.uv[:, 0], 0.25 + 0.5 * a.uv[:, 1]]
    source = SourceMaterial("skin", (0.9, 0.6, 0.5, 1.0), 0.25, 0.7, image, mime)
    return ExportAsset(**{**a.__dict__, "uv_material": uv_material, "source_material": source, "color": (0.9, 0.6, 0.5)})


def base_color_image(mime="image/png") -> bytes:
    """An 8 x 4 8-bit RGB image encoded by Pillow (an independent encoder)."""
    import io

    from PIL import Image

    out = io.BytesIO()
    pixels = np.zeros((4, 8, 3), np.uint8)
    pixels[..., 0], pixels[..., 1] = 200, np.arange(8) * 30
    Image.fromarray(pixels).save(out, format={"image/png": "PNG", "image/jpeg": "JPEG"}[mime])
    return out.getvalue()


def view_bytes(doc, blob, view_index) -> bytes:
    view = doc["bufferViews"][view_index]
    return blob[view["byteOffset"]:view["byteOffset"] + view["byteLength"]]


def test_glb_validates_and_reads_back(tmp_path):
    import trimesh

    asset = make_asset(up_axis="Z")
    png = png16()
    assert write_gltf(tmp_path / "a.glb", asset, png) == [tmp_path / "a.glb"]
    issues = validated(tmp_path / "a.glb")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    # glTF-Validator 2.0.0-dev.3.10 does not know KHR_materials_diffuse_transmission (an info); the
    # curvature texture and TEXCOORD_0 are used (by the volume's thicknessTexture): nothing else
    assert [(m["code"], m["pointer"]) for m in issues["messages"]] == [("UNSUPPORTED_EXTENSION", "/extensionsUsed/0")]

    doc, blob = read_glb(tmp_path / "a.glb")
    f32 = np.float32
    np.testing.assert_array_equal(accessor(doc, blob, "TEXCOORD_0"), np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]].astype(f32))
    assert "TEXCOORD_1" not in doc["meshes"][0]["primitives"][0]["attributes"]
    material = doc["materials"][0]
    assert material["extras"]["cdrf"] == asset.cdrf_params() | {"curvature_texture": 0}
    assert material["extras"]["cdrf"]["schema"] == "cdrf-bake/2" and material["extras"]["cdrf"]["curvature_texcoord"] == 0
    # no input material: the fallback colour (ExportAsset.color) and the default metallic / roughness
    assert material["pbrMetallicRoughness"] == {"baseColorFactor": [0.8, 0.8, 0.8, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.5}
    assert material["extensions"] == {
        "KHR_materials_diffuse_transmission": {"diffuseTransmissionFactor": 0.5,
                                               "diffuseTransmissionTexture": {"index": 0, "texCoord": 0},
                                               "diffuseTransmissionColorFactor": [0.8, 0.8, 0.8]},
        "KHR_materials_transmission": {"transmissionFactor": 0.001},
        "KHR_materials_volume": {"thicknessFactor": 0.001, "thicknessTexture": {"index": 0, "texCoord": 0}}}
    assert doc["extensionsUsed"] == ["KHR_materials_diffuse_transmission", "KHR_materials_transmission",
                                     "KHR_materials_volume"] and "extensionsRequired" not in doc
    image = doc["images"][doc["textures"][0]["source"]]
    assert image["mimeType"] == "image/png" and view_bytes(doc, blob, image["bufferView"]) == png
    assert doc["samplers"][doc["textures"][0]["sampler"]] == {"magFilter": 9729, "minFilter": 9729, "wrapS": 33071, "wrapT": 33071}
    assert doc["nodes"][0]["rotation"] == pytest.approx([-2 ** -0.5, 0, 0, 2 ** -0.5])  # Z-up -> glTF's Y-up

    scene = trimesh.load(tmp_path / "a.glb", process=False)
    mesh = scene.geometry["sphere"]  # mesh-local coordinates: the node rotation is not applied
    np.testing.assert_array_equal(mesh.vertices, asset.positions.astype(f32))
    np.testing.assert_array_equal(mesh.faces, asset.faces)
    np.testing.assert_allclose(mesh.vertex_normals, asset.normals.astype(f32), atol=1e-6)
    np.testing.assert_allclose(mesh.visual.uv, asset.uv, atol=1e-7)  # trimesh flips v back
    np.testing.assert_array_equal(mesh.vertex_attributes["_CURVATURE"], asset.curvature.astype(f32))


@pytest.mark.parametrize("mime", ["image/png", "image/jpeg"])
def test_glb_keeps_the_input_material_and_uvs(tmp_path, mime):
    asset = material_asset(mime)
    png = png16()
    write_gltf(tmp_path / "a.glb", asset, png)
    issues = validated(tmp_path / "a.glb")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    assert [m["code"] for m in issues["messages"]] == ["UNSUPPORTED_EXTENSION"]  # diffuse transmission, unknown to it

    doc, blob = read_glb(tmp_path / "a.glb")
    f32 = np.float32
    # TEXCOORD_0 = the input's UVs (its image's), TEXCOORD_1 = the curvature's, both with glTF's v = 1 - v
    np.testing.assert_array_equal(accessor(doc, blob, "TEXCOORD_0"),
                                  np.c_[asset.uv_material[:, 0], 1 - asset.uv_material[:, 1]].astype(f32))
    np.testing.assert_array_equal(accessor(doc, blob, "TEXCOORD_1"), np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]].astype(f32))
    material = doc["materials"][0]
    pbr = material["pbrMetallicRoughness"]
    assert material["name"] == "skin"
    assert pbr["baseColorFactor"] == [0.9, 0.6, 0.5, 1.0] and (pbr["metallicFactor"], pbr["roughnessFactor"]) == (0.25, 0.7)
    base = doc["textures"][pbr["baseColorTexture"]["index"]]
    assert pbr["baseColorTexture"]["texCoord"] == 0
    assert doc["images"][base["source"]]["mimeType"] == mime
    assert view_bytes(doc, blob, doc["images"][base["source"]]["bufferView"]) == asset.source_material.base_color_image
    # one curvature texture behind both slots, read with TEXCOORD_1; the extras name it and its UV set
    cdrf = material["extras"]["cdrf"]
    t = cdrf["curvature_texture"]
    assert t != pbr["baseColorTexture"]["index"] and cdrf["curvature_texcoord"] == 1
    ext = material["extensions"]
    assert ext["KHR_materials_diffuse_transmission"]["diffuseTransmissionTexture"] == {"index": t, "texCoord": 1}
    assert ext["KHR_materials_volume"]["thicknessTexture"] == {"index": t, "texCoord": 1}
    assert ext["KHR_materials_diffuse_transmission"]["diffuseTransmissionColorFactor"] == [0.9, 0.6, 0.5]
    assert view_bytes(doc, blob, doc["images"][doc["textures"][t]["source"]]["bufferView"]) == png


def test_glb_fallback_colour_without_input_material(tmp_path):
    asset = ExportAsset(**{**make_asset().__dict__, "color": (0.7, 0.5, 0.25)})
    doc, _ = build_gltf(asset, png16())
    material = doc["materials"][0]
    assert material["name"] == "cdrf_marble" and "baseColorTexture" not in material["pbrMetallicRoughness"]
    assert material["pbrMetallicRoughness"]["baseColorFactor"] == [0.7, 0.5, 0.25, 1.0]
    assert material["extensions"]["KHR_materials_diffuse_transmission"]["diffuseTransmissionColorFactor"] == [0.7, 0.5, 0.25]
    # an input material without an image: its factors, no texture but the curvature's
    source = SourceMaterial("flat", (0.2, 0.4, 0.6, 1.0), 0.0, 0.3)
    doc, _ = build_gltf(ExportAsset(**{**asset.__dict__, "source_material": source}), png16())
    assert doc["materials"][0]["pbrMetallicRoughness"] == {"baseColorFactor": [0.2, 0.4, 0.6, 1.0], "metallicFactor": 0.0,
                                                           "roughnessFactor": 0.3}
    assert len(doc["textures"]) == 1 and doc["materials"][0]["extras"]["cdrf"]["curvature_texture"] == 0


def test_gltf_with_bin_sidecar(tmp_path):
    asset = make_asset()
    written = write_gltf(tmp_path / "a b.gltf", asset, png16())
    assert written == [tmp_path / "a b.gltf", tmp_path / "a b.bin"]
    issues = validated(tmp_path / "a b.gltf")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    doc = json.loads((tmp_path / "a b.gltf").read_text())
    assert doc["buffers"] == [{"byteLength": (tmp_path / "a b.bin").stat().st_size, "uri": "a%20b.bin"}]
    assert "rotation" not in doc["nodes"][0]
    assert (tmp_path / "a b.bin").read_bytes() == build_gltf(asset, png16())[1]


@pytest.mark.parametrize("scales, kind", [(1, "SCALAR"), (2, "VEC2"), (5, "VEC4")])
def test_curvature_attribute_per_scale_count(tmp_path, scales, kind):
    asset = make_asset(scales)
    write_gltf(tmp_path / "a.glb", asset, None)  # no PNG: no image, no texture, no curvature extension
    issues = validated(tmp_path / "a.glb")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    doc, blob = read_glb(tmp_path / "a.glb")
    assert "textures" not in doc and "images" not in doc and "extensionsUsed" not in doc
    assert "extensions" not in doc["materials"][0]
    assert doc["materials"][0]["extras"]["cdrf"] == asset.cdrf_params()
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["_CURVATURE"]]
    assert (acc["type"], acc["componentType"]) == (kind, 5126)
    np.testing.assert_array_equal(accessor(doc, blob, "_CURVATURE"), asset.curvature[:, :4].astype(np.float32))


def test_gltf_bytes_are_deterministic(tmp_path):
    for name in ("a.glb", "b.glb"):
        write_gltf(tmp_path / name, make_asset(), png16())
    assert (tmp_path / "a.glb").read_bytes() == (tmp_path / "b.glb").read_bytes()
    for name in ("m.glb", "n.glb"):
        write_gltf(tmp_path / name, material_asset(), png16())
    assert (tmp_path / "m.glb").read_bytes() == (tmp_path / "n.glb").read_bytes()
    write_gltf(tmp_path / "c.gltf", make_asset(), png16())
    first = (tmp_path / "c.gltf").read_bytes(), (tmp_path / "c.bin").read_bytes()
    write_gltf(tmp_path / "c.gltf", make_asset(), png16())
    assert ((tmp_path / "c.gltf").read_bytes(), (tmp_path / "c.bin").read_bytes()) == first


def test_validator_fires_on_a_broken_glb(tmp_path):
    doc, blob = build_gltf(make_asset(), None)
    doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["min"][0] -= 1.0
    (tmp_path / "bad.glb").write_bytes(glb_bytes(doc, blob))
    issues = validated(tmp_path / "bad.glb")
    assert issues["numErrors"] >= 1
    assert "ACCESSOR_MIN_MISMATCH" in {m["code"] for m in issues["messages"]}


# --- USD ---------------------------------------------------------------------------------------

def surface_inputs(material) -> dict:
    """Every input of the material's UsdPreviewSurface: name -> ("value", v) or ("from", "<shader>.<output>");
    asserts none is left neither valued nor connected."""
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    found = {}
    for i in surface.GetInputs():
        if i.HasConnectedSource():
            source, output, _ = i.GetConnectedSource()
            found[i.GetBaseName()] = ("from", f"{source.GetPrim().GetName()}.{output}")
        else:
            assert i.GetAttr().HasAuthoredValue(), i.GetBaseName()
            v = i.Get()  # float32 values, rounded to compare with decimals
            found[i.GetBaseName()] = ("value", tuple(round(float(c), 6) for c in v) if hasattr(v, "__len__") else round(v, 6))
    return found


def shader_inputs(material, name) -> dict:
    """A shader's inputs: name -> value, or "<shader>.<output>" for a connected one (+ "id")."""
    from pxr import Sdf, UsdShade

    shader = UsdShade.Shader(material.GetPrim().GetChild(name))
    out = {"id": shader.GetIdAttr().Get()}
    for i in shader.GetInputs():
        if i.HasConnectedSource():
            source, output, _ = i.GetConnectedSource()
            out[i.GetBaseName()] = f"{source.GetPrim().GetName()}.{output}"
        else:
            v = i.Get()
            out[i.GetBaseName()] = v.path if isinstance(v, Sdf.AssetPath) else (tuple(v) if hasattr(v, "__len__") and not isinstance(v, str) else v)
    return out


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usdz"])
@pytest.mark.parametrize("up_axis", ["Y", "Z"])
def test_usd_complies_and_reads_back(sidecars, suffix, up_axis):
    from pxr import Usd, UsdGeom, UsdShade

    asset = make_asset(up_axis=up_axis)
    path = sidecars / f"a{suffix}"
    assert write_usd(path, asset) == [path]
    assert usd_issues(path) == {"errors": [], "warnings": [], "infos": []}

    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == up_axis
    root = stage.GetDefaultPrim()
    assert root.GetPath() == "/sphere" and Usd.ModelAPI(root).GetKind() == "component"
    mesh = UsdGeom.Mesh(root.GetChild("mesh"))
    f32 = np.float32
    np.testing.assert_array_equal(np.array(mesh.GetPointsAttr().Get()), asset.positions.astype(f32))
    np.testing.assert_array_equal(np.array(mesh.GetNormalsAttr().Get()), asset.normals.astype(f32))
    assert mesh.GetNormalsInterpolation() == "vertex"
    np.testing.assert_array_equal(np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), asset.faces)
    primvars = UsdGeom.PrimvarsAPI(mesh)
    st = primvars.GetPrimvar("st")
    assert st.GetTypeName() == "texCoord2f[]" and st.GetInterpolation() == "vertex"
    np.testing.assert_array_equal(np.array(st.Get()), asset.uv.astype(f32))  # bottom-left, not flipped
    assert not primvars.HasPrimvar("st1") and not primvars.HasPrimvar("curvature_0")
    curvature = primvars.GetPrimvar("_CURVATURE")  # the glTF attribute's name; 3 scales: a float3
    assert curvature.GetTypeName() == "float3[]" and curvature.GetInterpolation() == "vertex"
    np.testing.assert_array_equal(np.array(curvature.Get()), asset.curvature.astype(f32))
    assert tuple(primvars.GetPrimvar("displayColor").Get()[0]) == pytest.approx((0.8, 0.8, 0.8))

    material = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()[0]
    assert material.GetPath() == "/sphere/Looks/cdrf"
    assert read_cdrf_params(material.GetPrim()) == asset.cdrf_params()
    # no input material: the fallback colour; the curvature PNG drives clearcoatRoughness under a zero clearcoat
    assert surface_inputs(material) == {"diffuseColor": ("value", (0.8, 0.8, 0.8)), "metallic": ("value", 0.0),
                                        "roughness": ("value", 0.5), "clearcoat": ("value", 0.0),
                                        "clearcoatRoughness": ("from", "curvature.a")}
    assert shader_inputs(material, "curvature") == {
        "id": "UsdUVTexture", "file": "./curvature.png", "sourceColorSpace": "raw", "wrapS": "clamp", "wrapT": "clamp",
        "st": "stReader.result", "scale": (200, 200, 200, 1), "bias": (-100, -100, -100, 0)}
    assert shader_inputs(material, "stReader") == {"id": "UsdPrimvarReader_float2", "varname": "st"}
    # the EXR and the LUT are sidecars named by attributes, not texture nodes
    assert sorted(p.GetName() for p in material.GetPrim().GetChildren()) == ["PreviewSurface", "curvature", "stReader"]
    if suffix == ".usdz":
        import zipfile

        assert zipfile.ZipFile(path).namelist() == ["a.usdc", "curvature.exr", "curvature.png", "lut.exr"]


@pytest.mark.parametrize("suffix", [".usda", ".usdz"])
@pytest.mark.parametrize("mime", ["image/png", "image/jpeg"])
def test_usd_keeps_the_input_material_and_uvs(sidecars, suffix, mime):
    from pxr import Usd, UsdGeom, UsdShade

    asset = material_asset(mime)
    path = sidecars / f"a{suffix}"
    name = "basecolor.png" if mime == "image/png" else "basecolor.jpg"
    written = write_usd(path, asset)
    assert usd_issues(path) == {"errors": [], "warnings": [], "infos": []}
    if suffix == ".usdz":
        import zipfile

        assert written == [path] and not (sidecars / name).exists()
        z = zipfile.ZipFile(path)
        assert z.namelist() == ["a.usdc", "curvature.exr", "curvature.png", "lut.exr", name]
        assert z.read(name) == asset.source_material.base_color_image
    else:
        assert written == [path, sidecars / name]
        assert (sidecars / name).read_bytes() == asset.source_material.base_color_image

    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/sphere/mesh"))
    primvars = UsdGeom.PrimvarsAPI(mesh)
    f32 = np.float32
    np.testing.assert_array_equal(np.array(primvars.GetPrimvar("st").Get()), asset.uv_material.astype(f32))
    np.testing.assert_array_equal(np.array(primvars.GetPrimvar("st1").Get()), asset.uv.astype(f32))
    assert primvars.GetPrimvar("st1").GetTypeName() == "texCoord2f[]"
    assert primvars.GetPrimvar("_CURVATURE").GetTypeName() == "float[]"  # one scale: a float
    np.testing.assert_array_equal(np.array(primvars.GetPrimvar("_CURVATURE").Get()), asset.curvature[:, 0].astype(f32))

    material = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()[0]
    assert read_cdrf_params(material.GetPrim())["curvature_texcoord"] == 1
    assert surface_inputs(material) == {"diffuseColor": ("from", "basecolor.rgb"), "metallic": ("value", 0.25),
                                        "roughness": ("value", 0.7), "clearcoat": ("value", 0.0),
                                        "clearcoatRoughness": ("from", "curvature.a")}
    assert shader_inputs(material, "basecolor") == {
        "id": "UsdUVTexture", "file": f"./{name}", "sourceColorSpace": "sRGB", "wrapS": "repeat", "wrapT": "repeat",
        "st": "stReader.result", "scale": pytest.approx((0.9, 0.6, 0.5, 1.0))}
    assert shader_inputs(material, "curvature")["st"] == "st1Reader.result"  # the curvature UVs
    assert shader_inputs(material, "st1Reader") == {"id": "UsdPrimvarReader_float2", "varname": "st1"}
    assert shader_inputs(material, "stReader") == {"id": "UsdPrimvarReader_float2", "varname": "st"}


@pytest.mark.parametrize("scales, type_name", [(1, "float[]"), (2, "float2[]"), (3, "float3[]"), (5, "float4[]")])
def test_usd_curvature_primvar_per_scale_count(sidecars, scales, type_name):
    from pxr import Usd, UsdGeom

    asset = make_asset(scales)
    write_usd(sidecars / "a.usda", asset)
    stage = Usd.Stage.Open(str(sidecars / "a.usda"))
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/sphere/mesh")).GetPrimvar("_CURVATURE")
    assert pv.GetTypeName() == type_name and pv.GetInterpolation() == "vertex"
    values = np.array(pv.Get()).reshape(len(asset.positions), -1)
    np.testing.assert_array_equal(values, asset.curvature[:, :4].astype(np.float32))  # as glTF: the first 4 scales


def test_usd_bytes_are_deterministic(sidecars):
    import zipfile

    for make in (make_asset, material_asset):
        for suffix in (".usda", ".usdc", ".usdz"):
            write_usd(sidecars / f"a{suffix}", make())
            first = (sidecars / f"a{suffix}").read_bytes()
            write_usd(sidecars / f"a{suffix}", make())
            assert (sidecars / f"a{suffix}").read_bytes() == first
    # USD stamps the packing time into the zip; we reset it, so packages made at different times match
    z = zipfile.ZipFile(sidecars / "a.usdz")
    assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)} and z.testzip() is None


def test_usd_png_name_override_and_single_scale(sidecars):
    from pxr import Usd

    (sidecars / "k.png").write_bytes(png16())
    asset = make_asset(scales=1, textures={"curvature_exr": "curvature.exr", "lut": "lut.exr"})
    write_usd(sidecars / "a.usda", asset, curvature_png_name="k.png")
    assert check_usd(sidecars / "a.usda") == []
    stage = Usd.Stage.Open(str(sidecars / "a.usda"))
    looks = stage.GetPrimAtPath("/sphere/Looks/cdrf")
    assert read_cdrf_params(looks)["textures"] == {**asset.textures, "curvature_png": "k.png"}
    assert looks.GetChild("curvature").GetAttribute("inputs:file").Get().path == "./k.png"
    # no PNG at all: the curvature node reads the EXR (already in 1/m: no scale, no bias)
    write_usd(sidecars / "b.usda", asset)
    assert check_usd(sidecars / "b.usda") == []
    from pxr import UsdShade

    stage = Usd.Stage.Open(str(sidecars / "b.usda"))
    material = UsdShade.Material(stage.GetPrimAtPath("/sphere/Looks/cdrf"))
    curvature = shader_inputs(material, "curvature")
    assert curvature["file"] == "./curvature.exr" and "scale" not in curvature and "bias" not in curvature
    assert surface_inputs(material)["clearcoatRoughness"] == ("from", "curvature.a")


def test_numpy_parameters_export_as_plain_values(sidecars):
    from pxr import Usd

    lut = {**LUT, "width": np.int64(512), "v_max": np.float32(3.0), "size": np.array([512, 128])}
    asset = ExportAsset(**{**make_asset().__dict__, "lut": lut})
    plain = {**asset.cdrf_params(), "lut": {**asset.cdrf_params()["lut"], "width": 512, "size": [512, 128]}}
    write_gltf(sidecars / "a.glb", asset, None)
    assert read_glb(sidecars / "a.glb")[0]["materials"][0]["extras"]["cdrf"] == plain
    write_usd(sidecars / "a.usda", asset)
    stage = Usd.Stage.Open(str(sidecars / "a.usda"))
    assert read_cdrf_params(stage.GetPrimAtPath("/sphere/Looks/cdrf")) == plain


def test_usd_checker_fires(sidecars):
    write_usd(sidecars / "a.usda", make_asset())
    (sidecars / "lut.exr").unlink()
    errors = check_usd(sidecars / "a.usda")
    assert len(errors) == 1 and "MissingReferenceValidator" in errors[0] and "lut.exr" in errors[0]


# --- bad input and bad paths -------------------------------------------------------------------

@pytest.mark.parametrize("name", ["a.glb", "a.gltf", "a.usda", "a.usdc", "a.usdz"])
def test_unwritable_path_is_one_write_error(sidecars, name):
    def write(path):
        return write_gltf(path, make_asset(), png16()) if "gl" in name else write_usd(path, make_asset())

    with pytest.raises(WriteError) as e:
        write(sidecars / "missing" / name)
    assert "missing" in str(e.value) and "\n" not in str(e.value)
    (sidecars / name).mkdir()  # the destination is a folder: the rename fails
    with pytest.raises(WriteError) as e:
        write(sidecars / name)
    assert "\n" not in str(e.value)
    assert sorted(p.name for p in sidecars.iterdir()) == sorted([name, *TEXTURES.values()])  # no temporary left


def test_bad_input_is_one_input_error(sidecars):
    with pytest.raises(InputError, match="must end in"):
        write_gltf(sidecars / "a.obj", make_asset(), None)
    with pytest.raises(InputError, match="must end in"):
        write_usd(sidecars / "a.abc", make_asset())
    with pytest.raises(InputError, match="not a PNG"):
        write_gltf(sidecars / "a.glb", make_asset(), b"GIF89a")
    asset = make_asset()
    asset.positions[3, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        write_usd(sidecars / "a.usda", asset)
    with pytest.raises(InputError, match="normals must be unit"):
        write_gltf(sidecars / "a.glb", ExportAsset(**{**make_asset().__dict__, "normals": make_asset().normals * 2}), None)
    with pytest.raises(InputError, match="NaN or infinity"):
        write_gltf(sidecars / "a.glb", ExportAsset(**{**make_asset().__dict__, "sigma0_m": (np.nan, 0.001, 0.001)}), None)
    good = material_asset()
    bad_material = {
        "neither PNG nor JPEG": {"source_material": SourceMaterial(base_color_image=b"GIF89a....")},
        "is image/png but is declared image/jpeg": {
            "source_material": SourceMaterial(base_color_image=base_color_image(), base_color_mime="image/jpeg")},
        r"base_color must be 4 numbers in \[0, 1\]": {"source_material": SourceMaterial(base_color=(1.2, 0.5, 0.5, 1.0))},
        r"roughness must be": {"source_material": SourceMaterial(roughness=np.nan)},
        r"color must be 3 numbers": {"color": (0.5, 0.5)},
        rf"uv_material must be \({len(good.uv)}, 2\)": {"uv_material": good.uv[:-1]},
    }
    for message, change in bad_material.items():
        for write in (lambda a: write_gltf(sidecars / "a.glb", a, None), lambda a: write_usd(sidecars / "a.usda", a)):
            with pytest.raises(InputError, match=message):
                write(ExportAsset(**{**good.__dict__, **change}))
    (sidecars / "lut.exr").unlink()
    with pytest.raises(InputError, match="lut.exr not found"):
        write_usd(sidecars / "a.usdz", make_asset())
    assert not (sidecars / "a.usdz").exists() and not (sidecars / "a.glb").exists()


# --- the bake's export stage -------------------------------------------------------------------

def test_bake_writes_the_basecolor_sidecar_for_usd(tmp_path, monkeypatch):
    """pipeline.run._export: the input's base colour image is embedded in the GLB and written once as
    the USD's sidecar, listed in the manifest under role "basecolor"."""
    import trimesh

    import cdrf_bake.pipeline.run as run
    from cdrf_bake.pipeline import options as O
    from cdrf_bake.pipeline.plan import resolve

    s = trimesh.creation.icosphere(2)
    trimesh.Trimesh(s.vertices * 0.05, s.faces).export(tmp_path / "ball.obj")
    image = base_color_image()
    build = run.build_asset

    def with_material(*args, **kw):  # what the loader will give for a textured input
        a = build(*args, **kw)
        return ExportAsset(**{**a.__dict__, "uv_material": a.uv[:, ::-1].copy(),
                              "source_material": SourceMaterial("m", base_color_image=image, base_color_mime="image/png")})

    monkeypatch.setattr(run, "build_asset", with_material)
    plan = resolve(O.BakeConfig(target_faces=200, texture_size=64, preview=False, formats="glb,usda,usdz"))
    manifest = run.run_bake(tmp_path / "ball.obj", tmp_path / "out", plan)
    out = tmp_path / "out"
    entry = manifest["outputs"]["basecolor"]
    assert (entry["file"] if isinstance(entry, dict) else entry) == "basecolor.png"
    assert (out / "basecolor.png").read_bytes() == image
    assert check_usd(out / "ball.usda") == [] and check_usd(out / "ball.usdz") == []
    doc, blob = read_glb(out / "ball.glb")
    texture = doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["index"]
    assert view_bytes(doc, blob, doc["images"][doc["textures"][texture]["source"]]["bufferView"]) == image


# --- Blender 5 (bpy) imports -------------------------------------------------------------------

BLENDER_SCRIPT = r"""
import json, sys
import bpy

def downstream(node, seen=()):
    # the sockets the node's outputs reach, following links through converter nodes
    out = []
    for link in node.outputs and [l for s in node.outputs for l in s.links]:
        to = link.to_node
        if to.bl_idname in ("ShaderNodeBsdfPrincipled", "ShaderNodeGroup", "ShaderNodeOutputMaterial"):
            out.append(f"{to.bl_idname}:{link.to_socket.name}")
        elif to.name not in seen:
            out += downstream(to, seen + (to.name,))
    return sorted(set(out))

report = {}
for path in sys.argv[1:]:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.endswith(".glb"):
        bpy.ops.import_scene.gltf(filepath=path)
    else:
        bpy.ops.wm.usd_import(filepath=path)
    mat = next(m for m in bpy.data.materials if m.node_tree)
    nodes = mat.node_tree.nodes
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    inputs = {i.name: {"linked": i.is_linked, "value": list(i.default_value) if hasattr(i.default_value, "__len__") else i.default_value}
              for i in bsdf.inputs if i.name in ("Base Color", "Metallic", "Roughness", "Coat Weight")}
    images = {}
    for n in nodes:
        if n.bl_idname == "ShaderNodeTexImage" and n.image is not None:
            uv = [l.from_node.uv_map for l in n.inputs["Vector"].links if l.from_node.bl_idname == "ShaderNodeUVMap"]
            images[n.image.name.rsplit(".", 1)[0] if "." in n.image.name else n.image.name] = {
                "colorspace": n.image.colorspace_settings.name, "reaches": downstream(n), "uv": uv}
    mixes = [list(n.inputs[7].default_value)[:3] for n in nodes if n.bl_idname == "ShaderNodeMix" and n.data_type == "RGBA"]
    ob = next(o for o in bpy.data.objects if o.type == "MESH")
    report[path] = {"inputs": inputs, "images": images, "mix_b": mixes, "uv_layers": [u.name for u in ob.data.uv_layers]}
print("REPORT" + json.dumps(report))
"""


def blender_import(*paths) -> dict:
    """What Blender 5's glTF and USD importers make of our files (bpy in a subprocess: it carries its
    own USD, which must not meet usd-core's pxr in this process); skip without bpy, except in CI."""
    import subprocess

    from helpers import BLENDER_PYTHON

    if not BLENDER_PYTHON.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"CI is missing {BLENDER_PYTHON} (bpy): fix scripts/install.sh")
        pytest.skip(f"bpy (Blender as a Python module) is not installed in {BLENDER_PYTHON}")
    run = subprocess.run([str(BLENDER_PYTHON), "-c", BLENDER_SCRIPT, *map(str, paths)], capture_output=True, text=True,
                         timeout=300)
    line = next((ln for ln in run.stdout.splitlines() if ln.startswith("REPORT")), None)
    assert run.returncode == 0 and line, run.stderr[-2000:]
    return json.loads(line[len("REPORT"):])


def test_blender_imports_the_colour_and_the_curvature_image(sidecars):
    plain = ExportAsset(**{**make_asset().__dict__, "color": (0.7, 0.5, 0.25)})
    write_gltf(sidecars / "plain.glb", plain, png16())
    write_gltf(sidecars / "material.glb", material_asset(), png16())
    write_usd(sidecars / "material.usda", material_asset())
    r = blender_import(sidecars / "plain.glb", sidecars / "material.glb", sidecars / "material.usda")

    glb = r[str(sidecars / "plain.glb")]
    # the fallback colour is the material's; the curvature image drives the volume thickness (glTF
    # Material Output group), read with the only UV set
    assert not glb["inputs"]["Base Color"]["linked"] and glb["inputs"]["Base Color"]["value"][:3] == pytest.approx([0.7, 0.5, 0.25])
    assert glb["images"]["curvature"]["reaches"] == ["ShaderNodeGroup:Thickness"]
    assert glb["images"]["curvature"]["colorspace"] == "Non-Color"

    glb = r[str(sidecars / "material.glb")]
    assert glb["inputs"]["Base Color"]["linked"] and glb["inputs"]["Roughness"]["value"] == pytest.approx(0.7)
    assert glb["images"]["basecolor"]["reaches"] == ["ShaderNodeBsdfPrincipled:Base Color"]
    assert glb["mix_b"] == [pytest.approx([0.9, 0.6, 0.5])]  # image times baseColorFactor
    assert glb["images"]["curvature"]["reaches"] == ["ShaderNodeGroup:Thickness"]
    assert len(glb["uv_layers"]) == 2 and glb["images"]["curvature"]["uv"] == [glb["uv_layers"][1]]  # TEXCOORD_1

    usd = r[str(sidecars / "material.usda")]
    assert usd["uv_layers"] == ["st", "st1"]
    assert usd["images"]["basecolor"] == {"colorspace": "sRGB", "reaches": ["ShaderNodeBsdfPrincipled:Base Color"], "uv": ["st"]}
    assert usd["images"]["curvature"] == {"colorspace": "Non-Color", "reaches": ["ShaderNodeBsdfPrincipled:Coat Roughness"],
                                          "uv": ["st1"]}
    assert usd["inputs"]["Coat Weight"] == {"linked": False, "value": 0.0}  # so the coat roughness changes nothing
    assert usd["inputs"]["Metallic"]["value"] == pytest.approx(0.25) and usd["inputs"]["Roughness"]["value"] == pytest.approx(0.7)

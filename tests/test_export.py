"""glTF and USD exporters: real validators (Khronos glTF-Validator, UsdValidation as usdchecker
runs it), read-back through trimesh and pxr, determinism, and bad paths."""

import json
import os
import struct
import zlib

import numpy as np
import pytest

from cdrf_bake.core.errors import DependencyError, InputError, WriteError
from cdrf_bake.io.asset import ExportAsset
from cdrf_bake.io.exr import write_exr
from cdrf_bake.io.gltf import build_gltf, glb_bytes, write_gltf
from cdrf_bake.io.usd import read_cdrf_params, write_usd
from cdrf_bake.io.validate import check_usd, usd_issues, validate_gltf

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


def validated(path) -> dict:
    """The glTF-Validator's issues for ``path``; skip without node / gltf-validator, except in CI."""
    try:
        return validate_gltf(path)
    except DependencyError as e:
        if os.environ.get("CI"):
            pytest.fail(f"CI is missing the glTF validator ({e}): fix scripts/install.sh")
        pytest.skip(str(e))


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

def test_glb_validates_and_reads_back(tmp_path):
    import trimesh

    asset = make_asset(up_axis="Z")
    png = png16()
    assert write_gltf(tmp_path / "a.glb", asset, png) == [tmp_path / "a.glb"]
    issues = validated(tmp_path / "a.glb")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    # TEXCOORD_0 feeds no core texture and the curvature PNG is referenced from extras only:
    # the two UNUSED_OBJECT infos are expected, nothing else
    assert sorted((m["code"], m["pointer"]) for m in issues["messages"]) == [
        ("UNUSED_OBJECT", "/meshes/0/primitives/0/attributes/TEXCOORD_0"), ("UNUSED_OBJECT", "/textures/0")]

    doc, blob = read_glb(tmp_path / "a.glb")
    f32 = np.float32
    np.testing.assert_array_equal(accessor(doc, blob, "TEXCOORD_0"), np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]].astype(f32))
    material = doc["materials"][0]
    assert material["extras"]["cdrf"] == asset.cdrf_params() | {"curvature_png_texture": 0}
    assert material["pbrMetallicRoughness"] == {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.5}
    image = doc["images"][doc["textures"][0]["source"]]
    view = doc["bufferViews"][image["bufferView"]]
    assert blob[view["byteOffset"]:view["byteOffset"] + view["byteLength"]] == png
    assert doc["nodes"][0]["rotation"] == pytest.approx([-2 ** -0.5, 0, 0, 2 ** -0.5])  # Z-up -> glTF's Y-up

    scene = trimesh.load(tmp_path / "a.glb", process=False)
    mesh = scene.geometry["sphere"]  # mesh-local coordinates: the node rotation is not applied
    np.testing.assert_array_equal(mesh.vertices, asset.positions.astype(f32))
    np.testing.assert_array_equal(mesh.faces, asset.faces)
    np.testing.assert_allclose(mesh.vertex_normals, asset.normals.astype(f32), atol=1e-6)
    np.testing.assert_allclose(mesh.visual.uv, asset.uv, atol=1e-7)  # trimesh flips v back
    np.testing.assert_array_equal(mesh.vertex_attributes["_CURVATURE"], asset.curvature.astype(f32))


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
    write_gltf(tmp_path / "a.glb", asset, None)  # no PNG: no image, no texture
    issues = validated(tmp_path / "a.glb")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    doc, blob = read_glb(tmp_path / "a.glb")
    assert "textures" not in doc and "images" not in doc
    assert doc["materials"][0]["extras"]["cdrf"] == asset.cdrf_params()
    acc = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["_CURVATURE"]]
    assert (acc["type"], acc["componentType"]) == (kind, 5126)
    np.testing.assert_array_equal(accessor(doc, blob, "_CURVATURE"), asset.curvature[:, :4].astype(np.float32))


def test_gltf_bytes_are_deterministic(tmp_path):
    for name in ("a.glb", "b.glb"):
        write_gltf(tmp_path / name, make_asset(), png16())
    assert (tmp_path / "a.glb").read_bytes() == (tmp_path / "b.glb").read_bytes()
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
    for j in range(3):
        pv = primvars.GetPrimvar(f"curvature_{j}")
        assert pv.GetTypeName() == "float[]" and pv.GetInterpolation() == "vertex"
        np.testing.assert_array_equal(np.array(pv.Get()), asset.curvature[:, j].astype(f32))

    material = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()[0]
    assert material.GetPath() == "/sphere/Looks/cdrf"
    assert read_cdrf_params(material.GetPrim()) == asset.cdrf_params()
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    assert (surface.GetInput("metallic").Get(), surface.GetInput("roughness").Get()) == (0.0, 0.5)
    files = {name: UsdShade.Shader(material.GetPrim().GetChild(name)).GetInput("file").Get().path
             for name in ("curvature", "curvature_png", "lut")}
    assert files == {"curvature": "./curvature.exr", "curvature_png": "./curvature.png", "lut": "./lut.exr"}
    png = UsdShade.Shader(material.GetPrim().GetChild("curvature_png"))
    assert tuple(png.GetInput("scale").Get()) == (200, 200, 200, 1) and tuple(png.GetInput("bias").Get()) == (-100, -100, -100, 0)
    if suffix == ".usdz":
        import zipfile

        assert zipfile.ZipFile(path).namelist() == ["a.usdc", "curvature.exr", "curvature.png", "lut.exr"]


def test_usd_bytes_are_deterministic(sidecars):
    import zipfile

    for suffix in (".usda", ".usdc", ".usdz"):
        write_usd(sidecars / f"a{suffix}", make_asset())
        first = (sidecars / f"a{suffix}").read_bytes()
        write_usd(sidecars / f"a{suffix}", make_asset())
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
    assert looks.GetChild("curvature_png").GetAttribute("inputs:file").Get().path == "./k.png"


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
    (sidecars / "lut.exr").unlink()
    with pytest.raises(InputError, match="lut.exr not found"):
        write_usd(sidecars / "a.usdz", make_asset())
    assert not (sidecars / "a.usdz").exists() and not (sidecars / "a.glb").exists()

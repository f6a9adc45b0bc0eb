"""load_asset (cdrf_bake.io.gltf_read) on what real tools make of a baked asset, made here in Python.

The fixture is a small UV sphere (r = 4 mm, 16 x 10, offset from the origin) written by
cdrf_bake.io.gltf (build_gltf) with its 16-bit curvature PNG embedded, and the material slots of
the cdrf-bake/2 contract added (KHR_materials_volume / KHR_materials_diffuse_transmission).  Each
variant rewrites the primitive the way a tool does: a node hierarchy with parent TRS (and a mirror),
gltfpack's quantisation (u16 positions + node scale and translation, i8 normalized normals, u16
normalized UVs + KHR_texture_transform), meshopt-compressed views (encoded with the meshoptimizer
package, OCTAHEDRAL and EXPONENTIAL filters included), a Draco primitive (DracoPy), strips, fans and
sparse accessors, a WebP texture, and the lone .glb without its EXR and LUT sidecars.  The oracle is
always the original: positions, normals and UVs within the variant's quantisation step, the curvature
image within the PNG's (or WebP's) step, the LUT equal to the one the sidecar stores.
"""

from __future__ import annotations

import copy
import io
import json
import struct
import zlib

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.io.asset import ExportAsset
from cdrf_bake.io.exr import write_exr
from cdrf_bake.io.gltf import build_gltf, glb_bytes
from cdrf_bake.io.gltf_read import load_asset, rebuild_lut
from cdrf_bake.io.image_read import decode_image, decode_png
from cdrf_bake.io.lutfile import read_lut, write_lut
from cdrf_bake.io.textures import encode_curvature_png
from cdrf_bake.model.lut import LutOptions, bake_generic
from cdrf_bake.pipeline.run import _lut_mapping
from helpers import assert_one_line_error, run
from uvsphere import R, SIGMA0, uv_sphere

OFFSET = np.array([1e-3, 2e-3, -3e-3])
TEXTURES = {"curvature_exr": "curvature.exr", "lut": "lut.exr"}
ZUP_F32 = [-0.70710677, 0.0, 0.0, 0.70710677]  # the Z-up rotation as a tool stores it (float32)
U2, I1 = np.uint16, np.int8
F32, U16, U32, I8 = 5126, 5123, 5125, 5120
VOLUME, DIFFUSE = "KHR_materials_volume", "KHR_materials_diffuse_transmission"


@pytest.fixture(scope="module")
def lut():
    return bake_generic(LutOptions(width=64, height=16, sigma_max=0.6), measure=False)


@pytest.fixture(scope="module")
def image():
    """(16, 32, 2) curvature texture: a smooth field per scale, 1/m."""
    y, x = np.mgrid[0:16, 0:32] / np.array([16.0, 32.0])[:, None, None]
    return np.stack([1 / R * (1 + 0.3 * np.sin(6 * x) * y), 0.5 / R * (1 + 0.2 * np.cos(5 * y))], -1).astype(np.float32)


def make_asset(lut, image, up="Y") -> tuple[ExportAsset, bytes]:
    p, n, uv, f = uv_sphere(R, 16, 10)
    k = len(p)
    png, decode = encode_curvature_png(image, np.ones(image.shape[:2], bool))
    curvature = np.column_stack([np.full(k, 1 / R), np.linspace(0, 1, k) / R])
    asset = ExportAsset(p + OFFSET, n, uv, f, curvature, (0.0, 1e-3), SIGMA0, (0, 1, 1), material="marble",
                        up_axis=up, textures=dict(TEXTURES), png_decode=decode, lut=_lut_mapping(lut), name="ball")
    return asset, png


class Glb:
    """A written asset (build_gltf) to rewrite the way a tool would: views and accessors appended."""

    def __init__(self, asset: ExportAsset, png: bytes) -> None:
        doc, blob = build_gltf(asset, png)
        self.doc, self.blob, self.fallback = copy.deepcopy(doc), bytearray(blob), 0
        self.contract()

    def contract(self) -> None:
        """The cdrf-bake/2 slots on material 0 (the writer of issue 16 writes them; here when it does not yet)."""
        mat = self.doc["materials"][0]
        cdrf = mat["extras"]["cdrf"]
        t = cdrf.get("curvature_texture", cdrf.get("curvature_png_texture", 0))
        ext = mat.setdefault("extensions", {})
        ext.setdefault(VOLUME, {"thicknessFactor": 0.001, "thicknessTexture": {"index": t}})
        ext.setdefault(DIFFUSE, {"diffuseTransmissionFactor": 0.5, "diffuseTransmissionTexture": {"index": t}})
        cdrf.update(schema="cdrf-bake/2", curvature_texture=t)
        cdrf.pop("curvature_png_texture", None)

    def slots(self) -> list[dict]:
        ext = self.doc["materials"][0]["extensions"]
        return [ext[VOLUME]["thicknessTexture"], ext[DIFFUSE]["diffuseTransmissionTexture"]]

    def view(self, data: bytes, stride: int | None = None, meshopt: dict | None = None) -> int:
        """A buffer view of ``data``; with ``meshopt`` (count, byteStride, mode, filter, encoded) an
        EXT_meshopt_compression view whose plain buffer is the fallback buffer 1."""
        stored = meshopt.pop("encoded") if meshopt else data
        off = len(self.blob)
        self.blob += stored + b"\0" * (-len(stored) % 4)
        if meshopt is None:
            view = {"buffer": 0, "byteOffset": off, "byteLength": len(data)}
        else:
            n = meshopt["count"] * meshopt["byteStride"]
            view = {"buffer": 1, "byteOffset": self.fallback, "byteLength": n, "extensions": {
                "EXT_meshopt_compression": {"buffer": 0, "byteOffset": off, "byteLength": len(stored), **meshopt}}}
            self.fallback += n + (-n % 4)
        if stride:
            view["byteStride"] = stride
        self.doc["bufferViews"].append(view)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, view, ctype: int, count: int, kind: str, offset: int = 0, **extra) -> int:
        acc = {"componentType": ctype, "count": count, "type": kind, **extra}
        if view is not None:
            acc.update(bufferView=view, byteOffset=offset)
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def primitive(self, **fields) -> dict:
        prim = self.doc["meshes"][0]["primitives"][0]
        prim.update(fields)
        return prim

    def save(self, path) -> None:
        self.doc["buffers"] = [{"byteLength": len(self.blob)}]
        if self.fallback:
            self.doc["buffers"].append({"byteLength": self.fallback,
                                        "extensions": {"EXT_meshopt_compression": {"fallback": True}}})
            self.doc["extensionsUsed"] = sorted(set(self.doc.get("extensionsUsed", [])) | {"EXT_meshopt_compression"})
        path.write_bytes(glb_bytes(self.doc, bytes(self.blob)))


def sidecars(folder, image, lut) -> None:
    chans = {"RG"[c]: image[..., c] for c in range(image.shape[2])}
    chans["A"] = np.ones(image.shape[:2], np.float32)
    write_exr(folder / "curvature.exr", chans, {}, precision="float")
    write_lut(folder / "lut.exr", lut)


def png_step(asset: ExportAsset) -> np.ndarray:
    return np.array([s for s, _ in asset.png_decode]) / 65535 / 2 * (1 + 1e-6)


def f32(a) -> np.ndarray:
    return np.asarray(a, np.float32).astype(np.float64)


# --- the unprocessed asset and the sidecar fallbacks ------------------------------------------

@pytest.mark.parametrize("up", ["Y", "Z"])
def test_written_asset_reads_back_exactly(tmp_path, lut, image, up):
    asset, png = make_asset(lut, image, up)
    Glb(asset, png).save(tmp_path / "a.glb")
    sidecars(tmp_path, image, lut)
    got, img, got_lut = load_asset(tmp_path / "a.glb")
    assert got.up_axis == up and got.name == "ball"
    assert np.array_equal(got.positions, f32(asset.positions)) and np.array_equal(got.normals, f32(asset.normals))
    assert np.array_equal(got.faces, asset.faces) and np.abs(got.uv - asset.uv).max() < 1e-7
    assert np.array_equal(got.curvature, f32(asset.curvature)) and got.uv_material is None
    assert np.array_equal(img, image)  # the float EXR, not the PNG
    assert np.array_equal(got_lut.table, read_lut(tmp_path / "lut.exr").table)


def test_lone_glb_reads_the_embedded_png_and_rebuilds_the_lut(tmp_path, lut, image):
    asset, png = make_asset(lut, image)
    Glb(asset, png).save(tmp_path / "lone.glb")
    got, img, got_lut = load_asset(tmp_path / "lone.glb")  # no curvature.exr, no lut.exr beside it
    assert img.dtype == np.float32 and img.shape == image.shape
    err = np.abs(img - image).max(axis=(0, 1))
    assert (err <= png_step(asset)).all() and err.max() > 0, err  # within the 16-bit step, and really the PNG
    write_lut(tmp_path / "stored.exr", lut)
    stored = read_lut(tmp_path / "stored.exr")
    assert np.array_equal(got_lut.table, stored.table) and got_lut.table.shape == (16, 64, 1)
    assert (got_lut.v_max, got_lut.v_axis, got_lut.domain, got_lut.precision) == \
        (stored.v_max, stored.v_axis, stored.domain, stored.precision)


def test_rebuilt_lut_equals_the_stored_one_for_float_and_circle(tmp_path):
    lut = bake_generic(LutOptions(width=48, height=24, sigma_max=1.3, domain="circle", precision="float"),
                       measure=False)
    write_lut(tmp_path / "l.exr", lut)
    stored = read_lut(tmp_path / "l.exr")
    assert _lut_mapping(lut)["precision"] == "float"  # the bake records it, so a float LUT rebuilds exactly
    rebuilt = rebuild_lut(_lut_mapping(lut))
    assert np.array_equal(rebuilt.table, stored.table) and rebuilt.v_max == stored.v_max
    older = {k: v for k, v in _lut_mapping(lut).items() if k != "precision"}  # a mapping without it: half
    assert not np.array_equal(rebuild_lut(older).table, stored.table)
    with pytest.raises(InputError, match="generic"):
        rebuild_lut({**_lut_mapping(lut), "v_axis": "curvature"})


def test_preview_cli_renders_a_lone_glb(tmp_path, lut, image):
    asset, png = make_asset(lut, image)
    Glb(asset, png).save(tmp_path / "lone.glb")
    p = run("preview", tmp_path / "lone.glb", "-o", tmp_path / "p.png", "--size", "64x32", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["covered_pixels"] > 300


# --- node hierarchies ------------------------------------------------------------------------

def quat(axis, angle) -> list[float]:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return [*(np.sin(angle / 2) * axis), np.cos(angle / 2)]


def test_parent_trs_and_a_mirror_are_applied(tmp_path, lut, image):
    from scipy.spatial.transform import Rotation

    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    qp, qc = quat([1, 2, 3], 0.7), quat([0, 1, 0], -0.4)
    g.doc["nodes"] = [{"name": "root", "children": [1], "translation": [0.1, -0.2, 0.3], "rotation": qp,
                       "scale": [2.0, 2.0, 2.0]},
                      {"name": "ball", "mesh": 0, "rotation": qc, "scale": [1.0, -3.0, 0.5], "translation": [0, 1, 0]}]
    g.save(tmp_path / "h.glb")
    sidecars(tmp_path, image, lut)
    got = load_asset(tmp_path / "h.glb")[0]
    rp, rc = Rotation.from_quat(qp).as_matrix(), Rotation.from_quat(qc).as_matrix()
    lin = 2.0 * rp @ rc @ np.diag([1.0, -3.0, 0.5])
    expect = f32(asset.positions) @ lin.T + rp @ (2.0 * np.array([0, 1, 0])) + [0.1, -0.2, 0.3]
    assert got.up_axis == "Y" and np.allclose(got.positions, expect, rtol=0, atol=1e-12)
    # normals: the ellipsoid's, (S^-1 n) rotated, unit length
    n = (f32(asset.normals) / [1.0, -3.0, 0.5]) @ (rp @ rc).T
    assert np.allclose(got.normals, n / np.linalg.norm(n, axis=1, keepdims=True), atol=1e-7)
    # the mirror (det < 0) reverses the winding: faces still turn outwards, towards the normals
    p = got.positions[got.faces]
    face_n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert ((face_n * got.normals[got.faces].sum(1)).sum(1) > 0).all()


def test_z_up_rotation_with_a_uniform_scale_returns_the_z_up_frame(tmp_path, lut, image):
    asset, png = make_asset(lut, image, "Z")
    g = Glb(asset, png)
    g.doc["nodes"] = [{"name": "ball", "children": [1], "rotation": ZUP_F32, "translation": [0.1, 0.2, 0.3]},
                      {"mesh": 0, "translation": [0.5, 0.25, -1.0], "scale": [3.0, 3.0, 3.0]}]
    g.save(tmp_path / "z.glb")
    sidecars(tmp_path, image, lut)
    got = load_asset(tmp_path / "z.glb")[0]
    # world = T_parent R (s x + t_child); in the asset's frame s x + t_child + R^-1 T_parent, R^-1 (x, y, z) = (x, -z, y)
    assert got.up_axis == "Z" and got.name == "ball"
    expect = 3.0 * f32(asset.positions) + [0.5, 0.25, -1.0] + [0.1, -0.3, 0.2]
    assert np.allclose(got.positions, expect, rtol=0, atol=1e-12)
    assert np.allclose(got.normals, f32(asset.normals), atol=1e-7)


def test_several_nodes_and_primitives_are_concatenated(tmp_path, lut, image):
    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    prim = g.doc["meshes"][0]["primitives"][0]
    half = len(asset.faces) // 2
    idx = asset.faces.astype(np.uint32)
    first, second = (g.accessor(g.view(part.tobytes()), U32, part.size, "SCALAR") for part in (idx[:half], idx[half:]))
    g.doc["meshes"] = [{"primitives": [dict(prim, indices=first)]}, {"primitives": [dict(prim, indices=second)]},
                       {"primitives": [dict(prim, mode=1)]}]  # lines: skipped
    g.doc["nodes"] = [{"name": "ball", "mesh": 0}, {"mesh": 1, "translation": [1.0, 0, 0]}, {"mesh": 2}]
    g.doc["scenes"] = [{"nodes": [0, 1, 2]}]
    g.save(tmp_path / "m.glb")
    sidecars(tmp_path, image, lut)
    got = load_asset(tmp_path / "m.glb")[0]
    k = len(asset.positions)
    assert got.positions.shape == (2 * k, 3) and got.faces.shape == asset.faces.shape
    assert np.array_equal(got.positions[k:], f32(asset.positions) + [1.0, 0, 0])
    assert np.array_equal(got.faces[:half], asset.faces[:half]) and np.array_equal(got.faces[half:], asset.faces[half:] + k)


# --- quantisation, meshopt, Draco, strips, sparse -------------------------------------------

def quantised(g: Glb, asset: ExportAsset, meshopt: bool = False) -> dict:
    """gltfpack's layout: u16 positions (+ node scale/translation), i8 normalized normals, u16 normalized
    UVs with KHR_texture_transform on the slots, interleaved (stride 12), u16 indices, no _CURVATURE."""
    import meshoptimizer as mo

    p = f32(asset.positions)
    lo = p.min(0)
    step = (p.max(0) - lo).max() / 65535
    qp = np.zeros((len(p), 4), U2)
    qp[:, :3] = np.rint((p - lo) / step)
    qn = np.zeros((len(p), 4), I1)
    qn[:, :3] = np.rint(asset.normals * 127)
    uv = np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]]
    ulo, usc = uv.min(0), uv.max(0) - uv.min(0)
    quv = np.rint((uv - ulo) / usc * 65535).astype(U2)
    inter = np.concatenate([qp.view(np.uint8), qn.view(np.uint8)], axis=1)  # (k, 12)
    idx = asset.faces.astype(U2).reshape(-1)
    k = len(p)
    if meshopt:
        v_attr = g.view(b"", 12, dict(count=k, byteStride=12, mode="ATTRIBUTES", encoded=mo.encode_vertex_buffer(inter)))
        v_uv = g.view(b"", 4, dict(count=k, byteStride=4, mode="ATTRIBUTES", encoded=mo.encode_vertex_buffer(quv)))
        v_idx = g.view(b"", None, dict(count=idx.size, byteStride=2, mode="TRIANGLES",
                                       encoded=mo.encode_index_buffer(asset.faces.reshape(-1).astype(np.uint32))))
    else:
        v_attr, v_uv, v_idx = g.view(inter.tobytes(), 12), g.view(quv.tobytes(), 4), g.view(idx.tobytes())
    attrs = {"POSITION": g.accessor(v_attr, U16, k, "VEC3", min=[0, 0, 0], max=qp[:, :3].max(0).tolist()),
             "NORMAL": g.accessor(v_attr, I8, k, "VEC3", offset=8, normalized=True),
             "TEXCOORD_0": g.accessor(v_uv, U16, k, "VEC2", normalized=True)}
    g.primitive(attributes=attrs, indices=g.accessor(v_idx, U16, idx.size, "SCALAR"))
    for slot in g.slots():
        slot["extensions"] = {"KHR_texture_transform": {"offset": ulo.tolist(), "scale": usc.tolist()}}
    g.doc["extensionsUsed"] = sorted(set(g.doc.get("extensionsUsed", [])) | {"KHR_mesh_quantization",
                                                                            "KHR_texture_transform"})
    return {"lo": lo, "step": step, "uv_step": usc / 65535}


def node_for_gltfpack(g: Glb, asset: ExportAsset, q: dict) -> None:
    mesh_node = {"mesh": 0, "translation": q["lo"].tolist(), "scale": [q["step"]] * 3}
    if asset.up_axis == "Z":
        g.doc["nodes"] = [{"name": asset.name, "rotation": ZUP_F32, "children": [1]}, mesh_node]
    else:
        g.doc["nodes"] = [dict(mesh_node, name=asset.name)]


def check_quantised(got: ExportAsset, asset: ExportAsset, q: dict) -> None:
    assert got.up_axis == asset.up_axis
    assert np.abs(got.positions - f32(asset.positions)).max() <= q["step"] * 0.5 * (1 + 1e-6)
    assert np.abs(got.normals - asset.normals).max() < 1.5 / 127
    assert np.allclose(np.linalg.norm(got.normals, axis=1), 1)
    assert (np.abs(got.uv - asset.uv) <= q["uv_step"] * 0.5 + 1e-12).all()
    assert np.array_equal(got.faces, asset.faces)
    assert np.array_equal(got.curvature, np.zeros((len(asset.positions), 2)))  # gltfpack drops _CURVATURE


@pytest.mark.parametrize("up,meshopt", [("Y", False), ("Z", False), ("Z", True)])
def test_gltfpack_style_quantisation(tmp_path, lut, image, up, meshopt):
    asset, png = make_asset(lut, image, up)
    g = Glb(asset, png)
    q = quantised(g, asset, meshopt)
    node_for_gltfpack(g, asset, q)
    g.save(tmp_path / "q.glb")  # no sidecars: the PNG and the rebuilt LUT
    got, img, _ = load_asset(tmp_path / "q.glb")
    check_quantised(got, asset, q)
    assert (np.abs(img - image).max(axis=(0, 1)) <= png_step(asset)).all()


def test_gltfpack_style_asset_renders_as_the_unprocessed_one(tmp_path, lut, image):
    from cdrf_bake.render import preview

    asset, png = make_asset(lut, image, "Z")
    g = Glb(asset, png)
    node_for_gltfpack(g, asset, quantised(g, asset, meshopt=True))
    g.save(tmp_path / "q.glb")
    opts = preview.PreviewOptions(size=(96, 48), light_dir=(0.3, 1.0, 0.5))
    a = preview.render_asset(*load_asset(tmp_path / "q.glb"), opts)
    b = preview.render_asset(asset, image, lut, opts)
    both = a.mask & b.mask
    assert both.sum() > 0.97 * b.mask.sum() and (a.mask ^ b.mask).sum() < 0.03 * b.mask.sum()
    err = np.abs(a.image - b.image)[both]
    assert np.percentile(err, 99) < 5e-3, np.percentile(err, 99)


def oct_encode(n: np.ndarray) -> np.ndarray:
    """meshopt's OCTAHEDRAL filter input for 8-bit normals: (x, y, one = 127, 0) per vertex."""
    n = n / np.abs(n).sum(1, keepdims=True)
    sign = np.where(n >= 0, 1.0, -1.0)  # sign(0) = +1, so the -z pole lands on a corner
    fold = n[:, 2] < 0
    u = np.where(fold, (1 - np.abs(n[:, 1])) * sign[:, 0], n[:, 0])
    v = np.where(fold, (1 - np.abs(n[:, 0])) * sign[:, 1], n[:, 1])
    out = np.zeros((len(n), 4), I1)
    out[:, 0], out[:, 1], out[:, 2] = np.rint(u * 127), np.rint(v * 127), 127
    return out


def exp_encode(x: np.ndarray) -> np.ndarray:
    """meshopt's EXPONENTIAL filter input: per value a 24-bit signed mantissa and an 8-bit exponent."""
    e = np.frexp(np.where(x == 0, 1.0, x))[1].astype(np.int64) - 23
    m = np.rint(x * np.exp2(-e.astype(float))).astype(np.int64)
    return (((e & 0xFF) << 24) | (m & 0xFFFFFF)).astype(np.uint32)


def test_meshopt_filters_and_index_sequences(tmp_path, lut, image):
    import meshoptimizer as mo

    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    k = len(asset.positions)
    pos = exp_encode(f32(asset.positions))
    nrm = oct_encode(asset.normals)
    curv = f32(asset.curvature).astype(np.float32)
    uv = np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]].astype(np.float32)
    idx = asset.faces.reshape(-1).astype(np.uint32)

    def attr(a, stride, filt="NONE"):
        return g.view(b"", stride, dict(count=k, byteStride=stride, mode="ATTRIBUTES", filter=filt,
                                        encoded=mo.encode_vertex_buffer(np.ascontiguousarray(a))))
    attrs = {"POSITION": g.accessor(attr(pos, 12, "EXPONENTIAL"), F32, k, "VEC3"),
             "NORMAL": g.accessor(attr(nrm, 4, "OCTAHEDRAL"), I8, k, "VEC3", normalized=True),
             "TEXCOORD_0": g.accessor(attr(uv, 8), F32, k, "VEC2"),
             "_CURVATURE": g.accessor(attr(curv, 8), F32, k, "VEC2")}
    v_idx = g.view(b"", None, dict(count=idx.size, byteStride=4, mode="INDICES", encoded=mo.encode_index_sequence(idx)))
    g.primitive(attributes=attrs, indices=g.accessor(v_idx, U32, idx.size, "SCALAR"))
    g.save(tmp_path / "m.glb")
    got = load_asset(tmp_path / "m.glb")[0]
    assert np.abs(got.positions - asset.positions).max() < 1e-9  # 24-bit mantissas
    assert np.abs(got.normals - asset.normals).max() < 0.02  # 8-bit octahedral
    assert np.abs(got.uv - asset.uv).max() < 1e-7 and np.array_equal(got.faces, asset.faces)
    assert np.array_equal(got.curvature, curv.astype(np.float64))


def test_draco_primitive(tmp_path, lut, image):
    import DracoPy

    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    uv = np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]]
    data = DracoPy.encode(asset.positions, asset.faces.astype(np.uint32), quantization_bits=14, normals=asset.normals,
                          tex_coord=uv, generic_attributes={20: asset.curvature}, preserve_order=True,
                          tex_coord_quantization_bits=14, normal_quantization_bits=12)
    ids = {a["attribute_type"]: a["unique_id"] for a in DracoPy.decode(data).attributes}
    k, m = len(asset.positions), len(asset.faces)
    attrs = {"POSITION": g.accessor(None, F32, k, "VEC3"), "NORMAL": g.accessor(None, F32, k, "VEC3"),
             "TEXCOORD_0": g.accessor(None, F32, k, "VEC2"), "_CURVATURE": g.accessor(None, F32, k, "VEC2")}
    g.primitive(attributes=attrs, indices=g.accessor(None, U32, 3 * m, "SCALAR"), extensions={
        "KHR_draco_mesh_compression": {"bufferView": g.view(data),
                                       "attributes": {"POSITION": ids[0], "NORMAL": ids[1], "TEXCOORD_0": ids[3],
                                                      "_CURVATURE": 20}}})
    g.save(tmp_path / "d.glb")
    got = load_asset(tmp_path / "d.glb")[0]
    extent = np.ptp(asset.positions, axis=0).max()
    assert got.faces.shape == asset.faces.shape
    assert np.abs(got.positions[got.faces] - asset.positions[asset.faces]).max() <= extent / (2 ** 14 - 1)
    assert np.abs(got.uv[got.faces] - asset.uv[asset.faces]).max() <= 1 / (2 ** 14 - 1)
    assert np.abs(got.normals[got.faces] - asset.normals[asset.faces]).max() < 2e-3
    assert np.allclose(got.curvature[got.faces], asset.curvature[asset.faces])


def test_strips_fans_and_sparse_accessors(tmp_path, lut, image):
    """A 4 x 1 grid of quads as one strip and a hexagon as one fan (both read as CCW triangles facing +z),
    and POSITION as a sparse accessor over the original view."""
    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    prim = g.doc["meshes"][0]["primitives"][0]
    base = dict(prim["attributes"])
    strip = np.array([5, 0, 6, 1, 7, 2, 8, 3, 9, 4], np.uint32)  # bottom row 0..4 at y = 0, top row 5..9 at y = 1
    ring = np.r_[10, np.arange(11, 17), 11].astype(np.uint32)  # the hexagon: centre 10, corners 11..16
    g.doc["meshes"][0]["primitives"] = [
        dict(prim, mode=5, indices=g.accessor(g.view(strip.tobytes()), U32, strip.size, "SCALAR")),
        dict(prim, mode=6, indices=g.accessor(g.view(ring.tobytes()), U32, ring.size, "SCALAR"))]
    grid = np.array([[x, y, 0.0] for y in (0, 1) for x in range(5)])
    hexagon = np.r_[[[0.0, 0, 0]], [[np.cos(a), np.sin(a), 0] for a in np.arange(6) * np.pi / 3]] + [10, 0, 0]
    where = np.arange(17, dtype=np.uint32)
    values = np.r_[grid, hexagon].astype(np.float32)
    k = len(asset.positions)
    acc = dict(g.doc["accessors"][base["POSITION"]])
    acc.pop("min"), acc.pop("max")
    acc["sparse"] = {"count": 17, "indices": {"bufferView": g.view(where.tobytes()), "componentType": U32},
                     "values": {"bufferView": g.view(values.tobytes())}}
    g.doc["accessors"].append(acc)
    for p in g.doc["meshes"][0]["primitives"]:
        p["attributes"] = dict(base, POSITION=len(g.doc["accessors"]) - 1)
    g.save(tmp_path / "s.glb")
    sidecars(tmp_path, image, lut)
    got = load_asset(tmp_path / "s.glb")[0]
    assert np.array_equal(got.positions[:17], values) and np.array_equal(got.positions[17:k], f32(asset.positions[17:]))
    assert len(got.faces) == 8 + 6
    p = got.positions[got.faces]
    face_n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (face_n[:, 2] > 0).all() and np.allclose(face_n[:, :2], 0)
    area = 0.5 * face_n[:, 2]
    assert np.isclose(area[:8].sum(), 4.0) and np.isclose(area[8:].sum(), 1.5 * np.sqrt(3))  # the grid and hexagon


# --- textures ---------------------------------------------------------------------------------

def test_webp_texture(tmp_path, lut, image):
    from PIL import Image

    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    q8 = np.zeros(image.shape[:2] + (4,), np.uint8)
    for c, (scale, offset) in enumerate(asset.png_decode):
        q8[..., c] = np.rint((image[..., c] - offset) / scale * 255)
    q8[..., 3] = 255
    buf = io.BytesIO()
    Image.fromarray(q8, "RGBA").save(buf, "WEBP", lossless=True, exact=True)
    g.doc["images"].append({"mimeType": "image/webp", "bufferView": g.view(buf.getvalue())})
    g.doc["textures"].append({"sampler": 0, "extensions": {"EXT_texture_webp": {"source": 1}}})
    for slot in g.slots():
        slot["index"] = 1
    g.doc["materials"][0]["extras"]["cdrf"]["curvature_texture"] = 0  # stale, as after a tool: the slot wins
    g.save(tmp_path / "w.glb")
    got, img, _ = load_asset(tmp_path / "w.glb")
    step = np.array([s for s, _ in asset.png_decode]) / 255 / 2 * (1 + 1e-6)
    err = np.abs(img - image).max(axis=(0, 1))
    assert (err <= step).all() and (err > png_step(asset)).any()  # the 8-bit WebP, not the 16-bit PNG


def test_texture_transform_rotation_and_texcoord_override(tmp_path, lut, image):
    """KHR_texture_transform's rotation (its README's example: the lower-left quadrant, turned) and its
    texCoord override pointing at TEXCOORD_1 (the curvature UVs beside the input's TEXCOORD_0)."""
    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    uv = np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]]  # glTF frame
    # the README example maps s -> (0.5 t, 1 - 0.5 s): store the s that maps back to our UVs
    stored = np.c_[2 * (1 - uv[:, 1]), 2 * uv[:, 0]].astype(np.float32)
    prim = g.primitive()
    prim["attributes"]["TEXCOORD_1"] = g.accessor(g.view(stored.tobytes()), F32, len(uv), "VEC2")
    # the input's own UVs on TEXCOORD_0, dequantised by the base colour texture's transform (as gltfpack does)
    quv = np.rint((uv - [-0.25, 0.0]) / [1.5, 1.0] * 65535).astype(U2)
    prim["attributes"]["TEXCOORD_0"] = g.accessor(g.view(quv.tobytes()), U16, len(uv), "VEC2", normalized=True)
    g.doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = {
        "index": 0, "extensions": {"KHR_texture_transform": {"offset": [-0.25, 0.0], "scale": [1.5, 1.0]}}}
    for slot in g.slots():
        slot["extensions"] = {"KHR_texture_transform": {"offset": [0, 1], "rotation": np.pi / 2, "scale": [0.5, 0.5],
                                                        "texCoord": 1}}
    g.save(tmp_path / "t.glb")
    sidecars(tmp_path, image, lut)
    got = load_asset(tmp_path / "t.glb")[0]
    assert np.abs(got.uv - asset.uv).max() < 1e-6
    assert (np.abs(got.uv_material - asset.uv).max(0) <= np.array([1.5, 1.0]) / 65535 / 2 + 1e-12).all()  # dequantised


def png16(rgba: np.ndarray, filters) -> bytes:
    """A 16-bit RGBA PNG whose row i uses filter filters[i % len] (an independent encoder, ISO 15948 9.2)."""
    h, w, _ = rgba.shape
    raw = rgba.astype(">u2").view(np.uint8).reshape(h, w * 8).astype(np.int64)
    bpp, rows = 8, []
    for i in range(h):
        x = raw[i]
        b = raw[i - 1] if i else np.zeros_like(x)
        a = np.r_[np.zeros(bpp, np.int64), x[:-bpp]]
        c = np.r_[np.zeros(bpp, np.int64), b[:-bpp]]
        pa, pb, pc = np.abs(b - c), np.abs(a - c), np.abs(a + b - 2 * c)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
        f = filters[i % len(filters)]
        pred = [0 * x, a, b, (a + b) // 2, paeth][f]
        rows.append(bytes([f]) + ((x - pred) % 256).astype(np.uint8).tobytes())

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 6, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"".join(rows))) + chunk(b"IEND", b""))


def test_png_decoder_is_exact_for_every_filter():
    rgba = np.random.default_rng(1).integers(0, 65536, (9, 7, 4)).astype(np.uint16)
    for filters in ([0], [1], [2], [0, 1, 2], [3], [4], [0, 1, 2, 3, 4]):
        assert np.array_equal(decode_png(png16(rgba, filters)), rgba), filters
    rgb8 = np.random.default_rng(2).integers(0, 256, (5, 6, 3)).astype(np.uint8)
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb8, "RGB").save(buf, "PNG", optimize=True)  # Pillow picks its own filters
    assert np.array_equal(decode_png(buf.getvalue()), rgb8)
    assert np.array_equal(decode_image(buf.getvalue())[..., :3], rgb8 / 255.0)
    with pytest.raises(InputError, match="not PNG, JPEG or WebP"):
        decode_image(b"\xabKTX 20\xbb\r\n\x1a\n" + bytes(40), "image/ktx2")


# --- refused references and bad input --------------------------------------------------------

@pytest.mark.parametrize("uri", ["/etc/passwd", "../curvature.png", "sub/../../x.png", "file:///etc/passwd",
                                 "http://example.com/x.png", "C:/x.png"])
def test_image_references_outside_the_folder_are_refused(tmp_path, lut, image, uri):
    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    g.doc["images"][0] = {"mimeType": "image/png", "uri": uri}
    g.save(tmp_path / "u.glb")
    with pytest.raises(InputError, match="not a relative path inside") as e:
        load_asset(tmp_path / "u.glb")  # no EXR sidecar: the image is needed
    assert "\n" not in str(e.value)


def test_gltf_with_relative_uris_and_refused_buffer(tmp_path, lut, image):
    asset, png = make_asset(lut, image)
    g = Glb(asset, png)
    g.doc["images"][0] = {"mimeType": "image/png", "uri": "tex%20ture.png"}
    (tmp_path / "tex ture.png").write_bytes(png)
    g.doc["buffers"] = [{"byteLength": len(g.blob), "uri": "a.bin"}]
    (tmp_path / "a.bin").write_bytes(bytes(g.blob))
    (tmp_path / "a.gltf").write_text(json.dumps(g.doc))
    got, img, _ = load_asset(tmp_path / "a.gltf")
    assert np.array_equal(got.faces, asset.faces) and (np.abs(img - image).max(axis=(0, 1)) <= png_step(asset)).all()
    g.doc["buffers"][0]["uri"] = "../a.bin"
    (tmp_path / "b.gltf").write_text(json.dumps(g.doc))
    p = run("preview", tmp_path / "b.gltf", "-o", tmp_path / "p.png")
    assert_one_line_error(p, 2)
    assert "not a relative path inside" in p.stderr


def test_errors_are_one_input_error(tmp_path, lut, image):
    asset, png = make_asset(lut, image)

    def fails(doc_edit, match):
        g = Glb(asset, png)
        doc_edit(g)
        g.save(tmp_path / "bad.glb")
        with pytest.raises(InputError, match=match) as e:
            load_asset(tmp_path / "bad.glb")
        assert "\n" not in str(e.value)

    fails(lambda g: g.doc["materials"][0]["extras"]["cdrf"].update(schema="cdrf-bake/9"), "schema")
    fails(lambda g: g.doc["materials"][0].pop("extras"), "extras.cdrf")
    fails(lambda g: g.doc.update(textures=[]), "not among the file's 0 textures")
    fails(lambda g: g.doc["nodes"][0].update(children=[0]), "cycle")
    fails(lambda g: g.doc["materials"][0]["extras"]["cdrf"]["lut"].pop("width"), "lacks width")
    fails(lambda g: g.primitive()["attributes"].pop("TEXCOORD_0"), "TEXCOORD_0")
    fails(lambda g: g.doc["bufferViews"][0].update(byteLength=10 ** 9), "past its buffer")
    fails(lambda g: g.doc["accessors"][0].update(count=10 ** 6), "past bufferView")

    def two_assets(g):
        other = copy.deepcopy(g.doc["materials"][0])
        other["extras"]["cdrf"]["sigma0_m"] = [1.0, 1.0, 1.0]
        g.doc["materials"].append(other)
        prim = g.doc["meshes"][0]["primitives"][0]
        g.doc["meshes"][0]["primitives"].append(dict(prim, material=1))
    fails(two_assets, "different cdrf-bake assets")

    def bad_filter_stride(g):  # QUATERNION needs byteStride 8: a wrong one would make the C filter write past
        view = g.view(b"", 4, dict(count=3, byteStride=4, mode="ATTRIBUTES", filter="QUATERNION", encoded=bytes(8)))
        g.primitive()["attributes"]["NORMAL"] = g.accessor(view, I8, 3, "VEC3", normalized=True)
    fails(bad_filter_stride, "byteStride 4 is not supported")


def test_corrupt_files_give_an_input_error_or_an_asset(tmp_path, lut, image):
    """Bytes of a compressed, quantised lone .glb (meshopt streams, the PNG, the JSON) changed at random:
    load_asset returns an asset of finite numbers or raises InputError, nothing else."""
    import random

    asset, png = make_asset(lut, image, "Z")
    g = Glb(asset, png)
    node_for_gltfpack(g, asset, quantised(g, asset, meshopt=True))
    g.save(tmp_path / "base.glb")
    data = (tmp_path / "base.glb").read_bytes()
    rnd, outcomes = random.Random(0), {"ok": 0, "error": 0}
    for _ in range(60):
        bad = bytearray(data)
        for _ in range(rnd.randint(1, 12)):
            bad[rnd.randrange(12, len(bad))] = rnd.randrange(256)
        (tmp_path / "bad.glb").write_bytes(bytes(bad))
        try:
            got, img, _ = load_asset(tmp_path / "bad.glb")
        except InputError as e:
            assert "\n" not in str(e)
            outcomes["error"] += 1
        else:
            assert np.isfinite(got.positions).all() and np.isfinite(got.uv).all() and np.isfinite(img).all()
            outcomes["ok"] += 1
    assert outcomes["error"] > 10 and outcomes["ok"] > 0, outcomes


# --- the normal map: its UV set and a TANGENT a tool dropped ----------------------------------------------

def normal_mapped(lut, image) -> tuple[ExportAsset, bytes]:
    """make_asset with a normal map: MikkTSpace tangents of the curvature UVs (split per vertex) and a smooth
    16 x 32 tangent-space map, RGB = 0.5 c + 0.5."""
    from dataclasses import replace

    from cdrf_bake.geometry.tangents import vertex_tangents

    asset, png = make_asset(lut, image)
    index, faces, tangents = vertex_tangents(asset.positions, asset.normals, asset.uv, asset.faces)
    y, x = np.mgrid[0:16, 0:32] / np.array([16.0, 32.0])[:, None, None]
    c = np.stack([0.2 * np.sin(6 * x), 0.1 * np.cos(5 * y), np.ones_like(x)], -1)
    rgb = 0.5 * c / np.linalg.norm(c, axis=-1, keepdims=True) + 0.5
    take = lambda a: np.asarray(a)[index]  # noqa: E731
    return replace(asset, positions=take(asset.positions), normals=take(asset.normals), uv=take(asset.uv),
                   curvature=take(asset.curvature), faces=faces, tangents=tangents,
                   normal_map=(np.rint(rgb * 65535) / 65535).astype(np.float32)), png


def east(positions: np.ndarray) -> np.ndarray:
    """The unit direction of growing longitude (u) on the sphere centred at OFFSET: (cos lon, 0, -sin lon)."""
    q = positions - OFFSET
    e = np.c_[q[:, 2], np.zeros(len(q)), -q[:, 0]]
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def test_a_dropped_tangent_is_rebuilt_as_mikktspace(tmp_path, lut, image):
    """normalTexture without TANGENT (gltfpack -kv aside, Blender's default export writes none): with
    vertex_tangents as tangent_frame the loader rebuilds the written tangents at every corner (within
    float32's reach: 1e-3 degrees), and they are the sphere's longitude direction wherever the UV grid is
    symmetric about the vertex (off the seam and the poles); without it the map is left out."""
    from cdrf_bake.geometry.tangents import vertex_tangents

    asset, png = normal_mapped(lut, image)
    g = Glb(asset, png)
    assert "TANGENT" in g.primitive()["attributes"] and "normalTexture" in g.doc["materials"][0]
    g.save(tmp_path / "with.glb")
    del g.primitive()["attributes"]["TANGENT"]
    g.save(tmp_path / "without.glb")
    sidecars(tmp_path, image, lut)
    kept = load_asset(tmp_path / "with.glb")[0]
    assert load_asset(tmp_path / "without.glb")[0].normal_map is None
    got = load_asset(tmp_path / "without.glb", tangent_frame=vertex_tangents)[0]
    assert np.array_equal(got.normal_map, kept.normal_map)
    a, b = kept.tangents[kept.faces], got.tangents[got.faces]
    assert angle_deg(a[..., :3], b[..., :3]).max() < 1e-3 and np.array_equal(a[..., 3], b[..., 3])
    assert np.array_equal(got.positions[got.faces], kept.positions[kept.faces])
    u, v = got.uv[:, 0], got.uv[:, 1]
    inner = (u > 1e-9) & (u < 1 - 1e-9) & (v > 1e-9) & (v < 1 - 1e-9)
    assert inner.sum() > 100 and angle_deg(got.tangents[inner, :3], east(got.positions[inner])).max() < 1e-4
    assert (got.tangents[:, 3] == 1).all()  # u east, v north on an outward sphere: not mirrored


def test_a_rebuilt_tangent_follows_a_mirroring_node(tmp_path, lut, image):
    """Under a parent TRS with a mirror the rebuild (in the world frame, winding re-flipped) equals the file's
    TANGENT transformed with the node: T by the linear part, w flipped."""
    from cdrf_bake.geometry.tangents import vertex_tangents

    asset, png = normal_mapped(lut, image)
    g = Glb(asset, png)
    g.doc["nodes"] = [{"name": "root", "children": [1], "rotation": quat([1, 2, 3], 0.7), "scale": [2.0, 2.0, 2.0]},
                      {"name": "ball", "mesh": 0, "scale": [1.0, -1.0, 1.0], "translation": [0, 1, 0]}]
    g.save(tmp_path / "with.glb")
    del g.primitive()["attributes"]["TANGENT"]
    g.save(tmp_path / "without.glb")
    sidecars(tmp_path, image, lut)
    kept = load_asset(tmp_path / "with.glb")[0]
    got = load_asset(tmp_path / "without.glb", tangent_frame=vertex_tangents)[0]
    a, b = kept.tangents[kept.faces], got.tangents[got.faces]
    assert (a[..., 3] == -1).all() and np.array_equal(a[..., 3], b[..., 3])
    assert angle_deg(a[..., :3], b[..., :3]).max() < 1e-3


def test_the_normal_texture_must_read_the_curvatures_uvs(tmp_path, lut, image):
    """gltfpack gives every slot reading the quantised UVs the same KHR_texture_transform: the normal
    texture's equal to the curvature slots' is read (the map's UVs are the curvature's); another transform
    or another texCoord is an InputError naming both."""
    asset, png = normal_mapped(lut, image)
    sidecars(tmp_path, image, lut)
    transform = {"offset": [-0.25, 0.0], "scale": [1.5, 1.0]}
    g = Glb(asset, png)
    uv = np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]]  # glTF frame
    quv = np.rint((uv - transform["offset"]) / transform["scale"] * 65535).astype(U2)
    g.primitive()["attributes"]["TEXCOORD_0"] = g.accessor(g.view(quv.tobytes()), U16, len(uv), "VEC2",
                                                            normalized=True)
    normal = g.doc["materials"][0]["normalTexture"]
    for slot in [*g.slots(), normal]:
        slot["extensions"] = {"KHR_texture_transform": copy.deepcopy(transform)}
    g.save(tmp_path / "same.glb")
    got = load_asset(tmp_path / "same.glb")[0]
    assert got.normal_map is not None and np.abs(got.uv - asset.uv).max() <= 1.5 / 65535
    normal["extensions"]["KHR_texture_transform"]["offset"] = [0.0, 0.0]
    g.save(tmp_path / "other.glb")
    with pytest.raises(InputError, match=r"normalTexture reads TEXCOORD_0 with a KHR_texture_transform, not the "
                                         r"curvature's UVs \(TEXCOORD_0 with its KHR_texture_transform\)"):
        load_asset(tmp_path / "other.glb")
    del normal["extensions"]
    normal["texCoord"] = 1
    g.save(tmp_path / "set.glb")
    with pytest.raises(InputError, match="normalTexture reads TEXCOORD_1"):
        load_asset(tmp_path / "set.glb")


def test_preview_cli_shades_a_glb_without_tangent_with_its_map(tmp_path, lut, image):
    """`cdrf-bake preview` (its real entry point) on the normal-mapped sphere with TANGENT deleted renders
    what it renders of the file with it (the rebuilt frame; measured max |difference| 1.3e-6), not the
    vertex normals' render (0.10 away)."""
    from cdrf_bake.io.exr import read_exr

    asset, png = normal_mapped(lut, image)
    g = Glb(asset, png)
    g.save(tmp_path / "with.glb")
    del g.primitive()["attributes"]["TANGENT"]
    g.save(tmp_path / "without.glb")
    del g.doc["materials"][0]["normalTexture"]
    g.save(tmp_path / "plain.glb")
    radiance = {}
    for name in ("with", "without", "plain"):
        p = run("preview", tmp_path / f"{name}.glb", "-o", tmp_path / f"{name}.png", "--size", "96x48",
                "--linear", tmp_path / f"{name}.exr")
        assert p.returncode == 0, p.stderr
        channels, _ = read_exr(tmp_path / f"{name}.exr")
        radiance[name] = np.stack([channels[c] for c in "RGB"], -1).astype(np.float64)
    assert np.abs(radiance["without"] - radiance["with"]).max() < 1e-4
    assert np.abs(radiance["plain"] - radiance["with"]).max() > 0.05

"""A baked asset through the real tools of a pipeline (issue 16): glTF-Transform's CLI 4.5.1, gltfpack
1.3.0 and a Blender 5.0.1 (bpy) import/export, as scripts/install.sh --test installs them, each
with the flags the README's table says are needed.  After each, the output ALONE (no sidecar EXR,
PNG or LUT beside it) still reaches the bake's 16-bit curvature PNG, byte for byte, from
KHR_materials_volume.thicknessTexture, and cdrf_bake's loader reads it into an asset whose render
(the CDRF panel, 128 x 128, the unprocessed asset's camera) is within P99_TOL (99th percentile of
the per-pixel max |difference| over RGB, linear radiance, unit light) of the render of the bake's
own GLB loaded alone the same way.  Two layouts: the bake as written (one UV set) and the same
rewritten as for a textured input (its own UVs and base colour on TEXCOORD_0, the curvature on
TEXCOORD_1); the slot must still name the curvature's UV set.

The oracle is that unprocessed render; a wrong parameter (sigma0 10 % too large) misses it by 7
times the tolerance, so the comparison can fail.  Measured p99 (the bundled Spot, whose own UVs are
kept on TEXCOORD_0 with the curvature on TEXCOORD_1): copy, prune 0; optimize --texture-compress
false --simplify false --meshopt-level medium 1.7e-3 (its defaults: 8.7e-3, from its simplification
and 8-bit normals: the Lambert panel, which the curvature does not enter, moves by 9.7e-3); gltfpack
-ke 3.4e-3, -cc -ke -vn 12 1.8e-3 (-cc -ke: 7.7e-3, Lambert 7.8e-3); Blender export_extras 7.3e-5.
Blender drops the diffuse-transmission slot and writes the volume slot without its texCoord
(BLENDER_TEXCOORD): the loader takes the UV set extras.cdrf names there.

With the tangent-space normal map (issue 18) the same steps with the same flags also keep TANGENT (or,
Blender, drop it and the loader rebuilds MikkTSpace) and normalTexture on the curvature's UV set, and
the render shaded with the decoded map stays within P99_TOL (numbers below, at normal_glb).

The harness is scripts/interop.py (python scripts/interop.py [--normal-map] prints the whole table).  A tool that
is absent skips its case, except in CI, where every tool is installed and a missing one fails.
"""

from __future__ import annotations

import importlib.util
import os
import sys

import numpy as np
import pytest

from helpers import ROOT, SPOT, assert_one_line_error, run

P99_TOL = 5e-3
SIZE = (128, 128)
LAYOUTS = ("one UV set", "two UV sets")
# Blender 5.0.1's glTF exporter writes KHR_materials_volume.thicknessTexture without its texCoord
# (io_scene_gltf2/blender/exp/material/materials.py sets `.tex_ccord`, a typo): a curvature on
# TEXCOORD_1 comes back pointing at TEXCOORD_0, the input's UVs (p99 0.46 if a loader believed it)
BLENDER_TEXCOORD = "Blender 5.0.1 drops thicknessTexture.texCoord (exporter typo tex_ccord): TEXCOORD_1 -> 0"
# the steps a pipeline may run, with the flags they need to keep the asset (README table):
# optimize re-encodes PNGs to 8 bits unless --texture-compress false, and its simplification and
# 8-bit normals alone move the shading past 5e-3; gltfpack keeps extras only with -ke, and -cc's
# 8-bit normals need -vn 12; Blender exports the material's extras only with export_extras=True
STEPS = ("gltf-transform copy", "gltf-transform prune",
         "gltf-transform optimize --texture-compress false --simplify false --meshopt-level medium",
         "gltfpack -ke", "gltfpack -cc -ke -vn 12", "Blender 5, export_extras")


def _interop():
    """scripts/interop.py as a module (scripts/ is not a package)."""
    spec = importlib.util.spec_from_file_location("cdrf_interop", ROOT / "scripts" / "interop.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


interop = _interop()


@pytest.fixture(scope="module")
def bake_glb(tmp_path_factory):
    """The bundled Spot baked small, its numbers read as centimetres (interop.BAKE_ARGS: sigma up to
    3 rad, so the curvature matters in the render)."""
    out = tmp_path_factory.mktemp("bake")
    p = run("bake", SPOT, "-o", out, *interop.BAKE_ARGS)
    assert p.returncode == 0, p.stderr
    return out / "spot.glb"


@pytest.fixture(scope="module", params=LAYOUTS)
def layout(request, bake_glb, tmp_path_factory):
    """(the GLB, the renderer of the GLB alone) of each layout: the bake as written (one UV set), or
    rewritten as for a textured input (the input's UVs on TEXCOORD_0, the curvature's on TEXCOORD_1)."""
    glb = bake_glb
    if request.param == "two UV sets":
        glb = interop.with_material_uvs(bake_glb, tmp_path_factory.mktemp("textured") / bake_glb.name)
    return glb, interop.Renderer(interop.alone(glb, tmp_path_factory.mktemp("input")), SIZE)


def require(tool: str):
    if not interop.have(tool):
        if os.environ.get("CI"):
            pytest.fail(f"CI is missing {tool}: fix scripts/install.sh")
        pytest.skip(f"{tool} is not installed (scripts/install.sh --test installs it)")


def _run_step(name: str, glb, tmp_path):
    """(output, interop.inspect of it): the GLB through the step named ``name`` (skipped without its tool)."""
    step = interop.STEP_BY_NAME[name]
    require(step.tool)
    out = tmp_path / glb.name
    p = interop.run_step(step, glb, out)
    assert p.returncode == 0, p.stderr[-2000:]
    return out, interop.inspect(out, glb)


@pytest.mark.parametrize("name", STEPS)
def test_the_asset_survives(name, layout, request, tmp_path):
    glb, renderer = layout
    out, kept = _run_step(name, glb, tmp_path)
    assert kept["extras_cdrf"]
    volume = kept["volume"]
    assert volume is not None, f"{name} dropped KHR_materials_volume.thicknessTexture: {kept}"
    assert (volume["image"], volume["identical"]) == ("16-bit PNG", True)
    if not name.startswith("Blender"):  # prune renumbers a UV set no slot uses, and the slots with it
        assert kept["diffuse_transmission"] is not None, f"{name} dropped the diffuse transmission slot"
    else:  # BLENDER_TEXCOORD: the loader takes extras.cdrf.curvature_texcoord when diffuse transmission is gone
        assert kept["diffuse_transmission"] is None and volume["texCoord"] == 0
    p99 = renderer.p99(out)
    assert p99 <= P99_TOL, f"{name}: p99 |render - unprocessed render| = {p99:.3g}"


def test_the_comparison_can_fail(bake_glb, tmp_path_factory, tmp_path):
    """The same GLB with sigma0 10 % larger in extras.cdrf renders well outside the tolerance
    (measured: p99 0.035; 2 % larger: 7.3e-3)."""
    doc, blob = interop.read_glb(bake_glb)
    for mat in doc["materials"]:
        cdrf = mat.get("extras", {}).get("cdrf")
        if cdrf:
            cdrf["sigma0_m"] = [1.1 * s for s in cdrf["sigma0_m"]]
    out = tmp_path / bake_glb.name
    out.write_bytes(interop.glb_bytes(doc, blob))
    renderer = interop.Renderer(interop.alone(bake_glb, tmp_path_factory.mktemp("input")), SIZE)
    assert renderer.ref.stats["covered_pixels"] > 0.1 * SIZE[0] * SIZE[1]  # Spot covers 16 % of a panel
    assert renderer.p99(out) > 3 * P99_TOL


# --- the normal map (issue 18) ----------------------------------------------------------------------------
# the same bake with the tangent-space normal map (interop.NORMAL_ARGS): TANGENT and a 16-bit normalTexture
# on the curvature's UV set.  The same steps with the same flags keep it (measured p99, CDRF panel: copy,
# prune 0; optimize with the flags 3.8e-3; gltfpack -ke 4.8e-3, -cc -ke -vn 12 3.7e-3, both with 8-bit
# tangents, which gltfpack never stores finer; Blender export_extras 6.8e-5).  Blender's export writes no
# TANGENT by default: the loader rebuilds MikkTSpace (cdrf_bake.geometry.tangents.vertex_tangents), as
# glTF's clients must.  What breaks it (interop.STEPS, measured): Blender's export_tangents=True, whose
# tangents are of the active UV map (TEXCOORD_0, the input's), p99 0.54; gltfpack -gt, which replaces
# them with its own, 0.61; optimize without --simplify false, 1.1e-2.  Without the map's effect the
# render misses by 0.37 (the map ignored), and a green-flipped map by 0.61.


@pytest.fixture(scope="module")
def normal_glb(tmp_path_factory):
    """The bundled Spot baked as bake_glb, with the normal map (its own UVs on TEXCOORD_0, the curvature's
    and the normal map's on TEXCOORD_1)."""
    out = tmp_path_factory.mktemp("bake_normal")
    p = run("bake", SPOT, "-o", out, *interop.BAKE_ARGS, *interop.NORMAL_ARGS)
    assert p.returncode == 0, p.stderr
    return out / "spot.glb"


@pytest.fixture(scope="module")
def normal_renderer(normal_glb, tmp_path_factory):
    renderer = interop.Renderer(interop.alone(normal_glb, tmp_path_factory.mktemp("normal_input")), SIZE)
    assert renderer.ref.stats["covered_pixels"] > 0.1 * SIZE[0] * SIZE[1]
    return renderer


@pytest.mark.parametrize("name", STEPS)
def test_the_normal_map_survives(name, normal_glb, normal_renderer, tmp_path):
    """After each step the normalTexture reaches the bake's 16-bit PNG, byte for byte, on the curvature's UV
    set (same texCoord and KHR_texture_transform); TANGENT is kept (Blender: rebuilt by the loader); the
    render, shaded with the decoded map, is within P99_TOL of the unprocessed asset's."""
    out, kept = _run_step(name, normal_glb, tmp_path)
    normal = kept["normal"]
    assert normal is not None, f"{name} dropped material.normalTexture"
    assert (normal["image"], normal["identical"]) == ("16-bit PNG", True)
    assert normal["texCoord"] == normal["curvature_texCoord"] and normal["same_transform"], normal
    assert (kept["tangent"] is None) == name.startswith("Blender"), kept["tangent"]
    asset, _, _ = interop.load_with_tangents(out)
    assert asset.normal_map is not None and asset.tangents is not None
    p99 = normal_renderer.p99(out)
    assert p99 <= P99_TOL, f"{name}: p99 |render - unprocessed render| = {p99:.3g}"


def _with_normal_png(doc: dict, blob: bytes, png: bytes) -> bytes:
    """The BIN chunk with ``png`` appended as a new bufferView that the normalTexture's image points at."""
    blob += b"\0" * (-len(blob) % 4)
    doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(png)})
    source = doc["textures"][doc["materials"][0]["normalTexture"]["index"]]["source"]
    doc["images"][source]["bufferView"] = len(doc["bufferViews"]) - 1
    blob += png
    doc["buffers"][0]["byteLength"] = len(blob)
    return blob


@pytest.mark.parametrize("damage", ["green flipped", "bitangent sign flipped", "tangents dropped, not rebuilt"])
def test_a_wrong_normal_frame_misses_the_tolerance(damage, normal_glb, normal_renderer, tmp_path):
    """The comparison sees the normal map: the same GLB with its map's green channel inverted (a DirectX-style
    map), with TANGENT's w negated (a mirrored bitangent), or without TANGENT read by a loader that does not
    rebuild it (the map ignored) renders far outside the tolerance (measured p99 0.61, 0.61, 0.37)."""
    from cdrf_bake.io.image_read import decode_image
    from cdrf_bake.io.textures import encode_png16

    doc, blob = interop.read_glb(normal_glb)
    prim = doc["meshes"][0]["primitives"][0]
    if damage == "green flipped":
        source = doc["textures"][doc["materials"][0]["normalTexture"]["index"]]["source"]
        rgb = np.rint(decode_image(interop.image_bytes(doc, blob, source), "image/png")[..., :3] * 65535)
        rgb[..., 1] = 65535 - rgb[..., 1]
        blob = _with_normal_png(doc, blob, encode_png16(rgb.astype(np.uint16)))
    elif damage == "bitangent sign flipped":
        acc = doc["accessors"][prim["attributes"]["TANGENT"]]
        view = doc["bufferViews"][acc["bufferView"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        t = np.frombuffer(blob, "<f4", acc["count"] * 4, start).reshape(-1, 4).copy()
        t[:, 3] *= -1
        blob = blob[:start] + t.tobytes() + blob[start + t.nbytes:]
    out = tmp_path / normal_glb.name
    if damage == "tangents dropped, not rebuilt":
        del prim["attributes"]["TANGENT"]
        out.write_bytes(interop.glb_bytes(doc, blob))
        from cdrf_bake.io.gltf_read import load_asset
        from cdrf_bake.render.preview import PreviewOptions, render_asset

        asset, image, lut = load_asset(out)
        assert asset.normal_map is None
        r = render_asset(asset, image, lut, PreviewOptions(size=(2 * SIZE[0], SIZE[1]), layout="figure1"),
                         camera=normal_renderer.ref.camera)
        cols = slice(SIZE[0] * r.panels.index("cdrf"), SIZE[0] * (r.panels.index("cdrf") + 1))
        diff = np.abs(r.image - normal_renderer.ref.image).max(axis=-1)[:, cols]
        covered = (r.mask | normal_renderer.ref.mask)[:, cols]
        assert np.percentile(diff[covered], 99) > 3 * P99_TOL
        return
    out.write_bytes(interop.glb_bytes(doc, blob))
    assert normal_renderer.p99(out) > 3 * P99_TOL


def test_a_dropped_tangent_is_rebuilt(normal_glb, normal_renderer, tmp_path):
    """The bake's GLB without TANGENT: the loader's MikkTSpace rebuild (glTF 2.0 3.7.2.1) gives the bake's
    tangents at every corner within float32's reach (measured: median 6.7e-6, max 1.2e-3 degrees: the
    file's float32 UVs on the smallest UV triangles) with the same signs, and the render matches
    (measured p99 1.1e-6)."""
    from cdrf_bake.io.gltf_read import load_asset

    doc, blob = interop.read_glb(normal_glb)
    del doc["meshes"][0]["primitives"][0]["attributes"]["TANGENT"]
    out = tmp_path / normal_glb.name
    out.write_bytes(interop.glb_bytes(doc, blob))
    ref, _, _ = load_asset(normal_renderer.reference)
    got, _, _ = interop.load_with_tangents(out)
    assert np.array_equal(got.faces, ref.faces) and len(got.positions) == len(ref.positions)
    a, b = ref.tangents[ref.faces], got.tangents[got.faces]
    angle = np.degrees(np.arccos(np.clip((a[..., :3] * b[..., :3]).sum(-1), -1.0, 1.0)))
    assert np.median(angle) < 1e-4 and angle.max() < 5e-3, (np.median(angle), angle.max())
    assert np.array_equal(a[..., 3], b[..., 3])
    assert normal_renderer.p99(out) < 1e-4


DUCK = ROOT.parent / "shared" / "corpus" / "trimesh_Duck.glb"
# optimisers' outputs as bake inputs: meshopt buffers, quantized attributes, gltfpack's UV transform
INPUT_STEPS = ("gltf-transform optimize --texture-compress false --simplify false --meshopt-level medium",
               "gltfpack", "gltfpack -cc")


@pytest.mark.parametrize("name", INPUT_STEPS)
def test_an_optimised_glb_bakes_as_its_source(name, tmp_path):
    """``bake``'s loader reads what trimesh cannot (gltf_plain): the Duck after the tool has the source's
    surface, and at every corner the source's own UV there (within the tool's 12-16-bit quantisation)."""
    from scipy.spatial import cKDTree

    from cdrf_bake.io.meshes import load

    if not DUCK.is_file():
        pytest.skip(f"corpus file {DUCK} is absent")
    step = interop.STEP_BY_NAME[name]
    require(step.tool)
    out = tmp_path / "duck.glb"
    p = interop.run_step(step, DUCK, out)
    assert p.returncode == 0, p.stderr[-2000:]
    src, got = load(DUCK).mesh, load(out).mesh
    size = float(np.ptp(src.vertices, axis=0).max())
    assert np.abs(got.bounds - src.bounds).max() < 2e-3 * size
    corners = src.vertices[src.faces].reshape(-1, 3)
    tree = cKDTree(corners)
    dist, _ = tree.query(got.vertices)
    assert dist.max() < 2e-3 * size  # every vertex on the source's
    assert got.corner_uv is not None and len(got.faces) == len(src.faces)
    src_uv, got_uv = src.corner_uv.reshape(-1, 2), got.corner_uv.reshape(-1, 2)
    near = tree.query_ball_point(got.vertices[got.faces].reshape(-1, 3), r=2e-3 * size)
    err = np.array([np.abs(src_uv[n] - t).max(axis=1).min() for n, t in zip(near, got_uv)])
    assert np.percentile(err, 99) < 2e-3 and err.max() < 1e-2, (np.percentile(err, 99), err.max())


def test_a_damaged_meshopt_glb_is_one_coded_line(tmp_path):
    """A gltfpack -cc Duck whose compressed buffer is overwritten: bake says so in one E102 line."""
    import struct

    if not DUCK.is_file():
        pytest.skip(f"corpus file {DUCK} is absent")
    step = interop.STEP_BY_NAME["gltfpack -cc"]
    require(step.tool)
    good = tmp_path / "duck.glb"
    assert interop.run_step(step, DUCK, good).returncode == 0
    data = bytearray(good.read_bytes())
    json_len = struct.unpack_from("<I", data, 12)[0]
    data[20 + json_len + 8:] = b"\xff" * (len(data) - 20 - json_len - 8)  # the BIN chunk's bytes
    (tmp_path / "bad.glb").write_bytes(bytes(data))
    p = run("bake", tmp_path / "bad.glb", "-o", tmp_path / "out")
    assert_one_line_error(p, 2)
    assert "error[E102]" in p.stderr and "EXT_meshopt_compression" in p.stderr and "bad.glb" in p.stderr
    assert not (tmp_path / "out").exists()


TRUCK = ROOT.parent / "shared" / "corpus" / "trimesh_CesiumMilkTruck.glb"


@pytest.fixture(scope="module")
def truck_glb(tmp_path_factory):
    """CesiumMilkTruck baked small: 5 nodes (two empty parents), 4 materials, 3 of 5 parts with UVs."""
    if not TRUCK.is_file():
        pytest.skip(f"corpus file {TRUCK} is absent")
    out = tmp_path_factory.mktemp("truck")
    p = run("bake", TRUCK, "-o", out, "--quality", "draft", "--texture-size", "256", "--formats", "glb",
            "--outputs", "assets", "--sigma0", "20mm")
    assert p.returncode == 0, p.stderr
    return out / "trimesh_CesiumMilkTruck.glb"


@pytest.mark.parametrize("name", ["gltf-transform optimize --texture-compress false --simplify false "
                                  "--meshopt-level medium", "gltfpack -ke"])
def test_a_scene_asset_survives(name, truck_glb, tmp_path_factory, tmp_path):
    """Nodes, several materials and a shared base colour image: optimize flattens the tree and
    gltfpack merges equal materials, and the render still matches the unprocessed asset's
    (measured p99: optimize with the flags 7.6e-4, gltfpack -ke 3.0e-3)."""
    step = interop.STEP_BY_NAME[name]
    require(step.tool)
    out = tmp_path / truck_glb.name
    assert interop.run_step(step, truck_glb, out).returncode == 0
    doc, _ = interop.read_glb(out)
    assert len(doc["materials"]) >= 3 and all(m.get("extras", {}).get("cdrf") for m in doc["materials"])
    renderer = interop.Renderer(interop.alone(truck_glb, tmp_path_factory.mktemp("truck_in")), SIZE)
    assert renderer.ref.stats["covered_pixels"] > 0.05 * SIZE[0] * SIZE[1]
    assert renderer.p99(out) <= P99_TOL

"""The web side (issue 17): cdrf_bake/web/cdrf.js in three.js r187 on headless Chromium, against the
preview's moderngl render of the same asset and camera (the oracle: cdrf_bake.render.preview, itself
checked against the CDRF math in test_preview_asset / test_gpu), its 16-bit PNG decoder against
cdrf_bake.io.image_read, and `cdrf-bake view`'s server, page and errors.

Under environment light (issue 21, `view --env`): each half of the page against the CPU at the preview's
pixels (Lambert: three's clamped-cosine SH irradiance; CDRF: cdrf_bake.model.ambient.shade_sh, exact
bands) and the whole image against `preview --env` with the same flags.

The screenshot bound is the issue's: covered pixels (either render's) within 2/255 in every channel
for at least 99 %.  Measured (the bundled Spot, multi-scale, channel_scale [1, 0, 0], 16-bit PNG
read as 32-bit float): 99.8-99.9 % (640x320, 320x160), the rest on silhouette pixels that one rasterizer covers and the other
does not.

Needs Chromium (Debian's chromium), node with playwright-core in .tools/ (scripts/install.sh --test)
and the vendored three.js (scripts/vendor_three.py); absent, the tests skip, except in CI, where they
must be there and fail.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import socket
import subprocess
import urllib.request
import zlib

import numpy as np
import pytest

from helpers import ROOT, SPOT, assert_one_line_error, need, run

WITHIN = 2  # /255, per channel
COVERED_FRACTION = 0.99
BAKE = ("--sigma0", "4cm,2.5cm,1.5cm", "--scales", "0,5cm,10cm", "--target-faces", "2000",
        "--texture-size", "256", "--formats", "glb", "--no-preview")


@pytest.fixture(scope="module")
def browser():
    from cdrf_bake.render import view

    need(shutil.which("chromium") is not None or bool(os.environ.get("CDRF_BAKE_CHROMIUM")), "chromium")
    need((view.THREE_DIR / "build" / "three.module.js").is_file(), "three.js (scripts/vendor_three.py)")


@pytest.fixture(scope="module")
def node_tools():
    need(shutil.which("node") is not None, "node")
    need((ROOT / ".tools" / "node_modules" / "playwright-core").is_dir(), "playwright-core in .tools/")


@pytest.fixture(scope="module")
def spot(tmp_path_factory):
    """Spot baked small with three scales; channel R reads scale 1, so the channel pick matters."""
    out = tmp_path_factory.mktemp("spot")
    p = run("bake", SPOT, "-o", out, *BAKE)
    assert p.returncode == 0, p.stderr
    params = _extras(out / "spot.glb")
    assert params["channel_scale"] != [0, 0, 0] and params["curvature_texcoord"] == 1
    return out


def _extras(glb) -> dict:
    from cdrf_bake.io.gltf_data import read_container

    doc, _ = read_container(glb)
    return doc["materials"][0]["extras"]["cdrf"]


def _preview(path, size, shader="lut", **kw) -> np.ndarray:
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import PreviewOptions, render_asset, tonemap

    asset, image, lut = load_asset(path)
    r = render_asset(asset, image, lut, PreviewOptions(size=size, **kw), shader=shader)
    return tonemap(r.image)


def _compare(shot: np.ndarray, ref: np.ndarray) -> float:
    """Fraction of the covered pixels (either image non-black) within WITHIN/255 in every channel."""
    covered = (shot.max(-1) > 0) | (ref.max(-1) > 0)
    assert covered.sum() > 0.1 * covered.size, "the asset hardly covers the image"
    diff = np.abs(shot.astype(int) - ref.astype(int)).max(-1)
    return float((diff[covered] <= WITHIN).mean())


def _screenshot(path, tmp_path, *flags) -> tuple[np.ndarray, dict]:
    from PIL import Image

    out = tmp_path / "shot.png"
    p = run("view", path, "--screenshot", out, "--json", *flags)
    assert p.returncode == 0, p.stderr
    return np.asarray(Image.open(out).convert("RGB")), json.loads(p.stdout)["page"]


# --- the screenshot against the preview ---------------------------------------------------------

@pytest.mark.parametrize("camera", [(), ("--ortho", "--light-dir=-1,0.4,0.3", "--view-dir=0.3,-0.2,-1")],
                         ids=["default camera", "ortho, light and view given"])
def test_the_page_renders_what_the_preview_renders(browser, spot, tmp_path, camera):
    flags = ("--size", "320x160", "--layout", "figure1", *camera)
    shot, page = _screenshot(spot, tmp_path, *flags)
    assert page["curvature"] == "16-bit PNG as 32-bit float" and page["lut"].startswith("LUT ")
    assert page["texCoord"] == 1 and page["slot"] == "diffuseTransmissionTexture"
    kw = {"ortho": "--ortho" in camera}
    if camera:
        kw.update(light_dir=(-1, 0.4, 0.3), view_dir=(0.3, -0.2, -1))
    ref = _preview(spot / "spot.glb", (320, 160), **kw)
    assert _compare(shot, ref) >= COVERED_FRACTION
    # the CDRF half is not the Lambert half: the comparison would see a wrong shader
    assert np.abs(shot[:, 160:].astype(int) - shot[:, :160].astype(int)).max() > 40


def test_a_z_up_asset_is_seen_as_the_preview_sees_it(browser, tmp_path):
    """A Z-up USD input: the GLB's root turns +Z to +Y, the preview frames the asset's own Z-up frame;
    the page gets the preview's camera turned the same way (front view along +y, light from the side)."""
    import trimesh
    from pxr import Usd, UsdGeom, Vt

    mesh = trimesh.load(SPOT, force="mesh", process=False)
    stage = Usd.Stage.CreateNew(str(tmp_path / "spot_z.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    prim = UsdGeom.Mesh.Define(stage, "/Spot")
    zup = np.asarray(mesh.vertices) @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]).T  # Y-up -> Z-up
    prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(zup.astype(np.float32)))
    prim.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(mesh.faces)))
    prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.faces, np.int32).reshape(-1)))
    stage.SetDefaultPrim(prim.GetPrim())
    stage.Save()
    p = run("bake", tmp_path / "spot_z.usda", "-o", tmp_path / "out", *BAKE)
    assert p.returncode == 0, p.stderr
    shot, _ = _screenshot(tmp_path / "out", tmp_path, "--size", "320x160", "--light-dir=0.2,-1,0.5")
    ref = _preview(tmp_path / "out" / "spot_z.glb", (320, 160), light_dir=(0.2, -1, 0.5))
    assert _compare(shot, ref) >= COVERED_FRACTION
    # the environment's up on the asset's +Z, turned about it, as the preview places it
    env = ("--env", "sky", "--env-rotate", "30")
    shot, _ = _screenshot(tmp_path / "out", tmp_path, "--size", "320x160", *env)
    ref = _preview(tmp_path / "out" / "spot_z.glb", (320, 160), env="sky", env_rotate=30.0)
    assert (np.abs(shot.astype(int) - ref.astype(int)).max(-1) <= WITHIN).mean() >= COVERED_FRACTION


def test_the_comparison_fails_for_a_wrong_sigma0(browser, spot, tmp_path):
    """The oracle can fail: the preview of the same asset with sigma0 x 1.5 is off on many pixels."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import PreviewOptions, render_asset, tonemap

    shot, _ = _screenshot(spot, tmp_path, "--size", "160x160", "--layout", "cdrf")
    asset, image, lut = load_asset(spot / "spot.glb")
    wrong = dataclasses.replace(asset, sigma0_m=tuple(1.5 * s for s in asset.sigma0_m))
    ref = tonemap(render_asset(wrong, image, lut, PreviewOptions(size=(160, 160), layout="cdrf")).image)
    assert _compare(shot, ref) < 0.9


def test_a_glb_alone_renders_with_the_analytic_shader(browser, spot, tmp_path):
    """Without the LUT sidecar the module falls back to cdrf_analytic; the preview's analytic shader agrees."""
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(spot / "spot.glb", alone / "spot.glb")
    shot, page = _screenshot(alone / "spot.glb", tmp_path, "--size", "160x160", "--layout", "cdrf")
    assert page["lut"] == "analytic"
    ref = _preview(alone / "spot.glb", (160, 160), shader="analytic", layout="cdrf")
    assert _compare(shot, ref) >= COVERED_FRACTION
    first = (tmp_path / "shot.png").read_bytes()
    _screenshot(alone / "spot.glb", tmp_path, "--size", "160x160", "--layout", "cdrf")
    assert (tmp_path / "shot.png").read_bytes() == first  # the same input and flags, the same bytes


def test_a_shared_lut_brings_its_own_range(browser, spot, tmp_path):
    """view --lut: another generic table (as a batch's --shared-lut writes), its range read from its own
    EXR header by the module, not from the asset's extras.cdrf.lut; the preview with that table agrees."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.render.preview import PreviewOptions, render_asset, tonemap

    shared = tmp_path / "shared.exr"
    assert run("lut", "-o", shared, "--sigma-max", "3", "--size", "256x64").returncode == 0
    shot, page = _screenshot(spot, tmp_path, "--lut", shared, "--size", "320x160")
    assert page["lut"] == "LUT 256x64"
    asset, image, _ = load_asset(spot / "spot.glb")
    assert asset.lut["v_max"] < 2  # the asset's own range is not the table's
    ref = tonemap(render_asset(asset, image, read_lut(shared), PreviewOptions(size=(320, 160))).image)
    assert _compare(shot, ref) >= COVERED_FRACTION


def test_the_curvature_exr_renders_as_the_png(browser, spot, tmp_path):
    """view --curvature exr: the sidecar through three's EXRLoader (rows put back in file order)."""
    shot, page = _screenshot(spot, tmp_path, "--curvature", "exr", "--size", "320x160")
    assert page["curvature"] == "EXR as 32-bit float"
    assert _compare(shot, _preview(spot / "spot.glb", (320, 160))) >= COVERED_FRACTION
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(spot / "spot.glb", alone / "spot.glb")
    _coded(run("view", alone / "spot.glb", "--curvature", "exr", "--screenshot", tmp_path / "b.png"), 2, "E100")


def test_an_eight_bit_curvature_png_falls_back_to_three_s_texture(browser, spot, tmp_path):
    """A tool that re-encoded the curvature to an 8-bit PNG (gltf-transform optimize's default): the
    module takes three's texture and decodes it in the shader; the preview of the same GLB agrees."""
    import io

    from PIL import Image

    from cdrf_bake.io.gltf import write_gltf
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.io.image_read import decode_png

    asset, _, _ = load_asset(spot / "spot.glb")
    eight = np.round(decode_png((spot / "curvature.png").read_bytes()) / 257).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(eight, "RGBA").save(buf, format="PNG")
    write_gltf(tmp_path / "eight.glb", asset, buf.getvalue())
    shot, page = _screenshot(tmp_path / "eight.glb", tmp_path, "--size", "160x160", "--layout", "cdrf")
    assert page["curvature"] == "8-bit (the image is not the 16-bit PNG)"
    ref = _preview(tmp_path / "eight.glb", (160, 160), shader="analytic", layout="cdrf")
    assert _compare(shot, ref) >= COVERED_FRACTION


def test_a_gltfpack_asset_renders_through_its_texture_transform(browser, spot, tmp_path):
    """gltfpack -ke quantizes the UVs and puts a KHR_texture_transform on the curvature slot."""
    from cdrf_bake.io.gltf_data import read_container

    tool = ROOT / ".tools" / "node_modules" / ".bin" / "gltfpack"
    need(tool.exists(), "gltfpack")
    packed = tmp_path / "packed.glb"
    p = subprocess.run([str(tool), "-i", str(spot / "spot.glb"), "-o", str(packed), "-ke"], capture_output=True)
    assert p.returncode == 0, p.stderr
    doc, _ = read_container(packed)
    slot = doc["materials"][0]["extensions"]["KHR_materials_diffuse_transmission"]["diffuseTransmissionTexture"]
    assert "KHR_texture_transform" in slot.get("extensions", {})
    shot, page = _screenshot(packed, tmp_path, "--size", "160x160", "--layout", "cdrf")
    assert page["curvature"] == "16-bit PNG as 32-bit float"
    ref = _preview(packed, (160, 160), shader="analytic", layout="cdrf")
    assert _compare(shot, ref) >= COVERED_FRACTION


# --- environment light (issue 21) ----------------------------------------------------------------

def _env_reference(path, size, env: str, **kw) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The CPU's figure1 image under ``env``'s L2 SH at the preview's pixels (its normals, sigma, mask):
    Lambert = sh.evaluate with ambient.clamped_cosine(2) (three's shGetIrradianceAt), CDRF =
    ambient.shade_sh (exact bands), both / pi (albedo 1), plus the preview's own direct light when
    ``light_dir`` is given.  Returns (image uint8, the CDRF panel's linear ambient, its Lambert's)."""
    from cdrf_bake.io.envmap import load_env
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.model import ambient, sh
    from cdrf_bake.render.preview import PreviewOptions, render_asset, tonemap

    asset, image, lut = load_asset(path)
    r = render_asset(asset, image, lut, PreviewOptions(size=size, **kw))
    w = size[0] // 2
    mask = r.mask[:, :w]
    coeffs = sh.project_equirect(load_env(env).image, 2)
    normal = np.where(mask[..., None], r.normal, (0.0, 0.0, 1.0))
    cdrf = np.where(mask[..., None], ambient.shade_sh(coeffs, normal, r.sigma) / np.pi, 0.0)
    lambert = np.where(mask[..., None], sh.evaluate(coeffs, normal, ambient.clamped_cosine(2)) / np.pi, 0.0)
    direct = r.image if "light_dir" in kw else np.zeros_like(r.image)
    total = np.concatenate([lambert, cdrf], axis=1) + direct
    return tonemap(total), cdrf, lambert


@pytest.mark.parametrize("camera", [(), ("--ortho", "--light-dir=-1,0.4,0.3", "--view-dir=0.3,-0.2,-1")],
                         ids=["environment alone", "with the directional light"])
def test_the_page_under_an_environment_matches_the_cpu(browser, spot, tmp_path, camera):
    """view --env sky: three's LightProbe of the map's L2 SH.  Each half against the CPU at the preview's
    pixels: Lambert = three's own irradiance (clamped-cosine A_l), CDRF = ambient.shade_sh (cdrf.js's
    cdrf_ambient_sh, fitted A_l within 1e-3); measured 99.89 % / 99.87 % within 2/255, at most 3/255
    where both renders cover the pixel.  Without --light-dir the directional light is off."""
    shot, _ = _screenshot(spot, tmp_path, "--env", "sky", "--no-env-background", "--size", "320x160", *camera)
    kw = {"ortho": True, "light_dir": (-1, 0.4, 0.3), "view_dir": (0.3, -0.2, -1)} if camera else {}
    ref, cdrf, lambert = _env_reference(spot / "spot.glb", (320, 160), "sky", **kw)
    assert _compare(shot[:, :160], ref[:, :160]) >= COVERED_FRACTION
    assert _compare(shot[:, 160:], ref[:, 160:]) >= COVERED_FRACTION


def test_the_cdrf_blurs_the_probe_where_sigma_is_large(browser, spot, tmp_path):
    """The patch is applied: where the CPU's CDRF ambient differs from its Lambert by >= 5/255 (large
    sigma: the bands 1 and 2 shrink; 173 pixels at 320 x 160, up to 52/255), the page's CDRF half
    differs from its Lambert half by that much less 2/255 (measured: every one of them), and matches
    the CPU's CDRF.  A page with three's own probe irradiance in both halves fails this (its halves
    are equal)."""
    from cdrf_bake.render.preview import tonemap

    shot, _ = _screenshot(spot, tmp_path, "--env", "sky", "--no-env-background", "--size", "320x160")
    _, cdrf, lambert = _env_reference(spot / "spot.glb", (320, 160), "sky")
    want = np.abs(tonemap(cdrf).astype(int) - tonemap(lambert).astype(int)).max(-1)
    big = want >= 5
    assert big.sum() >= 100, big.sum()
    page = np.abs(shot[:, 160:].astype(int) - shot[:, :160].astype(int)).max(-1)
    assert (page[big] >= want[big] - WITHIN).mean() >= COVERED_FRACTION
    assert (np.abs(shot[:, 160:].astype(int) - tonemap(cdrf).astype(int)).max(-1)[big] <= WITHIN).mean() >= 0.98
    first = (tmp_path / "shot.png").read_bytes()
    _screenshot(spot, tmp_path, "--env", "sky", "--no-env-background", "--size", "320x160")
    assert (tmp_path / "shot.png").read_bytes() == first  # the same input and flags, the same bytes


@pytest.mark.parametrize("flags", [("--env", "courtyard"),
                                   ("--env", "sky", "--ortho", "--light-dir=-1,0.4,0.3", "--view-dir=0.3,-0.2,-1",
                                    "--env-rotate", "90", "--env-intensity", "0.6"),
                                   ("--env", "courtyard", "--env-bands", "1", "--layout", "cdrf")],
                         ids=["courtyard", "sky turned, dimmed, ortho, with the light", "L1"])
def test_the_page_under_an_environment_renders_what_the_preview_renders(browser, spot, tmp_path, flags):
    """view and preview with the same --env flags (the option table's): the same SH placement, intensity
    and bands, the directional light only with --light-dir, and the same background (the map along each
    camera ray, bilinear; an orthographic camera's through a 30 degree perspective).  Every pixel counts
    (the background covers the image); measured 99.93-99.97 % within 2/255 at 320 x 160."""
    from PIL import Image

    shot, _ = _screenshot(spot, tmp_path, "--size", "320x160", *flags)
    p = run("preview", spot, "-o", tmp_path / "preview.png", "--size", "320x160", *flags)
    assert p.returncode == 0, p.stderr
    ref = np.asarray(Image.open(tmp_path / "preview.png").convert("RGB"))
    assert (ref.max(-1) > 0).all()  # the background is drawn
    diff = np.abs(shot.astype(int) - ref.astype(int)).max(-1)
    assert (diff <= WITHIN).mean() >= COVERED_FRACTION


def test_a_bad_environment_is_one_coded_line(spot, tmp_path):
    _coded(run("view", spot, "--env", "nowhere", "--screenshot", tmp_path / "a.png"), 2, "E109")
    (tmp_path / "flat.hdr").write_bytes(b"not an hdr")
    _coded(run("view", spot, "--env", tmp_path / "flat.hdr", "--screenshot", tmp_path / "a.png"), 2, "E109")
    _coded(run("view", spot, "--env", "sky", "--env-bands", "3", "--screenshot", tmp_path / "a.png"), 2, "E100")
    assert not (tmp_path / "a.png").exists()


# --- the normal map --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def spot_normal(tmp_path_factory):
    """The spot bake with the tangent-space normal map (TANGENT + a 16-bit normalTexture on TEXCOORD_1)."""
    out = tmp_path_factory.mktemp("spot_normal")
    p = run("bake", SPOT, "-o", out, *BAKE, "--outputs", "assets,textures,lut,normal")
    assert p.returncode == 0, p.stderr
    return out


def test_the_page_shades_with_the_normal_map(browser, spot_normal, tmp_path):
    """three.js with the asset's normalMap (GLTFLoader's, vertex tangents from TANGENT) against the preview
    of the same asset shaded with the decoded map: the screenshot matches the map's render as the one
    without the map does (measured: 99.4 % within 2/255 at 320 x 160, 99.8 % at 640 x 320; with three's
    own 8-bit decode of the normal PNG 98.9 %, hence cdrf.js's 16-bit one) and not the render without
    the map (59 %: what the page showed before, its preview look dropped the map)."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import PreviewOptions, render_asset, tonemap

    shot, page = _screenshot(spot_normal, tmp_path, "--size", "320x160", "--layout", "figure1")
    assert page["normal_map"] == "16-bit PNG as 32-bit float, vertex tangents"
    mapped = _preview(spot_normal / "spot.glb", (320, 160))
    asset, image, lut = load_asset(spot_normal / "spot.glb")
    assert asset.normal_map is not None
    plain = tonemap(render_asset(dataclasses.replace(asset, normal_map=None, tangents=None), image, lut,
                                 PreviewOptions(size=(320, 160))).image)
    assert _compare(plain, mapped) < 0.8  # the map matters here
    assert _compare(shot, mapped) >= COVERED_FRACTION
    assert _compare(shot, plain) < 0.8


def test_a_gltfpack_normal_map_keeps_its_texture_transform(browser, spot_normal, tmp_path):
    """gltfpack -ke puts its UV dequantisation on the normalTexture too: cdrf.js's 16-bit texture takes
    three's UV channel and transform over (measured 99.57 % within 2/255 of the preview of the packed file)."""
    tool = ROOT / ".tools" / "node_modules" / ".bin" / "gltfpack"
    need(tool.exists(), "gltfpack")
    packed = tmp_path / "packed.glb"
    p = subprocess.run([str(tool), "-i", str(spot_normal / "spot.glb"), "-o", str(packed), "-ke"], capture_output=True)
    assert p.returncode == 0, p.stderr
    shot, page = _screenshot(packed, tmp_path, "--size", "320x160", "--layout", "figure1")
    assert page["normal_map"] == "16-bit PNG as 32-bit float, vertex tangents"
    assert _compare(shot, _preview(packed, (320, 160), shader="analytic")) >= COVERED_FRACTION


def test_without_tangent_cdrf_js_rebuilds_the_mikktspace_frame(browser, spot_normal, tmp_path):
    """The same GLB without TANGENT (Blender's default export writes none): three alone would shade it
    in its per-pixel derivative frame, which is not MikkTSpace (measured 95.0 % within 2/255 of the
    map's render, against 59 % for a page without the map or with the frame's sign wrong); cdrf.js
    rebuilds MikkTSpace tangents of the map's UV set, and the page is as close as with TANGENT
    (measured 99.42 %, as the GLB with its own TANGENT)."""
    from cdrf_bake.io.gltf import glb_bytes
    from cdrf_bake.io.gltf_data import read_container

    doc, blobs = read_container(spot_normal / "spot.glb")
    del doc["meshes"][0]["primitives"][0]["attributes"]["TANGENT"]
    folder = tmp_path / "stripped"
    folder.mkdir()
    shutil.copy(spot_normal / "lut.exr", folder / "lut.exr")
    (folder / "spot.glb").write_bytes(glb_bytes(doc, blobs[0]))
    shot, page = _screenshot(folder / "spot.glb", tmp_path, "--size", "320x160", "--layout", "figure1")
    assert page["normal_map"] == "16-bit PNG as 32-bit float, MikkTSpace tangents rebuilt"
    assert _compare(shot, _preview(spot_normal / "spot.glb", (320, 160))) >= COVERED_FRACTION


# --- the PNG decoder --------------------------------------------------------------------------------

def _png(samples: np.ndarray, filters: list[int]) -> bytes:
    """A PNG of (H, W, C) uint8/uint16 samples with the given filter per row (an independent encoder)."""
    h, w, c = samples.shape
    depth = 16 if samples.dtype == np.uint16 else 8
    raw = samples.astype(">u2" if depth == 16 else "u1").reshape(h, -1).view(np.uint8).astype(np.int64)
    bpp = c * depth // 8
    rows = []
    prev = np.zeros(raw.shape[1], np.int64)
    for y in range(h):
        x, f = raw[y], filters[y % len(filters)]
        left = np.concatenate([np.zeros(bpp, np.int64), x[:-bpp]])
        upleft = np.concatenate([np.zeros(bpp, np.int64), prev[:-bpp]])
        if f == 4:
            p = left + prev - upleft
            pa, pb, pc = np.abs(p - left), np.abs(p - prev), np.abs(p - upleft)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prev, upleft))
        else:
            pred = [np.zeros_like(x), left, prev, (left + prev) // 2][f]
        rows.append(bytes([f]) + ((x - pred) % 256).astype(np.uint8).tobytes())
        prev = x

    def chunk(kind, body):
        return len(body).to_bytes(4, "big") + kind + body + zlib.crc32(kind + body).to_bytes(4, "big")

    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    ihdr = w.to_bytes(4, "big") + h.to_bytes(4, "big") + bytes([depth, ctype, 0, 0, 0])
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"".join(rows)))
            + chunk(b"IEND", b""))


def test_the_javascript_png_decoder_reads_every_sample(node_tools, spot, tmp_path):
    """png16.js (what the browser runs) against the samples: the bake's own curvature PNG (compared
    with cdrf_bake.io.image_read.decode_png), and PNGs of every filter type, 8 and 16 bits, 1-4 channels."""
    from cdrf_bake.io.image_read import decode_png

    rng = np.random.default_rng(7)
    cases = {"bake": (spot / "curvature.png", decode_png((spot / "curvature.png").read_bytes()))}
    for c, dtype in ((4, np.uint16), (3, np.uint16), (1, np.uint8), (2, np.uint8), (4, np.uint8)):
        a = rng.integers(0, np.iinfo(dtype).max + 1, size=(9, 7, c)).astype(dtype)
        a[3:6] = a[2]  # repeated rows: the Up and Paeth predictors see equal neighbours
        f = tmp_path / f"c{c}_{np.dtype(dtype).itemsize * 8}.png"
        f.write_bytes(_png(a, [0, 1, 2, 3, 4]))
        cases[f.name] = (f, a)
    script = tmp_path / "decode.mjs"
    script.write_text(
        f"import {{ decodePng }} from {json.dumps(str(ROOT / 'cdrf_bake' / 'web' / 'png16.js'))};\n"
        "import { readFileSync } from 'fs';\n"
        "for (const f of process.argv.slice(2)) { const p = await decodePng(readFileSync(f));\n"
        "  console.log(JSON.stringify({ w: p.width, h: p.height, c: p.channels, d: p.depth, data: Array.from(p.data) })); }\n")
    p = subprocess.run(["node", str(script), *[str(f) for f, _ in cases.values()]], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    for (name, (_, want)), line in zip(cases.items(), p.stdout.splitlines()):
        got = json.loads(line)
        assert (got["h"], got["w"], got["c"]) == want.shape, name
        assert got["d"] == want.dtype.itemsize * 8, name
        assert np.array_equal(np.asarray(got["data"]).reshape(want.shape), want), name


def test_the_browser_curvature_is_finer_than_eight_bits(spot):
    """What the module uploads (offset + scale * p / 65535 in float32, p the samples png16.js reads
    exactly) against the EXR's half floats: within the PNG's quantisation (scale / 131070) plus the
    half float's own rounding.  A browser's 8-bit decode of the same PNG is off by ~100x that bound."""
    from cdrf_bake.io.exr import read_exr
    from cdrf_bake.io.image_read import decode_png

    params = _extras(spot / "spot.glb")
    png = decode_png((spot / "curvature.png").read_bytes()).astype(np.float32)
    exr = read_exr(spot / "curvature.exr")[0]
    inside = png[..., 3] == 65535
    for c, (scale, offset) in enumerate(params["png_decode"]):
        kappa = (np.float32(offset) + np.float32(scale / 65535) * png[..., c]).astype(np.float64)[inside]
        truth = exr["RGB"[c]].astype(np.float64)[inside]
        bound = scale / 131070 + np.abs(truth) * 2.0 ** -11 + 1e-6 * abs(offset)
        assert np.all(np.abs(kappa - truth) <= bound)
        eight = offset + scale * np.round(png[..., c][inside] / 257) / 255
        assert np.abs(eight - truth).max() > 100 * scale / 131070


# --- the served page ---------------------------------------------------------------------------------

def _page(url, *args) -> dict:
    p = subprocess.run(["node", str(ROOT / "scripts" / "browser_page.mjs"), url, "--wait-status", *args],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.splitlines()[-1])


@pytest.fixture
def served(spot):
    from cdrf_bake.render import view
    from cdrf_bake.render.preview import PreviewOptions

    asset = view.find_asset(spot)
    server = view.serve(asset, view.page_config(asset, PreviewOptions(), screenshot=False), 0)
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def test_the_viewer_page_tunes_sigma0_live(browser, node_tools, served, tmp_path):
    """The σ0 R slider moved to its top (x20) changes the render and the --sigma0 flag to copy."""
    from PIL import Image

    move = ("(() => { const s = document.querySelector('#sigmas input'); s.value = 1;"
            " s.dispatchEvent(new Event('input', { bubbles: true })); return s.value; })()")
    got = _page(served + "/", "--shot-before", tmp_path / "a.png", "--shot", tmp_path / "b.png", "--eval", move)
    assert got["errors"] == []
    assert got["status"] == "16-bit PNG as 32-bit float; LUT 512x128"
    assert got["flags"].startswith("--sigma0 800mm,25mm,15mm\n--light-dir=")
    a, b = (np.asarray(Image.open(tmp_path / f).convert("RGB")).astype(int) for f in ("a.png", "b.png"))
    assert (np.abs(a - b).max(-1) > 10).sum() > 500


def test_the_viewer_page_under_an_environment(browser, node_tools, spot, tmp_path):
    """view --env sky, interactive: the probe lights the asset, the map is the background (its corners
    are the sky's colour, black once the checkbox is off), the status and the flags name the environment,
    and the directional light starts off (no --light-dir)."""
    from PIL import Image

    from cdrf_bake.io.envmap import SKY_GROUND, load_env
    from cdrf_bake.render import view
    from cdrf_bake.render.preview import PreviewOptions, tonemap

    asset, env = view.find_asset(spot), load_env("sky")
    config = view.page_config(asset, PreviewOptions(env="sky"), screenshot=False, env=env)
    server = view.serve(asset, config, 0, env)
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/"
        off = ("(() => { const b = document.getElementById('background'); b.checked = false;"
               " b.dispatchEvent(new Event('input', { bubbles: true }));"
               " return document.getElementById('direct').checked; })()")
        got = _page(url, "--shot-before", tmp_path / "a.png", "--shot", tmp_path / "b.png", "--eval", off)
    finally:
        server.shutdown()
        server.server_close()
    assert got["errors"] == []
    assert got["status"] == "16-bit PNG as 32-bit float; LUT 512x128; env sky"
    assert got["flags"].endswith(" --env sky") and "--light-dir" not in got["flags"] and got["eval"] is False
    a, b = (np.asarray(Image.open(tmp_path / f).convert("RGB")).astype(int) for f in ("a.png", "b.png"))
    corner = (slice(440, 480), slice(0, 40))  # bottom left: below the horizon, the sky's uniform ground
    ground = tonemap(np.asarray([[SKY_GROUND]])).astype(int)[0, 0]
    assert np.abs(a[corner] - ground).max() <= WITHIN and b[corner].max() == 0
    assert (np.abs(a - b).max(-1) > 0).sum() > 0.5 * a.shape[0] * a.shape[1]


def test_the_minimal_example_page_loads(browser, node_tools, served):
    got = _page(served + "/web/example.html?asset=/asset/spot.glb")
    assert got["errors"] == []
    assert got["status"] == "CDRF: sigma0 40.0, 25.0, 15.0 mm; 16-bit PNG as 32-bit float; LUT 512x128"


def test_the_server_serves_only_its_folders(served, spot):
    def get(path):
        try:
            with urllib.request.urlopen(served + path) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, b""

    status, body = get("/config.json")
    config = json.loads(body)
    assert status == 200 and config["asset"] == "/asset/spot.glb" and config["lut"] == "/lut.exr"
    assert get("/lut.exr")[1] == (spot / "lut.exr").read_bytes()
    assert get("/three/build/three.module.js")[0] == 200 and get("/web/cdrf.js")[0] == 200
    assert get("/asset/spot.glb")[0] == 200
    for escape in ("/asset/../../etc/passwd", "/asset/%2e%2e/%2e%2e/etc/passwd", "/web/../render/view.py"):
        assert get(escape)[0] == 404


def test_the_snippet_module_is_generated_from_the_templates():
    from cdrf_bake.render.view import WEB_DIR, snippet_module

    assert (WEB_DIR / "cdrf_snippet.js").read_text() == snippet_module(), "run python scripts/web_snippet.py"


# --- bad input: one coded line -----------------------------------------------------------------------

def _coded(p, exit_code: int, code: str) -> None:
    assert_one_line_error(p, exit_code)
    assert f"error[{code}]" in p.stderr, p.stderr


def test_a_folder_that_is_not_a_bake_is_e107(tmp_path):
    _coded(run("view", tmp_path, "--screenshot", tmp_path / "a.png"), 2, "E107")
    (tmp_path / "mesh.obj").write_text("v 0 0 0\n")
    _coded(run("view", tmp_path / "mesh.obj"), 2, "E107")


def test_a_port_in_use_is_e302(spot):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        _coded(run("view", spot, "--port", str(s.getsockname()[1])), 4, "E302")


def test_no_chromium_is_e200(spot, tmp_path, monkeypatch):
    monkeypatch.setenv("CDRF_BAKE_CHROMIUM", str(tmp_path / "no-such-browser"))
    monkeypatch.setenv("PATH", str(tmp_path))
    _coded(run("view", spot, "--screenshot", tmp_path / "a.png"), 3, "E200")


def test_a_glb_of_another_tool_is_one_line(tmp_path):
    p = run("simplify", SPOT, "--target-faces", "500", "-o", tmp_path / "plain.glb")
    assert p.returncode == 0, p.stderr
    p = run("view", tmp_path / "plain.glb", "--screenshot", tmp_path / "a.png", "--size", "64x64")
    _coded(p, 2, "E100")
    assert "not written by cdrf-bake" in p.stderr


def test_a_page_error_is_e201(spot, tmp_path, monkeypatch):
    """A browser whose page reports an error (here a stand-in that posts what a page without WebGL2
    would): the CLI says so in one line and writes nothing."""
    import sys

    fake = tmp_path / "fake-browser"
    fake.write_text(f"#!{sys.executable}\nimport sys, urllib.request\n"
                    "urllib.request.urlopen(urllib.request.Request(sys.argv[-1] + 'error', data=b'WebGL2 is not "
                    "available', method='POST'))\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CDRF_BAKE_CHROMIUM", str(fake))
    p = run("view", spot, "--screenshot", tmp_path / "a.png", "--size", "64x64")
    _coded(p, 3, "E201")
    assert "WebGL2 is not available" in p.stderr and not (tmp_path / "a.png").exists()


def test_a_browser_that_exits_without_a_page_is_e201_at_once(spot, tmp_path, monkeypatch):
    fake = tmp_path / "broken-browser"
    fake.write_text("#!/bin/sh\necho 'cannot open display' >&2\nexit 3\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CDRF_BAKE_CHROMIUM", str(fake))
    p = run("view", spot, "--screenshot", tmp_path / "a.png", "--size", "64x64")
    _coded(p, 3, "E201")
    assert "exited with status 3" in p.stderr and "cannot open display" in p.stderr

"""``cdrf-bake view --env`` of a material model that is a sum of Gaussians (``bake --profile skin1``): cdrf.js shades
the THREE.LightProbe's ambient through the model, a(|kappa|) sum_k w_k E_cdrf(n, sigma_k |kappa|) per channel (the
snippet's cdrf_ambient_sh_profile over the CDRF_PROFILE_* / CDRF_ALBEDO_* constants ambient_profile.js builds from
extras.cdrf.profile), as ``cdrf-bake preview --env`` does; Burley's model through its marginal's six-Gaussian form.

Oracles: the preview's moderngl render of the same asset, camera and environment with the light off (checked
against the model in tests/test_ambient_profile.py), within the web tests' bound (covered pixels within 2/255 for
at least 99 %); the CPU's exact SH bands (cdrf_bake.model.ambient.shade_sh) at the preview's normals and
curvatures, through cdrf_bake.model.ambient_profile.ambient; for the JavaScript port of the constants, the Python
text they port (ambient_profile.const_block, analytic.literal), compared character for character in node.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest
import trimesh

from helpers import ROOT, need, run, srgb_to_linear

R = 0.005  # m: skin1's albedo factor at 1/R is 1.2-1.3, so the widths alone are a fifth too dark
SIZE = 128
SMALL = ("--units", "m", "--target-faces", "1500", "--texture-size", "128", "--formats", "glb", "--no-preview")
INTENSITY = 0.4  # the courtyard dimmed: no pixel of the model's ambient reaches 1 (none clips)
FLAGS = ("--size", f"{SIZE}x{SIZE}", "--layout", "cdrf", "--env", "courtyard", "--env-intensity", str(INTENSITY),
         "--no-env-background")
WITHIN, COVERED_FRACTION = 2, 0.99  # /255 per channel, tests/test_view.py's bound
MODULE = ROOT / "cdrf_bake" / "web" / "ambient_profile.js"


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The sphere of radius R baked with skin1: two Gaussians a channel and an albedo factor (the model of
    tests/test_ambient_profile.py's sphere)."""
    from cdrf_bake.render import view

    need(shutil.which("chromium") is not None or bool(os.environ.get("CDRF_BAKE_CHROMIUM")), "chromium")
    need((view.THREE_DIR / "build" / "three.module.js").is_file(), "three.js (scripts/vendor_three.py)")
    folder = tmp_path_factory.mktemp("vambprof")
    src = folder / "ball.ply"
    trimesh.creation.icosphere(4, radius=R).export(src)
    out = folder / "skin1"
    p = run("bake", src, "-o", out, *SMALL, "--profile", "skin1", "--outputs", "assets,lut")
    assert p.returncode == 0, p.stderr
    return out


def _shot(folder, tmp_path) -> tuple[np.ndarray, dict]:
    """(the page's sRGB pixels (SIZE, SIZE, 3) int, cdrf.js's info)."""
    from PIL import Image

    png = tmp_path / f"{folder.name}-view.png"
    p = run("view", folder, "--screenshot", png, "--json", *FLAGS)
    assert p.returncode == 0, p.stderr
    return np.asarray(Image.open(png).convert("RGB")).astype(int), json.loads(p.stdout)["page"]


def _preview(folder, tmp_path) -> tuple[np.ndarray, dict]:
    """(``cdrf-bake preview``'s sRGB pixels with the same flags, its stats' env)."""
    from PIL import Image

    png = tmp_path / f"{folder.name}-preview.png"
    p = run("preview", folder, "-o", png, "--json", *FLAGS)
    assert p.returncode == 0, p.stderr
    return np.asarray(Image.open(png).convert("RGB")).astype(int), json.loads(p.stdout)["env"]


def _agree(shot, ref) -> float:
    """The fraction of covered pixels (either image's) within WITHIN/255 in every channel."""
    covered = (shot.max(-1) > 0) | (ref.max(-1) > 0)
    assert covered.mean() > 0.3
    return float((np.abs(shot - ref).max(-1)[covered] <= WITHIN).mean())


def _cpu(folder, profile=None):
    """(the model's ambient, the widths' ambient) (SIZE, SIZE, 3) linear, over pi (albedo 1), 0 off the sphere: the
    exact SH bands at the preview's normals, sigma = sigma0_m |kappa| and env_sh, the model's as envlight.check
    takes it (ambient_profile.ambient with kappa = sigma / sigma0_m; of ``profile``, default the table's model),
    the widths' at sigma itself."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.model.ambient import shade_sh
    from cdrf_bake.model.ambient_profile import ambient
    from cdrf_bake.render import envlight
    from cdrf_bake.render.preview import PreviewOptions, render_asset

    asset, image, lut = load_asset(folder)
    opts = PreviewOptions(size=(SIZE, SIZE), layout="cdrf", env="courtyard", env_intensity=INTENSITY,
                          env_background=False)
    r = render_asset(asset, image, lut, opts, environment=envlight.load("courtyard"))
    mask = r.mask
    n = r.normal[mask].astype(np.float64)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    sigma = r.sigma[mask].astype(np.float64)
    kappa = sigma / np.asarray(asset.sigma0_m, dtype=np.float64)
    model, widths = np.zeros((SIZE, SIZE, 3)), np.zeros((SIZE, SIZE, 3))
    model[mask] = ambient(profile or lut.profile, kappa, lambda s: shade_sh(r.env_sh, n, s)) / np.pi
    widths[mask] = shade_sh(r.env_sh, n, sigma) / np.pi
    return model, widths


def test_the_page_shades_the_models_ambient_as_the_preview(baked, tmp_path):
    from scipy import ndimage

    from cdrf_bake.render.preview import tonemap

    shot, page = _shot(baked, tmp_path)
    assert page["ambient"] == "gaussians" and page["lut"].startswith("material table (skin1")
    ref, env = _preview(baked, tmp_path)
    assert env["model"] == "gaussians" and env["light"] is False
    assert _agree(shot, ref) >= COVERED_FRACTION
    model, widths = _cpu(baked)
    assert model.max() < 1.0  # nothing clips: the linear comparison below sees every pixel's value
    assert _agree(shot, tonemap(model).astype(int)) >= COVERED_FRACTION
    # the widths alone (what the page shaded before; measured 99.98 % against the CPU's widths) fail the bound:
    # at 1/R the model's ambient is 17-30 % brighter (measured: the page before matches 0 % of the pixels here)
    assert _agree(shot, tonemap(widths).astype(int)) < 0.05
    inside = ndimage.binary_erosion(model.max(-1) > 0, iterations=2) & (shot.max(-1) > 0)
    ratio = model[inside] / widths[inside]
    assert 1.18 < ratio.mean() < 1.3 and ratio.min() > 1.15
    page_linear = srgb_to_linear(shot[inside])
    off_model = np.abs(page_linear - model[inside]).mean()  # measured 1.25e-3, against 0.071 off the widths'
    assert off_model < 0.1 * np.abs(page_linear - widths[inside]).mean()


def test_burleys_model_shades_through_its_six_gaussians(baked, tmp_path):
    """The same GLB with a Burley model in extras.cdrf.profile (kind "burley"): the page shades the probe through
    its marginal's six-Gaussian form (model.burley.GAUSSIANS_PER_D at each channel's d), as the CPU's
    ambient_profile.ambient of that model at the same points does."""
    from cdrf_bake.io.gltf import glb_bytes
    from cdrf_bake.io.gltf_data import read_container
    from cdrf_bake.model.burley import BurleyProfile
    from cdrf_bake.render.preview import tonemap

    burley = BurleyProfile("b", (0.0012, 0.0005, 0.0003))
    doc, blobs = read_container(baked / "ball.glb")
    doc["materials"][0]["extras"]["cdrf"]["profile"] = burley.to_dict()
    folder = tmp_path / "burley"
    shutil.copytree(baked, folder)
    (folder / "ball.glb").write_bytes(glb_bytes(doc, blobs[0]))
    shot, page = _shot(folder, tmp_path)
    assert page["ambient"] == "gaussians" and page["lut"].startswith("material table (b) ")
    model, widths = _cpu(baked, burley)
    assert _agree(shot, tonemap(model).astype(int)) >= COVERED_FRACTION
    assert _agree(shot, tonemap(widths).astype(int)) < COVERED_FRACTION  # the widths alone: what it shaded before


def _node(script: str, *args) -> list:
    need(shutil.which("node") is not None, "node")
    p = subprocess.run(["node", "--input-type=module", "-e", f"import * as A from {json.dumps(str(MODULE))};\n{script}",
                        *map(str, args)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def test_the_javascript_constants_are_the_snippets():
    """ambient_profile.js's constBlock of a model's to_dict() is ambient_profile.const_block(model, "glsl"): the
    same slots (a channel's k-th Gaussian of non-zero weight in slot k), knots and float literals."""
    from cdrf_bake.model import ambient_profile as AP
    from cdrf_bake.model import materials
    from cdrf_bake.model.analytic import literal
    from cdrf_bake.model.burley import BurleyProfile
    from cdrf_bake.model.cdrf import DEON_SKIN, Profile

    # channels with 2, 1 and 4 Gaussians among 4 widths (one of them 0), albedo knots over 4 decades
    odd = Profile("odd", (0.0, 1e-5, 0.002, 3.3e9), ((0.0, 0.5, 0.5, 0.0), (1.0, 0.0, 0.0, 0.0), (0.25,) * 4), "t",
                  (0.0, 12.5, 1e5), ((1.0, 1.1, 0.9), (1.0, 1.0, 1.0), (0.5, 0.123456789012, 2.0)))
    models = [materials.get("skin1").profile(), DEON_SKIN, odd, BurleyProfile("b", (0.001, 0.0005, 0.0002))]
    got = _node("console.log(JSON.stringify(JSON.parse(process.argv[1]).map(A.constBlock)));",
                json.dumps([m.to_dict() for m in models]))
    assert got == [AP.const_block(m, "glsl") for m in models]
    assert "const int CDRF_PROFILE_K = 6;" in got[-1] and "const int CDRF_PROFILE_K = 4;" in got[2]  # Burley: six
    rng = np.random.default_rng(3)
    xs = [0.0, -0.0, 1.0, -2.5, 1e-4, 9.99999999e-5, 123456789.0, 1e9, 0.1 + 0.2, *rng.normal(size=40)
          * 10.0 ** rng.integers(-12, 12, size=40)]
    assert _node("console.log(JSON.stringify(JSON.parse(process.argv[1]).map(A.literal)));",
                 json.dumps(xs)) == [literal(x) for x in xs]


@pytest.mark.parametrize("bad, message", [
    ({"sigmas_m": [0.001, 0.002], "weights": [[1, 0], [0, 1]]}, "weights is not 3 rows"),
    ({"sigmas_m": [0.001], "weights": [[1, 0], [1], [1]]}, "weights[0] has 2 values, not 1"),
    ({"sigmas_m": [-0.001], "weights": [[1], [1], [1]]}, "a width < 0"),
    ({"sigmas_m": [0.001], "weights": [[1], [1], [1]], "albedo_kappa_per_m": [10, 5],
      "albedo": [[1, 1], [1, 1], [1, 1]]}, "ascending curvatures"),
])
def test_a_malformed_model_is_an_error(bad, message):
    got = _node("try { A.constBlock(JSON.parse(process.argv[1])); console.log('null'); } "
                "catch (e) { console.log(JSON.stringify(e.message)); }", json.dumps(bad))
    assert got is not None and message in got, got


def test_the_viewer_page_says_which_ambient_it_shades(baked):
    """view --env, interactive: the page loads the model's constants without an error and its status says so."""
    from cdrf_bake.io.envmap import load_env
    from cdrf_bake.render import view
    from cdrf_bake.render.preview import PreviewOptions

    need(shutil.which("node") is not None, "node")
    need((ROOT / ".tools" / "node_modules" / "playwright-core").is_dir(), "playwright-core in .tools/")
    asset, env = view.find_asset(baked), load_env("courtyard")
    server = view.serve(asset, view.page_config(asset, PreviewOptions(env="courtyard"), screenshot=False, env=env),
                        0, env)
    try:
        p = subprocess.run(["node", str(ROOT / "scripts" / "browser_page.mjs"),
                            f"http://127.0.0.1:{server.server_address[1]}/", "--wait-status"],
                           capture_output=True, text=True, timeout=120)
    finally:
        server.shutdown()
        server.server_close()
    assert p.returncode == 0, p.stderr[-2000:]
    got = json.loads(p.stdout.splitlines()[-1])
    assert got["errors"] == []
    assert got["status"].startswith("16-bit PNG as 32-bit float; material table (skin1")
    assert got["status"].endswith("; env courtyard (ambient through the model's Gaussians)"), got["status"]

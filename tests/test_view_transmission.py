"""``cdrf-bake view`` of a material model with a transmission term (``bake --profile skin1``): cdrf.js in headless
Chromium adds T = tau exp(-d / ell) max(-n.l, 0)^p to the table's f of the direct light, d the GLB's own thickness
map (the volume slot's 16-bit PNG x extras.cdrf.thickness.factor_m), as the preview does; without a thickness map
it shades the table alone and says so.

Oracles: the preview's moderngl render of the same asset, camera and light (itself checked against the model in
tests/test_preview_transmission.py), within the web tests' bound (covered pixels within 2/255 for at least 99 %);
and, on the sphere's dark side, the page's linear radiance minus the preview's table alone (the render without
the map) against ``model.transmission.evaluate(2R, cos theta)`` at the preview's n.l: the thickness of a sphere
of radius R is 2R everywhere, so T is known in closed form there."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import trimesh

import surfaces as S
from helpers import need, run, srgb_to_linear
from cdrf_bake.model import materials

R = 0.01  # m: skin1's spheres were 2.6-41 mm
SMALL = ("--units", "m", "--profile", "skin1", "--target-faces", "1500", "--texture-size", "128", "--formats", "glb",
         "--no-preview")
SIZE = 128
# towards the light, behind the sphere and to its right: 85 % of the visible disc faces away from it
LIGHT = (1.0, 0.0, -1.0)
WITHIN, COVERED_FRACTION = 2, 0.99  # /255 per channel, tests/test_view.py's bound
D_REL = 0.01  # the GLB's thickness map reads 2R within 1 % (asserted)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The sphere baked with skin1, with its thickness map and with --outputs leaving it out (W165; the second
    bake takes every stage but the export from the first's cache)."""
    from cdrf_bake.render import view

    need(shutil.which("chromium") is not None or bool(os.environ.get("CDRF_BAKE_CHROMIUM")), "chromium")
    need((view.THREE_DIR / "build" / "three.module.js").is_file(), "three.js (scripts/vendor_three.py)")
    v, f, *_ = S.sphere(r=R, faces=3000)
    folder = tmp_path_factory.mktemp("vtrans")
    path = folder / "ball.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    out, bare = folder / "out", folder / "bare"
    cache = ("--cache-dir", folder / "cache")
    p = run("bake", path, "-o", out, *SMALL, *cache, "--outputs", "assets,lut,shaders,thickness")
    assert p.returncode == 0, p.stderr
    p = run("bake", path, "-o", bare, *SMALL, *cache, "--outputs", "assets,lut,shaders")
    assert p.returncode == 0 and "W165" in p.stderr, p.stderr
    return out, bare


def _shot(folder, tmp_path, *flags):
    """(the page's sRGB pixels (SIZE, SIZE, 3) int, the command's output)."""
    from PIL import Image

    png = tmp_path / f"{folder.name}.png"
    p = run("view", folder, "--screenshot", png, "--size", f"{SIZE}x{SIZE}", "--layout", "cdrf",
            f"--light-dir={','.join(map(str, LIGHT))}", *flags)
    assert p.returncode == 0, p.stderr
    return np.asarray(Image.open(png).convert("RGB")).astype(int), p.stdout


def _preview(folder, thickness=True):
    """The preview's render of ``folder`` (its thickness map as ``cdrf-bake preview`` reads it, or none)."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import PreviewOptions, render_asset
    from cdrf_bake.render.preview_thickness import load_thickness

    asset, image, lut = load_asset(folder)
    t = load_thickness(folder, asset)[0] if thickness else None
    return render_asset(asset, image, lut, PreviewOptions(size=(SIZE, SIZE), layout="cdrf", light_dir=LIGHT),
                        thickness=t)


def _agree(shot, ref) -> float:
    """The fraction of covered pixels (either image's) within WITHIN/255 in every channel."""
    covered = (shot.max(-1) > 0) | (ref.max(-1) > 0)
    assert covered.mean() > 0.3
    return float((np.abs(shot - ref).max(-1)[covered] <= WITHIN).mean())


def test_the_page_adds_the_transmission_as_the_preview(baked, tmp_path):
    from scipy import ndimage

    from cdrf_bake.io.gltf_read import embedded_thickness
    from cdrf_bake.render.preview import tonemap

    out, _ = baked
    model = materials.get("skin1").profile()
    shot, text = _shot(out, tmp_path, "--json")
    page = json.loads(text)["page"]
    assert page["lut"].startswith("material table (skin1")
    assert page["transmission"] == {"shaded": True, "note": "the direct light shades f_table + T(thickness, n.l)",
                                    "thickness": "16-bit PNG as 32-bit float"}
    full = _preview(out)
    assert full.stats["transmission"]["shaded"]
    agree = _agree(shot, tonemap(full.image).astype(int))
    assert agree >= COVERED_FRACTION
    # the map the page reads (the GLB's) is 2R: the bound below assumes it
    d = embedded_thickness(out / "ball.glb")
    assert np.abs(d[d > 0] / (2 * R) - 1).max() < D_REL and (d > 0).mean() > 0.3
    # the dark side, off the silhouette (where one rasterizer covers a pixel and the other not)
    ndl = full.n_dot_l.astype(np.float64)
    inside = ndimage.binary_erosion(full.mask, iterations=2) & (shot.max(-1) > 0)
    dark = inside & (ndl < -0.1)
    assert dark.sum() > 0.7 * full.mask.sum()
    term = srgb_to_linear(shot)[dark] - _preview(out, thickness=False).image[dark].astype(np.float64)
    truth = model.transmission.evaluate(2 * R, ndl[dark])
    # tolerance: one sRGB code at the page's value (its 8 bits and sRGB encode) + d within D_REL of 2R through
    # exp(-d / ell)
    code = shot[dark]
    lin = srgb_to_linear(code)
    step = np.maximum(srgb_to_linear(np.minimum(code + 1, 255)) - lin, lin - srgb_to_linear(np.maximum(code - 1, 0)))
    bound = step + truth * (np.exp(D_REL * 2 * R / np.asarray(model.transmission.ell_m)) - 1)
    assert (np.abs(term - truth) <= bound).all()
    # and T is there: red's T exceeds the bound on most of the dark side (a page without T fails there)
    seen = truth[:, 0] > bound[:, 0]
    assert seen.mean() > 0.5 and (term[seen, 0] > 0.5 * truth[seen, 0]).all()
    assert truth[:, 0].max() > 0.015  # tau exp(-2R / ell) at the antipode of the light


def test_without_a_thickness_map_the_page_shades_the_table_and_says_so(baked, tmp_path):
    from cdrf_bake.render.preview import tonemap

    _, bare = baked
    shot, text = _shot(bare, tmp_path)
    # the page's info.transmission.note, as `cdrf-bake preview` has its own
    assert "\ntransmission: the material model has a transmission term but the asset has no thickness map (bake " \
        "with --outputs ...,thickness): the table alone is shaded" in text, text
    alone = _preview(bare)
    assert alone.stats["transmission"]["shaded"] is False
    agree = _agree(shot, tonemap(alone.image).astype(int))
    assert agree >= COVERED_FRACTION

"""`cdrf-bake view` of a material model's bake (cdrf_bake/web/cdrf.js in three.js on headless Chromium) against
the preview's moderngl render of the same asset and camera (itself checked against the model in
test_profile_bake): the page reads the material table as the snippet's cdrf_eval_profile_rgb does.
The bound is the web tests' (tests/test_view.py): covered pixels within 2/255 for at least 99 %."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from helpers import SPOT, need, run
from cdrf_bake.model.cdrf import Profile

WITHIN = 2  # /255, per channel
COVERED_FRACTION = 0.99
# Spot is about a metre: a two-Gaussian model at its scale, red blurred far more than blue
MODEL = Profile("wide-two", (0.02, 0.08), ((0.3, 0.7), (0.6, 0.4), (0.95, 0.05)), "test")


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    from cdrf_bake.render import view

    need(shutil.which("chromium") is not None or bool(os.environ.get("CDRF_BAKE_CHROMIUM")), "chromium")
    need((view.THREE_DIR / "build" / "three.module.js").is_file(), "three.js (scripts/vendor_three.py)")
    folder = tmp_path_factory.mktemp("spot_profile")
    fit = folder / "fit.json"
    fit.write_text(json.dumps({"profiles": {"two": MODEL.to_dict()}, "best": "two"}))
    out = folder / "out"
    p = run("bake", SPOT, "-o", out, "--profile", str(fit), "--target-faces", "2000", "--texture-size", "256",
            "--formats", "glb", "--no-preview")
    assert p.returncode == 0, p.stderr
    return out


def test_the_page_renders_the_material_table_as_the_preview(baked, tmp_path):
    from PIL import Image

    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import PreviewOptions, render_asset, tonemap

    shot_path = tmp_path / "shot.png"
    p = run("view", baked, "--screenshot", shot_path, "--json", "--size", "320x160", "--layout", "figure1")
    assert p.returncode == 0, p.stderr
    page = json.loads(p.stdout)["page"]
    assert page["lut"].startswith("material table (wide-two) ")
    shot = np.asarray(Image.open(shot_path).convert("RGB"))
    asset, image, lut = load_asset(baked / "spot.glb")
    assert lut.v_axis == "curvature" and asset.profile["name"] == "wide-two"
    ref = tonemap(render_asset(asset, image, lut, PreviewOptions(size=(320, 160))).image)
    covered = (shot.max(-1) > 0) | (ref.max(-1) > 0)
    assert covered.sum() > 0.1 * covered.size
    diff = np.abs(shot.astype(int) - ref.astype(int)).max(-1)
    assert (diff[covered] <= WITHIN).mean() >= COVERED_FRACTION
    # the model shows: red spreads into the shadow further than blue on the CDRF half
    cdrf = shot[:, 160:].astype(int)
    assert (cdrf[..., 0] - cdrf[..., 2]).max() > 20

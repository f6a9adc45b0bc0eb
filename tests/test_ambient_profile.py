"""Ambient light of a material model (cdrf_bake.model.ambient_profile): its Gaussians' ambient, weighted, times its
albedo factor -- in Python, in the snippet (cdrf_ambient_sh_profile, compiled in GLSL and HLSL by
test_profile_shaders) and in the preview under an environment.

Oracles: the environment integrated brute force over every pixel against the model's own closed form
(Profile.reflectance: the table's function, no decomposition into Gaussians); the exact SH bands (model.ambient
.shade_sh) for the GPU; a sphere of radius R, whose every texel has curvature 1/R.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from cdrf_bake.model import ambient_profile as AP
from cdrf_bake.model import materials
from cdrf_bake.model.ambient_reference import _pixels, convolve
from cdrf_bake.model.burley import BurleyProfile
from cdrf_bake.model.cdrf import DEON_SKIN
from helpers import run

R = 0.005  # m: skin1's albedo factor at 1/R is 1.2-1.3, so an ambient without it is off by a fifth


@pytest.fixture(scope="module")
def courtyard():
    from cdrf_bake.studies.ambient import environment

    return environment("courtyard", 32)


@pytest.mark.parametrize("model", [materials.get("skin1").profile(), DEON_SKIN], ids=["skin1", "deon"])
def test_the_mixture_is_the_models_own_kernel_over_the_environment(courtyard, model):
    rng = np.random.default_rng(0)
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    kappa = np.full((40, 3), 1 / R)
    ours = AP.ambient(model, kappa, lambda s: np.stack([convolve(courtyard, n[i:i + 1], s[i])[0]
                                                         for i in range(len(n))]))
    dirs, light, nn = _pixels(courtyard, n)
    theta = np.arccos(np.clip(nn @ dirs.T, -1.0, 1.0))              # (N, P)
    f = model.reflectance(theta, 1 / R)                              # (N, P, 3): the table's closed form
    brute = np.einsum("npc,pc->nc", f, light)
    np.testing.assert_allclose(ours, brute, rtol=2e-4, atol=1e-6)
    # the widths alone (what the ambient was before): a fifth too dark for skin1, whose albedo factor is > 1
    widths = convolve(courtyard, n, np.asarray(model.sigma0_m) / R)
    if model.albedo_kappa:
        assert np.mean(widths / brute) < 0.85


def test_constants_and_what_has_none():
    mix = AP.mixture(DEON_SKIN)
    assert len(mix[0]) == 6 and mix[2].tolist() == [0.0] and mix[3].tolist() == [[1.0, 1.0, 1.0]]
    # green and blue have 5 and 3 Gaussians of non-zero weight: their last slots are empty
    assert (mix[1][:, 1] != 0).sum() == 5 and mix[1][3:, 2].tolist() == [0.0] * 3
    assert mix[0][3:, 2].tolist() == [0.0] * 3
    skin = materials.get("skin1").profile()
    block = AP.const_block(skin, "glsl")
    knots = len(skin.albedo_kappa)
    assert knots >= 5 and "const int CDRF_PROFILE_K = 2;" in block and f"vec3[{knots}](" in block  # 2 a channel
    assert f"static const float3 CDRF_ALBEDO[{knots}] = {{float3(" in AP.const_block(skin, "hlsl")
    burley = BurleyProfile("b", (0.001, 0.0005, 0.0002))
    assert AP.mixture(burley) is None and AP.const_block(burley, "glsl") is None
    # without a mixture, the widths: the one-Gaussian ambient at sigma0_m |kappa|
    got = AP.ambient(burley, np.full((1, 3), 100.0), lambda s: s)
    np.testing.assert_allclose(got[0], np.asarray(burley.sigma0_m) * 100.0)


@pytest.fixture(scope="module")
def sphere_bake(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ambprof")
    src = folder / "ball.ply"
    trimesh.creation.icosphere(4, radius=R).export(src)
    out = folder / "out"
    p = run("bake", src, "-o", out, "--units", "m", "--profile", "skin1", "--target-faces", "1500",
            "--texture-size", "128", "--formats", "glb", "--no-preview", "--no-cache")
    assert p.returncode == 0, p.stderr
    fit = json.loads((out / "manifest.json").read_text())["options"]["profile"]["fit"]  # the model's own error
    assert fit["rms"] == materials.get("skin1").fitted["models_rms"][fit["model"]] and "model  " in p.stdout
    return out


@pytest.mark.parametrize("bands", [2, 3])
def test_preview_shades_the_models_ambient(sphere_bake, bands):
    """The GPU (the snippet's cdrf_ambient_sh_profile at L2, its sum at L3) against the exact SH bands of each
    Gaussian, weighted, times the albedo factor; and the report says which ambient it shaded."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render import envlight
    from cdrf_bake.render.preview import PreviewOptions, render_asset

    asset, image, lut = load_asset(sphere_bake)
    env = envlight.load("courtyard")
    r = render_asset(asset, image, lut, PreviewOptions(size=(96, 96), layout="cdrf", env="courtyard",
                                                       env_bands=bands).validate(), environment=env)
    assert r.stats["env"]["model"] == "gaussians"
    c = envlight.check(r, env.image, samples=64, model=envlight.mixture(lut), sigma0_m=asset.sigma0_m)
    assert c["shade_sh_max"] <= 2e-4, c   # the fitted bands' error (measured 4.4e-5 at L2, 6.6e-5 at L3)
    assert c["brute_force_rms"] <= 0.025, c  # the SH truncation, as for one Gaussian (test_preview_env)
    # the model's ambient, not the widths': at 1/R skin1 is 20-30 % brighter than its widths' ambient
    from cdrf_bake.model.ambient import shade_sh

    mask = r.mask
    nrm = r.normal[mask].astype(np.float64)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    widths = shade_sh(r.env_sh, nrm, r.sigma[mask].astype(np.float64)) / np.pi
    assert np.mean(r.image[mask] / widths) > 1.15


def test_the_tradeoffs_ambient_rows_shade_through_the_model(courtyard):
    """studies.ambient.surface_table with a model (the tradeoff's ambient knob on a --profile reference): the truth
    is the model's integral and the CDRF methods shade through it, so they stay within their own error (the
    prefiltered chain ~1 %, L3 SH its truncation), while the widths alone miss by a fifth."""
    from cdrf_bake.studies.ambient import fibonacci_sphere, surface_table

    model = materials.get("skin1").profile()
    n = fibonacci_sphere(200)
    kappa = np.full((200, 3), 1 / R)
    sigma = np.asarray(model.sigma0_m) * kappa
    got = surface_table(courtyard, n, sigma, methods=("cdrf_env", "cdrf_sh3", "lambert"), model=model, kappa=kappa)
    widths = surface_table(courtyard, n, sigma, methods=("cdrf_env",))  # its own truth: the widths'
    assert got["cdrf_env"]["rms"] <= 0.02 and widths["cdrf_env"]["rms"] <= 0.02, (got, widths)
    assert got["cdrf_sh3"]["rms"] <= 0.05 and got["lambert"]["rms"] > got["cdrf_sh3"]["rms"]
    from cdrf_bake.model import sh
    from cdrf_bake.model.ambient_reference import convolve_per_point
    from cdrf_bake.studies.ambient import errors, shade

    truth = AP.ambient(model, kappa, lambda s: convolve_per_point(courtyard, n, s))
    env_widths = shade("cdrf_env", courtyard, sh.project_equirect(courtyard, 3), n, sigma)
    assert errors(env_widths, truth)["rms"] > 0.15  # what the rows measured before: the widths against the model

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
    sig, w, _, _ = AP.mixture(burley)  # its marginal's six Gaussians at each channel's d
    assert sig.shape == w.shape == (6, 3) and np.allclose(w.sum(axis=0), 1.0) and np.allclose(sig[:, 0] / sig[:, 1], 2)
    assert "const int CDRF_PROFILE_K = 6;" in AP.const_block(burley, "glsl")

    class Widths:  # a model with neither form: the widths, the one-Gaussian ambient at sigma0_m |kappa|
        sigma0_m = (0.001, 0.002, 0.003)
    assert AP.mixture(Widths()) is None and AP.const_block(Widths(), "glsl") is None
    got = AP.ambient(Widths(), np.full((1, 3), 100.0), lambda s: s)
    np.testing.assert_allclose(got[0], np.asarray(Widths.sigma0_m) * 100.0)


def test_burleys_six_gaussians_are_its_table_and_its_ambient(courtyard):
    """The six-Gaussian form against Burley's exact f (model.burley.reflectance_scaled, itself within 2e-11 of
    quadrature of R: test_burley) over theta and b = |kappa| d <= 3, and its ambient against the exact kernel
    over every pixel of the map (HDRP's default skin, r = 2 and 5 mm): the widths alone miss by up to a fifth."""
    from cdrf_bake.model.burley import GAUSSIANS_PER_D, reflectance_scaled
    from cdrf_bake.model.cdrf import reflectance

    theta = np.linspace(0.0, np.pi, 73)[:, None]
    b = np.geomspace(1e-3, 3.0, 50)[None, :]
    six = sum(w * reflectance(theta, c * b) for c, w in GAUSSIANS_PER_D)
    assert np.abs(six - reflectance_scaled(theta, b)).max() <= 2.5e-4
    model = BurleyProfile("hdrp-skin", (0.000757, 0.000325, 0.000202))
    n = np.random.default_rng(4).normal(size=(12, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    env = courtyard[::2, ::2]  # 16 x 32 pixels: Burley's exact f at every (normal, pixel) is ~20 us a point
    dirs, light, nn = _pixels(env, n)
    theta_p = np.arccos(np.clip(nn @ dirs.T, -1.0, 1.0))
    for r in (0.002, 0.005):
        kappa = np.full((12, 3), 1 / r)
        brute = np.einsum("npc,pc->nc", model.reflectance(theta_p, 1 / r), light)
        ours = AP.ambient(model, kappa, lambda s: np.stack([convolve(env, n[i:i + 1], s[i])[0]
                                                             for i in range(len(n))]))
        np.testing.assert_allclose(ours, brute, rtol=1e-3)
    widths = convolve(env, n, np.asarray(model.sigma0_m) / 0.002)
    assert np.abs(widths / np.einsum("npc,pc->nc", model.reflectance(theta_p, 500.0), light) - 1).max() > 0.1


@pytest.fixture(scope="module")
def sphere_bake(tmp_path_factory):
    """A 5 mm sphere baked --profile skin1; its manifest and summary carry the model's own error."""
    folder = tmp_path_factory.mktemp("ambprof")
    src = folder / "ball.ply"
    trimesh.creation.icosphere(4, radius=R).export(src)
    out = folder / "skin1"
    p = run("bake", src, "-o", out, "--units", "m", "--profile", "skin1", "--target-faces", "1500",
            "--texture-size", "128", "--formats", "glb", "--no-preview", "--no-cache")
    assert p.returncode == 0, p.stderr
    fit = json.loads((out / "manifest.json").read_text())["options"]["profile"]["fit"]  # its own error
    assert fit["rms"] == materials.get("skin1").fitted["models_rms"][fit["model"]]
    assert f"\n  model          {fit['model']}: RMS " in p.stdout
    return {"skin1": out}


@pytest.mark.parametrize("bands,name", [(2, "skin1"), (3, "skin1"), (2, "burley")])
def test_preview_shades_the_models_ambient(sphere_bake, bands, name):
    """The GPU (the snippet's cdrf_ambient_sh_profile at L2, its sum at L3) against the exact SH bands of each
    Gaussian, weighted, times the albedo factor; and the report says which ambient it shaded."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render import envlight
    from cdrf_bake.render.preview import PreviewOptions, render_asset

    asset, image, lut = load_asset(sphere_bake["skin1"])
    if name == "burley":  # the same table, the ambient of HDRP's default skin: its six Gaussians' constants
        from dataclasses import replace

        lut = replace(lut, profile=BurleyProfile("hdrp-skin", (0.000757, 0.000325, 0.000202)))
    env = envlight.load("courtyard")
    r = render_asset(asset, image, lut, PreviewOptions(size=(96, 96), layout="cdrf", env="courtyard",
                                                       env_bands=bands).validate(), environment=env)
    assert r.stats["env"]["model"] == "gaussians"
    c = envlight.check(r, env.image, samples=64, model=envlight.mixture(lut), sigma0_m=asset.sigma0_m)
    assert c["shade_sh_max"] <= 2e-4, c   # the fitted bands' error (measured 4.4e-5 at L2, 6.6e-5 at L3)
    # the SH truncation, as for one Gaussian (test_preview_env); Burley's K0 peak keeps more of the map's higher bands
    # than L2 holds (measured 0.027 against skin1's 0.012)
    assert c["brute_force_rms"] <= (0.03 if name == "burley" else 0.02), c
    # the model's ambient, not the widths': at 1/R skin1 is 20-30 % brighter than its widths' ambient
    from cdrf_bake.model.ambient import shade_sh

    mask = r.mask
    nrm = r.normal[mask].astype(np.float64)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    widths = shade_sh(r.env_sh, nrm, r.sigma[mask].astype(np.float64)) / np.pi
    if name == "skin1":  # its albedo factor: the widths' ambient is a fifth too dark
        assert np.mean(r.image[mask] / widths) > 1.15
    else:  # Burley at r = 5 mm: the widths are off by up to 5 % (docs/ambient.md), the six Gaussians by < 1e-3
        assert np.abs(r.image[mask] / widths - 1).max() > 0.02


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

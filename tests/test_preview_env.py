"""The preview under environment light (``preview --env``, cdrf_bake.render.preview + render.envlight)
against CPU oracles that never read the renderer's numbers, only the normals and sigma it shaded with.

Fixture: the analytic UV sphere of tests/uvsphere.py (r = 4 mm, curvature 1/r, sigma = 0.5, 0.25,
0.125 rad in R, G, B), seen along -z.  Oracles:

* ``ambient.shade_sh`` (exact A_l(sigma), cdrf_bake.model.ambient) on the SH the shader got, at the
  GPU's normals and sigma: the shader's math.  The GPU differs by the snippet's fitted A_l (stated
  error ambient_fit.MAX_ERROR per band) and float32; against the fit run in float32 on the CPU
  (ambient_fit.ambient_sh) only by GPU rounding.
* ``ambient_reference.convolve``: the CDRF kernel summed over every texel of the map, no SH.  On a
  band-limited environment (exactly L2) it must agree to quadrature + fit error; on the real
  courtyard it differs by the SH truncation, which is measured and bounded here.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.io.envmap import Environment, load_env
from cdrf_bake.io.exr import write_exr
from cdrf_bake.model import ambient_fit, sh
from cdrf_bake.model.ambient import shade_sh
from cdrf_bake.model.ambient_reference import convolve, convolve_per_point, downsample
from cdrf_bake.render import envlight, preview
from helpers import SPOT, SPOT_SMALL, assert_one_line_error, run
from uvsphere import R, SIGMA0, constant_texture, sphere_asset

PANEL = 128
SIGMA = np.array(SIGMA0) / R


@pytest.fixture(scope="module")
def sphere():
    return sphere_asset()


@pytest.fixture(scope="module")
def courtyard():
    return load_env("courtyard")


def render(asset, env=None, shader="analytic", lut=None, **kw) -> preview.PreviewRender:
    base = dict(view_dir=(0.0, 0.0, -1.0), size=(2 * PANEL, PANEL))
    base.update(kw)
    return preview.render_asset(asset, constant_texture(1 / R), lut, preview.PreviewOptions(**base),
                                shader=shader, environment=env)


def shaded(r):
    """(normals (N, 3) float64 unit, sigma (N, 3), lambert (N, 3), cdrf (N, 3)) of the covered pixels."""
    m = r.mask[:, :PANEL]
    n = r.normal[m].astype(np.float64)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, r.sigma[m].astype(np.float64), r.image[:, :PANEL][m], r.image[:, PANEL:][m]


def fit_bound(coeffs, normals) -> np.ndarray:
    """Per pixel: sum_l MAX_ERROR_l sum_m |L_lm Y_lm(n)| / pi, the fitted A_l's worst effect on the shade."""
    k = coeffs.shape[0]
    l_max = int(round(np.sqrt(k))) - 1
    err = np.asarray(ambient_fit.MAX_ERROR["line"])[sh.band_of(l_max)]
    return np.abs(sh.basis(normals, l_max)) @ (np.abs(coeffs) * err[:, None]) / np.pi


# --- the shader's math -------------------------------------------------------------------------

@pytest.mark.parametrize("bands", [1, 2, 3])
def test_gpu_ambient_is_shade_sh_at_its_normals_and_sigma(sphere, courtyard, bands):
    r = render(sphere, courtyard, env_bands=bands)
    assert r.env_sh.shape == (sh.count(bands), 3) and r.stats["env"]["light"] is False
    assert np.allclose(r.env_sh, sh.project_equirect(courtyard.image, bands))  # Y-up: map and world axes agree
    n, sigma, lam, cdrf = shaded(r)
    assert len(n) > 8000 and np.allclose(sigma, SIGMA, rtol=1e-6)
    exact = shade_sh(r.env_sh, n, sigma) / np.pi
    scale = np.abs(exact).max()
    # the snippet's fitted A_l: within its stated error of the exact model (measured 4.8e-5 max at L2)
    assert np.all(np.abs(cdrf - exact) <= fit_bound(r.env_sh, n) + 2e-6 * scale)
    # the fit as the CPU runs it in float32: only GPU rounding left (measured 3.6e-7, the range 1.95)
    cpu = ambient_fit.ambient_sh(r.env_sh, n, sigma, "line", np.float32) / np.pi
    assert np.abs(cdrf - cpu).max() <= 1e-5 * scale
    # Lambert-ambient: the same function at sigma = 0, where A_l are exact (pi, 2 pi / 3, pi / 4, 0)
    assert np.abs(lam - shade_sh(r.env_sh, n, 0.0) / np.pi).max() <= 2e-6 * scale
    # and the curvature shows: CDRF and Lambert differ by far more than the tolerances (measured 0.16 at L1, 0.30 at L2)
    assert np.abs(cdrf - lam).max() > 50 * (fit_bound(r.env_sh, n).max() + 1e-5 * scale)


def test_the_preview_calls_the_snippets_function():
    from cdrf_bake.core.files import shader_source
    from cdrf_bake.model.shaders import ShaderOptions, generate

    frag = shader_source("asset.frag")
    assert "#define ENV_SHADE cdrf_ambient_sh\n" in frag and "ENV_SHADE cdrf_ambient_sh1" in frag
    assert "vec3 cdrf_ambient_sh(" not in frag  # no private copy: the generated snippet defines it
    assert "vec3 cdrf_ambient_sh(vec3 sh[9], vec3 n, vec3 sigma)" in generate(ShaderOptions("glsl"))


def test_lut_variant_shades_the_same_ambient(sphere, courtyard):
    from cdrf_bake.model.lut import LutOptions, bake_generic

    lut = bake_generic(LutOptions(width=64, height=32, sigma_max=0.6, precision="half"))
    a = render(sphere, courtyard, shader="lut", lut=lut)
    b = render(sphere, courtyard)
    assert np.array_equal(a.mask, b.mask) and np.abs(a.image - b.image).max() <= 1e-6


# --- against the brute-force quadrature --------------------------------------------------------

def l2_sky(h=64) -> np.ndarray:
    """A positive environment exactly in bands 0..2: 1 + 0.5 y + 0.3 x + 0.4 x z - 0.2 (x^2 - y^2), scaled per
    channel."""
    d, _ = sh.equirect_directions(h, 2 * h)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    f = 1 + 0.5 * y + 0.3 * x + 0.4 * x * z - 0.2 * (x * x - y * y)
    assert f.min() > 0
    return (f[..., None] * np.array([1.0, 0.8, 0.6])).astype(np.float32)


def test_band_limited_environment_matches_brute_force(sphere):
    """Where L2 SH are exact, the GPU equals the kernel integrated over every texel (no SH at all);
    with L1 it does not: the check sees a missing band."""
    env = Environment(l2_sky(), "l2")
    r2, r1 = render(sphere, env), render(sphere, env, env_bands=1)
    n, sigma, lam, cdrf = shaded(r2)
    pick = np.random.default_rng(0).choice(len(n), 300, replace=False)
    ref = convolve(env.image, n[pick], SIGMA) / np.pi
    ref0 = convolve(env.image, n[pick], 0.0) / np.pi
    err, err0 = np.abs(cdrf[pick] - ref).max(), np.abs(lam[pick] - ref0).max()
    # measured 2.7e-5 (CDRF), 1.6e-4 (Lambert: the quadrature across its terminator)
    assert err <= 1e-3 and err0 <= 1e-3, (err, err0)
    off = np.abs(shaded(r1)[3][pick] - ref).max()
    assert off > 20 * err, off  # L1 drops the band-2 light: measured 0.05


def test_courtyard_against_brute_force_is_the_sh_truncation(sphere, courtyard):
    """A real HDR: the L2 CDRF differs from the full integral by what L2 cannot hold (measured on
    300 pixels, map reduced to 64 x 128: max 0.064, RMS 0.018 at mean shade 0.71), yet it is far
    closer to the CDRF's integral than Lambert-ambient is (RMS 0.018 against 0.085)."""
    r = render(sphere, courtyard)
    n, sigma, lam, cdrf = shaded(r)
    pick = np.random.default_rng(1).choice(len(n), 300, replace=False)
    img = downsample(courtyard.image, 2)
    ref = convolve(img, n[pick], SIGMA) / np.pi
    diff = cdrf[pick] - ref
    rms = np.sqrt(np.mean(diff ** 2))
    assert np.abs(diff).max() <= 0.08 and rms <= 0.025, (np.abs(diff).max(), rms)
    # most of it is truncation, not the shader: shade_sh with the exact A_l is as far
    exact = shade_sh(r.env_sh, n[pick], sigma[pick]) / np.pi
    assert abs(np.sqrt(np.mean((exact - ref) ** 2)) - rms) <= 0.1 * rms
    lambert_rms = np.sqrt(np.mean((lam[pick] - ref) ** 2))
    assert lambert_rms > 3 * rms, (lambert_rms, rms)


def test_check_report_and_its_integral(sphere, courtyard):
    """``preview --check`` (envlight.check): its per-pixel-sigma integral (convolve_per_point) is
    ambient_reference.convolve's (which takes one sigma per channel) where sigma is constant, and its
    report says what the tests above measure."""
    img = downsample(courtyard.image, 2)
    n = np.random.default_rng(2).normal(size=(20, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    ours = convolve_per_point(img, n, np.broadcast_to(SIGMA, (20, 3)))
    assert np.abs(ours - convolve(img, n, SIGMA)).max() <= 1e-4 * np.abs(ours).max()  # convolve's table: 5e-5
    r = render(sphere, courtyard)
    c = envlight.check(r, courtyard.image, samples=64)
    assert c["samples"] == 64 and c["map"] == [128, 64] and c["pixels"] == int(r.mask[:, PANEL:].sum())
    assert c["shade_sh_max"] <= 1e-4  # measured 4.8e-5
    assert 0.005 <= c["brute_force_rms"] <= 0.025 and c["brute_force_max"] <= 0.08  # the SH truncation
    assert c["lambert_rms"] > 3 * c["brute_force_rms"]
    # a Z-up asset and a turned map: the check places the map as the shader's SH did (measured RMS 0.017;
    # placed Y-up instead: 0.86, unrotated: 0.59)
    from dataclasses import replace

    z = envlight.check(render(replace(sphere, up_axis="Z"), courtyard, view_dir=(0.0, 1.0, 0.0), env_rotate=70.0),
                       courtyard.image, samples=32)
    assert z["shade_sh_max"] <= 1e-4 and z["brute_force_rms"] <= 0.03, z
    with pytest.raises(ValueError, match="without the directional light"):
        envlight.check(render(sphere, courtyard, light_dir=(1.0, 0.0, 0.0)), courtyard.image)


# --- the light, the frame, the background ------------------------------------------------------

def test_directional_light_adds_only_when_given(sphere, courtyard):
    light = (1.0, 0.2, 0.3)
    both = render(sphere, courtyard, light_dir=light)
    ambient = render(sphere, courtyard, env_background=False)
    direct = render(sphere, light_dir=light)
    assert both.stats["env"]["light"] is True and ambient.stats["env"]["light"] is False
    m = both.mask
    assert np.abs(both.image[m] - (ambient.image[m] + direct.image[m])).max() <= 1e-5
    assert np.all(ambient.image[~ambient.mask] == 0)  # --no-env-background
    assert "env" not in direct.stats and direct.env_sh is None


def test_rotation_and_z_up_frame(courtyard):
    img = courtyard.image
    h, w, _ = img.shape
    y_up = envlight.project(img, envlight.frame("Y"), 2)
    # +90 degrees: what was at longitude phi is at phi + 90, i.e. the map rolled a quarter turn right
    turned = envlight.project(img, envlight.frame("Y", 90.0), 2)
    assert np.allclose(turned, sh.project_equirect(np.roll(img, w // 4, axis=1), 2), atol=1e-9)
    assert not np.allclose(turned, y_up, atol=1e-2)
    # Z-up: the map's up is world +Z and its front (+Z) world -Y; band 1 is (y, z, x)
    z_up = envlight.project(img, envlight.frame("Z"), 2)
    assert np.allclose(z_up[0], y_up[0]) and np.allclose(z_up[3], y_up[3])
    assert np.allclose(z_up[2], y_up[1]) and np.allclose(z_up[1], -y_up[2])
    dirs = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # world up and front of a Z-up asset
    look = envlight.lookup(img, dirs, envlight.frame("Z"))
    same = envlight.lookup(img, np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), envlight.frame("Y"))
    assert np.allclose(look, same)


def test_rotating_the_sky_moves_its_sun(sphere):
    """The sun sits at longitude 30 degrees (+X, in front); turned by 120 it is at 150: the mirror image
    in x, so the sphere's halves swap their light (the sky's gradient is symmetric)."""
    sky = load_env("sky")
    sides = []
    for rotate in (0.0, 120.0):
        r = render(sphere, sky, env_rotate=rotate)
        lam, m, x = r.image[:, :PANEL, 0], r.mask[:, :PANEL], r.position[..., 0]
        sides.append((lam[m & (x > 0.3 * R)].mean(), lam[m & (x < -0.3 * R)].mean()))
    (right0, left0), (right1, left1) = sides
    assert right0 - left0 > 0.1  # measured 0.17: the sun lights the +X side
    assert abs(right0 - left1) < 2e-3 and abs(left0 - right1) < 2e-3, sides


def test_background_is_the_environment_along_the_camera_rays(sphere):
    """A map holding 1 + direction: each uncovered pixel shows 1 + its documented ray direction."""
    d, _ = sh.equirect_directions(128, 256)
    env = Environment((1.0 + d).astype(np.float32), "directions")
    r = render(sphere, env, fov_deg=60.0, env_intensity=2.0, layout="cdrf", size=(96, 64))
    w, h = 96, 64
    sx = -1 + 2 * (np.arange(w) + 0.5) / w
    sy = 1 - 2 * (np.arange(h) + 0.5) / h
    t = np.tan(np.radians(30.0))
    ray = np.stack(np.broadcast_arrays(sx[None, :] * t * w / h, sy[:, None] * t, -np.ones((1, 1))), -1)
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)  # right = +x, up = +y, forward = -z
    bg = ~r.mask
    assert bg.sum() > 1000
    assert np.abs(r.image[bg] - 2.0 * (1.0 + ray[bg])).max() <= 2e-3  # bilinear on 1.4 degree texels


def test_bad_environment_options(sphere):
    for kw, match in ((dict(env_intensity=-1.0), "--env-intensity"), (dict(env_rotate=float("nan")), "--env-rotate"),
                      (dict(env_bands=4), "--env-bands"), (dict(env=""), "--env")):
        with pytest.raises(InputError, match=match):
            preview.PreviewOptions(**kw).validate()
    with pytest.raises(InputError, match="--env-intensity must be a number"):
        preview.env_fields({"env_intensity": "bright"})


# --- the command line ----------------------------------------------------------------------------

def test_cli_preview_with_env(spot_bake, tmp_path):
    out = spot_bake[0]
    p = run("preview", out, "-o", tmp_path / "p.png", "--env", "sky", "--size", "96x48", "--json",
            "--linear", tmp_path / "p.exr")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["env"]["name"] == "sky" and doc["env"]["light"] is False and len(doc["env_sh"]) == 9
    plain = run("preview", out, "-o", tmp_path / "q.png", "--size", "96x48", "--env", "sky", "--light-dir", "1,0,0",
                "--env-bands", "3", "--env-rotate", "45", "--env-intensity", "0.5", "--json")
    doc = json.loads(plain.stdout)
    assert doc["env"] == {"name": "sky", "bands": 3, "intensity": 0.5, "rotate_deg": 45.0, "up_axis": "Y",
                          "light": True, "clamped_texels": 0}
    checked = run("preview", out, "-o", tmp_path / "c.png", "--size", "96x48", "--env", "courtyard", "--light-dir",
                  "0,1,0", "--check", "--json")
    assert checked.returncode == 0, checked.stderr
    c = json.loads(checked.stdout)["check"]
    assert c["bands"] == 2 and c["shade_sh_max"] <= 1e-4 and c["brute_force_rms"] <= 0.05, c
    assert_one_line_error(run("preview", out, "-o", tmp_path / "c.png", "--check"), 2)
    write_exr(tmp_path / "square.exr", {c: np.ones((8, 8), np.float32) for c in "RGB"}, {}, precision="float")
    for env, code in ((tmp_path / "missing.hdr", "E109"), (tmp_path / "square.exr", "E110")):
        bad = run("preview", out, "-o", tmp_path / "x.png", "--env", env)
        assert_one_line_error(bad, 2)
        assert f"error[{code}]" in bad.stderr
    assert not (tmp_path / "x.png").exists()


def test_env_in_a_config_file_is_relative_to_it_unless_built_in(tmp_path):
    from cdrf_bake.pipeline.options import from_mapping

    assert from_mapping({"env": "maps/x.hdr"}, "here", folder=tmp_path)["env"] == str(tmp_path / "maps" / "x.hdr")
    assert from_mapping({"env": "courtyard"}, "here", folder=tmp_path)["env"] == "courtyard"


def test_bake_renders_its_preview_under_env(spot_bake, tmp_path):
    import shutil

    out, cache, _ = spot_bake
    shutil.copytree(cache, tmp_path / "cache")
    p = run("bake", SPOT, "-o", tmp_path / "o", *SPOT_SMALL, "--cache-dir", tmp_path / "cache", "--env", "courtyard",
            "--json")
    assert p.returncode == 0, p.stderr
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert manifest["options"]["config"]["env"] == "courtyard"
    assert (tmp_path / "o" / "preview.png").read_bytes() != (out / "preview.png").read_bytes()
    assert "env_map" not in manifest["options"]  # a built-in: no file to key or depend on
    # a file: its bytes key the preview (and the whole run) and it is a dependency in the depfile
    sky = load_env("sky").image
    path = tmp_path / "sky.exr"
    write_exr(path, {c: sky[..., i] for i, c in enumerate("RGB")}, {}, precision="half")
    args = ("bake", SPOT, "-o", tmp_path / "f", *SPOT_SMALL, "--cache-dir", tmp_path / "cache", "--env", path,
            "--depfile", tmp_path / "f.d", "--json")
    assert run(*args).returncode == 0
    first = (tmp_path / "f" / "preview.png").read_bytes()
    manifest = json.loads((tmp_path / "f" / "manifest.json").read_text())
    assert manifest["options"]["env_map"]["path"] == str(path.resolve())
    assert str(path) in (tmp_path / "f.d").read_text()
    write_exr(path, {c: 2 * sky[..., i] for i, c in enumerate("RGB")}, {}, precision="half")  # same name, brighter
    p = run(*args)
    assert p.returncode == 0
    done = json.loads(p.stdout.splitlines()[-1])
    assert done["up_to_date"] is False and (tmp_path / "f" / "preview.png").read_bytes() != first
    bad = run("bake", SPOT, "-o", tmp_path / "b", *SPOT_SMALL, "--env", tmp_path / "none.exr")
    assert_one_line_error(bad, 2)
    assert "error[E109]" in bad.stderr and not (tmp_path / "b").exists()

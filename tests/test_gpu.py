"""The generated snippets run on a real GL driver (Mesa llvmpipe through EGL) against the model.

Every render is compared with cdrf_bake.model.cdrf.reflectance at the pixel's own
(n.l, sigma) or (theta, curvature), so the shader text, its constants and the
LUT upload conventions are all under test, not just their Python mirrors.
HLSL goes through glslangValidator + spirv-cross and is held to the same bounds.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from cdrf_bake.core.errors import ShaderError
from cdrf_bake.render import reference
from cdrf_bake.model.shaders import ShaderOptions, generate
from cdrf_bake.model.lut import LutOptions, bake_generic, bake_material, quantize, sample_bilinear, to_texcoord
from cdrf_bake.model.cdrf import DEON_SKIN, reflectance

GRID = (512, 256)  # two pixels per texel along n.l, one per row along sigma
LUT_TOL = 5e-3  # vs the exact model: the 256 x 256 half table measures 2.96e-3 (lut.stats)
# vs the CPU emulation of the fetch (sample_bilinear on the half values):
# llvmpipe filters float textures with float32 weights, measured 2.9e-8 here.
# A GPU with 8-bit subtexel weights errs by at most 1/512 of one texel step of
# f (at most 2/255 along n.l): 1.6e-5.  1e-4 holds on both and still catches
# any offset of the fetch by a tenth of a texel.
EMULATION_TOL = 1e-4
ANALYTIC_TOL = 3e-3
LIGHT = np.array([1.0, 0.0, 0.3]) / np.linalg.norm([1.0, 0.0, 0.3])

HAVE_HLSL_TOOLS = shutil.which("glslangValidator") is not None and shutil.which("spirv-cross") is not None
LANGS = ["glsl", pytest.param("hlsl", marks=pytest.mark.skipif(
    not HAVE_HLSL_TOOLS, reason="glslangValidator/spirv-cross not installed"))]


@pytest.fixture(scope="session")
def lut():
    return bake_generic(LutOptions(width=256, height=256, precision="half"))


@pytest.fixture(scope="session")
def skin_lut():
    return bake_material(DEON_SKIN, kappa_max=1000.0)


@pytest.fixture(scope="session")
def snippets(lut, skin_lut):
    """(lang, 'generic' | 'skin') -> snippet generated for that table."""
    return {(lang, name): generate(ShaderOptions(lang), (table,))
            for lang in ("glsl", "hlsl") for name, table in (("generic", lut), ("skin", skin_lut))}


def _analytic_tol(domain: str = "line") -> float:
    from cdrf_bake.model import analytic

    stated = analytic.MAX_ERROR[domain]
    assert stated <= ANALYTIC_TOL, f"analytic.MAX_ERROR {stated:g} exceeds the {ANALYTIC_TOL:g} budget"
    return float(stated) + 1e-5  # float32 evaluation of the fit on the GPU


@pytest.mark.parametrize("lang", LANGS)
def test_eval_grid_matches_model_and_cpu_fetch(lang, lut, snippets):
    g = reference.render_grid(snippets[lang, "generic"], lut, "eval", GRID, lang=lang)
    assert g.image.shape == (GRID[1], GRID[0]) and g.image.dtype == np.float32
    exact = reflectance(np.arccos(g.n_dot_l)[None, :], g.v[:, None], lut.domain)
    assert np.abs(g.image - exact).max() <= LUT_TOL
    fetched = sample_bilinear(quantize(lut.table, lut.precision),
                              to_texcoord((g.n_dot_l + 1) / 2, lut.width), to_texcoord(g.v / lut.v_max, lut.height))
    assert np.abs(g.image - fetched[..., 0]).max() <= EMULATION_TOL
    # orientation: row 0 is sigma near 0 (Lambert), the last row is blurred past the terminator
    assert g.image[0, 0] == pytest.approx(0.0, abs=1e-6) and g.image[-1, 0] > 0.05


@pytest.mark.parametrize("func", ["eval", "analytic"])
def test_sphere_matches_model(func, lut, snippets):
    radius, sigma0 = 4e-3, 2e-3
    tol = LUT_TOL if func == "eval" else _analytic_tol()
    s = reference.render_sphere(snippets["glsl", "generic"], lut, radius, sigma0, LIGHT, (192, 192), func=func)
    assert s.sigma == pytest.approx(0.5)
    cpu_mask = ~np.isnan(reference.sphere_theta(LIGHT, (192, 192)))
    assert np.count_nonzero(s.mask ^ cpu_mask) <= 8  # only silhouette pixels may round differently
    assert s.mask.sum() == pytest.approx(np.pi * (192 / 2 / reference.SPHERE_MARGIN) ** 2, rel=0.01)
    err = np.abs(s.image[s.mask] - reflectance(s.theta[s.mask], sigma0 / radius, lut.domain))
    assert err.max() <= tol
    assert np.all(s.image[~s.mask] == 0)


@pytest.mark.parametrize("lang", LANGS)
def test_analytic_grid_matches_model(lang, lut, snippets):
    tol = _analytic_tol()
    g = reference.render_grid(snippets[lang, "generic"], None, "analytic", GRID, lang=lang, v_max=3.0)
    exact = reflectance(np.arccos(g.n_dot_l)[None, :], g.v[:, None], lut.domain)
    assert np.abs(g.image - exact).max() <= tol


def test_analytic_circle_grid_matches_model():
    circle = bake_generic(LutOptions(width=64, height=64, domain="circle"), measure=False)
    snippet = generate(ShaderOptions("glsl"), (circle,))
    g = reference.render_grid(snippet, None, "analytic", GRID, v_max=3.0)
    exact = reflectance(np.arccos(g.n_dot_l)[None, :], g.v[:, None], "circle")
    assert np.abs(g.image - exact).max() <= _analytic_tol("circle")


@pytest.mark.parametrize("lang", LANGS)
def test_profile_grid_matches_skin(lang, skin_lut, snippets):
    g = reference.render_grid(snippets[lang, "skin"], skin_lut, "profile", (512, 128), lang=lang)
    assert g.image.shape == (128, 512, 3)
    exact = DEON_SKIN.reflectance(np.arccos(g.n_dot_l)[None, :], g.v[:, None], skin_lut.domain)
    assert np.all(np.abs(g.image - exact).max(axis=(0, 1)) <= LUT_TOL)


# --- the snippets compile as shipped ----------------------------------------

_GLSL_MAIN = """
out vec4 frag;
uniform sampler2D lut;
uniform sampler2D lut_rgb;
void main() {
    float n = gl_FragCoord.x / 256.0 - 1.0;
    frag = vec4(cdrf_eval(lut, n, 0.5), cdrf_eval_rgb(lut, n, vec3(0.1, 0.2, 0.3)).x,
                cdrf_eval_profile(lut_rgb, n, 100.0).y, cdrf_analytic(n, 0.5));
    vec4 texel = vec4(0.25, 0.5, 0.75, 1.0);
    vec3 cs = vec3(2.0, 0.0, 1.0), s0 = vec3(2.2e-3, 1.8e-3, 1.5e-3), k = vec3(100.0, 50.0, 10.0), b = -0.5 * k;
    frag.xyz += cdrf_shade_png(lut, n, texel, s0, cs, k, b)
              + cdrf_sigma(s0, cdrf_channel_curvature(cdrf_png_curvature(texel, k, b), cs));
}
"""
_HLSL_MAIN = """
Texture2D lut; SamplerState lut_sampler;
Texture2D lut_rgb; SamplerState lut_rgb_sampler;
float4 main(float4 p : SV_Position) : SV_Target
{
    float n = p.x / 256.0 - 1.0;
    return float4(cdrf_eval(lut, lut_sampler, n, 0.5), cdrf_eval_rgb(lut, lut_sampler, n, float3(0.1, 0.2, 0.3)).x,
                  cdrf_eval_profile(lut_rgb, lut_rgb_sampler, n, 100.0).y, cdrf_analytic(n, 0.5))
         + float4(cdrf_shade_png(lut, lut_sampler, n, float4(0.25, 0.5, 0.75, 1.0), float3(2.2e-3, 1.8e-3, 1.5e-3),
                                 float3(2.0, 0.0, 1.0), float3(100.0, 50.0, 10.0), float3(-50.0, -25.0, -5.0))
                  + cdrf_sigma(float3(2.2e-3, 1.8e-3, 1.5e-3), cdrf_channel_curvature(
                        cdrf_png_curvature(float4(0.25, 0.5, 0.75, 1.0), float3(1.0, 1.0, 1.0), float3(0.0, 0.0, 0.0)),
                        float3(2.0, 0.0, 1.0))), 0.0);
}
"""


def _validate(tmp_path, name: str, source: str, *flags: str) -> None:
    path = tmp_path / name
    path.write_text(source)
    proc = subprocess.run(["glslangValidator", *flags, str(path)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.skipif(shutil.which("glslangValidator") is None, reason="glslangValidator not installed")
@pytest.mark.parametrize("uniforms", [False, True])
@pytest.mark.parametrize("header", ["#version 330\n", "#version 300 es\nprecision highp float;\n"])
def test_glsl_snippet_compiles(tmp_path, lut, skin_lut, header, uniforms):
    snippet = generate(ShaderOptions("glsl", uniforms=uniforms), (lut, skin_lut))
    _validate(tmp_path, "snippet.frag", header + snippet + _GLSL_MAIN, "-S", "frag")


@pytest.mark.skipif(shutil.which("glslangValidator") is None, reason="glslangValidator not installed")
@pytest.mark.parametrize("uniforms", [False, True])
def test_hlsl_snippet_compiles(tmp_path, lut, skin_lut, uniforms):
    snippet = generate(ShaderOptions("hlsl", uniforms=uniforms), (lut, skin_lut))
    # glslang validates HLSL only while generating SPIR-V, hence -V
    _validate(tmp_path, "snippet.hlsl", snippet + _HLSL_MAIN, "-D", "-V", "-e", "main", "-S", "frag", "-o", "out.spv")


@pytest.mark.skipif(not HAVE_HLSL_TOOLS, reason="glslangValidator/spirv-cross not installed")
def test_hlsl_compile_error_carries_log():
    with pytest.raises(ShaderError, match="undeclared_thing"):
        reference.hlsl_to_glsl("float4 main() : SV_Target { return undeclared_thing; }")


# --- the glue: an asset's values (extras.cdrf) to sigma, on the GPU -------------------

GLUE_SIZE = (24, 16)  # W x H pixels, each with its own texel, channel map and n.l
GLUE_DECODE = ((180.0, -60.0), (95.5, -31.25), (12.0, -4.0))  # png_decode [scale, offset] per PNG channel
GLUE_SIGMA0 = (2.2e-3, 1.8e-3, 1.5e-3)


@pytest.fixture(scope="module")
def glue_inputs():
    """(png (H, W, 4) uint16, params (H, W, 4) float32): random 16-bit texels; every channel map
    (channel_scale in 0..2 per R, G, B, all 27 combinations in turn) and n.l over [-1, 1]."""
    w, h = GLUE_SIZE
    rng = np.random.default_rng(17)
    png = rng.integers(0, 65536, size=(h, w, 4), dtype=np.uint16)
    png[0, :4, :3] = [[0, 0, 0], [65535, 65535, 65535], [32768, 1, 65534], [0, 65535, 0]]  # the ends exactly
    combos = np.array(np.meshgrid([0, 1, 2], [0, 1, 2], [0, 1, 2], indexing="ij")).reshape(3, -1).T
    params = np.zeros((h, w, 4), np.float32)
    params[..., :3] = combos[np.arange(h * w) % len(combos)].reshape(h, w, 3)
    params[..., 3] = np.linspace(-1.0, 1.0, h * w).reshape(h, w)
    return png, params


def _glue_oracle(png, params):
    """float64 numpy: the curvature per PNG channel, per shading channel, and sigma."""
    scale, offset = (np.array([d[i] for d in GLUE_DECODE]) for i in (0, 1))
    by_scale = offset + scale * (png[..., :3] / 65535.0)
    cs = params[..., :3].astype(int)
    per_channel = np.take_along_axis(by_scale, cs, axis=-1)
    return by_scale, per_channel, np.array(GLUE_SIGMA0) * np.abs(per_channel)


def _glue(snippet, func, png, params, lang, lut=None):
    scale, offset = zip(*GLUE_DECODE)
    return reference.render_glue(snippet, func, png, params, scale, offset, GLUE_SIGMA0, lut, lang)


@pytest.mark.parametrize("lang", LANGS)
def test_glue_decode_channel_and_sigma_match_numpy(lang, glue_inputs, snippets):
    png, params = glue_inputs
    snippet = snippets[lang, "generic"]
    by_scale, per_channel, sigma = _glue_oracle(png, params)
    got = _glue(snippet, "png", png, params, lang)
    assert got.shape == by_scale.shape and got.dtype == np.float32
    # float32: the fetch png/65535 and one fused multiply-add, a few ulps of |curvature| <= 180 1/m
    assert np.abs(got - by_scale).max() <= 4 * np.finfo(np.float32).eps * 180.0
    # the selection adds no error: channel c is texel component channel_scale[c] to within the
    # fetch's own rounding of png / 65535 (llvmpipe: 1 ulp off on 0.6 % of the texels); the
    # components of a texel differ by far more, so a wrong pick fails
    eps = np.finfo(np.float32).eps
    t = png[..., :3] / 65535.0
    np.testing.assert_allclose(_glue(snippet, "channel", png, params, lang),
                               np.take_along_axis(t, params[..., :3].astype(int), axis=-1), rtol=2 * eps, atol=0)
    # sigma: that fetch and one float32 product
    s = _glue(snippet, "sigma", png, params, lang)
    np.testing.assert_allclose(s, np.array(GLUE_SIGMA0) * np.abs(t), rtol=3 * eps, atol=0)


@pytest.mark.parametrize("lang", LANGS)
def test_glue_shade_png_matches_model(lang, glue_inputs, lut, snippets):
    png, params = glue_inputs
    _, _, sigma = _glue_oracle(png, params)
    assert sigma.max() < lut.v_max  # inside the table: its own error, no clamp
    got = _glue(snippets[lang, "generic"], "shade", png, params, lang, lut)
    n_dot_l = params[..., 3:4].astype(np.float64)
    exact = reflectance(np.arccos(np.clip(n_dot_l, -1, 1)), sigma, lut.domain)
    assert np.abs(got - exact).max() <= LUT_TOL
    table = quantize(lut.table, lut.precision)
    u = to_texcoord((n_dot_l.ravel() + 1) / 2, lut.width)
    fetched = np.stack([np.diagonal(sample_bilinear(table, u, to_texcoord(sigma[..., c].ravel() / lut.v_max,
                                                                          lut.height))[..., 0]).reshape(sigma.shape[:2])
                        for c in range(3)], axis=-1)  # pointwise: the diagonal of the grid fetch
    assert np.abs(got - fetched).max() <= EMULATION_TOL

"""The snippet's glue for a material model's table (cdrf_eval_profile_rgb, cdrf_shade_profile_png): emitted
only with such a table (every other snippet keeps its text), branch-free, compiled by glslangValidator
(GLSL 330, GLSL ES 300, HLSL), and rendered on the GPU (llvmpipe, cdrf_bake.render.reference.render_glue)
against numpy: the decode and channel pick, then channel c of the table at |curvature_c|, against the
CPU emulation of the fetches and against d'Eon's skin in closed form."""

from __future__ import annotations

import re
import shutil
import subprocess

import numpy as np
import pytest

from cdrf_bake.analysis.measure import fetch_material_lut
from cdrf_bake.model.cdrf import DEON_SKIN
from cdrf_bake.model.lut import LutOptions, bake_generic, bake_material, measure_error, exact_fn
from cdrf_bake.model.shaders import PROFILE_GLUE, ShaderOptions, generate

HAVE_GLSLANG = shutil.which("glslangValidator") is not None
HAVE_HLSL_TOOLS = HAVE_GLSLANG and shutil.which("spirv-cross") is not None
LANGS = ["glsl", pytest.param("hlsl", marks=pytest.mark.skipif(not HAVE_HLSL_TOOLS,
                                                                 reason="glslangValidator/spirv-cross not installed"))]
KAPPA_MAX = 400.0  # 1/m
DECODE = ((400.0, -100.0), (300.0, -150.0), (50.0, 0.0))  # png_decode [scale, offset]: |curvature| up to 300 1/m


@pytest.fixture(scope="module")
def skin_table():
    return bake_material(DEON_SKIN, kappa_max=KAPPA_MAX, opts=LutOptions(width=256, height=64), measure=False)


def test_glue_only_with_a_material_models_table(skin_table):
    generic = bake_generic(LutOptions(width=16, height=16), measure=False)
    single = bake_material(DEON_SKIN.single((2e-3, 1e-3, 5e-4)), 500.0, LutOptions(width=16, height=16), measure=False)
    for luts in ((), (generic,), (single,), (generic, single)):
        text = generate(ShaderOptions("glsl"), luts)
        assert not any(name in text for name in PROFILE_GLUE)  # these snippets are as before
    for lang in ("glsl", "hlsl"):
        text = generate(ShaderOptions(lang), (generic, skin_table))
        assert all(re.search(rf"\b{name}\(", text) for name in PROFILE_GLUE)


def test_profile_glue_is_branch_free():
    from cdrf_bake.core.files import shader_dir

    for name in PROFILE_GLUE:
        body = (shader_dir() / f"{name}.in").read_text().split("{", 1)[1]
        assert not re.search(r"\b(if|for|while|switch)\b|\?|\[", body), name


_GLSL_MAIN = """
out vec4 frag;
uniform sampler2D lut_rgb;
void main() {
    float n = gl_FragCoord.x / 256.0 - 1.0;
    vec4 texel = vec4(0.25, 0.5, 0.75, 1.0);
    vec3 k = vec3(400.0, 300.0, 50.0), b = vec3(-100.0, -150.0, 0.0);
    frag = vec4(cdrf_shade_profile_png(lut_rgb, n, texel, vec3(2.0, 0.0, 1.0), k, b)
                + cdrf_eval_profile_rgb(lut_rgb, n, vec3(10.0, 20.0, 30.0)), 1.0);
}
"""
_HLSL_MAIN = """
Texture2D lut_rgb; SamplerState lut_rgb_sampler;
float4 main(float4 p : SV_Position) : SV_Target
{
    float n = p.x / 256.0 - 1.0;
    float4 texel = float4(0.25, 0.5, 0.75, 1.0);
    float3 k = float3(400.0, 300.0, 50.0), b = float3(-100.0, -150.0, 0.0);
    return float4(cdrf_shade_profile_png(lut_rgb, lut_rgb_sampler, n, texel, float3(2.0, 0.0, 1.0), k, b)
                  + cdrf_eval_profile_rgb(lut_rgb, lut_rgb_sampler, n, float3(10.0, 20.0, 30.0)), 1.0);
}
"""


def _validate(tmp_path, name: str, source: str, *flags: str) -> None:
    path = tmp_path / name
    path.write_text(source)
    proc = subprocess.run(["glslangValidator", *flags, str(path)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.skipif(not HAVE_GLSLANG, reason="glslangValidator not installed")
@pytest.mark.parametrize("uniforms", [False, True])
@pytest.mark.parametrize("header", ["#version 330\n", "#version 300 es\nprecision highp float;\n"])
def test_glsl_profile_snippet_compiles(tmp_path, skin_table, header, uniforms):
    snippet = generate(ShaderOptions("glsl", uniforms=uniforms), (skin_table,))
    _validate(tmp_path, "snippet.frag", header + snippet + _GLSL_MAIN, "-S", "frag")


@pytest.mark.skipif(not HAVE_GLSLANG, reason="glslangValidator not installed")
@pytest.mark.parametrize("uniforms", [False, True])
def test_hlsl_profile_snippet_compiles(tmp_path, skin_table, uniforms):
    snippet = generate(ShaderOptions("hlsl", uniforms=uniforms), (skin_table,))
    _validate(tmp_path, "snippet.hlsl", snippet + _HLSL_MAIN, "-D", "-V", "-e", "main", "-S", "frag", "-o", "out.spv")


@pytest.fixture(scope="module")
def glue_inputs():
    """(png (H, W, 4) uint16, params (H, W, 4) float32): random texels, every channel map in turn, n.l in [-1, 1]."""
    w, h = 27, 12
    rng = np.random.default_rng(20)
    png = rng.integers(0, 65536, size=(h, w, 4), dtype=np.uint16)
    combos = np.array(np.meshgrid([0, 1, 2], [0, 1, 2], [0, 1, 2], indexing="ij")).reshape(3, -1).T
    params = np.zeros((h, w, 4), np.float32)
    params[..., :3] = combos[np.arange(h * w) % len(combos)].reshape(h, w, 3)
    params[..., 3] = np.linspace(-1.0, 1.0, h * w).reshape(h, w)
    return png, params


@pytest.mark.parametrize("lang", LANGS)
def test_shade_profile_png_on_the_gpu_matches_numpy_and_the_model(lang, glue_inputs, skin_table):
    from cdrf_bake.render import reference

    png, params = glue_inputs
    scale, offset = (np.array([d[i] for d in DECODE]) for i in (0, 1))
    by_scale = offset + scale * (png[..., :3] / 65535.0)
    kappa = np.take_along_axis(by_scale, params[..., :3].astype(int), axis=-1)  # curvature of each channel's scale
    assert np.abs(kappa).max() < KAPPA_MAX  # inside the table: its own error, no clamp
    snippet = generate(ShaderOptions(lang), (skin_table,))
    got = reference.render_glue(snippet, "profile", png, params, scale, offset, (0.0, 0.0, 0.0), skin_table, lang)
    ndl = np.repeat(params[..., 3:4].astype(np.float64), 3, axis=-1)
    cpu = fetch_material_lut(skin_table, ndl.reshape(-1, 3), kappa.reshape(-1, 3)).reshape(kappa.shape)
    # llvmpipe filters with float32 weights; the curvature is float32 before the fetch
    assert np.abs(got - cpu).max() <= 1e-4
    exact = np.stack([DEON_SKIN.reflectance(np.arccos(np.clip(ndl[..., c], -1, 1)), np.abs(kappa[..., c]))[..., c]
                      for c in range(3)], axis=-1)
    table_error = measure_error(skin_table.table, exact_fn("curvature", skin_table.v_max, "line", DEON_SKIN),
                                skin_table.precision)["max_error"]
    assert np.abs(got - exact).max() <= table_error + 1e-4
    # a wrong channel pick would read another curvature: the channels differ by far more than that
    assert np.abs(exact[..., 0] - exact[..., 2]).max() > 0.05

"""The snippet text: both languages from one template, constants from the LUT, golden files."""

import os
import re
from pathlib import Path

import numpy as np
import pytest

from cdrf_bake.model import lut as L
from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import DEON_SKIN
from cdrf_bake.model.shaders import FUNCTIONS, ShaderOptions, generate, render_template
from cdrf_bake.model.analytic import literal

GOLDEN = Path(__file__).parent / "golden"
SIGNATURE = re.compile(r"^(\w+)\s+(cdrf_\w+)\((.*)\)\s*$", re.M)


def signatures(text):
    return {name: (ret, args) for ret, name, args in SIGNATURE.findall(text)}


@pytest.mark.parametrize("lang", ["glsl", "hlsl"])
def test_default_snippet_matches_golden(lang):
    text = generate(ShaderOptions(lang))
    path = GOLDEN / f"cdrf.{lang}"
    if os.environ.get("CDRF_UPDATE_GOLDEN"):
        path.parent.mkdir(exist_ok=True)
        path.write_text(text)
    assert text == path.read_text(), "regenerate with CDRF_UPDATE_GOLDEN=1 if the change is intended"


def test_both_languages_define_the_same_functions():
    g, h = signatures(generate(ShaderOptions("glsl"))), signatures(generate(ShaderOptions("hlsl")))
    assert set(g) == set(h) == set(FUNCTIONS) | (set(g) - set(FUNCTIONS))
    assert g["cdrf_eval"] == ("float", "sampler2D lut, float n_dot_l, float sigma")
    assert h["cdrf_eval"] == ("float", "Texture2D lut, SamplerState lut_sampler, float n_dot_l, float sigma")
    assert g["cdrf_eval_rgb"] == ("vec3", "sampler2D lut, float n_dot_l, vec3 sigma")
    assert g["cdrf_eval_profile"] == ("vec3", "sampler2D lut_rgb, float n_dot_l, float curvature")
    assert h["cdrf_eval_profile"][0] == "float3"
    assert g["cdrf_analytic"] == h["cdrf_analytic"] == ("float", "float n_dot_l, float sigma")
    assert g["cdrf_png_curvature"] == ("vec3", "vec4 texel, vec3 png_scale, vec3 png_offset")
    assert h["cdrf_png_curvature"] == ("float3", "float4 texel, float3 png_scale, float3 png_offset")
    assert g["cdrf_channel_curvature"] == ("vec3", "vec3 by_scale, vec3 channel_scale")
    assert g["cdrf_sigma"] == ("vec3", "vec3 sigma0_m, vec3 curvature")
    assert g["cdrf_shade_png"] == ("vec3", "sampler2D lut, float n_dot_l, vec4 texel, vec3 sigma0_m, "
                                   "vec3 channel_scale, vec3 png_scale, vec3 png_offset")
    assert h["cdrf_shade_png"][1].startswith("Texture2D lut, SamplerState lut_sampler, float n_dot_l, float4 texel")
    for text in (generate(ShaderOptions("glsl")), generate(ShaderOptions("hlsl"))):
        assert not re.search(r"^\s*#\s*version", text, re.M)


def test_glue_is_branch_free():
    """No if, ?:, loop or dynamic index in the glue: the same cost on every texel and every GPU."""
    from cdrf_bake.core.files import shader_dir
    from cdrf_bake.model.shaders import GLUE

    for name in GLUE:
        body = (shader_dir() / f"{name}.in").read_text().split("{", 1)[1]
        assert not re.search(r"\b(if|for|while|switch)\b|\?|\[", body), name


def test_constants_come_from_the_luts():
    generic = L.bake_generic(L.LutOptions(width=64, height=48, sigma_max=1.7), measure=False)
    material = L.bake_material(DEON_SKIN, 250.0, L.LutOptions(width=32, height=16), measure=False)
    text = generate(ShaderOptions("glsl"), (generic, material))
    consts = dict(re.findall(r"const float (CDRF_\w+) = ([^;]+);", text))
    assert consts == {"CDRF_SIGMA_MAX": literal(generic.v_max), "CDRF_LUT_W": "64.0", "CDRF_LUT_H": "48.0",
                      "CDRF_KAPPA_MAX": "250.0", "CDRF_PROFILE_W": "32.0", "CDRF_PROFILE_H": "16.0"}
    assert np.float32(float(consts["CDRF_SIGMA_MAX"])) == np.float32(generic.v_max)
    hlsl = generate(ShaderOptions("hlsl"), (generic, material))
    assert "static const float CDRF_SIGMA_MAX = " + literal(generic.v_max) + ";" in hlsl


def test_uniforms_option():
    g = generate(ShaderOptions("glsl", uniforms=True))
    assert "uniform float CDRF_SIGMA_MAX;" in g and "const float CDRF_SIGMA_MAX" not in g
    h = generate(ShaderOptions("hlsl", uniforms=True))
    assert "cbuffer CdrfParams" in h and "    float CDRF_KAPPA_MAX;" in h


def test_at_most_one_lut_of_each_kind():
    t = L.bake_generic(L.LutOptions(width=16, height=16), measure=False)
    with pytest.raises(InputError):
        generate(ShaderOptions("glsl"), (t, t))
    with pytest.raises(InputError):
        generate(ShaderOptions("metal"))
    circle = L.bake_material(DEON_SKIN, 100.0, L.LutOptions(width=16, height=16, domain="circle"), measure=False)
    with pytest.raises(InputError, match="different domains"):
        generate(ShaderOptions("glsl"), (t, circle))


def test_template_tokens_nest():
    src = "@vec3 f(@TEX(t)) { return @FETCH(t, g(abs(x) / y, @vec2(a, b))).rgb + h(@ARG(t)); }"
    assert render_template(src, "glsl") == \
        "vec3 f(sampler2D t) { return textureLod(t, g(abs(x) / y, vec2(a, b)), 0.0).rgb + h(t); }"
    assert render_template(src, "hlsl") == ("float3 f(Texture2D t, SamplerState t_sampler) { return "
                                            "t.SampleLevel(t_sampler, g(abs(x) / y, float2(a, b)), 0.0).rgb + h(t, t_sampler); }")


def test_literals_are_valid_and_exact_to_float32():
    import numpy as np

    for x in (3.0, 0.1, 1e-7, 123456789.0, 2.5e10, float(np.float32(0.3))):
        s = literal(x)
        assert re.fullmatch(r"[-+]?(\d+\.\d*|\d+(\.\d*)?e[-+]?\d+)", s), s
        assert np.float32(float(s)) == np.float32(x)

"""GLSL and HLSL CDRF snippets, rendered from one template per function.

The templates live in ``shaders/`` (package data ``cdrf_bake.shaders``); each
is written once in a neutral spelling whose few language-specific tokens are
listed in ``shaders/README.txt`` and replaced here, so the two languages cannot
drift.  Snippets have no ``#version`` line: include them in a GLSL 330 or
GLSL ES 300 fragment shader (ES needs ``precision highp float;`` before them),
or in HLSL shader model 5.0.

Functions emitted (GLSL spelling; HLSL takes ``Texture2D t, SamplerState
t_sampler`` in place of each ``sampler2D t``):

* ``float cdrf_eval(sampler2D lut, float n_dot_l, float sigma)``
* ``vec3 cdrf_eval_rgb(sampler2D lut, float n_dot_l, vec3 sigma)``
* ``vec3 cdrf_eval_profile(sampler2D lut_rgb, float n_dot_l, float curvature)``
* ``float cdrf_analytic(float n_dot_l, float sigma)`` (texture-free)

and the glue from an asset's own values (``extras.cdrf``, docs/asset-schema.md) to those, so one
snippet and one table serve many assets whose values are uniforms or material parameters:

* ``vec3 cdrf_png_curvature(vec4 texel, vec3 png_scale, vec3 png_offset)``: curvature (1/m) per
  PNG channel from the normalised fetch of the 16-bit curvature PNG, ``png_offset + png_scale *
  texel.rgb`` (``png_decode[c] = [scale, offset]``; 0 for a channel it lacks)
* ``vec3 cdrf_channel_curvature(vec3 by_scale, vec3 channel_scale)``: component
  ``by_scale[channel_scale[c]]`` for each shading channel c, ``channel_scale`` as floats 0, 1, 2
  (masks, no dynamic indexing)
* ``vec3 cdrf_sigma(vec3 sigma0_m, vec3 curvature)``: ``sigma0_m * abs(curvature)``, radians
* ``vec3 cdrf_shade_png(sampler2D lut, float n_dot_l, vec4 texel, vec3 sigma0_m, vec3
  channel_scale, vec3 png_scale, vec3 png_offset)``: the four above, then ``cdrf_eval_rgb``

and, with the material table of a material model (a ``--profile`` / ``--burley`` bake; PROFILE_GLUE,
emitted only then):

* ``vec3 cdrf_eval_profile_rgb(sampler2D lut_rgb, float n_dot_l, vec3 curvature)``: channel c of
  ``cdrf_eval_profile`` at ``curvature[c]`` (three fetches)
* ``vec3 cdrf_shade_profile_png(sampler2D lut_rgb, float n_dot_l, vec4 texel, vec3 channel_scale,
  vec3 png_scale, vec3 png_offset)``: decode, channel pick, then ``cdrf_eval_profile_rgb``

and, for a model that is a sum of Gaussians (a fitted model, d'Eon's skin; not Burley's continuum), its
ambient light (cdrf_bake.model.ambient_profile: the one-Gaussian ambient at each of its widths, weighted, times
its albedo factor; the model's values as CDRF_PROFILE_* / CDRF_ALBEDO_* constants):

* ``vec3 cdrf_profile_albedo(vec3 curvature)``: the albedo factor a(|curvature|) per channel
* ``vec3 cdrf_ambient_sh_profile(vec3 sh[9], vec3 n, vec3 curvature)``: under L2 SH light (K calls of
  ``cdrf_ambient_sh``)
* ``vec3 cdrf_ambient_env_profile(sampler2D env, vec3 n, vec3 curvature)``: under the prefiltered environment
  (K calls of ``cdrf_ambient_env``)

and ambient light from a prefiltered environment (cdrf_bake.model.ambient_env's chain texture,
whose layout constants are those of its defaults):

* ``vec3 cdrf_ambient_env(sampler2D env, vec3 n, vec3 sigma)``: the CDRF integrated over the
  environment per channel, two fetches and a blend between the levels around each sigma

All are branch-free.

The CDRF under spherical-harmonic light, texture-free (``cdrf_bake.model.ambient_fit``: the fitted
``A_l(sigma)``, their stated errors, the SH order and signs of ``cdrf_bake.model.sh``):

* ``vec4 cdrf_sh_bands(float sigma)``: ``(A_0, A_1, A_2, A_3)`` at one sigma (radians)
* ``vec3 cdrf_ambient_sh1(vec3 sh[4], vec3 n, vec3 sigma)``, ``vec3 cdrf_ambient_sh(vec3 sh[9], vec3 n,
  vec3 sigma)``, ``vec3 cdrf_ambient_sh3(vec3 sh[16], vec3 n, vec3 sigma)``: per-channel ``E(n) =
  sum_lm A_l(sigma) L_lm Y_lm(n)`` from L1, L2, L3 radiance coefficients (``sh[i]`` RGB, ``i = l (l +
  1) + m``), unit normal ``n``, sigma per channel; shade with ``albedo / pi * E``.  Their helpers
  ``vec3 cdrf_sh_a0(vec3 sigma)`` .. ``cdrf_sh_a3`` give one band for three sigmas.

The tables' ranges and sizes are constants taken from the LUTs given
(``--lut``), or from the LUT stage defaults; with ``uniforms=True`` they are
uniforms (GLSL) or a cbuffer ``CdrfParams`` (HLSL) instead.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from cdrf_bake import __version__
from cdrf_bake.core.errors import InputError
from cdrf_bake.core.files import shader_dir as template_dir
from cdrf_bake.model.analytic import literal
from cdrf_bake.model.lut import DEFAULT_KAPPA_MAX, Lut, LutOptions

LANGS = ("glsl", "hlsl")
#: the glue from an asset's values (extras.cdrf) to the table's sigma: decode, channel pick, sigma, all of it
GLUE = ("cdrf_png_curvature", "cdrf_channel_curvature", "cdrf_sigma", "cdrf_shade_png")
#: ambient light from the prefiltered environment chain (cdrf_bake.model.ambient_env)
ENV = ("cdrf_ambient_env",)
#: the CDRF under spherical-harmonic light, texture-free (cdrf_bake.model.ambient_fit fills their values)
AMBIENT = ("cdrf_sh_bands", "cdrf_ambient_sh1", "cdrf_ambient_sh", "cdrf_ambient_sh3")
FUNCTIONS = ("cdrf_lut_uv", "cdrf_eval", "cdrf_eval_rgb", "cdrf_eval_profile", *GLUE, *ENV, "cdrf_analytic", *AMBIENT)
#: the glue of a material model's table (a --profile / --burley bake), after GLUE: emitted with a material table
#: that no single Gaussian per channel describes (profile_glue), so every other snippet keeps its text
PROFILE_GLUE = ("cdrf_eval_profile_rgb", "cdrf_shade_profile_png")
#: the transmission term of a material model that has one (cdrf_bake.model.transmission), after PROFILE_GLUE,
#: with its values as CDRF_TRANSMISSION_TAU / _ELL_M / _POWER constants: emitted only for such a model
TRANSMISSION = ("cdrf_transmission",)
#: ambient light of a material model that is a sum of Gaussians (cdrf_bake.model.ambient_profile), after AMBIENT,
#: with the model as CDRF_PROFILE_* / CDRF_ALBEDO_* constants: cdrf_profile_albedo, cdrf_ambient_sh_profile,
#: cdrf_ambient_env_profile (the template's name is the first)
PROFILE_AMBIENT = ("cdrf_ambient_profile",)

_TOKENS = {
    "glsl": {"@vec2": "vec2", "@vec3": "vec3", "@vec4": "vec4", "@const": "const"},
    "hlsl": {"@vec2": "float2", "@vec3": "float3", "@vec4": "float4", "@const": "static const"},
}
_CALLS = {
    "glsl": {
        "TEX": lambda n: f"sampler2D {n}",
        "ARG": lambda n: n,
        "FETCH": lambda n, uv: f"textureLod({n}, {uv}, 0.0)",
    },
    "hlsl": {
        "TEX": lambda n: f"Texture2D {n}, SamplerState {n}_sampler",
        "ARG": lambda n: f"{n}, {n}_sampler",
        "FETCH": lambda n, uv: f"{n}.SampleLevel({n}_sampler, {uv}, 0.0)",
    },
}


@dataclass(frozen=True)
class ShaderOptions:
    """lang: "glsl" or "hlsl"; uniforms: table ranges as uniforms instead of constants."""

    lang: str = "glsl"
    uniforms: bool = False


def _replace_calls(text: str, lang: str) -> str:
    """Replace @TEX(...), @ARG(...) and @FETCH(...) tokens; arguments may hold calls."""
    out, i = [], 0
    call = re.compile(r"@(TEX|ARG|FETCH)\(")
    while (m := call.search(text, i)) is not None:
        depth, j = 1, m.end()
        while depth:
            if j >= len(text):
                raise AssertionError(f"unbalanced parenthesis after @{m.group(1)} in template")
            depth += {"(": 1, ")": -1}.get(text[j], 0)
            j += 1
        args = [_replace_calls(a, lang) for a in _split_args(text[m.end(): j - 1])]
        out += [text[i: m.start()], _CALLS[lang][m.group(1)](*args)]
        i = j
    return "".join(out) + text[i:]


def _split_args(s: str) -> list[str]:
    """Split on the commas at bracket depth 0."""
    out, depth, cur = [], 0, ""
    for c in s:
        if c == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        depth += c == "("
        depth -= c == ")"
        cur += c
    out.append(cur.strip())
    return out


def render_template(text: str, lang: str, values: dict | None = None) -> str:
    """Render one neutral template to ``lang``."""
    if lang not in LANGS:
        raise InputError(f"--lang must be glsl or hlsl (got {lang!r})")
    for key, value in (values or {}).items():
        text = text.replace("{" + key + "}", str(value))
    text = _replace_calls(text, lang)
    for token, spelling in _TOKENS[lang].items():
        text = text.replace(token, spelling)
    if "@" in text or re.search(r"\{[a-z_]+\}", text):
        raise AssertionError(f"unrendered token left in template: {text[:200]}")
    return text


def _constants(generic: Lut | None, material: Lut | None, opts: ShaderOptions) -> str:
    """The block declaring the tables' ranges and sizes: constants, uniforms or a cbuffer."""
    d = LutOptions()
    values = {
        "CDRF_SIGMA_MAX": generic.v_max if generic else d.sigma_max,
        "CDRF_LUT_W": generic.width if generic else d.width,
        "CDRF_LUT_H": generic.height if generic else d.height,
        "CDRF_KAPPA_MAX": material.v_max if material else DEFAULT_KAPPA_MAX,
        "CDRF_PROFILE_W": material.width if material else d.width,
        "CDRF_PROFILE_H": material.height if material else d.height,
    }
    if opts.uniforms:
        if opts.lang == "glsl":
            block = "\n".join(f"uniform float {k};" for k in values)
        else:
            block = "cbuffer CdrfParams\n{\n" + "\n".join(f"    float {k};" for k in values) + "\n};"
    else:
        block = "\n".join(f"@const float {k} = {literal(v)};" for k, v in values.items())
    return block


def _env_values(domain: str) -> dict:
    """The environment chain's layout constants and tail rule (cdrf_bake.model.ambient_env)."""
    from cdrf_bake.model import ambient_env

    return ambient_env.template_values(domain)


def profile_glue(material: Lut | None) -> bool:
    """Does the snippet of this material table carry PROFILE_GLUE: a table of a material model, not of one
    Gaussian per channel (``sigma0_m`` set: ``cdrf-bake lut --sigma0``, whose snippet keeps its text)."""
    return material is not None and material.sigma0_m is None


def transmission_of(material: Lut | None):
    """The transmission term of a material table's model (cdrf_bake.model.transmission), or None."""
    return getattr(material.profile, "transmission", None) if profile_glue(material) else None


def generate(opts: ShaderOptions = ShaderOptions(), luts: tuple[Lut, ...] = ()) -> str:
    """The snippet text for ``opts.lang`` with ranges from ``luts``.

    luts: at most one generic (sigma-indexed) and one material
    (curvature-indexed) table; their ranges become the constants.
    """
    from cdrf_bake.model import ambient_fit, ambient_profile, analytic

    if opts.lang not in LANGS:
        raise InputError(f"--lang must be glsl or hlsl (got {opts.lang!r})")
    generic = [t for t in luts if t.v_axis == "sigma"]
    material = [t for t in luts if t.v_axis == "curvature"]
    if len(generic) > 1 or len(material) > 1:
        raise InputError("name at most one generic (sigma) and one material (curvature) LUT")
    generic_lut = generic[0] if generic else None
    material_lut = material[0] if material else None
    domains = {t.domain for t in luts}
    if len(domains) > 1:
        raise InputError("the LUTs were baked for different domains (line and circle); bake them alike")
    domain = domains.pop() if domains else "line"
    block = _constants(generic_lut, material_lut, opts)
    folder = template_dir()
    parts = [
        ("header", {"version": __version__, "lang": opts.lang.upper(), "domain": domain,
                    "glsl_note": "GLSL ES 300: declare precision highp float first." if opts.lang == "glsl"
                    else "HLSL shader model 5.0."}),
        ("constants", {"const_block": block}),
    ]
    parts += [(name, _env_values(domain) if name in ENV else {}) for name in FUNCTIONS
              if name != "cdrf_analytic" and name not in AMBIENT]
    if profile_glue(material_lut):
        at = [p[0] for p in parts].index(GLUE[-1]) + 1
        parts[at:at] = [(name, {}) for name in PROFILE_GLUE]
    trans = transmission_of(material_lut)
    if trans is not None:
        at = [p[0] for p in parts].index(PROFILE_GLUE[-1]) + 1
        vec = lambda v: f"@vec3({', '.join(literal(float(x)) for x in v)})"  # noqa: E731
        consts = "\n".join(f"@const @vec3 CDRF_TRANSMISSION_{k.upper()} = {vec(getattr(trans, k))};"
                            for k in ("tau", "ell_m", "power"))
        parts[at:at] = [("cdrf_transmission", {"const_block": consts})]
    out = [render_template((folder / f"{name}.in").read_text(), opts.lang, vals) for name, vals in parts]
    out.append(render_template(analytic.template(domain), opts.lang))
    sh_values = ambient_fit.template_values(domain)
    out += [render_template((folder / f"{name}.in").read_text(), opts.lang, sh_values) for name in AMBIENT]
    consts = ambient_profile.const_block(material_lut.profile, opts.lang) if profile_glue(material_lut) else None
    if consts is not None:  # after the one-Gaussian ambient functions it calls
        out.append(render_template((folder / f"{PROFILE_AMBIENT[0]}.in").read_text(), opts.lang,
                                   {"const_block": consts}))
    return "\n".join(s.rstrip() + "\n" for s in out)

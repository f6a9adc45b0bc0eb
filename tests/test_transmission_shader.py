"""The snippet's transmission term (cdrf_transmission, cdrf_bake.model.transmission): emitted only for a material
model that has one, with that model's values as constants, branch-free, compiled by glslangValidator (GLSL 330,
GLSL ES 300, HLSL) and rendered on the GPU (llvmpipe) against Transmission.evaluate in float64."""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest

from cdrf_bake.model import materials
from cdrf_bake.model.cdrf import DEON_SKIN
from cdrf_bake.model.lut import LutOptions, bake_material
from cdrf_bake.model.shaders import TRANSMISSION, ShaderOptions, generate
from cdrf_bake.model.transmission import Transmission

HAVE_GLSLANG = shutil.which("glslangValidator") is not None
HAVE_HLSL_TOOLS = HAVE_GLSLANG and shutil.which("spirv-cross") is not None
LANGS = ["glsl", pytest.param("hlsl", marks=pytest.mark.skipif(not HAVE_HLSL_TOOLS,
                                                                 reason="glslangValidator/spirv-cross not installed"))]
# amplitudes, lengths and powers across the fitted presets' range (P_MIN 0.25 .. 8)
TRANS = Transmission((0.27, 1.03, 7.8), (8.3e-3, 2.7e-3, 1.0e-3), (1.72, 0.25, 8.0))


def _table(trans):
    return bake_material(replace(DEON_SKIN, transmission=trans), 500.0, LutOptions(width=16, height=8), measure=False)


def test_emitted_only_for_a_model_with_transmission():
    plain = bake_material(DEON_SKIN, 500.0, LutOptions(width=16, height=8), measure=False)
    assert "cdrf_transmission" not in generate(ShaderOptions("glsl"), (plain,))
    for lang in ("glsl", "hlsl"):
        text = generate(ShaderOptions(lang), (_table(TRANS),))
        assert re.search(r"\bcdrf_transmission\(", text)
        assert re.search(r"CDRF_TRANSMISSION_ELL_M = (vec3|float3)\(0\.0083, 0\.0027, 0\.001\)", text)
    # a preset whose best model has the term carries it into its snippet
    skin = materials.get("skin1").profile()
    assert skin.transmission is not None
    table = bake_material(skin, 400.0, LutOptions(width=16, height=8), measure=False)
    assert "cdrf_transmission" in generate(ShaderOptions("glsl"), (table,))


def test_branch_free():
    from cdrf_bake.core.files import shader_dir

    for name in TRANSMISSION:
        body = (shader_dir() / f"{name}.in").read_text().split("{", 1)[1]
        assert not re.search(r"\b(if|for|while|switch)\b|\?|\[", body), name


@pytest.mark.skipif(not HAVE_GLSLANG, reason="glslangValidator not installed")
@pytest.mark.parametrize("flags, head, lang", [
    (["-S", "frag"], "#version 330\n", "glsl"),
    (["-S", "frag"], "#version 300 es\nprecision highp float;\n", "glsl"),
    (["-D", "-V", "-e", "main", "-S", "frag", "-o", "out.spv"], "", "hlsl")])
def test_compiles(tmp_path, flags, head, lang):
    snippet = generate(ShaderOptions(lang), (_table(TRANS),))
    if lang == "glsl":
        main = ("out vec4 frag;\nvoid main() {\n    frag = vec4(cdrf_transmission(gl_FragCoord.y * 1e-4, "
                "gl_FragCoord.x / 256.0 - 1.0, CDRF_TRANSMISSION_TAU, CDRF_TRANSMISSION_ELL_M, "
                "CDRF_TRANSMISSION_POWER), 1.0);\n}\n")
    else:
        main = ("float4 main(float4 p : SV_Position) : SV_Target\n{\n    return float4(cdrf_transmission(p.y * 1e-4, "
                "p.x / 256.0 - 1.0, CDRF_TRANSMISSION_TAU, CDRF_TRANSMISSION_ELL_M, CDRF_TRANSMISSION_POWER), "
                "1.0);\n}\n")
    path = tmp_path / ("t.frag" if lang == "glsl" else "t.hlsl")
    path.write_text(head + snippet + main)
    proc = subprocess.run(["glslangValidator", *flags, str(path)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.parametrize("lang", LANGS)
def test_gpu_matches_the_model(lang):
    """Every pixel of a grid over n.l in [-1, 1] and thickness in [0, 20 mm]: the lit side is 0 exactly, the
    dark side within float32's exp and pow (relative 2e-5 of the value, 1e-7 of tau absolute)."""
    pytest.importorskip("moderngl")
    from cdrf_bake.render.reference import render_grid

    snippet = generate(ShaderOptions(lang), (_table(TRANS),))
    out = render_grid(snippet, None, "transmission", size=(128, 64), lang=lang, v_max=20e-3)
    want = TRANS.evaluate(out.v[:, None], out.n_dot_l[None, :])
    lit = out.n_dot_l >= 0
    assert np.all(out.image[:, lit] == 0)
    err = np.abs(out.image.astype(np.float64) - want)
    tol = 2e-5 * want + 1e-7 * np.asarray(TRANS.tau)
    assert np.all(err <= tol), float(np.max(err / tol))
    assert want[:, ~lit].max() > 1.0  # the grid reaches the bright values (blue at thin, grazing-back)

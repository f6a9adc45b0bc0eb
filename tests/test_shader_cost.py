"""cdrf_bake.render.shader_cost: SPIR-V instruction counts of the snippet's functions.

Oracles: a hand-written disassembly with known counts, and the structure of the functions themselves
(each SH band adds one vec3 division in the line domain; the LUT path is one fetch per sigma).
"""

from __future__ import annotations

import shutil

import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.render import shader_cost

HAVE_TOOLS = all(shutil.which(t) for t in ("glslangValidator", "spirv-opt", "spirv-dis"))
needs_tools = pytest.mark.skipif(not HAVE_TOOLS, reason="glslangValidator/spirv-opt/spirv-dis not installed")

_DIS = """
               OpCapability Shader
          %1 = OpExtInstImport "GLSL.std.450"
               OpName %main "main"
               OpName %other "other"
      %float = OpTypeFloat 32
    %v3float = OpTypeVector %float 3
      %other = OpFunction %void None %3
          %9 = OpLabel
         %10 = OpFMul %float %a %b
               OpFunctionEnd
       %main = OpFunction %void None %3
          %5 = OpLabel
         %11 = OpLoad %v3float %x
         %12 = OpFMul %v3float %11 %11
         %13 = OpFDiv %float %a %b
         %14 = OpExtInst %v3float %1 Exp %12
               OpStore %out %14
               OpReturn
               OpFunctionEnd
"""


def test_count_main_reads_only_main():
    c = shader_cost.count_main(_DIS)
    assert c.total == 6 and c.alu == 3 and c.alu_scalar == 3 + 1 + 3
    assert c.ops == {"FDiv": 1, "exp": 1}


@needs_tools
def test_sh_functions_cost_what_their_structure_says():
    t = shader_cost.cost_table(("cdrf_eval", "cdrf_ambient_sh1", "cdrf_ambient_sh", "cdrf_ambient_sh3", "lambert_sh"))
    assert t["cdrf_eval"].ops.get("ImageSampleExplicitLod") == 1
    # line domain: one vec3 division per band plus the tail's r, no exp, no fetch
    assert [t[f].ops.get("FDiv") for f in ("cdrf_ambient_sh1", "cdrf_ambient_sh", "cdrf_ambient_sh3")] == [3, 4, 5]
    assert all("exp" not in t[f].ops and "ImageSampleExplicitLod" not in t[f].ops for f in t if f != "cdrf_eval")
    alu = [t[f].alu for f in ("cdrf_ambient_sh1", "cdrf_ambient_sh", "cdrf_ambient_sh3")]
    assert alu[0] < alu[1] < alu[2] < 200
    assert t["lambert_sh"].alu < t["cdrf_ambient_sh"].alu  # the curvature costs something over plain irradiance
    circle = shader_cost.instruction_count("cdrf_ambient_sh", "circle")
    assert circle.ops.get("exp") == 1 and "FDiv" not in circle.ops  # closed forms: one exp, no division


def test_bad_function_or_domain():
    with pytest.raises(InputError):
        shader_cost.instruction_count("cdrf_nothing")
    with pytest.raises(InputError):
        shader_cost.instruction_count("cdrf_eval", "sphere")


@needs_tools
def test_material_model_terms_cost_what_their_structure_says():
    """A material model's table costs the shader what one Gaussian per channel does (three fetches, no sigma
    to form); the transmission adds one exp, one pow and one division per channel and the thickness fetch."""
    t = shader_cost.cost_table(("cdrf_shade_png", "cdrf_shade_profile_png", "cdrf_transmission",
                                "profile+transmission", "none"))
    fetch = "ImageSampleExplicitLod"
    assert t["cdrf_shade_png"].ops[fetch] == t["cdrf_shade_profile_png"].ops[fetch] == 3
    assert t["cdrf_shade_profile_png"].alu_scalar <= t["cdrf_shade_png"].alu_scalar
    tr = t["cdrf_transmission"]
    assert fetch not in tr.ops and tr.ops["exp"] == tr.ops["pow"] == tr.ops["FDiv"] == 1
    both = t["profile+transmission"]
    assert both.ops[fetch] == 4
    # the sum of its parts and the vec3 addition that joins them (the thickness fetch is no ALU)
    assert both.alu_scalar == t["cdrf_shade_profile_png"].alu_scalar + tr.alu_scalar + 3

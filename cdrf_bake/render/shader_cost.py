"""Instruction cost of the snippet's functions: SPIR-V instructions after inlining and optimisation.

A shader's cost on a real GPU depends on its compiler; this counts what every Vulkan/D3D driver is
handed instead, so the functions compare with each other on one scale.  Each function is called by
a small GLSL 450 fragment shader (:data:`CALLS`: inputs from a uniform block and samplers, so nothing
folds to a constant), compiled by ``glslangValidator -V``, optimised by ``spirv-opt -O`` (everything
inlined into ``main``, dead code removed) and disassembled by ``spirv-dis``.

Counts (:class:`Cost`): ``total``, every instruction of ``main`` except labels (loads of the inputs,
their shuffles and the output store included, as a real shader pays them); ``alu``, the arithmetic
ones (``OpF*`` arithmetic and comparisons, ``OpDot``, ``OpVectorTimesScalar``, ``OpSelect`` and the
GLSL.std.450 calls); ``alu_scalar``, those weighted by their result's components (a vec3 multiply
counts 3, the slots it takes on a scalar GPU); ``ops``, how many of each named kind worth a line in a cost table (``exp``,
``FDiv``, ``ImageSample``...).  The wrapper's own share is that of :data:`CALLS`'s ``"none"``
(the inputs written straight out), listed beside the others.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from collections import Counter
from pathlib import Path
from typing import NamedTuple

from cdrf_bake.core.errors import DependencyError, InputError, ShaderError

_WRAPPER = """#version 450
layout(binding = 0) uniform sampler2D lut;
layout(binding = 1) uniform sampler2D lut_rgb;
layout(std140, binding = 2) uniform Inputs {{ vec4 shu[16]; vec4 nn; vec4 sg; float s1; float ndl; }};
layout(location = 0) out vec4 frag;
{snippet}
{extra}
void main() {{
    vec3 n = nn.xyz;
    vec3 c4[4] = vec3[4](shu[0].xyz, shu[1].xyz, shu[2].xyz, shu[3].xyz);
    vec3 c9[9] = vec3[9](shu[0].xyz, shu[1].xyz, shu[2].xyz, shu[3].xyz, shu[4].xyz, shu[5].xyz, shu[6].xyz,
                         shu[7].xyz, shu[8].xyz);
    vec3 c16[16];
    for (int i = 0; i < 16; ++i) c16[i] = shu[i].xyz;
    frag = {call};
}}
"""

# plain Lambert (irradiance) from L2 coefficients, the engines' usual ambient: Ramamoorthi and Hanrahan's
# A_l(0) times the same basis, for the comparison
_LAMBERT_SH = """
vec3 lambert_sh(vec3 sh[9], vec3 n)
{
    return 0.886226925 * sh[0] + 1.02332671 * (sh[1] * n.y + sh[2] * n.z + sh[3] * n.x)
         + 0.858085531 * (sh[4] * (n.x * n.y) + sh[5] * (n.y * n.z) + sh[7] * (n.x * n.z))
         + 0.247707956 * sh[6] * (3.0 * n.z * n.z - 1.0) + 0.429042765 * sh[8] * (n.x * n.x - n.y * n.y);
}
"""

#: name -> the wrapper's output expression (GLSL)
CALLS = {
    "none": "vec4(n + c4[1] + c9[5] + c16[12] + sg.xyz, s1 + ndl)",
    "cdrf_eval": "vec4(cdrf_eval(lut, ndl, s1))",
    "cdrf_eval_rgb": "vec4(cdrf_eval_rgb(lut, ndl, sg.xyz), 1.0)",
    "cdrf_analytic": "vec4(cdrf_analytic(ndl, s1))",
    "cdrf_sh_bands": "cdrf_sh_bands(s1)",
    "cdrf_ambient_sh1": "vec4(cdrf_ambient_sh1(c4, n, sg.xyz), 1.0)",
    "cdrf_ambient_sh": "vec4(cdrf_ambient_sh(c9, n, sg.xyz), 1.0)",
    "cdrf_ambient_sh3": "vec4(cdrf_ambient_sh3(c16, n, sg.xyz), 1.0)",
    "lambert_sh": "vec4(lambert_sh(c9, n), 1.0)",
    "cdrf_ambient_env": "vec4(cdrf_ambient_env(lut, n, sg.xyz), 1.0)",
    # a bake's direct light, from the curvature PNG's texel: one Gaussian per channel (the generic table), a
    # material model's table, the transmission term, and the table with the term and its thickness fetch
    "cdrf_shade_png": "vec4(cdrf_shade_png(lut, ndl, shu[9], sg.xyz, shu[10].xyz, shu[11].xyz, shu[12].xyz), 1.0)",
    "cdrf_shade_profile_png": "vec4(cdrf_shade_profile_png(lut_rgb, ndl, shu[9], shu[10].xyz, shu[11].xyz, "
                              "shu[12].xyz), 1.0)",
    "cdrf_transmission": "vec4(cdrf_transmission(s1, ndl, shu[13].xyz, shu[14].xyz, shu[15].xyz), 1.0)",
    "profile+transmission": "vec4(cdrf_shade_profile_png(lut_rgb, ndl, shu[9], shu[10].xyz, shu[11].xyz, shu[12].xyz)"
                            " + cdrf_transmission(textureLod(lut, sg.xy, 0.0).g, ndl, shu[13].xyz, shu[14].xyz, "
                            "shu[15].xyz), 1.0)",
}
#: the CALLS that need the snippet of a material model's table with a transmission term
_PROFILE_CALLS = ("cdrf_shade_profile_png", "cdrf_transmission", "profile+transmission")
_ALU = re.compile(r"^Op(F(Add|Sub|Mul|Div|Negate|Mod|Rem|Ord\w+|Unord\w+)|Dot|VectorTimesScalar|"
                  r"MatrixTimes\w+|Select|ExtInst)$")
_NAMED = ("FDiv", "Select", "ImageSampleExplicitLod", "ImageSampleImplicitLod")


class Cost(NamedTuple):
    """total / alu: instructions of main (see the module docstring); alu_scalar: the alu ones weighted by
    their result's components (a vec3 multiply is 3: the slots of a scalar GPU); ops: named kinds and
    GLSL.std.450 calls."""

    total: int
    alu: int
    alu_scalar: int
    ops: dict


def _tools() -> dict:
    tools = {t: shutil.which(t) for t in ("glslangValidator", "spirv-opt", "spirv-dis")}
    missing = [t for t, p in tools.items() if p is None]
    if missing:
        raise DependencyError(f"the instruction count needs {', '.join(missing)} on PATH "
                              "(apt install glslang-tools spirv-tools)")
    return tools


def _run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise ShaderError(f"{Path(cmd[0]).name} failed (exit {proc.returncode}):\n{proc.stdout}{proc.stderr}")
    return proc.stdout


def count_main(disassembly: str) -> Cost:
    """The :class:`Cost` of ``main`` in ``spirv-dis`` output (after ``spirv-opt -O`` it holds everything)."""
    ext_names = dict(re.findall(r"^\s*(%\w+) = OpExtInstImport \"(\S+)\"", disassembly, re.M))
    names = dict(re.findall(r"^\s*OpName (%\w+) \"(\w+)\"", disassembly, re.M))
    widths = {v: int(n) for v, n in re.findall(r"^\s*(%\w+) = OpTypeVector %\w+ (\d+)", disassembly, re.M)}
    body, inside = [], False
    for line in disassembly.splitlines():
        words = line.split()
        if "OpFunction" in words and not inside:
            fid = words[0]
            inside = names.get(fid, fid) == "main"
            continue
        if inside:
            if "OpFunctionEnd" in words:
                break
            body.append(words)
    ops, total, alu, scalar = Counter(), 0, 0, 0
    for words in body:
        op = next((w for w in words if w.startswith("Op")), None)
        if op is None or op == "OpLabel":
            continue
        total += 1
        if _ALU.match(op):
            alu += 1
            i = words.index(op)
            scalar += widths.get(words[i + 1], 1) if words[1] == "=" else 1
        if op == "OpExtInst":
            i = words.index("OpExtInst")
            if ext_names.get(words[i + 2], "").startswith("GLSL.std.450"):
                ops[words[i + 3].lower()] += 1
        elif op[2:] in _NAMED:
            ops[op[2:]] += 1
    return Cost(total, alu, scalar, dict(sorted(ops.items())))


def instruction_count(function: str, domain: str = "line") -> Cost:
    """The :class:`Cost` of one :data:`CALLS` entry, the snippet generated for ``domain`` (generic LUT defaults)."""
    from cdrf_bake.model.shaders import ShaderOptions, generate

    if function not in CALLS:
        raise InputError(f"function must be one of {', '.join(CALLS)} (got {function!r})")
    luts = ()
    if domain == "circle":
        from cdrf_bake.model.lut import LutOptions, bake_generic

        luts = (bake_generic(LutOptions(width=16, height=16, domain="circle"), measure=False),)
    elif domain != "line":
        raise InputError(f"domain must be line or circle (got {domain!r})")
    if function in _PROFILE_CALLS:
        luts = luts + (_profile_table(domain),)
    source = _WRAPPER.format(snippet=generate(ShaderOptions("glsl"), luts),
                             extra=_LAMBERT_SH if function == "lambert_sh" else "", call=CALLS[function])
    tools = _tools()
    with tempfile.TemporaryDirectory(prefix="cdrf-cost-") as tmp:
        src, spv, opt = (Path(tmp) / n for n in ("cost.frag", "cost.spv", "cost.opt.spv"))
        src.write_text(source)
        _run([tools["glslangValidator"], "-V", "-S", "frag", "-o", str(spv), str(src)])
        _run([tools["spirv-opt"], "-O", str(spv), "-o", str(opt)])
        return count_main(_run([tools["spirv-dis"], str(opt)]))


def cost_table(functions=tuple(CALLS), domain: str = "line") -> dict[str, Cost]:
    """``{function: Cost}`` for ``functions`` (default: every :data:`CALLS` entry)."""
    return {f: instruction_count(f, domain) for f in functions}


def _profile_table(domain: str):
    """A small material table of a model with a transmission term: its snippet has the profile glue and
    cdrf_transmission (the wrapper passes their inputs as uniforms, so the values do not fold)."""
    from dataclasses import replace

    from cdrf_bake.model.cdrf import DEON_SKIN
    from cdrf_bake.model.lut import LutOptions, bake_material
    from cdrf_bake.model.transmission import Transmission

    model = replace(DEON_SKIN, transmission=Transmission((0.3, 1.0, 5.0), (8e-3, 3e-3, 1e-3), (1.5, 1.2, 0.6)))
    return bake_material(model, 500.0, LutOptions(width=16, height=8, domain=domain), measure=False)

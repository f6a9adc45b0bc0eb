"""``cdrf-bake shader``: write the portable GLSL/HLSL CDRF snippet."""

from __future__ import annotations

import sys

from cdrf_bake.cli.common import emit


def add_parser(sub) -> None:
    s = sub.add_parser("shader", help="write the portable GLSL/HLSL CDRF snippet",
                       description="Write the CDRF shader snippet (no #version line; include it).")
    s.add_argument("--lang", choices=("glsl", "hlsl"), default="glsl", help="(default %(default)s)")
    s.add_argument("--lut", action="append", metavar="LUT.exr",
                   help="bake this LUT's ranges in as constants (a generic and/or a material table)")
    s.add_argument("--uniforms", action="store_true", help="ranges as uniforms (GLSL) or a cbuffer (HLSL)")
    s.add_argument("-o", "--output", required=True, help="output file, or - for stdout")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=run)


def run(args) -> int:
    from cdrf_bake.model.shaders import ShaderOptions, generate
    from cdrf_bake.core.files import write_text
    from cdrf_bake.io.lutfile import read_lut

    luts = tuple(read_lut(p) for p in (args.lut or []))
    text = generate(ShaderOptions(lang=args.lang, uniforms=args.uniforms), luts)
    if args.output == "-":
        sys.stdout.write(text)
        return 0
    write_text(args.output, text)
    emit(args, f"wrote {args.output} ({args.lang}, {len(text.splitlines())} lines)",
          {"output": str(args.output), "lang": args.lang, "luts": [str(p) for p in (args.lut or [])]})
    return 0

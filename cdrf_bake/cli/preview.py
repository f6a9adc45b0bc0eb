"""``cdrf-bake preview``: render a baked asset (Lambert beside CDRF) to PNG."""

from __future__ import annotations

from cdrf_bake.cli.common import add_camera_args, camera_options, emit


def add_parser(sub) -> None:
    v = sub.add_parser("preview", help="render a baked asset (Lambert beside CDRF) to PNG",
                       description="Headless moderngl render of a baked asset (OUTDIR or its .glb) with the "
                       "emitted GLSL snippet, its LUT and curvature texture.")
    v.add_argument("input", metavar="ASSET", help="bake output folder or its .glb/.gltf")
    v.add_argument("-o", "--output", required=True, help="output .png (tonemapped)")
    add_camera_args(v, "figure1: Lambert beside CDRF (default)")
    v.add_argument("--exposure", type=float, help="multiplier before tonemapping (default 1)")
    v.add_argument("--linear", metavar="FILE.exr", help="also write linear radiance (RGB + A mask, float)")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    v.set_defaults(func=run)


def run(args) -> int:
    from cdrf_bake.io.exr import write_exr
    from cdrf_bake.core.files import check_output
    from cdrf_bake.render.preview import PreviewOptions, render_asset, tonemap, write_png
    from cdrf_bake.geometry.tangents import vertex_tangents
    from cdrf_bake.io.gltf_read import load_asset

    opts = camera_options(args, exposure=PreviewOptions().exposure if args.exposure is None else args.exposure)
    check_output(args.output, (".png",))
    if args.linear:
        check_output(args.linear, (".exr",))
    asset, image, lut = load_asset(args.input, tangent_frame=vertex_tangents)
    r = render_asset(asset, image, lut, opts)
    write_png(args.output, tonemap(r.image, opts.exposure))
    if args.linear:
        write_exr(args.linear, {"R": r.image[..., 0], "G": r.image[..., 1], "B": r.image[..., 2],
                                "A": r.mask.astype("float32")}, {"cdrf:content": "linear radiance, no tonemap"},
                  precision="float")
    emit(args, f"wrote {args.output} ({opts.size[0]}x{opts.size[1]}, {opts.layout})"
          + (f" and {args.linear}" if args.linear else ""),
          {"output": str(args.output), "linear": args.linear, "size": list(opts.size), "layout": opts.layout,
           "covered_pixels": int(r.mask.sum())})
    return 0

"""``cdrf-bake preview``: render a baked asset (Lambert beside CDRF) to PNG, under a directional light
or an environment (``--env``: the flags of the option table's preview entries)."""

from __future__ import annotations

from cdrf_bake.cli.common import add_camera_args, camera_options, emit


def _env_arguments(v) -> None:
    from cdrf_bake.cli.bake import add_option
    from cdrf_bake.pipeline.options import BY_NAME
    from cdrf_bake.render.preview import ENV_FLAGS

    for name in ENV_FLAGS:
        add_option(v, BY_NAME[name])
    v.add_argument("--json", action="store_true", help="print one JSON object")


def add_parser(sub) -> None:
    from cdrf_bake.cli.bake import later

    v = sub.add_parser("preview", help="render a baked asset (Lambert beside CDRF) to PNG",
                       description="Headless moderngl render of a baked asset (OUTDIR or its .glb) with the "
                       "emitted GLSL snippet, its LUT and curvature texture; under a directional light, or an "
                       "environment's spherical harmonics (--env) through the snippet's cdrf_ambient_sh.")
    v.add_argument("input", metavar="ASSET", help="bake output folder or its .glb/.gltf")
    v.add_argument("-o", "--output", required=True, help="output .png (tonemapped)")
    add_camera_args(v, "figure1: Lambert beside CDRF (default)")
    v.add_argument("--exposure", type=float, help="multiplier before tonemapping (default 1)")
    v.add_argument("--linear", metavar="FILE.exr", help="also write linear radiance (RGB + A mask, float)")
    v.add_argument("--check", action="store_true", help="with --env: compare the CDRF panel's ambient with the CPU: "
                   "the exact SH shading (model.ambient.shade_sh) and the kernel integrated over every texel of the "
                   "map (the SH truncation), at 128 covered pixels; printed (and in --json)")
    later(v, _env_arguments)  # the option table imports the stages' modules
    v.set_defaults(func=run)


def run(args) -> int:
    from cdrf_bake.core.files import check_output
    from cdrf_bake.io.envmap import load_env
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.io.exr import write_exr
    from cdrf_bake.render.preview import ENV_FLAGS, PreviewOptions, env_fields, render_asset, tonemap, write_png
    from cdrf_bake.geometry.tangents import vertex_tangents

    opts = camera_options(args, exposure=PreviewOptions().exposure if args.exposure is None else args.exposure,
                          **env_fields({k: getattr(args, k) for k in ENV_FLAGS}))
    if args.check and opts.env is None:
        from cdrf_bake.core.errors import InputError

        raise InputError("--check compares the environment light with the CPU: give --env")
    check_output(args.output, (".png",))
    if args.linear:
        check_output(args.linear, (".exr",))
    env = load_env(opts.env) if opts.env is not None else None  # before the asset: a bad map fails fast
    asset, image, lut = load_asset(args.input, tangent_frame=vertex_tangents)
    thickness, thickness_from = _thickness(args.input, asset, lut)
    r = render_asset(asset, image, lut, opts, environment=env, thickness=thickness)
    trans = r.stats.get("transmission")
    if trans is not None and thickness_from is not None:
        trans = {**trans, "thickness_from": thickness_from}
    write_png(args.output, tonemap(r.image, opts.exposure))
    if args.linear:
        attrs = {"cdrf:content": "linear radiance, no tonemap"}
        if env is not None:
            attrs["cdrf:environment"] = f"{env.name}, L{opts.env_bands} SH x {opts.env_intensity:g}, rotated " \
                f"{opts.env_rotate:g} deg" + (", and the directional light" if r.stats["env"]["light"] else "")
        write_exr(args.linear, {"R": r.image[..., 0], "G": r.image[..., 1], "B": r.image[..., 2],
                                "A": r.mask.astype("float32")}, attrs, precision="float")
    check = _check(args, asset, image, lut, opts, env, r)
    lit = "" if env is None else f", lit by {env.name} (L{opts.env_bands} SH" + \
        (" and the light)" if r.stats["env"]["light"] else ")")
    emit(args, f"wrote {args.output} ({opts.size[0]}x{opts.size[1]}, {opts.layout}{lit})"
          + (f" and {args.linear}" if args.linear else "") + ("" if check is None else "\n" + _check_text(check))
          + ("" if trans is None else f"\ntransmission: {trans['note']}"
             + (f" (thickness map: {thickness_from})" if thickness_from else "")),
          {"output": str(args.output), "linear": args.linear, "size": list(opts.size), "layout": opts.layout,
           "covered_pixels": int(r.mask.sum()), "env": r.stats.get("env"),
           "env_sh": None if r.env_sh is None else r.env_sh.tolist(), "check": check, "transmission": trans})
    return 0


def _thickness(path, asset, lut):
    """(thickness map, where from) when the asset's material model has a transmission term, else (None, None):
    only then is the map read (cdrf_bake.render.preview_thickness.load_thickness)."""
    from cdrf_bake.model.shaders import transmission_of
    from cdrf_bake.render.preview_thickness import load_thickness

    if lut is None or lut.v_axis != "curvature" or transmission_of(lut) is None:
        return None, None
    return load_thickness(path, asset)


def _check(args, asset, image, lut, opts, env, r) -> dict | None:
    """``--check``: the ambient against the CPU (cdrf_bake.render.envlight.check), on a render without
    the directional light (a second one if the light shone)."""
    from dataclasses import replace

    from cdrf_bake.render import envlight
    from cdrf_bake.render.preview import render_asset

    if not args.check:
        return None
    if r.stats["env"]["light"]:
        r = render_asset(asset, image, lut, replace(opts, light_dir=None), environment=env)
    domain = lut.domain if lut is not None else (asset.lut or {}).get("domain", "line")
    return envlight.check(r, env.image, domain, model=envlight.mixture(lut), sigma0_m=asset.sigma0_m)


def _check_text(c: dict) -> str:
    if "shade_sh_max" not in c:
        return "check: no covered pixel"
    w, h = c["map"]
    text = (f"check (CDRF ambient, {c['samples']} of {c['pixels']} pixels): vs shade_sh (exact A_l, same L{c['bands']} "
            f"SH) max {c['shade_sh_max']:.2g}; vs the kernel over every texel ({w}x{h}) max "
            f"{c['brute_force_max']:.3g}, RMS {c['brute_force_rms']:.3g} (SH truncation; mean "
            f"{c['reference_mean']:.3g})")
    return text + (f"; Lambert ambient vs that RMS {c['lambert_rms']:.3g}" if "lambert_rms" in c else "")

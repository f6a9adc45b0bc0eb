"""``cdrf-bake view``: the asset in a browser with live sigma0 (served on 127.0.0.1), or its screenshot."""

from __future__ import annotations

from cdrf_bake.cli.common import add_camera_args, camera_options, emit


def add_parser(sub) -> None:
    from cdrf_bake.cli.bake import later

    v = sub.add_parser("view", help="view a baked asset in the browser, tuning sigma0 live (or --screenshot)",
                       description="Serve a page on 127.0.0.1 that shows the asset with three.js and cdrf.js: orbit "
                       "controls, CDRF/Lambert toggle, a movable light, sigma0 sliders per channel and the "
                       "--sigma0 flag to copy; --env lights it with an environment's SH through the CDRF. "
                       "--screenshot renders the page in headless Chromium with the camera of `cdrf-bake "
                       "preview` and exits.")
    v.add_argument("input", metavar="ASSET", help="bake output folder or its .glb/.gltf")
    v.add_argument("--port", type=int, help="port on 127.0.0.1 (default 8765; --screenshot: any free port)")
    v.add_argument("--screenshot", metavar="PNG", help="render the page headless to this .png and exit")
    v.add_argument("--lut", metavar="LUT.exr", help="shade with this generic LUT instead of the asset's own "
                   "(e.g. a batch's --shared-lut table)")
    v.add_argument("--curvature", choices=("png", "exr"), default="png",
                   help="curvature texture the page reads: png = the GLB's embedded 16-bit PNG (default), "
                   "exr = the curvature.exr sidecar (EXRLoader)")
    add_camera_args(v, "screenshot layout: figure1 = Lambert beside CDRF (default), cdrf = CDRF alone")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    later(v, _env_arguments)  # the option table imports the stages' modules
    v.set_defaults(func=run)


def _env_arguments(v) -> None:
    """--env and its flags, from the option table's preview entries (as ``preview`` has them): the page
    lights the asset with a three.js LightProbe of the map's L2 SH, shaded through the CDRF."""
    from cdrf_bake.cli.bake import add_option
    from cdrf_bake.pipeline.options import BY_NAME
    from cdrf_bake.render.preview import ENV_FLAGS

    for name in ENV_FLAGS:
        add_option(v, BY_NAME[name])


def run(args) -> int:
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.core.files import check_output
    from cdrf_bake.render import view
    from cdrf_bake.render.preview import write_png

    from cdrf_bake.render.preview import ENV_FLAGS, env_fields

    opts = camera_options(args, **env_fields({k: getattr(args, k) for k in ENV_FLAGS}))
    if args.port is not None and not 0 <= args.port <= 65535:
        raise InputError(f"--port must be from 0 to 65535 (got {args.port})")
    env = None
    if opts.env is not None:  # before the asset: a bad map fails fast
        from cdrf_bake.io.envmap import load_env

        env = load_env(opts.env)
    asset = view.find_asset(args.input, args.lut)
    if args.screenshot:
        check_output(args.screenshot, (".png",))
        image, info = view.screenshot(asset, opts, port=args.port or 0, curvature=args.curvature, env=env)
        write_png(args.screenshot, image)
        emit(args, f"wrote {args.screenshot} ({opts.size[0]}x{opts.size[1]}, {opts.layout}, headless Chromium; "
             f"curvature {info.get('curvature')}, {info.get('lut')}{f'; env {env.name}' if env else ''})"
             + (f"\ntransmission: {info['transmission']['note']}" if info.get("transmission") else ""),
             {"output": str(args.screenshot), "size": list(opts.size), "layout": opts.layout, "page": info,
              "env": str(env.name) if env else None})
        return 0
    server = view.serve(asset, view.page_config(asset, opts, screenshot=False, curvature=args.curvature, env=env),
                        view.DEFAULT_PORT if args.port is None else args.port, env)
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    emit(args, f"serving {asset.folder / asset.gltf} at {url} (Ctrl-C stops)", {"url": url})
    try:
        server.done.wait()
    finally:
        server.shutdown()
        server.server_close()
    return 0

"""``cdrf-bake env-chain``: an environment map prefiltered by the CDRF kernel, one level per sigma, as
the EXR that the snippet's ``cdrf_ambient_env`` samples (cdrf_bake.model.ambient_env, docs/ambient.md)."""

from __future__ import annotations

from cdrf_bake.cli.common import emit


def add_parser(sub) -> None:
    a = sub.add_parser("env-chain", help="prefilter an environment map for cdrf_ambient_env (one blurred level "
                                         "per sigma, one EXR texture)")
    a.add_argument("env", metavar="ENV", help="lat-long environment: a built-in name (courtyard, sky) or .hdr/.exr")
    a.add_argument("-o", "--output", required=True, metavar="CHAIN.exr", help="the chain texture to write")
    a.add_argument("--domain", choices=("line", "circle"), default="line", help="CDRF blur domain (default line)")
    a.add_argument("--precision", choices=("half", "float"), default="half",
                   help="EXR storage (default %(default)s; half refuses radiance above 65504)")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=run)


def run(args) -> int:
    import time

    from cdrf_bake.io.envchain import bake_chain_file
    from cdrf_bake.io.envmap import load_env
    from cdrf_bake.model.ambient_env import STATED_ERROR_TEXT, EnvChainOptions

    env = load_env(args.env)
    t0 = time.perf_counter()
    chain = bake_chain_file(env.image, args.output, EnvChainOptions(domain=args.domain), args.precision)
    seconds = time.perf_counter() - t0
    rows, cols = chain.texture.shape[:2]
    o = chain.options
    text = (f"wrote {args.output}: {o.levels} levels of {2 * o.height} x {o.height} ({cols} x {rows} texels, "
            f"{args.precision}), sigma 0 to {o.sigma_max:g} rad, {o.domain} domain, from {env.name} "
            f"({env.image.shape[1]} x {env.image.shape[0]}) in {seconds:.1f} s\n"
            f"sample it with the snippet's cdrf_ambient_env (clamp or repeat sampler, bilinear, no mips); "
            f"error: {STATED_ERROR_TEXT}")
    emit(args, text, {"output": str(args.output), "levels": o.levels, "level_size": [2 * o.height, o.height],
                      "texels": [cols, rows], "sigmas": [float(s) for s in chain.sigmas], "domain": o.domain,
                      "precision": args.precision, "environment": env.name, "seconds": round(seconds, 3)})
    return 0

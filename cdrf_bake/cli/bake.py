"""``cdrf-bake bake``: its parser, built from the option table, and the command.

Every flag of the option table (cdrf_bake.pipeline.options.OPTIONS) is a flag here, named after
the option (``texture_size`` -> ``--texture-size``) with the table's type, choices and help;
the flags that are not bake options (output, config file, cache, lock, JSON) are declared here.
"""

from __future__ import annotations

import json

from cdrf_bake.core.errors import InputError

DESCRIPTION = ("Load, repair, estimate curvature on the full-resolution mesh, simplify, unwrap, bake the curvature "
               "textures, size the LUT to the scene, export glTF/USD, the GLSL/HLSL snippets and a preview, and write "
               "OUTDIR/manifest.json. Every option also has a --config TOML key (the flag name with underscores); "
               "flags win.")


def add_option(parser, option) -> None:
    """``option`` (cdrf_bake.pipeline.options.Option) as a flag of ``parser``; its value None when not given."""
    from cdrf_bake.pipeline.options import help_text

    extra = dict(option.flag)
    flags = extra.pop("flags", (option.flag_name,))
    if "action" not in extra:
        if option.type is not str:
            extra["type"] = option.type
        if option.choices:
            extra["choices"] = option.choices
    parser.add_argument(*flags, dest=option.name, help=help_text(option), **extra)


def later(parser, build) -> None:
    """``build(parser)`` when the command is parsed or its help shown, if the parser can defer it
    (``arguments``: the option table imports the stages' modules); else now."""
    defer = getattr(parser, "arguments", None)
    if defer is not None:
        defer(build)
    else:
        build(parser)


def _options(parser) -> None:
    from cdrf_bake.pipeline.options import OPTIONS

    for option in OPTIONS:
        add_option(parser, option)


def add_parser(sub):
    b = sub.add_parser("bake", help="mesh -> game-ready asset: curvature textures, LUT, glTF/USD, shaders, preview",
                       description=DESCRIPTION)
    b.add_argument("input", help="mesh file")
    b.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (created)")
    b.add_argument("--config", metavar="BAKE.toml", help="options file; keys = flag names with underscores")
    later(b, _options)
    b.add_argument("--depfile", help="also write a Make/Ninja depfile here")
    b.add_argument("--no-cache", action="store_true", help="compute every stage (default: reuse stage results "
                   "cached by content hash, and the unchanged files of OUTDIR)")
    b.add_argument("--cache-dir", help="stage cache folder (default $CDRF_BAKE_CACHE_DIR, else $XDG_CACHE_HOME/cdrf-bake/stages)")
    b.add_argument("--lock-timeout", type=float, metavar="SECONDS",
                   help="give up (exit 4) if another cdrf-bake writing OUTDIR has not finished by then "
                   "(default: wait; 0: fail at once)")
    b.add_argument("--json", action="store_true", help="one JSON object per line: stage events (progress with "
                   "done, total and eta_s among them), then the result")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress display on a terminal (warnings and the "
                   "summary still print)")
    b.set_defaults(func=run)
    return b


def config(args, names):
    """The BakeConfig of ``args``: the --config file's options overlaid by the flags in ``names`` given."""
    from cdrf_bake.pipeline.options import BakeConfig

    values = BakeConfig.from_toml(args.config) if args.config else {}
    return BakeConfig().with_overrides(values).with_overrides({k: getattr(args, k) for k in names})


def run(args) -> int:
    from cdrf_bake.cli.common import coded, warn
    from cdrf_bake.core.supervise import stage_recorder
    from cdrf_bake.core.progress import StageDisplay, message
    from cdrf_bake.pipeline.cache import StageCache
    from cdrf_bake.pipeline.manifest import done_event, summary
    from cdrf_bake.pipeline.options import NAMES
    from cdrf_bake.pipeline.plan import resolve, stages_run
    from cdrf_bake.pipeline.run import run_bake

    plan = resolve(config(args, NAMES))
    if args.lock_timeout is not None and not args.lock_timeout >= 0:
        raise InputError(f"--lock-timeout must be >= 0 seconds (got {args.lock_timeout:g})")
    cache = None if args.no_cache else StageCache(args.cache_dir)

    def on_event(event: dict) -> None:
        if args.json:
            print(json.dumps(event, sort_keys=True), flush=True)
        elif event.get("event") == "warning":
            warn(args, [coded(event)])
        elif event.get("event") == "waiting":
            message(f"cdrf-bake: waiting for another cdrf-bake writing {args.output} ({event['holder']})")

    record = stage_recorder()
    with StageDisplay(len(stages_run(plan))) as bar:
        manifest = run_bake(args.input, args.output, plan, on_event=lambda e: (record(e), on_event(e)),
                            progress=bar, depfile=args.depfile,
                            extra_deps=(args.config,) if args.config else (), cache=cache,
                            lock_timeout=args.lock_timeout)
    if args.json:
        print(json.dumps(done_event(manifest, args.output), sort_keys=True))
    else:
        print(summary(manifest, args.input, args.output))
    return 0

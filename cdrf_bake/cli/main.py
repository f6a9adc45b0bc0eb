"""The ``cdrf-bake`` program: the parser, dispatch to the command modules, and the one place where
errors become exit codes.

Each command lives in its own module of this folder (``add_parser(sub)`` and ``run(args)``).
Every error a user can cause ends as one line on stderr and an exit code from
``cdrf_bake.core.errors`` (2 input, 3 missing dependency, 4 write error, 64 usage);
no traceback unless CDRF_BAKE_DEBUG=1.  Heavy modules are imported inside the
commands (or when a command's arguments are declared, ``Parser.arguments``) so
``cdrf-bake --help`` starts instantly.  ``entry`` runs ``bake`` under the crash
supervisor (cdrf_bake.core.supervise).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

from cdrf_bake import __version__
from cdrf_bake.cli import batch, curvature, fit, inspect, lut, materials, preview, shader, simplify
from cdrf_bake.cli.common import EXIT_INTERNAL, EXIT_USAGE, UNITS, LazyChoices
from cdrf_bake.cli.common import Parser as _Parser
from cdrf_bake.cli.common import coded as _coded
from cdrf_bake.cli.common import warn as _warn
from cdrf_bake.core.errors import CdrfError, InputError
from cdrf_bake.core.supervise import stage_recorder as _stage_recorder

SUPERVISED = ("bake",)  # commands whose in-process native code (embree, OpenEXR, usd-core, moderngl) can crash

# --- bake and tradeoff ----------------------------------------------------------

_BAKE_FLAGS = ("material", "sigma0", "units", "quality", "error_budget", "lut_clamp", "outputs", "simplifier", "target_faces", "scales", "uv", "chart_padding",
               "texels_per_unit", "brute_force",
               "texture_size", "supersample", "padding", "transfer", "cage", "precision", "lut_size", "lut_tolerance", "domain", "formats",
               "preview", "preview_size", "light_dir", "view_dir")


def cmd_bake(args) -> int:
    from cdrf_bake.pipeline.cache import StageCache
    from cdrf_bake.pipeline.run import BakeConfig, resolve, run_bake, stages_run
    from cdrf_bake.core.progress import Progress

    values = BakeConfig.from_toml(args.config) if args.config else {}
    cli = {k: getattr(args, k) for k in _BAKE_FLAGS}
    plan = resolve(BakeConfig().with_overrides(values).with_overrides(cli))
    if args.lock_timeout is not None and not args.lock_timeout >= 0:
        raise InputError(f"--lock-timeout must be >= 0 seconds (got {args.lock_timeout:g})")
    cache = None if args.no_cache else StageCache(args.cache_dir)

    def on_event(event: dict) -> None:
        if args.json:
            print(json.dumps(event, sort_keys=True), flush=True)
        elif event.get("event") == "warning":
            _warn(args, [_coded(event)])
        elif event.get("event") == "waiting":
            sys.stderr.write(f"cdrf-bake: waiting for another cdrf-bake writing {args.output} ({event['holder']})\n")
            sys.stderr.flush()

    record = _stage_recorder()
    with Progress("bake", len(stages_run(plan))) as bar:
        manifest = run_bake(args.input, args.output, plan, on_event=lambda e: (record(e), on_event(e)),
                            progress=bar, depfile=args.depfile,
                            extra_deps=(args.config,) if args.config else (), cache=cache,
                            lock_timeout=args.lock_timeout)
    if manifest.get("up_to_date"):
        if args.json:
            print(json.dumps({"event": "done", "output": str(args.output), "outputs": manifest["outputs"],
                              "up_to_date": True, "cached": list(manifest["timings"]), "timings": {},
                              "warnings": manifest["warnings"]}, sort_keys=True))
        else:
            print(f"up to date: {args.output} (input, options and outputs unchanged; no stage ran)")
        return 0
    t = manifest["timings"]
    lines = [f"baked {args.input} -> {args.output} in {sum(t.values()):.1f} s "
             f"(material {plan.material}, sigma0 {'/'.join(f'{s * 1e3:.3g}' for s in plan.sigma0_m)} mm)"]
    st = manifest["stats"]
    sim, unw, bk, me = st["simplify"], st["unwrap"], st["bake"], st["measure"]
    lines += [f"  simplify       {sim['faces_in']} -> {sim['faces_out']} faces, Hausdorff max "
              f"{sim['hausdorff_max_rel']:.2g} of the diagonal",
              f"  unwrap         {unw['method']}: {unw['charts']} charts, utilization {unw['utilization']:.2f}, "
              f"L2 stretch {unw['stretch_l2']:.3f}, {unw['flipped_faces']} flipped, {unw['overlap_texels']} overlapping texels",
              f"  bake           {bk['size']}^2 x{bk['supersample']}, {bk['covered_texels']} covered texels, "
              f"{bk['texels_per_second'] / 1e6:.2f} M texels/s"]
    if "lut" in st:
        lu = st["lut"]
        lines.append(f"  LUT            {lu['width']}x{lu['height']} {lu['precision']}, sigma up to {lu['v_max']:.3g} rad "
                     f"({lu['clamp']} of the texels; scene max {lu['sigma_scene_max']:.3g}, "
                     f"{100 * lu['clamped_texel_fraction']:.2g} % clamped, costing at most {lu['clamp_error_max']:.2g})")
    lines.append(f"  error (p99)    shading {me['cdrf_p99']:.2g} ({me['shader']} shader: curvature "
                 f"{me['curvature_p99']:.2g}, LUT {me['lut_p99']:.2g}), geometric {me['geometric_p99']:.2g}"
                 + (f"; analytic shader {me['analytic_cdrf_p99']:.2g}" if "analytic_cdrf_p99" in me else ""))
    if "search" in st:
        se = st["search"]
        lines.append(f"  error budget   {se['error_budget']:g}: chose {se['texture_size']}^2 x{se['supersample']}, "
                     f"LUT {se['lut_size']} {se['lut_precision']}, clamp p{se['lut_clamp'][1]:g} -> shading p99 "
                     f"{se['cdrf_p99']:.2g}" + ("" if se["met"] else " (NOT within the budget: the best rung)"))
    if st.get("skipped"):
        lines.append(f"  skipped        {', '.join(st['skipped'])} (no requested output needs them)")
    lines += [f"  {role:<14} {o['file']}" for role, o in manifest["outputs"].items()]
    lines.append("  stages (s)     " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()))
    if manifest["cached"]:
        lines.append(f"  cached         {', '.join(manifest['cached'])} (inputs of those stages unchanged)")
    if args.json:
        print(json.dumps({"event": "done", "output": str(args.output), "outputs": manifest["outputs"],
                          "up_to_date": False, "cached": manifest["cached"],
                          "timings": t, "warnings": manifest["warnings"]}, sort_keys=True))
    else:
        print("\n".join(lines))
    return 0


_TRADEOFF_FLAGS = ("material", "sigma0", "units", "target_faces", "uv", "scales", "domain")


def cmd_tradeoff(args) -> int:
    from cdrf_bake.pipeline.run import BakeConfig, resolve
    from cdrf_bake.core.progress import Progress
    from cdrf_bake.studies.tradeoff import KNOBS, run_tradeoff

    values = BakeConfig.from_toml(args.config) if args.config else {}
    cfg = BakeConfig().with_overrides(values).with_overrides({k: getattr(args, k) for k in _TRADEOFF_FLAGS})
    resolve(cfg)  # validate before anything runs
    knobs = tuple(k.strip() for k in args.knobs.split(",") if k.strip()) if args.knobs else KNOBS

    def on_row(row):
        if args.json:
            print(json.dumps({"event": "setting", **row}, sort_keys=True, default=lambda v: None), flush=True)

    with Progress("tradeoff", 0) as bar:
        report = run_tradeoff(args.input, args.output, cfg, knobs, render_size=args.render_size, progress=bar,
                              on_row=on_row)
    out = Path(args.output)
    files = [str(out / n) for n in ("tradeoff.md", "tradeoff.csv", "pareto.png", "tradeoff.json")]
    if args.json:
        print(json.dumps({"event": "done", "output": str(out), "files": files, "settings": len(report["rows"])}))
        return 0
    from cdrf_bake.studies.plots import pareto_front

    print(f"measured {len(report['rows'])} settings of {args.input} -> {out}")
    for r in report["rows"]:
        print(f"  {r['setting']:<18} {r['wall_s']:6.1f} s  surface CDRF p99 {r['surface_cdrf_p99']:.2g}  "
              f"geometric p99 {r['surface_geometric_p99']:.2g}  render RMS {r['render_total_rms']:.2g}")
    print("  Pareto front (time vs CDRF p99): " + ", ".join(pareto_front(report["rows"], "surface_cdrf_p99")))
    print("  " + "\n  ".join(files))
    return 0


# --- parser ------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="cdrf-bake", description="Curvature-dependent reflectance (Kubo et al. 2010) asset pipeline.")
    p.add_argument("--version", action="version", version=f"cdrf-bake {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for command in (lut, shader, inspect, simplify, curvature):
        command.add_parser(sub)

    units = UNITS
    SIMPLIFIERS = LazyChoices("cdrf_bake.geometry.simplify", "SIMPLIFIERS")  # noqa: N806 (numpy: read when parsed)
    b = sub.add_parser("bake", help="mesh -> game-ready asset: curvature textures, LUT, glTF/USD, shaders, preview",
                       description="Load, repair, estimate curvature on the full-resolution mesh, simplify, "
                       "unwrap, bake the curvature textures, size the LUT to the scene, export glTF/USD, "
                       "the GLSL/HLSL snippets and a preview, and write OUTDIR/manifest.json. Every option "
                       "also has a --config TOML key (the flag name with underscores); flags win.")
    b.add_argument("input", help="mesh file")
    b.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (created)")
    b.add_argument("--config", metavar="BAKE.toml", help="options file; keys = flag names with underscores")
    b.add_argument("--material", help="material preset (default marble; see docs)")
    b.add_argument("--sigma0", help="sigma0 per channel with units, e.g. 2.2mm,1.8mm,1.5mm (one value: grey)")
    b.add_argument("--quality", choices=("draft", "balanced", "final"),
                   help="preset for the knobs marked (q) (default balanced); explicit flags win")
    b.add_argument("--error-budget", help="cheapest texture/LUT settings whose shading error measured on this "
                   "scene (p99, linear radiance) is within this, e.g. 5e-3")
    b.add_argument("--outputs", help="what to write: assets,textures,lut,shaders,preview (default all); "
                   "stages nothing needs do not run")
    b.add_argument("--target-faces", type=int, help="(q) faces of the simplified mesh (default 20000)")
    b.add_argument("--simplifier", choices=SIMPLIFIERS, help="(q) (default fast; quality with --uv keep, fast drops UVs)")
    b.add_argument("--texture-size", type=int, help="(q) curvature texture size, texels (default 1024)")
    b.add_argument("--scales", help="curvature scales, e.g. 0,2mm (default: the material's sigma0 values)")
    b.add_argument("--formats", help="comma-separated: glb, gltf, usd (=usda), usdc, usdz (default glb,usda)")
    b.add_argument("--uv", choices=("xatlas", "keep"), help="unwrap with xatlas, or keep valid input UVs (default xatlas)")
    b.add_argument("--chart-padding", type=int, help="texels between charts (default 4)")
    b.add_argument("--texels-per-unit", help="fixed texel density, texels per metre (default: fill the texture)")
    b.add_argument("--brute-force", action="store_const", const=True, help="xatlas brute-force packing (denser, 3-10x slower)")
    b.add_argument("--supersample", type=int, help="(q) N: NxN samples per texel (default 1)")
    b.add_argument("--padding", help="fill (whole background, mip-safe; default) or N texels of dilation")
    b.add_argument("--transfer", choices=("ray", "closest"), help="high->low lookup (default ray)")
    b.add_argument("--cage", help="ray reach with units, e.g. 2mm (default: 2x the simplification's Hausdorff distance)")
    b.add_argument("--precision", choices=("half", "float"), help="(q) EXR storage (default half)")
    b.add_argument("--lut-size", help="(q) LUT WxH (default 512x128)")
    b.add_argument("--lut-clamp", help="LUT sigma range: a percentile of the covered texels' sigma (default p99.9), "
                   "max, or radians")
    b.add_argument("--lut-tolerance", help="instead: the smallest LUT whose measured max error is <= this, e.g. 2e-3")
    b.add_argument("--domain", choices=("line", "circle"),
                   help="blur domain: line (the paper's; light blurred past pi is lost) or circle (conserves energy at large sigma)")
    b.add_argument("--no-preview", dest="preview", action="store_const", const=False, help="skip the preview render")
    b.add_argument("--preview-size", help="preview WxH (default 1024x512)")
    b.add_argument("--light-dir", help="preview light direction X,Y,Z (towards the light)")
    b.add_argument("--view-dir", help="preview camera direction X,Y,Z (where it looks)")
    b.add_argument("--units", choices=units, help="unit of OBJ/PLY/STL/OFF numbers (default m)")
    b.add_argument("--depfile", help="also write a Make/Ninja depfile here")
    b.add_argument("--no-cache", action="store_true", help="compute every stage (default: reuse stage results "
                   "cached by content hash, and the unchanged files of OUTDIR)")
    b.add_argument("--cache-dir", help="stage cache folder (default $XDG_CACHE_HOME/cdrf-bake/stages)")
    b.add_argument("--lock-timeout", type=float, metavar="SECONDS",
                   help="give up (exit 4) if another cdrf-bake writing OUTDIR has not finished by then "
                   "(default: wait; 0: fail at once)")
    b.add_argument("--json", action="store_true", help="one JSON object per line: stage events, then the result")
    b.set_defaults(func=cmd_bake)

    t = sub.add_parser("tradeoff", help="measure every speed/accuracy knob of the bake on a mesh: tables and a Pareto plot",
                       description="Bake the highest-quality setting and each knob alone changed from it "
                       "(faces, simplifier, curvature, texture size, supersample, LUT size and storage, LUT clamp, "
                       "analytic shader, transfer, the --quality presets); measure per-stage time, the surface "
                       "shading error against the source, the render error against the reference and the "
                       "Hausdorff error; write tradeoff.md, tradeoff.csv, tradeoff.json and pareto.png.")
    t.add_argument("input", help="mesh file")
    t.add_argument("-o", "--output", required=True, metavar="REPORT_DIR", help="report folder (created)")
    t.add_argument("--config", metavar="BAKE.toml", help="bake options file (material, units, ...)")
    t.add_argument("--material", help="material preset (default marble)")
    t.add_argument("--sigma0", help="sigma0 per channel with units (one value: grey)")
    t.add_argument("--units", choices=units, help="unit of OBJ/PLY/STL/OFF numbers (default m)")
    t.add_argument("--target-faces", type=int, help="faces of the reference low poly (default 20000)")
    t.add_argument("--uv", choices=("xatlas", "keep"), help="unwrap (default xatlas)")
    t.add_argument("--scales", help="curvature scales of the reference (default: the material's sigma0)")
    t.add_argument("--domain", choices=("line", "circle"), help="blur domain (default line)")
    t.add_argument("--knobs", help="comma-separated subset of: faces, simplifier, curvature, texture, supersample, "
                   "lut, precision, clamp, shader, transfer, presets (default all)")
    t.add_argument("--render-size", type=int, default=384, help="render size in pixels (default %(default)s)")
    t.add_argument("--json", action="store_true", help="one JSON object per setting, then the result")
    t.set_defaults(func=cmd_tradeoff)

    for command in (preview, fit, materials, batch):
        command.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_USAGE
    from cdrf_bake.core.progress import Progress

    enabled = Progress.enabled
    if getattr(args, "json", False):
        Progress.enabled = False
    try:
        return args.func(args)
    except CdrfError as e:
        sys.stderr.write(f"cdrf-bake: error[{e.code}]: {e}\n")
        return e.exit_code
    except KeyboardInterrupt:
        sys.stderr.write("cdrf-bake: interrupted\n")
        return 130
    except Exception as e:  # a bug: still one line, unless debugging
        if os.environ.get("CDRF_BAKE_DEBUG", "") not in ("", "0"):
            raise
        sys.stderr.write(f"cdrf-bake: error[E900]: internal error: {type(e).__name__}: {e} "
                         "(set CDRF_BAKE_DEBUG=1 for details)\n")
        return EXIT_INTERNAL
    finally:
        Progress.enabled = enabled  # main may be called again in one process (tests, batch.main)


def entry() -> int:
    """The ``cdrf-bake`` program: ``main``, with a ``bake`` run in a supervised child process
    (cdrf_bake.core.supervise: a signal death in native code is one line, E501, exit 6, and
    OUTDIR is as it was).  CDRF_BAKE_ISOLATE=0 runs in-process."""
    from cdrf_bake.core.supervise import entry as supervised

    return supervised(main, sys.argv[1:], SUPERVISED, clean_up=_clean_after)


def _clean_after(argv: list[str]) -> None:
    """Remove the staging folder a bake that died by a signal left beside its OUTDIR (if no other
    run holds OUTDIR's lock; else that run's own start-up cleans it)."""
    from cdrf_bake.pipeline import outdir as od
    from cdrf_bake.pipeline.run import check_outdir

    with contextlib.suppress(SystemExit, CdrfError, OSError):
        args = build_parser().parse_args(argv)
        out = check_outdir(Path(args.output))
        with od.locked(out, timeout=0):
            od.clean_leftovers(out)


if __name__ == "__main__":
    sys.exit(entry())

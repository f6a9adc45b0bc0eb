"""``cdrf-bake tradeoff``: its parser (the scene's options from the bake's option table) and the command."""

from __future__ import annotations

import json
from pathlib import Path

# the bake options that describe the scene; every other knob is what the report varies
OPTIONS = ("material", "sigma0", "profile", "burley", "units", "scale", "allow_refs", "target_faces", "uv", "scales",
           "domain")
DESCRIPTION = ("Bake the highest-quality setting and each knob alone changed from it (faces, simplifier, curvature, "
               "texture size, supersample, LUT size and storage, LUT clamp, analytic shader, transfer, the --quality "
               "presets, the material preset's fitted models); measure per-stage time, the surface shading error "
               "against the source, the render error against the reference and the Hausdorff error; write "
               "tradeoff.md, tradeoff.csv, tradeoff.json and pareto.png.")


def _arguments(t) -> None:
    from cdrf_bake.cli.bake import add_option
    from cdrf_bake.pipeline.options import BY_NAME
    from cdrf_bake.studies.tradeoff import KNOBS, MODEL_PHOTONS, RENDER_SIZE

    for name in OPTIONS:
        add_option(t, BY_NAME[name])
    t.add_argument("--knobs", help=f"comma-separated subset of: {', '.join(KNOBS)} (default all; model only for a "
                   "material preset: --material or --profile NAME)")
    t.add_argument("--render-size", type=int, default=RENDER_SIZE, help="render size in pixels (default %(default)s)")
    t.add_argument("--photons", type=int, default=MODEL_PHOTONS,
                   help="knob model: photons per simulated sphere and channel of the reference (default %(default)s, "
                        "a quarter of the presets' fit; cached)")
    t.add_argument("--json", action="store_true", help="one JSON object per setting, then the result")


def add_parser(sub):
    from cdrf_bake.cli.bake import later

    t = sub.add_parser("tradeoff", help="measure every speed/accuracy knob of the bake on a mesh: tables and a "
                       "Pareto plot", description=DESCRIPTION)
    t.add_argument("input", help="mesh file")
    t.add_argument("-o", "--output", required=True, metavar="REPORT_DIR", help="report folder (created)")
    t.add_argument("--config", metavar="BAKE.toml", help="bake options file (material, units, ...)")
    later(t, _arguments)  # the table and the report's knobs import numpy and the stages
    t.set_defaults(func=run)
    return t


def run(args) -> int:
    from cdrf_bake.cli.bake import config
    from cdrf_bake.core.progress import Progress
    from cdrf_bake.pipeline.plan import resolve
    from cdrf_bake.studies.plots import pareto_front
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.studies.tradeoff import default_knobs, run_tradeoff

    cfg = config(args, OPTIONS)
    resolve(cfg)  # validate before anything runs
    knobs = tuple(k.strip() for k in args.knobs.split(",") if k.strip()) if args.knobs else default_knobs(cfg)
    if args.photons < 1000:
        raise InputError(f"--photons must be >= 1000 (got {args.photons})")

    def on_row(row):
        if args.json:
            print(json.dumps({"event": "setting", **row}, sort_keys=True, default=lambda v: None), flush=True)

    with Progress("tradeoff", 0) as bar:
        report = run_tradeoff(args.input, args.output, cfg, knobs, render_size=args.render_size, progress=bar,
                              on_row=on_row, photons=args.photons)
    out = Path(args.output)
    files = [str(out / n) for n in ("tradeoff.md", "tradeoff.csv", "pareto.png", "tradeoff.json")]
    peak = peak_rss_mb()
    if args.json:
        print(json.dumps({"event": "done", "output": str(out), "files": files, "settings": len(report["rows"]),
                          "peak_rss_mb": peak}))
        return 0
    print(f"measured {len(report['rows'])} settings of {args.input} -> {out}"
          + ("" if peak is None else f" (peak memory {peak / 1e3:.2f} GB RSS)"))
    for r in report["rows"]:
        if r["knob"] == "ambient":  # the reference's bake shaded another way: its own numbers
            print(f"  {r['setting']:<18} ambient RMS {r['ambient_rms']:.2g}  max {r['ambient_max']:.2g}  "
                  f"{r['ambient_instructions']} scalar ALU instructions")
            continue
        if r["knob"] == "model":  # against the simulated spheres
            print(f"  {r['setting']:<18} {r['wall_s']:6.1f} s  spheres RMS {r['sphere_rms']:.2g}  scene RMS "
                  f"{r['scene_rms']:.2g} (lit {r['scene_rms_lit']:.2g}, {r['scene_covered']:.0%} covered)  "
                  f"table texels {r['lut_texels']}")
            continue
        print(f"  {r['setting']:<18} {r['wall_s']:6.1f} s  surface CDRF p99 {r['surface_cdrf_p99']:.2g}  "
              f"geometric p99 {r['surface_geometric_p99']:.2g}  render RMS {r['render_total_rms']:.2g}")
    bakes = [r for r in report["rows"] if r["knob"] not in ("ambient", "model")]
    print("  Pareto front (time vs CDRF p99): " + ", ".join(pareto_front(bakes, "surface_cdrf_p99")))
    if report.get("models", {}).get("pick"):
        m = report["models"]
        print(f"  model by measurement: {m['pick']} (bake --profile {m['material']}#{m['pick']})")
    print("  " + "\n  ".join(files))
    return 0


def peak_rss_mb() -> float | None:
    """This process's peak resident set size in MB (None where the platform does not say)."""
    try:
        import resource
    except ImportError:  # Windows
        return None
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return round(peak / (1e6 if sys.platform == "darwin" else 1e3), 1)

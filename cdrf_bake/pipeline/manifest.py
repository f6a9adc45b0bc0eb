"""The manifest of a bake (OUTDIR/manifest.json): building it, and its summary as ``bake`` prints it.

``options`` records the options as baked: the frozen plan (cdrf_bake.pipeline.plan) with
what the stages learned -- the curvature scales baked (merged into the finest where the mesh
cannot resolve them; ``requested_channel_scale`` keeps the plan's) and, with
``--error-budget``, the texture and LUT the search chose.  ``stats`` holds each stage's own
record, ``timings`` its seconds, ``cached`` the stages whose results were reused.
"""

from __future__ import annotations

from pathlib import Path

from cdrf_bake import __version__
from cdrf_bake.core.errors import code_of


def options_record(tuned, layout) -> dict:
    """The manifest's ``options``: ``tuned`` (the plan, or the budget search's choice) as a dict, with
    the scales the curvature stage's ``layout`` baked."""
    d = tuned.as_dict()
    d.update(scales_m=list(layout.scales_m), channel_scale=list(layout.channel_scale),
             requested_channel_scale=list(tuned.channel_scale))
    return d


def build_manifest(input_path: Path, options: dict, outputs: dict[str, tuple[str, str]], run, run_key: str,
                   files: dict) -> dict:
    """The manifest dict; outputs: role -> (file name, sha256); run: the run's timings, stats, warnings."""
    from cdrf_bake.core.files import sha256

    return {
        "tool": "cdrf-bake", "version": __version__,
        "input": {"path": str(input_path), "sha256": sha256(input_path)},
        "options": options,
        "outputs": {role: {"file": name, "sha256": digest} for role, (name, digest) in sorted(outputs.items())},
        "timings": run.timings,
        "cached": run.cached,
        "stats": run.stats,
        "warnings": [{"code": code_of(w), "message": str(w)} for w in run.warnings],
        "cache": {"run": run_key, "files": files},
    }


def done_event(manifest: dict, output) -> dict:
    """The last ``--json`` line of ``bake``."""
    if manifest.get("up_to_date"):
        return {"event": "done", "output": str(output), "outputs": manifest["outputs"], "up_to_date": True,
                "cached": list(manifest["timings"]), "timings": {}, "warnings": manifest["warnings"]}
    return {"event": "done", "output": str(output), "outputs": manifest["outputs"], "up_to_date": False,
            "cached": manifest["cached"], "timings": manifest["timings"], "warnings": manifest["warnings"]}


def summary(manifest: dict, input_path, output) -> str:
    """What ``bake`` prints when it is done: one line per stage that says what it did."""
    if manifest.get("up_to_date"):
        return f"up to date: {output} (input, options and outputs unchanged; no stage ran)"
    t, o = manifest["timings"], manifest["options"]
    lines = [f"baked {input_path} -> {output} in {sum(t.values()):.1f} s "
             f"(material {o['material']}, sigma0 {'/'.join(f'{s * 1e3:.3g}' for s in o['sigma0_m'])} mm)"]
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
    return "\n".join(lines)

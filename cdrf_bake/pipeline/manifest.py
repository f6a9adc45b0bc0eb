"""The manifest of a bake (OUTDIR/manifest.json): building it, and its summary as ``bake`` prints it.

It opens with ``use``: what a client needs and nothing else -- the file an engine loads, the
others, the shader snippets, the curvature texture and the LUT, and the asset's own vertex and
face counts (split where UVs or normals have seams; ``stats.simplify`` keeps the welded counts as
``welded_vertices_*``).  ``manifest_json`` writes it first, the rest sorted.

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
        "use": use_block({role: name for role, (name, _) in outputs.items()}, run.stats),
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


ASSET_ROLES = ("glb", "gltf", "usd", "usdc", "usdz")  # the first written is the one an engine loads


def use_block(outputs: dict[str, str], stats: dict) -> dict:
    """The manifest's ``use``: the outputs a client reads, by what it does with them (file names in OUTDIR)."""
    assets = [outputs[r] for r in ASSET_ROLES if r in outputs]
    use: dict = {}
    if assets:
        use["load"] = assets[0]
        use["assets"] = assets
        thick = "thickness_exr" in outputs  # then the volume slot is the thickness map's
        also = "KHR_materials_transmission's transmissionTexture" if thick else "KHR_materials_volume's thicknessTexture"
        use["how"] = ("load the asset; its material's extras.cdrf holds the CDRF parameters, and its "
                      f"KHR_materials_diffuse_transmission texture (also {also}) "
                      "is the curvature texture, read with TEXCOORD_n, n = extras.cdrf.curvature_texcoord "
                      "(docs/asset-schema.md); shade with the snippet, reading that texture and the LUT"
                      + ("; KHR_materials_volume's thicknessTexture (G) x thicknessFactor is the thickness map"
                         if thick else ""))
    shaders = {r: outputs[r] for r in ("glsl", "hlsl") if r in outputs}
    if shaders:
        use["shader"] = shaders
    for key, role in (("curvature_texture", "curvature_png"), ("curvature_exr", "curvature_exr"), ("lut", "lut"),
                      ("preview", "preview"), ("thickness_exr", "thickness_exr"), ("normal_map", "normal_png")):
        if role in outputs:
            use[key] = outputs[role]
    asset = stats.get("export") or {}
    if "vertices" in asset:
        use["vertices"], use["faces"] = asset["vertices"], asset["faces"]
    return use


def manifest_json(manifest: dict) -> str:
    """The manifest as OUTDIR/manifest.json holds it: ``use`` first (what a reader wants first) in its own
    order (use_block's: the file to load first), then every other key sorted, nested keys sorted (the
    same manifest, the same bytes)."""
    import json

    def ordered(v):
        if isinstance(v, dict):
            return {k: ordered(v[k]) for k in sorted(v)}
        if isinstance(v, list):
            return [ordered(x) for x in v]
        return v

    top = {"use": manifest["use"]} if "use" in manifest else {}
    top.update({k: ordered(manifest[k]) for k in sorted(manifest) if k != "use"})
    return json.dumps(top, indent=2) + "\n"


def done_event(manifest: dict, output) -> dict:
    """The last ``--json`` line of ``bake``."""
    if manifest.get("up_to_date"):
        return {"event": "done", "output": str(output), "outputs": manifest["outputs"], "up_to_date": True,
                "cached": list(manifest["timings"]), "timings": {}, "warnings": manifest["warnings"]}
    return {"event": "done", "output": str(output), "outputs": manifest["outputs"], "up_to_date": False,
            "cached": manifest["cached"], "timings": manifest["timings"], "warnings": manifest["warnings"]}


def _range_words(clamp: str) -> str:
    """How the LUT's range was chosen, for the summary: "p99.9 of the texels", "fixed", "the project LUT"."""
    if clamp == "project LUT":
        return "the --lut project table"
    return f"{clamp} of the texels" if clamp.startswith("p") else "fixed by --lut-clamp"


def summary(manifest: dict, input_path, output) -> str:
    """What ``bake`` prints when it is done: one line per stage that says what it did."""
    if manifest.get("up_to_date"):
        return f"up to date: {output} (input, options and outputs unchanged; no stage ran)"
    t, o = manifest["timings"], manifest["options"]
    model = (o.get("profile") or {}).get("model")
    blur = (f"profile {model['name']} ({o['profile']['lut']} table), channel widths " if model else "sigma0 ")
    lines = [f"baked {input_path} -> {output} in {sum(t.values()):.1f} s "
             f"(material {o['material']}, {blur}{'/'.join(f'{s * 1e3:.3g}' for s in o['sigma0_m'])} mm)"]
    st = manifest["stats"]
    sim, unw, bk, me = st["simplify"], st["unwrap"], st["bake"], st["measure"]
    lines += [f"  simplify       {sim['faces_in']} -> {sim['faces_out']} faces, Hausdorff max "
              f"{sim['hausdorff_max_rel']:.2g} of the diagonal",
              f"  unwrap         {unw['method']}: {unw['charts']} charts, utilization {unw['utilization']:.2f}, "
              f"L2 stretch {unw['stretch_l2']:.3f}, {unw['flipped_faces']} flipped, {unw['overlap_texels']} overlapping texels",
              f"  bake           {bk['size']}^2 x{bk['supersample']}, {bk['covered_texels']} covered texels, "
              f"{bk['texels_per_second'] / 1e6:.2f} M texels/s"]
    if "lut" in st and st["lut"].get("v_axis") == "curvature":
        lu = st["lut"]
        lines.append(f"  LUT            {lu['width']}x{lu['height']} {lu['precision']} RGB material table, "
                     f"|curvature| up to {lu['v_max']:.4g} 1/m ({_range_words(lu['clamp'])}; scene max "
                     f"{lu['kappa_scene_max']:.4g}, {100 * lu['clamped_texel_fraction']:.2g} % clamped, costing at "
                     f"most {lu['clamp_error_max']:.2g})")
    elif "lut" in st:
        lu = st["lut"]
        lines.append(f"  LUT            {lu['width']}x{lu['height']} {lu['precision']}, sigma up to {lu['v_max']:.3g} rad "
                     f"({_range_words(lu['clamp'])}; scene max {lu['sigma_scene_max']:.3g}, "
                     f"{100 * lu['clamped_texel_fraction']:.2g} % clamped, costing at most {lu['clamp_error_max']:.2g})")
    fit = (o.get("profile") or {}).get("fit")
    if fit is not None:  # the model's own error, beside which the bake's (against the model) is to be read
        lines.append(f"  model          {fit['model']}: RMS {'/'.join(f'{x:.2g}' for x in fit['rms'])} (lit side "
                     f"{'/'.join(f'{x:.2g}' for x in fit['rms_lit'])}) of the flat reflectance against the "
                     "simulated spheres it was fitted to; the shading error below is against the model")
    lines.append(f"  error (p99)    shading {me['cdrf_p99']:.2g} ({me['shader']} shader: curvature "
                 f"{me['curvature_p99']:.2g}, LUT {me['lut_p99']:.2g}), geometric {me['geometric_p99']:.2g}"
                 + (f"; analytic shader {me['analytic_cdrf_p99']:.2g}" if "analytic_cdrf_p99" in me else ""))
    if "normal_map_decision" in st:
        d = st["normal_map_decision"]
        lines.append("  normal map     " + (f"{d['size']}^2: geometric p99 {d['geometric_p99_without']:.2g} -> "
                                             f"{d['geometric_p99']:.2g} (over the bound {d['bound']:g} without it)"
                                             if d["normal_map"] else
                                             f"none: geometric p99 {d['geometric_p99_without']:.2g} "
                                             + ("within" if not d["candidates"] else "not lowered by a map; bound")
                                             + f" {d['bound']:g}"))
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

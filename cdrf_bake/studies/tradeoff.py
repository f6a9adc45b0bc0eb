"""``cdrf-bake tradeoff``: every speed/accuracy knob of the bake, measured on the user's own mesh.

One reference bake -- the highest-quality setting (REFERENCE below) -- and then
each knob alone changed from it (SWEEP), plus the three ``--quality`` presets.
For every setting:

* time: seconds per stage, each measured once when that stage first ran for
  the options it depends on (settings share load, curvature, low poly and
  unwrap through :class:`cdrf_bake.pipeline.stages.Stages`); ``wall`` is their sum, the
  time the setting takes as a bake of its own (export not included);
* surface error (cdrf_bake.analysis.measure, against the source's exact curvature and
  normal at 50 000 points, random lights): total / geometric / curvature / LUT
  parts, p50 / p95 / p99, and the curvature texture error p50 / p95 over those points,
  as the shader sees it (dsigma, radians) and in 1/m (dh);
* render error (cdrf_bake.analysis.compare): the moderngl render of the CDRF panel from the
  reference's camera under two lights (the preview's and one from the back left),
  against the reference render, the worse of the two kept: RMS, p99 and max of the
  total and its geometric and CDRF parts, linear radiance;
* geometric error: the simplification's Hausdorff distance (max and mean over the
  diagonal);
* the thickness map's cost (knob ``thickness``, cdrf_bake.geometry.thickness): its seconds (rays and
  bake, added to ``wall``) and the bytes of thickness.exr and the embedded PNG; the one-Gaussian CDRF
  does not read it, so its errors are the reference's;
* the normal map's cost and effect (knob ``normal``, cdrf_bake.geometry.normalmap; on at the
  reference's texture size, 512^2 and 1024^2 on the same atlas): its bake seconds (added to ``wall``)
  and the bytes of its 16-bit PNG, and the errors with the shading normal the map's (the surface and
  render errors of the asset as a glTF renderer shades it).
* ambient light (knob ``ambient``, cdrf_bake.studies.ambient): one row per way of shading the built-in
  environment -- Lambert (the SH irradiance), FaceWorks' three normals, the CDRF under L1, L2 and L3 SH,
  the CDRF-prefiltered environment chain -- with its error against the CDRF integrated over every pixel of the environment at AMBIENT_POINTS of
  the measure's points (the source's normal and sigma: the lighting model's own error) and the scalar
  ALU instructions of its shader function (SPIR-V, cdrf_bake.render.shader_cost); the bake is the
  reference's, so its other errors are too.

Outputs in REPORT_DIR: ``tradeoff.csv`` (one row per setting), ``tradeoff.md``
(the same table and the presets), ``pareto.png`` (wall time against error, the
Pareto front drawn) and ``tradeoff.json``.  Deterministic except the seconds.

Memory: :func:`sweep` keeps each row's numbers and what the rows compare against (the reference's
renders, load, curvature and simplify); every other result is freed once no later setting reads it
(cdrf_bake.pipeline.stages.Stages.retain), so the peak is one setting's bake, not the sum of them.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError, WriteError
from cdrf_bake.pipeline.options import QUALITY

RENDER_SIZE = 384
LIGHTS = (None, (-0.8, 0.3, -0.6))  # the preview's default light, and one from the back left (camera frame)
# the highest-quality setting: the final preset's knobs (cdrf_bake.pipeline.options.QUALITY), the LUT's sigma
# range up to the scene's maximum
REFERENCE = {**{k: QUALITY["final"][k] for k in ("simplifier", "texture_size", "supersample", "lut_size", "precision")},
             "lut_clamp": "max"}
KNOBS = ("faces", "simplifier", "curvature", "texture", "supersample", "lut", "precision", "clamp", "shader",
         "transfer", "thickness", "normal", "ambient", "model", "presets")
# photons per simulated sphere and channel of the model knob's reference: a quarter of the presets' fit (whose
# noise floor is 0.007-0.010 of Rd for skin1 at 1 M), so an uncached marble reference takes minutes, not ten
MODEL_PHOTONS = 250_000
AMBIENT_METHODS = ("lambert", "faceworks", "cdrf_sh1", "cdrf_sh2", "cdrf_sh3", "cdrf_env")
AMBIENT_POINTS = 1500
COLUMNS = ("setting", "knob", "value", "faces", "wall_s", "load_s", "curvature_s", "simplify_s", "unwrap_s",
           "bake_s", "lut_s", "hausdorff_max_rel", "hausdorff_mean_rel",
           "surface_total_p99", "surface_geometric_p99", "surface_cdrf_p99", "surface_curvature_p99",
           "surface_lut_p99", "dsigma_p50", "dsigma_p95", "dh_p50", "dh_p95",
           "render_total_rms", "render_total_p99", "render_total_max", "render_geometric_rms",
           "render_geometric_p99", "render_cdrf_rms", "render_cdrf_p99", "render_cdrf_max",
           "render_excluded_fraction", "lut_v_max", "lut_clamped_fraction", "thickness_s", "thickness_bytes",
           "normal_map_s", "normal_map_bytes", "ambient_rms", "ambient_max", "ambient_instructions",
           "lut_texels", "shader_fetches", "shader_alu", "sphere_rms", "scene_rms", "scene_p99", "scene_rms_lit",
           "scene_rms_curved", "scene_curved", "scene_dark_ratio", "scene_noise_rms", "scene_covered")


def settings(cfg, knobs=KNOBS) -> list[tuple[str, str, str, object, str]]:
    """(name, knob, value, plan, shader) for the reference and each knob alone; cfg: the user's BakeConfig."""
    from cdrf_bake.pipeline.plan import resolve, with_knobs

    from cdrf_bake.pipeline.options import DEFAULT_OUTPUTS

    # the reference and the knobs: the outputs as given (default: no normal map, its own knob); the
    # presets: as a bake with these options does them (the normal map where the measurement asks)
    ref_cfg = replace(cfg, quality=None, error_budget=None, outputs=cfg.outputs or ",".join(DEFAULT_OUTPUTS),
                      **REFERENCE)
    ref = resolve(ref_cfg)
    faces = ref.simplify.target_faces
    out = [("reference", "reference", "", ref, "lut")]

    def add(name, knob, value, plan, shader="lut"):
        if knob in knobs:
            out.append((name, knob, str(value), plan, shader))

    for div in (10, 4, 2):
        n = max(faces // div, 4)
        add(f"faces_{n}", "faces", n, replace(ref, simplify=replace(ref.simplify, target_faces=n).validate()))
    if ref.simplify.simplifier != "fast" and not ref.simplify.keep_uv:
        add("simplifier_fast", "simplifier", "fast", replace(ref, simplify=replace(ref.simplify, simplifier="fast")))
    if len(ref.scales_m) > 1 or ref.scales_m[0] != 0:
        add("scales_finest", "curvature", "scales 0", resolve(replace(ref_cfg, scales="0")))
    add("rings_2", "curvature", "finest fit on 2 rings", replace(ref, curvature=replace(ref.curvature, rings=2)))
    for n in (256, 512, 1024):
        add(f"texture_{n}", "texture", n, with_knobs(ref, texture_size=n))
    for n in (2, 4):
        add(f"supersample_{n}", "supersample", n, with_knobs(ref, supersample=n))
    for size in ("64x16", "128x32", "256x64", "512x128"):
        add(f"lut_{size}", "lut", f"{size} half", with_knobs(ref, lut_size=size, lut_precision="half"))
    add("lut_half", "precision", "half texture and LUT",
        replace(with_knobs(ref, lut_precision="half"), config=replace(ref.config, precision="half")))
    for clamp in (("percentile", 99.9), ("percentile", 99.0)):
        add(f"clamp_p{clamp[1]:g}", "clamp", f"p{clamp[1]:g}", replace(ref, lut_clamp=clamp))
    add("analytic", "shader", "analytic", ref, "analytic")
    add("transfer_closest", "transfer", "closest", replace(ref, bake=replace(ref.bake, transfer="closest")))
    for mode in ("normal", "cone"):
        add(f"thickness_{mode}", "thickness", mode, resolve(replace(ref_cfg, thickness=mode,
                                                                    outputs=",".join((*ref.outputs, "thickness")))))
    with_map = replace(ref, outputs=(*ref.outputs, "normal"))
    add("normal_on", "normal", f"on, {ref.bake.size}^2", with_map)
    for n in (512, 1024):
        if n != ref.bake.size:
            add(f"normal_{n}", "normal", f"on, {n}^2", replace(with_map, normal_map_size=n))
    for m in AMBIENT_METHODS:
        add(f"ambient_{m}", "ambient", m, ref)
    if "model" in knobs:  # each with what its bake needs: a transmission's thickness map
        from cdrf_bake.model import materials

        name = model_material(cfg)
        for kind in material_models(name):
            extra = ("thickness",) if materials.get(name).profile(kind).transmission is not None \
                and "thickness" not in ref.outputs else ()
            add(f"model_{kind}", "model", kind, resolve(replace(ref_cfg, profile=f"{name}#{kind}",
                                                                outputs=",".join((*ref.outputs, *extra)))))
    for q in ("draft", "balanced", "final"):
        add(f"preset_{q}", "presets", q, resolve(replace(cfg, quality=q, error_budget=None)))
    return out


def model_material(cfg) -> str:
    """The material preset whose fitted models the ``model`` knob bakes: --profile's preset (``skin1``,
    ``skin1#MODEL``), else --material's (its default); InputError where the scene's blur is not a preset's
    (--sigma0, --burley, a FIT.json or a built-in profile: no material to simulate the reference of)."""
    from cdrf_bake.model import materials
    from cdrf_bake.model.profiles import split_spec

    if cfg.sigma0 or cfg.burley:
        raise InputError("--knobs model: compares a material preset's fitted models against its simulated spheres; "
                         "--sigma0 and --burley name no material (use --material NAME or --profile NAME)")
    if cfg.profile is not None:
        name = split_spec(cfg.profile)[0]
        if name not in materials.MATERIALS:
            raise InputError(f"--knobs model: --profile {cfg.profile} is not a material preset's (a FIT.json or a "
                             "built-in profile has no material to simulate); use --material NAME or --profile NAME")
        return name
    return cfg.material or materials.DEFAULT_MATERIAL


def default_knobs(cfg) -> tuple[str, ...]:
    """Every knob, but ``model`` where the scene's blur is not a material preset's (model_material)."""
    try:
        model_material(cfg)
    except InputError:
        return tuple(k for k in KNOBS if k != "model")
    return KNOBS


def material_models(name: str) -> list[str]:
    """The preset's fitted models a bake can use, in order of shader cost (fit_profile.TIERS)."""
    from cdrf_bake.model import materials
    from cdrf_bake.physics.fit_profile import BAKEABLE

    fitted = (materials.get(name).fitted or {}).get("profiles") or {}
    return [k for k in BAKEABLE if k in fitted]


def run_tradeoff(input_path, outdir, cfg, knobs=KNOBS, render_size: int = RENDER_SIZE, progress=None,
                 on_row=None, photons: int = MODEL_PHOTONS) -> dict:
    """Bake, measure and render every setting; write the report files; return the report dict."""
    from cdrf_bake.pipeline.run import check_outdir
    from cdrf_bake.pipeline.stages import Stages

    unknown = sorted(set(knobs) - set(KNOBS))
    if unknown:
        raise InputError(f"--knobs: unknown {', '.join(unknown)} (use {', '.join(KNOBS)})")
    outdir = Path(outdir)
    todo = settings(cfg, knobs)
    if progress is not None:
        progress.total = len(todo)
    outdir = check_outdir(outdir)
    try:
        outdir.mkdir(exist_ok=True)
    except OSError as e:
        raise WriteError(f"cannot create {outdir}: {e.strerror or e}") from None
    st = Stages(input_path, allow_refs=todo[0][3].load.allow_refs)
    models = {"material": model_material(cfg), "photons": int(photons)} if "model" in knobs else None
    rows = sweep(st, todo, render_size, progress, on_row, models=models)
    report = {"input": str(input_path), "reference": {k: v for k, v in REFERENCE.items()},
              "render_size": render_size, "rows": rows, **({"models": models} if models else {})}
    write_report(outdir, report)
    return report


def sweep(st, todo, render_size: int = RENDER_SIZE, progress=None, on_row=None, evict: bool = True,
          models: dict | None = None) -> list[dict]:
    """The row of each setting of ``todo`` (:func:`settings`), measured on the stages ``st``, in order.

    What the rows compare against is kept: the reference's renders, and its load, curvature and
    simplify (the truth and the occlusion tolerance of every row).  With ``evict``, each row's
    results are freed once it is measured unless a later setting reads them (Stages.retain: a bake
    shared by later rows stays until the last of them); the memo is empty after the sweep.  Stages
    that settings share are still computed once, so the rows are the same either way.  models: the
    ``model`` rows' material and photons (:func:`run_tradeoff`); the first model row adds the simulated
    spheres and the shader tiers' costs (kept while the rows need them) and their radii (``radii_m``,
    ``fit_radii_m``, ``curved_m``); the sweep ends by adding the ``pick`` (model_error.pick)."""
    from cdrf_bake.analysis.compare import compare_renders

    rows, ref_renders, ref_plan, ambient = [], None, todo[0][3], {}
    for i, (name, knob, value, plan, shader) in enumerate(todo):
        if progress is not None:
            progress.note(name)
        plan, decided = st.decide_normal_map(plan)  # a preset's row: its normal map as its bake decides it
        if decided is not None and decided["normal_map"]:
            value += f", normal map {plan.normal_map_size or plan.bake.size}^2"
        if knob == "ambient" and ref_renders is not None:  # the reference's bake and shader: its renders
            renders = ref_renders
        elif knob == "model":  # measured against the simulated spheres, not against the reference's render
            renders = []
        else:
            renders = _renders(st, plan, shader, render_size, None if ref_renders is None else
                               [r.camera for r in ref_renders])
        if ref_renders is None:
            ref_renders = renders
        tol = _tolerance(st, plan, ref_plan)
        worst = None
        for r_ref, r in zip(ref_renders, renders):
            c = compare_renders(r_ref, r, tol, plan.lut.domain)
            if worst is None or _nan_max(c["total_rms"], c["cdrf_rms"]) > _nan_max(worst["total_rms"], worst["cdrf_rms"]):
                worst = c
        row = _row(st, name, knob, value, plan, shader, worst, ref_plan)
        if knob == "ambient":
            row.update(_ambient(st, ref_plan, value, ambient))
        if knob == "model":
            row.update(_model_figures(st, ref_plan, plan, models, progress))
        del renders, worst
        rows.append(row)
        if evict:
            later = todo[i + 1:]
            st.retain([p for *_, p, _ in later], [ref_plan] if later else [])
        if on_row is not None:
            on_row(row)
        if progress is not None:
            progress.step(name)
    if models is not None:  # what the rows compared against is done with; the pick is what they say
        from cdrf_bake.studies.model_error import pick

        models.pop("spheres", None)
        models.pop("costs", None)
        models["pick"] = pick([r for r in rows if r["knob"] == "model"])
    return rows


def _nan_max(*v) -> float:
    v = [x for x in v if not math.isnan(x)]
    return max(v) if v else -1.0


def _renders(st, plan, shader, size, cameras):
    """The CDRF panel under each light of LIGHTS, from ``cameras`` (None: framed on this asset)."""
    from cdrf_bake.pipeline.run import build_asset
    from cdrf_bake.render.preview import PreviewOptions, make_camera, render_asset

    baked, geo = st.bake(plan)
    lut = st.lut(plan)[0]
    loaded = st.load(plan)[0]
    asset = build_asset(st.input_path, plan, st.layout(plan), geo, lut, loaded.info, {})
    if "normal" in plan.outputs:  # shaded as the asset with its map is
        from cdrf_bake.pipeline.run import with_normal_map

        asset = with_normal_map(asset, st.normal_map(plan))
    out = []
    for i, light in enumerate(LIGHTS):
        opts = PreviewOptions(size=(size, size), layout="cdrf").validate()
        camera = cameras[i] if cameras is not None else make_camera(asset.positions, opts, asset.up_axis)[0]
        if light is not None:
            world = np.asarray(light) @ np.stack([camera.right, camera.up, -camera.forward])
            opts = replace(opts, light_dir=tuple(float(x) for x in world))
        out.append(render_asset(asset, baked.image, lut, opts, camera=camera, shader=shader))
    return out


def _tolerance(st, plan, ref_plan) -> float:
    """Fragments of the two renders farther apart than this are different surfaces (occlusion edges)."""
    src = st.source(plan)
    h = st.simplify(plan).stats.hausdorff_max + st.simplify(ref_plan).stats.hausdorff_max
    return float(max(2e-3 * src.bbox_diagonal, 2 * h))


def _row(st, name, knob, value, plan, shader, c, ref_plan) -> dict:
    lut_stats = st.lut(plan)[1]
    err = st.error(plan, shader, truth=ref_plan)  # one truth for every row: the reference's scales and transfer
    simp = st.simplify(plan).stats
    sec = st.stage_seconds(plan)
    row = {"setting": name, "knob": knob, "value": value, "faces": int(simp.faces_out),
           "wall_s": round(sum(sec.values()), 3), **{f"{s}_s": round(v, 3) for s, v in sec.items()},
           "hausdorff_max_rel": simp.hausdorff_max_rel, "hausdorff_mean_rel": simp.hausdorff_mean_rel,
           "dsigma_p50": err["dsigma_p50"], "dsigma_p95": err["dsigma_p95"],
           "dh_p50": err["dh_p50"], "dh_p95": err["dh_p95"],
           "lut_v_max": lut_stats["v_max"], "lut_clamped_fraction": lut_stats["clamped_texel_fraction"]}
    for part in ("total", "geometric", "cdrf", "curvature", "lut"):
        row[f"surface_{part}_p99"] = err[f"{part}_p99"]
    for part in ("total", "geometric", "cdrf"):
        for q in ("rms", "p99", "max"):
            row[f"render_{part}_{q}"] = None if c is None else c[f"{part}_{q}"]
    row["render_excluded_fraction"] = None if c is None else c["excluded_fraction"]
    if plan.thickness is not None:
        row["thickness_s"], row["thickness_bytes"] = _thickness_cost(st, plan)
        row["wall_s"] = round(row["wall_s"] + row["thickness_s"], 3)
    if "normal" in plan.outputs:
        from cdrf_bake.io.textures import encode_normal_png

        nm = st.normal_map(plan)
        row["normal_map_s"] = round(st.seconds[st._k_normal_map(plan)], 3)
        row["normal_map_bytes"] = len(encode_normal_png(nm.image))
        row["wall_s"] = round(row["wall_s"] + row["normal_map_s"], 3)
    return {k: row.get(k) for k in COLUMNS}


def _ambient(st, ref_plan, method: str, cache: dict) -> dict:
    """The ambient columns of ``method``'s row; every method's errors computed at the first of them."""
    from cdrf_bake.studies import ambient

    if "errors" not in cache:
        smp = st.shaded_samples(ref_plan, ref_plan)
        k = min(AMBIENT_POINTS, len(smp.true_normals))
        kappa = np.abs(smp.true_h[:k, list(ref_plan.channel_scale)])
        sigma = np.asarray(ref_plan.sigma0_m)[None, :] * kappa
        cache["errors"] = ambient.surface_table(ambient.environment(), smp.true_normals[:k], sigma,
                                                domain=ref_plan.lut.domain, methods=AMBIENT_METHODS,
                                                model=ref_plan.profile if ref_plan.material_table else None,
                                                kappa=kappa)
    e = cache["errors"][method]
    return {"ambient_rms": e["rms"], "ambient_max": e["max"], "ambient_instructions": ambient.instructions(method)}


def _model_figures(st, ref_plan, plan, models: dict, progress=None) -> dict:
    """The model columns of a ``model`` row (cdrf_bake.studies.model_error): its shader's cost and table's
    texels, its worst channel's error on the simulated spheres and on this scene.  The spheres are simulated
    at the first model row (the fit's radii and those the scene's flat parts need) and kept in ``models``."""
    from cdrf_bake.model import materials
    from cdrf_bake.core.threads import cpus, threads
    from cdrf_bake.physics.fit import default_radii, simulate_reference
    from cdrf_bake.studies import model_error
    from cdrf_bake.studies.model_costs import TIER_CALLS, costs

    smp = st.shaded_samples(ref_plan, ref_plan)
    theta = np.arccos(np.clip(np.einsum("nd,nd->n", smp.true_normals, smp.light), -1.0, 1.0))
    kappa = smp.true_h[:, list(ref_plan.channel_scale)]
    if "spheres" not in models:
        material = materials.get(models["material"])
        fit_radii = list((material.fitted or {}).get("radii_m") or default_radii(material))
        convex = kappa[np.all(kappa > 0, axis=1)]
        radii = model_error.scene_radii(fit_radii, convex.min(axis=1) if len(convex) else np.zeros(0))
        if progress is not None:
            progress.note(f"simulating {material.name} spheres ({len(radii)} radii)")
        models["spheres"] = model_error.SphereData.of(simulate_reference(material, radii, models["photons"],
                                                                         workers=threads(cpus())))
        models["radii_m"], models["fit_radii_m"] = list(radii), fit_radii
        models["curved_m"] = float(np.median(fit_radii))  # "curved": the parts smaller than the fit's middle sphere
    spheres = models["spheres"]
    model = plan.profile
    if "costs" not in models:
        models["costs"] = costs() or {}
    shader = models["costs"].get(TIER_CALLS[model_error.tier_of(plan.config.profile.rsplit("#", 1)[1])])
    scene = model_error.scene_error(model, spheres, theta, kappa, plan.lut.domain, models["curved_m"])
    worst = int(np.nanargmax(scene["rms"])) if scene["points"] else 0

    def high(v):  # the worst channel's, NaN where no point has the figure
        v = [x for x in v if math.isfinite(x)]
        return max(v) if v else float("nan")
    return {"lut_texels": plan.lut.width * plan.lut.height * (3 if plan.material_table else 1),
            "shader_fetches": None if shader is None else shader["fetches"],
            "shader_alu": None if shader is None else shader["alu_scalar"],
            "sphere_rms": max(model_error.sphere_error(model, spheres, models["fit_radii_m"], plan.lut.domain)),
            "scene_rms": scene["rms"][worst], "scene_p99": high(scene["p99"]), "scene_rms_lit": high(scene["rms_lit"]),
            "scene_rms_curved": high(scene["rms_curved"]), "scene_curved": scene["curved"],
            "scene_dark_ratio": scene["dark_ratio"][worst], "scene_noise_rms": high(scene["noise_rms"]),
            "scene_covered": scene["covered"]}


def _thickness_cost(st, plan) -> tuple[float, int]:
    """(seconds of the thickness rays and their bake, bytes of thickness.exr + the embedded PNG)."""
    import tempfile

    from cdrf_bake.io.textures import encode_thickness_png, write_thickness_exr

    res = st.thickness_bake(plan)
    seconds = st.seconds[st._k_thickness(plan)] + st.seconds[st._k_thickness_bake(plan)]
    png, _ = encode_thickness_png(res.image, res.coverage)
    with tempfile.TemporaryDirectory() as d:
        exr = Path(d) / "thickness.exr"
        write_thickness_exr(exr, res.image, res.coverage, plan.thickness.mode, plan.config.precision)
        size = exr.stat().st_size
    return round(seconds, 3), size + len(png)


# --- the report files ------------------------------------------------------------

def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.3g}" if v == 0 or 1e-3 <= abs(v) < 1e4 else f"{v:.2e}"
    return str(v)


def write_report(outdir: Path, report: dict) -> None:
    import csv
    import io
    import json

    from cdrf_bake.studies.plots import plot_pareto
    from cdrf_bake.core.files import write_text

    rows = report["rows"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow(["" if r[k] is None else (repr(r[k]) if isinstance(r[k], float) else r[k]) for k in COLUMNS])
    write_text(outdir / "tradeoff.csv", buf.getvalue())
    write_text(outdir / "tradeoff.md", report_markdown(report))
    write_text(outdir / "tradeoff.json", json.dumps(report, indent=2, sort_keys=True, default=_json) + "\n")
    plot_pareto(_bakes(rows), outdir / "pareto.png", title=Path(report["input"]).name)


def _bakes(rows: list[dict]) -> list[dict]:
    """The rows whose errors are against the reference's truth (the ambient rows shade the reference's bake;
    a model row's truth is its own model, its figures against the simulated spheres are a table of their own)."""
    return [r for r in rows if r["knob"] not in ("ambient", "model")]


def _json(v):
    if isinstance(v, float) and math.isnan(v):
        return None
    raise TypeError(type(v))


_MD_COLUMNS = (("setting", "setting"), ("faces", "faces"), ("wall_s", "wall s"), ("unwrap_s", "unwrap"),
               ("bake_s", "bake"), ("lut_s", "LUT"), ("hausdorff_max_rel", "Hausdorff max / diag"),
               ("surface_cdrf_p99", "surface CDRF p99"), ("surface_geometric_p99", "surface geometric p99"),
               ("dsigma_p50", "Δσ p50 (rad)"), ("dsigma_p95", "Δσ p95 (rad)"), ("render_total_rms", "render RMS"),
               ("render_total_p99", "render p99"), ("render_cdrf_p99", "render CDRF p99"),
               ("render_geometric_rms", "render geometric RMS"), ("lut_v_max", "LUT σ max"),
               ("thickness_s", "thickness s"), ("thickness_bytes", "thickness bytes"),
               ("normal_map_s", "normal map s"), ("normal_map_bytes", "normal map bytes"),
               ("ambient_rms", "ambient RMS"), ("ambient_max", "ambient max"),
               ("ambient_instructions", "ambient ALU (scalar SPIR-V)"))


def report_markdown(report: dict) -> str:
    rows = report["rows"]
    ref = report["reference"]
    lines = [f"# Speed/accuracy trade-off: {Path(report['input']).name}", "",
             "Reference (the highest-quality setting): " + ", ".join(f"{k} {v}" for k, v in ref.items())
             + ". Each row changes one knob from it; `preset_*` rows are `bake --quality`. Seconds per stage "
               "were measured once per distinct stage input (shared stages are not re-run), `wall` is their sum; "
               "they are single measurements, so differences of ~10 % are run-to-run noise (more on a busy machine). "
               "Surface errors: against the source's exact curvature and normal (p99 over 50 000 points and random "
               "lights); render errors: against the reference render from its camera, the worse of two lights. "
               "Linear radiance under a unit light; CDRF = curvature + LUT parts.", "",
             "| " + " | ".join(h for _, h in _MD_COLUMNS) + " |",
             "|" + "---|" * len(_MD_COLUMNS)]
    for r in rows:
        if r["knob"] != "model":
            lines.append("| " + " | ".join(_fmt(r[k]) for k, _ in _MD_COLUMNS) + " |")
    from cdrf_bake.studies.plots import pareto_front

    front = pareto_front(_bakes(rows), "surface_cdrf_p99")
    lines += ["", "Pareto front (wall time against surface CDRF p99): " + ", ".join(front) + ".", ""]
    if report.get("models"):
        from cdrf_bake.studies.model_error import markdown

        lines += markdown([r for r in rows if r["knob"] == "model"], report["models"], _fmt)
    return "\n".join(lines)

"""Running ``bake``: the stage recipe, the file stages, OUTDIR's swap, and the depfile.

    load -> repair -> curvature (full-resolution source; scales the mesh cannot resolve merged
         into the finest) -> simplify -> [search: --error-budget] -> unwrap
         -> bake (texels of the low poly <- source curvature) -> LUT (sigma range clamped at a
         percentile of the texels, or fixed; or the --lut project table, copied as is) -> measure (cdrf_bake.analysis.measure) -> export -> shaders -> preview
         -> manifest.json (cdrf_bake.pipeline.manifest; + depfile)

Only the stages the requested ``outputs`` need run (``stages_run``); the manifest lists the
others under ``stats.skipped``.  The options come from the option table
(cdrf_bake.pipeline.options) resolved once into a frozen plan (cdrf_bake.pipeline.plan); the
stages (cdrf_bake.pipeline.stages) read it, and what one learns (merged scales, the budget
search's choice) is its result, which the stages after it read.

``run_bake`` writes every output and the manifest into a staging folder beside
OUTDIR and swaps it in whole (cdrf_bake.pipeline.outdir) under OUTDIR's lock: a failed or
killed run leaves the previous OUTDIR as it was.  Stage results come from the
content-hash cache when their keys match (cdrf_bake.pipeline.cache); an unchanged run
does nothing.  Outputs are byte-identical for the same input and options; only
the manifest's ``timings`` and ``cached`` differ between runs.

Conventions: metres and 1/m everywhere; curvature positive where convex; the
shading channel c uses the curvature scale ``channel_scale[c]`` and
``sigma_c = sigma0_c * |H|`` (see cdrf_bake.io.asset).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from dataclasses import fields, replace
from pathlib import Path
from typing import Callable

from cdrf_bake.analysis.visibility import faint_warnings, visibility
from cdrf_bake.core.errors import InputError, WriteError, code_of, warning
from cdrf_bake.pipeline.current import intact as _intact, ours as _ours, previous as _previous, run_key as _run_key, stages_of
from cdrf_bake.pipeline.options import BakeConfig
from cdrf_bake.pipeline.plan import ON_REQUEST, STAGES, Plan, stages_run
from cdrf_bake.pipeline.stages import Layout, Stages, normal_warnings
from cdrf_bake.render.preview import ENV_FLAGS

# --- running -------------------------------------------------------------------

class _Run:
    """Timings, stats, warnings and events of one bake."""

    def __init__(self, on_event: Callable[[dict], None] | None, progress):
        from cdrf_bake.core.progress import StageMeter

        self.timings: dict[str, float] = {}
        self.stats: dict[str, dict] = {}
        self.warnings: list[str] = []
        self.cached: list[str] = []  # stages whose results came from the cache or the previous OUTDIR
        self.on_event = on_event or (lambda e: None)
        self.progress = progress  # a cdrf_bake.core.progress.StageDisplay, or None
        self.meter = StageMeter()

    @contextlib.contextmanager
    def stage(self, name: str, st: "Stages | None" = None):
        """Time the block as stage ``name``; report start and done (not done when it raises).  With
        ``st``, the stage counts as cached when it computed nothing; the block may also set
        ``self.cached`` itself (files reused from the previous OUTDIR)."""
        t0 = time.perf_counter()
        before = st.computed if st is not None else None
        self.on_event({"event": "stage", "stage": name, "status": "start"})
        self.meter.start(name)
        if self.progress is not None:
            self.progress.show(self.meter)
        yield
        dt = round(time.perf_counter() - t0, 4)
        self.timings[name] = dt
        if before is not None and st.computed == before and name not in self.cached:
            self.cached.append(name)
        self.on_event({"event": "stage", "stage": name, "status": "done", "seconds": dt,
                       "cached": name in self.cached})
        if self.progress is not None:
            self.progress.finish(name, dt, name in self.cached)

    def report(self, label: str | None = None, done: float | None = None, total: float | None = None,
               fine: bool = False) -> None:
        """The running stage's progress (cdrf_bake.core.progress.StageMeter.update): when due, one
        ``{"event": "progress"}`` and the terminal display redrawn."""
        if self.meter.update(label, done, total, fine):
            self.on_event(self.meter.event())
            if self.progress is not None:
                self.progress.show(self.meter)

    def warn(self, messages) -> None:
        for m in messages:
            if m not in self.warnings:
                self.warnings.append(m)
                self.on_event({"event": "warning", "code": code_of(m), "message": str(m)})


def run_bake(input_path: str | os.PathLike, outdir: str | os.PathLike, plan: Plan,
             on_event: Callable[[dict], None] | None = None, progress=None,
             depfile: str | os.PathLike | None = None, extra_deps: tuple = (),
             cache=None, lock_timeout: float | None = None) -> dict:
    """Run every stage of ``plan`` on ``input_path``; replace OUTDIR as a whole; return the manifest.

    on_event: called with one JSON-ready dict per stage start/end, warning, and progress of the running
        stage (cdrf_bake.core.progress.StageMeter.event: at most every REDRAW_S, and at each new label).
    progress: a cdrf_bake.core.progress.StageDisplay (terminal display), or None.
    depfile: also write a Make/Ninja depfile: every output depends on the input and ``extra_deps``.
    cache: a cdrf_bake.pipeline.cache.StageCache for the stage results, or None: then every stage runs and
        every file is written anew (no up-to-date check, no reuse of OUTDIR's files).
    lock_timeout: seconds to wait for another run holding OUTDIR (None: as long as it takes).

    When OUTDIR already holds this bake (same input bytes, options and code; every output's sha256
    as its manifest says), nothing runs and OUTDIR is not touched: the returned manifest has
    ``up_to_date`` set.  Otherwise export, shaders and preview reuse the previous OUTDIR's files
    when their own keys are unchanged.
    """
    from cdrf_bake.core.files import sha256
    from cdrf_bake.pipeline import outdir as od
    from cdrf_bake.pipeline.manifest import build_manifest

    input_path = Path(input_path)
    if not input_path.is_file():
        raise InputError(f"cannot read {input_path}: " + ("it is a folder" if input_path.is_dir() else "no such file"),
                         code="E101")
    if depfile is not None:
        from cdrf_bake.core.files import check_output

        check_output(depfile)
    given = Path(outdir)
    outdir = check_outdir(given)
    run = _Run(on_event, progress)
    st = stages_of(input_path, plan, cache)

    def waiting(holder: str) -> None:
        run.on_event({"event": "waiting", "holder": holder})

    with od.locked(outdir, lock_timeout, waiting):
        od.clean_leftovers(outdir)
        run_key = _run_key(st, input_path, plan)
        previous = _previous(outdir)
        old = previous if cache is not None else None  # no cache: compute and write everything
        if old is not None and old.get("cache", {}).get("run") == run_key and _intact(outdir, old):
            if depfile is not None:
                _depfile(depfile, given, old, input_path, extra_deps, plan.load.allow_refs)
            run.on_event({"event": "up_to_date", "output": str(outdir)})
            return {**old, "up_to_date": True}
        stage_dir = od.new_stage(outdir)
        try:
            reuse = _Reuse(outdir, old, stage_dir) if old is not None else None
            outputs, record, files = _stages(input_path, stage_dir, plan, run, st, reuse)
            manifest = build_manifest(input_path, record, {role: (name, sha256(stage_dir / name))
                                                           for role, name in outputs.items()}, run, run_key, files)
            from cdrf_bake.core.files import write_text
            from cdrf_bake.pipeline.manifest import manifest_json

            write_text(stage_dir / "manifest.json", manifest_json(manifest))
            od.carry_over(outdir, stage_dir, _ours(previous))
            od.sync(stage_dir)
            od.swap_in(stage_dir, outdir)
        finally:
            shutil.rmtree(stage_dir, ignore_errors=True)
        if depfile is not None:
            _depfile(depfile, given, manifest, input_path, extra_deps, plan.load.allow_refs)
    return manifest


def check_outdir(outdir: Path) -> Path:
    """OUTDIR as it will be written (a symlink's target); its parent made if needed.  WriteError
    if it is a file or its parent cannot be written (the staging folder and lock live there)."""
    if outdir.is_symlink() and outdir.is_dir():
        outdir = Path(os.path.realpath(outdir))
    if outdir.exists() and not outdir.is_dir():
        raise WriteError(f"cannot write {outdir}: it is a file, not a folder")
    outdir = Path(os.path.abspath(outdir))
    try:
        outdir.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WriteError(f"cannot create {outdir.parent}: {e.strerror or e}") from None
    if not os.access(outdir.parent, os.W_OK):
        raise WriteError(f"cannot write {outdir}: folder {outdir.parent} is not writable")
    if outdir.is_dir() and not os.access(outdir, os.W_OK):
        raise WriteError(f"cannot write {outdir}: folder is not writable")
    return outdir


class _Reuse:
    """The file stages (export, shaders, preview) of the previous OUTDIR, for a stage whose key is
    unchanged: its files are hard-linked into the new folder instead of being written again."""

    def __init__(self, outdir: Path, old: dict | None, stage_dir: Path):
        self.outdir, self.stage_dir = outdir, stage_dir
        self.files = (old or {}).get("cache", {}).get("files", {})
        self.old = old

    def take(self, name: str, k: str) -> dict | None:
        """The previous stage's record (outputs, warnings, stats) with its files linked in, or None."""
        rec = self.files.get(name)
        if not rec or rec.get("key") != k or not _intact(self.outdir, self.old, set(rec["outputs"])):
            return None
        try:
            for file in rec["outputs"].values():
                if not (self.stage_dir / file).exists():
                    os.link(self.outdir / file, self.stage_dir / file)
        except OSError:
            return None
        return rec


def _depfile(path, outdir: Path, manifest: dict, input_path: Path, extra_deps, allow=()) -> None:
    """Every output depends on the input, the files it refers to that may be read (``allow``:
    LoadOptions.allow_refs; cdrf_bake.pipeline.cache.input_dependencies) and ``extra_deps``."""
    from cdrf_bake.pipeline.cache import input_dependencies

    targets = [outdir / o["file"] for o in manifest["outputs"].values()] + [outdir / "manifest.json"]
    options = manifest.get("options") or {}
    files = [Path(options[k]["path"]) for k in ("project_lut", "env_map", "profile")  # --lut, --env FILE, --profile
             if (options.get(k) or {}).get("path")]
    deps = [input_path, *input_dependencies(input_path, allow), *map(Path, extra_deps)]
    write_depfile(path, sorted(targets), deps + files)


def write_depfile(path, targets: list[Path], deps: list[Path]) -> None:
    """Make/Ninja depfile: ``target ...: dep ...`` with spaces, # and $ escaped."""
    from cdrf_bake.core.files import write_text

    def esc(p: Path) -> str:
        return str(p).replace("\\", "\\\\").replace(" ", "\\ ").replace("#", "\\#").replace("$", "$$")

    text = " ".join(esc(t) for t in targets) + ": " + " ".join(esc(d) for d in deps) + "\n"
    with contextlib.suppress(OSError, UnicodeDecodeError):
        if Path(path).read_text(encoding="utf-8") == text:
            return  # unchanged: its mtime stays, so a build system sees no change
    write_text(path, text)


def _stages(input_path: Path, out: Path, plan: Plan, run: _Run, st: "Stages",
            reuse: _Reuse | None = None) -> tuple[dict[str, str], dict, dict]:
    """The recipe; each phase writes into ``out``.  ``plan`` is read, never changed: the stages after
    the curvature read its layout, those after the search its chosen options.  Returns the file names
    by role, the options as baked (cdrf_bake.pipeline.manifest.options_record) and the file stages'
    records (key, outputs, warnings, stats) for the next run's reuse."""
    from cdrf_bake.core.progress import phases

    todo = stages_run(plan)
    run.stats["skipped"] = [s for s in STAGES if s not in todo and s not in ON_REQUEST]
    run.warn(plan.material_warnings)
    with run.stage("load", st):  # load and repair
        loaded, repaired = st.load(plan, phases(run.report, (f"read {input_path.name}", "repair")))
        run.warn(loaded.info.warnings)
        # the load result is cached by content: the path is this run's input, not the one that filled the cache
        run.stats["load"] = {"info": {**loaded.info.as_dict(), "path": str(input_path)},
                             "repair": repaired.report.as_dict()}

    # the simplify and the unwrap read only the load: they run beside the curvature, in their own
    # worker processes (cdrf_bake.core.isolate) while its kernels run here; their stages below wait
    ahead = ("simplify",) if plan.error_budget is not None else ("simplify", "unwrap")
    thread = st.ahead(plan, ahead)
    try:
        return _after_load(input_path, out, plan, run, st, reuse, todo, loaded, ahead)
    finally:
        thread.join()


def _after_load(input_path: Path, out: Path, plan: Plan, run: _Run, st: "Stages", reuse, todo, loaded,
                ahead: tuple[str, ...]):
    """The stages after the load (see _stages)."""
    from cdrf_bake.core.progress import Passes, phases
    from cdrf_bake.geometry.curvature import scale_label
    from cdrf_bake.pipeline.cache import key as hash_key
    from cdrf_bake.pipeline.manifest import options_record

    with run.stage("curvature", st):  # on the full-resolution source
        parts = ["finest scale"] + [scale_label(s) for s in plan.curvature.scales if s > 0]
        passes = Passes(run.report, len(st.source(plan).vertices), parts)
        curv, _ = st.curvature(plan, passes.step, passes.chunk)
        run.warn(curv.warnings)
        layout = st.layout(plan)
        run.stats["curvature"] = {**curv.as_dict(), "merged_into_finest_m": list(layout.merged_m),
                                  "baked_scales_m": list(layout.scales_m)}

    with run.stage("simplify", st):
        simp = st.simplify(plan, phases(run.report, ("decimate", "hausdorff error")))
        run.warn(simp.stats.warnings)
        run.stats["simplify"] = _welded_named(simp.stats.as_dict())

    tuned = plan  # the stage options from here on: the plan's, or those the budget search chose
    if plan.error_budget is not None:
        with run.stage("search", st):
            searched = st.search(plan, _sub(run, "search"))
            run.stats["search"] = searched.stats
            tuned = searched.plan

    with run.stage("unwrap", st):
        if st.pending(tuned, "unwrap"):  # still running beside: meanwhile the bake's source gets ready here
            st.warm(tuned)
        unw = st.unwrap(tuned, _sub(run, "unwrap"))
        run.warn(unw.stats.warnings)
        run.stats["unwrap"] = unw.stats.as_dict()
    # simplify and unwrap ran beside the curvature: their timings are the waits, these their own seconds
    run.stats["beside_curvature"] = {"stages": list(ahead), "seconds": {
        n: st.seconds.get(getattr(st, f"_k_{n}")(plan if n == "simplify" else tuned), 0.0) for n in ahead}}

    with run.stage("bake", st):
        baked, geometry = st.bake(tuned, phases(run.report, ("rasterize", "transfer", "ring", "pad", "vertices")))
        run.warn(baked.stats.warnings)
        run.stats["bake"] = baked.stats.as_dict()
        run.stats["visibility"] = visibility(st.texel_sigma(tuned), tuned.lut.domain)
        run.warn(faint_warnings(run.stats["visibility"], loaded.info))
        if "thickness" not in todo and "normal_map" not in todo:
            st.release_texels()  # no map after the bake reads its lookups

    thick = None  # the thickness map's BakeResult (cdrf_bake.geometry.thickness), when --outputs asks for it
    if "thickness" in todo:
        with run.stage("thickness", st):
            per_vertex, tstats = st.thickness(tuned)
            thick = st.thickness_bake(tuned)
            run.warn(thick.stats.warnings)
            run.stats["thickness"] = {**tstats.as_dict(), "bake_seconds": round(thick.stats.seconds, 4)}

    normal = None  # the tangent-space normal map (cdrf_bake.geometry.normalmap.NormalMap): --outputs asks, or
    if "normal_map" in todo:  # the measurement decides (--outputs not given: Stages.decide_normal_map)
        with run.stage("normal_map", st):
            tuned, decided = st.decide_normal_map(tuned, _sub(run, "normal_map"))
            if decided is not None:
                run.stats["normal_map_decision"] = decided
            if "normal" in tuned.outputs:
                normal = st.normal_map(tuned, _sub(run, "normal_map"))
                run.warn(normal.stats.warnings)
                run.stats["normal_map"] = {"size": normal.image.shape[0], "covered_texels": normal.stats.covered_texels,
                                           "bake_seconds": round(normal.stats.seconds, 4), "png_bits": 16,
                                           "tangent_frame": "MikkTSpace"}

    lut = None
    if "lut" in todo:
        with run.stage("lut", st):
            lut, run.stats["lut"] = st.lut(tuned)

    with run.stage("measure", st):  # the shading error on the surface (cdrf_bake.analysis.measure)
        run.stats["measure"] = st.error(tuned, "lut" if lut is not None else "analytic", also_analytic=True)
        run.stats["normals"] = st.shading_source(tuned)[2]
        if plan.error_budget is not None and not run.stats["measure"]["cdrf_p99"] <= plan.error_budget:
            # the search's own measurement, or the asset's once its normal map shades it
            run.warn([warning("W170", f"--error-budget {plan.error_budget:g} not met: the best texture and LUT "
                              f"measured {run.stats['measure']['cdrf_p99']:.3g} (shading p99); the mesh or the "
                              "material limits it here")])
        run.warn(normal_warnings(run.stats["measure"], tuned, run.stats["normals"],
                                 st.shading_source(tuned, truth=True)[2], (simp.stats.faces_in, simp.stats.faces_out)))

    # the file stages: each keyed on what its files depend on; unchanged ones reuse the previous files
    root = (*st.root(), _safe_stem(input_path))
    keys = {"export": hash_key(*root, "export", _plan_key(tuned, drop=("preview", "light_dir", "view_dir",
                                                                       "preview_size", "env_map", *ENV_FLAGS)),
                               layout),
            "shaders": hash_key(*root, "shaders", st._k_lut(tuned)),
            "preview": hash_key(*root, "preview", _plan_key(tuned, drop=("formats", "outputs")), layout,
                                *(("normal_map",) if normal is not None else ()))}
    outputs, files, asset = {}, {}, None

    def file_stage(name, write):
        rec = reuse.take(name, keys[name]) if reuse is not None else None
        if rec is not None:
            run.cached.append(name)
            run.warn([warning(w["code"], w["message"]) for w in rec["warnings"]])
            if rec.get("stats") is not None:
                run.stats[name] = rec["stats"]
        else:
            n_warn = len(run.warnings)
            rec = {"key": keys[name], "outputs": write()}
            rec["warnings"] = [{"code": code_of(w), "message": str(w)} for w in run.warnings[n_warn:]]
            rec["stats"] = run.stats.get(name)
        outputs.update(rec["outputs"])
        files[name] = rec

    if "export" in todo:
        with run.stage("export"):
            def export():
                nonlocal asset
                from concurrent.futures import ThreadPoolExecutor

                with ThreadPoolExecutor(1, thread_name_prefix="cdrf-export") as background:
                    written, asset = _export(input_path, out, tuned, layout, baked, geometry, lut, loaded.info, run,
                                             thick, normal, background=background)
                run.stats["export"] = {"vertices": int(len(asset.positions)), "faces": int(len(asset.faces))}
                return written
            file_stage("export", export)

    if "shaders" in todo:
        with run.stage("shaders"):
            file_stage("shaders", lambda: _shaders(out, lut))

    if plan.preview is not None:
        with run.stage("preview"):
            def preview():
                a = asset if asset is not None else build_asset(input_path, tuned, layout, geometry, lut,
                                                                loaded.info, {})
                if normal is not None and a.normal_map is None:  # the preview shades with the map too
                    a = with_normal_map(a, normal)
                return _preview(out, tuned, a, baked.image, lut, run, thick)
            file_stage("preview", preview)
    return outputs, options_record(tuned, layout), files


def _welded_named(stats: dict) -> dict:
    """The simplify stats with its vertex counts named for what they are: of the welded mesh (one vertex
    per position), not of the exported asset (split at UV seams: ``stats.export``, ``use``)."""
    return {("welded_" + k if k in ("vertices_in", "vertices_out") else k): v for k, v in stats.items()}


def _plan_key(plan: Plan, drop: tuple[str, ...]) -> tuple:
    """The plan as a key, without the fields in ``drop`` (config fields, or Plan fields)."""
    cfg = replace(plan.config, **{f: None for f in drop if f in {x.name for x in fields(BakeConfig)}})
    rest = {f.name: getattr(plan, f.name) for f in fields(Plan) if f.name not in drop and f.name != "config"}
    return (cfg, tuple(sorted(rest.items())))


def _sub(run: _Run, stage: str):
    """A progress callback for the inner steps of a long stage (terminal display and --json events)."""
    def report(label: str) -> None:
        run.report(label=label)
    return report


def _export(input_path: Path, out: Path, plan: Plan, layout: Layout, baked, geo: dict, lut, info, run: _Run,
            thick=None, normal=None, *, background):
    """Write the requested files: textures (EXR + PNG), lut.exr, thickness.exr (``thick``: the thickness
    map's BakeResult, or None), normal.png (``normal``: the NormalMap, or None), and the assets (which need
    them as sidecars).  ``background`` (a one-thread executor) writes the EXRs and normal.png beside the rest
    (OpenEXR and zlib release the GIL): the same bytes as written one after the other."""
    from cdrf_bake.io.gltf import write_gltf
    from cdrf_bake.io.textures import encode_curvature_png, write_curvature_exr
    from cdrf_bake.io.usd import basecolor_name, basecolor_names, write_usd
    from cdrf_bake.core.files import write_bytes
    from cdrf_bake.io.lutfile import write_lut

    assets = "assets" in plan.outputs
    outputs, png, decode, exr_warnings, pending = {}, None, None, None, []
    if assets or "textures" in plan.outputs:
        outputs.update(curvature_exr="curvature.exr", curvature_png="curvature.png")
        exr_warnings = background.submit(write_curvature_exr, out / "curvature.exr", baked.image, baked.coverage,
                                         layout.scales_m, precision=plan.config.precision)
        pending.append(exr_warnings)
        png, decode = encode_curvature_png(baked.image, baked.coverage)
        write_bytes(out / "curvature.png", png)
    if assets or "lut" in plan.outputs:
        outputs["lut"] = "lut.exr"
        if plan.project_lut is not None:  # the project's file itself: byte-identical in every asset
            from cdrf_bake.pipeline.stages import project_lut_bytes

            write_bytes(out / "lut.exr", project_lut_bytes(plan.project_lut))
        else:
            write_lut(out / "lut.exr", lut)
    thickness_png = None
    if thick is not None:
        from cdrf_bake.io.textures import encode_thickness_png, write_thickness_exr

        outputs["thickness_exr"] = "thickness.exr"
        pending.append(background.submit(write_thickness_exr, out / "thickness.exr", thick.image, thick.coverage,
                                         plan.thickness.mode, precision=plan.config.precision))
    normal_png = None
    if normal is not None:
        from cdrf_bake.io.textures import encode_normal_png

        pending.append(background.submit(encode_normal_png, normal.image, out / "normal.png"))  # last: GLB needs it
        outputs["normal_png"] = "normal.png"
    asset = build_asset(input_path, plan, layout, geo, lut, info, dict(outputs), decode)
    if normal is not None:
        asset = with_normal_map(asset, normal)
    if thick is not None and png is not None:  # the asset embeds it beside the curvature PNG
        from dataclasses import replace

        thickness_png, factor = encode_thickness_png(thick.image, thick.coverage)
        asset = replace(asset, thickness_m=factor, thickness_mode=plan.thickness.mode)
    basecolor = basecolor_name(asset)  # the input's base colour images: embedded in glTF, sidecars of USD
    basecolors = set(basecolor_names(asset).values())
    written = {}
    for fmt in sorted(plan.formats, key=lambda f: f in ("glb", "gltf", "usdz")) if assets else ():
        name = f"{asset.name}.{fmt}"  # .usda/.usdc first: they need no texture bytes; .usdz packs the files
        if fmt in ("glb", "gltf", "usdz"):
            finished = [f.result() for f in pending]  # every texture written; normal.png's bytes
            normal_png = finished[-1] if normal is not None else None
        if fmt in ("glb", "gltf"):
            written[fmt] = write_gltf(out / name, asset, png, thickness_png, normal_png)  # the sidecar's bytes
        else:
            written[fmt] = write_usd(out / name, asset, curvature_png_name="curvature.png", basecolor=basecolor)
    for fmt in plan.formats if written else ():  # in the plan's order
        name = f"{asset.name}.{fmt}"
        outputs[fmt if fmt != "usda" else "usd"] = name
        for extra in (Path(p).name for p in written[fmt]):
            if extra != name:
                role = Path(extra).stem if extra in basecolors else f"{fmt}_{Path(extra).suffix[1:]}"
                outputs[role] = extra  # basecolor, basecolor_1, ...: the input's images beside the USD
    [f.result() for f in pending]  # raises what a background write raised
    run.warn(exr_warnings.result() if exr_warnings is not None else [])
    return outputs, asset


def build_asset(input_path: Path, plan: Plan, layout: Layout, geo: dict, lut, info, textures: dict, decode=None):
    """The ExportAsset of a bake (what export writes and the preview renders); layout: Stages.layout(plan).

    The input's own material (info.source_material) and UVs (geo["uv_material"], split with the
    curvature's by cdrf_bake.geometry.transfer.low_poly_vertices) are kept; its texture only where
    the low poly still has the UVs it is sampled with (the fast simplifier drops them).  ``color``
    is the input's base colour, else the preset's flat-slab reflectance (grey for --sigma0 alone).
    The input's scene graph (info.scene) comes with each face's part (geo["face_part"]) and each
    part's own material (info.part_materials).
    """
    from cdrf_bake.io.asset import ExportAsset
    from cdrf_bake.model.materials import fallback_color

    def sampled(m):  # a texture is kept only where the low poly still has the UVs it is sampled with
        return None if m is None else m.sampled(geo.get("material_uv", "none") != "none")
    source = sampled(info.source_material)
    scene = info.scene if "face_part" in geo else None
    color = tuple(float(c) for c in source.base_color[:3]) if source is not None else fallback_color(plan.material)
    return ExportAsset(
        positions=geo["positions"], normals=geo["normals"], uv=geo["uv"], faces=geo["faces"],
        curvature=geo["curvature"], scales_m=layout.scales_m, sigma0_m=plan.sigma0_m,
        channel_scale=layout.channel_scale, material=plan.material, up_axis=(info.up_axis or "Y"),
        textures=textures, png_decode=decode or (), lut=_lut_mapping(lut) if lut is not None else {},
        name=_safe_stem(input_path), uv_material=geo.get("uv_material"), source_material=source, color=color,
        scene=scene, face_part=geo.get("face_part"),
        part_materials=tuple(sampled(m) for m in info.part_materials) if scene is not None else (),
        profile=plan.profile.to_dict() if plan.material_table and lut is not None else None)


def with_normal_map(asset, normal):
    """``asset`` carrying the normal map (a cdrf_bake.geometry.normalmap.NormalMap baked on its faces) and
    the frame it was baked in: vertices whose corners' MikkTSpace tangents differ are split
    (cdrf_bake.geometry.tangents.split_vertices; every per-vertex array follows), one tangent each."""
    from cdrf_bake.geometry.tangents import split_vertices

    index, faces, tangents = split_vertices(asset.faces, normal.tangents, len(asset.positions))
    return asset.with_vertices(index, faces, tangents=tangents, normal_map=normal.image)


def _lut_mapping(lut) -> dict:
    a = lut.attributes()
    return {"v_axis": lut.v_axis, "v_max": float(lut.v_max), "width": lut.width, "height": lut.height,
            "domain": lut.domain, "precision": lut.precision, "u_map": a["cdrf:u_map"], "v_map": a["cdrf:v_map"]}


def _safe_stem(path: Path) -> str:
    stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in path.stem) or "asset"
    return stem


def _shaders(out: Path, lut) -> dict[str, str]:
    from cdrf_bake.model.shaders import ShaderOptions, generate
    from cdrf_bake.core.files import write_text

    write_text(out / "cdrf.glsl", generate(ShaderOptions("glsl"), (lut,)))
    write_text(out / "cdrf.hlsl", generate(ShaderOptions("hlsl"), (lut,)))
    return {"glsl": "cdrf.glsl", "hlsl": "cdrf.hlsl"}


def _preview(out: Path, plan: Plan, asset, image, lut, run: _Run, thick=None) -> dict[str, str]:
    """preview.png; ``thick`` (the thickness map's BakeResult, or None) feeds a material model's transmission term."""
    from cdrf_bake.render.preview import render_asset, tonemap, write_png

    r = render_asset(asset, image, lut, plan.preview, thickness=None if thick is None else thick.image)
    write_png(out / "preview.png", tonemap(r.image, plan.preview.exposure))
    run.stats["preview"] = {"size": list(plan.preview.size), "covered_pixels": int(r.mask.sum())}
    if "transmission" in r.stats:  # a material model with a transmission term: shaded, or why not
        run.stats["preview"]["transmission"] = {k: r.stats["transmission"][k] for k in ("shaded", "note")}
    return {"preview": "preview.png"}

"""The stages of ``cdrf-bake bake`` on one input, memoised by the options each depends on, and their cache keys.

:class:`Stages` holds each stage's result memoised by the options it depends on (and in the
content-hash cache, cdrf_bake.pipeline.cache), so the budget search and ``cdrf-bake tradeoff``
share what their settings have in common.  It reads a frozen :class:`cdrf_bake.pipeline.plan.Plan`;
what a stage learns is its result, read by the stages after it:

* ``layout``: the curvature stage's finding -- requested scales the mesh cannot resolve (their
  ball fell back to the finest fit at >= MERGE_FALLBACK of the vertices) are baked as the
  finest -- which the bake, LUT, measure and export read;
* ``search``: the ``--error-budget`` search over real bakes (cdrf_bake.pipeline.budget.search),
  whose chosen stage options the unwrap, bake, LUT and the file stages run with.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.pipeline.memo import Memo
from cdrf_bake.pipeline.plan import Plan, stages_run, with_knobs


@dataclass(frozen=True)
class Layout:
    """The curvature scales a plan bakes: scales_m (metres, 0 = finest), each shading channel's
    scale among them, and the requested scales merged into the finest (metres)."""

    scales_m: tuple[float, ...]
    channel_scale: tuple[int, ...]
    merged_m: tuple[float, ...] = ()


@dataclass(frozen=True)
class Searched:
    """The --error-budget search's result: its stats (the manifest's ``stats.search``) and the plan
    of stage options it chose (the input plan with texture, supersample, LUT and clamp set)."""

    stats: dict
    plan: Plan


MERGE_FALLBACK = 0.99  # a scale whose ball fell back to the finest fit at this share of vertices is the finest


class Stages(Memo):
    """The stages of one input, each memoised by the options it depends on.

    A bake runs each once; the error-budget search and ``cdrf-bake tradeoff`` ask for many
    settings and share what those have in common (the source's curvature, a low poly, its
    unwrap at one size, ...).  ``seconds[key]`` holds the time of the call that computed it.
    """

    def __init__(self, input_path, cache=None, allow_refs=()):
        self.input_path = Path(input_path)
        self.allow_refs = tuple(allow_refs)  # LoadOptions.allow_refs: the referred files outside its folder it may hash
        super().__init__(cache)
        self._root = None
        self._layouts: dict = {}
        self._sigmas: dict = {}
        self._searched: dict = {}
        self._shading: dict = {}
        self._texels = None  # the last bake's texel lookups (cdrf_bake.geometry.texels.Texels), for the maps after it
        self._texels_key = None  # ... and that bake's memo key
        self._warm = None  # the bake's source (transfer.Source) with its ray scene and tree, built early (warm)

    CACHED = ("load", "curvature", "simplify", "unwrap", "bake", "lut", "samples", "error", "thickness",
              "thickness_bake", "normal_map")

    def root(self) -> tuple:
        """What every key starts with: the code and libraries, and the input's content."""
        if self._root is None:
            from cdrf_bake.pipeline.cache import environment, input_fingerprint

            self._root = (environment(), input_fingerprint(self.input_path, self.allow_refs))
        return self._root

    def disk_key(self, key) -> str:
        from cdrf_bake.pipeline.cache import key as hash_key

        return hash_key(*self.root(), key)

    # keys: every option a stage's result depends on, upstream included
    def _k_load(self, plan):
        return ("load", plan.load)

    def _k_curvature(self, plan):
        return ("curvature", plan.load, plan.curvature)

    def _k_simplify(self, plan):
        return ("simplify", plan.load, plan.simplify)

    def _k_unwrap(self, plan):
        return ("unwrap", *self._k_simplify(plan)[1:], plan.unwrap)

    def _k_bake(self, plan):
        return ("bake", *self._k_unwrap(plan)[1:], plan.curvature, plan.scales_m, plan.channel_scale,
                plan.bake, plan.cage_m)

    def _k_lut(self, plan):
        # a project LUT by its bytes' sha256 (not its path): the same table anywhere is the same result
        project = plan.project_lut[1] if plan.project_lut else None
        return ("lut", *self._k_bake(plan)[1:], plan.sigma0_m, plan.lut, plan.lut_clamp, project, _model(plan))

    def retain(self, plans=(), truths=()) -> int:
        """Free every memoised result that no plan of ``plans`` reads, nor the truth side of ``truths``
        (their load, curvature and simplify: what a measurement against them reads); return how many
        were dropped.  Kept for ``plans``: each stage of theirs and what derives from one of their bakes
        (LUT, samples, error, normal and thickness maps, texel sigma).  ``seconds`` keep every time."""
        plans, truths = list(plans), list(truths)
        keep = {k for p in plans + truths for k in (self._k_load(p), self._k_curvature(p), self._k_simplify(p))}
        keep |= {k for p in plans for k in (self._k_unwrap(p), self._k_bake(p))}
        keep |= {k for p in plans if p.thickness is not None for k in (self._k_thickness(p), self._k_thickness_bake(p))}
        bakes = {self._k_bake(p)[1:] for p in plans}
        n = len(next(iter(bakes))) if bakes else 0

        def kept(key) -> bool:  # a derived key extends its bake's: error's after (shader, also_analytic)
            at = 3 if key[0] == "error" else 1
            return key in keep or (key[0] in ("lut", "samples", "error", "normal_map") and key[at:at + n] in bakes)

        before = len(self._memo)
        self._memo = {k: v for k, v in self._memo.items() if kept(k)}
        self._layouts = {k: v for k, v in self._layouts.items() if k[0] in keep}
        self._shading = {k: v for k, v in self._shading.items() if k[0] in keep}
        self._sigmas = {k: v for k, v in self._sigmas.items() if k[0] in keep}
        if self._texels_key not in keep:  # the lookups of a bake no later plan reads
            self._texels = self._texels_key = None
        return before - len(self._memo)

    def stage_seconds(self, plan) -> dict[str, float]:
        """Seconds of each stage the plan's LUT depends on (load ... lut), as first computed."""
        keys = {"load": self._k_load(plan), "curvature": self._k_curvature(plan),
                "simplify": self._k_simplify(plan), "unwrap": self._k_unwrap(plan), "bake": self._k_bake(plan),
                "lut": self._k_lut(plan)}
        return {name: self.seconds[k] for name, k in keys.items() if k in self.seconds}

    def load(self, plan, progress=None):
        from cdrf_bake.geometry.repair import load_and_repair

        return self._get(self._k_load(plan), lambda: load_and_repair(self.input_path, plan.load, progress=progress))

    def source(self, plan):
        return self.load(plan)[1].mesh

    def curvature(self, plan, step=None, progress=None):
        """(CurvatureResult at the requested scales, the finest-scale H) of the full-resolution source;
        step, progress: CurvatureEstimator.evaluate's."""
        from cdrf_bake.geometry.curvature import CurvatureEstimator

        def compute():
            src = self.source(plan)
            est = CurvatureEstimator(src.vertices, src.faces)
            res = est.evaluate(plan.curvature, step, progress)
            return res, est.finest(plan.curvature.rings, plan.curvature.crease_angle)[0][est.inv]
        return self._get(self._k_curvature(plan), compute)

    def layout(self, plan) -> Layout:
        """The scales the plan bakes: every requested scale that fell back to the finest fit at
        >= MERGE_FALLBACK of the vertices baked as the finest (one channel for all of them)."""
        k = (self._k_curvature(plan), plan.scales_m, plan.channel_scale)
        if k not in self._layouts:  # derived from the curvature result: not a stage of its own
            curv, _ = self.curvature(plan)
            nv = len(curv.mean_curvature)
            drop = [j for j, (sc, stats) in enumerate(zip(plan.scales_m, curv.stats))
                    if sc > 0 and nv and stats.finest_fallback >= MERGE_FALLBACK * nv]
            if not drop:
                self._layouts[k] = Layout(plan.scales_m, plan.channel_scale)
            else:
                keep = [j for j in range(len(plan.scales_m)) if j not in drop]
                scales = [plan.scales_m[j] for j in keep]
                if 0.0 not in scales:
                    scales.append(0.0)
                index = {j: scales.index(plan.scales_m[j]) for j in keep}
                channel = tuple(index.get(c, scales.index(0.0)) for c in plan.channel_scale)
                self._layouts[k] = Layout(tuple(scales), channel, tuple(plan.scales_m[j] for j in drop))
        return self._layouts[k]

    def values(self, plan) -> np.ndarray:
        """(n, S) H of the source at the plan's baked scales (the finest for a merged one)."""
        curv, finest = self.curvature(plan)
        cols = [curv.mean_curvature[:, list(curv.scales).index(s)] if s in curv.scales else finest
                for s in self.layout(plan).scales_m]
        return np.stack(cols, axis=1)

    def simplify(self, plan, progress=None):
        from cdrf_bake.geometry.simplify import simplify

        return self._get(self._k_simplify(plan), lambda: simplify(self.source(plan), plan.simplify, progress))

    def unwrap(self, plan, progress=None):
        from cdrf_bake.geometry.unwrap import unwrap

        return self._get(self._k_unwrap(plan), lambda: unwrap(self.simplify(plan).mesh, plan.unwrap,
                                                             progress=progress))

    def cage(self, plan) -> float:
        return plan.cage_m if plan.cage_m is not None else _cage(self.simplify(plan).stats, self.source(plan))

    def bake(self, plan, progress=None):
        """(BakeResult, asset geometry) of the plan's low poly."""
        curv, _ = self.curvature(plan)

        def compute():
            # the lookups are kept for the thickness and normal maps on the same atlas (Stages.normal_map frees them)
            baked, geo, self._texels = _bake(self.unwrap(plan).mesh, self.shading_source(plan), self.values(plan),
                                             curv.normals, plan, self.cage(plan), progress, self.source_parts(plan))
            self._texels_key = self._k_bake(plan)
            self._warm = None  # the bake's own Sources hold the structures now
            return baked, geo
        return self._get(self._k_bake(plan), compute)

    def pending(self, plan, name: str) -> bool:
        """Is stage ``name`` of ``plan`` still running in the background (Memo.ahead)?"""
        fut = self._ahead.get(getattr(self, f"_k_{name}")(plan))
        return fut is not None and not fut.done()

    def warm(self, plan) -> None:
        """Get the bake's source ready ahead of it (while the unwrap still runs beside): its shading
        normals and embree scene, held until the bake's own Sources take it over (cdrf_bake.geometry.accel
        shares it by the triangles' digest).  Changes no result."""
        from cdrf_bake.geometry.transfer import Source

        src = Source(self.shading_source(plan)[0], np.zeros((0, 1)))
        src.scene  # a property: builds the scene
        self._warm = src

    def release_texels(self) -> None:
        """Free the last bake's texel lookups (and with them the source's ray scene): no map reads them."""
        self._texels = self._texels_key = None

    def _k_thickness(self, plan):
        return ("thickness", *self._k_curvature(plan)[1:], plan.thickness)

    def _k_thickness_bake(self, plan):
        return ("thickness_bake", *self._k_unwrap(plan)[1:], plan.bake, plan.cage_m, *self._k_thickness(plan)[1:])

    def thickness(self, plan):
        """((n,) thickness in metres of every source vertex, ThicknessStats): cdrf_bake.geometry.thickness,
        along the curvature stage's fitted normals (smoother than the faces' on a noisy scan)."""
        from cdrf_bake.geometry.thickness import thickness

        return self._get(self._k_thickness(plan), lambda: thickness(
            self.source(plan), self.curvature(plan)[0].normals, plan.thickness))

    def thickness_bake(self, plan, progress=None):
        """The BakeResult of the thickness map: the per-vertex thickness baked by the curvature's own bake
        (same atlas, transfer, cage, supersampling, padding and rays: its texel lookups when still kept)."""
        from cdrf_bake.geometry.bake import bake

        return self._get(self._k_thickness_bake(plan), lambda: bake(
            self.unwrap(plan).mesh, self.source(plan), self.thickness(plan)[0], plan.bake, cage=self.cage(plan),
            progress=progress, ray_normals=asset_rays(self.bake(plan)[1]), texels=self._texels))

    def _k_normal_map(self, plan):
        return ("normal_map", *self._k_bake(plan)[1:], normal_map_options(plan))

    def normal_map(self, plan, progress=None):
        """The NormalMap (cdrf_bake.geometry.normalmap) of the plan's bake: the asset's shading source's
        normals (its corner normals where it has them, else the fitted per-vertex ones) in the MikkTSpace
        frame of the asset's own split vertices, by the curvature's transfer, atlas, cage and supersampling."""
        from cdrf_bake.core.mesh import Mesh
        from cdrf_bake.geometry.normalmap import bake_normal_map

        def compute():
            geo = self.bake(plan)[1]
            source = self.shading_source(plan)[0]
            faces = np.asarray(geo["faces"], np.int64)
            low = Mesh(np.asarray(geo["positions"], np.float64), faces,
                       corner_uv=np.asarray(geo["uv"], np.float64)[faces])
            fitted = None if source.corner_normals is not None else self.curvature(plan)[0].normals
            texels, self._texels = self._texels, None  # the last texture on the bake's atlas: free them after
            return bake_normal_map(low, np.asarray(geo["normals"], np.float64)[faces], source, fitted,
                                   normal_map_options(plan), cage=self.cage(plan), progress=progress, texels=texels)
        return self._get(self._k_normal_map(plan), compute)

    def decide_normal_map(self, plan, step=lambda label: None) -> tuple:
        """(plan, decision): with --outputs not given (plan.normal_map_bound set), ``plan`` with the normal
        map in its outputs where cdrf_bake.pipeline.budget.decide_normal_map's measurement asks for it, at
        the size it chose, and the decision's stats; else (``plan``, None).  Each candidate is measured
        as the measure stage measures the bake (its geometric p99: the same number, without the LUT)."""
        from cdrf_bake.pipeline.budget import NORMAL_MAP_LADDER, decide_normal_map
        from cdrf_bake.pipeline.options import OUTPUTS

        if plan.normal_map_bound is None:
            return plan, None
        fixed = replace(plan, normal_map_bound=None)
        budget_sizes = plan.error_budget is not None and plan.normal_map_size is None

        def mapped(n):
            return replace(fixed, outputs=tuple(o for o in OUTPUTS if o in fixed.outputs or o == "normal"),
                           normal_map_size=None if n == fixed.bake.size else n)

        def with_map(n):
            step(f"normal map {n}^2")
            return self.geometric_p99(mapped(n))

        found = decide_normal_map(plan.normal_map_bound, self.geometric_p99(fixed),
                                  NORMAL_MAP_LADDER if budget_sizes else (fixed.normal_map_size or fixed.bake.size,),
                                  with_map)
        if not found["normal_map"]:
            self._texels = None  # no map to bake on the bake's lookups: free them (and the source's scene)
        return (mapped(found["size"]) if found["normal_map"] else fixed), found

    def geometric_p99(self, plan) -> float:
        """The measure stage's geometric p99 of the plan's bake (shaded with its normal map if it has one),
        alone: cdrf_bake.analysis.measure.geometric_p99 on the same samples."""
        from cdrf_bake.analysis.measure import geometric_p99

        return geometric_p99(self.shaded_samples(plan), plan.sigma0_m, plan.channel_scale, plan.lut.domain,
                             _model(plan))

    def shaded_samples(self, plan, truth=None):
        """Stages.samples with the normals the asset shades with: its normal map's where it has one
        (cdrf_bake.analysis.measure.mapped_normals), else the interpolated vertex normals."""
        from cdrf_bake.analysis.measure import mapped_normals

        smp = self.samples(plan, truth)
        if "normal" not in plan.outputs:
            return smp
        nm = self.normal_map(plan)
        return smp._replace(normals=mapped_normals(smp, self.bake(plan)[1], nm.image, nm.tangents))

    def shading_source(self, plan, truth: bool = False):
        """(source mesh, label, stats) of cdrf_bake.geometry.transfer.shading_source: the source whose
        corner normals the asset's are looked up from -- or, with ``truth``, those the measurement
        takes as true: the input's own whatever --normals says, else split at the plan's crease angle
        or, with --crease-angle off, at the default one (a smoothed hard edge is measured as wrong)."""
        from cdrf_bake.geometry.transfer import CREASE_ANGLE, shading_source

        angle = plan.bake.crease_angle
        if truth:
            own, angle = True, CREASE_ANGLE if angle is None else angle
        else:
            own = plan.bake.normals == "input"
        k = (self._k_curvature(plan), own, angle)
        if k not in self._shading:  # derived from the load and curvature results: not a stage of its own
            curv, _ = self.curvature(plan)
            self._shading[k] = shading_source(self.source(plan), curv.normals, angle, own, plan.curvature.rings)
        return self._shading[k]

    def source_parts(self, plan) -> np.ndarray | None:
        """(m,) the input part (LoadInfo.scene) of each repaired source face, or None without a scene."""
        loaded, repaired = self.load(plan)
        return None if loaded.face_part is None else loaded.face_part[repaired.face_to_input]

    def texel_sigma(self, plan) -> np.ndarray:
        """(k,) sigma = max_c sigma0_c |H| over the covered texels of the plan's bake (derived from the
        bake, not a stage: kept per bake and sigma0, since the LUT, the search and the visibility check
        all read it)."""
        from cdrf_bake.pipeline.budget import texel_sigma

        k = (self._k_bake(plan), plan.sigma0_m)
        if k not in self._sigmas:
            self._sigmas[k] = texel_sigma(plan.sigma0_m, self.layout(plan).channel_scale, self.bake(plan)[0])
        return self._sigmas[k]

    def texel_kappa(self, plan) -> np.ndarray:
        """(k,) max_c |H| at each channel's scale over the covered texels of the plan's bake (what a material
        table's rows must hold: cdrf_bake.pipeline.material_lut.texel_kappa), kept per bake."""
        from cdrf_bake.pipeline.material_lut import texel_kappa

        k = (self._k_bake(plan), "kappa")
        if k not in self._sigmas:
            self._sigmas[k] = texel_kappa(self.layout(plan).channel_scale, self.bake(plan)[0])
        return self._sigmas[k]

    def lut(self, plan):
        """(Lut, stats) sized to the scene: sigma up to the clamp (cdrf_bake.pipeline.budget.clamped_lut), or
        a material model's table, |curvature| up to the clamp (cdrf_bake.pipeline.material_lut)."""
        from cdrf_bake.pipeline.budget import clamped_lut

        if plan.material_table:
            from cdrf_bake.pipeline.material_lut import clamped_material_lut

            return self._get(self._k_lut(plan), lambda: clamped_material_lut(plan.lut, plan.lut_clamp,
                                                                             self.texel_kappa(plan), plan.profile))
        if plan.project_lut is not None:
            return self._get(self._k_lut(plan), lambda: _project_lut(plan.project_lut, self.texel_sigma(plan)))
        return self._get(self._k_lut(plan), lambda: clamped_lut(plan.lut, plan.lut_clamp, self.texel_sigma(plan)))

    def samples(self, plan, truth=None):
        """Surface samples of the plan's low poly with the truth there: the source's curvature at the scales
        ``truth`` (default: the plan) asks for, looked up with its transfer."""
        from cdrf_bake.analysis.measure import samples

        truth = truth or plan

        def compute():
            curv, _ = self.curvature(truth)
            geo = self.bake(plan)[1]
            return samples(geo, self.shading_source(truth, truth=True)[0], curv.mean_curvature, curv.normals,
                           self.cage(plan), truth.bake.transfer)
        return self._get(("samples", *self._k_bake(plan)[1:], truth.curvature, truth.bake.transfer,
                          truth.bake.crease_angle), compute)

    def error(self, plan, shader: str = "lut", truth=None, also_analytic: bool = False) -> dict:
        """cdrf_bake.analysis.measure.shading_error of the plan's bake with its LUT ("lut") or the analytic shader,
        against the truth of ``truth`` (default: the plan; the trade-off report passes its reference)."""
        from cdrf_bake.analysis.measure import shading_error

        truth = truth or plan
        mapped = "normal" in plan.outputs  # the asset shades with its normal map: so is it measured

        def compute():
            baked = self.bake(plan)[0]
            lut = self.lut(plan)[0] if shader == "lut" else None
            # a material model without its table is measured as the exact model (there is no analytic shader)
            name = "exact model" if plan.material_table and shader != "lut" else shader
            return {"shader": name, **({"normal_map": True} if mapped else {}), **shading_error(
                self.shaded_samples(plan, truth), baked.image, plan.config.precision, plan.sigma0_m,
                self.layout(plan).channel_scale, truth.channel_scale, lut, plan.lut.domain, also_analytic,
                _model(plan))}
        key = ("error", shader, also_analytic, *(self._k_lut(plan)[1:] if shader == "lut" else self._k_bake(plan)[1:]),
               plan.config.precision, truth.curvature, truth.bake.transfer, truth.bake.crease_angle,
               truth.channel_scale, *(("normal_map", normal_map_options(plan)) if mapped else ()), _model(plan))
        return self._get(key, compute)

    def search(self, plan, step=lambda label: None) -> Searched:
        """--error-budget: cdrf_bake.pipeline.budget.search over real bakes of this scene."""
        from cdrf_bake.pipeline.budget import choose_clamp, search

        if plan in self._searched:
            return self._searched[plan]
        budget, start, base = plan.error_budget, (plan.bake.size, plan.bake.supersample), plan
        if plan.lut_clamp is None and plan.material_table:
            base = replace(plan, lut_clamp=("percentile", choose_clamp(self.texel_kappa(plan), budget, plan.lut.domain,
                                                                       plan.profile)))
        elif plan.lut_clamp is None:
            base = replace(plan, lut_clamp=("percentile", choose_clamp(self.texel_sigma(plan), budget, plan.lut.domain)))
        shader = "lut" if "lut" in stages_run(plan) else "analytic"  # the error the written outputs will have

        def evaluate(size, ss, lut_size, precision):
            p = with_knobs(base, texture_size=size, supersample=ss, lut_size=lut_size, lut_precision=precision)
            step(f"{size}^2 x{ss}, LUT {lut_size} {precision}")
            return self.error(p, shader)

        t0 = time.perf_counter()
        found = search(budget, start, evaluate, lambda *a: evaluate(*a)["lut_p99"])
        chosen = with_knobs(base, texture_size=found["texture_size"], supersample=found["supersample"],
                            lut_size=found["lut_size"], lut_precision=found["lut_precision"])
        stats = {"error_budget": budget, "metric": "cdrf_p99", "lut_clamp": list(base.lut_clamp),
                 **{k: v for k, v in found.items() if k != "measured"}, "cdrf_p99": found["measured"]["cdrf_p99"],
                 "geometric_p99": found["measured"]["geometric_p99"], "seconds": round(time.perf_counter() - t0, 4)}
        self._searched[plan] = Searched(stats, chosen)
        return self._searched[plan]




def _model(plan: Plan):
    """The material model the plan's LUT and measurement use instead of one Gaussian per channel, or None
    (no --profile, or one that is_single: then it is exactly a --sigma0 bake, keys included)."""
    return plan.profile if plan.material_table else None


def normal_map_options(plan: Plan):
    """The BakeOptions of the plan's normal map: the curvature's (transfer, supersampling, padding) at
    --normal-map-size (default the texture size) on the same atlas."""
    size = plan.normal_map_size or plan.bake.size
    return plan.bake if size == plan.bake.size else replace(plan.bake, size=size).validate()


#: a bake whose measured geometric p99 (the shading normal's share of the error, linear radiance) is over
#: this says so (W175): docs/bake.md "Creases" for the measurements it is set between
GEOMETRIC_WARN_P99 = 0.4


def normal_warnings(measured: dict, plan: Plan, asset: dict, truth: dict, simplified: tuple[int, int]) -> list:
    """W175 once when the asset's normals shade far from the source's (``measured["geometric_p99"]`` over
    GEOMETRIC_WARN_P99), naming the likely cause.  asset, truth: the stats of Stages.shading_source for
    the asset and the measurement's truth; simplified: (source faces, low-poly faces)."""
    from cdrf_bake.core.errors import warning

    p99 = measured.get("geometric_p99", 0.0)
    if not p99 > GEOMETRIC_WARN_P99:
        return []
    faces_in, faces_out = simplified
    if truth["normals_from"] == "crease" and asset["normals_from"] != "crease":
        edges = f"{truth['sharp_edges']} edges fold more than {truth['crease_angle_deg']:g} degrees"
        cause = (f"hard edges smoothed ({edges} but --crease-angle is off: drop it or pass a crease angle, e.g. 44)"
                 if plan.bake.crease_angle is None else f"hard edges smoothed ({edges})")
    elif truth["normals_from"] == "input" and asset["normals_from"] != "input":
        cause = "the input's own normals not used (--normals fitted): drop --normals fitted"
    elif faces_out < faces_in:
        cause = (f"too coarse a simplification ({faces_in} -> {faces_out} faces) for the shape: raise "
                 "--target-faces" + ("" if "normal" in plan.outputs else
                                     ", or add the normal map (--outputs ...,normal)")
                 + ("" if asset["normals_from"] == "crease" else ", or pass --crease-angle if it has hard edges"))
    else:
        cause = "the low poly's normals differ from the source's (thin parts or rays finding other surfaces)"
    return [warning("W175", f"the asset's normals shade far from the source's: geometric error p99 {p99:.2g} "
                    f"(over {GEOMETRIC_WARN_P99:g} of the lit radiance); likely cause: {cause}")]


def _project_lut(project: tuple[str, str], sig) -> tuple:
    """(Lut, stats) of --lut: the file as read (checked to be the bytes the plan hashed and checked by
    cdrf_bake.pipeline.plan.project_lut), its error measured as ``cdrf-bake lut`` measures it."""
    from dataclasses import replace as _replace

    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import exact_fn, measure_error
    from cdrf_bake.pipeline.budget import lut_stats

    path, digest = project
    project_lut_bytes(project)
    lut = read_lut(path)
    measured = measure_error(lut.table, exact_fn("sigma", lut.v_max, lut.domain), lut.precision)
    lut = _replace(lut, stats={**lut.stats, **measured})
    # its sha256, not its path: the cached result serves a copy of the same bytes anywhere (the
    # manifest's options.project_lut has this run's path)
    return lut, {**lut_stats(lut, "project LUT", sig), "project_lut_sha256": digest}


def project_lut_bytes(project: tuple[str, str]) -> bytes:
    """The --lut file's bytes; InputError if it is gone or they changed since the plan hashed them."""
    import hashlib

    path, digest = project
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise InputError(f"--lut {path}: cannot read it any more ({e.strerror or e})") from None
    if hashlib.sha256(data).hexdigest() != digest:
        raise InputError(f"--lut {path} changed during the bake; run it again")
    return data


def _cage(simplify_stats, source) -> float:
    """Cage distance for the high -> low rays: twice the measured Hausdorff distance (at least 1e-4 of the
    source's diagonal, so an unsimplified mesh still finds itself)."""
    return float(max(2.0 * simplify_stats.hausdorff_max, 1e-4 * source.bbox_diagonal))


def asset_rays(geo: dict) -> np.ndarray:
    """(m, 3, 3) the asset's own corner normals (geo of Stages.bake), which every map's rays are cast along."""
    return np.asarray(geo["normals"], np.float64)[np.asarray(geo["faces"], np.int64)]


def _bake(low, shading, values, source_normals, plan: Plan, cage: float, progress=None, parts=None):
    """(BakeResult, geo, its Texels): the per-vertex curvature and normals of the split low poly
    (cdrf_bake.geometry.transfer.low_poly_vertices; ``shading``: Stages.shading_source, the source
    with the corner normals they come from), with each face's input part ("face_part",
    cdrf_bake.geometry.transfer.face_parts) when the input has a scene graph (``parts``), and the
    texture baked with rays along those normals (:func:`asset_rays`, as the normal map and the
    measurement's truth cast them), whose lookups (cdrf_bake.geometry.texels.Texels) the thickness and
    normal maps on the same atlas reuse."""
    from cdrf_bake.geometry.bake import bake
    from cdrf_bake.geometry.texels import Texels
    from cdrf_bake.geometry.transfer import face_parts, low_poly_vertices, pinned

    source, label, _ = shading
    normals = "input" if source.corner_normals is not None else "fitted"
    with pinned(source):  # one embree scene and AABB tree for the vertices' lookups and the texels
        geo = low_poly_vertices(low, source, values, source_normals, cage, plan.bake.transfer, normals, label,
                                float(np.degrees(plan.bake.crease_angle or 0.0)))
        if parts is not None:
            geo["face_part"] = face_parts(geo["positions"], geo["faces"], source, parts)
        rays = asset_rays(geo)
        texels = Texels(low, source, plan.bake, cage, rays, progress)
    baked = bake(low, source, values, plan.bake, cage=cage, progress=progress, ray_normals=rays, texels=texels)
    return baked, geo, texels

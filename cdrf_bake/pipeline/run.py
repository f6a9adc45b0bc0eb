"""The ``bake`` pipeline: stage graph, resolved options, manifest and depfile.

    load -> repair -> curvature (full-resolution source; scales the mesh cannot resolve merged
         into the finest) -> simplify -> [search: --error-budget] -> unwrap
         -> bake (texels of the low poly <- source curvature) -> LUT (sigma range clamped at a
         percentile of the texels) -> measure (cdrf_bake.analysis.measure) -> export -> shaders -> preview
         -> manifest.json (+ depfile)

Only the stages the requested ``outputs`` need run (``stages_run``); the
manifest lists the others under ``stats.skipped``.  :class:`Stages` holds each
stage's result memoised by the options it depends on, so the budget search and
``cdrf-bake tradeoff`` share what their settings have in common.

Every option lives in :class:`BakeConfig`; the CLI flags and the TOML file
(``--config bake.toml``) set the same fields (TOML keys are the field names,
unknown keys are errors), CLI over TOML over the ``--quality`` preset
(cdrf_bake.pipeline.budget) over the defaults here.  ``resolve`` turns a config into
the options of each stage, which the manifest records in full.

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
import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from cdrf_bake import __version__
from cdrf_bake.core.errors import InputError, WriteError, code_of, warning
from cdrf_bake.core.units import parse_scales, parse_vector

FORMATS = ("glb", "gltf", "usda", "usdc", "usdz")
FORMAT_ALIASES = {"usd": "usda"}
OUTPUTS = ("assets", "textures", "lut", "shaders", "preview")
LUT_SIGMA_FLOOR = 1e-3  # radians: the LUT's sigma range for a scene with no measurable curvature


@dataclass(frozen=True)
class BakeConfig:
    """Every option of ``cdrf-bake bake``; the TOML keys are these field names.

    material: preset name (cdrf_bake.model.materials); sigma0: "2.2mm,1.8mm,1.5mm"
    or one length (grey), overrides the material's sigma0.
    scales: curvature scales "0,2mm,..." (0 = finest); default: the distinct
    sigma0 values, one per shading channel.
    """

    material: str | None = None
    sigma0: str | None = None
    units: str = "m"
    quality: str | None = None  # draft | balanced | final (cdrf_bake.pipeline.budget): sets the knobs marked (q)
    error_budget: str | None = None  # e.g. "5e-3": the cheapest CDRF settings within it, measured here
    simplifier: str | None = None  # (q) fast, or quality with uv = "keep" (fast drops UVs)
    target_faces: int | None = None  # (q)
    scales: str | None = None
    uv: str = "xatlas"
    chart_padding: int = 4
    texels_per_unit: str | None = None  # e.g. "200" texels per metre; default: fill one texture_size^2 atlas
    brute_force: bool = False
    texture_size: int | None = None  # (q)
    supersample: int | None = None  # (q)
    padding: str = "fill"
    transfer: str = "ray"
    cage: str | None = None  # ray reach, e.g. "2mm"; default: twice the simplification's Hausdorff distance
    precision: str | None = None  # (q) storage of the curvature EXR and the LUT
    lut_size: str | None = None  # (q)
    lut_tolerance: str | None = None  # e.g. "2e-3": the smallest LUT whose measured max error is within it
    lut_clamp: str | None = None  # the LUT's sigma range (default p99.9): a percentile of the covered texels' sigma, "max", or radians
    domain: str = "line"  # the blur's domain (cdrf_bake.model.cdrf): line (the paper's) or circle (energy-conserving)
    formats: str = "glb,usda"
    outputs: str = "assets,textures,lut,shaders,preview"  # what to write; stages nothing needs do not run
    preview: bool = True
    preview_size: str = "1024x512"
    light_dir: str | None = None  # default: the preview's, from the camera's right
    view_dir: str | None = None   # default: the preview's front view for the asset's up axis

    @classmethod
    def from_toml(cls, path: str | os.PathLike) -> dict:
        """The options set in a TOML file (a dict of field name -> value); InputError on unknown keys."""
        try:
            import tomllib
        except ImportError:  # Python 3.10
            import tomli as tomllib
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except OSError as e:
            raise InputError(f"cannot read config {p}: {e.strerror or e}", code="E105") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"config {p}: not valid TOML ({e})", code="E105") from None
        return cls.from_mapping(data.get("bake", data), f"config {p}")  # keys at the top level or under [bake]

    @classmethod
    def from_mapping(cls, data: dict, where: str) -> dict:
        """The options in ``data`` (as TOML would give them), checked; InputError (E105) naming ``where``."""
        data = dict(data)
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise InputError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(known)})", code="E105")
        for k, v in data.items():
            if isinstance(v, list) and k in ("formats", "scales", "sigma0", "outputs"):
                v = data[k] = ",".join(str(x) for x in v)
            if k in ("error_budget", "lut_tolerance", "lut_clamp", "texels_per_unit") and \
                    isinstance(v, (int, float)) and not isinstance(v, bool):
                v = data[k] = repr(v)  # a number in TOML means the same as the flag's text
            want = known[k].type.replace(" | None", "")
            ok = {"int": isinstance(v, int) and not isinstance(v, bool), "bool": isinstance(v, bool),
                  "str": isinstance(v, str)}[want]
            if not ok:
                raise InputError(f"{where}: {k} must be {'true or false' if want == 'bool' else 'an integer' if want == 'int' else 'a string'} (got {v!r})", code="E105")
        return data

    def with_overrides(self, values: dict) -> "BakeConfig":
        return replace(self, **{k: v for k, v in values.items() if v is not None})


@dataclass(frozen=True)
class Plan:
    """A config resolved into what every stage runs with."""

    config: BakeConfig
    material: str
    sigma0_m: tuple[float, float, float]
    scales_m: tuple[float, ...]
    channel_scale: tuple[int, int, int]
    formats: tuple[str, ...]
    cage_m: float | None
    load: object
    simplify: object
    curvature: object
    unwrap: object
    bake: object
    lut: object
    preview: object | None
    quality: str = "balanced"
    error_budget: float | None = None
    lut_clamp: tuple[str, float] | None = None  # ("percentile", p) or ("sigma", radians); None: p99.9 or the budget's
    outputs: tuple[str, ...] = OUTPUTS
    requested_scale: tuple[int, int, int] | None = None  # channel -> scale before merging (None: as channel_scale)

    @property
    def sigma0_source(self) -> str:
        """Where sigma0 came from: --sigma0, or the preset's fit (photons, normalization)."""
        if self.config.sigma0:
            return "--sigma0"
        from cdrf_bake.model import materials

        return materials.get(self.material).sigma0_source

    @property
    def material_warnings(self) -> list[str]:
        """A preset whose fit is poor (RMS > 0.1 of the flat reflectance in a channel) says so."""
        if self.config.sigma0:
            return []
        from cdrf_bake.model import materials

        fitted = materials.get(self.material).fitted or {}
        bad = [f"{'RGB'[c]} {r:.2f}" for c, r in enumerate(fitted.get("rms", ())) if r > 0.1]
        return [warning("W160", f"material {self.material}: one Gaussian fits it poorly (fit RMS {', '.join(bad)} "
                        "of the flat reflectance; see cdrf-bake materials): expect the blur to be approximate")] if bad else []

    def as_dict(self) -> dict:
        def opts(o):
            return None if o is None else {k: _jsonable(v) for k, v in asdict(o).items()}

        return {"config": asdict(self.config), "material": self.material,
                "sigma0_m": list(self.sigma0_m), "sigma0_source": self.sigma0_source, "scales_m": list(self.scales_m),
                "channel_scale": list(self.channel_scale), "formats": list(self.formats), "cage_m": self.cage_m,
                "quality": self.quality, "error_budget": self.error_budget, "lut_clamp": self.lut_clamp and list(self.lut_clamp),
                "outputs": list(self.outputs),
                "requested_channel_scale": list(self.requested_scale or self.channel_scale),
                "stages": {name: opts(getattr(self, name)) for name in
                           ("load", "simplify", "curvature", "unwrap", "bake", "lut", "preview")}}


def _jsonable(v):
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _sigma0(cfg: BakeConfig) -> tuple[str, tuple[float, float, float]]:
    from cdrf_bake.model import materials
    from cdrf_bake.core.units import parse_lengths

    if cfg.sigma0:
        s = parse_lengths(cfg.sigma0, "--sigma0")
        if not any(x > 0 for x in s):
            raise InputError(f"--sigma0: at least one channel must be > 0 (got {cfg.sigma0!r}; all 0 is Lambert)")
        return (cfg.material or "custom"), s
    mat = materials.get(cfg.material or materials.DEFAULT_MATERIAL)
    return mat.name, mat.sigma0_m


def _channel_scales(sigma0: tuple[float, ...], scales_text: str | None) -> tuple[tuple[float, ...], tuple[int, ...]]:
    """Scales and the scale index per shading channel.

    Default: the distinct positive sigma0 values (a grey material needs one scale; a channel
    whose fitted sigma0 is 0 -- Lambert, e.g. chicken1 blue -- needs none).  With
    explicit scales, each channel takes the scale nearest its sigma0 in log
    (a scale 0, the finest, counts as the smallest positive scale given).
    """
    if scales_text is None:
        distinct = {}  # equal to float32 precision -> one scale (the first value given)
        for s in sigma0:
            if s > 0:
                distinct.setdefault(np.float32(s).item(), s)
        if not distinct:  # every channel Lambert: one (unused) scale
            return (0.0,), (0,) * len(sigma0)
        keys = sorted(distinct, reverse=True)
        # a channel with sigma0 = 0 is Lambert whatever the curvature: it reads scale 0, baked anyway
        return tuple(distinct[k] for k in keys), tuple(keys.index(np.float32(s).item()) if s > 0 else 0
                                                       for s in sigma0)
    scales = parse_scales(scales_text)
    if len(set(scales)) != len(scales):
        raise InputError(f"--scales must be distinct (got {scales_text!r})")
    positive = [s for s in scales if s > 0]
    floor = min(positive) if positive else 1.0
    logs = np.log([s if s > 0 else floor * 0.5 for s in scales])
    return scales, tuple(int(np.argmin(np.abs(logs - np.log(s)))) for s in sigma0)


def _formats(text: str) -> tuple[str, ...]:
    out = []
    for part in text.split(","):
        f = FORMAT_ALIASES.get(part.strip().lower(), part.strip().lower())
        if f not in FORMATS:
            raise InputError(f"--formats: unknown format {part!r} (use {', '.join(FORMATS)}; usd = usda)")
        if f not in out:
            out.append(f)
    if not out:
        raise InputError("--formats: give at least one format")
    return tuple(out)


def _padding(text) -> int | None:
    """'fill' -> None (fill the whole background); 'N' -> N texels of dilation."""
    text = str(text).strip().lower()
    if text == "fill":
        return None
    if text.isdigit():
        return int(text)
    raise InputError(f"--padding must be fill or a number of texels (got {text!r})")


def _cage_option(text) -> float | None:
    from cdrf_bake.core.units import parse_length

    if text is None:
        return None
    cage = parse_length(text, "--cage")
    if not cage > 0:
        raise InputError(f"--cage must be a positive length (got {text!r})")
    return cage


def _positive(text, flag: str) -> float | None:
    """None, or ``text`` as a positive finite number (InputError naming ``flag``)."""
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{flag} must be a positive number (got {text!r})")
    return value


def resolve(cfg: BakeConfig) -> Plan:
    """Validate ``cfg`` and build every stage's options (InputError naming the flag)."""
    from cdrf_bake.geometry.bake import BakeOptions
    from cdrf_bake.geometry.curvature import CurvatureOptions
    from cdrf_bake.model.lut import LutOptions
    from cdrf_bake.io.meshes import LoadOptions
    from cdrf_bake.geometry.simplify import SimplifyOptions
    from cdrf_bake.geometry.unwrap import UnwrapOptions
    from cdrf_bake.core.units import parse_size

    from cdrf_bake.pipeline.budget import parse_budget, preset

    knobs = preset(cfg.quality)
    cfg_q = replace(cfg, **{k: v for k, v in knobs.items() if getattr(cfg, k) is None and k != "simplifier"})
    material, sigma0 = _sigma0(cfg_q)
    scales, channel_scale = _channel_scales(sigma0, cfg_q.scales)
    if cfg_q.uv not in ("xatlas", "keep"):
        raise InputError(f"--uv must be xatlas or keep (got {cfg_q.uv!r})")
    lw, lh = parse_size(cfg_q.lut_size, "--lut-size")
    bake = BakeOptions(size=cfg_q.texture_size, supersample=cfg_q.supersample, padding=_padding(cfg_q.padding),
                       transfer=cfg_q.transfer).validate()  # first: it names --texture-size
    outputs = _outputs(cfg_q.outputs)
    preview = None
    if cfg_q.preview and "preview" in outputs:
        from cdrf_bake.render.preview import PreviewOptions

        pw, ph = parse_size(cfg_q.preview_size, "--preview-size")
        preview = PreviewOptions(light_dir=cfg_q.light_dir and parse_vector(cfg_q.light_dir, "--light-dir"),
                                 view_dir=cfg_q.view_dir and parse_vector(cfg_q.view_dir, "--view-dir"),
                                 size=(pw, ph)).validate(size_flag="--preview-size")
    budget = parse_budget(cfg_q.error_budget)
    if budget is not None and cfg_q.lut_tolerance is not None:
        raise InputError("--error-budget chooses the LUT size itself: drop --lut-tolerance")
    simplifier = cfg_q.simplifier or ("quality" if cfg_q.uv == "keep" else knobs["simplifier"])
    return Plan(
        config=cfg_q, material=material, sigma0_m=tuple(sigma0), scales_m=scales, channel_scale=channel_scale,
        formats=_formats(cfg_q.formats), cage_m=_cage_option(cfg_q.cage),
        load=LoadOptions(units=cfg_q.units).validate(),
        simplify=SimplifyOptions(simplifier=simplifier, target_faces=cfg_q.target_faces,
                                 keep_uv=cfg_q.uv == "keep").validate(),
        curvature=CurvatureOptions(scales=scales).validate(),
        bake=bake,
        unwrap=UnwrapOptions(method=cfg_q.uv, resolution=cfg_q.texture_size, padding=cfg_q.chart_padding,
                             texels_per_unit=_positive(cfg_q.texels_per_unit, "--texels-per-unit"),
                             brute_force=cfg_q.brute_force).validate(),
        lut=LutOptions(width=lw, height=lh, precision=cfg_q.precision, domain=cfg_q.domain,
                       tolerance=_positive(cfg_q.lut_tolerance, "--lut-tolerance")).validate(),
        preview=preview, quality=cfg_q.quality or "balanced", error_budget=budget,
        lut_clamp=_lut_clamp(cfg_q.lut_clamp), outputs=outputs,
    )


def _outputs(text: str) -> tuple[str, ...]:
    parts = [p.strip().lower() for p in str(text).split(",") if p.strip()]
    bad = [p for p in parts if p not in OUTPUTS]
    if bad or not parts:
        raise InputError(f"--outputs: unknown output {', '.join(map(repr, bad)) or '(none given)'} "
                         f"(use a comma-separated list of {', '.join(OUTPUTS)})")
    return tuple(o for o in OUTPUTS if o in parts)


def _lut_clamp(text) -> tuple[str, float] | None:
    """'p99.9' -> ("percentile", 99.9); 'max' -> ("percentile", 100); '2.5' -> ("sigma", 2.5) radians."""
    if text is None:
        return None
    t = str(text).strip().lower()
    try:
        if t == "max":
            return ("percentile", 100.0)
        if t.startswith("p"):
            p = float(t[1:])
            if 50 <= p <= 100:
                return ("percentile", p)
        else:
            from cdrf_bake.model.lut import SIGMA_MAX_RANGE

            v = float(t)
            if np.isfinite(v) and SIGMA_MAX_RANGE[0] <= v <= SIGMA_MAX_RANGE[1]:
                return ("sigma", v)
    except ValueError:
        pass
    raise InputError(f"--lut-clamp must be a percentile p50..p100 (e.g. p99.9), max, or sigma in radians "
                     f"from 1e-09 to 1e+09 (e.g. 2.5) (got {text!r})")


# --- running -------------------------------------------------------------------

STAGES = ("load", "curvature", "simplify", "search", "unwrap", "bake", "lut", "measure", "export", "shaders", "preview")


class _Run:
    """Timings, stats, warnings and events of one bake."""

    def __init__(self, on_event: Callable[[dict], None] | None, progress):
        self.timings: dict[str, float] = {}
        self.stats: dict[str, dict] = {}
        self.warnings: list[str] = []
        self.cached: list[str] = []  # stages whose results came from the cache or the previous OUTDIR
        self.on_event = on_event or (lambda e: None)
        self.progress = progress

    @contextlib.contextmanager
    def stage(self, name: str, st: "Stages | None" = None):
        """Time the block as stage ``name``; report start and done (not done when it raises).  With
        ``st``, the stage counts as cached when it computed nothing; the block may also set
        ``self.cached`` itself (files reused from the previous OUTDIR)."""
        t0 = time.perf_counter()
        before = st.computed if st is not None else None
        self.on_event({"event": "stage", "stage": name, "status": "start"})
        yield
        dt = round(time.perf_counter() - t0, 4)
        self.timings[name] = dt
        if before is not None and st.computed == before and name not in self.cached:
            self.cached.append(name)
        self.on_event({"event": "stage", "stage": name, "status": "done", "seconds": dt,
                       "cached": name in self.cached})
        if self.progress is not None:
            self.progress.step(name + (" (cached)" if name in self.cached else ""))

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

    on_event: called with one JSON-ready dict per stage start/end, warning and inner progress step.
    progress: a cdrf_bake.core.progress.Progress over STAGES (terminal display), or None.
    depfile: also write a Make/Ninja depfile: every output depends on the input and ``extra_deps``.
    cache: a cdrf_bake.pipeline.cache.StageCache for the stage results, or None: then every stage runs and
        every file is written anew (no up-to-date check, no reuse of OUTDIR's files).
    lock_timeout: seconds to wait for another run holding OUTDIR (None: as long as it takes).

    When OUTDIR already holds this bake (same input bytes, options and code; every output's sha256
    as its manifest says), nothing runs and OUTDIR is not touched: the returned manifest has
    ``up_to_date`` set.  Otherwise export, shaders and preview reuse the previous OUTDIR's files
    when their own keys are unchanged.
    """
    from cdrf_bake.pipeline import outdir as od
    from cdrf_bake.pipeline.cache import key as hash_key
    from cdrf_bake.core.files import sha256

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
    st = Stages(input_path, cache=cache)

    def waiting(holder: str) -> None:
        run.on_event({"event": "waiting", "holder": holder})

    with od.locked(outdir, lock_timeout, waiting):
        od.clean_leftovers(outdir)
        run_key = hash_key(*st.root(), "run", str(input_path), plan)
        previous = _previous(outdir)
        old = previous if cache is not None else None  # no cache: compute and write everything
        if old is not None and old.get("cache", {}).get("run") == run_key and _intact(outdir, old):
            if depfile is not None:
                _depfile(depfile, given, old, input_path, extra_deps)
            run.on_event({"event": "up_to_date", "output": str(outdir)})
            return {**old, "up_to_date": True}
        stage_dir = od.new_stage(outdir)
        try:
            reuse = _Reuse(outdir, old, stage_dir) if old is not None else None
            outputs, plan, files = _stages(input_path, stage_dir, plan, run, st, reuse)
            manifest = {
                "tool": "cdrf-bake", "version": __version__,
                "input": {"path": str(input_path), "sha256": sha256(input_path)},
                "options": plan.as_dict(),
                "outputs": {role: {"file": name, "sha256": sha256(stage_dir / name)}
                            for role, name in sorted(outputs.items())},
                "timings": run.timings,
                "cached": run.cached,
                "stats": run.stats,
                "warnings": [{"code": code_of(w), "message": str(w)} for w in run.warnings],
                "cache": {"run": run_key, "files": files},
            }
            from cdrf_bake.core.files import write_text

            write_text(stage_dir / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True) + "\n")
            od.carry_over(outdir, stage_dir, _ours(previous))
            od.sync(stage_dir)
            od.swap_in(stage_dir, outdir)
        finally:
            shutil.rmtree(stage_dir, ignore_errors=True)
        if depfile is not None:
            _depfile(depfile, given, manifest, input_path, extra_deps)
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


def _previous(outdir: Path) -> dict | None:
    """The manifest of the bake in OUTDIR, or None (no bake there, or not one of ours)."""
    try:
        m = json.loads((outdir / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) and m.get("tool") == "cdrf-bake" and isinstance(m.get("outputs"), dict) else None


def _intact(outdir: Path, manifest: dict, roles=None) -> bool:
    """Every output (of ``roles``, default all) is in OUTDIR with the sha256 the manifest lists."""
    from cdrf_bake.core.files import sha256

    try:
        return all(sha256(outdir / o["file"]) == o["sha256"] for r, o in manifest["outputs"].items()
                   if roles is None or r in roles)
    except (OSError, KeyError, TypeError):
        return False


def _ours(manifest: dict | None) -> set[str]:
    """The names in OUTDIR the bake of ``manifest`` wrote (the rest is carried over)."""
    if manifest is None:
        return set()
    return {"manifest.json"} | {o.get("file") for o in manifest["outputs"].values() if isinstance(o, dict)}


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


def _depfile(path, outdir: Path, manifest: dict, input_path: Path, extra_deps) -> None:
    from cdrf_bake.pipeline.cache import input_dependencies

    targets = [outdir / o["file"] for o in manifest["outputs"].values()] + [outdir / "manifest.json"]
    write_depfile(path, sorted(targets), [input_path, *input_dependencies(input_path), *map(Path, extra_deps)])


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


def stages_run(plan: Plan) -> tuple[str, ...]:
    """The stages ``plan`` runs, in order: only those its requested outputs need (search: --error-budget)."""
    wanted = set(plan.outputs)
    run = ["load", "curvature", "simplify"] + (["search"] if plan.error_budget is not None else [])
    run += ["unwrap", "bake"]
    if wanted & {"assets", "lut", "shaders", "preview"}:
        run.append("lut")
    run.append("measure")
    if wanted & {"assets", "textures", "lut"}:
        run.append("export")
    if "shaders" in wanted:
        run.append("shaders")
    if plan.preview is not None:
        run.append("preview")
    return tuple(run)


def _stages(input_path: Path, out: Path, plan: Plan, run: _Run, st: "Stages",
            reuse: _Reuse | None = None) -> tuple[dict[str, str], Plan, dict]:
    """The recipe; each phase writes into ``out``.  Returns the file names by role, the plan as run
    (scales merged, the budget's choice) and the file stages' records (key, outputs, warnings,
    stats) for the next run's reuse."""
    from cdrf_bake.pipeline.cache import key as hash_key

    todo = stages_run(plan)
    run.stats["skipped"] = [s for s in STAGES if s not in todo and s != "search"]
    run.warn(plan.material_warnings)
    with run.stage("load", st):  # load and repair
        loaded, repaired = st.load(plan)
        run.warn(loaded.info.warnings)
        run.stats["load"] = {"info": loaded.info.as_dict(), "repair": repaired.report.as_dict()}

    with run.stage("curvature", st):  # on the full-resolution source
        curv, _ = st.curvature(plan, _sub(run, "curvature"))
        run.warn(curv.warnings)
        plan, merged = st.merged(plan)
        run.stats["curvature"] = {**curv.as_dict(), "merged_into_finest_m": merged,
                                  "baked_scales_m": list(plan.scales_m)}

    with run.stage("simplify", st):
        simp = st.simplify(plan)
        run.warn(simp.stats.warnings)
        run.stats["simplify"] = simp.stats.as_dict()

    if plan.error_budget is not None:
        with run.stage("search", st):
            plan, found = _search(st, plan, _sub(run, "search"))
            run.stats["search"] = found
        if not found["met"]:
            run.warn([warning("W170", f"--error-budget {found['error_budget']:g} not met: the best texture and LUT "
                              f"measured {found['cdrf_p99']:.3g} (shading p99); the mesh or the material limits it here")])

    with run.stage("unwrap", st):
        unw = st.unwrap(plan, _sub(run, "unwrap"))
        run.warn(unw.stats.warnings)
        run.stats["unwrap"] = unw.stats.as_dict()

    with run.stage("bake", st):
        baked, geometry = st.bake(plan, _sub(run, "bake"))
        run.warn(baked.stats.warnings)
        run.stats["bake"] = baked.stats.as_dict()

    lut = None
    if "lut" in todo:
        with run.stage("lut", st):
            lut, run.stats["lut"] = st.lut(plan)

    with run.stage("measure", st):  # the shading error on the surface (cdrf_bake.analysis.measure)
        run.stats["measure"] = st.error(plan, "lut" if lut is not None else "analytic", also_analytic=True)

    # the file stages: each keyed on what its files depend on; unchanged ones reuse the previous files
    root = (*st.root(), _safe_stem(input_path))
    keys = {"export": hash_key(*root, "export", _plan_key(plan, drop=("preview", "light_dir", "view_dir",
                                                                      "preview_size"))),
            "shaders": hash_key(*root, "shaders", st._k_lut(plan)),
            "preview": hash_key(*root, "preview", _plan_key(plan, drop=("formats", "outputs")))}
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
                written, asset = _export(input_path, out, plan, baked, geometry, lut, loaded.info, run)
                return written
            file_stage("export", export)

    if "shaders" in todo:
        with run.stage("shaders"):
            file_stage("shaders", lambda: _shaders(out, lut))

    if plan.preview is not None:
        with run.stage("preview"):
            def preview():
                a = asset if asset is not None else build_asset(input_path, plan, geometry, lut, loaded.info, {})
                return _preview(out, plan, a, baked.image, lut, run)
            file_stage("preview", preview)
    return outputs, plan, files


def _plan_key(plan: Plan, drop: tuple[str, ...]) -> tuple:
    """The plan as a key, without the fields in ``drop`` (config fields, or Plan fields)."""
    cfg = replace(plan.config, **{f: None for f in drop if f in {x.name for x in fields(BakeConfig)}})
    rest = {f.name: getattr(plan, f.name) for f in fields(Plan) if f.name not in drop and f.name != "config"}
    return (cfg, tuple(sorted(rest.items())))


MERGE_FALLBACK = 0.99  # a scale whose ball fell back to the finest fit at this share of vertices is the finest


class Stages:
    """The stages of one input, each memoised by the options it depends on.

    A bake runs each once; the error-budget search and ``cdrf-bake tradeoff`` ask for many
    settings and share what those have in common (the source's curvature, a low poly, its
    unwrap at one size, ...).  ``seconds[key]`` holds the time of the call that computed it.
    """

    def __init__(self, input_path, cache=None):
        self.input_path = Path(input_path)
        self._memo: dict = {}
        self.seconds: dict = {}
        self._inner: list[float] = []  # seconds spent in upstream stages computed inside the running one
        self.cache = cache  # a cdrf_bake.pipeline.cache.StageCache: results of the stages in CACHED kept across runs
        self.computed = 0  # results computed (not memoised, not from the cache): a stage with none was cached
        self._root = None

    CACHED = ("load", "curvature", "simplify", "unwrap", "bake", "lut", "samples", "error")

    def root(self) -> tuple:
        """What every key starts with: the code and libraries, and the input's content."""
        if self._root is None:
            from cdrf_bake.pipeline.cache import environment, input_fingerprint

            self._root = (environment(), input_fingerprint(self.input_path))
        return self._root

    def disk_key(self, key) -> str:
        from cdrf_bake.pipeline.cache import key as hash_key

        return hash_key(*self.root(), key)

    def _get(self, key, compute):
        if key not in self._memo:
            disk = self.cache is not None and key[0] in self.CACHED
            if disk:
                hit, value = self.cache.get(self.disk_key(key))
                if hit:
                    self.seconds.setdefault(key, 0.0)
                    self._memo[key] = value
                    return value
            t0 = time.perf_counter()
            self._inner.append(0.0)
            try:
                value = compute()
            finally:
                inner = self._inner.pop()
            total = time.perf_counter() - t0
            self.seconds[key] = round(total - inner, 4)  # the stage's own time, not its upstream's
            if self._inner:
                self._inner[-1] += total
            self._memo[key] = value
            self.computed += 1
            if disk:
                self.cache.put(self.disk_key(key), value)
        return self._memo[key]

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
        return ("lut", *self._k_bake(plan)[1:], plan.sigma0_m, plan.lut, plan.lut_clamp)

    def stage_seconds(self, plan) -> dict[str, float]:
        """Seconds of each stage the plan's LUT depends on (load ... lut), as first computed."""
        keys = {"load": self._k_load(plan), "curvature": self._k_curvature(plan),
                "simplify": self._k_simplify(plan), "unwrap": self._k_unwrap(plan), "bake": self._k_bake(plan),
                "lut": self._k_lut(plan)}
        return {name: self.seconds[k] for name, k in keys.items() if k in self.seconds}

    def load(self, plan):
        from cdrf_bake.geometry.repair import load_and_repair

        return self._get(self._k_load(plan), lambda: load_and_repair(self.input_path, plan.load))

    def source(self, plan):
        return self.load(plan)[1].mesh

    def curvature(self, plan, step=None):
        """(CurvatureResult at the requested scales, the finest-scale H) of the full-resolution source."""
        from cdrf_bake.geometry.curvature import CurvatureEstimator

        def compute():
            src = self.source(plan)
            est = CurvatureEstimator(src.vertices, src.faces, plan.curvature.chunk)
            res = est.evaluate(plan.curvature, step)
            return res, est.finest(plan.curvature.rings)[0][est.inv]
        return self._get(self._k_curvature(plan), compute)

    def merged(self, plan) -> tuple[Plan, list[float]]:
        """``plan`` with every scale that fell back to the finest fit at >= MERGE_FALLBACK of the vertices
        baked as the finest scale (one channel for all of them); the merged scales (metres)."""
        if plan.requested_scale is not None:
            return plan, [s for s in plan.curvature.scales if s not in plan.scales_m]
        curv, _ = self.curvature(plan)
        nv = len(curv.mean_curvature)
        drop = [j for j, (sc, stats) in enumerate(zip(plan.scales_m, curv.stats))
                if sc > 0 and nv and stats.finest_fallback >= MERGE_FALLBACK * nv]
        if not drop:
            return replace(plan, requested_scale=plan.channel_scale), []
        keep = [j for j in range(len(plan.scales_m)) if j not in drop]
        scales = [plan.scales_m[j] for j in keep]
        if 0.0 not in scales:
            scales.append(0.0)
        index = {j: scales.index(plan.scales_m[j]) for j in keep}
        channel = tuple(index.get(c, scales.index(0.0)) for c in plan.channel_scale)
        return (replace(plan, scales_m=tuple(scales), channel_scale=channel, requested_scale=plan.channel_scale),
                [plan.scales_m[j] for j in drop])

    def values(self, plan) -> np.ndarray:
        """(n, S) H of the source at the plan's baked scales (the finest for a merged one)."""
        curv, finest = self.curvature(plan)
        cols = [curv.mean_curvature[:, list(curv.scales).index(s)] if s in curv.scales else finest
                for s in plan.scales_m]
        return np.stack(cols, axis=1)

    def simplify(self, plan):
        from cdrf_bake.geometry.simplify import simplify

        return self._get(self._k_simplify(plan), lambda: simplify(self.source(plan), plan.simplify))

    def unwrap(self, plan, progress=None):
        from cdrf_bake.geometry.unwrap import unwrap

        return self._get(self._k_unwrap(plan), lambda: unwrap(self.simplify(plan).mesh, plan.unwrap,
                                                             progress=progress))

    def cage(self, plan) -> float:
        return plan.cage_m if plan.cage_m is not None else _cage(self.simplify(plan).stats, self.source(plan))

    def bake(self, plan, progress=None):
        """(BakeResult, asset geometry) of the plan's low poly."""
        curv, _ = self.curvature(plan)
        return self._get(self._k_bake(plan), lambda: _bake(
            self.unwrap(plan).mesh, self.source(plan), self.values(plan), curv.normals, plan,
            self.cage(plan), progress))

    def lut(self, plan):
        """(Lut, stats) sized to the scene: sigma up to the clamp (cdrf_bake.pipeline.budget.clamp_error)."""
        return self._get(self._k_lut(plan), lambda: _lut(plan, self.bake(plan)[0]))

    def samples(self, plan, truth=None):
        """Surface samples of the plan's low poly with the truth there: the source's curvature at the scales
        ``truth`` (default: the plan) asks for, looked up with its transfer."""
        from cdrf_bake.analysis.measure import samples

        truth = truth or plan

        def compute():
            curv, _ = self.curvature(truth)
            geo = self.bake(plan)[1]
            return samples(geo, self.source(plan), curv.mean_curvature, curv.normals, self.cage(plan),
                           truth.bake.transfer)
        return self._get(("samples", *self._k_bake(plan)[1:], truth.curvature, truth.bake.transfer), compute)

    def error(self, plan, shader: str = "lut", truth=None, also_analytic: bool = False) -> dict:
        """cdrf_bake.analysis.measure.shading_error of the plan's bake with its LUT ("lut") or the analytic shader,
        against the truth of ``truth`` (default: the plan; the trade-off report passes its reference)."""
        from cdrf_bake.analysis.measure import shading_error

        truth = truth or plan

        def compute():
            baked = self.bake(plan)[0]
            lut = self.lut(plan)[0] if shader == "lut" else None
            return {"shader": shader, **shading_error(
                self.samples(plan, truth), baked.image, plan.config.precision, plan.sigma0_m, plan.channel_scale,
                truth.requested_scale or truth.channel_scale, lut, plan.lut.domain, also_analytic)}
        key = ("error", shader, also_analytic, *(self._k_lut(plan)[1:] if shader == "lut" else self._k_bake(plan)[1:]),
               plan.config.precision, truth.curvature, truth.bake.transfer, truth.requested_scale or truth.channel_scale)
        return self._get(key, compute)


def with_knobs(plan: Plan, **knobs) -> Plan:
    """``plan`` with texture_size, supersample, lut_size, lut_precision changed (in the config too)."""
    cfg, bake, unwrap, lut = plan.config, plan.bake, plan.unwrap, plan.lut
    if "texture_size" in knobs:
        n = knobs["texture_size"]
        cfg, bake, unwrap = replace(cfg, texture_size=n), replace(bake, size=n), replace(unwrap, resolution=n)
    if "supersample" in knobs:
        cfg, bake = replace(cfg, supersample=knobs["supersample"]), replace(bake, supersample=knobs["supersample"])
    if "lut_size" in knobs:
        from cdrf_bake.core.units import parse_size

        w, h = parse_size(knobs["lut_size"], "--lut-size")
        cfg, lut = replace(cfg, lut_size=knobs["lut_size"]), replace(lut, width=w, height=h)
    if "lut_precision" in knobs:
        lut = replace(lut, precision=knobs["lut_precision"])
    return replace(plan, config=cfg, bake=bake.validate(), unwrap=unwrap.validate(), lut=lut.validate())


def _search(st: Stages, plan: Plan, step) -> tuple[Plan, dict]:
    """--error-budget: cdrf_bake.pipeline.budget.search over real bakes of this scene."""
    from cdrf_bake.pipeline.budget import choose_clamp, search

    budget = plan.error_budget
    start = (plan.bake.size, plan.bake.supersample)
    if plan.lut_clamp is None:
        baked = st.bake(plan)[0]
        plan = replace(plan, lut_clamp=("percentile", choose_clamp(texel_sigma(plan, baked), budget,
                                                                       plan.lut.domain)))

    shader = "lut" if "lut" in stages_run(plan) else "analytic"  # the error the written outputs will have

    def evaluate(size, ss, lut_size, precision):
        p = with_knobs(plan, texture_size=size, supersample=ss, lut_size=lut_size, lut_precision=precision)
        step(f"{size}^2 x{ss}, LUT {lut_size} {precision}")
        return st.error(p, shader)

    t0 = time.perf_counter()
    found = search(budget, start, evaluate, lambda *a: evaluate(*a)["lut_p99"])
    chosen = with_knobs(plan, texture_size=found["texture_size"], supersample=found["supersample"],
                        lut_size=found["lut_size"], lut_precision=found["lut_precision"])
    found = {"error_budget": budget, "metric": "cdrf_p99", "lut_clamp": list(plan.lut_clamp),
             **{k: v for k, v in found.items() if k != "measured"}, "cdrf_p99": found["measured"]["cdrf_p99"],
             "geometric_p99": found["measured"]["geometric_p99"], "seconds": round(time.perf_counter() - t0, 4)}
    return chosen, found


def _sub(run: _Run, stage: str):
    """A progress callback for the inner steps of a long stage (terminal display and --json events)."""
    def report(label: str) -> None:
        run.on_event({"event": "progress", "stage": stage, "label": label})
        if run.progress is not None:
            run.progress.note(f"{stage}: {label}")
    return report


def _cage(simplify_stats, source) -> float:
    """Cage distance for the high -> low rays: twice the measured Hausdorff distance (at least 1e-4 of the
    source's diagonal, so an unsimplified mesh still finds itself)."""
    return float(max(2.0 * simplify_stats.hausdorff_max, 1e-4 * source.bbox_diagonal))


def _bake(low, source, values, source_normals, plan: Plan, cage: float, progress=None):
    """Bake the texture, and the per-vertex curvature and normals of the split low poly.

    The vertex normals are the source's (fitted at the finest scale), looked up like the
    curvature: the low poly's own face normals carry the simplifier's bumps (on a 2k-face
    sphere from fast-simplification up to 0.19 rad off the true normal, against 4e-4 rad
    transferred), and n.l drives the shading.
    """
    from cdrf_bake.geometry.bake import bake, transfer_to_points
    from cdrf_bake.io.meshfile import split_seams_index
    from cdrf_bake.geometry.repair import vertex_normals

    baked = bake(low, source, values, plan.bake, cage=cage, progress=progress)
    index, faces, uv = split_seams_index(low)
    positions = low.vertices[index]
    low_normals = vertex_normals(low)[index]
    s = values.shape[1]
    looked_up = transfer_to_points(positions, low_normals, source, np.c_[values, source_normals], cage=cage,
                                   transfer=plan.bake.transfer)
    normals = looked_up[:, s:]
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-6  # opposite normals across a thin part can cancel: keep the low poly's there
    normals = np.where(ok[:, None], normals / np.where(ok, length, 1.0)[:, None], low_normals)
    return baked, {"positions": positions, "normals": normals, "uv": uv, "faces": faces,
                   "curvature": looked_up[:, :s]}


def texel_sigma(plan: Plan, baked) -> np.ndarray:
    """(k,) sigma = max_c sigma0_c |H| over the covered texels (what the LUT's v axis must hold)."""
    tex = baked.image[baked.coverage] if baked.coverage.any() else np.zeros((0, baked.image.shape[2]))
    if not len(tex):
        return np.zeros(0)
    return np.max([plan.sigma0_m[c] * np.abs(tex[:, s]) for c, s in enumerate(plan.channel_scale)], axis=0)


def _lut(plan: Plan, baked):
    """The generic LUT, its sigma range clamped at a percentile of the covered texels' sigma (default p99.9).

    The scene's maximum is 2.3-7x its p99.9 on real scans (a few crease and noise texels:
    docs/design/tradeoff-research.md, table 4) and would spend the table's rows on them; the
    clamped texels read the top row.  The stats say how many and the worst error that costs.
    """
    from cdrf_bake.model.lut import bake_generic
    from cdrf_bake.pipeline.budget import clamp_error

    sig = texel_sigma(plan, baked)
    kind, value = plan.lut_clamp or ("percentile", 99.9)
    scene_max = float(sig.max(initial=0.0))
    clamp = value if kind == "sigma" else (float(np.percentile(sig, value)) if sig.size else 0.0)
    sigma_max = float(max(clamp, LUT_SIGMA_FLOOR))
    lut = bake_generic(replace(plan.lut, sigma_max=sigma_max), measure=False)
    over = sig > lut.v_max
    stats = {"v_max": lut.v_max, "width": lut.width, "height": lut.height, "precision": lut.precision,
             "clamp": f"p{value:g}" if kind == "percentile" else f"{value:g} rad", "sigma_scene_max": scene_max,
             "clamped_texel_fraction": float(over.mean()) if sig.size else 0.0,
             "clamp_error_max": clamp_error(sig[over], lut.v_max, lut.domain),
             "max_error": lut.stats.get("max_error"), "rms_error": lut.stats.get("rms_error"),
             "tolerance": lut.stats.get("tolerance")}
    return lut, stats


def _export(input_path: Path, out: Path, plan: Plan, baked, geo: dict, lut, info, run: _Run):
    """Write the requested files: textures (EXR + PNG), lut.exr, and the assets (which need both as sidecars)."""
    from cdrf_bake.io.gltf import write_gltf
    from cdrf_bake.io.textures import encode_curvature_png, write_curvature_exr
    from cdrf_bake.io.usd import write_usd
    from cdrf_bake.core.files import write_bytes
    from cdrf_bake.io.lutfile import write_lut

    assets = "assets" in plan.outputs
    outputs, png, decode = {}, None, None
    if assets or "textures" in plan.outputs:
        outputs.update(curvature_exr="curvature.exr", curvature_png="curvature.png")
        run.warn(write_curvature_exr(out / "curvature.exr", baked.image, baked.coverage, plan.scales_m,
                                     precision=plan.config.precision))
        png, decode = encode_curvature_png(baked.image, baked.coverage)
        write_bytes(out / "curvature.png", png)
    if assets or "lut" in plan.outputs:
        outputs["lut"] = "lut.exr"
        write_lut(out / "lut.exr", lut)
    asset = build_asset(input_path, plan, geo, lut, info, dict(outputs), decode)
    for fmt in plan.formats if assets else ():
        name = f"{asset.name}.{fmt}"
        if fmt in ("glb", "gltf"):
            written = write_gltf(out / name, asset, png)
        else:
            written = write_usd(out / name, asset, curvature_png_name="curvature.png")
        outputs[fmt if fmt != "usda" else "usd"] = name
        for extra in written:
            if Path(extra).name != name:
                outputs[f"{fmt}_{Path(extra).suffix[1:]}"] = Path(extra).name
    return outputs, asset


def build_asset(input_path: Path, plan: Plan, geo: dict, lut, info, textures: dict, decode=None):
    """The ExportAsset of a bake (what export writes and the preview renders)."""
    from cdrf_bake.io.asset import ExportAsset

    return ExportAsset(
        positions=geo["positions"], normals=geo["normals"], uv=geo["uv"], faces=geo["faces"],
        curvature=geo["curvature"], scales_m=plan.scales_m, sigma0_m=plan.sigma0_m,
        channel_scale=plan.channel_scale, material=plan.material, up_axis=(info.up_axis or "Y"),
        textures=textures, png_decode=decode or (), lut=_lut_mapping(lut) if lut is not None else {},
        name=_safe_stem(input_path))


def _lut_mapping(lut) -> dict:
    a = lut.attributes()
    return {"v_axis": lut.v_axis, "v_max": float(lut.v_max), "width": lut.width, "height": lut.height,
            "domain": lut.domain, "u_map": a["cdrf:u_map"], "v_map": a["cdrf:v_map"]}


def _safe_stem(path: Path) -> str:
    stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in path.stem) or "asset"
    return stem


def _shaders(out: Path, lut) -> dict[str, str]:
    from cdrf_bake.model.shaders import ShaderOptions, generate
    from cdrf_bake.core.files import write_text

    write_text(out / "cdrf.glsl", generate(ShaderOptions("glsl"), (lut,)))
    write_text(out / "cdrf.hlsl", generate(ShaderOptions("hlsl"), (lut,)))
    return {"glsl": "cdrf.glsl", "hlsl": "cdrf.hlsl"}


def _preview(out: Path, plan: Plan, asset, image, lut, run: _Run) -> dict[str, str]:
    from cdrf_bake.render.preview import render_asset, tonemap, write_png

    r = render_asset(asset, image, lut, plan.preview)
    write_png(out / "preview.png", tonemap(r.image, plan.preview.exposure))
    run.stats["preview"] = {"size": list(plan.preview.size), "covered_pixels": int(r.mask.sum())}
    return {"preview": "preview.png"}

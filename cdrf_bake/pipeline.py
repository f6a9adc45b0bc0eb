"""The ``bake`` pipeline: stage graph, resolved options, manifest and depfile.

    load -> repair -> curvature (full-resolution source) -> simplify -> unwrap
         -> bake (texels of the low poly <- source curvature) -> LUT -> export
         -> shaders -> preview -> manifest.json (+ depfile)

Every option lives in :class:`BakeConfig`; the CLI flags and the TOML file
(``--config bake.toml``) set the same fields (TOML keys are the field names,
unknown keys are errors), CLI over TOML over the defaults here.  ``resolve``
turns a config into the options of each stage, which the manifest records in
full.

Outputs are written into a staging folder inside OUTDIR and moved into place
only when every stage has succeeded, the manifest last: a failed run leaves
the previous outputs as they were.  Outputs are byte-identical for the same
input and options; only the manifest's ``timings`` differ between runs.

Conventions: metres and 1/m everywhere; curvature positive where convex; the
shading channel c uses the curvature scale ``channel_scale[c]`` and
``sigma_c = sigma0_c * |H|`` (see cdrf_bake.export.asset).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__
from .errors import InputError, WriteError
from .units import parse_scales, parse_vector

FORMATS = ("glb", "gltf", "usda", "usdc", "usdz")
FORMAT_ALIASES = {"usd": "usda"}
LUT_SIGMA_FLOOR = 1e-3  # radians: the LUT's sigma range for a scene with no measurable curvature


@dataclass(frozen=True)
class BakeConfig:
    """Every option of ``cdrf-bake bake``; the TOML keys are these field names.

    material: preset name (cdrf_bake.materials); sigma0: "2.2mm,1.8mm,1.5mm"
    or one length (grey), overrides the material's sigma0.
    scales: curvature scales "0,2mm,..." (0 = finest); default: the distinct
    sigma0 values, one per shading channel.
    """

    material: str | None = None
    sigma0: str | None = None
    units: str = "m"
    simplifier: str | None = None  # default: fast, or quality with uv = "keep" (fast drops UVs)
    target_faces: int = 20000
    scales: str | None = None
    uv: str = "xatlas"
    chart_padding: int = 4
    texels_per_unit: str | None = None  # e.g. "200" texels per metre; default: fill one texture_size^2 atlas
    brute_force: bool = False
    texture_size: int = 1024
    supersample: int = 1
    padding: str = "fill"
    transfer: str = "ray"
    cage: str | None = None  # ray reach, e.g. "2mm"; default: twice the simplification's Hausdorff distance
    precision: str = "half"
    lut_size: str = "512x128"
    lut_tolerance: str | None = None  # e.g. "2e-3": the smallest LUT whose measured max error is within it
    domain: str = "line"  # the blur's domain (cdrf_bake.model): line (the paper's) or circle (energy-conserving)
    formats: str = "glb,usda"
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
            raise InputError(f"cannot read config {p}: {e.strerror or e}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"config {p}: not valid TOML ({e})") from None
        data = data.get("bake", data)  # keys at the top level or under [bake]
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise InputError(f"config {p}: unknown key(s) {', '.join(unknown)} (known: {', '.join(known)})")
        for k, v in data.items():
            if isinstance(v, list) and k in ("formats", "scales", "sigma0"):
                v = data[k] = ",".join(str(x) for x in v)
            want = known[k].type.replace(" | None", "")
            ok = {"int": isinstance(v, int) and not isinstance(v, bool), "bool": isinstance(v, bool),
                  "str": isinstance(v, str)}[want]
            if not ok:
                raise InputError(f"config {p}: {k} must be {'true or false' if want == 'bool' else 'an integer' if want == 'int' else 'a string'} (got {v!r})")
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

    @property
    def sigma0_source(self) -> str:
        """Where sigma0 came from: --sigma0, or the preset's fit (photons, normalization)."""
        if self.config.sigma0:
            return "--sigma0"
        from . import materials

        return materials.get(self.material).sigma0_source

    @property
    def material_warnings(self) -> list[str]:
        """A preset whose fit is poor (RMS > 0.1 of the flat reflectance in a channel) says so."""
        if self.config.sigma0:
            return []
        from . import materials

        fitted = materials.get(self.material).fitted or {}
        bad = [f"{'RGB'[c]} {r:.2f}" for c, r in enumerate(fitted.get("rms", ())) if r > 0.1]
        return [f"material {self.material}: one Gaussian fits it poorly (fit RMS {', '.join(bad)} of the flat "
                "reflectance; see cdrf-bake materials): expect the blur to be approximate"] if bad else []

    def as_dict(self) -> dict:
        def opts(o):
            return None if o is None else {k: _jsonable(v) for k, v in asdict(o).items()}

        return {"config": asdict(self.config), "material": self.material,
                "sigma0_m": list(self.sigma0_m), "sigma0_source": self.sigma0_source, "scales_m": list(self.scales_m),
                "channel_scale": list(self.channel_scale), "formats": list(self.formats), "cage_m": self.cage_m,
                "stages": {name: opts(getattr(self, name)) for name in
                           ("load", "simplify", "curvature", "unwrap", "bake", "lut", "preview")}}


def _jsonable(v):
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _sigma0(cfg: BakeConfig) -> tuple[str, tuple[float, float, float]]:
    from . import materials
    from .units import parse_lengths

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
    from .units import parse_length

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
    from .bake import BakeOptions
    from .curvature import CurvatureOptions
    from .lut import LutOptions
    from .mesh import LoadOptions
    from .simplify import SimplifyOptions
    from .unwrap import UnwrapOptions
    from .units import parse_size

    material, sigma0 = _sigma0(cfg)
    scales, channel_scale = _channel_scales(sigma0, cfg.scales)
    if cfg.uv not in ("xatlas", "keep"):
        raise InputError(f"--uv must be xatlas or keep (got {cfg.uv!r})")
    lw, lh = parse_size(cfg.lut_size, "--lut-size")
    bake = BakeOptions(size=cfg.texture_size, supersample=cfg.supersample, padding=_padding(cfg.padding),
                       transfer=cfg.transfer).validate()  # first: it names --texture-size
    preview = None
    if cfg.preview:
        from .preview import PreviewOptions

        pw, ph = parse_size(cfg.preview_size, "--preview-size")
        preview = PreviewOptions(light_dir=cfg.light_dir and parse_vector(cfg.light_dir, "--light-dir"),
                                 view_dir=cfg.view_dir and parse_vector(cfg.view_dir, "--view-dir"),
                                 size=(pw, ph)).validate(size_flag="--preview-size")
    return Plan(
        config=cfg, material=material, sigma0_m=tuple(sigma0), scales_m=scales, channel_scale=channel_scale,
        formats=_formats(cfg.formats), cage_m=_cage_option(cfg.cage),
        load=LoadOptions(units=cfg.units).validate(),
        simplify=SimplifyOptions(simplifier=cfg.simplifier or ("quality" if cfg.uv == "keep" else "fast"),
                                 target_faces=cfg.target_faces,
                                 keep_uv=cfg.uv == "keep").validate(),
        curvature=CurvatureOptions(scales=scales).validate(),
        bake=bake,
        unwrap=UnwrapOptions(method=cfg.uv, resolution=cfg.texture_size, padding=cfg.chart_padding,
                             texels_per_unit=_positive(cfg.texels_per_unit, "--texels-per-unit"),
                             brute_force=cfg.brute_force).validate(),
        lut=LutOptions(width=lw, height=lh, precision=cfg.precision, domain=cfg.domain,
                       tolerance=_positive(cfg.lut_tolerance, "--lut-tolerance")).validate(),
        preview=preview,
    )


# --- running -------------------------------------------------------------------

STAGES = ("load", "curvature", "simplify", "unwrap", "bake", "lut", "export", "shaders", "preview")


class _Run:
    """Timings, stats, warnings and events of one bake."""

    def __init__(self, on_event: Callable[[dict], None] | None, progress):
        self.timings: dict[str, float] = {}
        self.stats: dict[str, dict] = {}
        self.warnings: list[str] = []
        self.on_event = on_event or (lambda e: None)
        self.progress = progress

    @contextlib.contextmanager
    def stage(self, name: str):
        """Time the block as stage ``name``; report start and done (not done when it raises)."""
        t0 = time.perf_counter()
        self.on_event({"event": "stage", "stage": name, "status": "start"})
        yield
        dt = round(time.perf_counter() - t0, 4)
        self.timings[name] = dt
        self.on_event({"event": "stage", "stage": name, "status": "done", "seconds": dt})
        if self.progress is not None:
            self.progress.step(name)

    def warn(self, messages) -> None:
        for m in messages:
            if m not in self.warnings:
                self.warnings.append(m)
                self.on_event({"event": "warning", "message": m})


def run_bake(input_path: str | os.PathLike, outdir: str | os.PathLike, plan: Plan,
             on_event: Callable[[dict], None] | None = None, progress=None,
             depfile: str | os.PathLike | None = None, extra_deps: tuple = ()) -> dict:
    """Run every stage of ``plan`` on ``input_path``; write OUTDIR; return the manifest dict.

    on_event: called with one JSON-ready dict per stage start/end, warning and inner progress step.
    progress: a cdrf_bake.progress.Progress over STAGES (terminal display), or None.
    depfile: also write a Make/Ninja depfile: every output depends on the input and ``extra_deps``.
    """
    from .files import sha256

    input_path, outdir = Path(input_path), Path(outdir)
    if not input_path.is_file():
        raise InputError(f"cannot read {input_path}: " + ("it is a folder" if input_path.is_dir() else "no such file"))
    if depfile is not None:
        from .files import check_output

        check_output(depfile)
    created = _check_outdir(outdir)
    run = _Run(on_event, progress)
    stage_dir = Path(tempfile.mkdtemp(prefix=".cdrf-stage-", dir=outdir))
    ok = False
    try:
        outputs = _stages(input_path, stage_dir, plan, run)
        manifest = {
            "tool": "cdrf-bake", "version": __version__,
            "input": {"path": str(input_path), "sha256": sha256(input_path)},
            "options": plan.as_dict(),
            "outputs": {role: {"file": name, "sha256": sha256(stage_dir / name)}
                        for role, name in sorted(outputs.items())},
            "timings": run.timings,
            "stats": run.stats,
            "warnings": run.warnings,
        }
        _publish(stage_dir, outdir, sorted(outputs.values()), manifest)
        ok = True
    finally:
        shutil.rmtree(stage_dir, ignore_errors=True)
        if created and not ok and not any(outdir.iterdir()):
            outdir.rmdir()  # a failed first run leaves no empty folder behind
    if depfile is not None:
        write_depfile(depfile, [outdir / n for n in sorted(outputs.values())] + [outdir / "manifest.json"],
                      [input_path, *map(Path, extra_deps)])
    return manifest


def _check_outdir(outdir: Path) -> bool:
    """Make OUTDIR if needed (True when this call created it); WriteError if it cannot be written."""
    if outdir.exists() and not outdir.is_dir():
        raise WriteError(f"cannot write {outdir}: it is a file, not a folder")
    created = not outdir.exists()
    try:
        outdir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WriteError(f"cannot create {outdir}: {e.strerror or e}") from None
    if not os.access(outdir, os.W_OK):
        raise WriteError(f"cannot write {outdir}: folder is not writable")
    return created


def _publish(stage_dir: Path, outdir: Path, names: list[str], manifest: dict) -> None:
    """Move the staged outputs into OUTDIR, then write the manifest (atomically, last)."""
    from .files import write_text

    try:
        for name in names:
            os.replace(stage_dir / name, outdir / name)
    except OSError as e:
        raise WriteError(f"cannot write {outdir / name}: {e.strerror or e}") from None
    write_text(outdir / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def write_depfile(path, targets: list[Path], deps: list[Path]) -> None:
    """Make/Ninja depfile: ``target ...: dep ...`` with spaces, # and $ escaped."""
    from .files import write_text

    def esc(p: Path) -> str:
        return str(p).replace("\\", "\\\\").replace(" ", "\\ ").replace("#", "\\#").replace("$", "$$")

    text = " ".join(esc(t) for t in targets) + ": " + " ".join(esc(d) for d in deps) + "\n"
    write_text(path, text)


def _stages(input_path: Path, out: Path, plan: Plan, run: _Run) -> dict[str, str]:
    """The recipe; each phase writes into ``out`` and returns its file names by role."""
    from .curvature import curvature
    from .mesh import load_and_repair
    from .simplify import simplify
    from .unwrap import unwrap

    run.warn(plan.material_warnings)
    with run.stage("load"):  # load and repair
        loaded, repaired = load_and_repair(input_path, plan.load)
        source = repaired.mesh
        run.warn(loaded.info.warnings)
        run.stats["load"] = {"info": loaded.info.as_dict(), "repair": repaired.report.as_dict()}

    with run.stage("curvature"):  # on the full-resolution source
        curv = curvature(source.vertices, source.faces, plan.curvature, _sub(run, "curvature"))
        run.warn(curv.warnings)
        run.stats["curvature"] = curv.as_dict()
        values = curv.mean_curvature
        source_normals = curv.normals

    with run.stage("simplify"):
        simp = simplify(source, plan.simplify)
        run.warn(simp.stats.warnings)
        run.stats["simplify"] = simp.stats.as_dict()

    with run.stage("unwrap"):
        unw = unwrap(simp.mesh, plan.unwrap, progress=_sub(run, "unwrap"))
        run.warn(unw.stats.warnings)
        run.stats["unwrap"] = unw.stats.as_dict()
        low = unw.mesh

    cage = plan.cage_m if plan.cage_m is not None else _cage(simp.stats, source)
    with run.stage("bake"):
        baked, asset_geometry = _bake(low, source, values, source_normals, plan, cage, run)

    with run.stage("lut"):
        lut = _lut(plan, baked, asset_geometry["curvature"])
        run.stats["lut"] = {"v_max": lut.v_max, "width": lut.width, "height": lut.height,
                            "max_error": lut.stats.get("max_error"), "rms_error": lut.stats.get("rms_error"),
                            "tolerance": lut.stats.get("tolerance")}

    with run.stage("export"):
        outputs, asset = _export(input_path, out, plan, baked, asset_geometry, lut, loaded.info, run)

    with run.stage("shaders"):
        outputs.update(_shaders(out, lut))

    if plan.preview is not None:
        with run.stage("preview"):
            outputs.update(_preview(out, plan, asset, baked.image, lut, run))
    else:
        run.stats["skipped"] = ["preview"]
    return outputs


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


def _bake(low, source, values, source_normals, plan: Plan, cage: float, run: _Run):
    """Bake the texture, and the per-vertex curvature and normals of the split low poly.

    The vertex normals are the source's (fitted at the finest scale), looked up like the
    curvature: the low poly's own face normals carry the simplifier's bumps (on a 2k-face
    sphere from fast-simplification up to 0.19 rad off the true normal, against 4e-4 rad
    transferred), and n.l drives the shading.
    """
    from .bake import bake, transfer_to_points
    from .export.meshfile import split_seams_index
    from .mesh import vertex_normals

    baked = bake(low, source, values, plan.bake, cage=cage, progress=_sub(run, "bake"))
    run.warn(baked.stats.warnings)
    run.stats["bake"] = baked.stats.as_dict()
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


def _lut(plan: Plan, baked, vertex_curvature: np.ndarray):
    """The generic LUT, its sigma range the largest sigma0_c * |H| present on the texture or the vertices."""
    from .lut import bake_generic

    tex = baked.image[baked.coverage] if baked.coverage.any() else np.zeros((0, baked.image.shape[2]))
    sig = [plan.sigma0_m[c] * max(np.abs(tex[:, s]).max(initial=0.0), np.abs(vertex_curvature[:, s]).max(initial=0.0))
           for c, s in enumerate(plan.channel_scale)]
    sigma_max = float(max(max(sig), LUT_SIGMA_FLOOR))
    return bake_generic(replace(plan.lut, sigma_max=sigma_max))


def _export(input_path: Path, out: Path, plan: Plan, baked, geo: dict, lut, info, run: _Run):
    from .export.asset import ExportAsset
    from .export.gltf import write_gltf
    from .export.textures import encode_curvature_png, write_curvature_exr
    from .export.usd import write_usd
    from .files import write_bytes
    from .lut import write_lut

    outputs = {"curvature_exr": "curvature.exr", "curvature_png": "curvature.png", "lut": "lut.exr"}
    run.warn(write_curvature_exr(out / "curvature.exr", baked.image, baked.coverage, plan.scales_m,
                                 precision=plan.config.precision))
    png, decode = encode_curvature_png(baked.image, baked.coverage)
    write_bytes(out / "curvature.png", png)
    write_lut(out / "lut.exr", lut)
    stem = _safe_stem(input_path)
    asset = ExportAsset(
        positions=geo["positions"], normals=geo["normals"], uv=geo["uv"], faces=geo["faces"],
        curvature=geo["curvature"], scales_m=plan.scales_m, sigma0_m=plan.sigma0_m,
        channel_scale=plan.channel_scale, material=plan.material, up_axis=(info.up_axis or "Y"),
        textures=dict(outputs), png_decode=decode, lut=_lut_mapping(lut), name=stem)
    for fmt in plan.formats:
        name = f"{stem}.{fmt}"
        if fmt in ("glb", "gltf"):
            written = write_gltf(out / name, asset, png)
        else:
            written = write_usd(out / name, asset, curvature_png_name="curvature.png")
        outputs[fmt if fmt != "usda" else "usd"] = name
        for extra in written:
            if Path(extra).name != name:
                outputs[f"{fmt}_{Path(extra).suffix[1:]}"] = Path(extra).name
    return outputs, asset


def _lut_mapping(lut) -> dict:
    a = lut.attributes()
    return {"v_axis": lut.v_axis, "v_max": float(lut.v_max), "width": lut.width, "height": lut.height,
            "domain": lut.domain, "u_map": a["cdrf:u_map"], "v_map": a["cdrf:v_map"]}


def _safe_stem(path: Path) -> str:
    stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in path.stem) or "asset"
    return stem


def _shaders(out: Path, lut) -> dict[str, str]:
    from .export.shaders import ShaderOptions, generate
    from .files import write_text

    write_text(out / "cdrf.glsl", generate(ShaderOptions("glsl"), (lut,)))
    write_text(out / "cdrf.hlsl", generate(ShaderOptions("hlsl"), (lut,)))
    return {"glsl": "cdrf.glsl", "hlsl": "cdrf.hlsl"}


def _preview(out: Path, plan: Plan, asset, image, lut, run: _Run) -> dict[str, str]:
    from .preview import render_asset, tonemap, write_png

    r = render_asset(asset, image, lut, plan.preview)
    write_png(out / "preview.png", tonemap(r.image, plan.preview.exposure))
    run.stats["preview"] = {"size": list(plan.preview.size), "covered_pixels": int(r.mask.sum())}
    return {"preview": "preview.png"}

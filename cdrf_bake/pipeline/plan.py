"""A bake's options resolved, once and before any stage runs, into what every stage runs with.

``resolve`` validates a :class:`cdrf_bake.pipeline.options.BakeConfig` (InputError naming the
flag) and returns a frozen :class:`Plan`: the config with the ``--quality`` preset and the
defaults filled in, and each stage's own Options.  Nothing rewrites it afterwards: what a
stage learns while running (the curvature scales merged into the finest, the ``--error-budget``
search's choice) is part of that stage's result (cdrf_bake.pipeline.stages) and the manifest
records both (cdrf_bake.pipeline.manifest).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from cdrf_bake.core.errors import InputError, warning
from cdrf_bake.core.units import parse_scales, parse_vector
from cdrf_bake.pipeline.options import DEFAULT_OUTPUTS, FORMAT_ALIASES, FORMATS, OUTPUTS, BakeConfig, filled, preset

STAGES = ("load", "curvature", "simplify", "search", "unwrap", "bake", "thickness", "normal_map", "lut", "measure",
          "export", "shaders", "preview")
# run only when asked (--error-budget, --outputs) or the measurement asks (normal_map): never "skipped"
ON_REQUEST = ("search", "thickness", "normal_map")


@dataclass(frozen=True)
class Plan:
    """A config resolved into what every stage runs with (frozen: a stage's findings go into its result).

    scales_m, channel_scale: the curvature scales requested and each shading channel's scale among
    them (the curvature stage may bake some as the finest: cdrf_bake.pipeline.stages.Layout).
    """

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
    outputs: tuple[str, ...] = DEFAULT_OUTPUTS
    project_lut: tuple[str, str] | None = None  # --lut: (absolute path, sha256 of its bytes); None: bake one
    thickness: object | None = None  # ThicknessOptions when --outputs asks for the thickness map, else None
    normal_map_size: int | None = None  # --normal-map-size (texels); None: the texture size
    # --outputs not given: the geometric p99 over which the run adds the normal map (the preset's, or the
    # --error-budget; cdrf_bake.pipeline.budget.decide_normal_map); None: --outputs says
    normal_map_bound: float | None = None
    env_map: tuple[str, str] | None = None  # --env FILE: (absolute path, sha256 of its bytes); None: built in or none
    # --profile / --burley: the material model (cdrf_bake.model.profiles) and the flag's text; None: one Gaussian
    # per channel (sigma0_m).  The model's own values key the stages, never the file's path
    profile: object | None = None
    profile_spec: str | None = None

    @property
    def material_table(self) -> bool:
        """The LUT is the material table f(n.l, |kappa|) of ``profile``: a model one Gaussian per channel cannot
        hold (a model that ``is_single`` bakes exactly as --sigma0 with its sigma0_m)."""
        return self.profile is not None and not self.profile.is_single

    @property
    def sigma0_source(self) -> str:
        """Where sigma0 came from: --sigma0, or the preset's fit (photons, normalization)."""
        if self.config.sigma0:
            return "--sigma0"
        if self.profile_spec is not None:
            return self.profile_spec
        from cdrf_bake.model import materials

        return materials.get(self.material).sigma0_source

    @property
    def material_warnings(self) -> list[str]:
        """A preset whose fit is poor (RMS > 0.1 of the flat reflectance in a channel) says so and names its
        fitted model; a model with a transmission term but no thickness map among the outputs says that."""
        if self.profile is not None:
            if getattr(self.profile, "transmission", None) is not None and "thickness" not in self.outputs:
                return [warning("W165", f"{self.profile_spec}: the model's transmission term reads the thickness "
                                "map, which --outputs leaves out: add thickness (the snippet's cdrf_transmission "
                                "then has it)")]
            return []
        if self.config.sigma0:
            return []
        from cdrf_bake.model import materials

        fitted = materials.get(self.material).fitted or {}
        bad = [f"{'RGB'[c]} {r:.2f}" for c, r in enumerate(fitted.get("rms", ())) if r > 0.1]
        best = materials.get(self.material).best_model
        fix = f"; --profile {self.material} bakes its fitted {best}" if best and best != "cdrf" else ""
        return [warning("W160", f"material {self.material}: one Gaussian fits it poorly (fit RMS {', '.join(bad)} "
                        f"of the flat reflectance; see cdrf-bake materials): expect the blur to be approximate{fix}")
                ] if bad else []

    def as_dict(self) -> dict:
        def opts(o):
            return None if o is None else {k: _jsonable(v) for k, v in asdict(o).items()}

        return {"config": asdict(self.config), "material": self.material,
                "sigma0_m": list(self.sigma0_m), "sigma0_source": self.sigma0_source, "scales_m": list(self.scales_m),
                "channel_scale": list(self.channel_scale), "formats": list(self.formats), "cage_m": self.cage_m,
                "quality": self.quality, "error_budget": self.error_budget, "lut_clamp": self.lut_clamp and list(self.lut_clamp),
                "project_lut": self.project_lut and {"path": self.project_lut[0], "sha256": self.project_lut[1]},
                "outputs": list(self.outputs), "normal_map_bound": self.normal_map_bound,
                "normal_map_size": self.normal_map_size, "requested_channel_scale": list(self.channel_scale),
                "stages": {name: opts(getattr(self, name)) for name in
                           ("load", "simplify", "curvature", "unwrap", "bake", "lut", "preview", "thickness")},
                **({"env_map": {"path": self.env_map[0], "sha256": self.env_map[1]}} if self.env_map else {}),
                **({"profile": self.profile_record()} if self.profile is not None else {})}

    def profile_record(self) -> dict:
        """The manifest's ``options.profile``: where the model came from (the flag's text; the file's absolute
        path and sha256 for a FIT.json) and the model itself (its to_dict), which LUT serves it, and (``fit``,
        where the spec carries it: cdrf_bake.model.profiles.figures) its own error on the simulated spheres."""
        from cdrf_bake.model.profiles import figures, spec_path

        path = spec_path(self.config.profile) if self.config.profile is not None else None
        rec = {"spec": self.profile_spec, "model": self.profile.to_dict(), "is_single": bool(self.profile.is_single),
               "lut": "material" if self.material_table else "generic"}
        fit = figures(self.config.profile) if self.config.profile is not None else None
        if fit is not None:  # what the model itself errs against the spheres it was fitted to
            rec["fit"] = fit
        if path is not None:
            from cdrf_bake.core.files import sha256

            rec.update(path=str(path), sha256=sha256(path) if path.is_file() else None)
        return rec


def _jsonable(v):
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def _profile(cfg: BakeConfig):
    """(material model, the flag's text) of --profile or --burley, or (None, None); InputError where they
    clash with each other or with --sigma0."""
    given = [f for f, v in (("--profile", cfg.profile), ("--burley", cfg.burley), ("--sigma0", cfg.sigma0)) if v]
    if cfg.profile is None and cfg.burley is None:
        return None, None
    if len(given) > 1:
        raise InputError(f"{' and '.join(given)} each give the material's blur: pass one of them")
    if cfg.profile is not None:
        from cdrf_bake.model.profiles import load

        return load(cfg.profile), f"--profile {cfg.profile}"
    try:
        from cdrf_bake.model.burley import parse_spec
    except ImportError:
        raise InputError("--burley needs cdrf_bake.model.burley, which this cdrf-bake does not have") from None
    return parse_spec(str(cfg.burley)), f"--burley {cfg.burley}"


def _sigma0(cfg: BakeConfig, model=None) -> tuple[str, tuple[float, float, float]]:
    from cdrf_bake.model import materials
    from cdrf_bake.core.units import parse_lengths

    if model is not None:  # --material still names it (its flat colour); the model's widths are its scales
        s = tuple(float(x) for x in model.sigma0_m)
        if not (len(s) == 3 and all(np.isfinite(x) and x >= 0 for x in s) and any(x > 0 for x in s)):
            raise InputError(f"material model {model.name}: its per-channel widths sigma0_m must be finite, >= 0 "
                             f"and not all 0 (got {s})")
        return (cfg.material or model.name), s
    if cfg.sigma0:
        _not_negative(cfg.sigma0, "--sigma0")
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
    _not_negative(scales_text, "--scales")
    scales = parse_scales(scales_text)
    if len(set(scales)) != len(scales):
        raise InputError(f"--scales must be distinct (got {scales_text!r})")
    positive = [s for s in scales if s > 0]
    floor = min(positive) if positive else 1.0
    logs = np.log([s if s > 0 else floor * 0.5 for s in scales])
    return scales, tuple(int(np.argmin(np.abs(logs - np.log(s)))) for s in sigma0)


def _not_negative(text: str, flag: str, bound: str = ">= 0") -> None:
    """A length given negative says so (not that it needs a unit: "-1" -> "-1mm" is negative too)."""
    if any(part.strip().startswith("-") for part in str(text).split(",")):
        raise InputError(f"{flag} must be {bound} (got {text!r}): lengths with units, e.g. 2mm")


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


def crease_angle(text) -> float | None:
    """--crease-angle DEGREES (text or a number) -> radians; 0 or 'off' -> None (no crease handling)."""
    t = str(text).strip().lower()
    if t in ("off", "none", "0", "0.0"):
        return None
    try:
        deg = float(t.removesuffix("deg").removesuffix("°"))
    except ValueError:
        deg = float("nan")
    if not (np.isfinite(deg) and 0 <= deg < 180):
        raise InputError(f"--crease-angle must be degrees from 0 to 180, e.g. 44, or off (got {text!r})")
    return float(np.radians(deg)) if deg > 0 else None


def _cage_option(text) -> float | None:
    from cdrf_bake.core.units import parse_length

    if text is None:
        return None
    _not_negative(text, "--cage", "> 0")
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


def _folders(text) -> tuple[str, ...]:
    """The ``--allow-refs`` folders (os.pathsep-joined text) as absolute, resolved paths (sorted: a key)."""
    import os
    from pathlib import Path

    parts = [p.strip() for p in str(text or "").split(os.pathsep) if p.strip()]
    return tuple(sorted({str(Path(os.path.abspath(os.path.expanduser(p))).resolve()) for p in parts}))


def resolve(cfg: BakeConfig) -> Plan:
    """Validate ``cfg`` and build every stage's options (InputError naming the flag)."""
    from cdrf_bake.geometry.bake import BakeOptions
    from cdrf_bake.geometry.curvature import CurvatureOptions
    from cdrf_bake.model.lut import LutOptions
    from cdrf_bake.io.meshes import LoadOptions
    from cdrf_bake.geometry.simplify import SimplifyOptions
    from cdrf_bake.geometry.unwrap import UnwrapOptions
    from cdrf_bake.core.units import parse_size

    from cdrf_bake.pipeline.budget import DEFAULT_QUALITY, NORMAL_MAP_P99, parse_budget

    knobs = preset(cfg.quality)
    cfg_q = filled(cfg, knobs)
    model, model_spec = _profile(cfg_q)
    material, sigma0 = _sigma0(cfg_q, model)
    scales, channel_scale = _channel_scales(sigma0, cfg_q.scales)
    lw, lh = parse_size(cfg_q.lut_size, "--lut-size")
    bake = BakeOptions(size=cfg_q.texture_size, supersample=cfg_q.supersample, padding=_padding(cfg_q.padding),
                       transfer=cfg_q.transfer, normals=cfg_q.normals,
                       crease_angle=crease_angle(cfg_q.crease_angle)).validate()  # first: it names --texture-size
    outputs = _outputs(",".join(DEFAULT_OUTPUTS) if cfg_q.outputs is None else cfg_q.outputs)
    if cfg_q.outputs is None and getattr(model, "transmission", None) is not None:
        outputs += ("thickness",)  # the model's transmission term reads it (cdrf_bake.model.transmission)
    preview, env_map = None, None
    if cfg_q.preview and "preview" in outputs:
        from cdrf_bake.render.preview import ENV_FLAGS, PreviewOptions, env_fields

        pw, ph = parse_size(cfg_q.preview_size, "--preview-size")
        preview = PreviewOptions(light_dir=cfg_q.light_dir and parse_vector(cfg_q.light_dir, "--light-dir"),
                                 view_dir=cfg_q.view_dir and parse_vector(cfg_q.view_dir, "--view-dir"),
                                 size=(pw, ph), **env_fields({k: getattr(cfg_q, k) for k in ENV_FLAGS})
                                 ).validate(size_flag="--preview-size")
        env_map = _env_map(preview.env)
    budget = parse_budget(cfg_q.error_budget)
    # --outputs not given: the normal map where the measurement says the low poly's normals need it
    normal_bound = None if cfg_q.outputs is not None else NORMAL_MAP_P99[cfg_q.quality or DEFAULT_QUALITY]
    normal_bound = budget if budget is not None and normal_bound is not None else normal_bound
    if budget is not None and cfg_q.lut_tolerance is not None:
        raise InputError("--error-budget chooses the LUT size itself: drop --lut-tolerance")
    lut = LutOptions(width=lw, height=lh, precision=cfg_q.precision, domain=cfg_q.domain,
                     tolerance=_positive(cfg_q.lut_tolerance, "--lut-tolerance")).validate()
    lut_clamp, project = _lut_clamp(cfg_q.lut_clamp), None
    if model is not None and not model.is_single:  # the material table, indexed by |curvature|
        if cfg_q.lut is not None:
            raise InputError(f"--lut is a generic (sigma) table; {model_spec} needs the material table the bake "
                             "sizes to the scene: drop --lut")
        if lut_clamp is not None and lut_clamp[0] == "sigma":
            raise InputError(f"--lut-clamp {cfg_q.lut_clamp}: a material table ({model_spec}) is indexed by "
                             "|curvature|, not sigma: give a percentile of the texels' (e.g. p99.9) or max")
    if cfg_q.lut is not None:
        project, lut = project_lut(cfg_q.lut, cfg)
        lut_clamp = ("sigma", lut.sigma_max)
        cfg_q = replace(cfg_q, lut_size=f"{lut.width}x{lut.height}", domain=lut.domain)
    # the presets' default ("auto") is the quality simplifier for a mesh with UVs, which the asset
    # keeps for the input's material; --uv keep needs it whatever the preset
    simplifier = cfg_q.simplifier or ("quality" if cfg_q.uv == "keep" else knobs["simplifier"])
    return Plan(
        config=cfg_q, material=material, sigma0_m=tuple(sigma0), scales_m=scales, channel_scale=channel_scale,
        formats=_formats(cfg_q.formats), cage_m=_cage_option(cfg_q.cage),
        load=LoadOptions(units=cfg_q.units, scale=_positive(cfg_q.scale, "--scale") or 1.0,
                         allow_refs=_folders(cfg_q.allow_refs)).validate(),
        simplify=SimplifyOptions(simplifier=simplifier, target_faces=cfg_q.target_faces,
                                 keep_uv=cfg_q.uv == "keep").validate(),
        # fits do not reach across the bake's hard edges (None: --crease-angle off)
        curvature=CurvatureOptions(scales=scales, crease_angle=bake.crease_angle).validate(),
        bake=bake,
        unwrap=UnwrapOptions(method=cfg_q.uv, resolution=cfg_q.texture_size, padding=cfg_q.chart_padding,
                             texels_per_unit=_positive(cfg_q.texels_per_unit, "--texels-per-unit"),
                             brute_force=cfg_q.brute_force).validate(),
        lut=lut, preview=preview, quality=cfg_q.quality or "balanced", error_budget=budget,
        lut_clamp=lut_clamp, outputs=outputs, project_lut=project, env_map=env_map, normal_map_size=cfg_q.normal_map_size,
        normal_map_bound=normal_bound, thickness=_thickness(cfg_q.thickness) if "thickness" in outputs else None,
        profile=model, profile_spec=model_spec,
    )


def _thickness(mode):
    from cdrf_bake.geometry.thickness import ThicknessOptions

    return ThicknessOptions(mode=mode or ThicknessOptions().mode).validate()


def _env_map(spec: str | None) -> tuple[str, str] | None:
    """--env: (absolute path, sha256) of a map file (its bytes key the preview, as --lut's do), None for a
    built-in or none; a missing or misnamed file fails now (E109), not after the bake's stages."""
    if spec is None:
        return None
    from cdrf_bake.core.files import sha256
    from cdrf_bake.io.envmap import check_spec

    path = check_spec(spec)
    return None if path is None else (str(path.resolve()), sha256(path))


def project_lut(path_text: str, given: BakeConfig):
    """--lut: ((absolute path, sha256), LutOptions of the table) of a project LUT; InputError unless it is
    a readable generic (sigma) table in an .exr file, of the --domain ``given`` if one is (else the
    bake takes the table's), and no option that sizes the bake's own LUT is ``given`` (the config
    before the preset and defaults)."""
    import os
    from pathlib import Path

    from cdrf_bake.core.files import sha256
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import LutOptions

    clash = [f for f, v in (("--lut-size", given.lut_size), ("--lut-clamp", given.lut_clamp),
                            ("--lut-tolerance", given.lut_tolerance), ("--error-budget", given.error_budget))
             if v is not None]
    if clash:
        raise InputError(f"--lut gives the LUT (its size and sigma range): drop {', '.join(clash)}")
    p = Path(os.path.abspath(os.path.expanduser(str(path_text).strip())))
    if p.suffix.lower() != ".exr":
        raise InputError(f"--lut {p}: a project LUT is an OpenEXR file (.exr), as cdrf-bake lut writes it")
    table = read_lut(p)
    if table.v_axis != "sigma":
        raise InputError(f"--lut {p}: a material table (indexed by curvature) cannot be the bake's LUT; "
                         "give a generic one (cdrf-bake lut without --sigma0)")
    if given.domain is not None and table.domain != given.domain:
        raise InputError(f"--lut {p}: a {table.domain}-domain table, but this bake's --domain is {given.domain}: "
                         f"pass --domain {table.domain} or a {given.domain} table")
    opts = LutOptions(width=table.width, height=table.height, sigma_max=table.v_max, domain=table.domain,
                      precision=table.precision).validate()
    off = _lut_values_off(table)
    if not off <= PROJECT_LUT_MAX_ERROR:
        raise InputError(f"--lut {p}: its values are up to {off:.3g} from f(n.l, sigma) on its header's axes "
                         f"(sigma up to {table.v_max:g} rad, {table.domain}): not a CDRF table; write one with "
                         "cdrf-bake lut")
    return (str(p), sha256(p)), opts


#: a --lut table whose texels are further than this from f(n.l, sigma) at their own axis values holds
#: something else (half storage rounds them by 5e-4 at most)
PROJECT_LUT_MAX_ERROR = 0.01


def _lut_values_off(table) -> float:
    """max |texel - f| over every 8th row and column of a generic table (and its last ones): cheap
    enough for every run, and any table of other values, axes or orientation fails it."""
    from cdrf_bake.model.lut import exact_fn, nodes

    rows = np.unique(np.r_[np.arange(0, table.height, 8), table.height - 1])
    cols = np.unique(np.r_[np.arange(0, table.width, 8), table.width - 1])
    exact = exact_fn("sigma", table.v_max, table.domain)(nodes(table.width)[cols], nodes(table.height)[rows])
    return float(np.abs(table.table[np.ix_(rows, cols)] - exact).max())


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


def with_knobs(plan: Plan, **knobs) -> Plan:
    """A new plan: ``plan`` with texture_size, supersample, lut_size, lut_precision changed (in the config
    too) -- a setting the budget search or ``tradeoff`` measures; ``plan`` itself stays as it is."""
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


def stages_run(plan: Plan) -> tuple[str, ...]:
    """The stages ``plan`` runs, in order: only those its requested outputs need (search: --error-budget)."""
    wanted = set(plan.outputs)
    run = ["load", "curvature", "simplify"] + (["search"] if plan.error_budget is not None else [])
    run += ["unwrap", "bake"] + (["thickness"] if plan.thickness is not None else [])
    run += ["normal_map"] if "normal" in wanted or plan.normal_map_bound is not None else []
    if wanted & {"assets", "lut", "shaders", "preview"}:
        run.append("lut")
    run.append("measure")
    if wanted & {"assets", "textures", "lut", "thickness", "normal"}:
        run.append("export")
    if "shaders" in wanted:
        run.append("shaders")
    if plan.preview is not None:
        run.append("preview")
    return tuple(run)



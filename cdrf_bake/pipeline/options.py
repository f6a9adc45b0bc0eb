"""The option table of ``cdrf-bake bake``: every option declared once, and the config built from it.

Each :class:`Option` names its type, default, unit, range or choices, help text, the stage
that reads it and whether a ``--quality`` preset sets it ("(q)").  Where a stage's own
Options dataclass (cdrf_bake.io.meshes.LoadOptions, geometry.simplify.SimplifyOptions,
geometry.unwrap.UnwrapOptions, geometry.bake.BakeOptions, model.lut.LutOptions,
render.preview.PreviewOptions) holds a default or range, the table reads it from there.

Everything else reads the table: :class:`BakeConfig` (one field per option, None = not
given), the ``bake`` and ``tradeoff`` flags (cdrf_bake.cli.bake, cdrf_bake.cli.tradeoff), the
``--config`` TOML file and batch manifests (``from_mapping``: keys are the option names,
unknown keys get "did you mean"), the quality presets (:data:`QUALITY`) and the manifest's
resolved options (cdrf_bake.pipeline.plan).  Precedence: flag over TOML over the
``--quality`` preset (cdrf_bake.pipeline.budget.PRESETS) over the defaults here.
"""

from __future__ import annotations

import argparse
import difflib
import os
from dataclasses import dataclass, field, make_dataclass, replace
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.units import LOAD_UNITS, PRECISIONS
from cdrf_bake.geometry.bake import MAX_SUPERSAMPLE, NORMALS, TRANSFERS, BakeOptions
from cdrf_bake.geometry.simplify import (
    DEFAULT_TARGET_FACES,
    MIN_TARGET_FACES,
    SIMPLIFIERS,
    SimplifyOptions,
)
from cdrf_bake.geometry.thickness import MODES as THICKNESS_MODES
from cdrf_bake.geometry.thickness import ThicknessOptions
from cdrf_bake.geometry.unwrap import METHODS, UnwrapOptions
from cdrf_bake.geometry.uvcheck import MAX_RESOLUTION, MIN_RESOLUTION
from cdrf_bake.io.envmap import BUILTINS as ENV_BUILTINS
from cdrf_bake.io.meshes import LoadOptions
from cdrf_bake.model.cdrf import DOMAINS
from cdrf_bake.model.lut import LutOptions
from cdrf_bake.model.materials import DEFAULT_MATERIAL
from cdrf_bake.model.profiles import is_builtin
from cdrf_bake.pipeline.budget import DEFAULT_QUALITY, PRESETS
from cdrf_bake.render.preview import ENV_BANDS, PreviewOptions

FORMATS = ("glb", "gltf", "usda", "usdc", "usdz")
FORMAT_ALIASES = {"usd": "usda"}
DEFAULT_FORMATS = ("glb", "usda")
OUTPUTS = ("assets", "textures", "lut", "shaders", "preview", "thickness", "normal")
# what a bake writes unless --outputs says: the thickness map only when asked or when the material model's
# transmission term reads it (cdrf_bake.pipeline.plan);
# the normal map where the run measures that the scene needs it (cdrf_bake.pipeline.budget.decide_normal_map)
DEFAULT_OUTPUTS = ("assets", "textures", "lut", "shaders", "preview")


@dataclass(frozen=True)
class Option:
    """One option of ``bake``: flag ``--name-with-dashes``, TOML key ``name``.

    type: str, int or bool (the TOML type; lengths, sizes and lists are text the plan parses).
    default: the value the plan uses when the option is not given (None: the stage decides,
        as ``help`` says); for a (q) option, the ``balanced`` preset's value.
    fill: the resolved config records the default (False: it stays None, the plan decides).
    unit: the unit of a number or length ("" for none); range: (lo, hi) of an int (None: open).
    choices: the allowed values of a str; stage: the stage that reads it.
    quality: a ``--quality`` preset sets it.  text_numbers: a TOML number means its text;
    lists: a TOML list means its text joined by ``separator`` (a comma; os.pathsep for folders).
    flag: argparse extras (e.g. --no-preview).
    """

    name: str
    type: type
    help: str
    stage: str
    default: object = None
    fill: bool = True
    unit: str = ""
    range: tuple | None = None
    choices: tuple | None = None
    quality: bool = False
    text_numbers: bool = False
    lists: bool = False
    flag: dict = field(default_factory=dict)
    separator: str = ","

    @property
    def flag_name(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def shown_default(self) -> str:
        """The default as the help text says it."""
        v = self.default
        return ("on" if v else "off") if self.type is bool else str(v)


def _size(w, h) -> str:
    return f"{w}x{h}"


class AppendFolder(argparse.Action):
    """A repeatable flag whose values are joined by os.pathsep (as in PATH): one text, like its TOML list."""

    def __call__(self, parser, namespace, values, option_string=None):
        old = getattr(namespace, self.dest, None)
        setattr(namespace, self.dest, values if old is None else old + os.pathsep + values)


_L, _B, _U, _P = LutOptions(), BakeOptions(), UnwrapOptions(), PreviewOptions()

OPTIONS: tuple[Option, ...] = (
    Option("material", str, f"material preset (default {DEFAULT_MATERIAL}; see docs)", "plan"),
    Option("sigma0", str, "sigma0 per channel with units, e.g. 2.2mm,1.8mm,1.5mm (one value: grey)", "plan",
           unit="m", lists=True),
    Option("profile", str, "a material model instead of one Gaussian per channel: a built-in (deon-skin: d'Eon and "
           "Luebke's six-Gaussian skin), a FIT.json of cdrf-bake fit -o (its best model) or FIT.json#MODEL; the "
           "bake's LUT is then the material table f(n.l, |curvature|) (not with --sigma0)", "plan",
           flag={"metavar": "NAME|FIT.json[#MODEL]"}),
    Option("burley", str, "a Burley normalized-diffusion profile (Unity HDRP, Unreal) by its scattering distance per "
           "channel with units, e.g. 1.2mm,0.5mm,0.3mm, baked as the material table (not with --sigma0, --profile)",
           "plan", unit="m", lists=True, flag={"metavar": "R,G,B"}),
    Option("quality", str, f"preset for the knobs marked (q) (default {DEFAULT_QUALITY}); explicit flags win",
           "plan", choices=tuple(PRESETS), fill=False),
    Option("error_budget", str, "cheapest texture/LUT settings whose shading error measured on this scene "
           "(p99, linear radiance) is within this, e.g. 5e-3", "search", text_numbers=True),
    Option("outputs", str, "what to write: assets,textures,lut,shaders,preview,thickness,normal (default "
           "{default}, and normal, the tangent-space normal map, where the low poly's normals shade measurably "
           "far from the source's); stages nothing needs do not run", "plan",
           default=",".join(DEFAULT_OUTPUTS), lists=True, fill=False),
    Option("thickness", str, "thickness map (with --outputs ...,thickness): median distance along -n, or "
           "mean over a 30 degree cone (default {default})", "thickness", default=ThicknessOptions().mode,
           choices=THICKNESS_MODES),
    Option("normal_map_size", int, "normal map size (with --outputs ...,normal), texels (default: the "
           "texture size, on the same atlas)", "normal_map", unit="texels", range=(MIN_RESOLUTION, MAX_RESOLUTION),
           fill=False),
    Option("target_faces", int, "(q) faces of the simplified mesh (default {default})", "simplify",
           default=DEFAULT_TARGET_FACES, range=(MIN_TARGET_FACES, None), quality=True),
    Option("simplifier", str, "(q) (default {default}: quality for an input with UVs, which it keeps, else fast; fast drops UVs)", "simplify",
           default=SimplifyOptions().simplifier, fill=False, choices=SIMPLIFIERS, quality=True),
    Option("texture_size", int, "(q) curvature texture size, texels (default {default})", "bake",
           default=_B.size, unit="texels", range=(MIN_RESOLUTION, MAX_RESOLUTION), quality=True),
    Option("scales", str, "curvature scales, e.g. 0,2mm (default: the material's sigma0 values)", "curvature",
           unit="m", lists=True),
    Option("formats", str, "comma-separated: glb, gltf, usd (=usda), usdc, usdz (default {default})", "export",
           default=",".join(DEFAULT_FORMATS), lists=True),
    Option("uv", str, "unwrap with xatlas, or keep valid input UVs (default {default})", "unwrap",
           default=_U.method, choices=METHODS),
    Option("chart_padding", int, "texels between charts (default {default})", "unwrap", default=_U.padding,
           unit="texels", range=(0, None)),
    Option("texels_per_unit", str, "fixed texel density, texels per metre (default: fill the texture)", "unwrap",
           unit="1/m", text_numbers=True),
    Option("brute_force", bool, "xatlas brute-force packing (denser, 3-10x slower)", "unwrap",
           default=_U.brute_force, flag={"action": "store_const", "const": True}),
    Option("supersample", int, "(q) N: NxN samples per texel (default {default})", "bake",
           default=_B.supersample, range=(1, MAX_SUPERSAMPLE), quality=True),
    Option("padding", str, "fill (whole background, mip-safe; default) or N texels of dilation", "bake",
           default="fill" if _B.padding is None else str(_B.padding), unit="texels"),
    Option("transfer", str, "high->low lookup (default {default})", "bake", default=_B.transfer,
           choices=TRANSFERS),
    Option("normals", str, "the asset's normals: the input's own where it has them (hard edges kept) or "
           "the source's fitted ones (default {default})", "bake", default=_B.normals, choices=NORMALS),
    Option("crease_angle", str, "hard edges: where the input has no normals of its own, split the asset's normals at "
           "edges folding more than this many degrees (0 or off: smooth everywhere; default {default})", "bake",
           default=f"{np.degrees(_B.crease_angle):g}", unit="deg", text_numbers=True, flag={"metavar": "DEGREES"}),
    Option("cage", str, "ray reach with units, e.g. 2mm (default: 2x the simplification's Hausdorff distance)",
           "bake", unit="m"),
    Option("precision", str, "(q) EXR storage (default {default})", "lut", default=_L.precision,
           choices=PRECISIONS, quality=True),
    Option("lut_size", str, "(q) LUT WxH (default {default})", "lut", default=_size(_L.width, _L.height),
           unit="texels", quality=True),
    Option("lut_clamp", str, "LUT sigma range: a percentile of the covered texels' sigma (default p99.9), "
           "max, or radians (a material table, --profile: a percentile of their |curvature|, or max)", "lut",
           unit="rad", text_numbers=True),
    Option("lut_tolerance", str, "instead: the smallest LUT whose measured max error is <= this, e.g. 2e-3",
           "lut", text_numbers=True),
    Option("lut", str, "a project LUT: this generic table (.exr, e.g. from cdrf-bake lut) is the bake's LUT "
           "instead of one sized to the scene, copied byte-identically as lut.exr (one LUT and snippet for many "
           "assets; or a fixed --lut-clamp RADIANS)", "lut", flag={"metavar": "LUT.exr"}),
    Option("domain", str, "blur domain: line (the paper's; light blurred past pi is lost) or circle "
           "(conserves energy at large sigma)", "lut", default=_L.domain, choices=DOMAINS),
    Option("preview", bool, "skip the preview render", "preview", default=True,
           flag={"flags": ("--no-preview",), "action": "store_const", "const": False}),
    Option("preview_size", str, "preview WxH (default {default})", "preview",
           default=_size(*PreviewOptions().size), unit="pixels"),
    Option("light_dir", str, "preview light direction X,Y,Z (towards the light)", "preview"),
    Option("view_dir", str, "preview camera direction X,Y,Z (where it looks)", "preview"),
    Option("env", str, "preview under environment light: a built-in (courtyard: CC0 Poly Haven HDRI; sky: "
           "an analytic sky) or a lat-long FILE.hdr/.exr; its L2 SH lights Lambert and CDRF, the map is the "
           "background; the directional light then shines only if --light-dir is given", "preview",
           flag={"metavar": "NAME|FILE"}),
    Option("env_intensity", str, "multiply the environment's radiance (default {default})", "preview",
           default=repr(_P.env_intensity), text_numbers=True, flag={"metavar": "F"}),
    Option("env_rotate", str, "turn the environment about the up axis: a light at longitude phi is seen at "
           "phi + DEG, from +X towards the front (default {default})", "preview", default=f"{_P.env_rotate:g}",
           unit="deg", text_numbers=True, flag={"metavar": "DEG"}),
    Option("env_bands", int, "SH bands of the environment light: 1, 2 (L2, the usual 9-coefficient probe) or 3 "
           "(default {default})", "preview", default=_P.env_bands, range=(ENV_BANDS[0], ENV_BANDS[-1]),
           flag={"metavar": "N"}),
    Option("env_background", bool, "uncovered pixels stay black instead of showing the environment", "preview",
           default=_P.env_background, flag={"flags": ("--no-env-background",), "action": "store_const",
                                            "const": False}),
    Option("units", str, "unit of OBJ/PLY/STL/OFF numbers (default {default})", "load",
           default=LoadOptions().units, choices=LOAD_UNITS),
    Option("scale", str, "multiply the input's coordinates by F after its unit conversion, any format "
           "(fixes a mis-scaled glTF or USD; default {default})", "load", default=repr(LoadOptions().scale),
           text_numbers=True, flag={"metavar": "F"}),
    Option("allow_refs", str, "a folder whose files the input may refer to (textures, .mtl, buffers, USD layers) "
           "besides its own folder's; repeatable (default: only the input's folder)", "load", lists=True,
           separator=os.pathsep, flag={"action": AppendFolder, "metavar": "DIR"}),
)
BY_NAME = {o.name: o for o in OPTIONS}
NAMES = tuple(BY_NAME)
DEFAULTS = {o.name: o.default for o in OPTIONS if o.default is not None}
QUALITY = {q: {o.name: changes.get(o.name, o.default) for o in OPTIONS if o.quality} for q, changes in PRESETS.items()}


def help_text(option: Option) -> str:
    return option.help.replace("{default}", option.shown_default)


def _config_methods():
    def from_toml(cls, path: str | os.PathLike) -> dict:
        """The options set in a TOML file (a dict of option name -> value); InputError on unknown keys."""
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
        # keys at the top level or under [bake]; folders relative to the file's
        return from_mapping(data.get("bake", data), f"config {p}", folder=p.parent)

    def with_overrides(self, values: dict):
        """This config with every value of ``values`` that is not None."""
        return replace(self, **{k: v for k, v in values.items() if v is not None})

    return {"from_toml": classmethod(from_toml), "from_mapping": classmethod(lambda cls, data, where: from_mapping(data, where)),
            "with_overrides": with_overrides, "__doc__": "Every option of ``cdrf-bake bake`` (cdrf_bake.pipeline.options."
            "OPTIONS), None where not given; the TOML keys are these field names."}


BakeConfig = make_dataclass("BakeConfig", [(o.name, f"{o.type.__name__} | None", field(default=None)) for o in OPTIONS],
                            namespace=_config_methods(), frozen=True)
BakeConfig.__module__ = __name__  # make_dataclass's module= needs Python 3.12; pickling finds it here


def unknown_key(key: str, where: str, also: tuple[str, ...] = ()) -> InputError:
    """The E105 error of a key that is no option: with "did you mean" (dashes read as underscores)."""
    candidates = list(NAMES) + list(also)
    dashed = key.replace("-", "_")
    close = [dashed] if dashed in candidates else difflib.get_close_matches(dashed, candidates, n=1)
    return InputError(f"{where}: unknown key {key!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
                      + "; keys are the bake flag names with underscores" + (f", and {', '.join(also)}" if also else ""),
                      code="E105")


PATH_OPTIONS = ("allow_refs", "lut", "env", "profile")  # folders and files: in a file, relative to that file's folder


def from_mapping(data: dict, where: str, also: tuple[str, ...] = (), folder: Path | None = None) -> dict:
    """The options in ``data`` (as TOML gives them), checked and converted to the flags' types;
    InputError (E105) naming ``where``.  also: other keys allowed there (only named in the message).
    folder: the folder of the file ``data`` came from: a relative path in PATH_OPTIONS is relative
    to it, as a batch manifest's inputs are (a flag's stays relative to the working directory)."""
    data = dict(data)
    for k in data:
        if k not in BY_NAME:
            raise unknown_key(k, where, also)
    for k, v in data.items():
        o = BY_NAME[k]
        if isinstance(v, list) and o.lists:
            v = data[k] = o.separator.join(str(x) for x in v)
        if o.text_numbers and isinstance(v, (int, float)) and not isinstance(v, bool):
            v = data[k] = repr(v)  # a number in TOML means the same as the flag's text
        ok = {int: isinstance(v, int) and not isinstance(v, bool), bool: isinstance(v, bool),
              str: isinstance(v, str)}[o.type]
        if not ok:
            want = {bool: "true or false", int: "an integer", str: "a string"}[o.type]
            raise InputError(f"{where}: {k} must be {want} (got {v!r})", code="E105")
    for k in PATH_OPTIONS:
        if folder is not None and k in data and not (k == "env" and data[k] in ENV_BUILTINS) \
                and not (k == "profile" and is_builtin(data[k])):  # a name, no file
            o = BY_NAME[k]
            parts = [p for p in data[k].split(o.separator) if p.strip()] if o.lists else [data[k]]
            data[k] = BY_NAME[k].separator.join(str(Path(folder) / os.path.expanduser(p.strip())) for p in parts)
    return data


def preset(name: str | None) -> dict:
    """The (q) option values of a quality preset (None: balanced); InputError naming --quality."""
    name = name or DEFAULT_QUALITY
    if name not in QUALITY:
        raise InputError(f"--quality must be one of {', '.join(QUALITY)} (got {name!r})")
    return dict(QUALITY[name])


def filled(cfg, knobs: dict):
    """``cfg`` with what was not given taken from the preset's ``knobs``, then the defaults (the options
    marked fill=False stay None: the plan decides them)."""
    values = {o.name: knobs.get(o.name, o.default) for o in OPTIONS
              if o.fill and getattr(cfg, o.name) is None and knobs.get(o.name, o.default) is not None}
    return replace(cfg, **values)

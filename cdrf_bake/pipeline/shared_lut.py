"""One LUT and snippet for every asset of a batch (``cdrf-bake batch --shared-lut DIR``).

After the assets bake, :func:`write_shared_lut` writes DIR/cdrf_lut.exr, cdrf.glsl and cdrf.hlsl
(SHARED_FILES): a generic table whose sigma range is the widest asset's (the largest
``stats.lut.v_max`` of their manifests), at the size, precision and domain they share, so an
engine binds one table and one snippet and passes each asset's own values (extras.cdrf: sigma0_m,
channel_scale, png_decode) to the snippets' glue functions.  When the assets' own lut.exr are
byte-identical (a fixed --lut-clamp RADIANS or one --lut project table) that file is the shared
one.  :func:`check_shared_lut` checks what it can before any bake.  Conventions: sigma in
radians; the table's error is measured as ``cdrf-bake lut`` measures it (bilinear fetch of the
stored table against the exact model, over its whole range).

Assets that bake a material model (``--profile``/``--burley`` with a model one Gaussian per channel
cannot hold: cdrf_bake.pipeline.material_lut) share its material table instead, f_c(n.l, |kappa|) with
|kappa| in 1/m up to the largest of their kappa_max (``stats.lut.v_max``), when every one of them bakes
the same model (equal ``to_dict()``); its size comes from the rules their bakes used (the size they
share, or their ``--lut-tolerance`` at that range), its error is measured against the model.  Assets of
different models, or one-Gaussian assets beside material ones, are one InputError naming two of them.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

from cdrf_bake.core.errors import InputError, WriteError
from cdrf_bake.pipeline.batch import Asset

SHARED_FILES = {"lut": "cdrf_lut.exr", "glsl": "cdrf.glsl", "hlsl": "cdrf.hlsl"}  # in --shared-lut DIR


def check_shared_lut(assets: list[Asset], folder: Path) -> None:
    """Before any bake: every asset writes a LUT, of one size, precision and domain where its options
    fix them (--lut-tolerance and --error-budget choose the size while baking: checked after), and
    ``folder`` is no asset's output nor inside one (a bake replaces its folder whole)."""
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    target = Path(os.path.normcase(os.path.realpath(folder)))
    kinds, models = {}, {}
    for a in assets:
        out = Path(os.path.normcase(os.path.realpath(a.output)))
        if target == out or out in target.parents:
            raise InputError(f"--shared-lut {folder} is inside the output of asset {a.name} ({a.output}), which its "
                             "bake replaces as a whole: give it a folder of its own")
        plan = resolve(BakeConfig().with_overrides(a.options))
        if not {"assets", "lut"} & set(plan.outputs):
            raise InputError(f"--shared-lut: asset {a.name} writes no LUT (outputs {','.join(plan.outputs)}): "
                             "its outputs need assets or lut")
        model = plan.profile if plan.material_table else None
        models.setdefault(_model_key(model and model.to_dict()), (a.name, model and model.name))
        if plan.error_budget is None and plan.lut.tolerance is None:
            kinds.setdefault(_lut_kind(plan.lut.width, plan.lut.height, plan.lut.precision, plan.lut.domain),
                             []).append(a.name)
    _one_model(models)
    _one_kind(kinds, "")


def _model_key(model: dict | None) -> str | None:
    """What two assets must share to share one table: their material model's to_dict (None: the generic table)."""
    return None if model is None else json.dumps(model, sort_keys=True)


def _one_model(models: dict) -> None:
    """InputError naming two assets whose tables cannot be one: ``models`` maps _model_key -> (the first asset
    of that kind of table, its model's name)."""
    if len(models) < 2:
        return
    (ka, (a, na)), (_, (b, nb)) = sorted(models.items(), key=lambda kv: kv[0] is not None)[:2]
    fix = ("give every asset the same profile (or burley) in [defaults], or share one table per model in a "
           "batch of its own")
    if ka is None:
        raise InputError(f"--shared-lut: asset {a} bakes the generic (sigma) table of one Gaussian per channel, asset "
                         f"{b} the material table of {nb or 'its model'} (--profile/--burley): one table cannot "
                         f"serve both: {fix}")
    raise InputError(f"--shared-lut: assets {a} and {b} bake different material models ({na or 'unnamed'}; "
                     f"{nb or 'unnamed'}): one material table holds one model: {fix}")


def _lut_kind(width, height, precision, domain) -> str:
    return f"{width}x{height} {precision} {domain}"


def _one_kind(kinds: dict[str, list[str]], hint: str) -> None:
    """InputError naming the assets of each LUT kind when there is more than one."""
    if len(kinds) > 1:
        raise InputError("--shared-lut: the assets' LUTs differ in size, precision or domain ("
                         + "; ".join(f"{k}: {', '.join(v)}" for k, v in kinds.items())
                         + f"): set lut_size, precision and domain once in [defaults]{hint}")


def write_shared_lut(assets: list[Asset], folder: str | os.PathLike) -> dict:
    """One LUT and its snippets for every asset of a finished batch: DIR/cdrf_lut.exr, cdrf.glsl,
    cdrf.hlsl (SHARED_FILES), each written atomically (a file whose bytes are unchanged is left alone,
    so a build system sees nothing new).

    The table covers every asset's range: its v_max is the largest of theirs (each asset's manifest,
    ``stats.lut``): the generic table's sigma, or, when the assets bake one material model (its
    ``to_dict()`` in every manifest's ``options.profile``), that model's material table's |kappa|.  Its
    size, precision and domain are the ones the assets share (InputError if they differ), or a material
    table's ``--lut-tolerance`` applied at the shared range, as a single bake applies it.  When the
    assets' own lut.exr files are byte-identical (a fixed --lut-clamp RADIANS or one --lut project
    table in [defaults]) that file is the shared one.  Returns the summary's ``shared_lut`` record:
    files, v_max, size, the widest asset, identical, max_error (measured against the exact model, as
    ``cdrf-bake lut`` does); a material table's also v_axis "curvature", v_units "1/m", profile (the
    model's name) and tolerance.
    """
    from cdrf_bake.core.files import write_bytes
    from cdrf_bake.io.lutfile import write_lut
    from cdrf_bake.model.shaders import ShaderOptions, generate

    folder = Path(folder)
    own = {a.name: _asset_lut(a) for a in assets}
    models: dict = {}
    for name, m in own.items():
        models.setdefault(_model_key(m["model"]), (name, (m["model"] or {}).get("name")))
    _one_model(models)
    first = own[next(iter(own))]
    material = first["model"] is not None
    kinds = {}
    for name, m in own.items():
        size = (f"tolerance {m['tolerance']:g}" if material and m["tolerance"] is not None
                else f"{m['width']}x{m['height']}")
        kinds.setdefault(f"{size} {m['precision']} {m['domain']}", []).append(name)
    _one_kind(kinds, " (not error_budget, which chooses a size per asset)" if material else
              " (not lut_tolerance or error_budget, which choose a size per asset)")
    widest = max(own, key=lambda n: own[n]["v_max"])
    identical = len({m["bytes"] for m in own.values()}) == 1
    lut, data = _shared_table(own, widest, identical)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WriteError(f"cannot create --shared-lut {folder}: {e.strerror or e}") from None
    if data is None:
        import tempfile as _tf

        with _tf.TemporaryDirectory(prefix="cdrf-shared-") as tmp:  # the EXR's bytes, to compare first
            write_lut(Path(tmp) / "lut.exr", lut)
            data = (Path(tmp) / "lut.exr").read_bytes()
    files = {"lut": data, "glsl": generate(ShaderOptions("glsl"), (lut,)).encode(),
             "hlsl": generate(ShaderOptions("hlsl"), (lut,)).encode()}
    written = []
    for role, content in files.items():
        path = folder / SHARED_FILES[role]
        with contextlib.suppress(OSError):
            if path.read_bytes() == content:
                continue
        write_bytes(path, content)
        written.append(SHARED_FILES[role])
    return {"folder": str(folder), "files": {r: str(folder / n) for r, n in SHARED_FILES.items()},
            "v_max": float(lut.v_max), "width": lut.width, "height": lut.height, "precision": lut.precision,
            "domain": lut.domain, "widest": widest, "identical": identical,
            "max_error": lut.stats.get("max_error"), "written": written,
            "assets_v_max": {n: m["v_max"] for n, m in own.items()}} | (
        {"v_axis": "curvature", "v_units": "1/m", "profile": lut.profile.name, "tolerance": first["tolerance"]}
        if material else {})


def _shared_table(own: dict, widest: str, identical: bool):
    """(Lut, its EXR's bytes or None: not written yet) of the shared table, its error measured against the
    exact model (the generic f, or the material model of the assets' manifests) over its whole range."""
    from dataclasses import replace

    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import LutOptions, bake_generic, bake_material, exact_fn, measure_error

    first = own[next(iter(own))]
    if identical:
        lut = read_lut(own[widest]["path"])
        lut.stats.update(measure_error(lut.table, exact_fn(lut.v_axis, lut.v_max, lut.domain, lut.profile),
                                       lut.precision))
        return lut, first["bytes"]
    opts = LutOptions(width=first["width"], height=first["height"], precision=first["precision"],
                      domain=first["domain"])
    if first["model"] is None:
        return bake_generic(replace(opts, sigma_max=own[widest]["v_max"])), None
    from cdrf_bake.model.profiles import from_dict

    model = from_dict(first["model"], f"--shared-lut: asset {widest}'s manifest")
    return bake_material(model, own[widest]["v_max"], replace(opts, tolerance=first["tolerance"])), None


def _asset_lut(asset: Asset) -> dict:
    """The LUT a baked asset's manifest describes: v_max, width, height, precision, domain, tolerance, the
    material model's to_dict (None: the generic table), its file's path and bytes; InputError if the manifest
    has none."""
    try:
        m = json.loads((asset.output / "manifest.json").read_text(encoding="utf-8"))
        st, name = m["stats"]["lut"], m["outputs"]["lut"]["file"]
        path = asset.output / name
        profile = m["options"].get("profile") or {}
        return {"v_max": float(st["v_max"]), "width": int(st["width"]), "height": int(st["height"]),
                "precision": str(st["precision"]), "domain": str(m["options"]["stages"]["lut"]["domain"]),
                "tolerance": st.get("tolerance"), "model": profile["model"] if profile.get("lut") == "material"
                else None, "path": path, "bytes": path.read_bytes()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"--shared-lut: asset {asset.name} has no LUT in {asset.output} ({e!r}); "
                         "its outputs need assets or lut") from None


def shared_lut_line(rec: dict) -> str:
    """What the batch prints about its shared LUT."""
    material = rec.get("v_axis") == "curvature"
    if rec["identical"]:
        how = "the assets' own LUTs are identical" + ("" if material else " (a fixed range)") + ": this is that table"
    elif material:
        how = f"|kappa| up to {rec['v_max']:.4g} 1/m, the widest asset's ({rec['widest']}) range"
    else:
        how = f"sigma up to {rec['v_max']:.4g} rad, the widest asset's ({rec['widest']}) range"
    err = f", max error {rec['max_error']:.2g}" if rec.get("max_error") is not None else ""
    state = "unchanged" if not rec["written"] else "written"
    what = f"material table of {rec['profile']}, " if material else ""
    return (f"shared LUT: {rec['files']['lut']} + cdrf.glsl, cdrf.hlsl ({state}): {what}{rec['width']}x{rec['height']} "
            f"{rec['precision']} {rec['domain']}, {how}{err}")

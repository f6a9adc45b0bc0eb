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
    kinds = {}
    for a in assets:
        out = Path(os.path.normcase(os.path.realpath(a.output)))
        if target == out or out in target.parents:
            raise InputError(f"--shared-lut {folder} is inside the output of asset {a.name} ({a.output}), which its "
                             "bake replaces as a whole: give it a folder of its own")
        plan = resolve(BakeConfig().with_overrides(a.options))
        if not {"assets", "lut"} & set(plan.outputs):
            raise InputError(f"--shared-lut: asset {a.name} writes no LUT (outputs {','.join(plan.outputs)}): "
                             "its outputs need assets or lut")
        if plan.error_budget is None and plan.lut.tolerance is None:
            kinds.setdefault(_lut_kind(plan.lut.width, plan.lut.height, plan.lut.precision, plan.lut.domain),
                             []).append(a.name)
    _one_kind(kinds, "")


def _lut_kind(width, height, precision, domain) -> str:
    return f"{width}x{height} {precision} {domain}"


def _one_kind(kinds: dict[str, list[str]], hint: str) -> None:
    """InputError naming the assets of each LUT kind when there is more than one."""
    if len(kinds) > 1:
        raise InputError("--shared-lut: the assets' LUTs differ in size, precision or domain ("
                         + "; ".join(f"{k}: {', '.join(v)}" for k, v in kinds.items())
                         + f"): set lut_size, precision and domain once in [defaults]{hint}")


def write_shared_lut(assets: list[Asset], folder: str | os.PathLike) -> dict:
    """One generic LUT and its snippets for every asset of a finished batch: DIR/cdrf_lut.exr,
    cdrf.glsl, cdrf.hlsl (SHARED_FILES), each written atomically (a file whose bytes are unchanged
    is left alone, so a build system sees nothing new).

    The table covers every asset's sigma range: its v_max is the largest of theirs (each asset's
    manifest, ``stats.lut``), at the size, precision and domain they share (InputError if they
    differ).  When the assets' own lut.exr files are byte-identical (a fixed --lut-clamp RADIANS or
    one --lut project table in [defaults]) that file is the shared one.  Returns the summary's
    ``shared_lut`` record: files, v_max, size, the widest asset, identical, max_error (measured
    against the exact model, as ``cdrf-bake lut`` does).
    """
    from cdrf_bake.core.files import write_bytes
    from cdrf_bake.io.lutfile import read_lut, write_lut
    from cdrf_bake.model.lut import LutOptions, bake_generic, exact_fn, measure_error
    from cdrf_bake.model.shaders import ShaderOptions, generate

    folder = Path(folder)
    own = {a.name: _asset_lut(a) for a in assets}
    kinds = {}
    for name, m in own.items():
        kinds.setdefault(_lut_kind(m["width"], m["height"], m["precision"], m["domain"]), []).append(name)
    _one_kind(kinds, " (not lut_tolerance or error_budget, which choose a size per asset)")
    widest = max(own, key=lambda n: own[n]["v_max"])
    first = own[next(iter(own))]
    identical = len({m["bytes"] for m in own.values()}) == 1
    if identical:
        data = first["bytes"]
        lut = read_lut(own[widest]["path"])
        lut.stats.update(measure_error(lut.table, exact_fn("sigma", lut.v_max, lut.domain), lut.precision))
    else:
        lut = bake_generic(LutOptions(width=first["width"], height=first["height"], precision=first["precision"],
                                      domain=first["domain"], sigma_max=own[widest]["v_max"]))
        data = None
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
            "assets_v_max": {n: m["v_max"] for n, m in own.items()}}


def _asset_lut(asset: Asset) -> dict:
    """The LUT a baked asset's manifest describes: v_max, width, height, precision, domain, its file's
    path and bytes; InputError if the manifest has none."""
    try:
        m = json.loads((asset.output / "manifest.json").read_text(encoding="utf-8"))
        st, name = m["stats"]["lut"], m["outputs"]["lut"]["file"]
        path = asset.output / name
        return {"v_max": float(st["v_max"]), "width": int(st["width"]), "height": int(st["height"]),
                "precision": str(st["precision"]), "domain": str(m["options"]["stages"]["lut"]["domain"]),
                "path": path, "bytes": path.read_bytes()}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(f"--shared-lut: asset {asset.name} has no LUT in {asset.output} ({e!r}); "
                         "its outputs need assets or lut") from None


def shared_lut_line(rec: dict) -> str:
    """What the batch prints about its shared LUT."""
    how = ("the assets' own LUTs are identical (a fixed range): this is that table" if rec["identical"] else
           f"sigma up to {rec['v_max']:.4g} rad, the widest asset's ({rec['widest']}) range")
    err = f", max error {rec['max_error']:.2g}" if rec.get("max_error") is not None else ""
    state = "unchanged" if not rec["written"] else "written"
    return (f"shared LUT: {rec['files']['lut']} + cdrf.glsl, cdrf.hlsl ({state}): {rec['width']}x{rec['height']} "
            f"{rec['precision']} {rec['domain']}, {how}{err}")

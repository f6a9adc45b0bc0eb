"""The LUT as a file: OpenEXR (the table's channels and the cdrf:* attributes, cdrf_bake.model.lut) or a
16-bit PNG for engines without an EXR loader; the file's extension says which (anything else is refused).

PNG layout: 16-bit RGBA, linear (no gamma: the values are data); R, G, B = the table's channels (a
one-channel ``Y`` table is written to all three), A = 65535; value = png / 65535 * ``cdrf:png_scale``
(1 unless the table exceeds 1); rows as in the EXR (row 0, the first scanline, holds v = 0); the
cdrf:* attributes in ``tEXt`` chunks (JSON values), plus ``cdrf:encoding`` = ``linear``.  The
quantisation step is png_scale / 65535 (1.5e-5 for a [0, 1] table).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import Profile
from cdrf_bake.model.lut import Lut


FORMATS = {".exr": "OpenEXR, half or float, with the cdrf:* attributes", ".png": "16-bit linear PNG"}


def lut_format(path) -> str:
    """"exr" or "png" from ``path``'s extension; InputError naming the ones known."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        known = " or ".join(f"{k} ({v})" for k, v in FORMATS.items())
        raise InputError(f"{path}: a LUT file must end in {known}; got {repr(suffix) if suffix else 'no extension'}")
    return suffix[1:]


def write_lut(path, lut: Lut) -> None:
    """Write the table in the format of ``path``'s extension: a ZIP-compressed EXR with the cdrf:*
    attributes (.exr) or a 16-bit linear PNG (.png, module docstring); InputError for any other."""
    if lut_format(path) == "png":
        from cdrf_bake.core.files import write_bytes

        write_bytes(path, encode_lut_png(lut))
        return
    from cdrf_bake.io.exr import write_exr

    channels = {name: lut.table[:, :, c] for c, name in enumerate(lut.channels)}
    write_exr(path, channels, lut.attributes(), lut.precision)


def encode_lut_png(lut: Lut) -> bytes:
    """The 16-bit RGBA PNG bytes of a LUT (module docstring)."""
    from cdrf_bake.io.textures import encode_png16

    table = np.asarray(lut.table, np.float64)
    rgb = np.repeat(table, 3, axis=2) if table.shape[2] == 1 else table[:, :, :3]
    top = float(rgb.max()) if rgb.size else 1.0
    scale = 1.0 if top <= 1.0 else top
    rgba = np.full(rgb.shape[:2] + (4,), 65535, np.uint16)
    rgba[..., :3] = np.round(np.clip(rgb / scale, 0.0, 1.0) * 65535.0).astype(np.uint16)
    text = {k: json.dumps(v) for k, v in lut.attributes().items()}
    text.update({"cdrf:png_scale": json.dumps(scale), "cdrf:encoding": '"linear"',
                 "cdrf:channels": json.dumps("R=G=B=Y A=1" if table.shape[2] == 1 else "R G B A=1"),
                 "cdrf:decode": '"value = png / 65535 * cdrf:png_scale"'})
    return encode_png16(rgba, text)


def read_lut(path) -> Lut:
    """Read a LUT written by :func:`write_lut` (or any EXR with the cdrf:* attributes)."""
    from cdrf_bake.io.exr import read_exr

    channels, header = read_exr(path)
    missing = [k for k in ("cdrf:u_axis", "cdrf:v_axis", "cdrf:v_max", "cdrf:domain") if k not in header]
    if missing:
        raise InputError(f"{path} is not a cdrf LUT: header lacks {', '.join(missing)}")
    names = ("Y",) if "Y" in channels else ("R", "G", "B")
    if any(n not in channels for n in names):
        raise InputError(f"{path} is not a cdrf LUT: needs channel Y or channels R, G, B")
    table = np.stack([channels[n].astype(np.float64) for n in names], axis=-1)
    precision = "half" if channels[names[0]].dtype == np.float16 else "float"
    sigma0 = header.get("cdrf:sigma0_m")
    profile = None
    if "cdrf:profile_model" in header:
        profile = _model_from_header(str(header["cdrf:profile_model"]), path)
    elif "cdrf:profile_sigmas_m" in header:
        profile = Profile(str(header.get("cdrf:profile", "")),
                          tuple(float(x) for x in header["cdrf:profile_sigmas_m"]),
                          tuple(tuple(float(x) for x in header[f"cdrf:profile_weights_{c}"]) for c in "rgb"),
                          albedo_kappa=tuple(float(x) for x in header.get("cdrf:profile_albedo_kappa_per_m", ())),
                          albedo=tuple(tuple(float(x) for x in header[f"cdrf:profile_albedo_{c}"]) for c in "rgb")
                          if "cdrf:profile_albedo_kappa_per_m" in header else ())
    return Lut(
        table,
        str(header["cdrf:v_axis"]),
        float(header["cdrf:v_max"]),
        str(header["cdrf:domain"]),
        precision,
        tuple(float(s) for s in sigma0) if sigma0 is not None else None,
        profile,
    )


def _model_from_header(text: str, path):
    """The material model a table's ``cdrf:profile_model`` JSON describes."""
    try:
        d = json.loads(text)
    except ValueError:
        raise InputError(f"{path}: cdrf:profile_model is not JSON") from None
    if isinstance(d, dict) and d.get("kind") == "burley":
        from cdrf_bake.model.burley import BurleyProfile

        return BurleyProfile.from_dict(d)
    return Profile.from_dict(d if isinstance(d, dict) else {}, f"{path}: cdrf:profile_model")

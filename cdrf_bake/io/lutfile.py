"""The LUT as an OpenEXR file: the table's channels and the cdrf:* attributes (cdrf_bake.model.lut)."""

from __future__ import annotations

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import Profile
from cdrf_bake.model.lut import Lut


def write_lut(path, lut: Lut) -> None:
    """Write the table as a ZIP-compressed EXR with the cdrf:* attributes."""
    from cdrf_bake.io.exr import write_exr

    channels = {name: lut.table[:, :, c] for c, name in enumerate(lut.channels)}
    write_exr(path, channels, lut.attributes(), lut.precision)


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
    if "cdrf:profile_sigmas_m" in header:
        profile = Profile(str(header.get("cdrf:profile", "")),
                          tuple(float(x) for x in header["cdrf:profile_sigmas_m"]),
                          tuple(tuple(float(x) for x in header[f"cdrf:profile_weights_{c}"]) for c in "rgb"))
    return Lut(
        table,
        str(header["cdrf:v_axis"]),
        float(header["cdrf:v_max"]),
        str(header["cdrf:domain"]),
        precision,
        tuple(float(s) for s in sigma0) if sigma0 is not None else None,
        profile,
    )



"""The CDRF environment chain as a file: one OpenEXR image (cdrf_bake.model.ambient_env's layout).

Channels R, G, B (a one-channel chain is written to all three, so the shader's per-channel fetch
reads it alike), row 0 the first scanline = texture row 0; the cdrf:* attributes of
``EnvChain.attributes()`` record the kind (``ambient_env_chain``), domain, level count and size,
the sigma of every level, the level-of-sigma formula, the layout and the tail rule.  Written
atomically, ZIP compressed, half (default) or float; half refuses values past its range (65504).
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.io.exr import read_exr, write_exr
from cdrf_bake.model.ambient_env import EnvChain, EnvChainOptions, layout

HALF_MAX = 65504.0


def write_chain(path, chain: EnvChain, precision: str = "half") -> None:
    """Write ``chain`` to ``path`` (.exr) with its cdrf:* attributes."""
    tex = chain.texture
    if precision == "half" and np.abs(tex).max() > HALF_MAX:
        raise InputError(f"the environment chain reaches {np.abs(tex).max():.6g}, past half precision's "
                         f"{HALF_MAX:g}: write it as float, or scale the map down")
    rgb = np.repeat(tex, 3, axis=2) if tex.shape[2] == 1 else tex
    write_exr(path, {c: rgb[..., i] for i, c in enumerate("RGB")}, chain.attributes(), precision)


def read_chain(path) -> EnvChain:
    """Read a chain written by :func:`write_chain`; InputError if the file is not one."""
    channels, header = read_exr(path)
    if header.get("cdrf:kind") != "ambient_env_chain" or not all(c in channels for c in "RGB"):
        raise InputError(f"{path}: not a cdrf-bake environment chain (no cdrf:kind = ambient_env_chain, or no R, G, B)")
    opts = EnvChainOptions(levels=int(header["cdrf:levels"]), height=int(header["cdrf:level_height"]),
                           sigma_max=float(header["cdrf:sigma_max"]), domain=str(header["cdrf:domain"]))
    tex = np.stack([channels[c] for c in "RGB"], axis=-1).astype(np.float32)
    if tex.shape[:2] != layout(opts.levels, opts.height):
        raise InputError(f"{path}: {tex.shape[1]} x {tex.shape[0]} texels do not match {opts.levels} levels of "
                         f"{opts.height} rows (want {layout(opts.levels, opts.height)[::-1]})")
    size = tuple(int(s) for s in header.get("cdrf:source_size", (0, 0)))
    return EnvChain(tex, np.asarray(header["cdrf:sigma"], np.float64), opts, size)


def bake_chain_file(image, path, opts: EnvChainOptions = EnvChainOptions(), precision: str = "half") -> EnvChain:
    """Build the chain of a lat-long map (cdrf_bake.model.ambient_env.build_chain) and write it to
    ``path``: the one call a command needs (the map as (H, 2H, C) linear radiance, >= 0)."""
    from cdrf_bake.model.ambient_env import build_chain

    chain = build_chain(image, opts)
    write_chain(path, chain, precision)
    return chain

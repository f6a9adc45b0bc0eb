"""The thickness map a material model's transmission term reads, for the asset preview
(:mod:`cdrf_bake.render.preview`): where it comes from and what the preview says about it.

A material model with a transmission term (cdrf_bake.model.transmission: ``T_c = tau_c exp(-d / ell_c)
max(-n.l, 0)^p_c``, the fit's ``...+transmission`` models, e.g. ``--profile skin1``) shades ``f_table + T``;
the preview's CDRF panel does so when the asset's thickness map d is at hand, else it shades the table alone
and says so (:func:`transmission_shading`'s note: no error, as a bake with ``--outputs`` lacking thickness
only warns W165).

Conventions: the thickness image is (H, W) float32 metres, row 0 = top of the UV square (v = 1), on the
curvature's UVs (the bake writes both on one atlas; the glTF's volume slot reads the curvature's texCoord).
:func:`load_thickness` reads it from a bake folder or a .glb/.gltf: the ``thickness.exr`` sidecar named by
``extras.cdrf.textures.thickness_exr`` when it is beside the file (G, metres), else the embedded 16-bit PNG
behind ``KHR_materials_volume.thicknessTexture``: G x ``extras.cdrf.thickness.factor_m`` (metres; the
glTF's thicknessFactor is in the mesh's units, the extras' factor in metres).
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import InputError

VARIANT = "PROFILE_TRANSMISSION"  # shaders/asset.frag: the table plus cdrf_transmission at the thickness texel
THICKNESS_UNIT = 3  # texture unit of the thickness sampler (lut 0, curvature 1, normal map 2)


class Shading(NamedTuple):
    """What the preview does with a model's transmission term: ``shaded`` (f_table + T in the CDRF panel),
    ``stats`` (the render's stats["transmission"]; None for a model without the term: nothing said)."""

    shaded: bool
    stats: dict | None


def transmission_shading(lut, thickness) -> Shading:
    """Shade the transmission term of ``lut``'s model (a material table with lut.profile; None = no table)
    when ``thickness`` ((H, W) metres, or None) is given; the note the preview reports either way."""
    from cdrf_bake.model.shaders import transmission_of

    term = transmission_of(lut) if lut is not None and lut.v_axis == "curvature" else None
    if term is None:
        return Shading(False, None)
    if thickness is None:
        return Shading(False, {"shaded": False, "note": "the material model has a transmission term but the asset "
                               "has no thickness map (bake with --outputs ...,thickness): the CDRF panel shades the "
                               "table alone"})
    t = checked_thickness(thickness)
    return Shading(True, {"shaded": True, "note": "the CDRF panel shades f_table + T(thickness, n.l)",
                          "thickness_m": [float(t.min()), float(t.max())], **term.to_dict()})


def checked_thickness(thickness) -> np.ndarray:
    """(H, W) float32 metres from (H, W) or (H, W, 1..4) (channel 0); InputError for NaN, inf or < 0."""
    t = np.asarray(thickness, dtype=np.float32)
    if t.ndim == 3:
        t = t[..., 0]
    if t.ndim != 2 or min(t.shape) < 1:
        raise InputError(f"the thickness map must be (H, W) metres (got shape {np.shape(thickness)})")
    if not np.all(np.isfinite(t)) or t.min() < 0:
        raise InputError("the thickness map holds NaN, inf or negative values")
    return t


def bind_thickness(ctx, prog, thickness) -> object:
    """Upload the (H, W) metres map (flipped: texture t = v), bilinear, to THICKNESS_UNIT; the texture."""
    from cdrf_bake.render.gl_helpers import linear_clamp, set_uniforms

    t = checked_thickness(thickness)
    h, w = t.shape
    tex = linear_clamp(ctx.texture((w, h), 1, np.ascontiguousarray(t[::-1]), dtype="f4", alignment=1))
    tex.use(THICKNESS_UNIT)
    set_uniforms(prog, {"thickness": THICKNESS_UNIT})
    return tex


def load_thickness(path, asset) -> tuple[np.ndarray | None, str | None]:
    """(the thickness image (H, W) float32 metres, row 0 = top, or None; where it came from: the sidecar's
    file name or "embedded") of the baked asset at ``path`` (its folder or .glb/.gltf; ``asset`` as
    cdrf_bake.io.gltf_read.load_asset read it).  None when the bake wrote no thickness map.  Any problem
    is one InputError naming the file."""
    from cdrf_bake.io.gltf_data import local_file
    from cdrf_bake.io.gltf_read import asset_file, embedded_thickness

    glb = asset_file(Path(path))
    try:
        name = asset.textures.get("thickness_exr")
        exr = local_file(glb.parent, name, "extras.cdrf.textures thickness_exr") if name else None
        if exr is not None and exr.is_file():
            from cdrf_bake.io.exr import read_exr

            channels, header = read_exr(exr)
            if "G" not in channels or header.get("cdrf:units", "m") != "m":
                raise InputError(f"{exr}: not a thickness EXR in metres (G, cdrf:units m)")
            return checked_thickness(channels["G"]), exr.name
        embedded = embedded_thickness(glb)
        if embedded is None:
            return None, None  # no thickness map: the volume slot, if any, is the curvature's
        return checked_thickness(embedded), "embedded"
    except InputError as e:
        raise InputError(f"{glb}: {e}", code=e.code) from None
    except (KeyError, IndexError, TypeError, ValueError) as e:
        raise InputError(f"{glb}: cannot read its thickness map ({type(e).__name__}: {e})") from None

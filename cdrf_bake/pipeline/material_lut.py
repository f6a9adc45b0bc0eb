"""The material table of a ``--profile`` / ``--burley`` bake, sized to the scene.

A material model that one Gaussian per channel cannot hold (cdrf_bake.model.profiles; a model that
``is_single`` bakes the generic table instead) is baked as the RGB table f_c(n.l, |kappa|)
(cdrf_bake.model.lut.bake_material): row j holds |kappa| = kappa_max j / (H - 1), 1/m.  Each shading
channel c reads it at its own curvature, |H| at the channel's scale (the model's weight-averaged
width sigma0_m[c], or ``--scales``), so its rows must cover max_c |H_c| over the covered texels
(:func:`texel_kappa`).  As the generic table's sigma range (cdrf_bake.pipeline.budget.clamped_lut),
kappa_max is clamped at a percentile of those (p99.9 unless ``--lut-clamp`` or the error budget
says otherwise): the few crease and noise texels above it read the top row, and ``stats.lut`` says
how many and the worst error that costs against the exact model (cdrf_bake.pipeline.budget.clamp_error
with the model).
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.pipeline.budget import clamp_error

#: the table's curvature range where the scene has no measurable curvature: the generic table's sigma
#: floor (cdrf_bake.pipeline.budget.LUT_SIGMA_FLOOR) at the widest channel
KAPPA_FLOOR_SIGMA = 1e-3


def texel_kappa(channel_scale, baked) -> np.ndarray:
    """(k,) max_c |H| at channel c's scale over the covered texels (what the table's v axis must hold)."""
    from cdrf_bake.pipeline.budget import texel_sigma

    return texel_sigma((1.0, 1.0, 1.0), channel_scale, baked)


def kappa_floor(model) -> float:
    """1/m: the table's range for a scene without measurable curvature."""
    widest = max(float(s) for s in model.sigma0_m)
    return KAPPA_FLOOR_SIGMA / widest


def clamped_material_lut(options, lut_clamp, kappa: np.ndarray, model):
    """(Lut, stats) of ``model``'s material table with ``options`` (size, storage, domain, tolerance), its
    curvature range clamped at a percentile of the covered texels' ``kappa`` (lut_clamp ("percentile", p);
    None: p99.9)."""
    kind, value = lut_clamp or ("percentile", 99.9)
    assert kind == "percentile", "the plan refuses a sigma clamp for a material table"
    clamp = float(np.percentile(kappa, value)) if kappa.size else 0.0
    from cdrf_bake.model.lut import bake_material

    # the whole table is not measured: a bake measures what its scene reads
    lut = bake_material(model, float(max(clamp, kappa_floor(model))), options, measure=False)
    return lut, lut_stats(lut, f"p{value:g}", kappa, model)


def lut_stats(lut, clamp: str, kappa: np.ndarray, model) -> dict:
    """The manifest's ``stats.lut`` of a material table (cdrf_bake.pipeline.budget.lut_stats's keys, the
    range in 1/m): how many texels read its top row and what that costs against the exact model."""
    over = kappa > lut.v_max
    return {"v_axis": "curvature", "v_max": lut.v_max, "v_units": "1/m", "width": lut.width, "height": lut.height,
            "precision": lut.precision, "clamp": clamp, "kappa_scene_max": float(kappa.max(initial=0.0)),
            "clamped_texel_fraction": float(over.mean()) if kappa.size else 0.0,
            "clamp_error_max": clamp_error(kappa[over], lut.v_max, lut.domain, model),
            "max_error": lut.stats.get("max_error"), "rms_error": lut.stats.get("rms_error"),
            "tolerance": lut.stats.get("tolerance"), "profile": model.name}

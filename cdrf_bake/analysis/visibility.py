"""Whether the CDRF shading visibly differs from Lambert at the scene's blur: the manifest's
``stats.visibility`` and warning W190 (an OBJ in centimetres read as metres makes every sigma tiny)."""

from __future__ import annotations

import numpy as np

from cdrf_bake.core.errors import warning
from cdrf_bake.model.cdrf import reflectance

#: the largest change CDRF may make to the shading and still equal Lambert on an 8-bit display
FAINT = 2.0 / 255.0


def lambert_difference(sigma: float, domain: str = "line") -> float:
    """max over theta of |f(theta, sigma) - max(cos theta, 0)| (cdrf_bake.model.cdrf.reflectance): how far
    the CDRF shading at blur ``sigma`` (radians) can move from Lambert.  About sigma / sqrt(2 pi) for a small
    sigma (the blurred kink at the terminator, theta = pi/2)."""
    theta = np.linspace(0.0, np.pi, 2049)
    return float(np.max(np.abs(reflectance(theta, float(sigma), domain) - np.maximum(np.cos(theta), 0.0))))


def visibility(sigma_texels, domain: str) -> dict:
    """The manifest's ``stats.visibility``: the covered texels' p99 sigma (radians) and the largest
    change to the shading it makes (lambert_difference), against FAINT."""
    p99 = float(np.percentile(sigma_texels, 99)) if len(sigma_texels) else 0.0
    return {"sigma_p99": p99, "lambert_difference_max": lambert_difference(p99, domain), "faint_below": FAINT}


def faint_warnings(vis: dict, info) -> list:
    """W190 once when the CDRF shading at the scene's p99 sigma stays within FAINT of Lambert (the size or
    sigma0 is probably wrong: an OBJ in centimetres read as metres)."""
    if vis["lambert_difference_max"] >= FAINT:
        return []
    extent = max(hi - lo for lo, hi in zip(info.bbox_min, info.bbox_max)) if info.bbox_min else 0.0
    return [warning("W190", f"sigma stays too small to see: at the p99 sigma {vis['sigma_p99']:.3g} rad the shading "
                    f"differs from Lambert by at most {vis['lambert_difference_max']:.2g} (< 2/255), so the result "
                    f"equals Lambert at this size (the mesh is {extent:.3g} m across); check --units, --scale "
                    "and --sigma0")]

"""The render error split: two preview renders from one camera, their difference in geometric, curvature and LUT parts.

Implements the error metric of docs/design/tradeoff-research.md ("The error
metric"): a reference and a test asset of the same object (e.g. two low polys,
two texture sizes, a LUT and the analytic shader) are rendered by
:func:`cdrf_bake.render.preview.render_asset` with the same camera (``camera=``) and
light, and their CDRF radiance is compared pixel by pixel.  The CDRF itself is
Kubo et al. 2010, evaluated in float64 by :func:`cdrf_bake.model.cdrf.reflectance`.

Conventions
-----------
* Radiance is the linear CDRF panel (``layout="cdrf"``, or the "cdrf" panel of
  "figure1"), unit directional light, per channel R, G, B.
* Compared pixels: covered in both renders after eroding each mask by one pixel
  (scipy.ndimage.binary_erosion, 4-neighbour cross, the image border counts as
  uncovered: silhouette pixels mix two surfaces in neither render), and whose
  two fragments' world positions (the ``position`` buffers, metres) are closer
  than ``tolerance_m`` (occlusion edges, where one render sees another part of
  the object).  The research used ``max(2e-3 diag, 2 (Hausdorff_test +
  Hausdorff_ref))``.  ``excluded_fraction`` is the fraction of the reference's
  covered pixels not compared.
* With theta = arccos(clip(n.l)) of each render's own fragment (the ``n_dot_l``
  buffer) and sigma its ``sigma`` buffer (radians, per channel), f = reflectance:
  - geometric = f(theta_t, sigma_r) - f(theta_r, sigma_r): the normal / tessellation change;
  - curvature = f(theta_t, sigma_t) - f(theta_t, sigma_r): the curvature texture at the test's n.l;
  - lut = (rendered_t - f(theta_t, sigma_t)) - (rendered_r - f(theta_r, sigma_r)): the change of
    the shader's own error (table or analytic approximation) from reference to test;
  - total = rendered_t - rendered_r = geometric + curvature + lut (to float64 rounding);
  - cdrf = curvature + lut, the part a CDRF error budget binds.
  The lut part is the test's shading error *minus the reference's*, so that the
  parts add up to the total and identical renders give exactly 0 on every part;
  against an analytic-shader reference it is the test table's error to within
  the analytic approximation (~2e-4).
* Statistics over compared pixels: ``<part>_rms`` over every pixel and channel,
  ``<part>_p99`` the 99th percentile over pixels of the worst channel's |error|,
  ``<part>_max`` the largest |error|.

Why p99 and not max: the maximum sits on a handful of silhouette, occlusion-edge
and crease pixels and jumps with any change of mesh (0.06 between 19 990 and
20 000 faces on the bunny, ~1.0 on the head's eyes), so it ranks tessellation
noise, not settings.  Budgets should use p99 (or RMS); max is reported to show
the tail, not to decide.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import DOMAINS, reflectance

PARTS = ("total", "geometric", "curvature", "lut", "cdrf")


class ErrorParts(NamedTuple):
    """Per-pixel errors of a comparison.

    compared: (H, Wp) bool, the pixels compared (see the module docstring)
    total, geometric, curvature, lut, cdrf: (N, 3) float64, N = compared.sum(),
        one row per compared pixel in row-major order, channels R, G, B
    ref_covered: covered pixels of the reference's CDRF panel
    """

    compared: np.ndarray
    total: np.ndarray
    geometric: np.ndarray
    curvature: np.ndarray
    lut: np.ndarray
    cdrf: np.ndarray
    ref_covered: int


def cdrf_panel(render) -> tuple[np.ndarray, np.ndarray]:
    """((H, Wp, 3) float32 radiance, (H, Wp) bool coverage) of the "cdrf" panel of a PreviewRender."""
    if "cdrf" not in render.panels:
        raise InputError(f"the render has no cdrf panel (panels {render.panels}): render with layout cdrf")
    w = render.image.shape[1] // len(render.panels)
    i = render.panels.index("cdrf")
    return render.image[:, i * w:(i + 1) * w], render.mask[:, i * w:(i + 1) * w]


def _same_camera(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))


def _check(ref, test, tolerance_m: float, domain: str) -> None:
    from cdrf_bake.render.preview import PreviewRender

    for name, r in (("ref", ref), ("test", test)):
        if not isinstance(r, PreviewRender):
            raise InputError(f"{name} must be a preview.PreviewRender (got {type(r).__name__})")
    if cdrf_panel(ref)[0].shape != cdrf_panel(test)[0].shape:
        raise InputError(f"the renders differ in size ({ref.image.shape[:2]} and {test.image.shape[:2]} "
                         f"for panels {ref.panels} and {test.panels}): render both at one size")
    if not _same_camera(ref.camera, test.camera):
        raise InputError("the renders have different cameras: render the test with "
                         "render_asset(..., camera=ref.camera)")
    if not np.array_equal(ref.light_dir, test.light_dir):
        raise InputError(f"the renders have different light directions ({list(ref.light_dir)} and "
                         f"{list(test.light_dir)}): pass the same opts.light_dir or none to both")
    if not (isinstance(tolerance_m, (int, float, np.floating)) and np.isfinite(tolerance_m) and tolerance_m > 0):
        raise InputError(f"tolerance_m must be a positive length in metres (got {tolerance_m!r})")
    if domain not in DOMAINS:
        raise InputError(f"domain must be one of {', '.join(DOMAINS)} (got {domain!r})")


def compared_mask(ref, test, tolerance_m: float) -> np.ndarray:
    """(H, Wp) bool: covered in both 1-pixel-eroded CDRF masks, fragments closer than tolerance_m."""
    from scipy.ndimage import binary_erosion

    _, mr = cdrf_panel(ref)
    _, mt = cdrf_panel(test)
    both = binary_erosion(mr) & binary_erosion(mt)
    gap = np.linalg.norm(np.asarray(test.position, np.float64) - np.asarray(ref.position, np.float64), axis=-1)
    return both & (gap < tolerance_m)


def error_parts(ref, test, tolerance_m: float, domain: str = "line") -> ErrorParts:
    """The per-pixel split of test - ref (module docstring); both from one camera and light.

    ref, test: PreviewRender with a "cdrf" panel.  tolerance_m: metres, > 0.
    InputError if the renders differ in size, camera or light.
    """
    _check(ref, test, tolerance_m, domain)
    keep = compared_mask(ref, test, tolerance_m)
    img_r, mask_r = cdrf_panel(ref)
    img_t, _ = cdrf_panel(test)
    rr, rt = img_r[keep].astype(np.float64), img_t[keep].astype(np.float64)
    theta_r = np.arccos(np.clip(np.asarray(ref.n_dot_l, np.float64)[keep], -1.0, 1.0))[:, None]
    theta_t = np.arccos(np.clip(np.asarray(test.n_dot_l, np.float64)[keep], -1.0, 1.0))[:, None]
    sigma_r = np.asarray(ref.sigma, np.float64)[keep]
    sigma_t = np.asarray(test.sigma, np.float64)[keep]
    f_rr = reflectance(theta_r, sigma_r, domain)
    f_tr = reflectance(theta_t, sigma_r, domain)
    f_tt = reflectance(theta_t, sigma_t, domain)
    lut = (rt - f_tt) - (rr - f_rr)
    curvature = f_tt - f_tr
    return ErrorParts(keep, rt - rr, f_tr - f_rr, curvature, lut, curvature + lut, int(mask_r.sum()))


def summarize(parts: ErrorParts) -> dict:
    """Flat dict: <part>_rms, <part>_p99, <part>_max for PARTS, compared_pixels, excluded_fraction.

    No compared pixels: every statistic NaN, compared_pixels 0 (excluded_fraction 1, or NaN
    if the reference covers no pixel).
    """
    n = int(parts.compared.sum())
    out = {}
    for name in PARTS:
        e = getattr(parts, name)
        if n == 0:
            out.update({f"{name}_rms": float("nan"), f"{name}_p99": float("nan"), f"{name}_max": float("nan")})
            continue
        worst = np.abs(e).max(axis=1)
        out[f"{name}_rms"] = float(np.sqrt(np.mean(e * e)))
        out[f"{name}_p99"] = float(np.percentile(worst, 99))
        out[f"{name}_max"] = float(worst.max())
    out["compared_pixels"] = n
    out["excluded_fraction"] = 1.0 - n / parts.ref_covered if parts.ref_covered else float("nan")
    return out


def compare_renders(ref, test, tolerance_m: float, domain: str = "line") -> dict:
    """Split test - ref into geometric, curvature and LUT parts; a flat dict of statistics.

    ref, test: PreviewRender of the reference and test assets, one camera and
        light (render the test with ``camera=ref.camera``), "cdrf" panel.
    (No sigma0: each render's sigma buffer already holds its own sigma0 |H|.)
    tolerance_m: fragments farther apart than this (metres) are not compared.
    domain: "line" or "circle", the domain the renders were shaded for.
    Returns {total,geometric,curvature,lut,cdrf}_{rms,p99,max} (floats, NaN
    without compared pixels), compared_pixels (int) and excluded_fraction.
    """
    return summarize(error_parts(ref, test, tolerance_m, domain))

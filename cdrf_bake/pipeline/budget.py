"""Quality presets and the error-budget search of ``cdrf-bake bake``.

Presets (``--quality``, PRESETS) set the knobs that trade time for accuracy; an explicit
flag or TOML key wins over the preset.  ``balanced`` is the default and equals
the defaults the bake had before presets existed; ``draft`` and ``final`` come
from the measurements of docs/design/tradeoff-research.md and ``cdrf-bake
tradeoff`` on the corpus bunny (docs/tradeoff.md).

``--error-budget E`` keeps the preset's mesh (the face count sets the geometric
error, 10-100x every CDRF knob: a budget over both would always be decided by the
face count) and picks the cheapest CDRF settings whose error measured on this
scene (cdrf_bake.analysis.measure: p99 over surface points and random lights of the
curvature + LUT parts) stays within E:

1. the LUT's sigma clamp: the lowest percentile of the covered texels' sigma in
   CLAMP_LADDER whose clamp error at the p99.99 texel is <= E (p99.9 by default);
2. the LUT: the smallest (size, storage) in LUT_LADDER whose LUT part is <= E/3 on
   the preset's texture (the LUT is cheap: it gets a third);
3. the texture: from the preset's (size, supersample) in TEXTURE_LADDER, walk
   down while the combined p99 stays <= E, or up until it is.
Each candidate is a real unwrap + bake, memoised by the caller.  If no rung
meets E, the best is kept and the manifest says the budget was not met.

The normal map is decided here too (``decide_normal_map``), where ``--outputs`` is not given: a bake
adds the tangent-space normal map when the low poly's own normals shade further from the source's than
the preset's NORMAL_MAP_P99 (the measured geometric p99, linear radiance under a unit light), and keeps
it only if the measurement with the map is lower.  Under ``--error-budget E`` the bound is E and the map's
size is the smallest of NORMAL_MAP_LADDER that brings the geometric p99 within E.  The thickness map is
never added by a preset or the budget: the one-Gaussian CDRF does not read it, so its measured effect on
that error is nil (``--outputs ...,thickness`` asks for it; a model's transmission term gets it from the plan).

The LUT's sigma range is sized here too (``clamped_lut``): up to a percentile of the covered
texels' sigma (``texel_sigma``; p99.9 unless ``--lut-clamp`` or the budget says otherwise).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from cdrf_bake.core.errors import InputError

# what each preset changes from the defaults of the option table (cdrf_bake.pipeline.options, which
# builds QUALITY from these); a preset may only set options the table marks (q)
PRESETS = {
    "draft": {"target_faces": 5000, "texture_size": 512, "lut_size": "256x64"},
    "balanced": {},  # the defaults: what the bake did before presets existed
    "final": {"simplifier": "quality", "texture_size": 2048, "lut_size": "1024x256", "precision": "float"},
}
DEFAULT_QUALITY = "balanced"
# (size, supersample) in cost order.  No supersampled rungs: against the source's exact curvature at the
# surface, supersampling did not lower the error at any size (bunny 2048^2: p99 2.3e-3 at x1, 2.5e-3 at x2;
# 1024^2 x4 5.3e-3 against 4.6e-3 at x1) while costing up to 12x the bake -- the box filter blurs what
# bilinear filtering of point samples reconstructs.  Texture size is what lowers it.
TEXTURE_LADDER = ((512, 1), (1024, 1), (2048, 1), (4096, 1))
LUT_LADDER = (("128x32", "half"), ("256x64", "half"), ("512x128", "half"), ("1024x256", "half"),
              ("1024x256", "float"), ("2048x512", "float"))
CLAMP_LADDER = (99.9, 99.95, 99.99, 100.0)
LUT_SHARE = 1 / 3
METRIC = "cdrf_p99"
# the geometric p99 over which a preset adds the normal map (docs/bake.md "Normal map": the bunny, dragon,
# head, Spot and fandisk at each preset, with and without the map)
NORMAL_MAP_P99 = {"draft": 0.02, "balanced": 0.01, "final": 0.004}
NORMAL_MAP_LADDER = (512, 1024, 2048, 4096)
LUT_SIGMA_FLOOR = 1e-3  # radians: the LUT's sigma range for a scene with no measurable curvature


def parse_budget(text) -> float | None:
    if text is None:
        return None
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = float("nan")
    if not (np.isfinite(value) and 0 < value < 1):
        raise InputError(f"--error-budget must be a number in (0, 1), linear radiance under a unit light "
                         f"(got {text!r}; e.g. 5e-3)")
    return value


def clamp_error(sigma: np.ndarray, sigma_clamp: float, domain: str = "line", model=None) -> float:
    """Worst error of reading sigma_clamp's row for the given true sigmas: max over them (64 quantiles at
    most) and theta.  model: a material model whose table is indexed by |curvature| (the values then in
    1/m; its reflectance, every channel); None: the generic table's one Gaussian (sigma in radians)."""
    from cdrf_bake.model.cdrf import reflectance

    def f(theta, v):
        return reflectance(theta, v, domain) if model is None else model.reflectance(theta, v, domain)

    sigma = np.asarray(sigma, np.float64)
    sigma = sigma[sigma > sigma_clamp]
    if not sigma.size:
        return 0.0
    sigma = np.unique(np.quantile(sigma, np.linspace(0, 1, min(sigma.size, 64))))
    theta = np.linspace(0, np.pi, 181)[None, :]
    return float(np.abs(f(theta, sigma[:, None]) - f(theta, np.full((1, 1), sigma_clamp))).max())


def choose_clamp(sigma_texels: np.ndarray, budget: float, domain: str, model=None) -> float:
    """The lowest CLAMP_LADDER percentile whose clamp error at the p99.99 texel is within budget
    (model: a material table's, its texels' |curvature|; see :func:`clamp_error`)."""
    if model is not None and not sigma_texels.size:
        return CLAMP_LADDER[0]
    probe = np.percentile(sigma_texels, 99.99)
    for p in CLAMP_LADDER:
        if clamp_error(np.array([probe]), float(np.percentile(sigma_texels, p)), domain, model) <= budget:
            return p
    return CLAMP_LADDER[-1]


def search(budget: float, start: tuple[int, int], evaluate: Callable[[int, int, str, str], dict],
           lut_error: Callable[[int, int, str, str], float]) -> dict:
    """The walk of the module docstring.

    evaluate(size, supersample, lut_size, precision) -> measured error dict (METRIC key);
    lut_error(size, supersample, lut_size, precision) -> the LUT part p99 on that texture.
    Returns {"texture_size", "supersample", "lut_size", "lut_precision", "met", "measured", "candidates"}.
    """
    size0, ss0 = start
    lut = next(((ls, pr) for ls, pr in LUT_LADDER if lut_error(size0, ss0, ls, pr) <= budget * LUT_SHARE),
               LUT_LADDER[-1])
    ladder = list(TEXTURE_LADDER)
    if start not in ladder:
        ladder = sorted(set(ladder) | {start}, key=lambda r: (r[0] * r[1]) ** 2 + r[0])
    tried: dict[tuple[int, int], dict] = {}

    def err(i):
        if ladder[i] not in tried:
            tried[ladder[i]] = evaluate(*ladder[i], *lut)
        return tried[ladder[i]][METRIC]

    i = ladder.index(start)
    if err(i) <= budget:
        while i > 0 and err(i - 1) <= budget:
            i -= 1
    else:
        while i < len(ladder) - 1 and err(i) > budget:
            i += 1
        err(i)
    chosen = ladder[i]
    return {"texture_size": chosen[0], "supersample": chosen[1], "lut_size": lut[0], "lut_precision": lut[1],
            "met": bool(tried[chosen][METRIC] <= budget), "measured": tried[chosen],
            "candidates": [{"texture_size": k[0], "supersample": k[1], METRIC: v[METRIC]} for k, v in tried.items()]}


def decide_normal_map(bound: float, without: float, sizes: tuple[int, ...],
                      with_map: Callable[[int], float]) -> dict:
    """Whether the bake adds its normal map, and at which size (the module docstring's rule).

    bound: the geometric p99 allowed; without: the geometric p99 with the low poly's own normals;
    sizes: the map sizes to try, in cost order (the preset: one; the budget: NORMAL_MAP_LADDER);
    with_map(size) -> the geometric p99 with a map of that size (a real bake, memoised by the caller).
    Returns {"bound", "geometric_p99_without", "normal_map", "size", "geometric_p99", "candidates"}.
    """
    out = {"bound": bound, "geometric_p99_without": without, "normal_map": False, "size": None,
           "geometric_p99": without, "candidates": []}
    if not without > bound:
        return out
    for n in sizes:
        out["candidates"].append({"size": n, "geometric_p99": with_map(n)})
        if out["candidates"][-1]["geometric_p99"] <= bound:
            break
    best = min(out["candidates"], key=lambda c: (c["geometric_p99"], c["size"]))
    if best["geometric_p99"] < without:  # kept only where it helps (rays may find other surfaces)
        out.update(normal_map=True, size=best["size"], geometric_p99=best["geometric_p99"])
    return out


def texel_sigma(sigma0_m, channel_scale, baked) -> np.ndarray:
    """(k,) sigma = max_c sigma0_c |H| over the covered texels (what the LUT's v axis must hold)."""
    tex = baked.image[baked.coverage] if baked.coverage.any() else np.zeros((0, baked.image.shape[2]))
    if not len(tex):
        return np.zeros(0)
    return np.max([sigma0_m[c] * np.abs(tex[:, s]) for c, s in enumerate(channel_scale)], axis=0)


def clamped_lut(options, lut_clamp, sig: np.ndarray):
    """The generic LUT of ``options``, its sigma range clamped at a percentile of the covered texels'
    sigma ``sig`` (lut_clamp ("percentile", p) or ("sigma", radians); None: p99.9); (Lut, stats).

    The scene's maximum is 2.3-7x its p99.9 on real scans (a few crease and noise texels:
    docs/design/tradeoff-research.md, table 4) and would spend the table's rows on them; the
    clamped texels read the top row.  The stats say how many and the worst error that costs.
    """
    from dataclasses import replace

    from cdrf_bake.model.lut import bake_generic

    kind, value = lut_clamp or ("percentile", 99.9)
    clamp = value if kind == "sigma" else (float(np.percentile(sig, value)) if sig.size else 0.0)
    sigma_max = float(max(clamp, LUT_SIGMA_FLOOR))
    lut = bake_generic(replace(options, sigma_max=sigma_max), measure=False)
    return lut, lut_stats(lut, f"p{value:g}" if kind == "percentile" else f"{value:g} rad", sig)


def lut_stats(lut, clamp: str, sig: np.ndarray) -> dict:
    """The manifest's ``stats.lut`` of the generic ``lut`` on a scene whose covered texels have sigma
    ``sig`` (radians): its range and size, how many texels read its top row and what that costs.
    clamp: how its range was chosen, in words ("p99.9", "2.5 rad", "project LUT")."""
    scene_max = float(sig.max(initial=0.0))
    over = sig > lut.v_max
    stats = {"v_max": lut.v_max, "width": lut.width, "height": lut.height, "precision": lut.precision,
             "clamp": clamp, "sigma_scene_max": scene_max,
             "clamped_texel_fraction": float(over.mean()) if sig.size else 0.0,
             "clamp_error_max": clamp_error(sig[over], lut.v_max, lut.domain),
             "max_error": lut.stats.get("max_error"), "rms_error": lut.stats.get("rms_error"),
             "tolerance": lut.stats.get("tolerance")}
    return stats

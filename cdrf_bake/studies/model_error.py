"""What a material model buys on a scene: its error against the simulated spheres of the material.

The reference is the simulator's (cdrf_bake.physics.fit.simulate_reference): spheres of the material lit
from one side, exitance against theta per radius, in units of the flat reflectance Rd -- the data the
presets were fitted to.  Two figures per model, each per channel (the worst channel is reported):

* **spheres**: the fit's own RMS -- every theta bin of every simulated radius, the model ring-averaged over
  the bin as the fit averages it (cdrf_bake.physics.fit), table plus transmission at the chord 2r
  (cdrf_bake.physics.fit_profile.on_sphere);
* **scene**: at surface points of the user's mesh (the measure stage's: the source's normal, a random light,
  the source's mean curvature H at the reference bake's curvature scales), the model against the sphere
  data at the point's theta and curvature.  The data are interpolated linearly in theta between bin centres
  and linearly in curvature between the two simulated spheres whose 1/r bracket H.  The transmission is
  evaluated at the sphere's thickness 2/H: that is what the spheres measured (the scene's own thickness map
  is not something these spheres can check).  A point is *covered* where H > 0 in every channel and
  1/r_max <= H <= 1/r_min of the simulated radii; the figures are over covered points, and their share of the
  points is reported (concave points have no sphere to compare with; parts sharper than the smallest sphere
  pass light straight through, which the fit leaves out: cdrf_bake.physics.fit.default_radii).

So "scene" weighs the sphere errors by how often the scene's surface has each (theta, curvature).  The
reference's own Monte Carlo noise is in both figures; ``noise_rms`` is its RMS standard error over the same
points, the floor under any model's figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: further spheres the scene may need beyond the fit's largest, each twice the last (the flat parts of a head
#: at skin's radii 2.6-41 mm), added while more than FLAT_SHARE of the convex points are flatter than the largest
EXTRA_RADII = 3
FLAT_SHARE = 0.05
#: a cheaper shader tier is picked when its best model's scene RMS is within this fraction of the best model's
PICK_SLACK = 0.10


@dataclass(frozen=True)
class SphereData:
    """Simulated spheres of one material: radii (R,) ascending, metres; theta (T,) bin centres; edges (T + 1,);
    data, std (R, T, 3) exitance / Rd and its standard error / Rd; reference: the fit.Reference itself."""

    radii_m: np.ndarray
    theta: np.ndarray
    data: np.ndarray
    std: np.ndarray
    reference: object

    @classmethod
    def of(cls, ref) -> "SphereData":
        order = np.argsort(ref.radii_m)
        flat = np.asarray(ref.flat, dtype=float)
        theta = np.asarray(ref.theta[0], dtype=float)
        if any(len(t) != len(theta) or not np.allclose(t, theta) for t in ref.theta):
            raise ValueError("simulated spheres with different theta bins")
        data = np.stack([np.asarray(ref.values[i], float) / flat for i in order])
        std = np.stack([np.asarray(ref.std[i], float) / flat for i in order]) if ref.std is not None \
            else np.zeros_like(data)
        return cls(np.asarray(ref.radii_m, float)[order], theta, data, std, ref)

    def at(self, theta: np.ndarray, kappa: np.ndarray, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(value, std, covered) of channel c at points (theta (n,), kappa (n,) 1/m): the interpolation of
        the module docstring; value and std are 0 where not covered."""
        k_sph = 1.0 / self.radii_m[::-1]                       # ascending curvature
        vals = self.data[::-1, :, c]
        stds = self.std[::-1, :, c]
        covered = (kappa >= k_sph[0]) & (kappa <= k_sph[-1])
        kk = np.clip(kappa, k_sph[0], k_sph[-1])
        hi = np.clip(np.searchsorted(k_sph, kk, side="left"), 1, len(k_sph) - 1)
        lo = hi - 1
        w = (kk - k_sph[lo]) / (k_sph[hi] - k_sph[lo])
        out, err = np.zeros(len(theta)), np.zeros(len(theta))
        for i in range(len(k_sph)):  # each sphere's curve at every point's theta, used where it brackets
            use_lo, use_hi = lo == i, hi == i
            if not (use_lo.any() or use_hi.any()):
                continue
            v = np.interp(theta, self.theta, vals[i])
            s = np.interp(theta, self.theta, stds[i])
            out += np.where(use_lo, 1 - w, 0.0) * v + np.where(use_hi, w, 0.0) * v
            err += (np.where(use_lo, 1 - w, 0.0) + np.where(use_hi, w, 0.0)) * s
        return np.where(covered, out, 0.0), np.where(covered, err, 0.0), covered


def scene_radii(fit_radii, kappa_convex: np.ndarray) -> tuple[float, ...]:
    """The fit's radii and up to EXTRA_RADII doublings beyond the largest, while more than FLAT_SHARE of the
    scene's convex curvatures (kappa_convex, 1/m, > 0) are flatter than the largest sphere."""
    radii = sorted(float(r) for r in fit_radii)
    k = np.asarray(kappa_convex, dtype=float)
    for _ in range(EXTRA_RADII):
        if k.size == 0 or np.mean(k < 1.0 / radii[-1]) <= FLAT_SHARE:
            break
        radii.append(2.0 * radii[-1])
    return tuple(radii)


def model_at(model, theta: np.ndarray, kappa: np.ndarray, c: int, domain: str = "line") -> np.ndarray:
    """(n,) channel c of what ``model`` shades at (theta, |kappa|): its table plus its transmission at the
    sphere's thickness 2/|kappa| (cdrf_bake.physics.fit_profile.on_sphere, point by point)."""
    kappa = np.abs(kappa)
    out = model.reflectance(theta, kappa, domain)[..., c]
    trans = getattr(model, "transmission", None)
    if trans is not None:
        thick = np.where(kappa > 0, 2.0 / np.maximum(kappa, 1e-300), np.inf)
        out = out + trans.evaluate(thick, np.cos(theta))[..., c]
    return out


def sphere_error(model, spheres: SphereData, radii_m=None, domain: str = "line") -> list[float]:
    """Per channel the RMS over the theta bins of the spheres (all of them, or those of ``radii_m``) of
    model - data, the model ring-averaged over each bin (as cdrf_bake.physics.fit's RMS)."""
    from cdrf_bake.physics.fit import _Channel

    ref = spheres.reference
    pick = [i for i, r in enumerate(ref.radii_m) if radii_m is None or any(math.isclose(r, q) for q in radii_m)]
    out = []
    for c in range(3):
        ch = _Channel(ref, c, "flat")
        res = []
        for i in pick:
            t, w = ch.samples[i]
            m = (model_at(model, t.ravel(), np.full(t.size, 1.0 / ref.radii_m[i]), c, domain).reshape(t.shape)
                 * w).sum(axis=1)
            res.append(m - ch.data[i] / ch.rd)
        out.append(float(np.sqrt(np.mean(np.concatenate(res) ** 2))))
    return out


def scene_error(model, spheres: SphereData, theta: np.ndarray, kappa: np.ndarray, domain: str = "line",
                curved_m: float = 0.0) -> dict:
    """The scene figures of ``model`` at points theta (n,) radians, kappa (n, 3) 1/m (per channel, signed):
    per channel RMS, p99 of |error|, lit-side RMS (theta < 90 deg), the dark side's model / data
    (theta > 120 deg, sums over the points), the RMS over the *curved* points (radius 1/H below ``curved_m``
    in every channel: the small parts, where the models differ most; ``curved`` their share of the points)
    and the reference's noise RMS; ``covered``: the share of points the spheres cover (module docstring),
    over which every figure is taken."""
    kappa = np.asarray(kappa, dtype=float)
    covered = np.all(kappa > 0, axis=1)
    parts = [spheres.at(theta, kappa[:, c], c) for c in range(3)]
    for _, _, cov in parts:
        covered &= cov
    curved = covered & np.all(kappa * curved_m > 1.0, axis=1)
    out = {"covered": float(np.mean(covered)) if len(theta) else 0.0, "points": int(covered.sum()),
           "curved": float(np.mean(curved)) if len(theta) else 0.0,
           "rms": [], "p99": [], "rms_lit": [], "rms_curved": [], "dark_ratio": [], "noise_rms": []}
    t = theta[covered]
    lit, dark, bent = t < 0.5 * math.pi, t > math.radians(120.0), curved[covered]
    for c, (ref_v, ref_s, _) in enumerate(parts):
        if not covered.any():
            for k in ("rms", "p99", "rms_lit", "rms_curved", "dark_ratio", "noise_rms"):
                out[k].append(float("nan"))
            continue
        m = model_at(model, t, kappa[covered, c], c, domain)
        e = m - ref_v[covered]
        out["rms"].append(float(np.sqrt(np.mean(e**2))))
        out["p99"].append(float(np.percentile(np.abs(e), 99)))
        out["rms_lit"].append(float(np.sqrt(np.mean(e[lit] ** 2))) if lit.any() else float("nan"))
        out["rms_curved"].append(float(np.sqrt(np.mean(e[bent] ** 2))) if bent.any() else float("nan"))
        den = float(ref_v[covered][dark].sum())
        out["dark_ratio"].append(float(m[dark].sum()) / den if den > 0 else float("nan"))
        out["noise_rms"].append(float(np.sqrt(np.mean(ref_s[covered] ** 2))))
    return out


# --- the trade-off report's model rows (cdrf_bake.studies.tradeoff, knob ``model``) --------------------------

def tier_of(kind: str) -> int:
    from cdrf_bake.physics.fit_profile import TIERS

    return next(i for i, t in enumerate(TIERS) if kind in t)


def pick(rows: list[dict]) -> str | None:
    """The model a bake of this scene should use, by measurement: the cheapest shader tier (fit_profile.TIERS)
    whose most accurate model is within PICK_SLACK of the most accurate model's scene RMS (worst channel), and
    that model of it -- the terms a cheaper tier lacks are worth their cost only where they buy more than that.
    rows: the trade-off's model rows (``value`` the model, ``scene_rms``)."""
    scored = [r for r in rows if r["scene_rms"] is not None and math.isfinite(r["scene_rms"])]
    if not scored:
        return None
    best = min(r["scene_rms"] for r in scored)
    for tier in sorted({tier_of(r["value"]) for r in scored}):
        top = min((r for r in scored if tier_of(r["value"]) == tier), key=lambda r: r["scene_rms"])
        if top["scene_rms"] <= best * (1 + PICK_SLACK):
            return top["value"]
    return None  # unreachable: the most accurate model's tier qualifies


_MD = (("value", "model"), ("tier", "shader"), ("lut_texels", "table texels"), ("shader_fetches", "fetches"),
       ("shader_alu", "scalar ALU"), ("wall_s", "wall s"), ("thickness_s", "thickness s"),
       ("surface_lut_p99", "table error p99"), ("sphere_rms", "spheres RMS"), ("scene_rms", "scene RMS"),
       ("scene_rms_lit", "scene lit RMS"), ("scene_rms_curved", "scene curved RMS"), ("scene_curved", "curved"),
       ("scene_p99", "scene p99"), ("scene_dark_ratio", "scene dark model/data"),
       ("scene_noise_rms", "reference noise RMS"), ("scene_covered", "covered"))


def markdown(rows: list[dict], models: dict, fmt) -> list[str]:
    """The report's material-model table (module docstring) and the pick."""
    from cdrf_bake.studies.model_costs import TIER_NAMES

    radii = ", ".join(f"{r * 1e3:.3g}" for r in models.get("radii_m", ()))
    lines = [f"## Material models of {models['material']}", "",
             f"Each of the preset's fitted models baked with the reference's knobs. Cost: the table's texels (the "
             "generic table is shared by every material, a material table is RGB), the direct light's fetches and "
             "scalar ALU (SPIR-V after spirv-opt -O), the bake's seconds (with the thickness map a transmission "
             "needs). Error, worst channel, units of the flat reflectance: the table against its model (p99), and "
             f"the model against the material's simulated spheres (radii {radii} mm, {models['photons']:,} photons "
             "each): over the spheres the fit was fitted to (RMS), and at this scene's points, against the sphere "
             "of each point's curvature (RMS, lit side, p99, dark side model/data; transmission at the sphere's "
             "chord; `covered`: the share of the points convex and within the simulated radii; `curved`: the share "
             f"of the points smaller in radius than {models.get('curved_m', 0) * 1e3:.3g} mm, the fit's middle "
             "sphere, and their RMS). The reference's "
             "noise RMS is the floor under every figure.", "",
             "| " + " | ".join(h for _, h in _MD) + " |", "|" + "---|" * len(_MD)]
    for r in rows:
        cells = {**r, "tier": TIER_NAMES[tier_of(r["value"])]}
        lines.append("| " + " | ".join(fmt(cells[k]) for k, _ in _MD) + " |")
    if models.get("pick"):
        lines += ["", f"Pick by measurement: **{models['pick']}** (the most accurate model of the cheapest shader "
                  "tier within 10 % of the most accurate model's scene RMS; `bake --profile "
                  f"{models['material']}#{models['pick']}`).", ""]
    return lines

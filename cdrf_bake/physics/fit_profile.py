"""Fit the models one Gaussian cannot: sums of Gaussians, a curvature-dependent albedo, light through the body.

physics/fit.py fits the seed's one Gaussian (and reports Lambert, the circle domain and a two-Gaussian
shape).  This module adds the models a bake can use through the material table
(cdrf_bake.model.cdrf.Profile, indexed by (n.l, |kappa|)) and the thickness-driven transmission term
(cdrf_bake.model.transmission), all per channel, in units of the flat reflectance Rd::

    M(theta, r) / Rd = a(1/r) * sum_k w_k f(theta, sigma_k / r)  +  tau exp(-2r / ell) max(-cos theta, 0)^p

* ``a`` -- the **albedo factor**: one value per radius (knots at |kappa| = 1/r, and 1 at kappa = 0: the
  flat surface), solved by linear least squares for every trial of the other parameters.  Without it a
  curved surface has the flat surface's brightness, which absorption-dominated media break by up to 2x.
* ``w_k, sigma_k`` -- K = 1 or 2 Gaussians (the weights sum to 1: a is the brightness).
* the **transmission** (tau, ell, p), on a sphere with thickness d = 2r (the distance to the opposite
  surface along -n, what cdrf_bake.geometry.thickness measures): the light that crossed the body.  tau is
  linear (solved with a); ell and p are fitted.

Fitted residuals are weighted by ``1 / sqrt(M / Rd + 0.02)``: between the plain RMS (which ignores the dark
side, where the data are 0.1-10 % of the peak) and the relative error two_gaussian uses (which gives up
the lit side); it holds the lit side's RMS at or below the one Gaussian's while bringing the dark side's
light within 0.8-1.25 of the data (measured: docs/fit-and-materials.md).

:func:`add_profiles` fits them onto a ``fit.FitResult`` (flat normalization only: the albedo factor *is*
the brightness the other normalizations fit freely), turns every usable model into a Profile
(``result.profiles``) and picks ``result.best`` by :func:`choose`.
"""

from __future__ import annotations

import math

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import Profile, reflectance
from cdrf_bake.model.transmission import P_MAX, P_MIN, Transmission
from cdrf_bake.physics.fit import MODELS, FitResult, ModelFit, _Channel, figures

#: kind -> (Gaussians, albedo factor, transmission); in order of cost (the table's terms are free in the shader,
#: the transmission costs a thickness fetch and a few instructions)
PROFILE_MODELS = {
    "cdrf+albedo": (1, True, False),
    "two+albedo": (2, True, False),
    "cdrf+albedo+transmission": (1, True, True),
    "two+albedo+transmission": (2, True, True),
}
#: every model a bake can use, by what it costs the shader (what :func:`choose` walks): the generic table (one
#: Gaussian, shared by every material); a material table (one fetch per channel, whatever it holds); the
#: material table and the transmission (a thickness fetch and a dozen instructions more)
TIERS = (("cdrf",), ("cdrf+albedo", "two_gaussian", "two+albedo"),
         ("cdrf+albedo+transmission", "two+albedo+transmission"))
BAKEABLE = tuple(k for tier in TIERS for k in tier)
#: every model ``cdrf-bake fit`` can fit, in the order it fits them (``--models``)
FIT_MODELS = MODELS + tuple(PROFILE_MODELS)
TARGET_RMS = 0.05                # per channel, units of Rd: "good"
DARK_RANGE = (0.8, 1.25)         # dark-side model / data a model must reach ...
LIT_SLACK = 0.02                 # lit side (theta < 90 deg) RMS at most 2 % above the one Gaussian's
DARK_COUNTS = 0.01               # ... at every radius whose dark-side mean is above this fraction of the peak
_WEIGHT_FLOOR = 0.02
DARK_WEIGHT = 2.0                # the dark side's log ratio in the fitted residuals, per radius that counts


def weights(ch: _Channel) -> list[np.ndarray]:
    return [1.0 / np.sqrt(np.abs(d) / ch.rd + _WEIGHT_FLOOR) for d in ch.data]


def dark_counts(ch: _Channel) -> list[bool]:
    """Per radius: is the dark side's mean exitance above DARK_COUNTS of the radius's peak?"""
    out = []
    for d, dk, area in zip(ch.data, ch.dark, ch.area):
        peak = float(np.max(d)) if d.size else 0.0
        mean = float(np.sum(d[dk] * area[dk]) / np.sum(area[dk])) if dk.any() else 0.0
        out.append(peak > 0 and mean > DARK_COUNTS * peak)
    return out


class _Problem:
    """One channel, one model: parameters q (sigmas / r_min, weights, ell / r_min, p) -> the linear terms."""

    def __init__(self, ch: _Channel, gaussians: int, transmission: bool, domain: str):
        self.ch, self.k, self.tr, self.domain = ch, gaussians, transmission, domain
        self.r_min = min(ch.ref.radii_m)
        self.w = weights(ch)
        self.counts = dark_counts(ch)
        self._memo: dict = {}
        self.lo = [0.01] * gaussians + [0.0] * (gaussians - 1) + ([0.05, P_MIN] if transmission else [])
        self.hi = [100.0] * gaussians + [1.0] * (gaussians - 1) + ([200.0, P_MAX] if transmission else [])

    def split(self, q):
        k = self.k
        sig = np.asarray(q[:k]) * self.r_min
        wts = np.r_[q[k:2 * k - 1], 1.0 - np.sum(q[k:2 * k - 1])] if k > 1 else np.ones(1)
        ell, p = (q[2 * k - 1] * self.r_min, q[2 * k]) if self.tr else (None, None)
        return sig, wts, ell, p

    def columns(self, q):
        """Per radius (g, h): the Gaussians' ring-averaged f (times Rd) and the transmission's shape (times Rd)."""
        sig, wts, ell, p = self.split(q)
        gs = self._gaussians(sig, wts)
        out = []
        for g, r, (t, sw) in zip(gs, self.ch.ref.radii_m, self.ch.samples):
            h = (np.maximum(-np.cos(t), 0.0) ** p * sw).sum(axis=1) * math.exp(-2.0 * r / ell) if self.tr else None
            out.append((g, None if h is None else self.ch.rd * h))
        return out

    def _gaussians(self, sig, wts) -> list[np.ndarray]:
        """Per radius Rd * sum_k w_k f, remembered per (sigmas, weights): the finite-difference Jacobian moves
        one parameter at a time, so every step of the transmission's two reuses the Gaussians unchanged."""
        key = (tuple(sig), tuple(wts))
        hit = self._memo.get(key)
        if hit is None:
            hit = [self.ch.rd * sum(wk * (reflectance(t, s / r, self.domain) * sw).sum(axis=1) for wk, s in zip(wts, sig))
                   for r, (t, sw) in zip(self.ch.ref.radii_m, self.ch.samples)]
            if len(self._memo) > 32:
                self._memo.clear()
            self._memo[key] = hit
        return hit

    def solve(self, q):
        """(fitted exitance per radius, albedo per radius, tau): the linear terms by bounded least squares,
        albedo >= 0 and 0 <= tau <= 1 / Rd (no more light leaves through a part of zero thickness than
        arrives: otherwise a short ell with a huge tau fits the spheres and explodes on thin parts)."""
        from scipy.optimize import lsq_linear

        cols = self.columns(q)
        nr = len(cols)
        rows = sum(len(g) for g, _ in cols)
        a = np.zeros((rows, nr + self.tr))
        b = np.concatenate(self.ch.data)
        w = np.concatenate(self.w)
        at = 0
        for i, (g, h) in enumerate(cols):
            a[at:at + len(g), i] = g
            if self.tr:
                a[at:at + len(g), nr] = h
            at += len(g)
        hi = np.r_[np.full(nr, np.inf), [1.0 / self.ch.rd] if self.tr else []]
        x = lsq_linear(a * w[:, None], b * w, bounds=(np.zeros(a.shape[1]), hi), method="bvls").x
        fitted = a @ x
        splits = np.cumsum([len(g) for g, _ in cols])[:-1]
        return np.split(fitted, splits), x[:nr], (float(x[nr]) if self.tr else 0.0)

    def residuals(self, q):
        """Weighted residuals; with the transmission term also DARK_WEIGHT * log(model / data) of the dark
        side's light at every radius where it counts (the target the weights alone do not hold: with two
        Gaussians the fit trades a mid-size sphere's dark side for the lit side).  The term is the
        transmission's job: a model without it that is held to the dark side gives up the lit side."""
        fitted, _, _ = self.solve(q)
        out = [(d - m) * w / self.ch.rd for d, m, w in zip(self.ch.data, fitted, self.w)]
        for d, m, dk, area, n in zip(self.ch.data, fitted, self.ch.dark, self.ch.area, self.counts):
            if n and self.tr:
                data = float(np.sum(d[dk] * area[dk]))
                model = float(np.sum(m[dk] * area[dk]))
                out.append(np.array([DARK_WEIGHT * math.log((max(model, 0.0) + 1e-3 * data) / (1.001 * data))]))
        return np.concatenate(out)


def _starts(k: int, transmission: bool, seed_sigma: float) -> list[list[float]]:
    """Start points (in units of r_min): around the one-Gaussian sigma0, and generic ones."""
    s0 = max(seed_sigma, 0.05)
    widths = [[s0], [0.3 * s0], [3.0 * s0]] if k == 1 else [[0.8 * s0, 4 * s0, 0.8], [0.5 * s0, 3 * s0, 0.5]]
    tails = [[10.0, 1.0], [2.0, 2.0]] if transmission else [[]]
    if transmission and k == 1:
        widths = widths[:2]
    return [w + t for w in widths for t in tails]


def _seed(kind: str, done: dict, r_min: float) -> list[list[float]]:
    """Start points from the simpler models already fitted on this channel: a model that contains another
    starts where that one ended, so it fits at least as well in the weighted cost."""
    out = []
    if kind == "two+albedo" and "two_gaussian" in done:
        s1, s2, w = done["two_gaussian"]["params"]
        out.append([s1 / r_min, s2 / r_min, w])
    if kind == "two+albedo+transmission":
        for base in ("cdrf+albedo+transmission", "two+albedo"):
            t = done.get(base)
            if t is None:
                continue
            s = t["sigmas_m"]
            two = [s[0] / r_min, s[1] / r_min, t["weights"][0]] if len(s) == 2 else [s[0] / r_min, 4 * s[0] / r_min, 0.97]
            tail = [t["transmission"]["ell_m"] / r_min, t["transmission"]["power"]] if t["transmission"] else [10.0, 1.0]
            out.append(two + tail)
    return out


def fit_channel(ch: _Channel, kind: str, domain: str, seed_sigma_m: float, done: dict | None = None
                ) -> tuple[ModelFit, dict]:
    """The ModelFit of one profile model on one channel, and its terms (sigmas_m, weights, albedo, transmission).
    done: the terms of the models already fitted on this channel (kind -> terms; "two_gaussian" -> params)."""
    from scipy.optimize import least_squares

    k, _, tr = PROFILE_MODELS[kind]
    prob = _Problem(ch, k, tr, domain)
    best = None
    for x0 in _seed(kind, done or {}, prob.r_min) + _starts(k, tr, seed_sigma_m / prob.r_min):
        x0 = np.clip(x0, prob.lo, prob.hi)
        r = least_squares(prob.residuals, x0, bounds=(prob.lo, prob.hi), xtol=1e-9, ftol=1e-10)
        if best is None or r.cost < best.cost:
            best = r
    sig, wts, ell, p = prob.split(best.x)
    fitted, albedo, tau = prob.solve(best.x)
    order = np.argsort(sig, kind="stable")
    terms = {"sigmas_m": [float(s) for s in sig[order]], "weights": [float(w) for w in wts[order]],
             "albedo": [float(a) for a in albedo],
             "transmission": {"tau": tau, "ell_m": float(ell), "power": float(p)} if tr else None}
    return figures(ch, kind, [*terms["sigmas_m"], *terms["weights"]], fitted, [a * ch.rd for a in albedo],
                   terms), terms


def profile_of(kind: str, per_channel: list[dict], radii_m, name: str) -> Profile:
    """The Profile of a fitted model: each channel's Gaussians (zero weight in the others), the albedo factor
    at |kappa| = 0 (1) and 1/r for each radius (when the model has one), and the transmission (when it has)."""
    sigmas, weights_ = [], [[], [], []]
    for c, t in enumerate(per_channel):
        for s, w in zip(t["sigmas_m"], t["weights"]):
            sigmas.append(s)
            for cc in range(3):
                weights_[cc].append(w if cc == c else 0.0)
    kappa, albedo = (), ()
    if per_channel[0]["albedo"]:  # none: a model without the factor (two_gaussian)
        kappa = tuple([0.0] + [1.0 / r for r in sorted(radii_m, reverse=True)])
        by_r = np.argsort(-np.asarray(radii_m), kind="stable")  # ascending kappa
        albedo = tuple(tuple([1.0] + [t["albedo"][i] for i in by_r]) for t in per_channel)
    trans = None
    if per_channel[0]["transmission"] is not None:
        trans = Transmission(*(tuple(t["transmission"][k] for t in per_channel) for k in ("tau", "ell_m", "power")))
    return Profile(f"{name}:{kind}", tuple(sigmas), tuple(tuple(w) for w in weights_),
                   f"cdrf-bake fit ({kind}, flat normalization)", kappa, albedo, trans)


def _gaussian_profile(result: FitResult, kind: str, name: str) -> Profile:
    if kind == "cdrf":
        return Profile.single(result.sigma0_m, f"{name}:cdrf")
    per = []
    for f in result.fits:
        s1, s2, w = f["two_gaussian"].params
        per.append({"sigmas_m": [s1, s2], "weights": [w, 1.0 - w], "albedo": [], "transmission": None})
    return profile_of("two_gaussian", per, result.radii_m, name)


def select_models(text: str | None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(classic models for :func:`cdrf_bake.physics.fit.fit`, profile models for :func:`add_profiles`) of a
    ``--models`` list ("cdrf,two+albedo"), each in FIT_MODELS order; None: every model.  ``cdrf`` is always
    fitted (it is the shipped sigma0 and the lit side every model is held to).  InputError naming the valid
    names for an unknown one or an empty list."""
    if text is None:
        return MODELS, tuple(PROFILE_MODELS)
    names = {n.strip() for n in str(text).split(",") if n.strip()}
    unknown = sorted(names - set(FIT_MODELS))
    if unknown or not names:
        what = f"unknown model(s) {', '.join(unknown)}" if unknown else "no model named"
        raise InputError(f"--models: {what}; give a comma-separated list of {', '.join(FIT_MODELS)} "
                         "(cdrf is always fitted)")
    names.add("cdrf")
    return (tuple(k for k in MODELS if k in names), tuple(k for k in PROFILE_MODELS if k in names))


def meets(result: FitResult, kind: str, counts: list[list[bool]]) -> bool:
    """Every channel within TARGET_RMS, its lit side no worse than the one Gaussian's (within LIT_SLACK) and,
    at every radius whose dark side counts, within DARK_RANGE.  False for a model the fit did not fit."""
    if kind not in result.fits[0]:
        return False
    lo, hi = DARK_RANGE
    for c, f in enumerate(result.fits):
        m = f[kind]
        if m.rms > TARGET_RMS or m.rms_lit > f["cdrf"].rms_lit * (1 + LIT_SLACK):
            return False
        if any(n and not (lo <= v <= hi) for n, v in zip(counts[c], m.dark_ratio)):
            return False
    return True


def choose(result: FitResult, counts: list[list[bool]]) -> str:
    """In the cheapest tier (TIERS) with a model that meets the targets (:func:`meets`), the one of those whose
    worst channel RMS is lowest (the models of a tier cost the shader the same); if none does, the lowest of
    all.  Only the models ``result`` holds are candidates (``fit --models``); ``cdrf`` is always one."""
    def worst(k):
        return max(f[k].rms for f in result.fits)

    for tier in TIERS:
        ok = [k for k in tier if meets(result, k, counts)]
        if ok:
            return min(ok, key=worst)
    return min((k for k in BAKEABLE if k in result.fits[0]), key=worst)


def add_profiles(result: FitResult, name: str = "fit", kinds=tuple(PROFILE_MODELS)) -> FitResult:
    """Fit the profile models onto ``result`` (flat normalization), fill ``profiles`` and ``best``."""
    if result.normalize != "flat":
        return result
    ref = result.reference
    per_kind: dict[str, list[dict]] = {k: [] for k in kinds}
    counts = []
    for c in range(3):
        ch = _Channel(ref, c, "flat")
        counts.append(dark_counts(ch))
        done = {"two_gaussian": {"params": result.fits[c]["two_gaussian"].params}} if "two_gaussian" in result.fits[c] \
            else {}
        for kind in kinds:
            m, terms = fit_channel(ch, kind, result.domain, result.sigma0_m[c] or 0.05 * min(ref.radii_m), done)
            result.fits[c][kind] = m
            per_kind[kind].append(terms)
            done[kind] = terms
    result.profiles = {k: _gaussian_profile(result, k, name) for k in ("cdrf", "two_gaussian") if k in result.fits[0]}
    result.profiles |= {k: profile_of(k, per_kind[k], ref.radii_m, name) for k in kinds}
    result.best = choose(result, counts)
    result.noise = tuple(noise_rms(ref, c) for c in range(3))
    result.dark_counts = counts
    return result


def noise_rms(ref, c: int) -> float:
    """RMS standard error of the data in channel c, units of Rd: the floor under any model's RMS."""
    if ref.std is None:
        return 0.0
    return float(np.sqrt(np.mean(np.concatenate([s[:, c] for s in ref.std]) ** 2)) / ref.flat[c])




def on_sphere(profile: Profile, theta, radius_m: float, domain: str = "line") -> np.ndarray:
    """(N, 3) what ``profile`` shades on a sphere of radius r lit from one side, in units of the flat albedo:
    the table's f at |kappa| = 1/r plus the transmission at thickness 2r."""
    theta = np.asarray(theta, dtype=float)
    out = profile.reflectance(theta, 1.0 / radius_m, domain)
    trans = getattr(profile, "transmission", None)  # a material model without the term (Burley) has none
    if trans is not None:
        out = out + trans.evaluate(2.0 * radius_m, np.cos(theta))
    return out

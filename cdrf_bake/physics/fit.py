"""Fit sigma0 to reference spheres: least RMS of the CDRF against exitance per radius.

Kubo et al. (2010) fit sigma0 by rendering spheres of several radii lit from one side and
minimising the RMS error of ``f(theta, sigma0 / r)`` against the radiance read off at each
theta.  Here the reference is either the simulator (``scatter.py``, exitance M(theta) per radius)
or a user's CSV.  Design and measurements: docs/design/fit-research.md.

Normalization (the data and the model differ by a brightness; three ways to set it, which give
different sigma0 -- up to 15 % for marble):

* ``flat`` (default): the model is ``Rd * f(theta, sigma0 / r)`` with Rd the flat-surface
  diffuse reflectance of the same material.  This is the shader's own error: it outputs
  ``albedo * E * f`` with albedo the material's flat colour, and sigma0 -> 0 reproduces the flat
  surface.  For simulated data Rd comes from the simulator's half-space; for a CSV it is
  ``flat=`` (default 1: data already divided by the flat reflectance).
* ``free``: a least-squares scale per radius (fits the shape alone; hides brightness errors
  that the shader will show).  Reported beside the default as a diagnostic: ``brightness`` =
  scale / Rd per radius; far from 1 means the material brightens on curved surfaces, which no
  single sigma0 can represent.
* ``theta0``: the scale that matches the theta < 6 degree data; the noisiest anchor.

Residuals are always ``(M - a * model) / Rd``, in units of the flat reflectance, so RMS figures
compare across normalizations and materials.  Simulated bins are area averages over each theta
ring, so the model is averaged the same way (8 sin-weighted points per bin).

Models reported: ``cdrf`` (one Gaussian, the paper's line domain: the shipped sigma0),
``circle`` (one Gaussian wrapped on the circle), ``lambert`` (no blur), ``two_gaussian``
(``w f(sigma1/r) + (1-w) f(sigma2/r)``, fitted with residuals weighted by 1/(M + 0.01 Rd) so the
dark side counts -- a single Gaussian falls as exp(-theta^2) where the data falls exponentially).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field

import numpy as np

from cdrf_bake.core.errors import InputError, warning
from cdrf_bake.model.cdrf import reflectance

NORMALIZATIONS = ("flat", "free", "theta0")
MODELS = ("cdrf", "circle", "lambert", "two_gaussian")
DARK_THETA = math.radians(120.0)   # "dark side" for the reports
THETA0_MAX = math.radians(6.0)     # bins used by --normalize theta0
RADII_FACTORS = (1, 2, 4, 8, 16)
# warn when the free scale per radius differs from the flat reflectance by more than this: the
# material brightens (or darkens) on curved surfaces, which no single sigma0 represents
# (measured at the default radii: marble 10 %, apple blue 40 %, skin1 60 %)
BRIGHTNESS_WARN = 0.15   # the seed's 1-16 mm, scaled by the transport length
_NSUB = 8
CHANNELS = "RGB"


@dataclass(frozen=True)
class Reference:
    """Reference exitance against theta for several radii.

    radii_m: (R,) metres. theta: R arrays (N_r,) radians. values: R arrays (N_r, 3), exitance
    per channel (or already divided by the flat reflectance, then ``flat`` = 1).  edges: None
    for point samples, else R arrays (N_r + 1,) bin edges (the model is ring-averaged).
    std: None or R arrays (N_r, 3) standard errors. flat: (3,) flat-surface reflectance Rd.
    """

    radii_m: tuple[float, ...]
    theta: tuple[np.ndarray, ...]
    values: tuple[np.ndarray, ...]
    flat: tuple[float, float, float] = (1.0, 1.0, 1.0)
    edges: tuple[np.ndarray, ...] | None = None
    std: tuple[np.ndarray, ...] | None = None
    source: str = ""
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- inputs

def read_reference(path, flat=None) -> Reference:
    """Reference from a CSV with columns radius_m, theta_rad, r, g, b[, std_r, std_g, std_b]
    (lines starting with # are comments).

    flat: (3,) flat reflectance the values are to be divided by; None = already divided.
    InputError names the file and line of anything malformed.
    """
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as e:
        raise InputError(f"cannot read reference {path}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise InputError(f"reference {path} is not a text CSV file") from None
    rows = [r for r in rows if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError(f"reference {path} is empty")
    header = [c.strip().lower() for c in rows[0]]
    need = ["radius_m", "theta_rad", "r", "g", "b"]
    missing = [c for c in need if c not in header]
    if missing:
        raise InputError(f"reference {path}: missing column(s) {', '.join(missing)} "
                         f"(need {', '.join(need)}[, std_r, std_g, std_b]; got {', '.join(header)[:60]!r})")
    stds = ["std_r", "std_g", "std_b"]
    has_std = all(c in header for c in stds)
    if any(c in header for c in stds) and not has_std:
        raise InputError(f"reference {path}: give all of std_r, std_g, std_b or none")
    cols = need + (stds if has_std else [])
    idx = [header.index(c) for c in cols]
    data = np.empty((len(rows) - 1, len(cols)))
    for k, row in enumerate(rows[1:]):
        try:
            data[k] = [float(row[i]) for i in idx]
        except (ValueError, IndexError):
            raise InputError(f"reference {path} line {k + 2}: expected numbers in {', '.join(cols)}") from None
    if len(data) == 0:
        raise InputError(f"reference {path} has a header but no rows")
    bad = ~np.isfinite(data).all(axis=1)
    if bad.any():
        raise InputError(f"reference {path} line {int(np.argmax(bad)) + 2}: NaN or inf")
    if (data[:, 0] <= 0).any():
        raise InputError(f"reference {path} line {int(np.argmax(data[:, 0] <= 0)) + 2}: radius_m must be > 0")
    out_of = (data[:, 1] < 0) | (data[:, 1] > math.pi + 1e-9)
    if out_of.any():
        raise InputError(f"reference {path} line {int(np.argmax(out_of)) + 2}: theta_rad must be in [0, pi]")
    if has_std and (data[:, 5:] < 0).any():
        raise InputError(f"reference {path}: std columns must be >= 0")
    radii = np.unique(data[:, 0])
    theta, values, std = [], [], []
    for r in radii:
        sel = data[data[:, 0] == r]
        sel = sel[np.argsort(sel[:, 1], kind="stable")]
        if len(sel) < 3:
            raise InputError(f"reference {path}: radius {r:g} m has {len(sel)} rows (need >= 3 theta values)")
        theta.append(sel[:, 1])
        values.append(sel[:, 2:5])
        std.append(sel[:, 5:8] if has_std else None)
    flat_t = (1.0, 1.0, 1.0) if flat is None else tuple(float(v) for v in flat)
    if not all(v > 0 and math.isfinite(v) for v in flat_t):
        raise InputError(f"flat reflectance must be > 0 (got {flat_t})")
    return Reference(tuple(map(float, radii)), tuple(theta), tuple(values), flat_t,
                     std=tuple(std) if has_std else None, source=str(path))


def reference_csv(ref: Reference) -> str:
    """``ref`` as the CSV :func:`read_reference` reads (theta at bin centres, values as stored,
    std columns when known); the header comment gives the flat reflectance to pass as --flat."""
    lines = [f"# flat_reflectance={','.join(repr(float(v)) for v in ref.flat)}; {ref.source}",
             "radius_m,theta_rad,r,g,b" + (",std_r,std_g,std_b" if ref.std is not None else "")]
    for i, r in enumerate(ref.radii_m):
        for k, t in enumerate(ref.theta[i]):
            row = [r, t, *ref.values[i][k]] + (list(ref.std[i][k]) if ref.std is not None else [])
            lines.append(",".join(repr(float(x)) for x in row))
    return "\n".join(lines) + "\n"


def _check_material(material) -> None:
    for c, (s, a) in enumerate(zip(material.sigma_s_prime_m, material.sigma_a_m)):
        if not (s >= 0 and a >= 0 and s + a > 0 and math.isfinite(s + a)):
            raise InputError(f"{material.name} {CHANNELS[c]}: need sigma_s >= 0, sigma_a >= 0, not both 0 "
                             f"(got {s * 1e-3:g}, {a * 1e-3:g} per mm)")


def default_radii(material) -> tuple[float, ...]:
    """The seed's 1, 2, 4, 8, 16 mm scaled so the smallest sphere is >= 2 transport lengths.

    Thinner spheres pass light straight through (the fit then reports garbage: skin1 at 1 mm,
    chicken); the scale is max(1 mm, max over channels of 2 / sigma_t').
    """
    _check_material(material)
    base = max(1e-3, max(2.0 / (s + a) for s, a in zip(material.sigma_s_prime_m, material.sigma_a_m)))
    return tuple(base * f for f in RADII_FACTORS)


def simulate_reference(material, radii_m=None, photons: int = 1_000_000, seed: int = 1, *,
                       flat_photons: int | None = None, workers: int = 1, cache: bool = True,
                       progress=None) -> Reference:
    """Reference exitance of ``material`` (a ``materials.Material``) from the simulator.

    Reduced form: sigma_s = sigma_s', g = 0 (Jensen's table gives only sigma_s'), the
    material's eta.  radii_m: None = :func:`default_radii`.  flat_photons: photons for the
    half-space Rd (default ``photons`` / 4, at least 100 000: Rd's standard error is then
    <= 0.1 %, while each half-space photon costs ~10x a sphere photon -- its long walks).
    progress: a Progress over 3 x len(radii) + 3 steps (the spheres, then the three Rd runs).
    """
    from cdrf_bake.physics import scatter

    _check_material(material)
    radii = tuple(default_radii(material) if radii_m is None else radii_m)
    if not radii or any(not (r > 0 and math.isfinite(r)) for r in radii):
        raise InputError(f"radii must be > 0 (got {radii})")
    flat_photons = flat_photons or max(100_000, photons // 4)
    specs = [scatter.SphereSpec(r, material.sigma_s_prime_m[c], material.sigma_a_m[c], material.g, material.eta)
             for c in range(3) for r in radii]
    labels = [f"{CHANNELS[c]} r = {r * 1e3:.3g} mm" for c in range(3) for r in radii]
    done = (lambda i: progress.step(f"{labels[i]} done")) if progress else None
    tallies = scatter.simulate_spheres(specs, photons, seed, workers=workers, cache=cache, on_done=done)
    flats = []
    for c in range(3):
        flats.append(scatter.flat_reflectance(material.sigma_s_prime_m[c], material.sigma_a_m[c], material.g,
                                              material.eta, flat_photons, seed, workers=workers, cache=cache))
        if progress is not None:
            progress.step(f"{CHANNELS[c]} flat reflectance done")
    if progress is not None:
        progress.note("fitting")
    nr = len(radii)
    by_r = [[tallies[c * nr + i] for c in range(3)] for i in range(nr)]
    values = tuple(np.stack([t.exitance for t in row], axis=1) for row in by_r)
    std = tuple(np.stack([t.exitance_se for t in row], axis=1) for row in by_r)
    edges = tuple(row[0].edges for row in by_r)
    theta = tuple(row[0].theta for row in by_r)
    extra = {
        "photons": int(photons), "seed": int(seed), "flat_photons": int(flat_photons),
        "flat_reflectance_se": [f.reflectance_se for f in flats],
        "ballistic_fraction": [[float(np.sum(t.ballistic * np.diff(-np.cos(t.edges))) * 2) for t in row] for row in by_r],
        "exited": [[t.exited for t in row] for row in by_r],
        "seconds": float(sum(t.seconds for t in tallies) + sum(f.seconds for f in flats)),
        "cached": all(t.cached for t in tallies) and all(f.cached for f in flats),
        "collisions_per_photon": [[t.collisions for t in row] for row in by_r],
    }
    return Reference(radii, theta, values, tuple(f.reflectance for f in flats), edges=edges, std=std,
                     source=f"simulated {material.name}", extra=extra)


# --------------------------------------------------------------------------- models

def _samples(ref: Reference, i: int):
    """(theta points (N, K), weights (N, K)) for radius i: bin averages or the points."""
    if ref.edges is None:
        t = ref.theta[i][:, None]
        return t, np.ones_like(t)
    e = ref.edges[i]
    u = (np.arange(_NSUB) + 0.5) / _NSUB
    t = e[:-1, None] + np.diff(e)[:, None] * u[None, :]
    w = np.sin(t)
    return t, w / w.sum(axis=1, keepdims=True)


def _model_fn(kind: str, domain: str):
    """model(theta, r, params) -> f for one channel; params in metres (and a weight)."""
    if kind == "lambert":
        return lambda t, r, p: reflectance(t, 0.0)
    if kind in ("cdrf", "circle"):
        dom = "circle" if kind == "circle" else domain
        return lambda t, r, p: reflectance(t, p[0] / r, dom)
    f = _Recent(domain)
    return lambda t, r, p: p[2] * f(t, p[0] / r) + (1 - p[2]) * f(t, p[1] / r)


class _Recent:
    """``reflectance(t, sigma, domain)`` remembering its last ``size`` results.

    The two-Gaussian fit's finite-difference Jacobian moves one parameter at a time, so half of its
    reflectance calls repeat one made just before (the other width, at the same theta): those are
    looked up, not recomputed.  The same inputs give the same array, so the fit is unchanged.
    ``t`` is keyed by identity (the fit's sample arrays live as long as the fit).
    """

    def __init__(self, domain: str, size: int = 64):
        self.domain, self.size, self.values = domain, size, {}

    def __call__(self, t, sigma):
        key = (id(t), float(sigma))
        hit = self.values.get(key)
        if hit is not None and hit[0] is t:
            return hit[1]
        f = reflectance(t, sigma, self.domain)
        if len(self.values) >= self.size:
            del self.values[next(iter(self.values))]  # the oldest
        self.values[key] = (t, f)
        return f


@dataclass
class ModelFit:
    """One model fitted to one channel.  params: metres (two_gaussian: sigma1, sigma2, w)."""

    kind: str
    params: tuple[float, ...]
    rms: float
    rms_per_radius: tuple[float, ...]
    rms_dark: tuple[float, ...]
    dark_ratio: tuple[float, ...]       # model / data of the exitance over theta > 120 deg
    scale: tuple[float, ...]            # a_r / Rd per radius (1 for flat; the albedo factor of a profile)
    rms_lit: float = 0.0                # RMS over theta < 90 deg (the lit side)
    extra: dict = field(default_factory=dict)  # a profile model's terms (fit_profile)

    def as_dict(self) -> dict:
        """JSON-ready; a figure without data (no light beyond 120 degrees) is None, not NaN."""
        def clean(v):
            return [None if not math.isfinite(x) else x for x in v]
        return {"params_m" if self.kind != "two_gaussian" else "params": list(self.params), "rms": self.rms,
                "rms_per_radius": list(self.rms_per_radius), "rms_dark": clean(self.rms_dark),
                "dark_model_over_data": clean(self.dark_ratio), "scale_over_flat": list(self.scale),
                "rms_lit": self.rms_lit} | self.extra


class _Channel:
    """The fitting problem for one channel: data, ring samples, normalization."""

    def __init__(self, ref: Reference, c: int, normalize: str):
        self.ref, self.c, self.norm = ref, c, normalize
        self.rd = float(ref.flat[c])
        self.data = [v[:, c] for v in ref.values]
        self.samples = [_samples(ref, i) for i in range(len(ref.radii_m))]
        self.area = [np.diff(-np.cos(e)) if ref.edges is not None else np.sin(np.maximum(t, 1e-9)) * np.abs(np.gradient(t))
                     for e, t in zip(ref.edges or ref.theta, ref.theta)]
        self.dark = [t > DARK_THETA for t in ref.theta]
        self.front = [t < THETA0_MAX for t in ref.theta]
        for i, f in enumerate(self.front):
            if normalize == "theta0" and not f.any():
                raise InputError(f"--normalize theta0 needs data below 6 degrees (radius {ref.radii_m[i]:g} m has none)")

    def models(self, fn, p):
        out = []
        for r, (t, w) in zip(self.ref.radii_m, self.samples):
            out.append((fn(t, r, p) * w).sum(axis=1))
        return out

    def scales(self, mods, weights=None):
        out = []
        for m, d, f, wt in zip(mods, self.data, self.front, weights or [None] * len(mods)):
            if self.norm == "flat":
                out.append(self.rd)
            elif self.norm == "free":
                ww = 1.0 if wt is None else wt**2
                den = float(np.sum(ww * m * m))
                out.append(float(np.sum(ww * m * d)) / den if den > 0 else self.rd)
            else:
                den = float(m[f].mean())
                out.append(float(d[f].mean()) / den if den > 0 else self.rd)
        return out

    def residuals(self, fn, p, weights=None):
        mods = self.models(fn, p)
        a = self.scales(mods, weights)
        return [(d - s * m) / self.rd for d, s, m in zip(self.data, a, mods)], a, mods


def _fit_single(ch: _Channel, fn, r_min: float) -> tuple[float]:
    from scipy.optimize import minimize_scalar

    def cost(s):
        return float(sum(np.sum(r**2) for r in ch.residuals(fn, (s,))[0]))

    best_x, best_f = 0.0, cost(0.0)
    for lo, hi in ((0.02, 1.0), (1.0, 5.0), (5.0, 50.0)):
        res = minimize_scalar(cost, bounds=(lo * r_min, hi * r_min), method="bounded",
                              options={"xatol": 1e-7 * r_min})
        if res.fun < best_f:
            best_x, best_f = float(res.x), float(res.fun)
    return (best_x,)


def _fit_two(ch: _Channel, fn, r_min: float) -> tuple[float, float, float]:
    from scipy.optimize import least_squares

    weights = [1.0 / (np.abs(d) + 0.01 * ch.rd) for d in ch.data]

    def res(q):
        p = (q[0] * r_min, q[1] * r_min, q[2])
        r, _, _ = ch.residuals(fn, p, weights)
        return np.concatenate([x * w * ch.rd for x, w in zip(r, weights)])

    best = None
    for x0 in ((0.5, 5.0, 0.5), (1.0, 10.0, 0.7), (0.2, 3.0, 0.3), (2.0, 20.0, 0.8)):
        r = least_squares(res, x0, bounds=([0.01, 0.01, 0.0], [100.0, 100.0, 1.0]), xtol=1e-10, ftol=1e-12)
        if best is None or r.cost < best.cost:
            best = r
    s1, s2, w = best.x[0] * r_min, best.x[1] * r_min, float(best.x[2])
    if s1 > s2:  # report the short lobe first
        s1, s2, w = s2, s1, 1.0 - w
    return (float(s1), float(s2), w)


def _fit_model(ch: _Channel, kind: str, domain: str) -> ModelFit:
    fn = _model_fn(kind, domain)
    r_min = min(ch.ref.radii_m)
    if kind == "lambert":
        p: tuple = (0.0,)
    elif kind == "two_gaussian":
        p = _fit_two(ch, fn, r_min)
    else:
        p = _fit_single(ch, fn, r_min)
    res, a, mods = ch.residuals(fn, p)
    return figures(ch, kind, p, [s * m for s, m in zip(a, mods)], a)


def figures(ch: _Channel, kind: str, params, fitted: list[np.ndarray], scale, extra: dict | None = None) -> ModelFit:
    """The ModelFit of ``fitted`` (per radius, the model's exitance in the data's units) against ch's data:
    RMS overall and per radius, on the dark side, the dark side's model / data, and ``scale`` (per radius,
    the brightness the model applies, in data units: Rd for the flat normalization)."""
    res = [(d - m) / ch.rd for d, m in zip(ch.data, fitted)]
    dark_ratio = []
    for d, m, dk, area in zip(ch.data, fitted, ch.dark, ch.area):
        den = float(np.sum(d[dk] * area[dk]))
        dark_ratio.append(float(np.sum(m[dk] * area[dk]) / den) if den > 0 else float("nan"))
    rms_dark = [float(np.sqrt(np.mean(r[dk] ** 2))) if dk.any() else float("nan") for r, dk in zip(res, ch.dark)]
    lit = np.concatenate([r[t < 0.5 * math.pi] for r, t in zip(res, ch.ref.theta)])
    return ModelFit(kind, tuple(float(x) for x in params), float(np.sqrt(np.mean(np.concatenate(res) ** 2))),
                    tuple(float(np.sqrt(np.mean(r**2))) for r in res), tuple(rms_dark), tuple(dark_ratio),
                    tuple(float(s / ch.rd) for s in scale), float(np.sqrt(np.mean(lit**2))) if lit.size else 0.0,
                    dict(extra or {}))


# --------------------------------------------------------------------------- the fit

@dataclass
class FitResult:
    """sigma0 per channel (metres) and every model's figures; see :func:`fit`."""

    normalize: str
    domain: str
    radii_m: tuple[float, ...]
    flat: tuple[float, float, float]
    fits: list[dict]             # per channel: model kind -> ModelFit
    free: list[ModelFit]         # per channel: the cdrf model with a free scale (diagnostic)
    warnings: list[str]
    reference: Reference
    profiles: dict = field(default_factory=dict)   # model kind -> material model (Profile) the bake can use
    best: str | None = None                        # the kind the fit recommends (fit_profile.choose)
    noise: tuple[float, ...] = ()                  # per channel, the data's RMS standard error / Rd
    dark_counts: list = field(default_factory=list)  # per channel and radius: is the dark side above 1 % of peak

    @property
    def sigma0_m(self) -> tuple[float, float, float]:
        return tuple(f["cdrf"].params[0] for f in self.fits)

    @property
    def rms(self) -> tuple[float, float, float]:
        return tuple(f["cdrf"].rms for f in self.fits)

    def as_dict(self) -> dict:
        return {
            "sigma0_m": list(self.sigma0_m), "rms": list(self.rms),
            "rms_per_radius": [list(f["cdrf"].rms_per_radius) for f in self.fits],
            "normalize": self.normalize, "domain": self.domain, "radii_m": list(self.radii_m),
            "flat_reflectance": list(self.flat),
            "models": {k: [f[k].as_dict() for f in self.fits] for k in self.fits[0]},
            "free_scale": [m.as_dict() for m in self.free],
            "warnings": list(self.warnings), "reference": self.reference.source,
            "reference_info": self.reference.extra,
        } | ({"profiles": {k: p.to_dict() for k, p in self.profiles.items()}, "best": self.best}
             if self.profiles else {}) | ({"noise_rms": list(self.noise)} if self.noise else {}) \
            | ({"dark_counts": self.dark_counts} if self.dark_counts else {})


def fit(ref: Reference, normalize: str = "flat", domain: str = "line", models=MODELS) -> FitResult:
    """Least-RMS sigma0 per channel over every radius of ``ref``, plus the comparison models.

    normalize: flat | free | theta0 (module docstring).  domain: the CDRF's (``cdrf`` and the
    two-Gaussian profile); ``circle`` is the model of that name.  models: which of MODELS to fit, ``cdrf``
    among them (sigma0_m and the diagnostics are its).
    """
    unknown = [k for k in models if k not in MODELS]
    if unknown or "cdrf" not in models:
        raise InputError(f"fit models must be among {', '.join(MODELS)} and include cdrf (got {', '.join(models)})")
    if normalize not in NORMALIZATIONS:
        raise InputError(f"--normalize must be one of {', '.join(NORMALIZATIONS)} (got {normalize!r})")
    if domain not in ("line", "circle"):
        raise InputError(f"--domain must be line or circle (got {domain!r})")
    fits, free = [], []
    for c in range(3):
        ch = _Channel(ref, c, normalize)
        fits.append({k: _fit_model(ch, k, domain) for k in models})
        free.append(_fit_model(_Channel(ref, c, "free"), "cdrf", domain))
    return FitResult(normalize, domain, tuple(ref.radii_m), tuple(ref.flat), fits, free,
                     _diagnose(ref, fits, free, normalize), ref)


def _diagnose(ref: Reference, fits, free, normalize) -> list[str]:
    out = []
    for c in range(3):
        rms = fits[c]["cdrf"].rms
        if rms > 0.1:
            out.append(f"{CHANNELS[c]}: a single Gaussian does not fit (RMS {rms:.3g} of the flat reflectance); "
                       f"sigma0 {fits[c]['cdrf'].params[0] * 1e3:.3g} mm is a poor description of this material")
        bright = free[c].scale
        worst = max(bright, key=lambda s: abs(s - 1))
        if normalize == "flat" and abs(worst - 1) > BRIGHTNESS_WARN:
            out.append(f"{CHANNELS[c]}: curved surfaces are up to {abs(worst - 1) * 100:.0f} % "
                       f"{'brighter' if worst > 1 else 'darker'} than the flat surface; no single sigma0 "
                       f"represents that (free-scale sigma0 {free[c].params[0] * 1e3:.3g} mm)")
    return [warning("W180", w) for w in out]


def synthetic_reference(sigma0_m, radii_m, flat=(0.85, 0.85, 0.85), bins: int = 90, noise=None,
                        seed: int = 0, domain: str = "line") -> Reference:
    """Model data ``Rd * f(theta, sigma0 / r)`` ring-averaged over ``bins`` bins; optional
    Gaussian noise of standard deviation ``noise`` (scalar, or (R, bins, 3) array).
    For tests and for checking a fit set-up."""
    edges = np.linspace(0.0, math.pi, bins + 1)
    s0 = np.broadcast_to(np.asarray(sigma0_m, dtype=float), (3,))
    rng = np.random.default_rng(seed)
    values, std = [], []
    tmp = Reference(tuple(radii_m), tuple(0.5 * (edges[:-1] + edges[1:]) for _ in radii_m),
                    tuple(np.zeros((bins, 3)) for _ in radii_m), tuple(flat), edges=tuple(edges for _ in radii_m))
    for i, r in enumerate(radii_m):
        t, w = _samples(tmp, i)
        v = np.stack([flat[c] * (reflectance(t, s0[c] / r, domain) * w).sum(axis=1) for c in range(3)], axis=1)
        if noise is not None:
            sd = np.broadcast_to(np.asarray(noise, dtype=float)[i] if np.ndim(noise) == 3 else noise, v.shape)
            v = v + rng.normal(size=v.shape) * sd
            std.append(np.array(sd))
        values.append(v)
    return Reference(tmp.radii_m, tmp.theta, tuple(values), tuple(flat), edges=tmp.edges,
                     std=tuple(std) if noise is not None else None, source="synthetic")

"""Burley's normalized diffusion as a CDRF material model (``--burley R,G,B``).

Christensen and Burley, "Approximate Reflectance Profiles for Efficient Subsurface Scattering"
(Pixar technical memo 15-04, 2015): the diffuse reflectance profile per colour channel, radial
distance r on the surface, shape distance d (metres), s = 1/d::

    R(r) = s (exp(-s r) + exp(-s r / 3)) / (8 pi r),        int R dA = 1

Unity HDRP's diffusion profiles and Unreal's Burley subsurface profiles are this R; only the way
each engine derives d from its asset fields differs (:func:`unity_profiles`, :func:`unreal_profile`).

**Marginal.**  Our CDRF blurs the clamped cosine along one arc by a 1-D kernel; for a 2-D radial
profile that kernel is the profile integrated across the line (the marginal), as for the Gaussians
of :class:`cdrf_bake.model.cdrf.Profile`, whose sigma is the marginal's standard deviation.  With
int exp(-a sqrt(x^2+y^2)) / sqrt(x^2+y^2) dy = 2 K0(a |x|)::

    M(x) = (K0(|x| / d) + K0(|x| / (3 d))) / (4 pi d),      int M dx = 1,  var M = 7 d^2

**Pre-integration.**  The CDRF at curvature kappa blurs in angle by M with arc length x = angle /
kappa: f(theta, kappa) = int lobe(t) M((theta - t) / kappa) / kappa dt, over the real line
("line") or wrapped around the circle ("circle"), the same two domains as the Gaussian CDRF.
(Penner's pre-integrated skin instead integrates R itself around a ring of radius 1/kappa; for a
Gaussian the two differ only by chord against arc, but Burley's R ~ 1/r is not integrable along a
line, so that ring integral has no limit: docs/model.md has the numbers.)

**Evaluation.**  K0(|x|) = int_0^inf exp(-t - x^2 / (4 t)) dt / (2 t) makes the normalized K0
kernel of scale c a Gaussian scale mixture: sigma = c sqrt(2 t), t ~ Gamma(1/2).  So f is an
average of Gaussian CDRFs (cdrf.reflectance, closed form) over sigma, and the mixing density of
sigma is smooth in log sigma and bounded in the strip |Im log sigma| < pi/4, where f is analytic
too: the trapezoid rule on a uniform log-sigma grid converges geometrically (step H_LOG_SIGMA,
measured 3e-11 against a grid 2.5x finer, 2e-11 (line) and 5e-11 (circle) against quadrature of R,
docs/model.md).  The grid is shared by every curvature and channel: one Gaussian CDRF per (theta, grid
sigma), then a matrix product with the per-curvature weights.  The log singularity of K0 at 0 and its long tail never appear: the
integrand is f(sigma) - f(0), which vanishes like sigma at sigma -> 0, and the mixing density
decays like exp(-sigma^2 / (2 c^2)).  Scattered points (theta and kappa all different, too many for one
product) share nothing: there the line domain integrates the K0 kernel directly by tanh-sinh quadrature on
each side of its log singularity (:func:`_line_direct`, agreeing to 3e-11), the circle the mixture.

Conventions: lengths in metres, curvature in 1/m (|kappa| is used), theta in radians.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import DOMAINS, reflectance as gaussian_reflectance

H_LOG_SIGMA = 0.2    # trapezoid step in ln(sigma); max error against h = 0.08: 3e-11 (0.2), 5e-9 (0.25), 1e-5 (0.4)
SIGMA_FLOOR = 1e-10  # radians: below it f(sigma) - f(0) < 4e-11, so the grid starts here
T_MAX = 50.0         # Gamma(1/2) tail beyond t = 50 holds erfc(sqrt 50) ~ 2e-23 of the mass
# sigma0 / d: the mean width E[sigma] of the Gaussians the kernel is a mixture of (module docstring),
# 1/4 c sqrt(2/pi) + 3/4 (3c) sqrt(2/pi) at c = d, the same weight-averaged width as cdrf.Profile.sigma0_m
SIGMA0_PER_D = 2.5 * math.sqrt(2.0 / math.pi)
# the marginal as six Gaussians (sigma / d, weight): least squares on f(theta, b) over b = |kappa| d <= 3, max error
# 2.4e-4 there and 1.0e-3 up to b = 10 (python scripts/burley_compare.py mixture).  Not the table, which is exact:
# the form its ambient light takes (cdrf_bake.model.ambient_profile), K calls of the one-Gaussian ambient
GAUSSIANS_PER_D = ((0.0682843283564632, 0.060434423634349164), (0.28773589588958814, 0.11955651331891408),
                   (0.7235905298517928, 0.20716999876085643), (1.580526154256543, 0.2759798791922204),
                   (3.3073400676700953, 0.25295769076053337), (6.342601111911504, 0.08390149433312658))
_MAX_PAIRS = 1 << 22  # (unique theta) x (unique b) products computed as one matrix
_CHUNK = 4096         # scattered points evaluated together


def marginal(x, d) -> np.ndarray:
    """The 1-D kernel M(x) in 1/m: R integrated across the line at distance |x| (metres), d > 0."""
    from scipy.special import k0

    a = np.abs(np.asarray(x, dtype=float)) / np.asarray(d, dtype=float)
    with np.errstate(divide="ignore"):
        return (k0(a) + k0(a / 3.0)) / (4.0 * np.pi * np.asarray(d, dtype=float))


def _sigma_grid(b_max: float, lo: float = SIGMA_FLOOR) -> np.ndarray:
    """Log-uniform sigma nodes exp(j H) from ``lo`` up past every component of scale <= 3 b_max (fixed
    origin: the same nodes whatever the input, so the same kappa gives the same bits)."""
    hi = 3.0 * b_max * math.sqrt(2.0 * T_MAX)
    if hi <= lo:
        return np.empty(0)
    j = np.arange(math.floor(math.log(lo) / H_LOG_SIGMA), math.ceil(math.log(hi) / H_LOG_SIGMA) + 1)
    return np.exp(j * H_LOG_SIGMA)


def _sigma_low(b_min: float) -> float:
    """Lowest node a set of points with b >= b_min needs: below sigma_lo the mixture (density ~ 0.8 sigma / c
    per unit ln sigma) times |f(sigma) - f(0)| <= 0.4 sigma leaves at most 0.08 sigma_lo^2 / b_min = 1.6e-11."""
    return max(SIGMA_FLOOR, b_min * min(1e-3, math.sqrt(2e-10 / b_min)))


def _weights(b: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(len(b), len(sigma)) trapezoid weights of the mixture 1/4 K0(b) + 3/4 K0(3b) at the nodes.

    Density of ln(sigma) for the K0 kernel of scale c: 2 sqrt(t) exp(-t) / sqrt(pi), t = sigma^2 / (2 c^2).
    """
    out = np.zeros((b.size, sigma.size))
    for frac, scale in ((0.25, 1.0), (0.75, 3.0)):
        c = (b * scale)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(c > 0, sigma[None, :] ** 2 / (2.0 * np.where(c > 0, c, 1.0) ** 2), np.inf)
            dens = np.where(np.isfinite(t), 2.0 * np.sqrt(np.minimum(t, 1e300)) * np.exp(-np.minimum(t, 1e300)), 0.0)
        out += frac * dens / math.sqrt(math.pi)
    return out * H_LOG_SIGMA


def reflectance_scaled(theta, b, domain: str = "line") -> np.ndarray:
    """f(theta) for the Burley marginal blur with b = |kappa| d (radians per d), broadcasting.

    theta: radians; b >= 0 (0: the clamped cosine exactly).  Returns float64 of the broadcast shape.
    """
    if domain not in DOMAINS:
        raise InputError(f"domain must be one of {', '.join(DOMAINS)} (got {domain!r})")
    theta = np.asarray(theta, dtype=float)
    b = np.abs(np.asarray(b, dtype=float))
    if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(b))):
        raise InputError("theta and kappa * d must be finite")
    shape = np.broadcast(theta, b).shape
    th, bb = (a.ravel() for a in np.broadcast_arrays(theta, b))
    tu, ti = np.unique(th, return_inverse=True)
    bu, bi = np.unique(bb, return_inverse=True)
    if tu.size * bu.size <= max(_MAX_PAIRS, 4 * th.size):
        out = _on_grid(tu, bu, domain)[ti, bi]
    else:
        out = _scattered(th, bb, domain)
    return np.maximum(out, 0.0).reshape(shape)


def _on_grid(tu: np.ndarray, bu: np.ndarray, domain: str) -> np.ndarray:
    """(len(tu), len(bu)) f on the product of the values: one Gaussian CDRF per (theta, node), one matrix product."""
    f0 = gaussian_reflectance(tu, 0.0, domain)
    sigma = _sigma_grid(float(bu.max()) if bu.size else 0.0)
    if sigma.size == 0:
        return np.repeat(f0[:, None], bu.size, axis=1)
    df = gaussian_reflectance(tu[:, None], sigma[None, :], domain) - f0[:, None]   # (nt, ns)
    return f0[:, None] + df @ _weights(bu, sigma).T


def _scattered(th: np.ndarray, bb: np.ndarray, domain: str) -> np.ndarray:
    """f at points whose theta and b are all different.  Line domain: the kernel integrated directly
    (:func:`_line_direct`, 19 us a point); circle: the mixture, sorted by b, in chunks whose nodes span
    only what their b need (about 95 Gaussian CDRFs a point instead of the grid's 180)."""
    out = gaussian_reflectance(th, 0.0, domain)
    order = np.argsort(bb, kind="stable")
    order = order[bb[order] > 0]
    for s in range(0, order.size, _CHUNK):
        idx = order[s:s + _CHUNK]
        b = bb[idx]
        if domain == "line":
            out[idx] = _line_direct(th[idx], b)
            continue
        sigma = _sigma_grid(float(b[-1]), _sigma_low(float(b[0])))
        if sigma.size:
            df = gaussian_reflectance(th[idx, None], sigma[None, :], domain) - out[idx, None]
            out[idx] += np.einsum("ij,ij->i", df, _weights(b, sigma))
    return out


def _tanh_sinh(n: int, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tanh-sinh rule on [-1, 1]: each node's distance from the left and the right end (without the
    cancellation of 1 -+ x) and its weight."""
    k = np.arange(-n, n + 1) * h
    u = 0.5 * np.pi * np.sinh(k)
    edge = 1.0 / (np.exp(np.abs(u)) * np.cosh(u))   # 1 - |x|
    x = np.tanh(u)
    return np.where(k < 0, edge, 1.0 + x), np.where(k > 0, edge, 1.0 - x), 0.5 * np.pi * np.cosh(k) / np.cosh(u) ** 2 * h


_TS_LEFT, _TS_RIGHT, _TS_WEIGHT = _tanh_sinh(30, 0.1)  # 61 nodes: 3e-11 against the mixture (docs/model.md)
_KERNEL_REACH = 120.0  # |u| / b beyond which K0(|u| / 3b) < 1e-17: the kernel is cut there


def _line_direct(theta: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Line-domain f = int_{-pi/2}^{pi/2} cos t M_b(theta - t) dt, M_b the marginal in angle (d = 1, kappa = b),
    by tanh-sinh quadrature on each side of the kernel's log singularity at t = theta (the endpoints, where
    the rule's nodes cluster), the kernel cut at |u| = 120 b.  b > 0."""
    from scipy.special import k0

    theta = np.abs(theta)
    hp = 0.5 * np.pi
    bb = b[:, None]
    out = np.zeros(theta.shape)
    for sign in (1.0, -1.0):  # u = theta - t = sign * v, v >= 0
        v0 = np.maximum(0.0, theta - hp) if sign > 0 else np.zeros_like(theta)
        v1 = np.minimum(theta + hp if sign > 0 else np.maximum(0.0, hp - theta), _KERNEL_REACH * b)
        half = 0.5 * np.maximum(v1 - v0, 0.0)
        near_left = _TS_LEFT <= _TS_RIGHT
        v = np.where(near_left, v0[:, None] + half[:, None] * _TS_LEFT, v1[:, None] - half[:, None] * _TS_RIGHT)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.cos(theta[:, None] - sign * v) * (k0(v / bb) + k0(v / (3.0 * bb))) / (4.0 * np.pi * bb)
        g = np.where(v > 0, g, 0.0)
        out += half * (g @ _TS_WEIGHT)
    return out


@dataclass(frozen=True)
class BurleyProfile:
    """Burley's normalized diffusion per RGB channel, as a CDRF material model.

    d_m: (3,) shape distance d per channel, metres (d = 0: no blur, Lambert).
    name, source: description and where the numbers came from (an engine asset, a command line).
    """

    name: str
    d_m: tuple[float, float, float]
    source: str = ""

    def __post_init__(self) -> None:
        d = np.asarray(self.d_m, dtype=float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.any(d < 0):
            raise InputError(f"Burley profile {self.name}: d must be 3 finite lengths >= 0 (got {self.d_m})")
        object.__setattr__(self, "d_m", tuple(float(v) for v in d))

    @property
    def is_single(self) -> bool:
        """Never one Gaussian: a material table serves it."""
        return False

    @property
    def sigma0_m(self) -> tuple[float, float, float]:
        """Per channel the weight-averaged width of the Gaussians the kernel mixes, 5 d / sqrt(2 pi) = 1.995 d,
        metres: cdrf.Profile.sigma0_m's definition, and the length the bake measures curvature at.  (The best
        single Gaussian for a skin table is 1.6 d to 2.1 d; the marginal's standard deviation, sqrt(7) d, is
        inflated by the exp(-r / 3d) tail.)"""
        return tuple(SIGMA0_PER_D * v for v in self.d_m)

    def reflectance(self, theta, kappa, domain: str = "line") -> np.ndarray:
        """(..., 3) RGB reflectance at angle theta (radians) and curvature kappa (1/m), float64."""
        theta = np.asarray(theta, dtype=float)[..., None]
        kappa = np.abs(np.asarray(kappa, dtype=float))[..., None]
        return reflectance_scaled(theta, kappa * np.asarray(self.d_m), domain)

    def reflectance_channel(self, theta, kappa, c: int, domain: str = "line") -> np.ndarray:
        """Channel c of :meth:`reflectance` alone (the kernel at |kappa| d_c), a third of its cost: the same bits at
        scattered points, within 1e-13 on a grid (whose nodes follow the largest b asked for)."""
        return reflectance_scaled(np.asarray(theta, dtype=float), np.abs(np.asarray(kappa, dtype=float)) * self.d_m[c],
                                  domain)

    def gaussians(self) -> tuple[np.ndarray, np.ndarray]:
        """(sigmas (6, 3) metres, weights (6, 3)): GAUSSIANS_PER_D at each channel's d, the six-Gaussian form of
        the profile its ambient light is shaded with (cdrf_bake.model.ambient_profile.mixture)."""
        c = np.asarray(GAUSSIANS_PER_D, dtype=float)
        return c[:, :1] * np.asarray(self.d_m)[None, :], np.repeat(c[:, 1:], 3, axis=1)

    def kernel(self, x) -> np.ndarray:
        """(..., 3) marginal kernel M(x) per channel, 1/m, at distance x (metres); d = 0 channels: nan."""
        x = np.asarray(x, dtype=float)[..., None]
        d = np.asarray(self.d_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d > 0, marginal(x, np.where(d > 0, d, 1.0)), np.nan)

    def to_dict(self) -> dict:
        """JSON-ready (manifest, FIT.json, LUT header)."""
        return {"name": self.name, "kind": "burley", "d_m": list(self.d_m), "source": self.source}

    @classmethod
    def from_dict(cls, d: dict, where: str = "profile") -> "BurleyProfile":
        """Inverse of :meth:`to_dict`; InputError naming ``where`` for anything malformed."""
        try:
            if d.get("kind", "burley") != "burley":
                raise ValueError(f"kind is {d.get('kind')!r}")
            return cls(str(d.get("name", "burley")), tuple(float(x) for x in d["d_m"]), str(d.get("source", "")))
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise InputError(f"{where}: not a Burley profile (need kind burley and 3 lengths d_m; {e})") from None


# --- the engines' parameters -----------------------------------------------------------------

# Unity HDRP (Unity-Technologies/Graphics, Runtime/Material/DiffusionProfile/DiffusionProfileSettings.cs,
# DiffusionProfile.UpdateKernel): sd = scatteringDistanceMultiplier * scatteringDistance.rgb, S = min(2^24, 1/sd),
# d = 1/S; SubsurfaceScattering.compute works in millimetres (mmPerUnit = 1000 * worldScale), so d is in
# real millimetres whatever worldScale (metres per Unity unit) is.
_HDRP_MAX_S = 16777216.0
# Christensen & Burley 2015, the light-perpendicular fit (their method 1: L the volume mean free path):
# s(A) = 1.85 - A + 7 |A - 0.8|^3, d = L / s(A).


def perpendicular_scaling(albedo) -> np.ndarray:
    """Christensen-Burley's s(A) for a volume mean free path L (d = L / s), per channel."""
    a = np.asarray(albedo, dtype=float)
    return 1.85 - a + 7.0 * np.abs(a - 0.8) ** 3


def hdrp_d_mm(colour, multiplier: float = 1.0) -> tuple[float, float, float]:
    """The d per channel (millimetres) HDRP's UpdateKernel derives from the asset's scatteringDistance
    colour (r, g, b) and scatteringDistanceMultiplier (absent before asset version 2: 1)."""
    sd = float(multiplier) * np.asarray(colour, dtype=float)[:3]
    with np.errstate(divide="ignore"):
        s = np.minimum(_HDRP_MAX_S, 1.0 / sd)
    return tuple(float(v) for v in 1.0 / s)


def unreal_profile(surface_albedo, mfp_color, mfp_distance_cm: float, name: str = "unreal",
                   source: str = "") -> BurleyProfile:
    """A Burley profile from Unreal SubsurfaceProfile fields: SurfaceAlbedo (r, g, b), MeanFreePathColor
    (r, g, b) and MeanFreePathDistance (cm): L = colour * distance, d = L / s(A) (Christensen-Burley)."""
    a = np.asarray(surface_albedo, dtype=float)[:3]
    col = np.asarray(mfp_color, dtype=float)[:3]
    if a.shape != (3,) or col.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(col))) \
            or np.any(a < 0) or np.any(a > 1) or np.any(col < 0) \
            or not (math.isfinite(mfp_distance_cm) and mfp_distance_cm >= 0):
        raise InputError("Unreal profile: SurfaceAlbedo must be 3 values in [0, 1], MeanFreePathColor 3 values >= 0 "
                         f"and MeanFreePathDistance a length >= 0 in cm (got {a}, {col}, {mfp_distance_cm})")
    d_m = col * mfp_distance_cm * 1e-2 / perpendicular_scaling(a)
    rgb = lambda v: "(" + ", ".join(f"{float(x):g}" for x in v) + ")"  # noqa: E731
    return BurleyProfile(name, tuple(d_m), source or f"Unreal SubsurfaceProfile: SurfaceAlbedo {rgb(a)}, "
                         f"MeanFreePathColor {rgb(col)}, MeanFreePathDistance {mfp_distance_cm:g} cm; "
                         "d = L / (1.85 - A + 7|A - 0.8|^3)")


_FLOW = re.compile(r"^\{(.*)\}$")


def _scalar(text: str):
    """A Unity YAML value: a flow map {r: 1, g: 2} as a dict of floats, a number as a float, else the string."""
    text = text.strip()
    m = _FLOW.match(text)
    if m:
        out = {}
        for part in m.group(1).split(","):
            k, _, v = part.partition(":")
            try:
                out[k.strip()] = float(v)
            except ValueError:
                out[k.strip()] = v.strip()
        return out
    try:
        return float(text)
    except ValueError:
        return text


def _unity_blocks(text: str) -> list[tuple[str, dict]]:
    """(name, fields) of every diffusion profile in a Unity .asset: each document's ``profile:`` block
    (HDRP 2019.1 on: one profile per asset, named by m_Name) and each item of a ``profiles:`` list (the
    older DiffusionProfileList: items named by their ``name``)."""
    found: list[tuple[str, dict]] = []
    for doc in re.split(r"^--- .*$", text, flags=re.M)[1:]:
        lines = [ln for ln in doc.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        m_name = next((ln.split(":", 1)[1].strip() for ln in lines if ln.strip().startswith("m_Name:")), "")
        i = 0
        while i < len(lines):
            ln = lines[i]
            key = ln.strip()
            ind = len(ln) - len(ln.lstrip())
            if key in ("profile:", "profiles:"):
                block, j = [], i + 1
                while j < len(lines) and (len(lines[j]) - len(lines[j].lstrip()) > ind
                                          or lines[j].lstrip().startswith("- ")
                                          and len(lines[j]) - len(lines[j].lstrip()) == ind):
                    block.append(lines[j])
                    j += 1
                items = [[]] if key == "profile:" else []
                for b in block:
                    s = b.strip()
                    if key == "profiles:" and s.startswith("- "):
                        items.append([])
                        s = s[2:]
                    if items:
                        items[-1].append(s)
                for item in items:
                    fields = {}
                    for s in item:
                        k, sep, v = s.partition(":")
                        if sep:
                            fields[k.strip()] = _scalar(v)
                    found.append((str(fields.get("name", m_name)) if key == "profiles:" else m_name, fields))
                i = j
            else:
                i += 1
    return found


def unity_profiles(text: str, where: str = "Unity asset") -> dict[str, BurleyProfile]:
    """Every HDRP diffusion profile in the text of a Unity .asset, by name, with the d HDRP uses
    (:func:`hdrp_d_mm`); InputError if it holds none or one is malformed."""
    if not text.lstrip().startswith("%YAML"):
        raise InputError(f"{where}: not a Unity text asset (no %YAML header; set Asset Serialization to Force Text)")
    out: dict[str, BurleyProfile] = {}
    for name, f in _unity_blocks(text):
        col = f.get("scatteringDistance")
        if not isinstance(col, dict) or not all(isinstance(col.get(c), float) for c in "rgb"):
            continue  # a block without a colour is not a diffusion profile
        mult = f.get("scatteringDistanceMultiplier", 1.0)
        scale = f.get("worldScale", 1.0)
        if not isinstance(mult, float) or not isinstance(scale, float):
            raise InputError(f"{where}: profile {name!r}: scatteringDistanceMultiplier and worldScale must be numbers")
        d_mm = hdrp_d_mm([col["r"], col["g"], col["b"]], mult)
        src = (f"Unity HDRP diffusion profile {name!r} ({where}): scatteringDistance "
               f"({col['r']:g}, {col['g']:g}, {col['b']:g}) x multiplier {mult:g} = d in mm "
               f"(HDRP worldScale {scale:g} m per unit: bake its meshes with the matching --units)")
        out[name or f"profile{len(out)}"] = BurleyProfile(name or "unity", tuple(v * 1e-3 for v in d_mm), src)
    if not out:
        raise InputError(f"{where}: no HDRP diffusion profile in it (no profile block with a scatteringDistance)")
    return out


_UE_COLOUR = r"\(\s*R\s*=\s*([^,()]+),\s*G\s*=\s*([^,()]+),\s*B\s*=\s*([^,()]+)(?:,\s*A\s*=\s*[^,()]+)?\s*\)"


def unreal_from_text(text: str, where: str = "Unreal profile") -> BurleyProfile:
    """The profile in the text the Unreal editor copies from a SubsurfaceProfile's Settings (right-click,
    Copy): ``(...,SurfaceAlbedo=(R=..,G=..,B=..,A=..),MeanFreePathColor=(R=..,...),MeanFreePathDistance=0.1,...)``."""
    def colour(key):
        m = re.search(rf"\b{key}\s*=\s*{_UE_COLOUR}", text)
        if not m:
            raise InputError(f"{where}: no {key}=(R=..,G=..,B=..) in it")
        try:
            return tuple(float(v) for v in m.groups())
        except ValueError:
            raise InputError(f"{where}: {key} holds a value that is not a number") from None

    m = re.search(r"\bMeanFreePathDistance\s*=\s*([-+0-9.eE]+)", text)
    if not m:
        raise InputError(f"{where}: no MeanFreePathDistance=<cm> in it")
    try:
        dist = float(m.group(1))
    except ValueError:
        raise InputError(f"{where}: MeanFreePathDistance is not a number") from None
    return unreal_profile(colour("SurfaceAlbedo"), colour("MeanFreePathColor"), dist)


def parse_spec(text: str, what: str = "--burley") -> BurleyProfile:
    """The Burley profile of a command-line spec; one InputError for anything malformed.

    * ``R,G,B`` shape distances d with units (``1.2mm,0.6mm,0.3mm``; one value: grey);
    * ``PATH.asset`` or ``PATH.asset#NAME``: a Unity HDRP diffusion profile (text asset; NAME picks one
      of several);
    * Unreal's copied Settings text (``(...MeanFreePathColor=(R=..)...)``), inline or in a file.
    """
    from cdrf_bake.core.units import parse_lengths

    spec = str(text).strip()
    if not spec:
        raise InputError(f"{what}: give d per channel (1.2mm,0.6mm,0.3mm), a Unity .asset[#NAME] or Unreal "
                         "Settings text")
    if "MeanFreePathColor" in spec:
        return unreal_from_text(spec, what)
    path_text, _, name = spec.partition("#")
    path = Path(path_text).expanduser()
    looks_like_file = path.suffix.lower() in (".asset", ".uasset", ".txt", ".t3d") or path.exists()
    if not looks_like_file:
        d = parse_lengths(spec, what)
        return BurleyProfile("burley", d, f"{what} {spec}")
    if path.suffix.lower() == ".uasset":
        raise InputError(f"{what} {path}: a .uasset is binary; copy the SubsurfaceProfile's Settings in the Unreal "
                         "editor (right-click, Copy) and pass that text, or its d per channel")
    if not path.is_file():
        raise InputError(f"{what} {path}: {'a folder' if path.is_dir() else 'no such file'}; give d per channel "
                         "(1.2mm,0.6mm,0.3mm), a Unity .asset[#NAME] or Unreal Settings text")
    try:
        body = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(f"{what} {path}: cannot read it ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise InputError(f"{what} {path}: binary, not a text asset (a .uasset is binary: copy the profile's "
                         "Settings in the Unreal editor and pass that text)") from None
    if "MeanFreePathColor" in body:
        return unreal_from_text(body, f"{what} {path}")
    profiles = unity_profiles(body, f"{what} {path}")
    if name:
        if name not in profiles:
            raise InputError(f"{what} {path}: no profile {name!r} in it (known: {', '.join(profiles)})")
        return profiles[name]
    if len(profiles) > 1:
        raise InputError(f"{what} {path}: {len(profiles)} profiles in it; pick one with {path_text}#NAME "
                         f"(known: {', '.join(profiles)})")
    return next(iter(profiles.values()))

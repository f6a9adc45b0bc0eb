"""The curvature-dependent reflectance function (CDRF) itself.

Kubo, Dobashi and Morishima, "Curvature-Dependent Reflectance Function for
Rendering Translucent Materials", SIGGRAPH 2010 talk.  The shaded radiance is
the clamped cosine blurred by a normalized Gaussian in angle::

    f(theta, sigma) = integral max(cos t, 0) * N(theta - t; sigma) dt,
    sigma = sigma0 * kappa

This module is the one source of truth for that function: the LUT baker, the
shader generator (through its constants) and every test are checked against
:func:`reflectance`.

Conventions
-----------
* ``theta`` is the angle between the surface normal and the light direction in
  radians (``n . l = cos theta``); ``f`` is even in ``theta``.
* ``sigma`` is the standard deviation of the blur **in radians**: the material
  length ``sigma0`` (metres) times the curvature ``kappa`` (1/m).  Curvature
  sign does not matter to the blur width; callers pass ``|kappa|``.
* Two domains:

  ``"line"`` -- the paper's convolution over the real line.  The single lobe
  ``max(cos t, 0)`` on ``t`` in ``[-pi/2, pi/2]`` (zero elsewhere) is blurred
  by a Gaussian on the whole real line.  Mass that the Gaussian carries past
  ``|theta| = pi`` is lost, so ``f -> 0`` as ``sigma -> inf``.  This is the
  model the seed paper fits sigma0 with; it is right while the blur is short
  compared with the circumference (``sigma`` below about 1), which covers the
  surfaces a material actually scatters on.

  ``"circle"`` -- ``theta`` is an angle and the Gaussian is wrapped around the
  circle: ``f_circle(theta) = sum_m f_line(theta + 2 pi m)``.  It conserves
  energy, ``(1/2pi) int f dtheta = 1/pi`` for every sigma and ``f -> 1/pi`` as
  ``sigma -> inf``: the right choice when the blur is comparable to the whole
  object (thin features, small radii, strongly scattering media).

Closed forms (no quadrature at run time)
----------------------------------------
``line``: with ``z = x - i sigma/sqrt 2`` and ``x_{a,b} = (-+pi/2 - theta) /
(sigma sqrt 2)``::

    f = Re{ exp(i theta - sigma^2/2) * (erf(z_b) - erf(z_a)) / 2 }

Each ``exp(-sigma^2/2) erf(z)`` is evaluated through the Faddeeva function
``w`` (scipy.special.wofz) on the half plane where it is bounded, so neither
``exp(-sigma^2/2)`` underflow nor ``erf`` overflow occurs for large sigma.

``circle``: the Fourier series of the clamped cosine, each harmonic ``k``
damped by ``exp(-k^2 sigma^2 / 2)``, for ``sigma >= 1``; below that, the sum
of the five nearest line images (the next image lies ``2.5 pi`` away, below
1e-13 for ``sigma < 1``).

Diffusion profiles
------------------
A :class:`Profile` is a weighted sum of Gaussians per RGB channel, each with a
length ``sigma_i`` (metres).  Its reflectance is the weighted sum of the
single-Gaussian reflectances at ``sigma_i * kappa``.  The seed's CDRF is the
one-term case.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.transmission import Transmission

DOMAINS = ("line", "circle")

# Below this sigma the Gaussian is narrower than float64 can tell from a delta
# at the terminator; the formula then reduces to the clamped cosine exactly.
_SIGMA_EXACT = 1e-300
# Circle domain: Fourier series at and above this sigma, line images below.
_SIGMA_FOURIER = 1.0
_SQRT2 = np.sqrt(2.0)


def _check_sigma(sigma: np.ndarray) -> None:
    if np.any(np.isnan(sigma)):
        raise InputError("sigma contains NaN")
    if np.any(sigma < 0):
        raise InputError(
            f"sigma must be >= 0 (got min {float(np.min(sigma)):g}); pass |kappa| * sigma0"
        )


def _scaled_erf(x: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``exp(-sigma^2/2) * erf(x - i sigma/sqrt2)`` without overflow.

    ``erf(z) = 1 - exp(-z^2) w(iz)`` for ``Re z >= 0`` and
    ``erf(z) = exp(-z^2) w(-iz) - 1`` for ``Re z < 0``, choosing the argument
    of ``w`` in the upper half plane where ``|w| <= 1``.  The factor
    ``exp(-sigma^2/2) exp(-z^2) = exp(-x^2 + i sqrt2 sigma x)`` is bounded.
    """
    from scipy.special import wofz

    x = np.clip(x, -40.0, 40.0)  # exp(-x^2) is 0 in float64 beyond: same result, no overflow
    y = sigma / _SQRT2
    damp = np.exp(-0.5 * sigma * sigma)
    phase = np.exp(-x * x + 1j * (_SQRT2 * sigma * x))
    pos = x >= 0
    arg = np.where(pos, 1j * x + y, -1j * x - y)
    term = phase * wofz(arg)
    return np.where(pos, damp - term, term - damp)


def _line(theta: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    theta = np.abs(theta)
    out = np.empty(np.broadcast(theta, sigma).shape)
    theta, sigma = np.broadcast_arrays(theta, sigma)
    exact = sigma <= _SIGMA_EXACT
    te = theta[exact]
    out[exact] = np.where(te <= 0.5 * np.pi, np.maximum(np.cos(te), 0.0), 0.0)  # one lobe only
    t, s = theta[~exact], sigma[~exact]
    if t.size:
        denom = s * _SQRT2
        xb = (0.5 * np.pi - t) / denom
        xa = (-0.5 * np.pi - t) / denom
        diff = _scaled_erf(xb, s) - _scaled_erf(xa, s)
        val = 0.5 * (np.cos(t) * diff.real - np.sin(t) * diff.imag)
        out[~exact] = np.maximum(val, 0.0)  # exact value is >= 0; clip rounding
    return out


def _circle_fourier(theta: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    # max(cos t,0) = 1/pi + cos(t)/2 + (2/pi) sum_k (-1)^(k+1) cos(2kt)/(4k^2-1)
    out = 1.0 / np.pi + 0.5 * np.exp(-0.5 * sigma * sigma) * np.cos(theta)
    # exp(-2 k^2 sigma^2) < 1e-18 for k >= 5 at sigma >= 1
    for k in range(1, 7):
        coef = (2.0 / np.pi) * (-1) ** (k + 1) / (4 * k * k - 1)
        out = out + coef * np.exp(-2.0 * k * k * sigma * sigma) * np.cos(2 * k * theta)
    return out


def _circle(theta: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    theta = np.remainder(np.abs(theta) + np.pi, 2 * np.pi) - np.pi  # to [-pi, pi)
    theta, sigma = np.broadcast_arrays(theta, sigma)
    out = np.empty(theta.shape)
    wide = sigma >= _SIGMA_FOURIER
    out[wide] = _circle_fourier(theta[wide], sigma[wide])
    t, s = theta[~wide], sigma[~wide]
    if t.size:
        out[~wide] = sum(_line(t + 2 * np.pi * m, s) for m in (-2, -1, 0, 1, 2))
    return out


def reflectance(theta, sigma, domain: str = "line") -> np.ndarray:
    """CDRF ``f(theta, sigma)``, broadcasting, float64.

    theta: angle between normal and light, radians (any real; ``f`` is even).
    sigma: blur standard deviation in radians, ``sigma0 * |kappa|``, >= 0.
    domain: ``"line"`` (default, the paper's) or ``"circle"`` (energy
    conserving); see the module docstring.
    Returns an array of the broadcast shape, values in ``[0, 1]``.
    """
    if domain not in DOMAINS:
        raise InputError(f"domain must be one of {', '.join(DOMAINS)} (got {domain!r})")
    theta = np.asarray(theta, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)
    _check_sigma(sigma)
    if np.any(~np.isfinite(theta)):
        raise InputError("theta contains NaN or inf")
    if np.any(np.isinf(sigma)):
        raise InputError("sigma must be finite")
    f = _line(theta, sigma) if domain == "line" else _circle(theta, sigma)
    return f.reshape(np.broadcast(theta, sigma).shape)


def reflectance_ndl(n_dot_l, sigma, domain: str = "line") -> np.ndarray:
    """``reflectance`` indexed by ``n . l`` in ``[-1, 1]`` instead of theta."""
    return reflectance(np.arccos(np.clip(n_dot_l, -1.0, 1.0)), sigma, domain)


@dataclass(frozen=True)
class Profile:
    """A diffusion profile: per RGB channel, a weighted sum of Gaussians, optionally times a
    curvature-dependent albedo factor.

    sigmas_m: (K,) float, standard deviation of each Gaussian, metres.
    weights: (3, K) float, weight of each Gaussian per channel (R, G, B);
        each row sums to 1 for an energy-neutral profile.
    albedo_kappa: (n,) ascending |curvature| knots, 1/m, of the albedo factor (empty: none).
    albedo: (3, n) factor per channel at each knot: the reflectance is multiplied by a(|kappa|),
        linear between knots and constant beyond the ends (a sphere brighter or darker than the
        flat surface as it gets smaller, which no blur of the cosine represents).
    transmission: the light-through-the-body term a thickness map drives
        (cdrf_bake.model.transmission), or None; not part of :meth:`reflectance` (the table).
    name, source: description and citation.
    """

    name: str
    sigmas_m: tuple[float, ...]
    weights: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
    source: str = ""
    albedo_kappa: tuple[float, ...] = ()
    albedo: tuple[tuple[float, ...], ...] = ()
    transmission: Transmission | None = None

    def __post_init__(self) -> None:
        w = np.asarray(self.weights, dtype=float)
        s = np.asarray(self.sigmas_m, dtype=float)
        if w.shape != (3, s.size):
            raise InputError(f"profile {self.name}: weights must be 3 x {s.size}")
        if np.any(s < 0) or np.any(~np.isfinite(s)) or np.any(~np.isfinite(w)):
            raise InputError(f"profile {self.name}: sigmas and weights must be finite, sigmas >= 0")
        k = np.asarray(self.albedo_kappa, dtype=float)
        a = np.asarray(self.albedo, dtype=float)
        if k.size or a.size:
            if a.shape != (3, k.size) or np.any(~np.isfinite(k)) or np.any(~np.isfinite(a)) or np.any(k < 0) \
                    or np.any(np.diff(k) <= 0) or np.any(a < 0):
                raise InputError(f"profile {self.name}: albedo must be 3 x {k.size} finite factors >= 0 at "
                                 "ascending curvatures >= 0")

    @classmethod
    def single(cls, sigma0_m, name: str = "cdrf") -> "Profile":
        """The seed's CDRF: one Gaussian per channel, sigma0 per channel (metres)."""
        s = np.broadcast_to(np.asarray(sigma0_m, dtype=float), (3,))
        return cls(name, tuple(map(float, s)), tuple(tuple(float(i == c) for i in range(3)) for c in range(3)))

    @property
    def is_single(self) -> bool:
        """One Gaussian per channel and no albedo factor: the generic table serves it (sigma0_m)."""
        w = np.asarray(self.weights, dtype=float)
        return not self.albedo_kappa and bool(np.all(np.count_nonzero(w, axis=1) <= 1)) \
            and bool(np.allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-12))

    @property
    def sigma0_m(self) -> tuple[float, float, float]:
        """Per channel the weight-averaged Gaussian width, metres: the single Gaussian's sigma0, and for
        a profile the length its curvature is measured at (the channel's curvature scale)."""
        w = np.abs(np.asarray(self.weights, dtype=float))
        s = np.asarray(self.sigmas_m, dtype=float)
        tot = w.sum(axis=1)
        return tuple(float(v) for v in np.where(tot > 0, (w * s).sum(axis=1) / np.where(tot > 0, tot, 1), 0.0))

    def albedo_factor(self, kappa) -> np.ndarray:
        """(..., 3) factor a(|kappa|) per channel (1 without an albedo factor)."""
        kappa = np.abs(np.asarray(kappa, dtype=float))
        if not self.albedo_kappa:
            return np.ones(kappa.shape + (3,))
        k = np.asarray(self.albedo_kappa, dtype=float)
        return np.stack([np.interp(kappa, k, np.asarray(row, dtype=float)) for row in self.albedo], axis=-1)

    def reflectance(self, theta, kappa, domain: str = "line") -> np.ndarray:
        """(..., 3) RGB reflectance at angle theta and curvature kappa (1/m)."""
        theta = np.asarray(theta, dtype=float)[..., None]
        kappa = np.abs(np.asarray(kappa, dtype=float))[..., None]
        w = np.asarray(self.weights, dtype=float)
        out = 0.0
        for i, s in enumerate(self.sigmas_m):
            if np.any(w[:, i] != 0):
                out = out + w[:, i] * reflectance(theta, s * kappa, domain)
        out = np.broadcast_to(out, np.broadcast(theta, kappa).shape[:-1] + (3,))
        return out * self.albedo_factor(kappa[..., 0]) if self.albedo_kappa else out.copy()

    @property
    def max_sigma_m(self) -> float:
        """Largest Gaussian with non-zero weight in any channel, metres."""
        w = np.asarray(self.weights, dtype=float)
        used = np.any(w != 0, axis=0)
        return float(np.max(np.asarray(self.sigmas_m)[used])) if used.any() else 0.0

    def to_dict(self) -> dict:
        """JSON-ready (what a manifest, a FIT.json's ``profile`` and a LUT header hold)."""
        out = {"name": self.name, "kind": "gaussians", "sigmas_m": list(self.sigmas_m),
               "weights": [list(r) for r in self.weights], "source": self.source}
        if self.albedo_kappa:
            out |= {"albedo_kappa_per_m": list(self.albedo_kappa), "albedo": [list(r) for r in self.albedo]}
        if self.transmission is not None:
            out["transmission"] = self.transmission.to_dict()
        return out

    @classmethod
    def from_dict(cls, d: dict, where: str = "profile") -> "Profile":
        """Inverse of :meth:`to_dict`; InputError naming ``where`` for anything malformed."""
        try:
            return cls(str(d.get("name", "profile")), tuple(float(x) for x in d["sigmas_m"]),
                       tuple(tuple(float(x) for x in r) for r in d["weights"]), str(d.get("source", "")),
                       tuple(float(x) for x in d.get("albedo_kappa_per_m", ())),
                       tuple(tuple(float(x) for x in r) for r in d.get("albedo", ())),
                       Transmission.from_dict(d["transmission"], f"{where}: transmission")
                       if d.get("transmission") is not None else None)
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise InputError(f"{where}: not a diffusion profile (need sigmas_m and a 3-row weights; {e})") from None


# d'Eon and Luebke, "Advanced Techniques for Realistic Real-Time Skin
# Rendering", GPU Gems 3 ch. 14 (2007), table 14-1: the three-layer skin
# profile as six Gaussians; variances in mm^2, weights per RGB channel.
_DEON_VARIANCES_MM2 = (0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41)
_DEON_WEIGHTS = (
    (0.233, 0.100, 0.118, 0.113, 0.358, 0.078),
    (0.455, 0.336, 0.198, 0.007, 0.004, 0.000),
    (0.649, 0.344, 0.000, 0.007, 0.000, 0.000),
)

DEON_SKIN = Profile(
    name="deon-skin",
    sigmas_m=tuple(float(np.sqrt(v)) * 1e-3 for v in _DEON_VARIANCES_MM2),
    weights=_DEON_WEIGHTS,
    source="d'Eon & Luebke, GPU Gems 3 ch. 14, table 14-1 (sigma = sqrt(variance))",
)

"""Closed forms and an exact transport solution for the slab of :mod:`cdrf_bake.physics.slab`.

Normal incidence of a broad beam on a homogeneous layer with smooth boundaries of relative index
eta (unpolarised Fresnel), lengths in units of the mean free path (optical depth, sigma_t = 1)
unless a function says otherwise.  Three references, from exact to approximate:

* :func:`absorbing_slab`: no scattering, the multiple-reflection series (exact).
* :func:`transport_slab`: isotropic scattering (g = 0), any albedo and eta: the integral
  equation of the collision density (the Peierls equation of the plane layer; Case & Zweifel 1967
  ch. 2, van de Hulst 1980 ch. 3) with the Fresnel-reflecting faces as images,

      c(t) = c0(t) + albedo * int_0^b K(t, t') c(t') dt',
      K = 1/2 int_0^1 (dmu / mu) [e^{-|t-t'|/mu} + R e^{-(t+t')/mu} + R e^{-(2b-t-t')/mu}
                                  + R^2 e^{-(2b-|t-t'|)/mu}] / (1 - R^2 e^{-2b/mu}),

  R = R(mu) the internal Fresnel reflectance; solved by collocation on ``cells`` cells (the
  direct kernel integrated exactly with exponential integrals E_n, the reflected ones over mu by
  composite Gauss-Legendre) and Richardson-extrapolated from ``cells`` and 2 ``cells``.  Exact up
  to the discretisation, which it reports (``error``: the change of the extrapolation, 1e-6 to 1e-5
  here).  At eta = 1, albedo = 1 it is the conservative slab tabulated by van de Hulst.
* :func:`diffusion_slab`: diffusion theory, one isotropic point source one reduced mean free
  path deep (Farrell, Patterson & Wilson 1992), extrapolated boundaries 2AD outside each face
  (A from Groenhuis' fit of the diffuse Fresnel reflectance, as Jensen et al. 2001): the broad-
  beam limit of the slab multipole (Donner & Jensen 2005), in closed form.  At depth it decays as
  exp(-sigma_tr d), sigma_tr = sqrt(3 sigma_a sigma_t'); the exact decay constant of transport
  theory is :func:`transport_decay`.  An approximation: the tests measure where it holds.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import expn

from cdrf_bake.core.errors import InputError


def fresnel(cos_i, eta_from: float, eta_to: float):
    """Unpolarised Fresnel reflectance from index ``eta_from`` into ``eta_to`` (1 beyond the
    critical angle), numpy; the simulator's formula."""
    cos_i = np.asarray(cos_i, dtype=np.float64)
    e = eta_from / eta_to
    sin_t2 = e * e * (1.0 - cos_i * cos_i)
    cos_t = np.sqrt(np.maximum(1.0 - sin_t2, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        rs = (eta_from * cos_i - eta_to * cos_t) / (eta_from * cos_i + eta_to * cos_t)
        rp = (eta_from * cos_t - eta_to * cos_i) / (eta_from * cos_t + eta_to * cos_i)
    return np.where(sin_t2 >= 1.0, 1.0, 0.5 * (rs * rs + rp * rp))


def absorbing_slab(tau: float, eta: float) -> tuple[float, float]:
    """(R, T) of a purely absorbing layer of optical thickness ``tau`` at normal incidence, the light
    that entered only (the entry reflection F is apart): T = (1 - F)^2 e^-tau / (1 - F^2 e^-2tau),
    R = F T e^-tau (the beam reflected at the far face that comes back out)."""
    f = float(fresnel(1.0, 1.0, eta))
    e = math.exp(-tau)
    t = (1.0 - f) ** 2 * e / (1.0 - f * f * e * e)
    return f * t * e, t


def transport_decay(albedo: float) -> float:
    """Exact asymptotic attenuation (1/mfp) of diffuse light deep in an isotropically scattering
    medium: the root nu of (albedo / 2 nu) ln((1 + nu) / (1 - nu)) = 1 (Case & Zweifel 1967);
    diffusion theory's sqrt(3 (1 - albedo)) is its high-albedo limit."""
    if not 0.0 < albedo < 1.0:
        raise InputError(f"albedo must be in (0, 1) (got {albedo})")
    lo, hi = 0.0, 1.0
    for _ in range(200):  # the left side falls from 1 / albedo (nu -> 0) to infinity (nu -> 1)
        mid = 0.5 * (lo + hi)
        if albedo * math.atanh(mid) / mid < 1.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _fdr(eta: float) -> float:
    # Groenhuis et al.'s fit of the diffuse Fresnel reflectance, as in scatter.dipole_reflectance
    return -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta


def diffusion_slab(sigma_s_prime: float, sigma_a: float, thickness: float, eta: float = 1.3) -> tuple[float, float]:
    """(R, T) of diffusion theory for a slab (coefficients and thickness in reciprocal units).

    A unit planar source at z0 = 1 / sigma_t' times the reduced albedo; zero fluence at -z_b and
    d + z_b, z_b = 2 A D, D = 1 / (3 sigma_t'); the currents at the faces.  With k = sigma_tr,
    L = d + 2 z_b:  T = a' sinh(k (z0 + z_b)) cosh(k z_b) / sinh(k L),
                    R = a' cosh(k z_b) sinh(k (L - z0 - z_b)) / sinh(k L),
    which is scatter.dipole_reflectance as d -> infinity and (z0 + z_b) / (d + 2 z_b) when
    sigma_a = 0.  Scattered light only; the source is not reduced by the entry Fresnel loss.
    """
    st = sigma_s_prime + sigma_a
    a = sigma_s_prime / st
    fdr = _fdr(eta)
    z0, zb = 1.0 / st, 2.0 * (1 + fdr) / (1 - fdr) / (3.0 * st)
    big_l = thickness + 2.0 * zb
    k = math.sqrt(3.0 * sigma_a * st)
    if k * big_l < 1e-8:
        return a * (big_l - z0 - zb) / big_l, a * (z0 + zb) / big_l
    u0 = z0 + zb
    inv = 1.0 / -math.expm1(-2.0 * k * big_l)  # 1 / sinh(k L) = 2 e^{-k L} inv, no overflow at depth
    t = a * math.sinh(k * u0) * math.cosh(k * zb) * 2.0 * math.exp(-k * big_l) * inv
    r = a * math.cosh(k * zb) * (math.exp(-k * u0) - math.exp(-k * (2.0 * big_l - u0))) * inv
    return r, t


# --------------------------------------------------------------------------- exact transport, g = 0

def _gauss(lo: float, hi: float, n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (hi - lo) * x + 0.5 * (hi + lo), 0.5 * (hi - lo) * w


def _geometric(lo: float, hi: float, n: int, smallest: float = 1e-9):
    """Composite Gauss-Legendre on [lo, hi] refined geometrically toward lo (features at mu ~ a cell)."""
    edges = [hi]
    while edges[-1] - lo > smallest:
        edges.append(lo + 0.5 * (edges[-1] - lo))
    edges.append(lo)
    parts = [_gauss(a, b, n) for a, b in zip(edges[::-1][:-1], edges[::-1][1:])]
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _mu_of_u(u, eta: float):
    """Internal direction cosine of light leaving at cosine u outside (Snell) and dmu/du."""
    mu = np.sqrt((eta**2 - 1.0 + u * u)) / eta  # not 1 - (1 - u^2) / eta^2: that loses u^2 at eta = 1
    return mu, u / (eta**2 * mu)


def _kernel(b: float, n: int, eta: float) -> np.ndarray:
    """(n, n) collocation matrix: the kernel K(t_i, t') integrated over cell j (without the albedo)."""
    h = b / n
    k = np.arange(n)
    d_lo, d_hi = np.maximum(k * h - h / 2, 0.0), k * h + h / 2
    direct = 0.5 * (expn(2, d_lo) - expn(2, d_hi))
    direct[0] = 1.0 - expn(2, h / 2)  # the receiving point inside the cell: both sides
    toe = direct.copy()
    low = np.zeros((n, n))
    if eta > 1.0:
        mu_c = math.sqrt(1.0 - 1.0 / eta**2)
        m1, w1 = _geometric(0.0, mu_c, 8)  # total internal reflection
        u, wu = _gauss(0.0, 1.0, 24)
        m2, dm = _mu_of_u(u, eta)
        mu, wt = np.concatenate([m1, m2]), np.concatenate([w1, wu * dm])
        r = fresnel(mu, eta, 1.0)
        q = r * r * np.exp(-2.0 * b / mu)
        inv = wt / (1.0 - q)
        cell = -np.expm1(-h / mu)  # 1 - e^{-h/mu}
        # reflected images of the source at the distance |t_i - t'| (round trips) and 2b - |t_i - t'|
        dk = np.exp(-d_lo[:, None] / mu) * cell
        dk[0] = 2.0 * -np.expm1(-h / (2 * mu))
        ck = np.exp(-(2 * b - d_hi[:, None]) / mu) * cell
        ck[0] = 2.0 * np.exp(-(2 * b - h / 2) / mu) * -np.expm1(-h / (2 * mu))
        toe = toe + 0.5 * (dk @ (q * inv) + ck @ (r * r * inv))
        t, a = (k + 0.5) * h, k * h
        # images in the lit face (t + t') and in the far face (2b - t - t'): rank one in mu
        up = (np.exp(-t[:, None] / mu) * (r * inv)) @ (np.exp(-a[:, None] / mu) * cell).T
        dn = (np.exp(-(b - t[:, None]) / mu) * (r * inv)) @ (np.exp(-(b - a[:, None] - h) / mu) * cell).T
        low = 0.5 * (up + dn)
    return toe[np.abs(k[:, None] - k[None, :])] + low


def _escape(b: float, n: int, eta: float, bins: int):
    """Per cell j, the fraction of light emitted isotropically in it that leaves through the lit /
    far face into each exit bin (sin^2 outside, ``bins`` equal bins): two (bins, n) arrays."""
    h = b / n
    a = np.arange(n) * h
    out = []
    for side in ("top", "bottom"):
        rows = []
        s_edges = np.linspace(0.0, 1.0, bins + 1)
        for s0, s1 in zip(s_edges[:-1], s_edges[1:]):
            lo, hi = math.sqrt(1.0 - s1), math.sqrt(1.0 - s0)
            u, wu = _geometric(lo, hi, 12) if lo == 0.0 else _gauss(lo, hi, 12)
            mu, dm = _mu_of_u(u, eta)
            r = fresnel(mu, eta, 1.0)
            inv = 0.5 * wu * dm * (1.0 - r) / (1.0 - r * r * np.exp(-2.0 * b / mu))
            cell = mu * -np.expm1(-h / mu)
            if side == "top":  # straight up, or down and reflected by the far face
                f = np.exp(-a[:, None] / mu) + r * np.exp(-(2 * b - a[:, None] - h) / mu)
            else:
                f = np.exp(-(b - a[:, None] - h) / mu) + r * np.exp(-(b + a[:, None]) / mu)
            rows.append((f * cell) @ inv)
        out.append(np.array(rows))
    return out


def _normal_radiance(b: float, n: int, eta: float):
    """Per cell, the outside radiance along the normal per unit emission (1/4pi per unit depth), top / bottom."""
    h = b / n
    a = np.arange(n) * h
    f0 = float(fresnel(1.0, eta, 1.0))
    cell = -math.expm1(-h)
    g = (1.0 - f0) / (1.0 - f0 * f0 * math.exp(-2.0 * b)) / eta**2 / (4.0 * math.pi)
    top = g * cell * (np.exp(-a) + f0 * np.exp(-(2 * b - a - h)))
    bottom = g * cell * (np.exp(-(b - a - h)) + f0 * np.exp(-(b + a)))
    return top, bottom


def _solve(b: float, albedo: float, eta: float, n: int, bins: int) -> dict:
    h = b / n
    t = (np.arange(n) + 0.5) * h
    f0 = float(fresnel(1.0, 1.0, eta))
    q0 = f0 * f0 * math.exp(-2.0 * b)
    c0 = (1.0 - f0) * (np.exp(-t) + f0 * np.exp(-(2 * b - t))) / (1.0 - q0)
    c = np.linalg.solve(np.eye(n) - albedo * _kernel(b, n, eta), c0)
    e_top, e_bot = _escape(b, n, eta, bins)
    l_top, l_bot = _normal_radiance(b, n, eta)
    src = albedo * c
    return {"reflected_bins": e_top @ src, "transmitted_bins": e_bot @ src,
            "radiance_normal_reflected": float(l_top @ src), "radiance_normal_transmitted": float(l_bot @ src)}


def transport_slab(tau: float, albedo: float, eta: float = 1.0, *, cells: int | None = None, bins: int = 20) -> dict:
    """Exact (to the reported ``error``) transport of an isotropically scattering slab of optical
    thickness ``tau`` at normal incidence, in the units of :class:`cdrf_bake.physics.slab.SlabTally`:

    reflectance, transmittance: the scattered light leaving the lit / far face (entry Fresnel
    included); reflectance_unscattered, transmittance_unscattered: :func:`absorbing_slab`;
    radiance_reflected / radiance_transmitted: (bins,) radiance per sin^2 exit bin;
    radiance_normal_reflected / _transmitted: the radiance exactly along the normal; error: the
    largest change of R or T between the extrapolation and the finer solve.  ``cells``: default
    max(200, 16 tau) and twice that.
    """
    if not (tau > 0 and math.isfinite(tau)) or not 0.0 <= albedo <= 1.0 or not 1.0 <= eta <= 4.0:
        raise InputError(f"need tau > 0, albedo in [0, 1], eta in [1, 4] (got {tau}, {albedo}, {eta})")
    cells = cells or max(200, math.ceil(16 * tau))  # the solution varies on the scale of a mean free path
    coarse, fine = _solve(tau, albedo, eta, cells, bins), _solve(tau, albedo, eta, 2 * cells, bins)
    ex = {k: (4.0 * np.asarray(fine[k]) - np.asarray(coarse[k])) / 3.0 for k in fine}
    per_sr = bins / math.pi
    r_u, t_u = absorbing_slab(tau, eta) if eta > 1.0 else (0.0, math.exp(-tau))
    r, t = float(ex["reflected_bins"].sum()), float(ex["transmitted_bins"].sum())
    err = max(abs(r - fine["reflected_bins"].sum()), abs(t - fine["transmitted_bins"].sum()))
    return {"reflectance": r, "transmittance": t, "reflectance_unscattered": r_u, "transmittance_unscattered": t_u,
            "radiance_reflected": ex["reflected_bins"] * per_sr,
            "radiance_transmitted": ex["transmitted_bins"] * per_sr,
            "radiance_normal_reflected": float(ex["radiance_normal_reflected"]),
            "radiance_normal_transmitted": float(ex["radiance_normal_transmitted"]), "error": float(err)}

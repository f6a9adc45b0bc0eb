"""Reference light transport in a slab: Monte Carlo through a laterally infinite homogeneous layer.

The thin-part counterpart of :mod:`cdrf_bake.physics.scatter` (the sphere and the half-space): a
layer of thickness d lit at normal incidence by a broad beam, so the problem is 1-D, with the
same medium (sigma_s, sigma_a in 1/m, Henyey-Greenstein g), the same smooth boundary of relative
index eta (exact unpolarised Fresnel, total internal reflection) and the same photon primitives
(the Fresnel, phase-function and collision kernels of ``scatter._build_kernels``: implicit
capture, Russian roulette, energy booked per photon).  It is what the transmission-through-thin-
parts term of issue 20 is checked against (closed forms in :mod:`cdrf_bake.physics.slab_exact`).

Conventions
-----------
* The light travels along ``-z`` and enters the face z = 0; the layer is ``-d < z < 0``;
  irradiance ``E = 1``.  Every quantity is a fraction of the incident power per unit area.
* ``specular``: reflected at entry, F(0) (not a tally).  Light that entered and left through the
  lit face is *reflected* (R), through the far face *transmitted* (T); each is split into the
  photons that scattered at least once (``reflectance``, ``transmittance``) and those that never
  did (``reflectance_unscattered``: the beam reflected inside back out; ``transmittance_unscattered``:
  the ballistic beam).  R + T = exited; entered = exited + absorbed and entered + specular = 1
  hold per photon, as for the sphere.
* Radiance of the scattered light leaving either face, ``radiance_reflected`` and
  ``radiance_transmitted``: per bin of ``sin^2`` of the exit angle outside, ``bins`` equal bins
  over [0, 1] (bins of equal projected solid angle pi / bins, so a bin's radiance is its flux
  times bins / pi; bin 0 is the cone about the normal a camera facing the slab sees).
* ``psf_transmitted``: the scattered transmitted light against the lateral distance rho from the
  entry point, ``bins`` equal bins over [0, rho_max * d]: exitance per unit area (1/m^2) of a
  pencil beam of unit power (by superposition the broad beam's exitance is its integral);
  light beyond ``rho_max * d`` is in ``transmittance`` but in no bin.
* Internally the thickness is 1 (coefficients times d): the result depends only on sigma * d.

Deterministic and cached exactly as the sphere (chunks seeded from (seed, chunk) and summed in
order; ``.npz`` under ``$XDG_CACHE_HOME/cdrf-bake/scatter`` keyed by every argument and
``scatter.SIM_VERSION``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.physics import scatter

DEFAULT_BINS = 20
DEFAULT_RHO_MAX = 8.0  # lateral range of the transmitted PSF, in thicknesses


def _kernels():
    """The slab's photon loop (built on the sphere's compiled helpers); imported lazily."""
    global _K
    if _K is None:
        base = scatter._kernels()  # first: it points numba's cache at ours before numba is imported
        from numba import njit
        _K = {"slab": _build_slab(njit, base)}
    return _K


_K = None


def _build_slab(njit, base):
    fresnel, scatter_dir, collide = base["fresnel"], base["scatter_dir"], base["collide"]
    roulette = scatter._ROULETTE

    # not cached on disk: it closes over the sphere's helper dispatchers, and numba keys its cache on a
    # pickle of the closure, which differs in every process (bound as globals here instead, a change
    # to the helpers in scatter.py would not invalidate it); compiled once per process, ~3 s
    @njit(cache=False)
    def slab(sig_s, sig_a, g, eta, n, seed, nbins, rho_max):
        """Layer -1 < z < 0 lit at normal incidence; returns per-category sums (rows: reflected
        scattered, reflected unscattered, transmitted scattered, transmitted unscattered; columns:
        sum w, sum w^2), the exit-angle tallies (rows: reflected, transmitted; sum w and sum w^2),
        the transmitted PSF tally and the energy totals (as ``sphere``)."""
        np.random.seed(seed)
        sig_t = sig_s + sig_a
        alb = sig_s / sig_t
        F0, _ = fresnel(1.0, 1.0, eta)
        acc = np.zeros((4, 2))
        ang = np.zeros((2, nbins))
        ang2 = np.zeros((2, nbins))
        psf = np.zeros(nbins)
        tot = np.zeros(6)
        for _ in range(n):
            tot[0] += F0
            w = 1.0 - F0
            w_min = roulette * w
            tot[1] += w
            px, py, pz, dx, dy, dz = 0.0, 0.0, 0.0, 0.0, 0.0, -1.0
            k = 0
            while True:
                s = -math.log(1.0 - np.random.random()) / sig_t
                if dz < 0.0:
                    tb = (-1.0 - pz) / dz
                elif dz > 0.0:
                    tb = -pz / dz
                else:
                    tb = 1e300
                if s < tb:
                    px += s * dx
                    py += s * dy
                    pz += s * dz
                    k += 1
                    dx, dy, dz = scatter_dir(dx, dy, dz, g)
                    w = collide(w, alb, w_min, k, tot)
                    if w == 0.0:
                        break
                    continue
                px += tb * dx
                py += tb * dy
                top = dz > 0.0
                pz = 0.0 if top else -1.0
                F, ct = fresnel(abs(dz), eta, 1.0)
                if np.random.random() < F:  # internal reflection
                    dz = -dz
                    continue
                row = (0 if top else 2) + (1 if k == 0 else 0)
                acc[row, 0] += w
                acc[row, 1] += w * w
                tot[2] += w
                if k > 0:
                    side = 0 if top else 1
                    ib = min(nbins - 1, int((1.0 - ct * ct) * nbins))  # sin^2 of the exit angle outside
                    ang[side, ib] += w
                    ang2[side, ib] += w * w
                    if not top:
                        ir = int(math.sqrt(px * px + py * py) / rho_max * nbins)
                        if ir < nbins:
                            psf[ir] += w
                break
            tot[4] += k
        return acc, ang, ang2, psf, tot

    return slab


@dataclass(frozen=True)
class SlabTally:
    """Reflectance and transmittance of one slab at normal incidence (see the module's conventions).

    Fractions of the incident power with their Monte Carlo standard errors (``*_se``);
    sin2_edges: (bins + 1,) exit-angle bin edges in sin^2 outside; radiance_reflected /
    radiance_transmitted, *_se: (bins,) radiance of the scattered light per unit irradiance;
    rho_edges_m: (bins + 1,) metres; psf_transmitted: (bins,) 1/m^2.
    """

    thickness_m: float
    sigma_s: float
    sigma_a: float
    g: float
    eta: float
    photons: int
    seed: int
    reflectance: float
    reflectance_se: float
    reflectance_unscattered: float
    reflectance_unscattered_se: float
    transmittance: float
    transmittance_se: float
    transmittance_unscattered: float
    transmittance_unscattered_se: float
    total_reflectance: float
    total_reflectance_se: float
    total_transmittance: float
    total_transmittance_se: float
    sin2_edges: np.ndarray
    radiance_reflected: np.ndarray
    radiance_reflected_se: np.ndarray
    radiance_transmitted: np.ndarray
    radiance_transmitted_se: np.ndarray
    rho_edges_m: np.ndarray
    psf_transmitted: np.ndarray
    specular: float
    entered: float
    exited: float
    absorbed: float
    collisions: float
    seconds: float
    cached: bool = field(default=False, compare=False)


def _mean_se(s1, s2, n: int):
    """Mean per photon and its standard error from the sums of w and w^2 (each photon adds once)."""
    mean = s1 / n
    return mean, np.sqrt(np.maximum(s2 / n - mean**2, 0.0) / n)


def simulate_slab(thickness_m: float, sigma_s: float, sigma_a: float, g: float = 0.0, eta: float = 1.3,
                  photons: int = 400_000, seed: int = 1, *, bins: int = DEFAULT_BINS,
                  rho_max: float = DEFAULT_RHO_MAX, workers: int = 1, cache: bool = True) -> SlabTally:
    """R and T of a slab of ``thickness_m`` (sigma_s, sigma_a in 1/m) lit at normal incidence."""
    photons = int(photons)
    scatter._check(sigma_s, sigma_a, g, eta, photons)
    if not (math.isfinite(thickness_m) and thickness_m > 0):
        raise InputError(f"slab thickness must be a finite length > 0 (got {thickness_m})")
    if not 1 <= bins <= 3600:
        raise InputError(f"bins must be in [1, 3600] (got {bins})")
    if not (math.isfinite(rho_max) and rho_max > 0):
        raise InputError(f"rho_max must be > 0 thicknesses (got {rho_max})")
    key = scatter._key("slab", thickness_m=thickness_m, sigma_s=sigma_s, sigma_a=sigma_a, g=g, eta=eta,
                       photons=photons, seed=seed, bins=bins, rho_max=rho_max)
    a = scatter._cache_load(key, cache)
    cached = a is not None
    if a is None:
        d = thickness_m
        jobs = [("slab", (sigma_s * d, sigma_a * d, g, eta, m, cs, bins, float(rho_max)))
                for m, cs in scatter._chunks(photons, seed)]
        runs = list(scatter._imap(jobs, workers, kernels=_kernels))
        names = ("acc", "ang", "ang2", "psf", "tot")
        a = {nm: np.array(runs[0][0][j], dtype=np.float64) for j, nm in enumerate(names)}
        for res, _ in runs[1:]:  # in chunk order: reproducible float sums
            for j, nm in enumerate(names):
                a[nm] = a[nm] + res[j]
        a["seconds"] = np.array(sum(sec for _, sec in runs))
        scatter._cache_store(key, cache, a)
    return _slab_result(thickness_m, sigma_s, sigma_a, g, eta, photons, seed, bins, rho_max, a, cached)


def _slab_result(d, sigma_s, sigma_a, g, eta, n, seed, bins, rho_max, a, cached) -> SlabTally:
    acc = a["acc"]
    m, se = _mean_se(acc[:, 0], acc[:, 1], n)
    mr, ser = _mean_se(acc[0, 0] + acc[1, 0], acc[0, 1] + acc[1, 1], n)
    mt, set_ = _mean_se(acc[2, 0] + acc[3, 0], acc[2, 1] + acc[3, 1], n)
    lr, lr_se = _mean_se(a["ang"], a["ang2"], n)
    per_sr = bins / math.pi  # a bin's projected solid angle is pi / bins
    rho = np.linspace(0.0, rho_max * d, bins + 1)
    t = a["tot"] / n
    return SlabTally(
        thickness_m=d, sigma_s=sigma_s, sigma_a=sigma_a, g=g, eta=eta, photons=n, seed=seed,
        reflectance=float(m[0]), reflectance_se=float(se[0]),
        reflectance_unscattered=float(m[1]), reflectance_unscattered_se=float(se[1]),
        transmittance=float(m[2]), transmittance_se=float(se[2]),
        transmittance_unscattered=float(m[3]), transmittance_unscattered_se=float(se[3]),
        total_reflectance=float(mr), total_reflectance_se=float(ser),
        total_transmittance=float(mt), total_transmittance_se=float(set_),
        sin2_edges=np.linspace(0.0, 1.0, bins + 1),
        radiance_reflected=lr[0] * per_sr, radiance_reflected_se=lr_se[0] * per_sr,
        radiance_transmitted=lr[1] * per_sr, radiance_transmitted_se=lr_se[1] * per_sr,
        rho_edges_m=rho, psf_transmitted=a["psf"] / n / (math.pi * np.diff(rho**2)),
        specular=float(t[0]), entered=float(t[1]), exited=float(t[2]), absorbed=float(t[3]),
        collisions=float(t[4]), seconds=float(a["seconds"]), cached=cached)

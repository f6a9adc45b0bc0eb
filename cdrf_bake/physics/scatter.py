"""Reference light transport: Monte Carlo in a homogeneous sphere lit by a directional light.

This is the "physically simulated sphere" the CDRF's sigma0 is fitted to (Kubo et al. 2010 fit
sigma0 to photon-mapped spheres of several radii lit from one side).  The medium has scattering
sigma_s and absorption sigma_a (1/m), a Henyey-Greenstein phase function with asymmetry g, and a
smooth boundary of relative index eta (exact unpolarised Fresnel reflection and refraction,
total internal reflection).  Design and measurements: docs/design/fit-research.md.

Conventions
-----------
* The light travels along ``-l`` with ``l = +z``; irradiance ``E = 1`` on the beam's cross
  section.  ``theta`` is the angle between the exit point's outward normal and ``l``: 0 faces the
  light, pi is the far pole.  The set-up is symmetric about ``l``, so every exiting photon is
  tallied against ``theta`` alone, in ``bins`` equal bins over ``[0, pi]``.
* Output is **exitance per unit area divided by the irradiance**, ``M(theta)`` (unitless): a
  flat, non-scattering white surface would give ``cos theta``.  The CDRF is a diffuse term
  (``albedo * E * f(theta, sigma0 kappa)``), so exitance, not radiance toward one camera, is
  what it is fitted to.
* Photons that exit without ever scattering (the ballistic beam through a thin sphere, focused
  by the ball lens into a caustic near theta = 155-160 degrees) are tallied apart in
  ``ballistic``: they are transmission, not a blur of the cosine.
* Light specularly reflected at entry is ``specular`` (not part of ``M``).
* Energy, per incident photon: ``entered = exited + absorbed`` holds exactly per photon (implicit
  capture books each collision's loss to ``absorbed``; Russian roulette books its gains and
  losses there too), and ``entered + specular = 1``.
* Internally the sphere has radius 1 (coefficients times the radius): the result depends only
  on ``sigma * r``.

Deterministic: photons run in chunks of ``CHUNK``; chunk ``i`` is seeded from ``(seed, i)`` and
chunks are summed in order, so the result does not depend on the number of worker processes.
Results are cached as ``.npz`` under ``$XDG_CACHE_HOME/cdrf-bake/scatter`` keyed by every
argument and ``SIM_VERSION``.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from cdrf_bake.core import jit
from cdrf_bake.core.errors import InputError
from cdrf_bake.core.jit import cache_dir

SIM_VERSION = 1
CHUNK = 50_000
DEFAULT_BINS = 90
# a photon's weight below this fraction of its entry weight plays Russian roulette (1 in 10
# survives, x10): relative to the entry weight, so grazing photons (small 1 - F) are not killed
# at once and a non-absorbing sphere returns every photon
_ROULETTE = 0.05
_MAX_EVENTS = 10**8  # collisions per photon before it is booked absorbed (never hit in practice)


def _kernels():
    """Compile (or load from numba's cache) the photon loops; imported lazily."""
    global _K
    if _K is not None:
        return _K
    jit.prepare("the scattering simulator")
    from numba import njit
    _K = _build_kernels(njit)
    return _K


_K = None


def _build_kernels(njit):
    # the helpers are module globals, not closure cells: numba keys its cache on a pickle of a kernel's
    # closure, and a dispatcher pickles with a per-process uuid, so kernels that closed over them were
    # compiled again in every process (one cache entry more each time)
    global _fresnel, _scatter_dir, _collide

    @njit(cache=True)
    def _fresnel(cos_i, n1, n2):
        # unpolarised Fresnel reflectance from n1 into n2 and the refracted cosine
        e = n1 / n2
        sin_t2 = e * e * (1.0 - cos_i * cos_i)
        if sin_t2 >= 1.0:
            return 1.0, 0.0
        cos_t = math.sqrt(1.0 - sin_t2)
        rs = (n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)
        rp = (n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)
        return 0.5 * (rs * rs + rp * rp), cos_t

    @njit(cache=True)
    def _scatter_dir(dx, dy, dz, g):
        # new direction from Henyey-Greenstein (g = 0: uniform) about the old one
        u = np.random.random()
        if abs(g) < 1e-6:
            ct = 1.0 - 2.0 * u
        else:
            s = (1.0 - g * g) / (1.0 - g + 2.0 * g * u)
            ct = min(1.0, max(-1.0, (1.0 + g * g - s * s) / (2.0 * g)))
        st = math.sqrt(max(0.0, 1.0 - ct * ct))
        ph = 2.0 * math.pi * np.random.random()
        cp, sp = math.cos(ph), math.sin(ph)
        if abs(dz) > 0.99999:
            nx, ny, nz = st * cp, st * sp, ct * (1.0 if dz > 0 else -1.0)
        else:
            den = math.sqrt(1.0 - dz * dz)
            nx = st * (dx * dz * cp - dy * sp) / den + dx * ct
            ny = st * (dy * dz * cp + dx * sp) / den + dy * ct
            nz = -st * cp * den + dz * ct
        inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
        return nx * inv, ny * inv, nz * inv

    @njit(cache=True)
    def _collide(w, alb, w_min, k, tot):
        """A collision's weight: implicit capture (the loss booked to tot[3], absorbed), Russian
        roulette below w_min (1 in 10 survives x10, gain and loss booked to tot[3] too, so
        entered = exited + absorbed per photon), the collision cap (tot[5]).  0 = photon gone."""
        tot[3] += w * (1.0 - alb)
        w *= alb
        if w < w_min:
            if np.random.random() < 0.1:
                tot[3] -= 9.0 * w
                w *= 10.0
            else:
                tot[3] += w
                return 0.0
        if k >= _MAX_EVENTS:
            tot[5] += w
            tot[3] += w
            return 0.0
        return w

    @njit(cache=True)
    def sphere(sig_s, sig_a, g, eta, n, seed, nbins, cone_cos):
        """Unit sphere; returns per-bin sums and energy totals for n photons."""
        np.random.seed(seed)
        sig_t = sig_s + sig_a
        alb = sig_s / sig_t if sig_t > 0 else 1.0
        s1 = np.zeros(nbins)      # sum of scattered exit weights
        s2 = np.zeros(nbins)      # sum of their squares (each photon exits once)
        s0 = np.zeros(nbins)      # ballistic (never scattered)
        cone_f = np.zeros(nbins)  # scattered, exit direction within the cone about +l
        cone_b = np.zeros(nbins)  # ... about -l
        tot = np.zeros(6)         # specular, entered, exited, absorbed, collisions, capped
        for _ in range(n):
            while True:  # uniform on the beam's disk
                x = 2.0 * np.random.random() - 1.0
                y = 2.0 * np.random.random() - 1.0
                if x * x + y * y < 1.0:
                    break
            z = math.sqrt(max(0.0, 1.0 - x * x - y * y))
            cos_i = z
            F, cos_t = _fresnel(cos_i, 1.0, eta)
            tot[0] += F
            w = 1.0 - F
            w_min = _ROULETTE * w
            tot[1] += w
            ie = 1.0 / eta
            k_ = ie * cos_i - cos_t  # refract d = (0, 0, -1) about n = (x, y, z)
            dx, dy, dz = k_ * x, k_ * y, -ie + k_ * z
            px, py, pz = x, y, z
            k = 0
            while True:
                b = px * dx + py * dy + pz * dz
                c = px * px + py * py + pz * pz - 1.0
                tb = -b + math.sqrt(max(b * b - c, 0.0))
                s = -math.log(1.0 - np.random.random()) / sig_t if sig_t > 0 else 1e300
                if s < tb:
                    px += s * dx
                    py += s * dy
                    pz += s * dz
                    k += 1
                    dx, dy, dz = _scatter_dir(dx, dy, dz, g)
                    w = _collide(w, alb, w_min, k, tot)
                    if w == 0.0:
                        break
                else:
                    px += tb * dx
                    py += tb * dy
                    pz += tb * dz
                    inv = 1.0 / math.sqrt(px * px + py * py + pz * pz)
                    nx, ny, nz = px * inv, py * inv, pz * inv
                    ci = dx * nx + dy * ny + dz * nz
                    F, ct = _fresnel(ci, eta, 1.0)
                    if np.random.random() < F:  # internal reflection: stays inside
                        dx -= 2.0 * ci * nx
                        dy -= 2.0 * ci * ny
                        dz -= 2.0 * ci * nz
                        px, py, pz = nx * (1.0 - 1e-12), ny * (1.0 - 1e-12), nz * (1.0 - 1e-12)
                    else:
                        th = math.acos(min(1.0, max(-1.0, nz)))
                        ib = min(nbins - 1, int(th / math.pi * nbins))
                        tot[2] += w
                        if k == 0:
                            s0[ib] += w
                        else:
                            s1[ib] += w
                            s2[ib] += w * w
                            ez = eta * dz - (eta * ci - ct) * nz
                            ex = eta * dx - (eta * ci - ct) * nx
                            ey = eta * dy - (eta * ci - ct) * ny
                            ez /= math.sqrt(ex * ex + ey * ey + ez * ez)
                            if ez > cone_cos:
                                cone_f[ib] += w
                            elif ez < -cone_cos:
                                cone_b[ib] += w
                        w = 0.0
                        break
            tot[4] += k
        return s1, s2, s0, cone_f, cone_b, tot

    @njit(cache=True)
    def half_space(sig_s, sig_a, g, eta, n, seed):
        """Half-space z < 0 lit at normal incidence; returns (sum w, sum w^2) of the exits and
        the energy totals, as ``sphere``."""
        np.random.seed(seed)
        sig_t = sig_s + sig_a
        alb = sig_s / sig_t
        F0, _ = _fresnel(1.0, 1.0, eta)
        acc = np.zeros(2)
        tot = np.zeros(6)
        for _ in range(n):
            tot[0] += F0
            w = 1.0 - F0
            w_min = _ROULETTE * w
            tot[1] += w
            pz, dx, dy, dz = 0.0, 0.0, 0.0, -1.0
            k = 0
            while True:
                s = -math.log(1.0 - np.random.random()) / sig_t
                if dz > 0.0 and pz + s * dz >= 0.0:  # reaches the surface
                    ci = dz
                    F, _ = _fresnel(ci, eta, 1.0)
                    pz = 0.0
                    if np.random.random() < F:
                        dz = -dz
                        continue
                    tot[2] += w
                    acc[0] += w
                    acc[1] += w * w
                    break
                pz += s * dz
                k += 1
                dx, dy, dz = _scatter_dir(dx, dy, dz, g)
                w = _collide(w, alb, w_min, k, tot)
                if w == 0.0:
                    break
            tot[4] += k
        return acc, tot

    # the helpers too: physics/slab.py builds its loop on the same Fresnel, phase function and collision
    return {"sphere": sphere, "half_space": half_space, "fresnel": _fresnel, "scatter_dir": _scatter_dir,
            "collide": _collide}


# --------------------------------------------------------------------------- results

@dataclass(frozen=True)
class SphereTally:
    """Exitance of one sphere for one set of coefficients.

    edges: (bins + 1,) theta bin edges, radians; exitance, exitance_se: (bins,) M(theta) of the
    scattered light and its Monte Carlo standard error (unitless, irradiance 1);
    ballistic: (bins,) exitance of photons that never scattered; radiance_front/back: (bins,)
    radiance of the scattered light toward +l / -l, averaged over a cone of half-angle
    ``cone_deg`` (for cross-checks against a renderer; approximate in the bins within the cone of
    the terminator). Energy figures are fractions of the incident power; ``seconds`` is the
    time spent in the photon loops, summed over workers.
    """

    radius_m: float
    sigma_s: float
    sigma_a: float
    g: float
    eta: float
    photons: int
    seed: int
    edges: np.ndarray
    exitance: np.ndarray
    exitance_se: np.ndarray
    ballistic: np.ndarray
    radiance_front: np.ndarray
    radiance_back: np.ndarray
    cone_deg: float
    specular: float
    entered: float
    exited: float
    absorbed: float
    collisions: float
    seconds: float
    cached: bool = field(default=False, compare=False)

    @property
    def theta(self) -> np.ndarray:
        """(bins,) bin centres, radians."""
        return 0.5 * (self.edges[:-1] + self.edges[1:])


@dataclass(frozen=True)
class FlatTally:
    """Diffuse reflectance of the half-space at normal incidence, Rd (entry Fresnel included)."""

    sigma_s: float
    sigma_a: float
    g: float
    eta: float
    photons: int
    seed: int
    reflectance: float
    reflectance_se: float
    specular: float
    entered: float
    exited: float
    absorbed: float
    collisions: float
    seconds: float
    cached: bool = field(default=False, compare=False)


# --------------------------------------------------------------------------- driver

def _check(sigma_s, sigma_a, g, eta, photons, radius_m=1.0):
    vals = dict(sigma_s=sigma_s, sigma_a=sigma_a, g=g, eta=eta, radius_m=radius_m)
    if not all(math.isfinite(v) for v in vals.values()):
        raise InputError(f"scattering coefficients must be finite (got {vals})")
    if sigma_s < 0 or sigma_a < 0 or sigma_s + sigma_a <= 0:
        raise InputError(f"need sigma_s >= 0, sigma_a >= 0 and sigma_s + sigma_a > 0 (got {sigma_s}, {sigma_a})")
    if not -1 < g < 1:
        raise InputError(f"Henyey-Greenstein g must be in (-1, 1) (got {g})")
    if not 1.0 <= eta <= 4.0:
        raise InputError(f"index of refraction eta must be in [1, 4] (got {eta})")
    if radius_m <= 0:
        raise InputError(f"radius must be > 0 (got {radius_m})")
    if int(photons) < 1:
        raise InputError(f"photons must be >= 1 (got {photons})")


def _chunks(photons: int, seed: int) -> list[tuple[int, int]]:
    """(count, seed) per chunk; numba's generator takes a 32-bit seed."""
    out, done, i = [], 0, 0
    while done < photons:
        m = min(CHUNK, photons - done)
        out.append((m, (seed * 1_000_003 + i) % 2**32))
        done += m
        i += 1
    return out


def _run_job(job, kernels=None):
    """(kernel result, seconds spent in it): run times add up across workers.  ``kernels``: the
    module-level function that returns the kernel table (default :func:`_kernels`)."""
    kind, args = job
    t0 = time.perf_counter()
    out = (kernels or _kernels)()[kind](*args)
    return out, time.perf_counter() - t0


def _imap(jobs: list, workers: int, kernels=None):
    """Results of kernel jobs in job order; with workers > 1 from forked processes (spawned where
    fork is unavailable: they load the kernels from numba's cache).  ``kernels`` as in :func:`_run_job`."""
    if workers <= 1 or len(jobs) <= 1:
        for j in jobs:
            yield _run_job(j, kernels)
        return
    import functools
    import multiprocessing

    from cdrf_bake.core.isolate import pool_start_method

    # compile once in the parent, before the fork: forked children inherit the machine code (numba
    # compiles lazily, at a kernel's first call; without this each child compiled or loaded it from
    # the cache itself, ~1-3 s of CPU apiece).  Spawned children find it in numba's cache.  The call
    # runs no photons (the count is every kernel's fifth argument) and each run reseeds the generator.
    table = (kernels or _kernels)()
    for kind in dict.fromkeys(k for k, _ in jobs):
        args = next(a for k, a in jobs if k == kind)
        table[kind](*args[:4], 0, *args[5:])
    with multiprocessing.get_context(pool_start_method()).Pool(min(workers, len(jobs))) as pool:
        yield from pool.imap(functools.partial(_run_job, kernels=kernels), jobs, chunksize=1)


def _key(kind: str, **kw) -> str:
    text = json.dumps({"kind": kind, "version": SIM_VERSION, "chunk": CHUNK, **kw}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _cache_load(key: str, cache: bool):
    path = cache_dir() / "scatter" / f"{key}.npz"
    if not cache or not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return None  # a damaged cache entry is recomputed


def _cache_store(key: str, cache: bool, arrays: dict) -> None:
    if not cache:
        return
    from cdrf_bake.core.files import atomic_path

    folder = cache_dir() / "scatter"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(folder / f"{key}.npz") as tmp:
            np.savez(tmp, **arrays)
    except Exception:  # noqa: BLE001 - a cache that cannot be written only costs time
        pass


@dataclass(frozen=True)
class SphereSpec:
    """One sphere run: radius (m), sigma_s, sigma_a (1/m), g, eta."""

    radius_m: float
    sigma_s: float
    sigma_a: float
    g: float = 0.0
    eta: float = 1.3


def simulate_spheres(specs: list[SphereSpec], photons: int, seed: int = 1, *, bins: int = DEFAULT_BINS,
                     cone_deg: float = 5.0, workers: int = 1, cache: bool = True,
                     on_done=None) -> list[SphereTally]:
    """Run every sphere of ``specs`` with ``photons`` photons each; chunks of all runs share
    one pool of ``workers`` processes.  ``on_done(i)`` is called as run ``i`` is done (cached runs first).
    """
    photons = int(photons)
    if not 1 <= bins <= 3600:
        raise InputError(f"bins must be in [1, 3600] (got {bins})")
    for s in specs:
        _check(s.sigma_s, s.sigma_a, s.g, s.eta, photons, s.radius_m)
    out: list[SphereTally | None] = [None] * len(specs)
    keys, todo = [], []
    for i, s in enumerate(specs):
        key = _key("sphere", **asdict(s), photons=photons, seed=seed, bins=bins, cone_deg=cone_deg)
        keys.append(key)
        hit = _cache_load(key, cache)
        if hit is not None:
            out[i] = _sphere_result(s, photons, seed, bins, cone_deg, hit, cached=True)
            if on_done:
                on_done(i)
        else:
            todo.append(i)
    cone_cos = math.cos(math.radians(cone_deg))
    # every chunk of every run goes through one pool, so small runs use all workers too
    jobs, owner = [], []
    for i in todo:
        sp = specs[i]
        for m, cs in _chunks(photons, seed):
            jobs.append(("sphere", (sp.sigma_s * sp.radius_m, sp.sigma_a * sp.radius_m, sp.g, sp.eta, m, cs, bins,
                                    cone_cos)))
            owner.append(i)
    parts: dict[int, list] = {i: [] for i in todo}
    busy = {i: 0.0 for i in todo}
    for k, (res, sec) in enumerate(_imap(jobs, workers)):
        i = owner[k]
        parts[i].append(res)
        busy[i] += sec
        if k + 1 == len(jobs) or owner[k + 1] != i:  # run i complete
            arrays = _sum_in_order(parts.pop(i))
            arrays["seconds"] = np.array(busy[i])
            _cache_store(keys[i], cache, arrays)
            out[i] = _sphere_result(specs[i], photons, seed, bins, cone_deg, arrays, cached=False)
            if on_done:
                on_done(i)
    return out  # type: ignore[return-value]


def _sum_in_order(parts) -> dict:
    """Add chunk results in chunk order (a fixed order makes the float sums reproducible)."""
    names = ("s1", "s2", "s0", "cone_f", "cone_b", "tot")
    acc = {n: np.array(parts[0][j], dtype=np.float64) for j, n in enumerate(names)}
    for p in parts[1:]:
        for j, n in enumerate(names):
            acc[n] = acc[n] + p[j]
    return acc


def _sphere_result(s: SphereSpec, n: int, seed: int, bins: int, cone_deg: float, a: dict, cached: bool):
    edges = np.linspace(0.0, np.pi, bins + 1)
    dcos = np.cos(edges[:-1]) - np.cos(edges[1:])
    # photon power pi r^2 / n over the ring area 2 pi r^2 dcos
    scale = 1.0 / (2.0 * n * dcos)
    mean = a["s1"] / n
    var = np.maximum(a["s2"] / n - mean**2, 0.0) / n
    # radiance = cone flux / (ring area x projected solid angle): a cone of half-angle c about
    # +-l above the horizon has int (w.n) dw = pi sin^2 c |n_z|, and |n_z| is averaged over the
    # ring's area (exact for rings farther than c from the terminator)
    ca, cb = np.cos(edges[:-1]), np.cos(edges[1:])
    proj = np.pi * math.sin(math.radians(cone_deg)) ** 2
    mean_f = (np.maximum(ca, 0) ** 2 - np.maximum(cb, 0) ** 2) / (2 * dcos)
    mean_b = (np.maximum(-cb, 0) ** 2 - np.maximum(-ca, 0) ** 2) / (2 * dcos)
    rad_f = np.where(mean_f > 1e-9, a["cone_f"] * scale / (proj * np.maximum(mean_f, 1e-9)), 0.0)
    rad_b = np.where(mean_b > 1e-9, a["cone_b"] * scale / (proj * np.maximum(mean_b, 1e-9)), 0.0)
    t = a["tot"] / n
    return SphereTally(
        radius_m=s.radius_m, sigma_s=s.sigma_s, sigma_a=s.sigma_a, g=s.g, eta=s.eta, photons=n, seed=seed,
        edges=edges, exitance=a["s1"] * scale, exitance_se=np.sqrt(var) * n * scale, ballistic=a["s0"] * scale,
        radiance_front=rad_f, radiance_back=rad_b, cone_deg=cone_deg,
        specular=float(t[0]), entered=float(t[1]), exited=float(t[2]), absorbed=float(t[3]),
        collisions=float(t[4]), seconds=float(a["seconds"]), cached=cached)


def simulate_sphere(radius_m: float, sigma_s: float, sigma_a: float, g: float = 0.0, eta: float = 1.3,
                    photons: int = 1_000_000, seed: int = 1, **kw) -> SphereTally:
    """One sphere; see :func:`simulate_spheres`.  sigma_s, sigma_a in 1/m, radius in m."""
    return simulate_spheres([SphereSpec(radius_m, sigma_s, sigma_a, g, eta)], photons, seed, **kw)[0]


def flat_reflectance(sigma_s: float, sigma_a: float, g: float = 0.0, eta: float = 1.3, photons: int = 400_000,
                     seed: int = 1, *, workers: int = 1, cache: bool = True) -> FlatTally:
    """Rd of the half-space at normal incidence (entry Fresnel loss included), with its error.

    This is the flat surface's colour, the albedo the shader multiplies f by, and the default
    normalization of the fit.  Only sigma * length matters, so units cancel.
    """
    photons = int(photons)
    _check(sigma_s, sigma_a, g, eta, photons)
    key = _key("half_space", sigma_s=sigma_s, sigma_a=sigma_a, g=g, eta=eta, photons=photons, seed=seed)
    a = _cache_load(key, cache)
    cached = a is not None
    if a is None:
        # scale to sigma_t = 1: only the ratio matters in a half-space
        st = sigma_s + sigma_a
        runs = list(_imap([("half_space", (sigma_s / st, sigma_a / st, g, eta, m, cs))
                           for m, cs in _chunks(photons, seed)], workers))
        parts = [r for r, _ in runs]
        acc = np.array(parts[0][0], dtype=np.float64)
        tot = np.array(parts[0][1], dtype=np.float64)
        for p in parts[1:]:
            acc, tot = acc + p[0], tot + p[1]
        a = {"acc": acc, "tot": tot, "seconds": np.array(sum(sec for _, sec in runs))}
        _cache_store(key, cache, a)
    n = photons
    mean = a["acc"][0] / n
    se = math.sqrt(max(a["acc"][1] / n - mean**2, 0.0) / n)
    t = a["tot"] / n
    return FlatTally(sigma_s=sigma_s, sigma_a=sigma_a, g=g, eta=eta, photons=n, seed=seed, reflectance=float(mean),
                     reflectance_se=se, specular=float(t[0]), entered=float(t[1]), exited=float(t[2]),
                     absorbed=float(t[3]), collisions=float(t[4]), seconds=float(a["seconds"]), cached=cached)


# --------------------------------------------------------------------------- analytic checks

def dipole_reflectance(sigma_s_prime: float, sigma_a: float, eta: float = 1.3) -> float:
    """Total diffuse reflectance Rd of the dipole model (Jensen et al. 2001, eq. 5 integrated).

    A sanity check for high albedo only: measured 0.6 % from the simulator for marble but 7 %
    low at albedo 0.91 (docs/design/fit-research.md); the fit normalizes by the simulator's Rd.
    """
    a = sigma_s_prime / (sigma_s_prime + sigma_a)
    fdr = -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
    big_a = (1 + fdr) / (1 - fdr)
    s = math.sqrt(3 * (1 - a))
    return 0.5 * a * (1 + math.exp(-4.0 / 3.0 * big_a * s)) * math.exp(-s)


def chandrasekhar_reflectance(albedo: float, nodes: int = 200) -> float:
    """Exact diffuse reflectance of an index-matched isotropic half-space at normal incidence.

    R = 1 - H(1) sqrt(1 - albedo), H Chandrasekhar's H-function for isotropic scattering,
    solved by fixed-point iteration on Gauss-Legendre nodes.  The independent oracle for
    :func:`flat_reflectance` at eta = 1, g = 0.
    """
    x, w = np.polynomial.legendre.leggauss(nodes)
    mu, wt = 0.5 * (x + 1.0), 0.5 * w
    h = np.ones_like(mu)
    for _ in range(2000):
        # 1/H(mu) = sqrt(1 - a) + (a/2) int mu' H(mu') / (mu + mu') dmu'
        new = 1.0 / (math.sqrt(1.0 - albedo) + 0.5 * albedo * ((wt * mu * h)[None, :] / (mu[:, None] + mu[None, :])).sum(1))
        if np.max(np.abs(new - h)) < 1e-14:
            h = new
            break
        h = new
    h1 = 1.0 / (math.sqrt(1.0 - albedo) + 0.5 * albedo * np.sum(wt * mu * h / (1.0 + mu)))
    return float(1.0 - h1 * math.sqrt(1.0 - albedo))

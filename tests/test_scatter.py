"""The reference simulator against exact results: energy bookkeeping, a lossless sphere, the
index-matched half-space (Chandrasekhar's H-function), the dipole, the flat-surface limit."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from cdrf_bake.physics import scatter as S
from cdrf_bake.core.errors import InputError

# marble, Jensen et al. 2001: sigma_s', sigma_a per channel in 1/mm
MARBLE_S, MARBLE_A = (2.19, 2.62, 3.00), (0.0021, 0.0041, 0.0071)
R_S, R_A = MARBLE_S[0] * 1e3, MARBLE_A[0] * 1e3  # red, 1/m


def chandrasekhar_by_quadrature(albedo: float) -> float:
    """1 - H(1) sqrt(1 - a) with H from its integral representation (not the iteration)."""
    def integrand(t):
        return math.log(1.0 - albedo * math.atan(t) / t) / (1.0 + t * t) if t > 0 else math.log(1.0 - albedo)
    v, _ = quad(integrand, 0.0, np.inf, limit=500)
    return 1.0 - math.exp(-v / math.pi) * math.sqrt(1.0 - albedo)


def test_energy_is_conserved_per_photon():
    t = S.simulate_sphere(4e-3, R_S, R_A, photons=20_000, cache=False)
    assert t.entered + t.specular == pytest.approx(1.0, abs=1e-12)
    assert t.exited + t.absorbed == pytest.approx(t.entered, abs=1e-12)
    # the tallies integrate to what exited: M is exitance per unit area over the beam's irradiance
    ring = 2.0 * np.diff(-np.cos(t.edges))  # ring area / (pi r^2)
    assert np.sum((t.exitance + t.ballistic) * ring) == pytest.approx(t.exited, rel=1e-12)
    assert 0.85 < t.exited < 1.0 and t.collisions > 5


def test_non_absorbing_sphere_returns_all_the_light():
    t = S.simulate_sphere(2e-3, R_S, 0.0, photons=20_000, cache=False)
    assert t.absorbed == 0.0
    assert t.exited == pytest.approx(t.entered, rel=1e-13)
    # specular loss at entry is Fresnel averaged over the disk, eta = 1.3: ~6.6 %
    assert 0.05 < t.specular < 0.08


@pytest.mark.parametrize("albedo", [0.5, 0.9, 0.99])
def test_half_space_matches_chandrasekhar(albedo):
    exact = chandrasekhar_by_quadrature(albedo)
    assert S.chandrasekhar_reflectance(albedo) == pytest.approx(exact, abs=1e-10)
    f = S.flat_reflectance(albedo, 1.0 - albedo, g=0.0, eta=1.0, photons=200_000, cache=False)
    assert abs(f.reflectance - exact) < 3.5 * f.reflectance_se, (f.reflectance, exact, f.reflectance_se)
    assert abs(f.reflectance / exact - 1) < 0.01


def test_flat_marble_is_near_the_dipole():
    # the dipole is a sanity check at high albedo (measured 0.6 % for marble)
    for c in range(3):
        f = S.flat_reflectance(MARBLE_S[c] * 1e3, MARBLE_A[c] * 1e3, eta=1.3, photons=100_000, cache=False)
        d = S.dipole_reflectance(MARBLE_S[c], MARBLE_A[c], 1.3)
        assert abs(f.reflectance / d - 1) < 0.015, (c, f.reflectance, d)


def test_large_sphere_exitance_is_the_flat_cosine():
    # 40 transport lengths: away from the terminator the sphere is a flat surface, M = Rd cos(theta)
    r = 40.0 / (R_S + R_A)
    t = S.simulate_sphere(r, R_S, R_A, photons=60_000, bins=18, cache=False)
    rd = S.flat_reflectance(R_S, R_A, photons=100_000, cache=False).reflectance
    th = t.theta
    sel = (th > math.radians(10)) & (th < math.radians(60))
    exact = rd * (np.sin(t.edges[1:]) ** 2 - np.sin(t.edges[:-1]) ** 2) / (2 * np.diff(-np.cos(t.edges)))
    z = (t.exitance[sel] - exact[sel]) / t.exitance_se[sel]
    assert np.all(np.abs(t.exitance[sel] / exact[sel] - 1) < 0.04), t.exitance[sel] / exact[sel]
    assert np.sqrt(np.mean(z**2)) < 3.0


def test_thin_sphere_light_is_mostly_ballistic():
    t = S.simulate_sphere(1e-3, 10.0, 0.0, eta=1.0, photons=20_000, cache=False)  # 0.01 mean free paths
    ring = 2.0 * np.diff(-np.cos(t.edges))
    ballistic = np.sum(t.ballistic * ring)
    assert ballistic > 0.97 * t.exited
    # index-matched: it leaves through the far hemisphere only
    assert np.sum(t.ballistic[t.theta < math.pi / 2]) == 0


def test_deterministic_and_independent_of_workers(tmp_path, monkeypatch):
    monkeypatch.setattr(S, "CHUNK", 10_000)
    a = S.simulate_sphere(2e-3, R_S, R_A, photons=30_000, seed=7, cache=False, workers=1)
    b = S.simulate_sphere(2e-3, R_S, R_A, photons=30_000, seed=7, cache=False, workers=2)
    c = S.simulate_sphere(2e-3, R_S, R_A, photons=30_000, seed=8, cache=False)
    assert np.array_equal(a.exitance, b.exitance) and a.absorbed == b.absorbed
    assert not np.array_equal(a.exitance, c.exitance)


def test_cache_returns_the_same_result(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    a = S.simulate_sphere(2e-3, R_S, R_A, photons=5_000, seed=3)
    b = S.simulate_sphere(2e-3, R_S, R_A, photons=5_000, seed=3)
    assert not a.cached and b.cached
    assert np.array_equal(a.exitance, b.exitance) and a.exited == b.exited
    files = list((tmp_path / "cdrf-bake" / "scatter").glob("*.npz"))
    assert len(files) == 1
    files[0].write_bytes(b"not an npz")  # a damaged entry is recomputed, not an error
    c = S.simulate_sphere(2e-3, R_S, R_A, photons=5_000, seed=3)
    assert not c.cached and np.array_equal(a.exitance, c.exitance)
    d = S.simulate_sphere(2e-3, R_S, R_A * 2, photons=5_000, seed=3)  # another key
    assert not d.cached


@pytest.mark.parametrize("kw", [dict(sigma_s=-1.0), dict(sigma_a=float("nan")), dict(g=1.0), dict(eta=0.9),
                                dict(photons=0), dict(radius_m=0.0), dict(sigma_s=0.0, sigma_a=0.0)])
def test_bad_arguments_are_input_errors(kw):
    args = dict(radius_m=1e-3, sigma_s=1000.0, sigma_a=1.0, photons=100)
    args.update(kw)
    with pytest.raises(InputError):
        S.simulate_sphere(args.pop("radius_m"), args.pop("sigma_s"), args.pop("sigma_a"), cache=False, **args)


def test_henyey_greenstein_direction_and_symmetry():
    """Single scattering in a thin index-matched sphere: HG(g) about -z is HG(-g) about +z, and the
    scattering points are symmetric in z, so M_g(theta) = M_-g(pi - theta) (double scattering,
    ~1 % here, breaks it slightly); forward scattering (g > 0) sends the light out the far side."""
    kw = dict(eta=1.0, photons=150_000, bins=18, cache=False)
    fwd = S.simulate_sphere(1e-3, 20.0, 0.0, g=0.7, **kw)  # sigma_s r = 0.02
    bwd = S.simulate_sphere(1e-3, 20.0, 0.0, g=-0.7, **kw)
    iso = S.simulate_sphere(1e-3, 20.0, 0.0, g=0.0, **kw)
    ring = 2.0 * np.diff(-np.cos(fwd.edges))
    far = fwd.theta > math.pi / 2

    def far_share(t):
        return np.sum((t.exitance * ring)[far]) / np.sum(t.exitance * ring)

    assert far_share(fwd) > 0.75 and far_share(bwd) < 0.25 and abs(far_share(iso) - 0.5) < 0.02
    se = np.hypot(fwd.exitance_se, bwd.exitance_se[::-1])
    diff = fwd.exitance - bwd.exitance[::-1]
    assert np.all(np.abs(diff) < 4 * se + 0.03 * fwd.exitance), diff / fwd.exitance


def test_kernels_close_over_nothing_so_numba_caches_them():
    """numba keys its disk cache on a pickle of a kernel's closure, and a dispatcher pickles with a
    per-process uuid: a kernel closing over another was compiled again in every process (2-3 s)."""
    k = S._kernels()
    for name in ("sphere", "half_space", "fresnel", "scatter_dir", "collide"):
        assert k[name].py_func.__closure__ is None, name

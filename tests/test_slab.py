"""The slab simulator (cdrf_bake.physics.slab) against closed forms and an exact transport solution.

Oracles (cdrf_bake.physics.slab_exact): the multiple-reflection series of a purely absorbing
layer (exact); the collision-density integral equation of an isotropically scattering layer
with Fresnel faces (exact to its reported discretisation error, ~1e-6; itself checked here
against energy conservation, Chandrasekhar's half-space reflectance, single scattering by
quadrature and the exact transport decay constant); diffusion theory (an approximation: tested
where it holds and shown to fail where it should).  Monte Carlo tolerances are 4 standard
errors of the run (z-scores), so a bias of ~1 % fails at these photon counts.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import expn

from cdrf_bake.core.errors import InputError
from cdrf_bake.physics import scatter as S
from cdrf_bake.physics import slab as SL
from cdrf_bake.physics import slab_exact as X

Z = 4.0  # Monte Carlo tolerance, standard errors


def run(tau, albedo, eta, photons, **kw):
    """A slab of optical thickness tau (d = 1 mm) with the given single-scattering albedo."""
    return SL.simulate_slab(1e-3, albedo * tau * 1e3, (1 - albedo) * tau * 1e3, eta=eta, photons=photons,
                            cache=False, **kw)


def zscore(mc, se, exact):
    return (mc - exact) / se


# --------------------------------------------------------------------------- bookkeeping

def test_energy_is_conserved_per_photon_and_the_tallies_add_up():
    t = run(2.0, 0.95, 1.4, 20_000, rho_max=1e6)
    assert t.entered + t.specular == pytest.approx(1.0, abs=1e-12)
    assert t.exited + t.absorbed == pytest.approx(t.entered, abs=1e-12)
    parts = t.reflectance + t.reflectance_unscattered + t.transmittance + t.transmittance_unscattered
    assert parts == pytest.approx(t.exited, rel=1e-12)
    assert t.total_reflectance + t.total_transmittance == pytest.approx(t.exited, rel=1e-12)
    # the angular tallies integrate to the scattered light (bins of projected solid angle pi / bins)
    assert np.sum(t.radiance_transmitted) * math.pi / len(t.radiance_transmitted) == pytest.approx(t.transmittance,
                                                                                                   rel=1e-12)
    assert np.sum(t.radiance_reflected) * math.pi / len(t.radiance_reflected) == pytest.approx(t.reflectance, rel=1e-12)
    # the PSF integrates to the scattered transmittance when its range holds every photon
    ring = math.pi * np.diff(t.rho_edges_m ** 2)
    assert np.sum(t.psf_transmitted * ring) == pytest.approx(t.transmittance, rel=1e-12)


def test_non_absorbing_slab_returns_all_the_light():
    t = run(1.0, 1.0, 1.3, 20_000)
    assert t.absorbed == 0.0
    assert t.total_reflectance + t.total_transmittance == pytest.approx(t.entered, rel=1e-13)


def test_deterministic_independent_of_workers_and_cached(tmp_path, monkeypatch):
    monkeypatch.setattr(S, "CHUNK", 10_000)
    a = run(2.0, 0.9, 1.3, 30_000, seed=7, workers=1)
    b = run(2.0, 0.9, 1.3, 30_000, seed=7, workers=2)
    c = run(2.0, 0.9, 1.3, 30_000, seed=8)
    assert np.array_equal(a.radiance_transmitted, b.radiance_transmitted) and a.absorbed == b.absorbed
    assert a.transmittance == b.transmittance and a.reflectance == b.reflectance
    assert a.transmittance != c.transmittance
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    kw = dict(photons=5_000, seed=3)
    d = SL.simulate_slab(1e-3, 900.0, 100.0, **kw)
    e = SL.simulate_slab(1e-3, 900.0, 100.0, **kw)
    assert not d.cached and e.cached
    assert d.transmittance == e.transmittance and np.array_equal(d.radiance_reflected, e.radiance_reflected)
    assert len(list((tmp_path / "cdrf-bake" / "scatter").glob("*.npz"))) == 1
    assert not SL.simulate_slab(2e-3, 900.0, 100.0, **kw).cached  # thickness is in the key


@pytest.mark.parametrize("kw", [dict(thickness_m=0.0), dict(thickness_m=float("inf")), dict(sigma_s=-1.0),
                                dict(eta=0.9), dict(g=1.0), dict(photons=0), dict(bins=0), dict(rho_max=0.0)])
def test_bad_arguments_are_input_errors(kw):
    args = dict(thickness_m=1e-3, sigma_s=1000.0, sigma_a=1.0, photons=100, cache=False)
    args.update(kw)
    with pytest.raises(InputError):
        SL.simulate_slab(args.pop("thickness_m"), args.pop("sigma_s"), args.pop("sigma_a"), **args)


# --------------------------------------------------------------------------- purely absorbing: exact

@pytest.mark.parametrize("tau, eta", [(1.0, 1.3), (0.5, 2.5)])
def test_absorbing_slab_is_the_multiple_reflection_series(tau, eta):
    r_exact, t_exact = X.absorbing_slab(tau, eta)
    f = ((eta - 1) / (eta + 1)) ** 2  # normal incidence
    e = math.exp(-tau)
    assert t_exact == pytest.approx((1 - f) ** 2 * e / (1 - f * f * e * e), rel=1e-14)
    t = SL.simulate_slab(1e-3, 0.0, tau * 1e3, eta=eta, photons=200_000, cache=False)
    assert t.specular == pytest.approx(f, rel=1e-12)
    assert t.transmittance == 0.0 and t.reflectance == 0.0  # nothing scatters
    assert abs(zscore(t.transmittance_unscattered, t.transmittance_unscattered_se, t_exact)) < Z
    assert abs(zscore(t.reflectance_unscattered, t.reflectance_unscattered_se, r_exact)) < Z
    assert abs(t.transmittance_unscattered / t_exact - 1) < 0.01


# --------------------------------------------------------------------------- the exact transport oracle

@pytest.mark.parametrize("eta", [1.0, 1.3])
def test_transport_oracle_conserves_energy(eta):
    f0 = ((eta - 1) / (eta + 1)) ** 2
    for tau in (0.5, 4.0):
        r = X.transport_slab(tau, 1.0, eta)
        total = r["reflectance"] + r["transmittance"] + r["reflectance_unscattered"] + r["transmittance_unscattered"]
        assert total == pytest.approx(1.0 - f0, abs=2e-5), (tau, total)
        assert r["error"] < 5e-5  # the estimate (change of the extrapolation) is pessimistic: 4x the real one here


def test_transport_oracle_limits():
    # thick: the index-matched half-space, Chandrasekhar's H-function (an independent method)
    for albedo in (0.5, 0.9):
        r = X.transport_slab(30.0, albedo, 1.0, cells=400)
        assert r["reflectance"] == pytest.approx(S.chandrasekhar_reflectance(albedo), abs=2e-4)
    # weak scattering: single scattering, R = albedo int_0^b e^-t E2(t) / 2 dt, by quadrature
    albedo, b = 1e-4, 1.5
    single_r = quad(lambda t: math.exp(-t) * expn(2, t) / 2, 0, b)[0]
    single_t = quad(lambda t: math.exp(-t) * expn(2, b - t) / 2, 0, b)[0]
    r = X.transport_slab(b, albedo, 1.0)
    assert r["reflectance"] / albedo == pytest.approx(single_r, rel=2e-4)
    assert r["transmittance"] / albedo == pytest.approx(single_t, rel=2e-4)
    # deep inside, its transmittance decays with the exact transport constant
    for albedo in (0.9, 0.99):
        t1, t2 = (X.transport_slab(d, albedo, 1.3)["transmittance"] for d in (20.0, 25.0))
        assert math.log(t1 / t2) / 5.0 == pytest.approx(X.transport_decay(albedo), rel=2e-3)


def test_transport_decay_root():
    for albedo in (0.3, 0.9, 0.999):
        nu = X.transport_decay(albedo)
        assert albedo / (2 * nu) * math.log((1 + nu) / (1 - nu)) == pytest.approx(1.0, abs=1e-12)
    assert X.transport_decay(0.999) == pytest.approx(math.sqrt(3 * 0.001), rel=1e-3)  # diffusion's limit


# --------------------------------------------------------------------------- Monte Carlo against the oracle

@pytest.mark.parametrize("tau, albedo, eta", [
    (1.0, 1.0, 1.0),   # the conservative index-matched slab: T + R = 1
    (1.0, 0.9, 1.3),   # a thin part of a translucent material
    (0.3, 0.99, 1.5),  # thinner, mostly ballistic, strong internal reflection
])
def test_slab_matches_exact_transport(tau, albedo, eta):
    t = run(tau, albedo, eta, 200_000)
    ex = X.transport_slab(tau, albedo, eta)
    for k in ("reflectance", "transmittance", "reflectance_unscattered", "transmittance_unscattered"):
        if ex[k] == 0.0:
            assert getattr(t, k) == 0.0
            continue
        z = zscore(getattr(t, k), getattr(t, k + "_se"), ex[k])
        assert abs(z) < Z, (k, getattr(t, k), ex[k], z)
    if albedo == 1.0:
        assert t.total_reflectance + t.total_transmittance == pytest.approx(1.0 - t.specular, rel=1e-13)
    for side in ("reflected", "transmitted"):
        z = zscore(getattr(t, "radiance_" + side), getattr(t, f"radiance_{side}_se"), ex["radiance_" + side])
        assert math.sqrt(np.mean(z**2)) < 1.6 and np.abs(z).max() < 4.5, (side, z)


# --------------------------------------------------------------------------- diffusion theory

def test_diffusion_slab_reduces_to_its_limits():
    for c in ((2.19, 0.0021), (1.0, 0.1)):
        r, _ = X.diffusion_slab(*c, 1e4, 1.3)
        assert r == pytest.approx(S.dipole_reflectance(*c, 1.3), rel=1e-12)
    r, t = X.diffusion_slab(1.0, 0.0, 5.0, 1.0)
    fdr = X._fdr(1.0)
    zb = 2 * (1 + fdr) / (1 - fdr) / 3
    assert t == pytest.approx((1 + zb) / (5 + 2 * zb), rel=1e-12) and r + t == pytest.approx(1.0, rel=1e-12)


def test_thick_slab_reflects_as_the_half_space():
    # 20 mean free paths at albedo 0.9: T ~ 3e-5, so R is the half-space's
    t = run(20.0, 0.9, 1.3, 100_000)
    f = S.flat_reflectance(0.9, 0.1, eta=1.3, photons=100_000, cache=False)
    se = math.hypot(t.total_reflectance_se, f.reflectance_se)
    assert abs(t.total_reflectance - f.reflectance) < Z * se, (t.total_reflectance, f.reflectance, se)
    assert abs(zscore(t.total_reflectance, t.total_reflectance_se, X.transport_slab(20.0, 0.9, 1.3)["reflectance"])) < Z
    # the dipole is 4.7 % high at this albedo (its Rd is a high-albedo approximation)
    assert X.diffusion_slab(0.9, 0.1, 20.0, 1.3)[0] / f.reflectance == pytest.approx(1.047, abs=0.015)


def test_transmittance_decays_as_diffusion_predicts_at_high_albedo():
    """albedo 0.99, 8 and 16 mfp: T within 2 % of the diffusion slab (measured 0.6 %), decay
    constant within 3 % of sigma_tr = sqrt(3 sigma_a sigma_t')."""
    ts = [run(d, 0.99, 1.3, 60_000) for d in (8.0, 16.0)]
    for d, t in zip((8.0, 16.0), ts):
        diff = X.diffusion_slab(0.99, 0.01, d, 1.3)[1]
        assert abs(t.total_transmittance / diff - 1) < 0.02 + Z * t.total_transmittance_se / diff, (d, t, diff)
    k, k_se = _slope(ts, 8.0)
    assert abs(k / math.sqrt(3 * 0.01) - 1) < 0.03 + Z * k_se / k, (k, k_se)


def test_diffusion_fails_thin_or_at_low_albedo():
    """Where diffusion theory does not hold, the simulator follows the exact solution instead:
    albedo 0.9 decays at 0.522 / mfp (exact 0.522; diffusion's sigma_tr 0.548, 5 % fast), and a
    one-mfp slab transmits half of diffusion's T."""
    ts = [run(d, 0.9, 1.3, 100_000) for d in (3.0, 6.0)]
    k, k_se = _slope(ts, 3.0)
    ex = [X.transport_slab(d, 0.9, 1.3) for d in (3.0, 6.0)]
    k_exact = math.log((ex[0]["transmittance"] + ex[0]["transmittance_unscattered"])
                       / (ex[1]["transmittance"] + ex[1]["transmittance_unscattered"])) / 3.0
    assert abs(k - k_exact) < Z * k_se
    sigma_tr = math.sqrt(3 * 0.1)  # diffusion's decay is measurably wrong here
    assert sigma_tr - k > Z * k_se and sigma_tr / k > 1.03, (k, k_se)
    thin = run(1.0, 0.9, 1.3, 20_000)
    assert X.diffusion_slab(0.9, 0.1, 1.0, 1.3)[1] / thin.transmittance > 2.0


def _slope(ts, step):
    """Decay constant (1/mfp) between two slabs ``step`` mfp apart, with its standard error."""
    a, b = ts
    k = math.log(a.total_transmittance / b.total_transmittance) / step
    se = math.hypot(a.total_transmittance_se / a.total_transmittance,
                    b.total_transmittance_se / b.total_transmittance) / step
    return k, se

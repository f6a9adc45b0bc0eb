"""The profile models of physics/fit_profile.py: a known profile (two Gaussians, an albedo factor, a
transmission) is recovered from data made by evaluating it; the Profile a fit writes shades the spheres as
the fit says; the choice of model follows the stated targets."""

import math

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import Profile, reflectance
from cdrf_bake.model.transmission import Transmission
from cdrf_bake.physics import fit as F
from cdrf_bake.physics import fit_profile as FP

RADII = (1e-3, 2e-3, 4e-3, 8e-3)
FLAT = (0.8, 0.5, 0.3)


def _data(per_channel, radii=RADII, bins=60):
    """Ring-averaged exitance of a known model, computed from its definition (not through fit_profile):
    per channel (sigmas, weights, albedo per radius, (tau, ell, p) or None)."""
    edges = np.linspace(0.0, math.pi, bins + 1)
    u = (np.arange(8) + 0.5) / 8
    t = edges[:-1, None] + np.diff(edges)[:, None] * u[None, :]
    w = np.sin(t) / np.sin(t).sum(axis=1, keepdims=True)
    values = []
    for i, r in enumerate(radii):
        cols = []
        for c, (sig, wts, alb, tr) in enumerate(per_channel):
            f = alb[i] * sum(wk * reflectance(t, s / r) for s, wk in zip(sig, wts))
            if tr is not None:
                tau, ell, p = tr
                f = f + tau * math.exp(-2 * r / ell) * np.maximum(-np.cos(t), 0.0) ** p
            cols.append(FLAT[c] * (f * w).sum(axis=1))
        values.append(np.stack(cols, axis=1))
    centres = 0.5 * (edges[:-1] + edges[1:])
    return F.Reference(tuple(radii), tuple(centres for _ in radii), tuple(values), FLAT,
                       edges=tuple(edges for _ in radii), source="synthetic profile")


TRUTH = [((0.8e-3, 4e-3), (0.8, 0.2), (0.9, 0.93, 0.97, 1.0), (0.2, 6e-3, 1.3)),
         ((0.5e-3, 2.5e-3), (0.6, 0.4), (1.3, 1.2, 1.1, 1.02), (0.5, 3e-3, 0.8)),
         ((0.3e-3, 1.0e-3), (0.5, 0.5), (1.6, 1.4, 1.2, 1.05), (1.2, 1.5e-3, 2.0))]


@pytest.fixture(scope="module")
def recovered():
    ref = _data(TRUTH)
    res = F.fit(ref, "flat", models=("cdrf", "two_gaussian"))
    return FP.add_profiles(res, "truth", kinds=("cdrf+albedo+transmission", "two+albedo+transmission")), ref


def test_a_known_profile_is_recovered(recovered):
    res, _ = recovered
    for c, (sig, wts, alb, (tau, ell, p)) in enumerate(TRUTH):
        m = res.fits[c]["two+albedo+transmission"]
        assert m.rms < 2e-4, (c, m.rms)
        t = m.extra
        np.testing.assert_allclose(t["albedo"], alb, rtol=5e-3)
        np.testing.assert_allclose(t["sigmas_m"], sig, rtol=0.03)
        np.testing.assert_allclose(t["weights"], wts, atol=0.02)
        tr = t["transmission"]
        assert tr["tau"] * math.exp(-2 * RADII[0] / tr["ell_m"]) == pytest.approx(tau * math.exp(-2 * RADII[0] / ell),
                                                                                    rel=0.03)
        assert tr["ell_m"] == pytest.approx(ell, rel=0.05) and tr["power"] == pytest.approx(p, rel=0.05)
        # one Gaussian cannot be this profile: the simpler model's error is far larger
        assert res.fits[c]["cdrf+albedo+transmission"].rms > 10 * m.rms


def test_the_written_profile_shades_the_spheres_as_the_fit_says(recovered):
    """The Profile assembled from the per-channel fits (each channel's Gaussians, albedo knots at 1/r,
    transmission) reproduces every fitted figure when evaluated on the spheres."""
    res, ref = recovered
    for kind in ("cdrf+albedo+transmission", "two+albedo+transmission"):
        prof = res.profiles[kind]
        back = Profile.from_dict(prof.to_dict())
        assert back == prof and not prof.is_single and prof.transmission is not None
        for i, r in enumerate(ref.radii_m):
            t, w = F._samples(ref, i)
            model = (FP.on_sphere(prof, t.ravel(), r).reshape(t.shape + (3,)) * w[..., None]).sum(axis=1)
            for c in range(3):
                rms = float(np.sqrt(np.mean((ref.values[i][:, c] / FLAT[c] - model[:, c]) ** 2)))
                assert rms == pytest.approx(res.fits[c][kind].rms_per_radius[i], rel=1e-6, abs=1e-9), (kind, i, c)


def test_the_choice_follows_the_targets(recovered):
    res, _ = recovered
    # the cheapest tier within the targets, and in it the most accurate: with the transmission (no model
    # without it reaches this dark side), one Gaussian is within RMS 0.05 of this two-Gaussian truth too, but
    # two cost the shader the same
    assert FP.meets(res, "cdrf+albedo+transmission", res.dark_counts)
    assert res.best == "two+albedo+transmission"
    assert max(f[res.best].rms for f in res.fits) <= FP.TARGET_RMS
    assert not FP.meets(res, "cdrf", res.dark_counts) and not FP.meets(res, "two_gaussian", res.dark_counts)
    # a channel's dark side counts where it holds over 1 % of its peak
    assert all(any(c) for c in res.dark_counts)


def test_albedo_factor_is_what_a_scale_per_radius_fits():
    """cdrf+albedo with sigma0 fixed by the data is the free-scale fit: data of one Gaussian times a known
    brightness per radius give that brightness back exactly."""
    alb = (1.5, 1.3, 1.1, 1.0)
    ref = _data([((2e-3,), (1.0,), alb, None)] * 3)
    res = FP.add_profiles(F.fit(ref, "flat", models=("cdrf", "two_gaussian")), "x", kinds=("cdrf+albedo",))
    m = res.fits[0]["cdrf+albedo"]
    assert m.rms < 1e-6
    np.testing.assert_allclose(m.scale, alb, rtol=1e-5)
    np.testing.assert_allclose(res.profiles["cdrf+albedo"].albedo_factor(1 / np.array(RADII))[:, 0], alb, rtol=1e-5)
    assert res.fits[0]["cdrf"].rms > 0.05  # without the factor one Gaussian misses the brightness


def test_other_normalizations_fit_no_profile():
    ref = _data([((2e-3,), (1.0,), (1.0,) * 4, None)] * 3)
    res = FP.add_profiles(F.fit(ref, "free", models=("cdrf",)), "x")
    assert res.profiles == {} and res.best is None


@pytest.mark.parametrize("bad", [dict(tau=(-1, 0, 0)), dict(ell_m=(0, 1, 1)), dict(power=(0.0, 1, 1)),
                                 dict(tau=(1, 1))])
def test_transmission_rejects_what_a_shader_cannot_evaluate(bad):
    good = dict(tau=(0.1, 0.1, 0.1), ell_m=(1e-3,) * 3, power=(1.0,) * 3)
    with pytest.raises(InputError):
        Transmission(**(good | bad))


def test_transmission_is_zero_on_the_lit_side_and_decays_with_thickness():
    t = Transmission((0.5, 0.2, 0.1), (2e-3, 1e-3, 5e-4), (1.0, 2.0, 0.5))
    assert np.all(t.evaluate(1e-3, [0.0, 0.5, 1.0]) == 0)
    back = t.evaluate([0.0, 1e-3, 4e-3], -1.0)
    np.testing.assert_allclose(back[0], (0.5, 0.2, 0.1))
    np.testing.assert_allclose(back[2] / back[1], np.exp(-3e-3 / np.array((2e-3, 1e-3, 5e-4))), rtol=1e-12)

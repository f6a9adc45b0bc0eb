"""reflectance() against high-precision quadrature of its definition (tests/oracle.py)."""

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import DEON_SKIN, Profile, reflectance
from oracle import f_circle, f_line

SIGMAS = [0.0, 1e-12, 1e-8, 1e-4, 1e-2, 0.1, 0.3, 0.6, 0.999, 1.0, 1.001, 1.5, 2.2, 3.0, 5.0, 12.0, 50.0]
# Dense in theta, plus the terminator and the ends.
THETAS = np.unique(np.concatenate([np.linspace(0, np.pi, 17), np.pi / 2 + np.array([-1e-3, -1e-7, 1e-7, 1e-3])]))


@pytest.mark.parametrize("domain,oracle", [("line", f_line), ("circle", f_circle)])
def test_matches_quadrature_on_dense_grid(domain, oracle):
    got = reflectance(THETAS[None, :], np.array(SIGMAS)[:, None], domain)
    want = np.array([[oracle(t, s) for t in THETAS] for s in SIGMAS])
    err = np.abs(got - want)
    assert err.max() <= 1e-9, (domain, err.max(), np.unravel_index(err.argmax(), err.shape))


def test_oracle_rule_agrees_with_tanh_sinh():
    """The oracle's Gauss-Legendre rule (faster) against mpmath's default tanh-sinh, across regimes."""
    for t, s in ((0.3, 1e-4), (1.5707, 0.01), (2.16, 0.1), (0.9, 0.6), (2.5, 3.0), (1.0, 50.0)):
        assert abs(f_line(t, s) - f_line(t, s, method="tanh-sinh")) < 1e-20, (t, s)
    for t, s in ((3.0, 0.5), (0.4, 2.2)):
        assert abs(f_circle(t, s) - f_circle(t, s, method="tanh-sinh")) < 1e-20, (t, s)


def test_exact_clamped_cosine_at_zero_sigma():
    t = np.linspace(-4, 4, 1001)
    for domain in ("line", "circle"):
        want = np.maximum(np.cos(t), 0) if domain == "circle" else np.where(np.abs(t) <= np.pi / 2, np.maximum(np.cos(t), 0), 0)
        np.testing.assert_allclose(reflectance(t, 0.0, domain), want, rtol=0, atol=1e-15)


def test_even_in_theta_and_broadcasts():
    t = np.linspace(0, np.pi, 7)[:, None]
    s = np.array([0.0, 0.3, 2.0])[None, :]
    for domain in ("line", "circle"):
        a, b = reflectance(t, s, domain), reflectance(-t, s, domain)
        assert a.shape == (7, 3)
        assert np.array_equal(a, b)


def test_circle_conserves_energy_and_tends_to_one_over_pi():
    t = np.linspace(-np.pi, np.pi, 4001)[:-1]
    for s in (0.0, 0.3, 1.0, 3.0):
        mean = reflectance(t, s, "circle").mean()
        assert abs(mean - 1 / np.pi) < 1e-6, (s, mean)
    assert abs(reflectance(0.7, 1e3, "circle") - 1 / np.pi) < 1e-15
    # the line domain loses what leaks past |theta| = pi: f -> 0
    assert reflectance(0.0, 1e6, "line") < 1e-6


def test_finite_and_in_range_at_extremes():
    t = np.linspace(0, np.pi, 101)[:, None]
    s = np.array([0.0, 1e-300, 1e-12, 1e-3, 50.0, 1e3, 1e8])[None, :]
    for domain in ("line", "circle"):
        f = reflectance(t, s, domain)
        assert np.all(np.isfinite(f)) and f.min() >= 0 and f.max() <= 1


@pytest.mark.parametrize("bad", [-1e-9, -1.0, np.nan, np.inf])
def test_rejects_bad_sigma(bad):
    with pytest.raises(InputError):
        reflectance(0.5, bad)


def test_rejects_bad_domain_and_theta():
    with pytest.raises(InputError):
        reflectance(0.5, 0.1, domain="sphere")
    with pytest.raises(InputError):
        reflectance(np.nan, 0.1)


def test_profile_single_is_the_one_gaussian_cdrf():
    p = Profile.single((2e-3, 1e-3, 0.5e-3))
    t = np.linspace(0, np.pi, 9)
    kappa = 250.0
    rgb = p.reflectance(t, kappa)
    for c, s0 in enumerate((2e-3, 1e-3, 0.5e-3)):
        np.testing.assert_allclose(rgb[:, c], reflectance(t, s0 * kappa), rtol=0, atol=1e-15)
    # curvature sign does not change the blur width
    np.testing.assert_array_equal(p.reflectance(t, -kappa), rgb)


def test_deon_skin_profile_is_weighted_sum_against_quadrature():
    w = np.asarray(DEON_SKIN.weights)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    kappa = 1 / 5e-3  # 5 mm radius
    for theta in (0.3, 1.5, 2.2):
        got = DEON_SKIN.reflectance(theta, kappa)
        want = [sum(w[c, i] * f_line(theta, s * kappa) for i, s in enumerate(DEON_SKIN.sigmas_m)) for c in range(3)]
        np.testing.assert_allclose(got, want, atol=1e-9)
    assert abs(DEON_SKIN.max_sigma_m - np.sqrt(7.41) * 1e-3) < 1e-15


from hypothesis import given, settings
from hypothesis import strategies as st

_theta = st.floats(-10, 10, allow_nan=False)
_sigma = st.one_of(st.just(0.0), st.floats(1e-300, 1e4), st.floats(0, 5))


@settings(max_examples=300, deadline=None)
@given(_theta, _sigma)
def test_property_bounded_even_and_ordered(theta, sigma):
    line, circle = reflectance(theta, sigma, "line"), reflectance(theta, sigma, "circle")
    assert 0 <= line <= 1 and 0 <= circle <= 1
    assert reflectance(-theta, sigma) == line
    # the circle adds the wrapped images, all >= 0, to the line's value (within rounding)
    if abs(theta) <= np.pi:
        assert circle >= line - 1e-12
    # a blur never brightens the lobe's peak
    assert line <= reflectance(0.0, sigma) + 1e-15

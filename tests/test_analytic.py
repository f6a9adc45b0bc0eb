"""cdrf_analytic's Python mirror against the exact model; the GPU run is in test_gpu.py."""

import numpy as np
import pytest

from cdrf_bake.model import analytic
from cdrf_bake.model.cdrf import reflectance

X = np.linspace(-1, 1, 2001)
SIGMA_IN = np.unique(np.r_[0, 1e-7, 1e-6, 1e-5, np.geomspace(1e-4, 0.2, 100), np.linspace(0, 3, 601)])


@pytest.mark.parametrize("domain", ["line", "circle"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_error_within_stated_bound_in_range(domain, dtype):
    got = analytic.analytic(X[:, None], SIGMA_IN[None, :], domain, dtype)
    err = np.abs(got.astype(float) - reflectance(np.arccos(X)[:, None], SIGMA_IN[None, :], domain))
    assert err.max() <= analytic.MAX_ERROR[domain] <= 3e-3
    assert err.max() >= 0.5 * analytic.MAX_ERROR[domain]  # the stated figure is the measured one, not padding


def test_dense_across_the_terminator():
    x = np.linspace(-0.05, 0.05, 20001)
    s = np.r_[0, 1e-7, 1e-6, 1e-5, np.geomspace(1e-4, 0.2, 40)]
    err = np.abs(analytic.analytic(x[:, None], s[None, :], "line", np.float32) - reflectance(np.arccos(x)[:, None], s[None, :]))
    assert err.max() <= analytic.MAX_ERROR["line"]


def test_exact_at_zero_sigma():
    np.testing.assert_allclose(analytic.analytic(X, 0.0), np.maximum(X, 0), atol=1e-15)
    np.testing.assert_allclose(analytic.analytic(X, 0.0, dtype=np.float32), np.maximum(X, 0), atol=1e-7)


@pytest.mark.parametrize("domain", ["line", "circle"])
def test_every_sigma_is_finite_and_bounded(domain):
    s = np.r_[np.linspace(3, 10, 50), np.geomspace(10, 1e4, 30), 1e8, 3e38]
    got = analytic.analytic(X[:, None], s[None, :], domain, np.float32)
    assert np.all(np.isfinite(got)) and got.min() >= 0 and got.max() <= 1
    want = reflectance(np.arccos(X)[:, None], np.minimum(s, 1e8)[None, :], domain)
    assert np.abs(got - want).max() <= analytic.MAX_ERROR_ALL_SIGMA[domain]


def test_template_carries_the_coefficients_and_error():
    text = analytic.template("line")
    for c in analytic.COEFFS:
        assert analytic._lit(c) in text
    assert f"max abs error {analytic.MAX_ERROR['line']:.2g}" in text
    assert "float cdrf_analytic(float n_dot_l, float sigma)" in text
    assert "@" not in text

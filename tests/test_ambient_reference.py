"""The brute-force ambient reference and the ambient study (issue 21).

Oracles: a band-limited environment (bands 0-3, known coefficients), under which Funk-Hecke is exact:
E(n) = sum A_l(sigma) L_lm Y_lm(n) with A_l from cdrf_bake.model.ambient.zonal (a Fourier series /
Gauss-Legendre quadrature), while the brute force sums the closed-form kernel over the map's pixels --
two independent routes to one number.  The Lambert error of such an environment is known in closed form.
"""

from __future__ import annotations

import numpy as np
import pytest

from cdrf_bake.model import ambient, ambient_reference as R, sh
from cdrf_bake.studies import ambient as S

COEFFS = np.array([[2.0, 1.0, 0.5], [0.3, -0.2, 0.1], [0.6, 0.4, 0.2], [-0.1, 0.2, 0.05],
                   [0.2, 0.1, 0.0], [0.0, -0.15, 0.1], [0.35, 0.2, 0.1], [0.1, 0.0, -0.1], [-0.2, 0.1, 0.05],
                   [0.05, 0.0, 0.02], [0.0, 0.04, 0.0], [0.03, 0.0, -0.02], [0.08, 0.03, 0.0], [0.0, 0.0, 0.03],
                   [-0.04, 0.02, 0.0], [0.02, -0.03, 0.01]])


def _band_limited(height=64):
    dirs, _ = sh.equirect_directions(height, 2 * height)
    return sh.basis(dirs, 3) @ COEFFS          # (H, W, 3), may dip below 0: the maths does not mind


def _normals(n=200, seed=3):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("domain, sigma", [("line", (0.0, 0.3, 1.0)), ("line", (2.0, 5.0, 40.0)),
                                           ("circle", (0.0, 0.7, 3.0))])
def test_brute_force_matches_funk_hecke_on_a_band_limited_sky(domain, sigma):
    env, n = _band_limited(), _normals()
    want = ambient.shade_sh(COEFFS, n, sigma, domain)
    got = R.convolve(env, n, sigma, domain)
    scale = np.abs(want).mean(axis=0)
    assert (np.abs(got - want).max(axis=0) / scale).max() < 4e-4       # measured 1.5e-4
    # and the error is the map's quadrature, second order: half the pixel size, a quarter of the error
    finer = R.convolve(_band_limited(128), n, sigma, domain)
    assert (np.abs(finer - want).max(axis=0) / scale).max() < 0.35 * (np.abs(got - want).max(axis=0) / scale).max()


def test_per_point_sigma_matches_the_constant_sigma_route():
    env, n = _band_limited(32), _normals(50)
    sigma = np.tile([0.0, 0.4, 3.0], (50, 1))
    for domain in ("line", "circle"):
        a = R.convolve(env, n, sigma[0], domain)
        b = R.convolve_per_point(env, n, sigma, domain)
        assert np.abs(a - b).max() < 2e-4 * np.abs(a).mean()
    mixed = np.random.default_rng(0).uniform(0, 2, size=(50, 3))
    b = R.convolve_per_point(env, n, mixed)
    one = np.stack([R.convolve(env, n[i:i + 1], mixed[i])[0] for i in range(0, 50, 10)])
    assert np.abs(b[::10] - one).max() < 2e-4 * np.abs(one).mean()


def test_downsample_keeps_every_integral():
    env = np.random.default_rng(1).uniform(0, 5, size=(32, 64, 3))
    small = R.downsample(env, 4)
    _, big_omega = sh.equirect_directions(32, 64)
    _, small_omega = sh.equirect_directions(8, 16)
    assert np.allclose((env * big_omega[..., None]).sum((0, 1)), (small * small_omega[..., None]).sum((0, 1)),
                       rtol=1e-12)
    with pytest.raises(ValueError):
        R.downsample(env, 3)


def test_lambert_error_on_a_band_limited_sky_is_the_bands_shrinking():
    """Lambert uses A_l(0); the truth A_l(sigma): on a sky of bands 0 and 2 the difference is exact."""
    c = np.zeros((9, 3))
    c[0], c[6] = 1.0, 0.5
    dirs, _ = sh.equirect_directions(64, 128)
    env = sh.basis(dirs, 2) @ c
    rows = S.sphere_table(env, (0.002, 0.002, 0.002), radii_m=(0.002, 0.008), points=256,
                          methods=("lambert", "cdrf_sh2", "faceworks"))
    n = S.fibonacci_sphere(256)
    for row in rows:
        a, a0 = ambient.zonal(2, row["sigma"][0]), ambient.clamped_cosine(2)
        truth = sh.evaluate(c, n, a)[:, 0]
        lam = sh.evaluate(c, n, a0)[:, 0]
        want_max = np.abs(lam - truth).max() / np.abs(truth).mean()
        assert row["lambert"]["max"] == pytest.approx(want_max, rel=2e-2, abs=2e-3)
        assert row["cdrf_sh2"]["max"] < 2e-3                    # exact bands: only the map's quadrature
        assert row["faceworks"] == row["lambert"]               # a smooth sphere: the three normals coincide
    assert rows[0]["lambert"]["max"] > 0.2                      # sigma = 1: Lambert is far off


def test_faceworks_picks_one_normal_per_channel():
    c = np.zeros((9, 3))
    c[2] = 1.0                                                  # light from +z only (band 1)
    shade_n = np.array([[0.0, 0.0, 1.0]])
    blurred = np.array([[1.0, 0.0, 0.0]])
    got = S.faceworks(c, shade_n, blurred)[0]
    mid = np.array([0.3, 0, 0.7]) / np.linalg.norm([0.3, 0, 0.7])
    y1 = sh.CONSTANTS[2]
    assert got == pytest.approx([0.0, 2 * np.pi / 3 * y1 * mid[2], 2 * np.pi / 3 * y1], abs=1e-12)


def test_the_ambient_command_measures_the_spheres(capsys):
    import json

    from cdrf_bake.cli.main import main

    assert main(["ambient", "--env", "sky", "--env-height", "16", "--points", "128", "--radii", "1mm,16mm",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    small, big = out["rows"]
    assert small["radius_m"] == 0.001 and small["sigma"][0] == pytest.approx(2.165, abs=0.01)  # marble's red
    # the curvature-aware ambient beats Lambert and FaceWorks where the blur is wide; they are far off there
    assert small["cdrf_sh2"]["rms"] < 0.2 * small["lambert"]["rms"] and small["lambert"]["rms"] > 0.2
    assert small["faceworks"] == small["lambert"]
    assert big["cdrf_sh2"]["rms"] <= big["lambert"]["rms"] + 1e-3


@pytest.mark.parametrize("argv, message", [
    (["--radii", "0mm"], "--radii must be > 0"),
    (["--radii", "2"], "needs a unit"),
    (["--points", "3"], "--points"),
    (["--env-height", "5"], "--env-height"),
    (["--env", "nowhere.hdr"], "nowhere.hdr"),
    (["--material", "unobtainium"], "unknown material"),
])
def test_bad_ambient_flags_are_one_line(argv, message, capsys):
    from cdrf_bake.cli.main import main

    assert main(["ambient", "--env-height", "16", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_env_chain_writes_what_cdrf_ambient_env_samples(tmp_path, capsys):
    """The command's EXR, read back and looked up as the shader does, against the brute force."""
    import json

    from cdrf_bake.cli.main import main
    from cdrf_bake.io.envchain import read_chain
    from cdrf_bake.io.envmap import load_env
    from cdrf_bake.model import ambient_env

    out = tmp_path / "chain.exr"
    assert main(["env-chain", "sky", "-o", str(out), "--precision", "float", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["levels"] == 31 and info["texels"] == [130, 2046] and info["sigmas"][0] == 0.0
    chain = read_chain(out)
    env = R.downsample(load_env("sky").image, 2)                          # 64 x 128: the reference's cost
    n = _normals(60, seed=5)
    for sigma in ((0.0, 0.0, 0.0), (0.05, 0.4, 1.3), (3.0, 10.0, 45.0)):
        want = R.convolve(env, n, sigma)
        got = ambient_env.sample(chain, n, np.broadcast_to(sigma, (60, 3)))
        assert (np.abs(got - want).max(axis=0) / want.mean(axis=0)).max() < ambient_env.STATED_ERROR["max"]
    assert main(["env-chain", "sky", "-o", str(tmp_path / "again.exr"), "--precision", "float"]) == 0
    assert (tmp_path / "again.exr").read_bytes() == out.read_bytes()
    assert main(["env-chain", "nowhere.exr", "-o", str(tmp_path / "x.exr")]) == 2
    assert not (tmp_path / "x.exr").exists()

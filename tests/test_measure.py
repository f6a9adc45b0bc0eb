"""The surface shading-error measurement (cdrf_bake.analysis.measure) against independent oracles."""

from __future__ import annotations

import numpy as np
import pytest

from cdrf_bake.model.lut import LutOptions, bake_generic, exact_fn, quantize, sample_bilinear, to_texcoord
from cdrf_bake.analysis.measure import Samples, fetch_lut, fetch_texture, sample_surface, shading_error
from oracle import f_line


def test_texture_fetch_reproduces_a_linear_field_like_a_gpu():
    """Bilinear filtering is exact for a linear function of the texel centres (u_j, v_i), row 0 at the top."""
    h, w = 37, 53
    u = (np.arange(w) + 0.5) / w
    v = 1 - (np.arange(h) + 0.5) / h
    image = (2.0 * u[None, :] - 3.0 * v[:, None] + 0.25)[..., None]
    rng = np.random.default_rng(1)
    uv = rng.uniform([0.5 / w, 0.5 / h], [1 - 0.5 / w, 1 - 0.5 / h], size=(1000, 2))
    got = fetch_texture(image, uv)[:, 0]
    assert np.abs(got - (2 * uv[:, 0] - 3 * uv[:, 1] + 0.25)).max() < 1e-12
    # outside the outermost texel centres it clamps to the edge texel
    assert fetch_texture(image, np.array([[0.0, 1.0]]))[0, 0] == pytest.approx(image[0, 0, 0])


def test_lut_fetch_matches_the_grid_sampler_and_its_error_bound():
    lut = bake_generic(LutOptions(width=64, height=16, sigma_max=2.0, precision="half"), measure=True)
    rng = np.random.default_rng(2)
    ndl, sig = rng.uniform(-1, 1, 300), rng.uniform(0, 2, 300)
    want = np.array([sample_bilinear(quantize(lut.table, "half"), to_texcoord([(n + 1) / 2], 64),
                                     to_texcoord([s / 2.0], 16))[0, 0, 0] for n, s in zip(ndl, sig)])
    got = fetch_lut(lut, ndl, sig)
    assert np.abs(got - want).max() < 1e-12
    exact = np.array([f_line(np.arccos(n), s) for n, s in zip(ndl, sig)])
    assert np.abs(got - exact).max() <= lut.stats["max_error"] + 1e-12
    # sigma beyond the table reads the top row (the shader's clamp)
    assert fetch_lut(lut, np.array([0.3]), np.array([50.0]))[0] == pytest.approx(fetch_lut(lut, np.array([0.3]), np.array([2.0]))[0])


def test_surface_samples_are_area_weighted_points_on_the_triangles():
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 0], [3, 3, 0], [0, 3, 0]], float)
    pos[3:] += [5, 0, 0]
    faces = np.array([[0, 1, 2], [3, 4, 5]])  # areas 0.5 and 4.5
    geo = {"positions": pos, "faces": faces, "normals": np.tile([0, 0, 1.0], (6, 1)), "uv": pos[:, :2] / 10}
    pts, nrm, uv = sample_surface(geo, n=20000, seed=3)
    first = pts[:, 0] < 2
    assert abs(first.mean() - 0.1) < 4 * np.sqrt(0.1 * 0.9 / 20000)
    assert np.all(pts[first, 0] + pts[first, 1] <= 1 + 1e-12) and np.all(pts[:, 2] == 0)
    assert np.allclose(nrm, [0, 0, 1]) and np.allclose(uv, pts[:, :2] / 10)
    again = sample_surface(geo, n=20000, seed=3)[0]
    assert np.array_equal(pts, again)


def _samples(n=400, h_true=50.0, seed=4):
    rng = np.random.default_rng(seed)
    light = rng.normal(size=(n, 3))
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
    uv = rng.uniform(0.1, 0.9, size=(n, 2))
    return Samples(np.zeros((n, 3)), nrm, uv, light, np.full((n, 1), h_true), nrm.copy())


def test_error_split_against_quadrature():
    """A texture 3 % off the true curvature and a tilted shading normal: each part is what mpmath says."""
    smp = _samples(n=60)
    tilt = np.array([np.sin(0.05), 0.0, np.cos(0.05)])
    smp = smp._replace(normals=np.tile(tilt, (len(smp.points), 1)))
    image = np.full((8, 8, 1), 50.0 * 1.03)
    s0 = (0.004, 0.002, 0.001)
    out = shading_error(smp, image, "float", s0, (0, 0, 0), (0, 0, 0), lut=None)
    ndl_low = smp.light @ tilt
    ndl_true = smp.light[:, 2]
    geo, curv = [], []
    for a, b in zip(ndl_low, ndl_true):
        shaded = [f_line(np.arccos(a), s * 50) for s in s0]  # the tilted normal at the true curvature
        g = max(abs(f - f_line(np.arccos(b), s * 50)) for f, s in zip(shaded, s0))
        c = max(abs(f_line(np.arccos(a), s * 51.5) - f) for f, s in zip(shaded, s0))
        geo.append(g)
        curv.append(c)
    assert out["geometric_p99"] == pytest.approx(np.percentile(geo, 99), abs=1e-9)
    assert out["curvature_p99"] == pytest.approx(np.percentile(curv, 99), abs=1e-9)
    assert out["dsigma_p50"] == pytest.approx(0.004 * 1.5, rel=1e-9)  # 3 % of sigma = 0.2 on the widest channel
    assert out["lut_max"] < 2.5e-4  # the analytic shader's own error


def test_error_is_zero_for_a_perfect_bake_and_lut_part_within_the_table_error():
    smp = _samples()
    image = np.full((4, 4, 1), 50.0)
    lut = bake_generic(LutOptions(width=128, height=32, sigma_max=0.5, precision="float"), measure=True)
    out = shading_error(smp, image, "float", (0.004,) * 3, (0, 0, 0), (0, 0, 0), lut=lut)
    assert out["geometric_max"] == 0 and out["curvature_max"] == 0 and out["dsigma_p99"] == 0
    assert 0 < out["lut_max"] <= lut.stats["max_error"] + 1e-12
    assert out["total_p99"] == pytest.approx(out["lut_p99"])
    # half storage of a texture value rounds it: the curvature part sees that and nothing else
    half = shading_error(smp, np.full((4, 4, 1), 50.01), "half", (0.004,) * 3, (0, 0, 0), (0, 0, 0), lut=lut)
    assert half["dsigma_p50"] == pytest.approx(0.004 * abs(float(np.float16(50.01)) - 50.0), rel=1e-6)


def test_exact_fn_consistent_with_fetch_at_texel_centres():
    """At a texel centre the fetch returns the stored value: the end texels hold the range ends."""
    lut = bake_generic(LutOptions(width=32, height=8, sigma_max=1.0, precision="float"), measure=False)
    ndl = np.array([-1.0, 1.0, 2 * (5 / 31) - 1])
    sig = np.array([0.0, 1.0, 3 / 7])
    exact = exact_fn("sigma", lut.v_max, "line")
    want = [exact(np.array([(n + 1) / 2]), np.array([s / lut.v_max]))[0, 0, 0] for n, s in zip(ndl, sig)]
    assert np.allclose(fetch_lut(lut, ndl, sig), want, atol=1e-7)


def test_fetch_of_stored_texels_equals_the_fetch_of_the_stored_image():
    """fetch_texture's ``texel`` map (storage applied to the four texels a point reads) gives the numbers
    of storing the whole image first, for the 16-bit normal map and the half-float EXR."""
    from cdrf_bake.analysis.measure import storage, stored
    from cdrf_bake.io.textures import stored_normal_map

    rng = np.random.default_rng(4)
    image = rng.uniform(0, 1, (29, 31, 3))
    uv = rng.uniform(-0.05, 1.05, (500, 2))
    assert np.array_equal(fetch_texture(image, uv, stored_normal_map), fetch_texture(stored_normal_map(image), uv))
    curv = rng.normal(0, 300, (29, 31, 3)).astype(np.float32)
    assert np.array_equal(fetch_texture(curv, uv, storage(curv, "half")), fetch_texture(stored(curv, "half"), uv))
    assert not np.array_equal(stored(curv, "half"), curv.astype(np.float64))  # half storage does round here
    curv[3, 4, 0] = -70000.0  # beyond half: the whole image is stored as float, as the EXR writer does
    assert np.array_equal(stored(curv, "half"), curv.astype(np.float64))


def test_remembered_reflectance_is_the_closed_form():
    """The measure's memo returns what reflectance_ndl computes, for repeated and changed inputs alike."""
    from cdrf_bake.analysis.measure import _reflectance
    from cdrf_bake.model.cdrf import reflectance_ndl

    rng = np.random.default_rng(5)
    ndl, sig = rng.uniform(-1, 1, (200, 3)), rng.uniform(0, 1.5, (200, 3))
    first = _reflectance(ndl, sig, "line")
    assert np.array_equal(first, reflectance_ndl(ndl, sig, "line"))
    assert _reflectance(ndl.copy(), sig.copy(), "line") is first  # the same inputs: remembered
    sig[0, 0] += 0.25
    assert np.array_equal(_reflectance(ndl, sig, "line"), reflectance_ndl(ndl, sig, "line"))
    assert np.array_equal(_reflectance(ndl, sig, "circle"), reflectance_ndl(ndl, sig, "circle"))

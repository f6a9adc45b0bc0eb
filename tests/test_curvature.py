"""Curvature against analytic surfaces (tests/surfaces.py) and against libigl on the same meshes.

The 100k-face targets are the issue's; the smaller cases check signs, fallbacks,
vertex order and determinism.  Relative errors are |H - H_exact| / |H_exact|.
"""

from __future__ import annotations

import numpy as np
import pytest

import surfaces as S
from cdrf_bake.geometry.curvature import CurvatureEstimator, CurvatureOptions, curvature
from cdrf_bake.core.errors import InputError


def percentiles(err):
    return np.median(err), np.percentile(err, 95), err.max()


def igl_mean(v, f, radius=2):
    """libigl's quadric fit on the k-ring (its default estimator): (k1 + k2) / 2."""
    import igl

    _, _, pv1, pv2, _ = igl.principal_curvature(v, f, radius, True)
    return np.abs(0.5 * (pv1 + pv2))


# --- the 100k-face targets --------------------------------------------

CLEAN_TARGETS = {  # name: (generator, median, p95, max) as fractions
    "sphere": (S.sphere, 1e-3, 5e-3, 3e-2),
    "hemisphere": (S.hemisphere, 1e-3, 5e-3, 3e-2),
    "ellipsoid": (S.ellipsoid, 3e-3, 1e-2, 3e-2),
    "torus": (S.torus, 3e-3, 1e-2, 3e-2),
}


@pytest.mark.parametrize("name", sorted(CLEAN_TARGETS))
def test_finest_scale_meets_targets_and_beats_libigl(name):
    make, med, p95, mx = CLEAN_TARGETS[name]
    v, f, h, k1, k2 = make(faces=100_000)
    assert 95_000 <= len(f) <= 105_000
    res = curvature(v, f)
    err = S.relative_error(res.mean_curvature[:, 0], h)
    got = percentiles(err)
    assert got[0] <= med and got[1] <= p95 and got[2] <= mx, (name, got)
    ours_p95 = got[1]
    igl_p95 = np.percentile(S.relative_error(igl_mean(v, f), h), 95)
    assert ours_p95 < 0.5 * igl_p95, (ours_p95, igl_p95)
    kmax = np.maximum(np.abs(k1), np.abs(k2))  # principal errors relative to the larger curvature
    assert np.percentile(np.abs(res.k1[:, 0] - k1) / kmax, 95) < 1e-2
    assert np.percentile(np.abs(res.k2[:, 0] - k2) / kmax, 95) < 1e-2
    assert res.stats[0].flat_fallback == 0 and not res.warnings


@pytest.fixture(scope="module")
def sphere100k():
    return S.sphere(faces=100_000)


def test_noisy_sphere_world_scale(sphere100k):
    """1 % normal noise at 100k faces, scale 0.1 r: median <= 1 %, p95 <= 3 % (the issue's bound;
    0.49 / 1.40 % measured, the height-field quadric it replaced 0.80 / 2.29 %), the same for any r."""
    v, f, *_ = sphere100k
    got = {}
    for radius in (1e-3, 1.0, 100.0):
        noisy = S.normal_noise(v, f, 0.01) * radius
        res = curvature(noisy, f, CurvatureOptions(scales=(0.0, 0.1 * radius)))
        fine = S.relative_error(res.mean_curvature[:, 0], 1 / radius)
        ball = S.relative_error(res.mean_curvature[:, 1], 1 / radius)
        med, p95, _ = got[radius] = percentiles(ball)
        assert med <= 0.01 and p95 <= 0.03, (radius, med, p95)
        assert np.median(fine) > 5 * med  # why the world scale exists: rings drown in the noise
    np.testing.assert_allclose(got[1e-3], got[1.0], rtol=1e-4)
    np.testing.assert_allclose(got[100.0], got[1.0], rtol=1e-4)


# --- signs, shapes, scales ----------------------------------------------------

def test_signs_follow_the_outward_normal():
    v, f, h, *_ = S.sphere(r=0.02, faces=4000)
    out = curvature(v, f).mean_curvature[:, 0]
    inward = curvature(v, f[:, ::-1]).mean_curvature[:, 0]
    np.testing.assert_allclose(out, 50.0, rtol=1e-3)
    np.testing.assert_allclose(inward, -out, rtol=1e-9)


def test_cylinder_and_plane():
    v, f, h, k1, k2 = S.cylinder(r=0.5, faces=20_000)
    res = curvature(v, f, CurvatureOptions(scales=(0.0, 0.1)))
    for j in range(2):
        inner = np.abs(v[:, 2]) < 0.7  # away from the open ends
        assert np.median(np.abs(res.k1[inner, j] - 2.0)) < 2e-3 * (1 + 50 * j)
        assert np.median(np.abs(res.k2[inner, j])) < 2e-3 * (1 + 50 * j)
    v, f, *_ = S.plane(size=3.0, faces=5000)
    res = curvature(v, f, CurvatureOptions(scales=(0.0, 0.3)))
    assert np.abs(res.mean_curvature).max() * 3.0 < 1e-6
    assert np.abs(res.k1).max() * 3.0 < 1e-6


def test_saddle_graph_principal_curvatures():
    """z = (x^2 - y^2)/2 with normals up: at the origin k = +-1 with the sign of our convention."""
    n = 81
    x, y = np.meshgrid(np.linspace(-0.2, 0.2, n), np.linspace(-0.2, 0.2, n), indexing="ij")
    x += np.random.default_rng(3).uniform(-0.3, 0.3, x.shape) * 0.4 / (n - 1)
    v = np.c_[x.ravel(), y.ravel(), 0.5 * (x.ravel() ** 2 - y.ravel() ** 2)]
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    f = np.r_[np.c_[a, a + n, a + n + 1], np.c_[a, a + n + 1, a + 1]]
    res = curvature(v, f)
    c = np.argmin(np.linalg.norm(v[:, :2], axis=1))
    # z = x^2/2 bends towards +z (the normal): concave along x, so k = -1 there; convex along y
    assert abs(res.k1[c, 0] - 1.0) < 1e-3 and abs(res.k2[c, 0] + 1.0) < 1e-3
    assert abs(res.mean_curvature[c, 0]) < 1e-3


def test_ball_is_exact_on_spheres_and_cylinders_at_every_scale():
    """The issue's targets: rho / r in {0.1, 0.4, 0.8}, median <= 0.1 %, max <= 1 % (a 20k-face
    sphere, 20k- and 100k-face cylinders; the 100k sphere is in docs/curvature.md; the cylinder
    measured on vertices further than rho + 0.05 r from its open ends, where the ball holds only
    cylinder).  The height-field quadric it replaced was +0.25 / +4.1 / +18.7 % off on the sphere."""
    for make, faces in ((S.sphere, 20_000), (S.cylinder, 20_000), (S.cylinder, 100_000)):
        v, f, h, k1, k2 = make(faces=faces)
        res = curvature(v, f, CurvatureOptions(scales=(0.1, 0.4, 0.8)))
        for j, rho in enumerate(res.scales):
            inner = np.abs(v[:, 2]) < 1.0 - rho - 0.05 if make is S.cylinder else slice(None)
            err = S.relative_error(res.mean_curvature[inner, j], h[inner])
            assert np.median(err) <= 1e-3 and err.max() <= 1e-2, (make.__name__, faces, rho, percentiles(err))
            assert np.abs(res.k1[inner, j] - k1[inner]).max() <= 1e-2  # r = 1
            assert np.abs(res.k2[inner, j] - k2[inner]).max() <= 1e-2


def test_thin_shell_ball_ignores_the_far_side():
    """Outer sphere r = 1 (outward) and inner r = 0.97 (normals inward): a ball of 0.1 spans both."""
    v, f, *_ = S.sphere(faces=20_000)
    both_v = np.r_[v, 0.97 * v]
    both_f = np.r_[f, f[:, ::-1] + len(v)]
    h = curvature(both_v, both_f, CurvatureOptions(scales=(0.1,))).mean_curvature[:, 0]
    np.testing.assert_allclose(np.median(h[:len(v)]), 1.0, rtol=0.01)
    np.testing.assert_allclose(np.median(h[len(v):]), -1 / 0.97, rtol=0.01)
    assert np.percentile(np.abs(h[:len(v)] - 1.0), 99) < 0.05


def test_duplicate_flipped_faces_do_not_break_the_fit():
    """fast-simplification leaves opposite-facing duplicates: zero or flipped vertex normals."""
    v, f, h, *_ = S.sphere(faces=8000)
    dup = np.r_[f, f[::7, ::-1]]
    err = S.relative_error(curvature(v, dup).mean_curvature[:, 0], h)
    assert np.percentile(err, 99) < 0.02


# --- degenerate input, order, determinism -------------------------------------

def test_degenerate_neighbourhoods_fall_back_and_are_counted():
    v, f, *_ = S.sphere(faces=2000)
    extra = np.array([[5.0, 5, 5], [6, 5, 5], [5, 6, 5], [9, 9, 9]])  # a lone triangle + an isolated vertex
    vv = np.r_[v, extra]
    ff = np.r_[f, [[len(v), len(v) + 1, len(v) + 2]]]
    res = curvature(vv, ff, CurvatureOptions(scales=(0.0, 0.05, 0.3)))
    for arr in (res.mean_curvature, res.k1, res.k2, res.normals):
        assert np.isfinite(arr).all()
    assert res.stats[0].flat_fallback == 4
    assert (res.mean_curvature[len(v):] == 0).all()
    assert res.stats[1].finest_fallback > 0.9 * len(vv)  # 0.05 is below this mesh's resolution
    assert any("too few" in w for w in res.warnings) and any("finest-scale" in w for w in res.warnings)
    np.testing.assert_allclose(np.median(res.mean_curvature[:len(v), 2]), 1.0, rtol=1e-3)


def test_tiny_meshes():
    for v, f in [(np.zeros((0, 3)), np.zeros((0, 3), int)),
                 (np.eye(3), np.array([[0, 1, 2]]))]:
        res = curvature(v, f, CurvatureOptions(scales=(0.0, 1.0)))
        assert res.mean_curvature.shape == (len(v), 2)
        assert np.isfinite(res.mean_curvature).all()


def test_vertex_order_and_determinism():
    v, f, *_ = S.ellipsoid(faces=4000)
    opts = CurvatureOptions(scales=(0.0, 0.08))
    a = curvature(v, f, opts)
    b = curvature(v, f, opts)
    assert a.mean_curvature.tobytes() == b.mean_curvature.tobytes()
    perm = np.random.default_rng(0).permutation(len(v))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(v))
    c = curvature(v[perm], inv[f], opts)
    np.testing.assert_allclose(c.mean_curvature, a.mean_curvature[perm], rtol=1e-4, atol=1e-6)


def test_estimator_evaluates_scales_on_one_setup():
    v, f, *_ = S.sphere(faces=4000)
    est = CurvatureEstimator(v, f)
    one = est.evaluate(CurvatureOptions(scales=(0.0, 0.2)))
    two = est.evaluate(CurvatureOptions(scales=(0.2,)))
    np.testing.assert_array_equal(one.mean_curvature[:, 1], two.mean_curvature[:, 0])


@pytest.mark.parametrize("opts", [CurvatureOptions(scales=()), CurvatureOptions(scales=(-1.0,)),
                                  CurvatureOptions(scales=(float("nan"),)),
                                  CurvatureOptions(scales=(0.1, 0.1)), CurvatureOptions(rings=0)])
def test_bad_options(opts):
    with pytest.raises(InputError):
        opts.validate()


def test_bad_arrays():
    with pytest.raises(InputError, match="finite"):
        curvature(np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="indices"):
        curvature(np.eye(3), np.array([[0, 1, 3]]))


@pytest.mark.parametrize("kind", ["regular icosphere", "random hull"])
def test_regular_and_sliver_triangulations(kind):
    """A regular subdivision and the hull of random points (slivers down to ~0.02 deg)."""
    import trimesh

    if kind == "regular icosphere":
        ico = trimesh.creation.icosphere(subdivisions=5)
        v, f = np.asarray(ico.vertices), np.asarray(ico.faces, np.int64)
    else:
        v, f, *_ = S.random_sphere(faces=20_000)
    err = S.relative_error(curvature(v, f).mean_curvature[:, 0], 1.0)
    med, p95, mx = percentiles(err)
    assert med <= 1e-3 and p95 <= 5e-3 and mx <= 3e-2, (kind, med, p95, mx)


def test_random_degenerate_meshes_give_finite_values():
    """Property: any small mesh, with repeated vertices, zero-area and repeated faces, isolated
    vertices, fins and huge or tiny coordinates, gives finite curvature at every scale, with and
    without the crease filter."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(n=st.integers(3, 40), m=st.integers(1, 80), seed=st.integers(0, 2**31 - 1),
           scale=st.sampled_from([1e-6, 1e-3, 1.0, 1e3]), rho=st.sampled_from([0.0, 0.05, 0.5, 5.0]),
           crease=st.sampled_from([None, 0.5]))
    def check(n, m, seed, scale, rho, crease):
        rng = np.random.default_rng(seed)
        v = rng.normal(size=(n, 3))
        v[rng.random(n) < 0.2] = v[0]  # coincident vertices
        f = rng.integers(0, n, size=(m, 3))
        collapse = rng.random(m) < 0.1
        f[collapse, 1] = f[collapse, 0]  # faces with a repeated corner
        res = curvature(v * scale, f, CurvatureOptions(scales=(0.0,) if rho == 0 else (0.0, rho * scale),
                                                       crease_angle=crease))
        for arr in (res.mean_curvature, res.k1, res.k2, res.normals):
            assert np.isfinite(arr).all()
        assert (res.k1 >= res.k2).all()

    check()

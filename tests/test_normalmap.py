"""The tangent-space normal map (cdrf_bake.geometry.normalmap) against analytic spheres."""

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.bake import BakeOptions
from cdrf_bake.geometry.normalmap import Frames, bake_normal_map, decode, encode
from cdrf_bake.geometry.raster import centres, rasterize
from cdrf_bake.geometry.transfer import LowTables
import surfaces
from uvsphere import uv_sphere

R = 4e-3
OPTS = BakeOptions(size=128, rasterizer="numpy")


def _uv_mesh(n_lon, n_lat):
    v, n, uv, f = uv_sphere(R, n_lon, n_lat)
    return Mesh(v, f, corner_uv=uv[f]), n


def _texels(low: Mesh, size: int, coverage: np.ndarray):
    """Face and UV of every covered texel centre (the bake's numpy rasterizer, one sample per texel)."""
    fid, _, _ = rasterize(low.corner_uv, size, size, "numpy")
    lin = np.flatnonzero(fid.ravel() >= 0)
    assert np.array_equal(np.sort(lin), np.flatnonzero(coverage.ravel()))
    u, v = centres(lin, size, size)
    return lin, fid.ravel()[lin], u, v


def test_its_own_source_bakes_the_flat_normal():
    """Low poly = source, source normals = the low poly's own: c = (0, 0, 1) on every covered texel,
    i.e. RGB (0.5, 0.5, 1) within half an 8-bit step."""
    low, n = _uv_mesh(32, 20)
    nm = bake_normal_map(low, n[low.faces], low, n, OPTS)
    assert nm.image.dtype == np.float32 and nm.image.shape == (128, 128, 3)
    covered = nm.image[nm.coverage]
    assert len(covered) > 0.3 * 128 * 128
    assert np.abs(covered - [0.5, 0.5, 1.0]).max() < 0.5 / 255
    assert np.isfinite(nm.image).all() and (nm.image >= 0).all() and (nm.image <= 1).all()
    # the same normals given per corner (a crease source: looked up on its triangle soup), same map;
    # and a second bake gives the same bytes
    corner = bake_normal_map(low, n[low.faces], Mesh(low.vertices, low.faces, corner_normals=n[low.faces]),
                             None, OPTS)
    assert np.abs(corner.image - nm.image)[nm.coverage].max() < 1e-6
    assert bake_normal_map(low, n[low.faces], low, n, OPTS).image.tobytes() == nm.image.tobytes()


def _ray_sphere(o, d, r):
    """First hit of rays o + s d (d unit) with the sphere |x| = r."""
    b = (o * d).sum(1)
    c = (o * o).sum(1) - r * r
    s = -b - np.sqrt(np.maximum(b * b - c, 0.0))
    return o + s[:, None] * d


def test_faceted_sphere_decodes_to_the_analytic_normal():
    """A flat-shaded 16 x 10 UV sphere (288 faces, face normals at the corners) over a 20k-face sphere
    with analytic normals: decoded in the same frame, each covered texel's normal is the true sphere's
    at the point the cage ray meets it, within 2e-4 rad (float); 8-bit storage adds at most about
    one step (2/255 per component); without the map the face normal is off by up to 0.2 rad."""
    low, _ = _uv_mesh(16, 10)
    tri = low.vertices[low.faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    corner_n = np.repeat(fn[:, None], 3, axis=1)
    v, f = surfaces.sphere(R, 20_000)[:2]
    src = Mesh(v, f)
    src_n = v / np.linalg.norm(v, axis=1, keepdims=True)
    cage = 0.1 * R
    nm = bake_normal_map(low, corner_n, src, src_n, OPTS, cage=cage)
    lin, faces, u, v_ = _texels(low, OPTS.size, nm.coverage)
    rgb = nm.image.reshape(-1, 3)[lin]
    frames = Frames(low.corner_uv, corner_n, nm.tangents)
    mapped = decode(frames, faces, u, v_, rgb)
    p, n_ray = LowTables(low, low.corner_uv, np.zeros(3), corner_n).points(faces, u, v_)  # the bake's rays:
    # along the asset's normals (here the faces'), as the measurement's truth casts them
    exact = _ray_sphere(p + cage * n_ray, -n_ray, R) / R

    def angle(a):
        return np.arccos(np.clip((a * exact).sum(1), -1, 1))

    err = angle(mapped)
    assert err.max() < 2e-4  # measured 7.2e-5 (p99 4.1e-5)
    q8 = decode(frames, faces, u, v_, np.round(rgb * 255) / 255)
    assert angle(q8).max() < err.max() + 2 * np.sqrt(3) / 255
    plain = angle(frames.at(faces, u, v_)[0])
    assert plain.max() > 0.1 and np.percentile(plain, 99) > 50 * np.percentile(err, 99)


@pytest.mark.parametrize("mirrored", [False, True])
def test_axes_follow_gltf(mirrored):
    """A square in z = 0 facing +z with uv = (x, y) (or u = 1 - x: mirrored, w = -1) over itself, its
    source normals tilted to (0.3, 0.2, 1): R carries the tangent dP/du (+x, or -x mirrored), G the
    bitangent B = w N x T = +y in both (glTF's +Y up), B the normal; every covered texel is exactly
    (+-0.3, 0.2, 1) normalised."""
    x, y = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5), indexing="ij")
    v = np.c_[x.ravel(), y.ravel(), np.zeros(25)] * R
    idx = np.arange(25).reshape(5, 5)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.r_[np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]]
    uv = v[:, :2] / R
    if mirrored:
        uv[:, 0] = 1 - uv[:, 0]
    low = Mesh(v, f, corner_uv=uv[f])
    tilted = np.tile(np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0]), (25, 1))
    nm = bake_normal_map(low, np.broadcast_to([0.0, 0.0, 1.0], f.shape + (3,)), low, tilted, OPTS)
    assert (nm.tangents[..., 3] == (-1.0 if mirrored else 1.0)).all()
    c = np.array([-0.3 if mirrored else 0.3, 0.2, 1.0])
    got = 2 * nm.image[nm.coverage].astype(np.float64) - 1
    assert len(got) > 0.9 * OPTS.size ** 2
    assert np.abs(got - c / np.linalg.norm(c)).max() < 1e-6


def test_encode_zero_is_the_flat_normal():
    out = encode(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2.0], [-1.0, 0.0, 0.0]]))
    assert np.array_equal(out, np.array([[0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [0.0, 0.5, 0.5]], np.float32))


def test_bad_input_is_an_input_error():
    low, n = _uv_mesh(8, 6)
    with pytest.raises(InputError, match="corner normals"):
        bake_normal_map(low, n, low, n, OPTS)
    with pytest.raises(InputError, match="source normals"):
        bake_normal_map(low, n[low.faces], low, n[:-1], OPTS)
    with pytest.raises(InputError, match="no normals"):
        bake_normal_map(low, n[low.faces], low, None, OPTS)
    with pytest.raises(InputError, match="no UVs"):
        bake_normal_map(Mesh(low.vertices, low.faces), n[low.faces], low, n, OPTS)


def test_bunny_geometric_error_falls_tenfold():
    """Issue 18's target on the corpus bunny (69 451 -> 20 000 faces, the balanced preset, marble): the
    measurement's geometric part p99 with the asset's interpolated normals (0.140) against the normal
    map decoded in the asset's frame, stored 8-bit and fetched bilinearly (0.0080): at most 0.015 and
    at least 10x lower (scripts/normal_map_error.py prints the whole table)."""
    import importlib.util
    from pathlib import Path

    from corpus import CORPUS

    bunny = CORPUS / "cj_stanford-bunny.obj"
    if not bunny.is_file():
        pytest.skip("the corpus bunny is not here")
    spec = importlib.util.spec_from_file_location("normal_map_error",
                                                  Path(__file__).parent.parent / "scripts" / "normal_map_error.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    rows = script.measure(str(bunny), {"units": "m", "material": "marble"})["rows"]
    assert rows["today"]["p99"] > 0.1
    assert rows["8-bit"]["p99"] <= 0.015
    assert rows["8-bit"]["p99"] * 10 <= rows["today"]["p99"]


# --- the compiled loops against the numpy they replace ------------------------------

def test_compiled_frames_are_the_numpy_bit_for_bit():
    """normalmap_kernels.tangent_coefficients and encode_rows give the bytes of the numpy code
    (Frames.at, to_tangent_space, the old encode), degenerate frames and zero normals included."""
    from cdrf_bake.geometry.normalmap import Frames, _unit, encode, to_tangent_space
    from cdrf_bake.geometry.normalmap_kernels import encode_rows, tangent_coefficients

    rng = np.random.default_rng(7)
    m, k = 50, 20_000
    uv = rng.random((m, 3, 2))
    normals = rng.normal(size=(m, 3, 3))
    tangents = np.concatenate([rng.normal(size=(m, 3, 3)), np.sign(rng.normal(size=(m, 3, 1)))], axis=2)
    tangents[:3, :, :3] = normals[:3]          # T parallel to N: a degenerate frame
    frames = Frames(uv, normals, tangents)
    faces = rng.integers(0, m, k)
    u, v = rng.random(k), rng.random(k)
    vals = rng.normal(size=(k, 3)) * 10.0 ** rng.integers(-3, 3, (k, 1))
    vals[:50] = 0.0                            # a ring lookup that found nothing
    want = to_tangent_space(_unit(vals), *frames.at(faces, u, v))
    got = np.empty((k, 3))
    tangent_coefficients(frames.a, frames.bu, frames.bv, faces, u, v, vals, got)
    assert got.tobytes() == want.tobytes()
    assert (got[faces < 3] == 0).sum() < 3 * (faces < 3).sum()  # the degenerate frames took (0, 0, 1)

    img = np.r_[got, np.zeros((7, 3)), [[1e-310, 0.0, 0.0]]].astype(np.float32)
    x = img.astype(np.float64)
    old = (0.5 * np.where((~(np.abs(x).sum(-1) > 0))[:, None], [0.0, 0.0, 1.0], _unit(x)) + 0.5).astype(np.float32)
    assert encode(img).tobytes() == old.tobytes()
    assert np.array_equal(encode(img)[-8], [0.5, 0.5, 1.0])
    out = np.empty_like(img)
    encode_rows(img.astype(np.float64), out)
    assert out.tobytes() == old.tobytes()

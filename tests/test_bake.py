"""Bake stage and curvature texture files, against independent oracles.

Oracles: analytic curvature of the sphere, torus and ellipsoid evaluated at the point each texel
maps to (found here through libigl's closest point on the UV triangles, not through the bake's
rasterizer), projected onto the exact surface; an analytic field on a bumpy sphere; a PNG decoder
written here from the PNG specification (zlib + the five filters); OpenEXR read back.
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import trimesh
from scipy import ndimage

import surfaces as S
from helpers import decode_png16
from cdrf_bake.geometry.bake import BakeOptions, bake, transfer_to_points
from cdrf_bake.geometry.curvature import curvature
from cdrf_bake.core.errors import InputError
from cdrf_bake.io.exr import read_exr
from cdrf_bake.io.textures import HALF_MAX, encode_curvature_png, write_curvature_exr, write_curvature_png
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.simplify import SimplifyOptions, simplify

R_SPHERE = 0.02


# --- fixtures ------------------------------------------------------------------

def atlas(mesh: Mesh) -> Mesh:
    """The product's xatlas unwrap (positions normalised, overlaps re-packed, exact-size atlas)."""
    from cdrf_bake.geometry.unwrap import unwrap

    return unwrap(mesh).mesh


def low_poly(source: Mesh, faces: int = 2000) -> Mesh:
    return atlas(simplify(source, SimplifyOptions(target_faces=faces, hausdorff_samples=1000)).mesh)


def case(v, f):
    src = Mesh(np.asarray(v, np.float64), np.asarray(f, np.int64))
    return src, low_poly(src), curvature(src.vertices, src.faces).mean_curvature


@pytest.fixture(scope="module")
def sphere():
    v, f, *_ = S.sphere(r=R_SPHERE, faces=20_000)
    return case(v, f)


@pytest.fixture(scope="module")
def torus():
    v, f, *_ = S.torus(faces=40_000)
    return case(v, f)


@pytest.fixture(scope="module")
def ellipsoid():
    v, f, *_ = S.ellipsoid(faces=30_000)
    return case(v, f)


def texel_points(low: Mesh, coverage: np.ndarray) -> np.ndarray:
    """3D point on ``low`` of every covered texel centre (row 0 = top), by libigl's closest point
    to the UV triangles laid in z = 0 — independent of the bake's rasterizer."""
    import igl

    h, w = coverage.shape
    i, j = np.nonzero(coverage)
    q = np.c_[(j + 0.5) / w, 1 - (i + 0.5) / h, np.zeros(len(i))]
    uv = np.c_[low.corner_uv.reshape(-1, 2), np.zeros(3 * len(low.faces))]
    fuv = np.arange(3 * len(low.faces)).reshape(-1, 3)
    _, face, c = igl.point_mesh_squared_distance(q, uv, fuv)
    t = uv[fuv[face]]
    b = igl.barycentric_coordinates(c, t[:, 0].copy(), t[:, 1].copy(), t[:, 2].copy())
    return np.einsum("kc,kcd->kd", b, low.vertices[low.faces[face]])


def h_torus(p, ring=1.0, tube=0.375):
    """Analytic H at the closest point of the torus to p."""
    rho = np.hypot(p[:, 0], p[:, 1])
    w = np.arctan2(p[:, 2], rho - ring)
    return 0.5 * (1 / tube + np.cos(w) / (ring + tube * np.cos(w)))


def h_ellipsoid(p, a=(1.0, 0.7, 0.5)):
    """Analytic H at the radial projection of p onto the ellipsoid."""
    a = np.asarray(a, float)
    x = p / np.sqrt(((p / a) ** 2).sum(1))[:, None]
    s = ((x ** 2) / a ** 4).sum(1)
    return ((a ** 2).sum() - (x ** 2).sum(1)) / (2 * (a ** 2).prod() * s ** 1.5)


def chessboard_near(coverage: np.ndarray, n: int) -> np.ndarray:
    return ndimage.maximum_filter(coverage, size=2 * n + 1, mode="constant")


# --- options and inputs ----------------------------------------------------------

@pytest.mark.parametrize("kw, flag", [
    ({"size": 2}, "--texture-size"), ({"size": 1.5}, "--texture-size"), ({"size": True}, "--texture-size"),
    ({"supersample": 0}, "--supersample"), ({"supersample": 9}, "--supersample"),
    ({"size": 8192, "supersample": 4}, "--supersample"), ({"padding": -1}, "--padding"),
    ({"padding": 2.0}, "--padding"), ({"transfer": "nearest"}, "--transfer"), ({"ring": 1}, "--ring"),
    ({"rasterizer": "cuda"}, "--rasterizer"),
])
def test_options_validate(kw, flag):
    with pytest.raises(InputError, match=flag):
        BakeOptions(**kw).validate()
    BakeOptions().validate()


def test_bad_inputs(sphere):
    src, low, h = sphere
    with pytest.raises(InputError, match="no UVs"):
        bake(Mesh(low.vertices, low.faces), src, h)
    with pytest.raises(InputError, match="values must be"):
        bake(low, src, h[:-1])
    bad = h.copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        bake(low, src, bad)
    with pytest.raises(InputError, match="--cage"):
        bake(low, src, h, BakeOptions(size=16), cage=-1.0)
    with pytest.raises(InputError, match="--transfer"):
        transfer_to_points(low.vertices, None, src, h, transfer="x")
    with pytest.raises(InputError, match="one normal per point"):
        transfer_to_points(low.vertices, low.vertices[:3], src, h)


# --- rasterization -----------------------------------------------------------------

@pytest.mark.parametrize("rasterizer", ["numpy", "gl"])
def test_tie_rule_and_overlap(rasterizer):
    """Two triangles tiling the UV square: every texel exactly once; a planted overlap is counted."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    quad = Mesh(v, f, v[f][..., :2].copy())
    vals = np.ones(4)
    r = bake(quad, quad, vals, BakeOptions(size=64, rasterizer=rasterizer))
    assert r.coverage.all() and r.stats.overlap_texels == 0 and r.stats.warnings == ()
    assert r.stats.rasterizer == rasterizer
    uv = quad.corner_uv.copy()
    uv[1] = uv[0]  # the second face now lies on the first
    r = bake(Mesh(v, f, uv), quad, vals, BakeOptions(size=64, rasterizer=rasterizer))
    assert abs(r.stats.overlap_texels - 64 * 63 / 2) <= 64
    assert any("more than one face" in w for w in r.stats.warnings)


def test_rasterizers_agree(torus):
    src, low, h = torus
    a = bake(low, src, h, BakeOptions(size=512, rasterizer="numpy"))
    b = bake(low, src, h, BakeOptions(size=512, rasterizer="gl"))
    differ = (a.coverage != b.coverage).sum()
    assert differ <= 1e-3 * a.coverage.sum()
    both = a.coverage & b.coverage
    rel = np.abs(a.image[both] - b.image[both]) / np.abs(a.image[both])
    assert np.percentile(rel, 99) < 1e-3


# --- accuracy against analytic curvature --------------------------------------------

def test_sphere_every_texel_within_1_percent(sphere):
    src, low, h = sphere
    labels = []
    r = bake(low, src, h, BakeOptions(size=1024), progress=labels.append)
    err = np.abs(r.image[..., 0] * R_SPHERE - 1)
    st = r.stats
    print(f"sphere 1024^2: {st.covered_texels} covered, max rel err covered {err[r.coverage].max():.2e}, "
          f"whole image {err.max():.2e}; {st.seconds:.2f} s, {st.texels_per_second / 1e6:.2f} M texels/s")
    assert st.covered_texels > 0.4 * 1024 ** 2 and st.nan_count == 0  # the unwrap packs ~46 % here
    assert err[r.coverage].max() < 0.01   # every covered texel
    assert err.max() < 0.01               # and every ring and padding texel
    assert r.image.dtype == np.float32 and r.image.shape == (1024, 1024, 1)
    assert labels == ["rasterize", "transfer", "ring", "pad"]
    d = json.loads(json.dumps(st.as_dict()))
    assert d["covered_texels"] == int(r.coverage.sum()) and d["nan_count"] == 0 and d["padding"] is None


@pytest.mark.parametrize("name", ["torus", "ellipsoid"])
def test_p95_against_analytic(name, request):
    src, low, h = request.getfixturevalue(name)
    r = bake(low, src, h, BakeOptions(size=1024))
    p = texel_points(low, r.coverage)
    exact = (h_torus if name == "torus" else h_ellipsoid)(p)
    rel = np.abs(r.image[r.coverage][:, 0] - exact) / np.abs(exact)
    p50, p95, mx = np.percentile(rel, 50), np.percentile(rel, 95), rel.max()
    print(f"{name} 1024^2: {r.stats.covered_texels} texels, |dH|/H median {p50:.3%} p95 {p95:.3%} max {mx:.3%}")
    assert p95 < 0.02 and np.isfinite(r.image).all()


# --- padding, ring, supersampling -----------------------------------------------------

@pytest.mark.parametrize("padding", [None, 1, 4])
def test_no_background_within_padding(sphere, padding):
    src, low, h = sphere
    r = bake(low, src, h, BakeOptions(size=256, padding=padding))
    img = r.image[..., 0]
    chart = img[r.coverage]
    lo, hi = chart.min() * 0.99, chart.max() * 1.01  # ring values are looked up, not copied
    near = np.ones_like(r.coverage) if padding is None else chessboard_near(r.coverage, padding)
    assert ((img[near] >= lo) & (img[near] <= hi)).all(), "background inside the padding distance"
    assert (img[~near] == 0).all()
    print(f"padding {padding}: {r.stats.ring_texels} ring, {r.stats.padded_texels} copied texels")


def test_constant_field_constant_texture(sphere):
    src, low, _ = sphere
    c = np.full((len(src.vertices), 2), 37.25)
    c[:, 1] = -3.5
    for opts in (BakeOptions(size=256), BakeOptions(size=256, transfer="closest"),
                 BakeOptions(size=128, supersample=2, padding=3)):
        r = bake(low, src, c, opts)
        near = chessboard_near(r.coverage, 3)
        assert (r.image[near] == np.float32([37.25, -3.5])).all()


def test_supersample_2(sphere):
    src, low, h = sphere
    one = bake(low, src, h, BakeOptions(size=256))
    two = bake(low, src, h, BakeOptions(size=256, supersample=2))
    err = np.abs(two.image[..., 0] * R_SPHERE - 1)
    print(f"supersample 2: covered {two.stats.covered_texels} vs {one.stats.covered_texels} at 1x, "
          f"max err {err.max():.2e}, {two.stats.lookups} lookups")
    assert two.stats.supersample == 2 and two.stats.nan_count == 0
    assert (two.coverage | ~one.coverage).all()  # a texel centre covered => a sample covered
    assert two.stats.covered_texels > one.stats.covered_texels and err.max() < 0.01


def _bilinear(tex, u, v):
    """GL bilinear fetch, clamp to edge, of an (H, W) image whose row 0 is the top (v = 1)."""
    h, w = tex.shape
    x, y = u * w - 0.5, (1 - v) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    xa, xb = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    ya, yb = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
    top = tex[ya, xa] * (1 - fx) + tex[ya, xb] * fx
    return top * (1 - fy) + (tex[yb, xa] * (1 - fx) + tex[yb, xb] * fx) * fy


def test_ring_fixes_chart_borders(torus):
    """What a shader reads: bilinear fetches at random points of the low poly against the
    analytic H there; at chart borders the extrapolated ring beats nearest copy (research:
    p95 0.12 % vs 1.9 % at 256^2)."""
    src, low, h = torus
    rng = np.random.default_rng(0)
    tri = low.vertices[low.faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    f = rng.choice(len(low.faces), 100_000, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(len(f))), rng.random(len(f))
    b = np.c_[1 - r1, r1 * (1 - r2), r1 * r2]
    p = np.einsum("kc,kcd->kd", b, tri[f])
    uv = np.einsum("kc,kcd->kd", b, low.corner_uv[f])
    exact = h_torus(p)
    res = {ring: bake(low, src, h, BakeOptions(size=256, ring=ring)) for ring in (True, False)}
    cov = res[True].coverage
    x0 = np.floor(uv[:, 0] * 256 - 0.5).astype(int)
    y0 = np.floor((1 - uv[:, 1]) * 256 - 0.5).astype(int)
    taps = [cov[np.clip(y0 + a, 0, 255), np.clip(x0 + c, 0, 255)] for a in (0, 1) for c in (0, 1)]
    border = ~np.logical_and.reduce(taps)
    p95 = {}
    for ring, r in res.items():
        e = np.abs(_bilinear(r.image[..., 0].astype(float), uv[:, 0], uv[:, 1]) - exact) / exact
        p95[ring] = (np.percentile(e[~border], 95), np.percentile(e[border], 95))
    print(f"bilinear fetch, 256^2 torus, {border.mean():.1%} of samples at borders: p95 interior / border "
          f"ring {p95[True][0]:.3%} / {p95[True][1]:.3%}, nearest copy {p95[False][0]:.3%} / {p95[False][1]:.3%}")
    assert p95[True][1] < 0.005 and p95[True][1] < 0.25 * p95[False][1]


def test_degenerate_and_outside_uvs(sphere):
    src, low, h = sphere
    uv = low.corner_uv.copy()
    uv[:10] += 1.5             # outside the square
    uv[10:20, 1] = uv[10:20, 0]  # zero UV area
    r = bake(Mesh(low.vertices, low.faces, uv), src, h, BakeOptions(size=128))
    assert r.stats.nan_count == 0 and np.isfinite(r.image).all()
    assert any("outside [0, 1]" in w for w in r.stats.warnings)
    assert np.abs(r.image * R_SPHERE - 1).max() < 0.01


# --- transfer ------------------------------------------------------------------------

def test_ray_and_closest_agree_close_to_source(torus):
    src, low, h = torus
    a = bake(low, src, h, BakeOptions(size=512, transfer="ray"))
    b = bake(low, src, h, BakeOptions(size=512, transfer="closest"))
    assert (a.coverage == b.coverage).all()
    rel = np.abs(a.image - b.image)[a.coverage] / np.abs(b.image[a.coverage])
    print(f"ray vs closest (torus 2k on 40k): p99 {np.percentile(rel, 99):.2e} max {rel.max():.2e}; "
          f"cage {a.stats.cage_m:.2e} m, {a.stats.closest_fallbacks} misses of {a.stats.lookups}")
    assert np.percentile(rel, 99) < 2e-3
    assert a.stats.closest_fallbacks < 1e-3 * a.stats.lookups and a.stats.ray_hits > 0


def _bump(d, amp):
    return amp * np.sin(5 * d[:, 0]) * np.sin(5 * d[:, 1]) * np.sin(5 * d[:, 2])


def test_rays_beat_closest_under_a_smooth_cage():
    """Bumpy sphere (20k faces) under a smooth 1280-face sphere: a field of the direction is
    found at the right direction by rays along the (radial) low-poly normal, not by closest points."""
    amp = 0.08
    ico = trimesh.creation.icosphere(subdivisions=5)
    d = ico.vertices / np.linalg.norm(ico.vertices, axis=1, keepdims=True)
    src = Mesh(d * (1 + _bump(d, amp))[:, None], np.asarray(ico.faces, np.int64))
    field = _bump(d, 1.0)
    smooth = trimesh.creation.icosphere(subdivisions=3)
    low = atlas(Mesh(np.asarray(smooth.vertices, float), np.asarray(smooth.faces, np.int64)))
    p = texel_points(low, bake(low, src, field, BakeOptions(size=256, padding=0, ring=False)).coverage)
    truth = _bump(p / np.linalg.norm(p, axis=1, keepdims=True), 1.0)
    err = {}
    for t in ("ray", "closest"):
        r = bake(low, src, field, BakeOptions(size=256, transfer=t))
        err[t] = np.percentile(np.abs(r.image[r.coverage][:, 0] - truth), 95) / truth.std()
    print(f"bumpy sphere amp {amp}: |error| / std p95 ray {err['ray']:.4f}, closest {err['closest']:.4f}")
    assert err["ray"] < 0.02 and err["closest"] > 4 * err["ray"]


def test_transfer_to_points(sphere):
    src, low, h = sphere
    n = low.vertices / np.linalg.norm(low.vertices, axis=1, keepdims=True)
    ray = transfer_to_points(low.vertices, n, src, h)
    cp = transfer_to_points(low.vertices, None, src, h, transfer="closest")
    assert ray.shape == (len(low.vertices), 1)
    assert np.abs(ray * R_SPHERE - 1).max() < 0.01 and np.abs(cp * R_SPHERE - 1).max() < 0.01


def test_deterministic(torus):
    src, low, h = torus
    for rast in ("numpy", "gl"):
        a = bake(low, src, h, BakeOptions(size=512, rasterizer=rast))
        b = bake(low, src, h, BakeOptions(size=512, rasterizer=rast))
        assert a.image.tobytes() == b.image.tobytes() and (a.coverage == b.coverage).all()
    assert encode_curvature_png(a.image, a.coverage)[0] == encode_curvature_png(b.image, b.coverage)[0]


# --- files ------------------------------------------------------------------------------

def test_exr_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.normal(50, 20, (32, 48, 4)).astype(np.float32)
    cov = rng.random((32, 48)) < 0.6
    scales = (0.0, 0.001, 0.002, 0.004)
    p = tmp_path / "c.exr"
    assert write_curvature_exr(p, img, cov, scales, attributes={"cdrf:version": "t"}) == []
    ch, hdr = read_exr(p)
    assert sorted(ch) == ["A", "B", "G", "R", "scale3.Y"]
    for name, c in (("R", 0), ("G", 1), ("B", 2), ("scale3.Y", 3)):
        assert np.allclose(ch[name], img[..., c], rtol=1e-3, atol=0)
    assert (ch["A"] == cov).all()
    assert hdr["cdrf:channels"] == "R=H@0m G=H@0.001m B=H@0.002m A=coverage scale3.Y=H@0.004m"
    assert np.allclose(hdr["cdrf:scales_m"], scales) and hdr["cdrf:units"] == "1/m"
    assert hdr["cdrf:sign"] == "positive convex" and hdr["cdrf:version"] == "t" and "top" in hdr["cdrf:v_origin"]
    write_curvature_exr(tmp_path / "one.exr", img[..., :1], cov, (0.0,))
    ch, hdr = read_exr(tmp_path / "one.exr")
    assert sorted(ch) == ["A", "B", "G", "R"] and hdr["cdrf:channels"] == "R=H@0m G=0 B=0 A=coverage"


@pytest.mark.parametrize("scales", [1, 2, 3, 5])
def test_exr_always_holds_rgba(tmp_path, scales):
    """R, G, B and A whatever the scale count (three.js's EXRLoader refuses R,A and R,G,A): unused
    colour channels 0 and said so, scales 3+ as layers; orientation stated in the header."""
    rng = np.random.default_rng(scales)
    img = rng.normal(50, 20, (6, 10, scales)).astype(np.float32)
    cov = rng.random((6, 10)) < 0.5
    write_curvature_exr(tmp_path / "c.exr", img, cov, tuple(0.001 * j for j in range(scales)), precision="float")
    ch, hdr = read_exr(tmp_path / "c.exr")
    assert sorted(ch) == sorted(["R", "G", "B", "A"] + [f"scale{j}.Y" for j in range(3, scales)])
    names = ["R", "G", "B"] + [f"scale{j}.Y" for j in range(3, scales)]
    for j in range(scales):
        np.testing.assert_array_equal(ch[names[j]], img[..., j])
    for j in range(scales, 3):
        assert (ch["RGB"[j]] == 0).all()
    assert (ch["A"] == cov).all()
    words = hdr["cdrf:channels"].split()
    assert words[:3] == [f"{'RGB'[j]}=H@{0.001 * j:.6g}m" if j < scales else f"{'RGB'[j]}=0" for j in range(3)]
    assert words[3] == "A=coverage" and len(words) == 4 + max(0, scales - 3)
    assert "top of the UV square" in hdr["cdrf:v_origin"] and "glTF v = (i + 0.5)/H" in hdr["cdrf:v_origin"]
    assert "EXRLoader" in hdr["cdrf:three_js"] and "flipY" in hdr["cdrf:three_js"]


def test_exr_half_overflow(tmp_path):
    img = np.full((8, 8, 1), 1.5e5, np.float32)
    img[0, 0] = -2e5
    warn = write_curvature_exr(tmp_path / "big.exr", img, np.ones((8, 8), bool), (0.0,))
    ch, _ = read_exr(tmp_path / "big.exr")
    assert warn and "32-bit float" in warn[0] and ch["R"].dtype == np.float32
    assert np.isfinite(ch["R"]).all() and (ch["R"] == img[..., 0]).all()
    assert 65504 == HALF_MAX


def _png_chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    pos, out = 8, []
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        out.append((data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]))
        pos += 12 + n
    return out


def test_png_says_it_holds_linear_data():
    img = np.full((4, 6, 2), 30.0)
    data, _ = encode_curvature_png(img, np.ones((4, 6), bool))
    chunks = _png_chunks(data)
    kinds = [k for k, _ in chunks]
    # gAMA 1.0 (100000) before the image data, as the PNG specification requires
    assert kinds[0] == b"IHDR" and kinds[1] == b"gAMA" and kinds.index(b"gAMA") < kinds.index(b"IDAT")
    assert struct.unpack(">I", chunks[1][1]) == (100000,)
    text = dict(body.split(b"\0", 1) for kind, body in chunks if kind == b"tEXt")
    assert text[b"cdrf:color_space"] == b"linear data"
    assert b"top of the UV square" in text[b"cdrf:v_origin"] and b"flipY = false" in text[b"cdrf:three_js"]
    from PIL import Image  # an independent decoder reads the same gamma
    import io

    assert Image.open(io.BytesIO(data)).info["gamma"] == pytest.approx(1.0)


def test_png_decodes_within_one_step(tmp_path):
    rng = np.random.default_rng(1)
    img = np.stack([rng.normal(50, 20, (24, 20)), rng.normal(-5, 1, (24, 20))], -1).astype(np.float32)
    cov = rng.random((24, 20)) < 0.7
    decode = write_curvature_png(tmp_path / "c.png", img, cov)
    data = (tmp_path / "c.png").read_bytes()
    assert data == encode_curvature_png(img, cov)[0]
    px = decode_png16(data)[0]
    assert len(decode) == 2 and (px[..., 2] == 0).all()
    assert (px[..., 3] == np.where(cov, 65535, 0)).all()
    for c, (scale, offset) in enumerate(decode):
        back = offset + scale * px[..., c] / 65535
        assert np.abs(back - img[..., c])[cov].max() <= scale / 65535 + 1e-6 * abs(offset)
        assert np.isclose(offset, img[..., c][cov].min()) and np.isclose(offset + scale, img[..., c][cov].max())

"""render_asset(camera=, shader=) and the render error split (cdrf_bake.analysis.compare) against independent oracles.

Fixtures: the analytic UV sphere of test_preview_asset (r = 4 mm, sigma = 0.5, 0.25, 0.125 rad)
as the reference A, and B = a different tessellation of it (48 x 30) with a smooth 3 % bump on
its +x cap, whose bounding box (so its own framing) moves by 1.5 % of r.  Oracles:

* pixel alignment: B's fragment positions, projected with A's camera matrix on the CPU, land on
  the pixel centres (the camera really is A's, with B's vertices uploaded relative to A's centre);
* shading: cdrf_bake.model.cdrf.reflectance(arccos(n.l), sigma) at the render's own n.l and sigma
  buffers, float64 (the analytic shader is within ~2e-4 of it, a LUT within its measured error);
* compared pixels: the 1-pixel erosion recomputed here with array shifts, not scipy;
* the curvature part of a sigma0 change: f(theta, sigma0_t / r) - f(theta, sigma0_r / r) from
  the exact sigma, not the buffers.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cdrf_bake.analysis import compare
from cdrf_bake.render import preview
from cdrf_bake.core.errors import InputError
from cdrf_bake.io.asset import ExportAsset
from cdrf_bake.model.lut import LutOptions, bake_generic
from cdrf_bake.model.cdrf import reflectance

from uvsphere import R, SIGMA0, constant_texture, sphere_asset, uv_sphere

PANEL = (256, 256)
OFFSET = np.array([10.0, -5.0, 2.0])  # far from the origin: float32 positions only work relative to the centre
TEX = constant_texture(1 / R)
TOL = 2e-3 * 2 * np.sqrt(3) * R  # 2e-3 of the bounding-box diagonal
STATS = [f"{p}_{s}" for p in compare.PARTS for s in ("rms", "p99", "max")]


def opts(ortho=True, **kw) -> preview.PreviewOptions:
    base = dict(light_dir=None, view_dir=(0.0, 0.0, -1.0), ortho=ortho, size=PANEL, layout="cdrf")
    base.update(kw)
    return preview.PreviewOptions(**base)


def bumped_sphere(n_lon=48, n_lat=30, bump=0.03) -> ExportAsset:
    """A coarser UV sphere, its cap x > 0.9 r pushed out radially by up to ``bump`` r (smoothstep)."""
    p, n, uv, f = uv_sphere(R, n_lon, n_lat)
    t = np.clip((p[:, 0] / R - 0.9) / 0.1, 0, 1)
    p = p * (1 + bump * t * t * (3 - 2 * t))[:, None]
    return ExportAsset(p + OFFSET, n, uv, f, curvature=np.full((len(p), 1), 1 / R), scales_m=(0.0,),
                       sigma0_m=SIGMA0, channel_scale=(0, 0, 0))


@pytest.fixture(scope="module")
def lut():
    """512 x 128 half generic table up to sigma 0.6 rad (measured max error 9.8e-4)."""
    return bake_generic(LutOptions(width=512, height=128, sigma_max=0.6, precision="half"))


@pytest.fixture(scope="module")
def asset_a():
    return sphere_asset(offset=OFFSET)


def iou(a, b) -> float:
    return float((a & b).sum() / (a | b).sum())


def eroded(mask: np.ndarray) -> np.ndarray:
    """4-neighbour erosion with the border uncovered, by shifts (independent of scipy)."""
    m = np.pad(mask, 1)
    return m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]


def own_model(r: preview.PreviewRender, domain="line") -> np.ndarray:
    """(H, W, 3) f at the render's own n.l and sigma buffers (0 off the mask)."""
    theta = np.arccos(np.clip(r.n_dot_l.astype(np.float64), -1, 1))
    return np.where(r.mask[..., None], reflectance(theta[..., None], r.sigma.astype(np.float64), domain), 0.0)


# --- render_asset(camera=) ----------------------------------------------------------

@pytest.mark.parametrize("ortho", [True, False], ids=["ortho", "perspective"])
def test_camera_argument_aligns_another_low_poly(asset_a, lut, ortho):
    b = bumped_sphere()
    ra = preview.render_asset(asset_a, TEX, lut, opts(ortho))
    rb = preview.render_asset(b, TEX, lut, opts(ortho), camera=ra.camera)
    own = preview.render_asset(b, TEX, lut, opts(ortho))
    # the camera used is A's, field for field; the default light follows it
    assert all(np.array_equal(x, y) for x, y in zip(rb.camera, ra.camera))
    assert np.array_equal(rb.light_dir, ra.light_dir) and np.array_equal(rb.view_dir, ra.view_dir)
    assert iou(ra.mask, rb.mask) >= 0.99  # measured 0.994 / 0.995 (the bump adds a sliver at +x)
    # B's own framing differs: its bounding box is 3 % wider in x (centre 1.5 % r off, radius 1.5 % larger)
    assert np.linalg.norm(own.camera.centre - ra.camera.centre) > 0.01 * R
    assert own.camera.radius > 1.01 * ra.camera.radius
    assert iou(ra.mask, own.mask) < 0.99  # measured 0.976 / 0.973
    # oracle: B's fragments, projected on the CPU with A's camera, sit on the pixel centres
    m = rb.mask
    h = np.c_[rb.position[m], np.ones(m.sum())] @ ra.camera.matrix().T
    ndc = h[:, :2] / h[:, 3:]
    rows, cols = np.nonzero(m)
    px = np.c_[(ndc[:, 0] + 1) / 2 * PANEL[0] - 0.5 - cols, (1 - ndc[:, 1]) / 2 * PANEL[1] - 0.5 - rows]
    assert np.abs(px).max() <= 5e-3  # measured 4e-5 ortho, 5e-4 perspective; misaligned would be >= 1
    # matched pixels see the same point of the object: A vs B differ by tessellation only
    both = ra.mask & rb.mask & (rb.position[..., 0] < OFFSET[0] + 0.8 * R)
    gap = np.linalg.norm(rb.position[both] - ra.position[both], axis=1)
    gap_own = np.linalg.norm(own.position[both & own.mask] - ra.position[both & own.mask], axis=1)
    assert np.median(gap) <= 2e-3 * R and np.median(gap_own) > 5 * np.median(gap)  # 1.4e-3 r vs 1.9e-2 r


def test_camera_argument_is_validated(asset_a, lut):
    ra = preview.render_asset(asset_a, TEX, lut, opts())
    with pytest.raises(InputError, match="Camera"):
        preview.render_asset(asset_a, TEX, lut, opts(), camera=(0, 0, 1))
    with pytest.raises(InputError, match="aspect"):
        preview.render_asset(asset_a, TEX, lut, opts(size=(256, 128)), camera=ra.camera)
    # same aspect at another resolution is fine, and an explicit light still wins
    r = preview.render_asset(asset_a, TEX, lut, opts(size=(128, 128), light_dir=(0, 0, 2)), camera=ra.camera)
    assert np.array_equal(r.light_dir, [0, 0, 1]) and r.camera is ra.camera


# --- render_asset(shader=) ----------------------------------------------------------

def test_analytic_shader_matches_the_model(asset_a, lut):
    """No KeyError on the optimised-away sampler; within the approximation's 2e-4 at the own buffers."""
    ra = preview.render_asset(asset_a, TEX, None, opts(), shader="analytic")
    rl = preview.render_asset(asset_a, TEX, lut, opts())
    m = ra.mask
    assert m.sum() > 0.6 * np.pi * (PANEL[1] / 2.2) ** 2
    err_a = np.abs(ra.image[m] - own_model(ra)[m]).max()
    err_l = np.abs(rl.image[m] - own_model(rl)[m]).max()
    assert err_a <= 3e-4, err_a                              # measured 1.9e-4
    assert err_l <= lut.stats["max_error"] + 1e-4, err_l     # measured 2.4e-4 of a stated 9.8e-4
    for buf in ("mask", "n_dot_l", "sigma", "position", "normal"):  # the variants shade the same fragments
        assert np.array_equal(getattr(ra, buf), getattr(rl, buf)), buf
    assert ra.stats["sigma_clamped_pixels"] == 0
    # a LUT given to the analytic shader only sets the snippet's ranges: the same image
    with_lut = preview.render_asset(asset_a, TEX, lut, opts(), shader="analytic")
    assert np.array_equal(with_lut.image, ra.image)


def test_analytic_shader_does_not_clamp_sigma(asset_a):
    """sigma 0.5 rad above a 0.3 rad table: the LUT clamps (and says so), the analytic shader does not."""
    short = bake_generic(LutOptions(width=256, height=64, sigma_max=0.3, precision="half"), measure=False)
    rl = preview.render_asset(asset_a, TEX, short, opts())
    ra = preview.render_asset(asset_a, TEX, short, opts(), shader="analytic")
    m = ra.mask
    assert rl.stats["sigma_clamped_pixels"] == m.sum()  # R's sigma 0.5 > 0.3 everywhere
    assert ra.stats["sigma_clamped_pixels"] == 0
    assert np.abs(ra.image[m] - own_model(ra)[m]).max() <= 3e-4
    assert np.abs(rl.image[m][:, 0] - own_model(rl)[m][:, 0]).max() > 1e-2  # the clamp shows


def test_analytic_shader_without_lut_takes_the_asset_domain():
    """asset.lut["domain"] = "circle": the snippet's cdrf_analytic is the circle one (at large sigma they differ)."""
    big = sphere_asset(sigma0_m=tuple(4 * s for s in SIGMA0), lut={"domain": "circle"})  # sigma 2, 1, 0.5
    r = preview.render_asset(big, TEX, None, opts(), shader="analytic")
    m = r.mask
    assert np.abs(r.image[m] - own_model(r, "circle")[m]).max() <= 3e-4
    assert np.abs(r.image[m] - own_model(r, "line")[m]).max() > 1e-2


def test_shader_argument_is_validated(asset_a, lut):
    with pytest.raises(InputError, match="'glsl'"):
        preview.render_asset(asset_a, TEX, lut, opts(), shader="glsl")
    with pytest.raises(InputError, match="needs a LUT"):
        preview.render_asset(asset_a, TEX, None, opts())


# --- compare_renders --------------------------------------------------------------

@pytest.fixture(scope="module")
def renders(asset_a, lut):
    ra = preview.render_asset(asset_a, TEX, lut, opts())
    return {
        "lut": ra,
        "analytic": preview.render_asset(asset_a, TEX, None, opts(), shader="analytic", camera=ra.camera),
        "b": preview.render_asset(bumped_sphere(), TEX, lut, opts(), camera=ra.camera),
    }


def test_identical_renders_give_exactly_zero(renders):
    r = renders["lut"]
    d = compare.compare_renders(r, r, TOL)
    assert all(d[k] == 0.0 for k in STATS), {k: d[k] for k in STATS if d[k] != 0.0}
    want = eroded(r.mask)
    assert d["compared_pixels"] == want.sum() > 30000
    assert d["excluded_fraction"] == pytest.approx(1 - want.sum() / r.mask.sum(), abs=1e-15)  # the rim: 1.5 %
    fig = preview.render_asset(sphere_asset(offset=OFFSET), TEX, None,
                               opts(size=(2 * PANEL[0], PANEL[1]), layout="figure1"), shader="analytic")
    assert compare.compare_renders(fig, renders["analytic"], TOL)["total_max"] == 0.0  # the cdrf panel


def test_lut_against_analytic_is_the_lut_part_only(renders, lut):
    d = compare.compare_renders(renders["analytic"], renders["lut"], TOL)
    for part in ("geometric", "curvature"):
        assert d[f"{part}_rms"] == d[f"{part}_p99"] == d[f"{part}_max"] == 0.0
    assert 0 < d["lut_p99"] <= lut.stats["max_error"] + 3e-4, d["lut_p99"]  # measured p99 2.9e-4, max 3.7e-4
    for s in ("rms", "p99", "max"):
        assert d[f"lut_{s}"] == pytest.approx(d[f"total_{s}"], abs=1e-12)
        assert d[f"cdrf_{s}"] == pytest.approx(d[f"total_{s}"], abs=1e-12)
    # the independent oracle: the difference of the two images at the compared pixels
    ra, rl = renders["analytic"], renders["lut"]
    keep = eroded(ra.mask)
    diff = rl.image[keep].astype(np.float64) - ra.image[keep]
    assert d["lut_rms"] == pytest.approx(np.sqrt(np.mean(diff ** 2)), rel=1e-9)
    assert d["lut_max"] == pytest.approx(np.abs(diff).max(), rel=1e-9)


@pytest.mark.parametrize("factor", [0.6, 1.5])
def test_sigma0_change_is_the_curvature_part(asset_a, renders, lut, factor):
    """Same geometry, sigma0 scaled: geometric part 0, curvature part the model's change; at 1.5 the
    test's sigma (0.75 rad in R) passes the table's 0.6 and the clamp lands in the lut part, not there."""
    ref = renders["lut"]
    s0 = tuple(factor * s for s in SIGMA0)
    test = preview.render_asset(replace(asset_a, sigma0_m=s0), TEX, lut, opts(), camera=ref.camera)
    d = compare.compare_renders(ref, test, TOL)
    assert d["geometric_rms"] == d["geometric_max"] == 0.0
    keep = eroded(ref.mask)
    assert d["compared_pixels"] == keep.sum()
    theta = np.arccos(np.clip(ref.n_dot_l[keep].astype(np.float64), -1, 1))[:, None]
    want = reflectance(theta, np.array(s0) / R) - reflectance(theta, np.array(SIGMA0) / R)
    worst = np.abs(want).max(axis=1)
    assert worst.max() > 0.03  # a real change (sigma 0.5 -> 0.3 or 0.75 rad in R)
    assert d["curvature_rms"] == pytest.approx(np.sqrt(np.mean(want ** 2)), abs=1e-6)
    assert d["curvature_p99"] == pytest.approx(np.percentile(worst, 99), abs=1e-6)
    assert d["curvature_max"] == pytest.approx(worst.max(), abs=1e-6)
    parts = compare.error_parts(ref, test, TOL)
    assert np.abs(parts.curvature - want).max() <= 1e-6
    if factor < 1:
        assert test.stats["sigma_clamped_pixels"] == 0
        assert d["lut_max"] <= 2 * lut.stats["max_error"]  # two table errors at different sigma
    else:
        assert test.stats["sigma_clamped_pixels"] == d["compared_pixels"] + test.mask.sum() - keep.sum()
        assert d["lut_max"] > 1e-2


def test_parts_add_up_to_the_total(renders):
    """Another tessellation: every part moves, and total = geometric + curvature + lut per pixel."""
    parts = compare.error_parts(renders["lut"], renders["b"], TOL)
    assert np.abs(parts.total - (parts.geometric + parts.curvature + parts.lut)).max() <= 1e-12
    assert np.array_equal(parts.cdrf, parts.curvature + parts.lut)
    d = compare.summarize(parts)
    assert 1e-5 < d["geometric_rms"] < 1e-2 and d["curvature_max"] == 0.0  # sigma is 1/r on both
    assert d["cdrf_p99"] < d["geometric_p99"]


def test_tolerance_excludes_occluding_fragments(asset_a, lut, renders):
    """A small ball in front of A: its pixels see another surface, 0.7 r away, and are dropped."""
    ball_p, ball_n, ball_uv, ball_f = uv_sphere(0.25 * R, 24, 16)
    c = OFFSET + [0.3 * R, 0.2 * R, 1.5 * R]
    k = len(asset_a.positions)
    b = replace(asset_a, positions=np.r_[asset_a.positions, ball_p + c], normals=np.r_[asset_a.normals, ball_n],
                uv=np.r_[asset_a.uv, ball_uv], faces=np.r_[asset_a.faces, ball_f + k],
                curvature=np.full((k + len(ball_p), 1), 1 / R))
    ref = renders["lut"]
    test = preview.render_asset(b, TEX, lut, opts(), camera=ref.camera)
    on_ball = test.mask & (np.linalg.norm(test.position - c, axis=-1) < 0.3 * R)
    assert on_ball.sum() > 500
    d = compare.compare_renders(ref, test, TOL)
    want = eroded(ref.mask) & eroded(test.mask) & ~on_ball
    assert d["compared_pixels"] == want.sum()
    assert d["excluded_fraction"] == pytest.approx(1 - want.sum() / ref.mask.sum(), abs=1e-15)
    assert d["total_max"] == 0.0  # everything else is the same triangles: the same fragments
    loose = compare.compare_renders(ref, test, 10 * R)
    assert loose["compared_pixels"] > d["compared_pixels"] and loose["geometric_max"] > 0.1
    # nothing to compare (a ball in the frame's corner, beside A's disc): NaN, no exception
    corner = replace(asset_a, positions=ball_p * 0.3 + OFFSET + [R, R, 0], normals=ball_n, uv=ball_uv, faces=ball_f,
                     curvature=np.full((len(ball_p), 1), 1 / R))
    apart = preview.render_asset(corner, TEX, lut, opts(), camera=ref.camera)
    assert apart.mask.sum() > 20 and not (apart.mask & ref.mask).any()
    none = compare.compare_renders(ref, apart, TOL)
    assert none["compared_pixels"] == 0 and none["excluded_fraction"] == 1.0
    assert all(np.isnan(none[k]) for k in STATS)


def test_bad_inputs_raise_input_error(asset_a, lut, renders):
    ref = renders["lut"]
    own = preview.render_asset(bumped_sphere(), TEX, lut, opts())  # framed by itself
    with pytest.raises(InputError, match="different cameras"):
        compare.compare_renders(ref, own, TOL)
    lit = preview.render_asset(asset_a, TEX, lut, opts(light_dir=(0, 1, 1)), camera=ref.camera)
    with pytest.raises(InputError, match="light"):
        compare.compare_renders(ref, lit, TOL)
    small = preview.render_asset(asset_a, TEX, lut, opts(size=(128, 128)), camera=ref.camera)
    with pytest.raises(InputError, match="size"):
        compare.compare_renders(ref, small, TOL)
    for tol in (0.0, -1.0, float("nan"), "1mm"):
        with pytest.raises(InputError, match="tolerance_m"):
            compare.compare_renders(ref, ref, tol)
    with pytest.raises(InputError, match="domain"):
        compare.compare_renders(ref, ref, TOL, domain="sphere")
    with pytest.raises(InputError, match="PreviewRender"):
        compare.compare_renders(ref, ref.image, TOL)

"""The asset preview (preview.render_asset, load_asset, tonemap) against independent CPU oracles.

The fixture is an analytic UV sphere of radius r = 4 mm (64 x 40, 4992 faces, analytic
vertex normals) whose curvature texture holds 1/r, with sigma0 = 2, 1, 0.5 mm in R, G, B
(sigma = 0.5, 0.25, 0.125 rad).  Two oracles, both computed on the CPU from the documented
camera conventions, never from the renderer's own numbers:

* mesh: embree (trimesh) casts every pixel's ray at the same triangles and interpolates the
  vertex normals (and UVs) with its barycentrics: what the rasterizer should compute.  The
  GPU agrees with it to the LUT's error (measured: 2.3e-4 max, 5e-5 RMS per channel; normals
  1e-5; identical coverage).
* sphere: the ray's exact intersection with the sphere gives theta, compared with
  cdrf_bake.model.cdrf.reflectance(theta, sigma0 / r).  The faceting error is bounded per pixel
  by the angle between the interpolated normal (mesh oracle) and the exact one, since f is
  1-Lipschitz in theta (a Gaussian blur of the 1-Lipschitz clamped cosine).  Measured:
  facet angle 1.1e-3 rad inside 0.5 r, 5.5e-3 inside 0.95 r, 0.038 at the silhouette; f error
  9e-4 / 1.1e-3 max inside 0.9 r, 9.6e-3 at the silhouette.
"""

from __future__ import annotations

import json
import struct
from dataclasses import replace

import numpy as np
import pytest

from cdrf_bake.render import preview

from cdrf_bake.io import gltf_read
from cdrf_bake.core.errors import InputError
from cdrf_bake.io.asset import ExportAsset
from cdrf_bake.io.exr import read_exr, write_exr
from cdrf_bake.model.lut import LutOptions, bake_generic, bake_material
from cdrf_bake.io.lutfile import write_lut
from cdrf_bake.model.cdrf import DEON_SKIN, reflectance
from uvsphere import N_LAT, N_LON, R, SIGMA0, constant_texture, sphere_asset

PANEL = (256, 256)
LIGHT = np.array([1.0, 0.0, 0.3]) / np.linalg.norm([1.0, 0.0, 0.3])
FLOAT_TOL = 1e-4  # float32 shading and interpolation vs float64 (measured 1e-5 on normals)


@pytest.fixture(scope="module")
def lut():
    """Generic half table sized for sigma0 / r (sigma up to 0.5 rad): measured max error 2.0e-3."""
    return bake_generic(LutOptions(width=256, height=64, sigma_max=0.6, precision="half"))


@pytest.fixture(scope="module")
def lut_tol(lut):
    stated = lut.stats["max_error"]  # vs the exact model, bilinear fetch of the stored half values
    assert stated <= 5e-3
    return stated + FLOAT_TOL


@pytest.fixture(scope="module")
def sphere():
    return sphere_asset()


def options(ortho=True, **kw) -> preview.PreviewOptions:
    base = dict(light_dir=tuple(LIGHT), view_dir=(0.0, 0.0, -1.0), ortho=ortho, size=(2 * PANEL[0], PANEL[1]))
    base.update(kw)
    return preview.PreviewOptions(**base)


# --- CPU oracles ----------------------------------------------------------------

def expected_rays(ortho: bool, panel=PANEL, r=R, fov_deg=30.0):
    """(origins, directions) (H, W, 3) for a sphere of radius r at the origin seen along -z, Y up,
    from the documented framing: the sphere grown by 1.1 fills the shorter axis."""
    w, h = panel
    sx = -1 + 2 * (np.arange(w) + 0.5) / w
    sy = 1 - 2 * (np.arange(h) + 0.5) / h
    sx, sy = np.broadcast_arrays(sx[None, :], sy[:, None])
    aspect = w / h
    if ortho:
        short = 1.1 * r
        hx, hy = (short * aspect, short) if aspect >= 1 else (short, short / aspect)
        origins = np.stack([sx * hx, sy * hy, np.full_like(sx, 3 * r)], -1)
        dirs = np.broadcast_to([0.0, 0.0, -1.0], origins.shape)
    else:
        half = np.radians(fov_deg) / 2
        t = np.tan(half)
        tx, ty = (t * aspect, t) if aspect >= 1 else (t, t / aspect)
        dist = 1.1 * r / np.sin(half)
        origins = np.broadcast_to([0.0, 0.0, dist], sx.shape + (3,))
        dirs = np.stack([sx * tx, sy * ty, -np.ones_like(sx)], -1)
        dirs = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    return np.ascontiguousarray(origins, dtype=float), np.ascontiguousarray(dirs, dtype=float)


def exact_sphere(origins, dirs, r=R):
    """(hit mask, unit normal, sine of the angle between normal and ray) at the rays' first
    intersection with the sphere |x| = r (ortho: the distance from the image centre in radii)."""
    b = (origins * dirs).sum(-1)
    perp = origins - b[..., None] * dirs
    disc = r * r - (perp * perp).sum(-1)
    hit = disc >= 0
    t = -b - np.sqrt(np.clip(disc, 0, None))
    n = (origins + t[..., None] * dirs) / r
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return hit, n, np.sqrt(np.clip(1 - (n * dirs).sum(-1) ** 2, 0, 1))


def mesh_raycast(asset: ExportAsset, origins, dirs):
    """(hit mask, interpolated unit normal, interpolated uv) of each ray on the asset's triangles (embree)."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    tm = trimesh.Trimesh(asset.positions, asset.faces, process=False)
    shape = origins.shape[:2]
    tri, ray, loc = RayMeshIntersector(tm).intersects_id(origins.reshape(-1, 3), dirs.reshape(-1, 3),
                                                         multiple_hits=False, return_locations=True)
    bary = trimesh.triangles.points_to_barycentric(tm.triangles[tri], loc)
    corners = asset.faces[tri]
    n = (asset.normals[corners] * bary[..., None]).sum(1)
    uv = (asset.uv[corners] * bary[..., None]).sum(1)
    hit = np.zeros(shape[0] * shape[1], bool)
    hit[ray] = True
    normal, texcoord = np.zeros((hit.size, 3)), np.zeros((hit.size, 2))
    normal[ray] = n / np.linalg.norm(n, axis=1, keepdims=True)
    texcoord[ray] = uv
    return hit.reshape(shape), normal.reshape(shape + (3,)), texcoord.reshape(shape + (2,))


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample an (H, W, C) ordinary image (row 0 = v = 1) at bottom-left uv, clamp to edge."""
    h, w = image.shape[:2]
    x = uv[..., 0] * w - 0.5
    y = (1 - uv[..., 1]) * h - 0.5  # texel row i has its centre at v = 1 - (i + 0.5) / H
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]

    def at(yy, xx):
        return image[np.clip(yy, 0, h - 1).astype(int), np.clip(xx, 0, w - 1).astype(int)]

    return ((1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1))
            + fy * ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1)))


def panels(render):
    w = render.image.shape[1] // len(render.panels)
    return {name: render.image[:, i * w:(i + 1) * w] for i, name in enumerate(render.panels)}


# --- shading against the oracles --------------------------------------------------

@pytest.fixture(scope="module", params=[True, False], ids=["ortho", "perspective"])
def sphere_render(request, sphere, lut):
    ortho = request.param
    r = preview.render_asset(sphere, constant_texture(1 / R), lut, options(ortho))
    origins, dirs = expected_rays(ortho)
    return ortho, r, mesh_raycast(sphere, origins, dirs), exact_sphere(origins, dirs)


def test_camera_is_the_documented_framing(sphere_render):
    ortho, r, _, _ = sphere_render
    cam = r.camera
    assert cam.radius == pytest.approx(R, rel=1e-12) and np.allclose(cam.centre, 0, atol=1e-15)
    assert np.allclose(cam.forward, [0, 0, -1]) and np.allclose(cam.right, [1, 0, 0]) and np.allclose(cam.up, [0, 1, 0])
    want = 1.1 * R if ortho else np.tan(np.radians(15))
    assert cam.half_extent == pytest.approx((want, want), rel=1e-12)
    assert r.panels == ("lambert", "cdrf") and r.image.shape == (PANEL[1], 2 * PANEL[0], 3)
    assert r.image.dtype == np.float32 and r.mask.shape == r.image.shape[:2]


def test_shading_matches_mesh_raycast(sphere_render, sphere, lut_tol):
    """Same triangles, same rays: the GPU differs from the CPU only by the LUT and float32."""
    ortho, r, (hit, normal, _), _ = sphere_render
    mask = r.mask[:, PANEL[0]:]
    assert np.count_nonzero(mask ^ hit) <= 4  # silhouette pixels may round differently (measured 0)
    both = mask & hit
    assert np.abs(r.normal[both] - normal[both]).max() <= FLOAT_TOL
    ndl = normal[both] @ LIGHT
    p = panels(r)
    assert np.abs(p["lambert"][both] - np.maximum(ndl, 0)[:, None]).max() <= FLOAT_TOL
    for c, s0 in enumerate(SIGMA0):
        err = p["cdrf"][..., c][both] - reflectance(np.arccos(np.clip(ndl, -1, 1)), s0 / R)
        assert np.abs(err).max() <= lut_tol, (ortho, c, np.abs(err).max())
        assert np.sqrt(np.mean(err ** 2)) <= 2e-4  # measured 5e-5 .. 7e-5
    assert np.allclose(r.sigma[both], np.array(SIGMA0) / R, rtol=1e-6)
    assert r.stats["sigma_clamped_pixels"] == 0
    assert np.all(r.image[~r.mask] == 0) and np.all(r.normal[~mask] == 0)


def test_matches_exact_sphere_model(sphere_render, lut_tol):
    """CDRF vs reflectance(theta, sigma0 / r) at the exact ray-sphere hit; facets bounded per pixel."""
    ortho, r, (hit, mesh_n, _), (on_sphere, exact_n, sin_view) = sphere_render
    mask = r.mask[:, PANEL[0]:]
    # the mesh is inscribed in the sphere: coverage inside the disc, missing only a rim of pixels
    assert np.count_nonzero(mask & ~on_sphere) <= 2
    assert np.count_nonzero(on_sphere & ~mask) <= 0.005 * on_sphere.sum()  # measured 48 of 42.5k
    both = mask & hit & on_sphere
    facet = np.arccos(np.clip((mesh_n * exact_n).sum(-1), -1, 1))[both]
    theta = np.arccos(np.clip(exact_n[both] @ LIGHT, -1, 1))
    rho = sin_view[both]
    p = panels(r)
    assert facet[rho < 0.5].max() <= 2e-3 and facet.max() <= 0.1  # measured 1.1e-3; rim 0.038 ortho, 0.067 persp.
    assert np.all(np.abs(p["lambert"][both][:, 0] - np.maximum(np.cos(theta), 0)) <= FLOAT_TOL + facet)
    for c, s0 in enumerate(SIGMA0):
        err = np.abs(p["cdrf"][..., c][both] - reflectance(theta, s0 / R))
        assert np.all(err <= lut_tol + facet), (c, (err - facet).max())
        assert err[rho < 0.9].max() <= 2e-3  # measured 9e-4 .. 1.1e-3 (ortho)


def test_rgb_channels_differ_as_the_model_says(sphere_render):
    """Past the terminator the wider blur (larger sigma0) wraps more light: R > G > B; facing the light, less."""
    _, r, (hit, normal, _), _ = sphere_render
    cdrf = panels(r)["cdrf"]
    theta = np.arccos(np.clip(normal @ LIGHT, -1, 1))
    band = hit & r.mask[:, PANEL[0]:] & (theta > np.pi / 2 + 0.05) & (theta < np.pi / 2 + 0.4)
    assert band.sum() > 500
    rgb = cdrf[band]
    assert np.all(rgb[:, 0] > rgb[:, 1]) and np.all(rgb[:, 1] > rgb[:, 2])
    want = reflectance(theta[band][:, None], np.array(SIGMA0)[None, :] / R)
    assert np.abs((rgb[:, 0] - rgb[:, 2]) - (want[:, 0] - want[:, 2])).max() <= 5e-3
    assert (rgb[:, 0] - rgb[:, 2]).max() > 0.05  # a visible difference, not rounding
    # facing the light the blur lowers the peak instead (f(0, sigma) ~ exp(-sigma^2 / 2)): B > G > R
    lit = hit & r.mask[:, PANEL[0]:] & (theta < 0.3)
    rgb = cdrf[lit]
    assert np.all(rgb[:, 2] > rgb[:, 1]) and np.all(rgb[:, 1] > rgb[:, 0])
    want = reflectance(theta[lit][:, None], np.array(SIGMA0)[None, :] / R)
    assert np.abs((rgb[:, 2] - rgb[:, 0]) - (want[:, 2] - want[:, 0])).max() <= 5e-3


def test_curvature_texture_orientation_bilinear_and_channel_scale(lut):
    """Row 0 of the image is the top of the UV square (north here); bilinear at texel centres;
    each channel reads its own scale; sigma uses |curvature| (concave texels too)."""
    rng = np.random.default_rng(7)
    tex = rng.uniform(-1.5, 1.5, size=(8, 16, 2)).astype(np.float32) / R
    tex[:4, :, 0] = np.abs(tex[:4, :, 0])  # scale 0: positive in the top rows, signed below
    asset = sphere_asset(curvature=np.zeros((N_LAT + 1) * (N_LON + 1))[:, None].repeat(2, 1), scales_m=(0.0, 1e-3),
                         channel_scale=(0, 1, 1))
    r = preview.render_asset(asset, tex, lut, options(True, layout="cdrf", size=PANEL))
    hit, _, uv = mesh_raycast(asset, *expected_rays(True))
    both = hit & r.mask
    want = np.array(SIGMA0) * np.abs(bilinear(tex, uv[both])[:, [0, 1, 1]])
    # sampling weights in float32 (llvmpipe): 1e-5 of the texel range; a flip or half-texel shift is ~1e-1
    assert np.abs(r.sigma[both] - want).max() <= 1e-4 * np.abs(want).max()
    flipped = np.array(SIGMA0) * np.abs(bilinear(tex[::-1], uv[both])[:, [0, 1, 1]])
    assert np.abs(r.sigma[both] - flipped).max() > 0.1 * np.abs(want).max()


# --- conventions and framing ------------------------------------------------------

def test_light_from_plus_x_lights_the_plus_x_side(sphere, lut):
    r = preview.render_asset(sphere, constant_texture(1 / R), lut, options(light_dir=(2.0, 0.0, 0.0)))
    lam = panels(r)["lambert"][..., 0]
    x = r.position[..., 0]
    m = r.mask[:, :PANEL[0]]
    assert np.allclose(r.light_dir, [1, 0, 0])
    assert lam[m & (x > 0.1 * R)].min() > 0 and np.all(lam[m & (x < 0)] == 0)
    assert np.all(x[:, PANEL[0] // 2:][m[:, PANEL[0] // 2:]] > 0)  # +x is on the right


@pytest.mark.parametrize("view,seen", [((0, 0, -1), 1.0), ((0, 0, 1), -1.0)])
def test_view_dir_is_where_the_camera_looks(sphere, lut, view, seen):
    r = preview.render_asset(sphere, constant_texture(1 / R), lut, options(view_dir=view, light_dir=(1, 0, 0)))
    h, w = PANEL[1] // 2, PANEL[0] // 2
    centre = r.normal[h - 2:h + 2, w - 2:w + 2].reshape(-1, 3)
    assert np.allclose(centre, [0, 0, seen], atol=0.02)  # view (0,0,-1) sees the +z hemisphere
    assert np.all(r.position[r.mask[:, :PANEL[0]]][:, 2] * seen > -0.2 * R)
    # right = view x up: looking along +z the +x side (lit) is on the left of the image
    lam = panels(r)["lambert"][..., 0]
    left, right = lam[:, :w].sum(), lam[:, w:].sum()
    assert (right > left) if seen > 0 else (left > right)


def test_defaults_resolve_per_up_axis(sphere, lut):
    y = preview.render_asset(sphere, constant_texture(1 / R), lut, preview.PreviewOptions(size=(128, 64)))
    assert np.allclose(y.view_dir, [0, 0, -1]) and np.allclose(y.camera.up, [0, 1, 0])
    assert y.light_dir[0] > 0.9 and y.light_dir[2] > 0  # from the right, slightly in front
    z = preview.render_asset(replace(sphere, up_axis="Z"), constant_texture(1 / R), lut,
                             preview.PreviewOptions(size=(128, 64)))
    assert np.allclose(z.view_dir, [0, 1, 0]) and np.allclose(z.camera.up, [0, 0, 1])
    assert np.allclose(z.camera.right, [1, 0, 0])


@pytest.mark.parametrize("ortho", [True, False], ids=["ortho", "perspective"])
@pytest.mark.parametrize("size", [(300, 200), (100, 400)], ids=["wide", "tall"])
def test_both_projections_frame_an_offset_ellipsoid(lut, ortho, size):
    """Far from the origin and elongated: the bounding sphere still fills the shorter axis, no border pixel."""
    base = sphere_asset()
    stretch = np.array([3.0, 1.0, 0.5])
    asset = replace(base, positions=base.positions * stretch + [10.0, -5.0, 2.0])
    opts = preview.PreviewOptions(light_dir=(0, 1, 1), view_dir=(1, -1, -1), ortho=ortho, size=size, layout="cdrf")
    r = preview.render_asset(asset, constant_texture(1 / R), lut, opts)
    assert r.image.shape == (size[1], size[0], 3)
    m = r.mask
    short = min(size)
    assert m.sum() > 0.05 * short ** 2
    assert not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())
    rows, cols = np.nonzero(m)
    assert max(np.ptp(rows), np.ptp(cols)) > 0.3 * short  # fills a good part of the shorter axis
    assert np.allclose(r.camera.centre, [10.0, -5.0, 2.0], atol=1e-12)
    # fragment positions lie on the ellipsoid (float32 centred coordinates)
    p = (r.position[m] - [10.0, -5.0, 2.0]) / stretch
    assert np.abs(np.linalg.norm(p, axis=1) - R).max() <= 0.01 * R


def test_perspective_silhouette_size(sphere_render):
    """The sphere's silhouette cone, half-angle asin(r / d), covers tan(asin(1 / 1.1)) / tan(15 deg)
    of the shorter half-axis in perspective, 1 / 1.1 in ortho."""
    ortho, r, _, _ = sphere_render
    d = 1.1 / np.sin(np.radians(15))
    frac = 1 / 1.1 if ortho else np.tan(np.arcsin(1 / d)) / np.tan(np.radians(15))
    want = np.pi * (frac * PANEL[1] / 2) ** 2
    assert r.mask[:, PANEL[0]:].sum() == pytest.approx(want, rel=0.01)


def test_layout_cdrf_is_the_right_panel_of_figure1(sphere, lut):
    tex = constant_texture(1 / R)
    fig = preview.render_asset(sphere, tex, lut, options(size=(256, 128)))
    one = preview.render_asset(sphere, tex, lut, options(size=(128, 128), layout="cdrf"))
    assert one.panels == ("cdrf",) and one.image.shape == (128, 128, 3)
    assert np.array_equal(one.image, fig.image[:, 128:]) and np.array_equal(one.mask, fig.mask[:, 128:])
    assert np.array_equal(fig.mask[:, :128], fig.mask[:, 128:])  # same camera in both panels


# --- validation -----------------------------------------------------------------

@pytest.mark.parametrize("kw,flag", [
    (dict(light_dir=(0, 0, 0)), "--light-dir"),
    (dict(light_dir=(1, 0)), "--light-dir"),
    (dict(view_dir=(0, float("nan"), 1)), "--view-dir"),
    (dict(size=(0, 64)), "--size"),
    (dict(size=(64.5, 64)), "--size"),
    (dict(size=(64,)), "--size"),
    (dict(size=(101, 64)), "even"),
    (dict(size=(5000, 64)), "--size"),
    (dict(layout="lambert"), "--layout"),
    (dict(exposure=0.0), "--exposure"),
    (dict(exposure=float("inf")), "--exposure"),
    (dict(fov_deg=0.0), "--fov"),
    (dict(ortho="yes"), "--ortho"),
])
def test_bad_options_raise_input_error(kw, flag):
    with pytest.raises(InputError, match=flag):
        preview.PreviewOptions(**kw).validate()


def test_odd_width_is_fine_for_one_panel():
    assert preview.PreviewOptions(size=(101, 64), layout="cdrf").validate().panel_size == (101, 64)


def test_bad_render_inputs_raise_input_error(sphere, lut):
    tex = constant_texture(1 / R)
    with pytest.raises(InputError, match="generic LUT"):  # a material model's table renders (test_profile_bake)
        material = bake_material(DEON_SKIN.single(2e-3), opts=LutOptions(width=16, height=16), measure=False)
        preview.render_asset(sphere, tex, material, options())
    with pytest.raises(InputError, match="channel_scale"):
        preview.render_asset(replace(sphere, channel_scale=(0, 1, 1)), tex, lut, options())
    bad = tex.copy()
    bad[3, 4, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        preview.render_asset(sphere, bad, lut, options())
    with pytest.raises(InputError, match="extent"):
        flat = replace(sphere, positions=np.zeros_like(sphere.positions))
        preview.render_asset(flat, tex, lut, options())


# --- tonemap and files ------------------------------------------------------------

def test_tonemap_is_clamp_and_srgb():
    x = np.array([[[0.0, 0.5, 1.0], [2.0, -1.0, np.nan], [0.002, 0.0031308, 0.2]]], np.float32)
    got = preview.tonemap(x)
    srgb = lambda v: 1.055 * v ** (1 / 2.4) - 0.055  # noqa: E731
    want = [[[0, round(255 * srgb(0.5)), 255], [255, 0, 0],
             [round(255 * 12.92 * 0.002), round(255 * 0.0404482), round(255 * srgb(0.2))]]]
    assert got.dtype == np.uint8 and got.tolist() == want
    assert preview.tonemap(x * 0.5, exposure=2.0).tolist() == got.tolist()


def test_png_has_the_size_and_is_deterministic(tmp_path, sphere, lut):
    from PIL import Image

    opts = options(size=(200, 120), ortho=False)
    paths = []
    for k in range(2):
        r = preview.render_asset(sphere, constant_texture(1 / R), lut, opts)
        paths.append(tmp_path / f"p{k}.png")
        preview.write_png(paths[-1], preview.tonemap(r.image, opts.exposure))
    assert paths[0].read_bytes() == paths[1].read_bytes()
    with Image.open(paths[0]) as im:
        assert im.size == (200, 120) and im.mode == "RGB"
        px = np.asarray(im)
    assert np.array_equal(px, preview.tonemap(r.image)) and np.all(px[~r.mask] == 0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p0.png", "p1.png"]  # no temporaries left
    with pytest.raises(InputError):
        preview.write_png(tmp_path / "x.png", r.image)


def test_write_linear_exr_round_trips(tmp_path, sphere, lut):
    r = preview.render_asset(sphere, constant_texture(1 / R), lut, options(size=(64, 32)))
    preview.write_linear(tmp_path / "lin.exr", r)
    ch, header = read_exr(tmp_path / "lin.exr")
    assert ch["R"].dtype == np.float32
    assert np.array_equal(np.stack([ch[c] for c in "RGB"], -1), r.image)
    assert np.array_equal(ch["A"] > 0.5, r.mask) and "lambert | cdrf" in header["cdrf:preview_panels"]


# --- reading an asset back --------------------------------------------------------

def tiny_glb(path, asset: ExportAsset, rotation=None) -> None:
    """A GLB in the documented layout, written independently of export/gltf.py."""
    blob, views, accessors = bytearray(), [], []

    def add(array: np.ndarray, ctype: int, kind: str) -> int:
        data = np.ascontiguousarray(array).tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob.extend(data + b"\0" * (-len(data) % 4))
        accessors.append({"bufferView": len(views) - 1, "componentType": ctype, "count": len(array), "type": kind})
        return len(accessors) - 1

    f32 = np.float32
    pos = asset.positions.astype(f32)
    attrs = {"POSITION": add(pos, 5126, "VEC3"), "NORMAL": add(asset.normals.astype(f32), 5126, "VEC3"),
             "TEXCOORD_0": add(np.c_[asset.uv[:, 0], 1 - asset.uv[:, 1]].astype(f32), 5126, "VEC2"),
             "_CURVATURE": add(asset.curvature.astype(f32), 5126,
                               ["SCALAR", "VEC2", "VEC3", "VEC4"][asset.curvature.shape[1] - 1])}
    accessors[attrs["POSITION"]].update(min=pos.min(0).tolist(), max=pos.max(0).tolist())
    node = {"name": asset.name, "mesh": 0}
    if rotation is not None:
        node["rotation"] = rotation
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [node],
           "meshes": [{"primitives": [{"attributes": attrs, "material": 0, "mode": 4,
                                       "indices": add(asset.faces.astype(np.uint32).ravel(), 5125, "SCALAR")}]}],
           "materials": [{"pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0,
                                                   "roughnessFactor": 0.5}, "extras": {"cdrf": asset.cdrf_params()}}],
           "buffers": [{"byteLength": len(blob)}], "bufferViews": views, "accessors": accessors}
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + len(blob)
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<II", len(text), 0x4E4F534A) + text
                     + struct.pack("<II", len(blob), 0x004E4942) + bytes(blob))


def write_sidecars(folder, image: np.ndarray, lut) -> None:
    chans = {c: image[..., i] for i, c in enumerate("RGB"[:image.shape[2]])}
    chans["A"] = np.ones(image.shape[:2], np.float32)
    write_exr(folder / "curvature.exr", chans, {}, precision="float")
    write_lut(folder / "lut.exr", lut)


TEXTURES = {"curvature_exr": "curvature.exr", "lut": "lut.exr", "curvature_png": "curvature.png"}


@pytest.fixture()
def baked(tmp_path, lut):
    """OUTDIR with asset.glb (tiny writer), the sidecars and a manifest; a 2-scale texture, top rows differ."""
    image = np.full((16, 32, 2), 1 / R, np.float32)
    image[:8, :, 1] = 0.5 / R
    asset = sphere_asset(curvature=np.full(((N_LAT + 1) * (N_LON + 1), 2), 1 / R), scales_m=(0.0, 1e-3),
                         channel_scale=(0, 1, 1), textures=TEXTURES, png_decode=((2000.0, -1000.0),) * 2,
                         lut=dict(v_axis="sigma", v_max=lut.v_max, width=lut.width, height=lut.height),
                         material="marble", name="ball")
    tiny_glb(tmp_path / "asset.glb", asset)
    write_sidecars(tmp_path, image, lut)
    (tmp_path / "manifest.json").write_text(json.dumps({"outputs": {"glb": {"file": "asset.glb", "sha256": "x"}}}))
    return tmp_path, asset, image


def check_loaded(loaded, asset: ExportAsset, image, lut) -> None:
    got, img, got_lut = loaded
    f32 = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    assert np.array_equal(got.positions, f32(asset.positions)) and np.array_equal(got.normals, f32(asset.normals))
    assert np.allclose(got.uv, asset.uv, atol=1e-7) and np.array_equal(got.faces, asset.faces)
    assert got.curvature.shape == asset.curvature.shape
    assert got.cdrf_params() == json.loads(json.dumps(asset.cdrf_params()))
    assert got.name == asset.name and got.up_axis == asset.up_axis
    assert img.dtype == np.float32 and np.array_equal(img, image)
    assert np.array_equal(got_lut.table, lut.table.astype(np.float16).astype(np.float64)) and got_lut.v_max == lut.v_max


def test_load_asset_from_glb_and_outdir(baked, lut):
    folder, asset, image = baked
    import trimesh

    assert len(trimesh.load(folder / "asset.glb", force="mesh").faces) == len(asset.faces)  # the fixture is valid glTF
    check_loaded(gltf_read.load_asset(folder / "asset.glb"), asset, image, lut)
    check_loaded(gltf_read.load_asset(folder), asset, image, lut)
    got, img, got_lut = gltf_read.load_asset(folder)
    a = preview.render_asset(got, img, got_lut, options(size=(128, 64)))
    b = preview.render_asset(asset, image, lut, options(size=(128, 64)))
    assert np.array_equal(a.mask, b.mask) and np.abs(a.image - b.image).max() <= 1e-3
    # channel_scale (0, 1, 1): G and B read scale 1, whose top rows (north) are half as curved
    north = a.mask[:, 64:] & (a.position[..., 1] > 0.2 * R)
    assert np.allclose(a.sigma[north][:, 1], SIGMA0[1] * 0.5 / R, rtol=1e-5)
    assert np.allclose(a.sigma[north][:, 0], SIGMA0[0] / R, rtol=1e-5)


def test_load_asset_reads_the_z_up_rotation_and_applies_others(tmp_path, lut):
    asset = sphere_asset(textures=TEXTURES, up_axis="Z")
    tiny_glb(tmp_path / "z.glb", asset, rotation=[-0.7071067811865476, 0.0, 0.0, 0.7071067811865476])
    write_sidecars(tmp_path, constant_texture(1 / R), lut)
    z = gltf_read.load_asset(tmp_path / "z.glb")[0]
    assert z.up_axis == "Z" and np.array_equal(z.positions, asset.positions.astype(np.float32))  # data as baked
    # any other node transform is applied (45 degrees about Z here) and the result is Y-up
    tiny_glb(tmp_path / "t.glb", asset, rotation=[0.0, 0.0, np.sin(np.pi / 8), np.cos(np.pi / 8)])
    t = gltf_read.load_asset(tmp_path / "t.glb")[0]
    c = np.cos(np.pi / 4)
    rot = np.array([[c, -c, 0], [c, c, 0], [0, 0, 1]])
    assert t.up_axis == "Y"
    assert np.allclose(t.positions, asset.positions.astype(np.float32) @ rot.T, atol=1e-12)
    assert np.allclose(t.normals, asset.normals.astype(np.float32) @ rot.T, atol=1e-7)


def test_load_asset_errors_are_one_input_error(baked, tmp_path_factory):
    folder, asset, _ = baked
    glb = folder / "asset.glb"
    other = tmp_path_factory.mktemp("bad")

    def fails(path, match):
        with pytest.raises(InputError, match=match) as e:
            gltf_read.load_asset(path)
        assert "\n" not in str(e.value)

    fails(other / "missing.glb", "no such file")
    fails(other, "manifest.json")
    (other / "manifest.json").write_text('{"outputs": {}}')
    fails(other, "wrote no glTF asset")
    fails(folder / "manifest.json", ".glb or .gltf")
    data = glb.read_bytes()
    (other / "magic.glb").write_bytes(b"gLTF" + data[4:])
    fails(other / "magic.glb", "magic")
    (other / "short.glb").write_bytes(data[: len(data) // 2])
    fails(other / "short.glb", "short.glb")
    plain = sphere_asset()
    tiny_glb(other / "plain.glb", plain)
    doc = json.loads(data[20:20 + struct.unpack_from("<I", data, 12)[0]])
    doc["materials"][0].pop("extras")
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob = data[20 + struct.unpack_from("<I", data, 12)[0]:]
    (other / "noextras.glb").write_bytes(struct.pack("<4sII", b"glTF", 2, 20 + len(text) + len(blob))
                                         + struct.pack("<II", len(text), 0x4E4F534A) + text + blob)
    fails(other / "noextras.glb", "extras.cdrf")
    fails(other / "plain.glb", "curvature_exr")  # textures empty: no sidecar named
    write_exr(folder / "curvature.exr", {"R": np.ones((4, 4), np.float32)}, {}, precision="float")
    fails(glb, "lacks channel G")  # channel_scale (0, 1, 1) needs scale 1
    (folder / "curvature.exr").unlink()
    fails(glb, "curvature.exr")


def test_round_trip_through_export_gltf_and_textures(tmp_path, lut):
    """export/gltf.py and export/textures.py (when in the tree) write what load_asset reads: the same
    asset, all four scales of the texture (R, G, B, scale3.Y), the same render; Y-up and Z-up."""
    gltf = pytest.importorskip("cdrf_bake.io.gltf")
    textures = pytest.importorskip("cdrf_bake.io.textures")
    k = (N_LAT + 1) * (N_LON + 1)
    image = (np.arange(4, dtype=np.float32)[None, None, :] + 1) / R * np.ones((16, 32, 1), np.float32)
    coverage = np.ones((16, 32), bool)
    for up in ("Y", "Z"):
        asset = sphere_asset(textures=TEXTURES, up_axis=up, curvature=np.full((k, 4), 1 / R),
                             scales_m=(0.0, 1e-3, 2e-3, 4e-3), channel_scale=(3, 1, 0),
                             lut=dict(v_axis="sigma", v_max=lut.v_max), name=f"ball{up}")
        png, _ = textures.encode_curvature_png(image, coverage)
        gltf.write_gltf(tmp_path / f"{up}.glb", asset, png)
        textures.write_curvature_exr(tmp_path / "curvature.exr", image, coverage, asset.scales_m, precision="float")
        write_lut(tmp_path / "lut.exr", lut)
        loaded = gltf_read.load_asset(tmp_path / f"{up}.glb")
        check_loaded(loaded, asset, image, lut)
        a = preview.render_asset(*loaded, options(size=(64, 32), light_dir=(0, 0, 1)))
        b = preview.render_asset(asset, image, lut, options(size=(64, 32), light_dir=(0, 0, 1)))
        assert np.array_equal(a.mask, b.mask) and np.abs(a.image - b.image).max() <= 1e-3
        m = a.mask[:, 32:]
        assert np.allclose(a.sigma[m], np.array(SIGMA0) * [4, 2, 1] / R, rtol=1e-6)  # scales 3, 1, 0

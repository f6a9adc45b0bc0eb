"""The bake's sample grid handed out in bands (cdrf_bake.geometry.raster.SampleGrid) and the GL
rasterizer's strips: memory bounds that must not change a byte.

Oracles: np.flatnonzero of the face grid (the covered samples, in row-major order, and their faces),
and the same bake with one band for the whole grid (the band size must not change a byte of the
curvature or normal-map image, supersampled or not, nor the face ids the GL rasterizer reads back).
"""

from __future__ import annotations

import numpy as np
import pytest

import surfaces as S
from cdrf_bake.core.errors import DependencyError
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry import raster
from cdrf_bake.geometry.bake import BakeOptions, bake
from cdrf_bake.geometry.normalmap import bake_normal_map
from cdrf_bake.geometry.raster import SampleGrid, rasterize
from cdrf_bake.geometry.repair import vertex_normals
from cdrf_bake.geometry.simplify import SimplifyOptions, simplify

R = 0.02


@pytest.fixture(scope="module")
def sphere():
    from cdrf_bake.geometry.unwrap import unwrap

    v, f, *_ = S.sphere(r=R, faces=4_000)
    src = Mesh(np.asarray(v, np.float64), np.asarray(f, np.int64))
    low = unwrap(simplify(src, SimplifyOptions(target_faces=500, hausdorff_samples=500)).mesh).mesh
    return src, low


@pytest.mark.parametrize("faces", [300, 70_000])
def test_grid_bands_are_the_covered_samples_in_order(faces):
    rng = np.random.default_rng(1)
    h, w, n = 12, 10, 3
    fid = rng.integers(-1, faces, (h * n, w * n)).astype(np.int32)
    fid[:n] = -1  # an empty band of rows
    grid = SampleGrid(fid, h, w, n, per=2 * w * n * n)  # two texel rows a band
    assert grid.cells.dtype == (np.uint16 if faces < 65_535 else np.uint32)
    want = np.flatnonzero(fid.ravel() >= 0)
    got, got_faces, rows = [], [], []
    for r0, r1, a, b in grid.bands():
        lin, f = grid.band(r0, r1)
        assert len(lin) == b - a and lin.dtype == np.int64 and f.dtype == np.int64
        assert ((lin // (w * n)) // n >= r0).all() and ((lin // (w * n)) // n < r1).all()  # the band's texel rows
        got.append(lin), got_faces.append(f), rows.append((r0, r1))
    assert rows[0] == (0, 2) and rows[-1] == (10, 12) and len(rows) == 6
    assert np.array_equal(np.concatenate(got), want)
    assert np.array_equal(np.concatenate(got_faces), fid.ravel()[want])
    assert grid.samples == len(want)


@pytest.mark.parametrize("supersample", [1, 3])
def test_band_size_does_not_change_a_byte(sphere, monkeypatch, supersample):
    src, low = sphere
    values = np.c_[src.vertices, src.vertices[:, :1] * src.vertices[:, 1:2] / R ** 2]
    opts = BakeOptions(size=96, supersample=supersample, rasterizer="numpy")
    cn = vertex_normals(low)[low.faces]
    whole = bake(low, src, values, opts)
    wmap = bake_normal_map(low, cn, src, vertex_normals(src), opts)
    monkeypatch.setattr(raster, "BAND_SAMPLES", 700)  # a few texel rows a band
    banded = bake(low, src, values, opts)
    bmap = bake_normal_map(low, cn, src, vertex_normals(src), opts)
    assert banded.image.tobytes() == whole.image.tobytes()
    assert bmap.image.tobytes() == wmap.image.tobytes()
    assert banded.stats.lookups == whole.stats.lookups > 0.3 * (96 * supersample) ** 2
    # and the bake is right: the linear channels are the sphere's points (within the cage)
    cov = whole.coverage
    radius = np.linalg.norm(whole.image[cov][:, :3], axis=1)
    assert np.abs(radius / R - 1).max() < 0.01


def test_gl_strips_read_back_the_whole_grid(sphere, monkeypatch):
    _, low = sphere
    uv = np.asarray(low.corner_uv, np.float64)
    try:
        fid, overlap, _ = rasterize(uv, 300, 256, "gl")
    except DependencyError:
        pytest.skip("no GL context")
    monkeypatch.setattr(raster, "GL_STRIP_TEXELS", 256 * 7)  # 7 rows a strip, the last one short
    fid2, overlap2, _ = rasterize(uv, 300, 256, "gl")
    assert np.array_equal(fid, fid2) and np.array_equal(overlap, overlap2)
    ref, _, _ = rasterize(uv, 300, 256, "numpy")  # independent: the exact rasterizer
    assert (fid != ref).mean() < 1e-3 and (fid >= 0).mean() > 0.3


def test_compiled_interpolation_is_the_numpy_bit_for_bit():
    from cdrf_bake.geometry.texel_kernels import interpolate_into
    from cdrf_bake.geometry.texels import interpolate

    rng = np.random.default_rng(3)
    n, m, k = 500, 800, 10_000
    faces = rng.integers(0, n, (m, 3))
    face = rng.integers(0, m, k).astype(np.int32)
    bary = rng.random((k, 2)).astype(np.float32) / 2
    for values in (rng.normal(size=(n, 4)), rng.normal(size=(n, 5))[:, 1:]):  # contiguous and a column slice
        got = np.empty((k, values.shape[1]))
        interpolate_into(values, faces, face, bary, got)
        assert got.tobytes() == interpolate(values, faces, face, bary).tobytes()
    # and it interpolates: a linear field is reproduced at the barycentric point
    p = rng.random((n, 3))
    interpolate_into(p, faces, face, bary, got := np.empty((k, 3)))
    b = bary.astype(np.float64)
    want = p[faces[face, 0]] * (1 - b[:, :1] - b[:, 1:]) + p[faces[face, 1]] * b[:, :1] + p[faces[face, 2]] * b[:, 1:]
    assert np.abs(got - want).max() < 1e-15


def test_compiled_ray_starts_are_the_numpy_bit_for_bit(sphere):
    """texel_kernels.ray_starts gives the float32 rays of LowTables.points and Source.rays' (p + cage n, -n),
    with normals interpolated between opposite corners."""
    from cdrf_bake.geometry.raster import centres
    from cdrf_bake.geometry.texel_kernels import ray_starts
    from cdrf_bake.geometry.transfer import LowTables

    src, low = sphere
    rng = np.random.default_rng(5)
    m = len(low.faces)
    rays = vertex_normals(low)[low.faces]
    rays[:5, 1] = -rays[:5, 0]                 # opposite corner normals: the interpolated normal can cancel
    rays[:5, 2] = 0.0
    lowt = LowTables(low, np.asarray(low.corner_uv, np.float64), src.bounds.mean(0), rays)
    h, w, k = 300, 200, 30_000
    lin = rng.integers(0, h * w, k)
    faces = rng.integers(0, m, k)
    faces[:2000] = rng.integers(0, 5, 2000)
    p, n = lowt.points(faces, *centres(lin, h, w))
    cage = 1e-3
    o, d = np.empty((k, 3), np.float32), np.empty((k, 3), np.float32)
    ray_starts(lowt.table, lowt.face_normal, faces, lin, h, w, cage, o, d)
    assert o.tobytes() == (p + cage * n).astype(np.float32).tobytes()
    assert d.tobytes() == (-n).astype(np.float32).tobytes()
    assert np.abs(np.linalg.norm(d.astype(np.float64), axis=1) - 1).max() < 1e-6

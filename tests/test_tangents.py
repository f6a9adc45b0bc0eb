"""MikkTSpace tangents (cdrf_bake.geometry.tangents) against Blender 5's and against dP/du.

tests/data/mikktspace_blender.npz is Blender 5.0.1's ``Mesh.calc_tangents`` on a 12x8 UV sphere and
a 12x8 torus with one half of its UVs mirrored, with Blender's own float32 positions, corner normals
and UVs (scripts/mikktspace_reference.py store).  On larger meshes (a 64x32 UV sphere, a 96x48
torus, Spot) the same script measures at most 1.8e-3 degrees (float32 rounding) and no sign differs.
"""

from pathlib import Path

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.geometry.tangents import mikktspace

REFERENCE = Path(__file__).parent / "data" / "mikktspace_blender.npz"


def _angles_deg(a, b):
    a, b = (np.asarray(x, np.float64).reshape(-1, 3) for x in (a, b))  # float32 dots: 0.02 deg of rounding
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip((a * b).sum(1), -1, 1)))


@pytest.mark.parametrize("name", ["sphere", "mirror"])
def test_equals_blender(name):
    with np.load(REFERENCE) as d:
        ref = {k[len(name) + 1:]: d[k] for k in d.files if k.startswith(name + "_")}
    t = mikktspace(ref["vertices"].astype(np.float64), ref["faces"], ref["normals"].astype(np.float64),
                   ref["corner_uv"].astype(np.float64))
    assert t.shape == ref["faces"].shape + (4,)
    # measured 1.4e-4 / 2.2e-4 degrees; 4e-6 with Blender's polynomial acos for the corner angles
    assert _angles_deg(t[..., :3], ref["tangents"]).max() < 1e-3
    assert np.array_equal(t[..., 3], ref["signs"])
    if name == "mirror":  # the folded half is mirrored: both signs occur
        assert set(np.unique(t[..., 3])) == {-1.0, 1.0}
    n = ref["normals"].astype(np.float64)
    assert np.abs((t[..., :3] * n).sum(-1)).max() < 1e-6      # orthogonal to the corner normal
    assert np.abs(np.linalg.norm(t[..., :3], axis=-1) - 1).max() < 1e-12


def _plane(n=9, seed=0):
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    x[1:-1, 1:-1] += rng.uniform(-0.3, 0.3, (n - 2, n - 2)) / n
    y[1:-1, 1:-1] += rng.uniform(-0.3, 0.3, (n - 2, n - 2)) / n
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.r_[np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]]
    return v, f


@pytest.mark.parametrize("mirrored", [False, True])
def test_plane_tangent_is_dp_du(mirrored):
    """uv = A (x, y), A rotated, anisotropically scaled and maybe mirrored: P = A^-1 uv, so the
    tangent is A^-1's first column normalised and w = sign(det A), exactly, on every corner."""
    v, f = _plane()
    rot = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    a = rot @ np.diag([2.0, 0.5])
    if mirrored:
        a = a @ np.diag([1.0, -1.0])
    uv = (v[:, :2] @ a.T)[f]
    normals = np.broadcast_to([0.0, 0.0, 1.0], f.shape + (3,))
    t = mikktspace(v, f, normals, uv)
    dpdu = np.linalg.inv(a)[:, 0]
    expect = np.r_[dpdu / np.linalg.norm(dpdu), 0.0]
    assert np.abs(t[..., :3] - expect).max() < 1e-12
    assert (t[..., 3] == (-1.0 if mirrored else 1.0)).all()
    # the bitangent w N x T is dP/dv made orthogonal to T (A's skew removed), on dP/dv's side
    b = t[..., 3:] * np.cross([0.0, 0.0, 1.0], t[..., :3])
    dpdv = np.r_[np.linalg.inv(a)[:, 1], 0.0]
    ortho = dpdv - (dpdv @ expect) * expect
    assert np.abs(b - ortho / np.linalg.norm(ortho)).max() < 1e-12


def _cylinder(n_around, n_along=6, r=1.0, length=1.0):
    """Open cylinder along z, u = angle / 2 pi (seam at u = 0), v = z / length; analytic normals."""
    i, j = np.meshgrid(np.arange(n_around + 1), np.arange(n_along + 1), indexing="ij")
    th = 2 * np.pi * i / n_around
    v = np.c_[r * np.cos(th).ravel(), r * np.sin(th).ravel(), (length * j / n_along).ravel()]
    uv = np.c_[(i / n_around).ravel(), (j / n_along).ravel()]
    idx = np.arange(len(v)).reshape(n_around + 1, n_along + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    f = np.r_[np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]]
    normals = np.c_[v[:, :2] / r, np.zeros(len(v))]
    return v, f, normals[f], uv[f], th


@pytest.mark.parametrize("n_around", [32, 128])
def test_cylinder_tangent_is_dp_du(n_around):
    """T = dP/du / |dP/du| = (-sin, cos, 0) at every corner; the discrete faces' directions are
    chords, each Δθ/2 off it at a vertex, so the error is below Δθ/2 and shrinks with Δθ."""
    v, f, n, uv, th = _cylinder(n_around)
    t = mikktspace(v, f, n, uv)
    p = v[f]
    theta = np.arctan2(p[..., 1], p[..., 0])
    exact = np.stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)], -1)
    err = _angles_deg(t[..., :3], exact)
    half_step = np.degrees(np.pi / n_around)
    assert err.max() < half_step
    assert (t[..., 3] == 1.0).all()
    # interior columns have both neighbours in one group: the chords' deviations nearly cancel
    assert np.median(err) < 0.1 * half_step


def test_uv_seam_splits_nothing_on_a_smooth_chart():
    """Vertices on the cylinder's seam (u = 0 and u = 1) are separate welded vertices, yet both
    sides get the same analytic tangent (the seam separates groups, not directions)."""
    v, f, n, uv, _ = _cylinder(64)
    t = mikktspace(v, f, n, uv)
    p = v[f]
    on_seam = np.abs(p[..., 1]) < 1e-12
    on_seam &= p[..., 0] > 0
    assert on_seam.sum() >= 12
    assert np.abs(t[on_seam][:, :3] - [0.0, 1.0, 0.0]).max() < np.radians(180 / 64)


def test_bad_input_is_an_input_error():
    v, f = _plane(3)
    n = np.broadcast_to([0.0, 0.0, 1.0], f.shape + (3,))
    uv = v[f][..., :2]
    with pytest.raises(InputError, match="UVs"):
        mikktspace(v, f, n, uv[:-1])
    bad = uv.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        mikktspace(v, f, n, bad)
    with pytest.raises(InputError, match="does not exist"):
        mikktspace(v, f + len(v), n, uv)


def test_zero_uv_area_takes_a_neighbours_tangent():
    """A face whose UVs collapse to a point has no direction of its own (mikktspace joins it to any
    group): its corners still get unit tangents orthogonal to the normal, none NaN."""
    v, f = _plane(5)
    uv = v[f][..., :2].copy()
    uv[3] = uv[3, 0]
    n = np.broadcast_to([0.0, 0.0, 1.0], f.shape + (3,))
    t = mikktspace(v, f, n, uv)
    assert np.isfinite(t).all()
    assert np.abs(np.linalg.norm(t[..., :3], axis=-1) - 1).max() < 1e-12
    assert np.abs(t[..., 2]).max() < 1e-12
    assert np.abs(t[[0, 1, 2, 4], :, :3] - [1.0, 0.0, 0.0]).max() < 1e-12


@pytest.mark.parametrize("seed", range(6))
def test_random_and_degenerate_meshes(seed):
    """Random soups with shared vertices, repeated and zero-area faces, collapsed and mirrored UVs,
    non-manifold edges: every corner gets a finite unit tangent orthogonal to its unit normal and
    w = +-1; nothing raises."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(30, 3))
    f = rng.integers(0, 30, (60, 3))
    f[:5] = f[5:10]                      # repeated faces (non-manifold edges)
    f[10, 1] = f[10, 0]                  # a face with two equal vertices
    uv = rng.random((60, 3, 2))
    uv[11] = uv[11, 0]                   # UVs collapsed to a point
    uv[12, 2] = uv[12, 0] + 2 * (uv[12, 1] - uv[12, 0])  # collinear UVs
    n = rng.normal(size=(60, 3, 3))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    t = mikktspace(v, f, n, uv)
    assert np.isfinite(t).all()
    assert np.abs(np.linalg.norm(t[..., :3], axis=-1) - 1).max() < 1e-9
    assert np.abs((t[..., :3] * n).sum(-1)).max() < 1e-9
    assert set(np.unique(t[..., 3])) <= {-1.0, 1.0}


def test_empty_mesh():
    assert mikktspace(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3, 3)),
                      np.zeros((0, 3, 2))).shape == (0, 3, 4)


def test_split_vertices_at_a_mirror_line():
    """The torus with its u folded at 0.5 shares the fold's vertices between a w = +1 and a w = -1
    side: each such vertex gets one copy; every corner's output vertex carries its own tangent."""
    from cdrf_bake.geometry.tangents import split_vertices

    with np.load(REFERENCE) as d:
        ref = {k[len("mirror_"):]: d[k] for k in d.files if k.startswith("mirror_")}
    v, f = ref["vertices"].astype(np.float64), ref["faces"]
    t = mikktspace(v, f, ref["normals"].astype(np.float64), ref["corner_uv"].astype(np.float64))
    index, faces, tangents = split_vertices(f, t, len(v))
    assert np.array_equal(index[faces], f)
    assert np.abs(tangents[faces] - t).max() < 1e-3 and np.array_equal(tangents[faces][..., 3], t[..., 3])
    # the fold at u = 0.5 is one ring of 9 vertices around the tube (the seam's duplicate included);
    # the seams at u = 0 / 1 are separate vertices already
    fold = np.unique(f[np.isclose(ref["corner_uv"][..., 0], 1.0)])
    assert len(index) - len(v) == len(fold) == 9

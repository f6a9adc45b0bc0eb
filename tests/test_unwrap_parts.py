"""unwrap in parts: the spatial partition, the parts path's atlas, the relaid faces, seam length."""

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cdrf_bake.geometry.unwrap as uw
import cdrf_bake.geometry.unwrap_parts as up
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.unwrap import unwrap
from cdrf_bake.geometry.unwrap_parts import part_count, partition
from cdrf_bake.geometry.uvcheck import check_uvs, face_stretch, seam_length

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sphere5k():
    import surfaces

    v, f, *_ = surfaces.sphere(r=1.0, faces=5000)
    return Mesh(v, f)


def _grid(n):
    """An n x n grid of unit squares in the z = 0 plane, two triangles each: (vertices, faces)."""
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None]).ravel()  # lower left corner
    f = np.concatenate([np.column_stack([i, i + n + 1, i + 1]),
                        np.column_stack([i + 1, i + n + 1, i + n + 2])])
    return v, f


# --- the partition ---------------------------------------------------------------------------

def test_partition_covers_every_face_once_in_balanced_compact_parts():
    v, f = _grid(40)  # 3200 faces, 40 wide in x and y
    v[:, 0] *= 2.0    # longest axis x: the first cut is at x = 40, the next ones at y = 20
    parts = partition(v, f, 4)
    assert len(parts) == 4
    every = np.concatenate(parts)
    assert np.array_equal(np.sort(every), np.arange(len(f)))  # each face exactly once
    assert [len(p) for p in parts] == [800] * 4 and all(np.all(np.diff(p) > 0) for p in parts)
    c = v[f].mean(axis=1)
    boxes = [(0, 40, 0, 20), (0, 40, 20, 40), (40, 80, 0, 20), (40, 80, 20, 40)]
    for p, (x0, x1, y0, y1) in zip(parts, boxes):
        assert c[p, 0].min() > x0 and c[p, 0].max() < x1 and c[p, 1].min() > y0 and c[p, 1].max() < y1
    # uneven counts: sides get faces in proportion to their parts
    assert sorted(len(p) for p in partition(v, f, 3)) == [1066, 1067, 1067]


def test_partition_breaks_ties_by_face_index():
    v = np.zeros((3, 3))
    f = np.tile([0, 1, 2], (10, 1))  # every centroid the same point
    parts = partition(v + [[0, 0, 0], [1, 0, 0], [0, 1, 0]], f, 2)
    assert [p.tolist() for p in parts] == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]


def test_part_count_keeps_small_meshes_whole_and_is_capped():
    assert part_count(4) == 1 and part_count(int(1.5 * up.PART_FACES) - 1) == 1
    assert part_count(int(1.5 * up.PART_FACES)) == 2
    assert part_count(20_000) == 4 and part_count(10 ** 8) == up.MAX_PARTS


# --- the parts path ----------------------------------------------------------------------------

def _unwrap_in_parts(monkeypatch, mesh, faces_per_part, **kw):
    monkeypatch.setattr(up, "PART_FACES", faces_per_part)
    return unwrap(mesh, uw.UnwrapOptions(**kw))


def test_parts_path_keeps_face_order_and_gives_one_valid_atlas(monkeypatch, sphere5k):
    result = _unwrap_in_parts(monkeypatch, sphere5k, 1000)
    out, st = result
    assert st.parts == 5 and out.faces is sphere5k.faces and out.vertices is sphere5k.vertices
    uv = out.corner_uv
    assert uv.shape == (len(sphere5k.faces), 3, 2) and uv.min() >= 0 and uv.max() <= 1
    report = check_uvs(out, 1024)  # independent of the stats
    assert report.overlap_texels == 0 and report.flipped_faces == 0 and report.degenerate_faces == 0
    assert report.covered_texels > 0.4 * 1024 ** 2
    # face order: a face's UV triangle is its own 3D triangle at one density (per face L-inf 1 for
    # a uniform density), and neighbours share their UVs across all but the few chart borders;
    # UV triangles of other faces (a lost order) are cut across nearly every edge
    linf = face_stretch(sphere5k.vertices, sphere5k.faces, uv)[1]
    assert np.isfinite(linf).all() and linf.max() < 1.5 and 1.0 <= st.stretch_l2 < 1.03
    q = sphere5k.vertices[sphere5k.faces]
    edges = np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2).sum() / 2  # closed mesh: each edge twice
    lost = uv[np.random.default_rng(0).permutation(len(uv))]
    assert seam_length(sphere5k.vertices, sphere5k.faces, uv) < 0.1 * edges
    assert seam_length(sphere5k.vertices, sphere5k.faces, lost) > 0.9 * edges  # the check can fail


def test_parts_cut_seams_along_their_borders_only(monkeypatch, sphere5k):
    one = unwrap(sphere5k).mesh.corner_uv
    five = _unwrap_in_parts(monkeypatch, sphere5k, 1000).mesh.corner_uv
    v, f = sphere5k.vertices, sphere5k.faces
    parts = partition(uw.normalise(v, f)[0], f, 5)
    label = np.zeros(len(f), int)
    for i, p in enumerate(parts):
        label[p] = i
    a, b = uw.edge_face_pairs(f)
    border = label[a] != label[b]
    # every edge between parts is cut in UV: no chart spans two parts
    same_uv = np.array([len({tuple(five[x][f[x] == w].ravel()) for x in (i, j)}) == 1
                        for i, j in zip(a[border], b[border])
                        for w in np.intersect1d(f[i], f[j])])
    assert not same_uv.any()
    # and the seams grow by the borders, not more (this sphere: 6 charts, 10 in parts, 1.51x)
    assert 1.0 < seam_length(v, f, five) / seam_length(v, f, one) < 2.0


def test_parts_path_is_byte_identical_across_runs(monkeypatch):
    import surfaces

    mesh = Mesh(*surfaces.sphere(faces=3000, seed=3)[:2])
    a = _unwrap_in_parts(monkeypatch, mesh, 800)
    b = _unwrap_in_parts(monkeypatch, mesh, 800)
    assert a.stats.parts == 4 and a.mesh.corner_uv.tobytes() == b.mesh.corner_uv.tobytes()


_DIGEST = """
import hashlib, sys
import surfaces
import cdrf_bake.geometry.unwrap as uw
import cdrf_bake.geometry.unwrap_parts as up
from cdrf_bake.core.mesh import Mesh
up.PART_FACES = 800
r = uw.unwrap(Mesh(*surfaces.sphere(faces=3000, seed=3)[:2]))
print(r.stats.parts, hashlib.sha256(r.mesh.corner_uv.tobytes()).hexdigest())
"""


def test_parts_path_is_byte_identical_across_thread_counts():
    """xatlas sizes its thread pool from the CPUs the process may use (measured: 2 workers, 1
    under ``taskset -c 0``); the charts of each part must not depend on it."""
    if shutil.which("taskset") is None or len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs taskset and two CPUs")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}
    run = [sys.executable, "-c", _DIGEST]
    both = subprocess.run(run, env=env, capture_output=True, text=True, check=True, cwd=ROOT).stdout
    one = subprocess.run(["taskset", "-c", "0", *run], env=env, capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert both.split()[0] == "4" and both == one


def test_meshes_below_one_part_take_the_one_mesh_path(sphere5k):
    import surfaces

    small = Mesh(*surfaces.sphere(faces=2000, seed=1)[:2])
    assert unwrap(small).stats.parts == 1 and unwrap(sphere5k).stats.parts == 1


# --- relaid faces -----------------------------------------------------------------------------

def test_relay_lays_faces_out_isometrically_at_the_atlas_density():
    import surfaces

    v, f, *_ = surfaces.sphere(r=1.0, faces=500, seed=2)
    rng = np.random.default_rng(0)
    index = np.arange(3 * len(f)).reshape(-1, 3)
    texel_uv = (rng.random((3 * len(f), 2)) * 100).astype(np.float32)  # any UV mesh
    mask = np.zeros(len(f), bool)
    mask[[3, 50, 400]] = True
    new_uv, new_index = up.relay(texel_uv, index, mask, v, f)
    assert np.array_equal(new_index[~mask], index[~mask])
    assert np.array_equal(new_uv[: len(texel_uv)], texel_uv)
    uv = new_uv[new_index].astype(np.float64)
    old = texel_uv[index].astype(np.float64)
    d1, d2 = old[:, 1] - old[:, 0], old[:, 2] - old[:, 0]
    q = v[f]
    density = np.sqrt(0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum()
                      / (0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1)).sum())
    for k in (0, 1, 2):  # every edge keeps its 3D length times the density
        e3 = np.linalg.norm(q[mask, (k + 1) % 3] - q[mask, k], axis=1)
        e2 = np.linalg.norm(uv[mask, (k + 1) % 3] - uv[mask, k], axis=1)
        np.testing.assert_allclose(e2, e3 * density, rtol=1e-5)
    a2 = (uv[mask, 1, 0] - uv[mask, 0, 0]) * (uv[mask, 2, 1] - uv[mask, 0, 1]) \
        - (uv[mask, 2, 0] - uv[mask, 0, 0]) * (uv[mask, 1, 1] - uv[mask, 0, 1])
    assert (a2 > 0).all()  # counter-clockwise


def test_faces_above_the_stretch_limit_are_relaid_and_the_atlas_stays_valid(monkeypatch, sphere5k):
    before = unwrap(sphere5k).stats
    monkeypatch.setattr(up, "STRETCH_MAX", 1.08)  # the sphere's worst faces (measured 1.10)
    after = unwrap(sphere5k)
    st = after.stats
    assert before.relaid_faces == 0 and before.stretch_linf > 1.08
    assert st.relaid_faces > 0 and st.detached_faces >= st.relaid_faces  # measured 529
    assert st.stretch_linf < before.stretch_linf and st.overlap_texels == 0 and st.flipped_faces == 0
    assert check_uvs(after.mesh, 1024).overlap_texels == 0


# --- seam length ---------------------------------------------------------------------------------

def test_seam_length_of_a_grid_cut_down_the_middle_is_its_height():
    v, f = _grid(10)
    uv = v[f][..., :2] / 10
    assert seam_length(v, f, uv) == 0.0
    right = v[f][..., 0].mean(axis=1) > 5
    uv[right] += 0.5  # the right half moved: the column x = 5 is cut, 10 long
    assert seam_length(v, f, uv) == pytest.approx(10.0, abs=1e-12)
    assert seam_length(v * 3, f, uv) == pytest.approx(30.0, abs=1e-12)  # 3D length, not UV

"""OBJ smoothing groups (``s`` lines, no ``vn``) as the input's own normals (cdrf_bake.io.obj_smoothing).

Oracles: a unit cube written here, its faces' normals known: one group (a corner's normal the mean of
its three faces', (+-1, +-1, +-1)/sqrt(3)), ``s off`` (each corner its face's axis) and two groups
(each corner the mean over the faces of its own group at that vertex: split exactly on the boundary);
a closed cylinder with its sides in group 1 and its caps ``s off`` (sides radial, caps axial); the
corpus chair's ``s`` lines counted by a plain line scan."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cdrf_bake.core.errors import InputError
from cdrf_bake.geometry.repair import load_and_repair
from cdrf_bake.io.meshes import load
from cdrf_bake.io.obj_smoothing import has_smoothing_groups, smoothing_normals
from helpers import run

CUBE_V = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]  # index 4x + 2y + z (0/1 bits)
# the six quads, counter-clockwise seen from outside, with their outward normals
CUBE_F = {(-1, 0, 0): (0, 1, 3, 2), (1, 0, 0): (4, 6, 7, 5), (0, -1, 0): (0, 4, 5, 1),
          (0, 1, 0): (2, 3, 7, 6), (0, 0, -1): (0, 2, 6, 4), (0, 0, 1): (1, 5, 7, 3)}


def cube_obj(path, groups, *, between=""):
    """A unit cube (2 units wide) whose face k is preceded by the line ``groups[k]`` (or none: None);
    ``between`` is written after the third face (e.g. a usemtl line)."""
    lines = [f"v {x} {y} {z}" for x, y, z in CUBE_V]
    for k, quad in enumerate(CUBE_F.values()):
        if groups[k] is not None:
            lines.append(groups[k])
        lines.append("f " + " ".join(str(i + 1) for i in quad))
        if k == 2 and between:
            lines.append(between)
    path.write_text("\n".join(lines) + "\n")
    return path


def corner_group_oracle(positions: np.ndarray, face_normals: np.ndarray, group_of_face: list) -> np.ndarray:
    """(m, 3, 3): per loaded corner, the unit mean of the normals of the cube faces in the corner's group
    (the face's own when flat) that touch the corner's vertex: all cube corners are right angles."""
    out = np.empty(positions.shape)
    normals = list(CUBE_F)
    for t in range(len(positions)):
        mine = group_of_face[normals.index(tuple(int(c) for c in np.round(face_normals[t])))]
        for c in range(3):
            p = positions[t, c]
            if mine == 0:
                out[t, c] = face_normals[t]
                continue
            touching = [np.array(n, float) for n, quad in CUBE_F.items()
                        if group_of_face[normals.index(n)] == mine and any(np.allclose(CUBE_V[i], p) for i in quad)]
            s = np.sum(touching, axis=0)
            out[t, c] = s / np.linalg.norm(s)
    return out


def loaded_cube(tmp_path, groups, **kw):
    res = load(cube_obj(tmp_path / "cube.obj", groups, **kw))
    m = res.mesh
    p = m.vertices[m.faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return res, p, fn / np.linalg.norm(fn, axis=1, keepdims=True)


def test_one_group_smooths_every_corner_to_the_cube_diagonal(tmp_path):
    res, p, _ = loaded_cube(tmp_path, ["s 1"] + [None] * 5)  # one s line: its state carries on
    assert res.info.has_normals and res.info.normals_source == "smoothing_groups"
    assert res.info.smoothing_groups == {"groups": 1, "flat_faces": 0}
    assert res.mesh.corner_normals.shape == (12, 3, 3)
    np.testing.assert_allclose(res.mesh.corner_normals, p / np.sqrt(3), atol=1e-12)
    fixed = load_and_repair(tmp_path / "cube.obj")[1].mesh  # nothing to repair: the loaded normals kept
    np.testing.assert_allclose(fixed.corner_normals, fixed.vertices[fixed.faces] / np.sqrt(3), atol=1e-12)


@pytest.mark.parametrize("corners, want", [
    (b"f 1/1 2/2 3/3\nf 1/2 3/4 4/5\n", [0, 1, 2, 0, 2, 3]), (b"f 1//1 2//2 3//3 4//4\n", [0, 1, 2, 3]),
    (b"f 1/1/1 2/2/2 3/3/3\n", [0, 1, 2]), (b"f 1/1/1 2//2 3/3\nf 2 3 4\n", [0, 1, 2, 1, 2, 3]),
    (b"f -4 -3/1 -2\n", [0, 1, 2])])
def test_face_corners_parse_in_every_form(corners, want):
    from cdrf_bake.io.obj_smoothing import _parse

    positions, refs, counts, groups = _parse(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\ns 1\n" + corners)
    assert refs.tolist() == want and counts.sum() == len(want) and set(groups.tolist()) == {1}
    assert positions.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]


@pytest.mark.parametrize("off", ["s off", "s 0"])
def test_off_gives_each_corner_its_face_normal(tmp_path, off):
    res, _, fn = loaded_cube(tmp_path, [off] + [None] * 5)
    assert res.info.smoothing_groups == {"groups": 0, "flat_faces": 12}
    np.testing.assert_allclose(res.mesh.corner_normals, np.repeat(fn[:, None], 3, 1), atol=1e-12)
    assert np.abs(res.mesh.corner_normals).max(axis=2).min() == pytest.approx(1.0)  # axes, not diagonals


def test_two_groups_split_exactly_on_their_boundary(tmp_path):
    """-x, +x, -y in group 1, +y, -z, +z in group 3 (IDs, not bitmasks: 3 = 1|2 does not share with 1),
    with a usemtl line between them so trimesh loads two parts and reorders them."""
    groups = ["s 1", None, None, "s 3", None, None]
    res, p, fn = loaded_cube(tmp_path, groups, between="usemtl other")
    assert res.info.primitives == 2
    assert res.info.smoothing_groups == {"groups": 2, "flat_faces": 0}
    np.testing.assert_allclose(res.mesh.corner_normals, corner_group_oracle(p, fn, [1, 1, 1, 3, 3, 3]), atol=1e-12)
    # the corner (-1, -1, -1) touches -x, -y (group 1) and -z (group 3): two normals there
    at = np.all(np.isclose(p, -1.0), axis=2)
    distinct = np.unique(np.round(res.mesh.corner_normals[at], 9), axis=0)
    np.testing.assert_allclose(sorted(map(tuple, distinct)), [(-1 / np.sqrt(2), -1 / np.sqrt(2), 0), (0, 0, -1)],
                               atol=1e-9)


def test_crlf_comments_and_named_groups(tmp_path):
    """CRLF line ends, a comment after the s line, and "s 01" the same group as "s 1"."""
    path = cube_obj(tmp_path / "cube.obj", ["s 1 # smooth", None, None, "s 01", None, None])
    path.write_bytes(path.read_bytes().replace(b"\n", b"\r\n"))
    res = load(path)
    assert res.info.smoothing_groups == {"groups": 1, "flat_faces": 0}
    p = res.mesh.vertices[res.mesh.faces]
    np.testing.assert_allclose(res.mesh.corner_normals, p / np.sqrt(3), atol=1e-12)


def test_faces_before_the_first_s_line_are_flat(tmp_path):
    res, p, fn = loaded_cube(tmp_path, [None, None, None, "s 2", None, None])
    assert res.info.smoothing_groups == {"groups": 1, "flat_faces": 6}
    np.testing.assert_allclose(res.mesh.corner_normals, corner_group_oracle(p, fn, [0, 0, 0, 2, 2, 2]), atol=1e-12)


def cylinder_obj(path, n=48, r=0.5, h=1.0):
    """A closed cylinder: n side quads in group 1, each cap one n-gon in ``s off``; relative (negative)
    indices and v/vt corners on the sides, to take the parser through them."""
    a = 2 * np.pi * np.arange(n) / n
    lines = [f"v {r * np.cos(t):.17g} {r * np.sin(t):.17g} {z}" for z in (0.0, h) for t in a]
    lines += ["vt 0 0", "s 1"]
    for i in range(n):
        j = (i + 1) % n
        lines.append(f"f {i + 1}/1 {j + 1}/1 {n + j + 1}/1 {n + i + 1}/1")
    lines.append("s off")
    lines.append("f " + " ".join(str(n - i) for i in range(n)))  # bottom, seen from below
    lines.append("f " + " ".join(str(-n + i) for i in range(n)))  # top: relative to the 2n v lines
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("repaired", [False, True], ids=["loaded", "repaired"])
def test_cylinder_sides_radial_and_caps_axial(tmp_path, repaired):
    path = cylinder_obj(tmp_path / "cyl.obj")
    loaded, fixed = load_and_repair(path)
    m = fixed.mesh if repaired else loaded.mesh
    assert loaded.info.smoothing_groups == {"groups": 1, "flat_faces": 2 * (48 - 2)}
    p, nrm = m.vertices[m.faces], m.corner_normals
    side = np.all(np.abs(nrm[..., 2]) < 0.5, axis=1)
    assert side.sum() == 2 * 48 and (~side).sum() == 2 * 46
    radial = p[side].copy()
    radial[..., 2] = 0
    radial /= np.linalg.norm(radial, axis=2, keepdims=True)
    np.testing.assert_allclose(nrm[side], radial, atol=1e-6)
    cap = p[~side][..., 2]
    np.testing.assert_allclose(nrm[~side][..., 2], np.where(cap > 0.5, 1.0, -1.0), atol=1e-12)
    np.testing.assert_allclose(nrm[~side][..., :2], 0.0, atol=1e-12)


def test_vn_wins_over_s_lines_and_no_s_lines_means_no_normals(tmp_path):
    plain = load(cube_obj(tmp_path / "plain.obj", [None] * 6))
    assert not plain.info.has_normals and plain.info.normals_source is None and plain.face_smoothing is None
    text = (tmp_path / "plain.obj").read_text().replace("f ", "s 1\nf ", 1)
    quads = [" ".join(f"{i + 1}//{k + 1}" for i in q) for k, q in enumerate(CUBE_F.values())]
    lines = [ln for ln in text.splitlines() if not ln.startswith("f ")] + [f"vn {x} {y} {z}" for x, y, z in CUBE_F]
    (tmp_path / "vn.obj").write_text("\n".join(lines + [f"f {q}" for q in quads]) + "\n")
    given = load(tmp_path / "vn.obj")
    assert given.info.normals_source == "file" and given.face_smoothing is None
    assert np.abs(given.mesh.corner_normals).max(axis=2).min() == pytest.approx(1.0)  # the vn axes, not smoothed
    assert has_smoothing_groups(b"v 0 0 0\ns 1\nf 1 1 1\n") and not has_smoothing_groups(b"s 1\nvn 0 0 1\n")
    assert not has_smoothing_groups(b"v 0 0 0\n# s 1\nf 1 1 1\n") and not has_smoothing_groups(b"sx 1\nf 1 2 3\n")
    assert has_smoothing_groups(b"sx 1\ns\t2\nf 1 2 3\n") and has_smoothing_groups(b"s 1\nvnx 1\n")
    assert not has_smoothing_groups(b"vn\t0 0 1\ns 1\n")


def test_unmatched_triangles_drop_the_groups_with_one_warning(tmp_path):
    data = cube_obj(tmp_path / "cube.obj", ["s 1"] + [None] * 5).read_bytes()
    v = np.array(CUBE_V, float)
    normals, group, warns = smoothing_normals(data, v, np.array([[0, 1, 7]]), "cube.obj")  # not a face of it
    assert normals is None and group is None and [w.code for w in warns] == ["W107"]
    normals, group, warns = smoothing_normals(b"v 0 0 0\ns 1\nf 1 2 x\n", v, np.array([[0, 1, 2]]), "bad.obj")
    assert normals is None and [w.code for w in warns] == ["W107"]


def chair():
    from corpus import CORPUS

    path = CORPUS / "trimesh_chair_model.obj"
    if not path.is_file():
        pytest.skip("the corpus chair is not here")
    return path


def groups_by_line_scan(path) -> dict:
    """{sorted corner positions of a fan triangle: its s state ("off", "1", ...)}, read line by line the
    way the OBJ spec reads (an oracle independent of the module's vectorized parse and matching)."""
    state, positions, out = "off", [], {}
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            positions.append(tuple(float(x) for x in line.split()[1:4]))
        elif line.startswith("s "):
            state = line.split()[1]
        elif line.startswith("f "):
            corners = [positions[int(t.split("/")[0]) - 1] for t in line.split()[1:]]
            for j in range(1, len(corners) - 1):
                out.setdefault(tuple(sorted((corners[0], corners[j], corners[j + 1]))), state)
    return out


def test_corpus_chair_takes_its_smoothing_groups():
    path = chair()
    loaded, repaired = load_and_repair(path)
    oracle = groups_by_line_scan(path)
    tris = loaded.mesh.vertices[loaded.mesh.faces]
    want = [oracle[tuple(sorted(map(tuple, t)))] for t in tris.tolist()]  # every triangle read is a fan of the file
    assert loaded.face_smoothing.tolist() == [0 if w in ("off", "0") else 1 for w in want]
    assert loaded.info.smoothing_groups == {"groups": 1, "flat_faces": 218}
    m = repaired.mesh
    p = m.vertices[m.faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    group = loaded.face_smoothing[repaired.face_to_input]
    np.testing.assert_allclose(m.corner_normals[group == 0], np.repeat(fn[group == 0, None], 3, 1), atol=1e-9)
    # after the repair (it drops the chair's back faces and orients it), smooth corners face their faces' side
    cosine = np.einsum("fck,fk->fc", m.corner_normals[group > 0], fn[group > 0])
    assert (cosine > 0).mean() > 0.999 and np.median(cosine) > 0.98


def test_chair_bake_uses_the_smoothing_groups(tmp_path):
    """Through the CLI: the manifest says the normals are the input's, from its smoothing groups, and the
    asset carries them (unsimplified: each vertex's normal one of the groups' at its position).  (At
    --target-faces 2000 the thin chair warns W175 with crease normals as with these: p99 0.99.)"""
    from cdrf_bake.io.gltf_read import load_asset

    out = tmp_path / "chair"
    r = run("bake", chair(), "-o", out, "--quality", "draft", "--texture-size", "64", "--formats", "glb",
            "--no-preview", "--no-cache", "--sigma0", "1mm", "--simplifier", "none")
    assert r.returncode == 0, r.stderr
    stats = json.loads((out / "manifest.json").read_text())["stats"]
    assert stats["load"]["info"]["normals_source"] == "smoothing_groups"
    assert stats["load"]["info"]["smoothing_groups"] == {"groups": 1, "flat_faces": 218}
    assert stats["normals"]["normals_from"] == "input"
    assert stats["measure"]["geometric_p99"] < 1e-4 and "W175" not in r.stderr
    from scipy.spatial import cKDTree

    m = load_and_repair(chair())[1].mesh
    asset = load_asset(out)[0]
    pos, nrm = np.asarray(asset.positions, np.float64), np.asarray(asset.normals, np.float64)
    corner_pos, corner_nrm = m.vertices[m.faces].reshape(-1, 3), m.corner_normals.reshape(-1, 3)
    near = cKDTree(corner_pos).query_ball_point(pos, 1e-6)  # the corners at each asset vertex
    off = [np.linalg.norm(corner_nrm[i] - n, axis=1).min() for i, n in zip(near, nrm)]
    assert max(off) < 1e-5  # each asset normal is a corner normal of the groups there (float32 stored)


_VERTS = ["v 0 0 0", "v 1 0 0", "v 0 1 0", "v 1 1 1", "v 0.5 0.5 -1"]
_GOOD = ["vt 0 0", "vt 1 1", "s 1", "s off", "s 2", "s 0", "s", "s x", "usemtl a", "o part", "g grp", "# s 1",
         "f 1 2 3", "f 1/1 2/2 4/1", "f 1 2 3 4", "f 1//1 3//1 5//1", "f -1 -2 -3", "f 1 2 3 4 5", "f 2 2 2",
         "f 1 2", "f 1/2/3 2 3", "", "f 4 5 1", "f 3 2 1", "v 2 2 2", "f 6 1 2"]
_ODD = ["f 1 2 x", "f 9 8 7", "f 0 1 2", "\\", "v 1e400 0 0", "v nan 0 0", "f 1 3 2 # back", "f 1 2 3\\"]


@settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(_GOOD), min_size=1, max_size=20), st.one_of(st.none(), st.sampled_from(_ODD)),
       st.integers(0, 25), st.sampled_from(["\n", "\r\n"]))
def test_any_obj_with_s_lines_loads_or_is_an_input_error(tmp_path_factory, lines, odd, at, newline):
    """Random OBJ lines around s lines (and at most one odd one): the load gives unit normals for every
    corner (or none: W107 when the groups do not match), or one InputError; never another exception."""
    lines = _VERTS + lines
    if odd is not None:
        lines.insert(min(at, len(lines)), odd)
    path = tmp_path_factory.mktemp("fuzz") / "f.obj"
    path.write_bytes(newline.join(["s 1"] + lines).encode() + b"\n")
    try:
        res = load(path)
    except InputError:
        return
    n = res.mesh.corner_normals
    if n is not None:
        assert n.shape == (len(res.mesh.faces), 3, 3) and np.allclose(np.linalg.norm(n, axis=2), 1.0)
        assert res.info.normals_source == "smoothing_groups"
    else:
        assert res.info.normals_source is None and "W107" in [getattr(w, "code", "") for w in res.info.warnings]


def test_triangle_keys_agree_on_both_sides_of_the_packing_limit():
    """Over 2M positions the keys are ranks instead of packed ids: the same triangles (either order) must
    still share a key, and different ones not."""
    from cdrf_bake.io.obj_smoothing import _keys

    t = np.random.default_rng(0).integers(0, 50, (500, 3))
    t = np.r_[t, t[:, ::-1], np.roll(t, 1, axis=1)]
    packed, ranked = _keys(t, 100), _keys(t, 2 ** 22)
    same = (np.sort(t, 1)[:, None] == np.sort(t, 1)[None]).all(2)
    assert np.array_equal(packed[:, None] == packed[None], same)
    assert np.array_equal(ranked[:, None] == ranked[None], same)


def test_inspect_says_where_the_normals_come_from(tmp_path):
    """Two groups and two flat quads (4 triangles); an OBJ without vn or s; one with vn."""
    cube_obj(tmp_path / "groups.obj", ["s 1", None, None, "s 2", "s off", None])
    text = run("inspect", tmp_path / "groups.obj").stdout
    assert "normals           from its smoothing groups (2 groups, 4 flat faces)" in text, text
    cube_obj(tmp_path / "plain.obj", [None] * 6)
    assert "normals           none (the bake splits them at creases)" in run("inspect", tmp_path / "plain.obj").stdout
    lines = (tmp_path / "plain.obj").read_text().splitlines()
    vn = [ln for ln in lines if ln.startswith("v ")] + ["vn 0 0 1"] + [
        "f " + " ".join(f"{i}//1" for i in ln.split()[1:]) for ln in lines if ln.startswith("f ")]
    (tmp_path / "vn.obj").write_text("\n".join(vn) + "\n")
    assert "normals           its own, from the file" in run("inspect", tmp_path / "vn.obj").stdout

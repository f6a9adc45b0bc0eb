"""Hard edges: normals split where the surface folds (cdrf_bake.geometry.repair.crease_normals), the
asset carrying them (glTF, validated), the measurement's truth taking the source's own normal at a
crease, the --crease-angle option and the W175 warning.  Oracles: a box and a triangular prism
(every corner's normal is its face's, exactly), a closed cylinder (caps axial, sides radial within
half a section), a sphere (nothing splits) and libigl's per_corner_normals on the same meshes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.repair import crease_normals, repair
from cdrf_bake.geometry.transfer import CREASE_ANGLE, shading_source
from cdrf_bake.pipeline.stages import GEOMETRIC_WARN_P99
from helpers import run, validated

DEFAULT = CREASE_ANGLE


def as_mesh(t: trimesh.Trimesh) -> Mesh:
    m = Mesh(np.asarray(t.vertices, np.float64), np.asarray(t.faces, np.int64))
    return repair(m).mesh


def face_normals(m: Mesh) -> np.ndarray:
    v, f = m.vertices, m.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def prism() -> Mesh:
    """A triangular prism of 8 faces: each cap one triangle (all its edges creases), sides two each."""
    a = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, 0.8]])
    v = np.r_[np.c_[a, np.zeros(3)], np.c_[a, np.full(3, 0.7)]]
    f = [[0, 2, 1], [3, 4, 5]]
    for i in range(3):
        j = (i + 1) % 3
        f += [[i, j, j + 3], [i, j + 3, i + 3]]
    return repair(Mesh(v, np.array(f, np.int64))).mesh


@pytest.mark.parametrize("mesh", [as_mesh(trimesh.creation.box(extents=(2.0, 1.0, 0.5)).subdivide().subdivide()),
                                  prism()], ids=["box", "prism"])
def test_split_normals_are_the_face_normals_at_every_corner(mesh):
    c = crease_normals(mesh, DEFAULT)
    assert c is not None and c.split_vertices == len(mesh.vertices) - _interior(mesh)
    np.testing.assert_allclose(c.normals, np.repeat(face_normals(mesh)[:, None], 3, 1), atol=1e-12)
    # libigl, faces within the angle of each corner's face: the same on these meshes
    import igl

    theirs = np.asarray(igl.per_corner_normals(mesh.vertices, mesh.faces, float(np.degrees(DEFAULT))))
    np.testing.assert_allclose(c.normals.reshape(-1, 3), theirs.reshape(-1, 3), atol=1e-12)


def _interior(mesh: Mesh) -> int:
    """Vertices whose faces all share one normal (inside a flat side): nothing to split there."""
    fn = face_normals(mesh)
    first = np.zeros((len(mesh.vertices), 3))
    first[mesh.faces.reshape(-1)[::-1]] = np.repeat(fn, 3, 0)[::-1]
    same = np.ones(len(mesh.vertices), bool)
    for j in range(3):
        np.logical_and.at(same, mesh.faces[:, j], np.all(np.abs(fn - first[mesh.faces[:, j]]) < 1e-12, axis=1))
    return int(same.sum())


def test_cylinder_caps_axial_sides_radial():
    sections = 32
    mesh = as_mesh(trimesh.creation.cylinder(radius=0.5, height=1.0, sections=sections))
    c = crease_normals(mesh, DEFAULT)
    assert c is not None and c.split_vertices == 2 * sections  # the rims, nothing else
    v, f, n = mesh.vertices, mesh.faces, c.normals
    cap = np.abs(face_normals(mesh)[:, 2]) > 0.999
    np.testing.assert_allclose(np.abs(n[cap][..., 2]), 1.0, atol=1e-12)
    side = n[~cap].reshape(-1, 3)
    radial = v[f[~cap]].reshape(-1, 3)[:, :2]
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.abs(side[:, 2]).max() < 1e-12
    cos = np.einsum("ij,ij->i", side[:, :2], radial)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() <= 180.0 / sections + 1e-9


def test_sphere_does_not_split_at_the_default_angle():
    assert crease_normals(as_mesh(trimesh.creation.icosphere(4)), DEFAULT) is None
    # below its edges' bend every edge is a crease between faceted faces: flat shading
    ico = as_mesh(trimesh.creation.icosphere(1))
    c = crease_normals(ico, np.radians(5.0))
    np.testing.assert_allclose(c.normals, np.repeat(face_normals(ico)[:, None], 3, 1), atol=1e-12)


def test_two_fans_meeting_at_a_point_are_no_crease():
    """Two spheres sharing one vertex: its faces fall into two sectors, but no edge folds."""
    a = trimesh.creation.icosphere(3)
    v = np.vstack([a.vertices, a.vertices + (2.0, 0.0, 0.0)])
    f = np.vstack([a.faces, a.faces + len(a.vertices)])
    i, j = int(np.argmax(a.vertices[:, 0])), len(a.vertices) + int(np.argmin(a.vertices[:, 0]))
    f[f == j] = i
    assert crease_normals(Mesh(v, f.astype(np.int64)), DEFAULT) is None


@pytest.mark.parametrize("noise, seed", [(0.01, 3), (0.015, 3), (0.02, 4)])
def test_scan_noise_is_no_crease(monkeypatch, noise, seed):
    """A bumpy sphere (radial noise of 1-2 % on 2.5k vertices) whose edges bend more than the default
    angle at random: the angle alone splits 13-700 vertices, the flat-beside rule 1 % of that at most."""
    import cdrf_bake.geometry.repair as R

    s = trimesh.creation.icosphere(4)
    v = s.vertices * (1 + noise * np.random.default_rng(seed).standard_normal(len(s.vertices)))[:, None]
    mesh = as_mesh(trimesh.Trimesh(v, s.faces, process=False))
    c = crease_normals(mesh, DEFAULT)
    monkeypatch.setattr(R, "CREASE_FLAT_DEG", 180.0)  # every face flat beside every edge: the angle alone
    alone = crease_normals(mesh, DEFAULT).split_vertices
    assert alone > 10
    assert (0 if c is None else c.split_vertices) <= 0.01 * alone


def test_smooth_normals_kept_away_from_creases_and_input_normals_win():
    box = as_mesh(trimesh.creation.box().subdivide().subdivide().subdivide())
    marker = np.tile([0.0, 0.0, 1.0], (len(box.vertices), 1))
    c = crease_normals(box, DEFAULT, smooth=marker, rings=1)
    far = ~c.zone[box.faces]
    assert far.any() and (c.normals[far] == [0.0, 0.0, 1.0]).all()
    own = np.tile([1.0, 0.0, 0.0], (len(box.faces), 3, 1))
    src, label, stats = shading_source(Mesh(box.vertices, box.faces, corner_normals=own), marker, DEFAULT)
    assert label == "input" and src.corner_normals is own and stats["split_vertices"] == 0
    src, label, stats = shading_source(box, marker, None)
    assert label == "fitted" and src.corner_normals is None


def test_deterministic():
    mesh = as_mesh(trimesh.creation.cylinder(radius=0.5, height=1.0, sections=20))
    a, b = crease_normals(mesh, DEFAULT), crease_normals(mesh, DEFAULT)
    assert a.normals.tobytes() == b.normals.tobytes()


@pytest.mark.parametrize("text, degrees", [("40", 40.0), ("12.5", 12.5), ("off", None), ("0", None), ("OFF", None)])
def test_crease_angle_option(text, degrees):
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    plan = resolve(BakeConfig(crease_angle=text))
    assert plan.bake.crease_angle == (None if degrees is None else pytest.approx(np.radians(degrees)))


@pytest.mark.parametrize("text", ["180", "-5", "sharp", "nan"])
def test_crease_angle_bad(text):
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    with pytest.raises(InputError, match="--crease-angle"):
        resolve(BakeConfig(crease_angle=text))


def test_crease_angle_from_toml(tmp_path):
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    (tmp_path / "b.toml").write_text("crease_angle = 30\n")
    plan = resolve(BakeConfig().with_overrides(BakeConfig.from_toml(tmp_path / "b.toml")))
    assert plan.bake.crease_angle == pytest.approx(np.radians(30))


# --- end to end -----------------------------------------------------------------------------------

def cad_part(path):
    """A 4 x 3 x 2 cm block and a 24-sided boss beside it: flat faces meeting at 90 degrees."""
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02)).subdivide().subdivide()
    boss = trimesh.creation.cylinder(radius=0.008, height=0.02, sections=24)
    boss.apply_translation((0.035, 0.0, 0.0))
    trimesh.util.concatenate([box, boss]).export(path)
    return path


def bake(tmp_path, name, *extra):
    out = tmp_path / name
    r = run("bake", tmp_path / "part.obj", "-o", out, "--quality", "draft", "--texture-size", "64",
            "--formats", "glb,usda", "--no-preview", "--no-cache", "--sigma0", "1mm", *extra)
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "manifest.json").read_text()), r.stderr


@pytest.mark.parametrize("simplify", [(), ("--target-faces", "200")], ids=["unsimplified", "simplified"])
def test_cad_bake_carries_split_normals(tmp_path, simplify):
    from cdrf_bake.io.gltf_read import load_asset

    cad_part(tmp_path / "part.obj")
    out, m, err = bake(tmp_path, "split", *simplify)
    assert m["stats"]["normals"]["normals_from"] == "crease" and m["stats"]["normals"]["split_vertices"] > 0
    assert "W175" not in err
    asset = load_asset(out)[0]
    pos, nrm = np.asarray(asset.positions), np.asarray(asset.normals)
    corner = np.all(np.isclose(np.abs(pos), (0.02, 0.015, 0.01), atol=1e-7), axis=1)
    assert corner.sum() >= 3 * 8  # each box corner: a vertex per side at least
    np.testing.assert_allclose(np.abs(nrm[corner]).max(axis=1), 1.0, atol=1e-6)  # an axis: the face's normal
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(out / "part.usda"))
    usd = next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    usd_pos, usd_nrm = (np.asarray(a.Get(), np.float64) for a in (usd.GetPointsAttr(), usd.GetNormalsAttr()))
    assert usd_pos.shape == usd_nrm.shape == pos.shape  # the same split vertices
    np.testing.assert_allclose(np.abs(usd_nrm[corner]).max(axis=1), 1.0, atol=1e-6)
    issues = validated(out / "part.glb")
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues
    again, _, _ = bake(tmp_path, "again", *simplify)
    assert (again / "part.glb").read_bytes() == (out / "part.glb").read_bytes()


def test_smoothed_hard_edges_are_measured_and_warned(tmp_path):
    """--crease-angle off smooths the block's edges: the truth is still the faces' own normals, so the
    geometric error rises and W175 names the cause; with the default angle it is the split normals'."""
    cad_part(tmp_path / "part.obj")
    _, split, err_split = bake(tmp_path, "split")
    _, smooth, err_smooth = bake(tmp_path, "smooth", "--crease-angle", "off")
    assert smooth["stats"]["normals"]["normals_from"] == "fitted"
    g_split, g_smooth = (x["stats"]["measure"]["geometric_p99"] for x in (split, smooth))
    assert g_split < 0.01 and g_smooth > GEOMETRIC_WARN_P99, (g_split, g_smooth)
    lines = [x for x in err_smooth.splitlines() if "W175" in x]
    assert len(lines) == 1 and "--crease-angle is off" in lines[0], err_smooth
    assert "W175" not in err_split

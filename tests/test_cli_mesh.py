"""The mesh commands (inspect, simplify, curvature) through the CLI's main, in-process."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import surfaces as S
from helpers import assert_one_line_error, run

from corpus import CORPUS  # noqa: E402


@pytest.fixture(scope="module")
def sphere_mm(tmp_path_factory):
    """A 20k-face sphere of radius 40 written as STL in millimetres (r = 0.04 m)."""
    v, f, *_ = S.sphere(r=40.0, faces=20_000)
    path = tmp_path_factory.mktemp("mesh") / "sphere_mm.stl"
    trimesh.Trimesh(v, f, process=False).export(path)
    return path


def test_curvature_npz_in_metres(sphere_mm, tmp_path):
    out = tmp_path / "k.npz"
    p = run("curvature", sphere_mm, "--units", "mm", "--scales", "0,4mm", "-o", out, "--json")
    assert p.returncode == 0, p.stderr
    d = np.load(out)
    assert d["mean_curvature"].shape == (len(d["vertices"]), 2) and d["k1"].shape == d["k2"].shape
    np.testing.assert_allclose(d["scales"], [0.0, 0.004])
    np.testing.assert_allclose(np.linalg.norm(d["vertices"], axis=1), 0.04, rtol=1e-6)  # STL float32
    # a 40 mm sphere has H = 25 / m at every scale below its radius (the ball fit is exact on it)
    np.testing.assert_allclose(np.median(d["mean_curvature"], axis=0), [25.0, 25.0], rtol=2e-3)
    assert (d["k1"] >= d["k2"]).all()
    info = json.loads(p.stdout)
    assert info["repair"]["welded_vertices"] > 0  # STL is a triangle soup
    assert [s["scale_m"] for s in info["curvature"]["per_scale"]] == [0.0, 0.004]


def test_curvature_ply_properties_and_determinism(sphere_mm, tmp_path):
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    for out in (a, b):
        assert run("curvature", sphere_mm, "--units", "mm", "--scales", "0,2mm", "-o", out).returncode == 0
    assert a.read_bytes() == b.read_bytes()
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(a))
    q = ms.current_mesh().vertex_scalar_array()  # MeshLab reads `quality`: H at the first scale
    np.testing.assert_allclose(np.median(q), 25.0, rtol=2e-3)
    header = a.read_bytes()[:600].decode("ascii", "replace")
    for name in ("mean_curvature_0", "mean_curvature_1", "k1_1", "k2_0", "quality"):
        assert f" {name}\n" in header


def test_curvature_npz_is_byte_identical(sphere_mm, tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    for out in (a, b):
        assert run("curvature", sphere_mm, "--units", "mm", "-o", out).returncode == 0
    assert a.read_bytes() == b.read_bytes()


def test_inspect_reports_units_topology_and_percentiles(sphere_mm):
    p = run("inspect", sphere_mm, "--scales", "0,2mm")
    assert p.returncode == 0, p.stderr
    assert "extent 80 m suggests centimetres: pass --units cm" in p.stderr  # implausible as metres
    p = run("inspect", sphere_mm, "--units", "mm", "--scales", "0,2mm", "--json")
    info = json.loads(p.stdout)
    assert info["load"]["unit_scale"] == 0.001 and info["as_loaded"]["faces"] == 20_000
    assert info["as_loaded"]["boundary_edges"] == 60_000  # soup: all 3 x 20000 edges open until welded
    assert info["repair"]["boundary_edges"] == 0 and info["repair"]["closed_components"] == 1
    med = [s["H_percentiles"]["50"] for s in info["curvature"]["per_scale"]]
    np.testing.assert_allclose(med[0], 25.0, rtol=2e-3)
    text = run("inspect", sphere_mm, "--units", "mm").stdout
    assert "weld vertices" in text and "closed" in text


def test_simplify_writes_mesh_and_measured_error(sphere_mm, tmp_path):
    out = tmp_path / "low.glb"
    p = run("simplify", sphere_mm, "--units", "mm", "--target-faces", "2000", "-o", out, "--json")
    assert p.returncode == 0, p.stderr
    st = json.loads(p.stdout)["simplify"]
    assert abs(st["faces_out"] - 2000) <= 20 and st["faces_in"] == 20_000
    low = trimesh.load(out, force="mesh")
    assert abs(len(low.faces) - st["faces_out"]) == 0
    # oracle: the simplified surface stays within its reported Hausdorff max of the true sphere
    dev = np.abs(np.linalg.norm(low.sample(20000, seed=1), axis=1) - 0.04).max()
    assert dev <= st["hausdorff_max"] * 1.5 + 1e-6
    again = tmp_path / "again.glb"
    assert run("simplify", sphere_mm, "--units", "mm", "--target-faces", "2000", "-o", again).returncode == 0
    assert again.read_bytes() == out.read_bytes()


@pytest.mark.parametrize("args,code", [
    (("curvature", "missing.obj", "-o", "x.npz"), 2),
    (("curvature", "{mesh}", "-o", "x.txt"), 2),
    (("curvature", "{mesh}", "-o", "x.npz", "--scales", "2"), 2),      # no unit
    (("curvature", "{mesh}", "-o", "x.npz", "--scales=-1mm"), 2),
    (("simplify", "{mesh}", "-o", "x.glb", "--ratio", "1.5"), 2),
    (("simplify", "{mesh}", "-o", "x.glb", "--ratio", "0.5", "--target-faces", "9"), 64),
    (("curvature", "{mesh}", "-o", "/nonexistent/dir/x.npz"), 4),
    (("inspect", "{mesh}", "--units", "furlong"), 64),
])
def test_bad_input_is_one_line(sphere_mm, tmp_path, args, code):
    p = run(*[a.format(mesh=sphere_mm) for a in args], cwd=tmp_path)
    assert_one_line_error(p, code)
    assert not list(tmp_path.glob("x.*"))


@pytest.mark.skipif(not CORPUS.is_dir(), reason="corpus not beside the checkout")
def test_corrupt_glb_is_one_line():
    assert_one_line_error(run("inspect", CORPUS / "corrupt" / "utf8mangled_duck.glb"), 2)

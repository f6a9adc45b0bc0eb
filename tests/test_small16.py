"""Issue 16's small ones: the files a material refers to are inputs (Ninja rebuilds when a texture changes),
``--scale`` for every format, the manifest's ``use`` block, asset counts and real input path after a cache
hit, ``lut -o`` writing the format its extension says, and the warning when sigma is too small to see."""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from helpers import ROOT, assert_one_line_error, decode_png16, run

from cdrf_bake.core.errors import InputError, code_of

TINY = ("--quality", "draft", "--target-faces", "300", "--texture-size", "64", "--no-preview", "--formats", "glb")


def _ball_obj(folder: Path, radius: float, name="ball.obj", header="") -> Path:
    s = trimesh.creation.icosphere(3, radius=radius)
    text = trimesh.exchange.obj.export_obj(trimesh.Trimesh(s.vertices, s.faces), include_normals=False)
    (folder / name).write_text(header + text)
    return folder / name


# --- the files a material refers to are inputs ------------------------------------------------------

@pytest.mark.skipif(shutil.which("ninja") is None, reason="needs ninja")
def test_ninja_rebuilds_when_the_obj_texture_changes(tmp_path):
    """A Ninja build driven by the depfile: the .mtl and its map are inputs; touching the texture's bytes
    changes the cache key (every stage computes again) and Ninja reruns the bake."""
    _ball_obj(tmp_path, 0.05, header="mtllib ball.mtl\nusemtl skin\n")
    (tmp_path / "ball.mtl").write_text("newmtl skin\nKd 1 1 1\nmap_Kd skin.png\n")
    (tmp_path / "skin.png").write_bytes(b"first texture")
    (tmp_path / "unrelated.png").write_bytes(b"not referred to")
    cmd = " ".join([sys.executable, "-m", "cdrf_bake", "bake", "$in", "-o", "out", *TINY, "--sigma0", "5mm",
                    "--cache-dir", "cache", "--depfile", "$out.d", "--json", ">", "log.json"])
    (tmp_path / "build.ninja").write_text(f"rule bake\n  command = {cmd}\n  depfile = $out.d\n  deps = gcc\n"
                                          "build out/manifest.json: bake ball.obj\n")

    def ninja(*args):
        p = subprocess.run(["ninja", *args], cwd=tmp_path, capture_output=True, text=True,
                           env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), **{k: os.environ[k] for k in
                                ("XDG_CACHE_HOME", "NUMBA_CACHE_DIR") if k in os.environ}})
        assert p.returncode == 0, p.stdout + p.stderr
        return p.stdout

    def computed():
        events = [json.loads(x) for x in (tmp_path / "log.json").read_text().splitlines()]
        return [e["stage"] for e in events if e.get("event") == "stage" and e["status"] == "done" and not e["cached"]]

    ninja()
    deps = subprocess.run(["ninja", "-t", "deps"], cwd=tmp_path, capture_output=True, text=True).stdout
    assert str(tmp_path / "ball.mtl") in deps and str(tmp_path / "skin.png") in deps, deps
    assert "unrelated.png" not in deps
    assert "load" in computed()
    assert "no work to do" in ninja("-n")
    (tmp_path / "skin.png").write_bytes(b"second texture")
    assert "no work to do" not in ninja("-n")
    ninja()
    assert computed()[:3] == ["load", "curvature", "simplify"]  # the key changed: nothing from the cache
    assert "no work to do" in ninja("-n")


# --- --scale ----------------------------------------------------------------------------------------

def test_scale_multiplies_every_format_after_its_units(tmp_path):
    from cdrf_bake.io.meshes import LoadOptions, load

    ball = trimesh.creation.icosphere(2, radius=5.0)  # a glTF authored in centimetres: 10 "m" across
    ball.export(tmp_path / "cm.glb")
    plain = load(tmp_path / "cm.glb")
    fixed = load(tmp_path / "cm.glb", LoadOptions(scale=0.01).validate())
    np.testing.assert_allclose(fixed.mesh.vertices, plain.mesh.vertices * 0.01, rtol=1e-12)
    assert (fixed.info.scale, fixed.info.unit_scale, fixed.info.source_units) == (0.01, 1.0, "m")
    assert max(np.subtract(fixed.info.bbox_max, fixed.info.bbox_min)) == pytest.approx(0.1, rel=1e-6)
    # after the unit: an OBJ in millimetres, doubled
    _ball_obj(tmp_path, 50.0)
    both = load(tmp_path / "ball.obj", LoadOptions(units="mm", scale=2.0).validate())
    np.testing.assert_allclose(np.linalg.norm(both.mesh.vertices, axis=1), 0.1, rtol=1e-6)
    assert not [w for w in both.info.warnings if code_of(w) == "W101"]
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="--scale must be a positive finite number"):
            LoadOptions(scale=bad).validate()


@pytest.mark.parametrize("text", ["0", "-2", "abc", "nan", "inf"])
def test_a_bad_scale_is_one_coded_line(tmp_path, text):
    p = run("bake", tmp_path / "x.obj", "-o", tmp_path / "o", "--scale", text)
    assert_one_line_error(p, 2)
    assert "error[E100]: --scale must be a positive number" in p.stderr, p.stderr


# --- the manifest ---------------------------------------------------------------------------------

def _glb_counts(path: Path) -> tuple[int, int]:
    """(vertices, triangles) of a GLB's one primitive, from its JSON (an independent reader)."""
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n])
    prim = tree["meshes"][0]["primitives"][0]
    return tree["accessors"][prim["attributes"]["POSITION"]]["count"], tree["accessors"][prim["indices"]]["count"] // 3


def test_manifest_use_block_asset_counts_and_the_real_input_after_a_cache_hit(tmp_path):
    src = tmp_path / "a"
    src.mkdir()
    _ball_obj(src, 0.05)
    args = (*TINY, "--sigma0", "5mm", "--scale", "0.5", "--cache-dir", tmp_path / "cache")
    assert run("bake", src / "ball.obj", "-o", tmp_path / "o1", *args).returncode == 0
    text = (tmp_path / "o1" / "manifest.json").read_text()
    m = json.loads(text)
    assert next(iter(m)) == "use" and text.startswith('{\n  "use": {\n    "load": "ball.glb"')
    use = m["use"]
    assert use["load"] == "ball.glb" and use["assets"] == ["ball.glb"]
    assert use["shader"] == {"glsl": "cdrf.glsl", "hlsl": "cdrf.hlsl"}
    assert (use["curvature_texture"], use["lut"]) == ("curvature.png", "lut.exr")
    assert all((tmp_path / "o1" / f).is_file() for f in [use["load"], *use["shader"].values(), use["lut"]])
    nv, nf = _glb_counts(tmp_path / "o1" / "ball.glb")
    exported = m["stats"]["export"]
    assert (use["vertices"], use["faces"]) == (nv, nf) == (exported["vertices"], exported["faces"])
    sim = m["stats"]["simplify"]
    assert sim["welded_vertices_out"] < nv and "vertices_out" not in sim  # seams split the asset's vertices
    assert m["stats"]["load"]["info"]["scale"] == 0.5 and m["options"]["stages"]["load"]["scale"] == 0.5
    lo, hi = m["stats"]["load"]["info"]["bbox_min"], m["stats"]["load"]["info"]["bbox_max"]
    assert max(np.subtract(hi, lo)) == pytest.approx(0.05, rel=1e-3)  # 2 x 5 cm x 0.5
    # the same bytes elsewhere: every stage from the cache, and the manifest names this run's input
    other = tmp_path / "b"
    other.mkdir()
    shutil.copy(src / "ball.obj", other / "ball.obj")
    p = run("bake", other / "ball.obj", "-o", tmp_path / "o2", *args, "--json")
    events = [json.loads(x) for x in p.stdout.splitlines()]
    assert "load" in events[-1]["cached"]
    m2 = json.loads((tmp_path / "o2" / "manifest.json").read_text())
    assert m2["stats"]["load"]["info"]["path"] == str(other / "ball.obj") == m2["input"]["path"]


# --- lut -o: the format its extension says --------------------------------------------------------

def test_lut_writes_the_format_its_extension_says(tmp_path):
    from PIL import Image

    from cdrf_bake.io.lutfile import read_lut

    assert run("lut", "-o", tmp_path / "t.exr", "--size", "32x16", "--precision", "float").returncode == 0
    assert (tmp_path / "t.exr").read_bytes()[:4] == b"v/1\x01"  # the OpenEXR magic
    p = run("lut", "-o", tmp_path / "t.png", "--size", "32x16")
    assert p.returncode == 0 and "16-bit PNG" in p.stdout, p.stderr
    png, text = decode_png16((tmp_path / "t.png").read_bytes())
    table = read_lut(tmp_path / "t.exr").table[:, :, 0]
    assert png.shape == (16, 32, 4) and (png[..., 3] == 65535).all()
    assert (png[..., 0] == png[..., 1]).all() and (png[..., 0] == png[..., 2]).all()  # Y in R, G and B
    assert np.abs(png[..., 0] / 65535.0 - table).max() <= 0.5 / 65535 + 1e-9  # rows as in the EXR
    assert json.loads(text["cdrf:png_scale"]) == 1.0 and json.loads(text["cdrf:encoding"]) == "linear"
    assert json.loads(text["cdrf:v_max"]) == pytest.approx(3.0) and json.loads(text["cdrf:v_axis"]) == "sigma"
    with Image.open(tmp_path / "t.png") as im:  # another reader agrees (at the 8 bits it keeps)
        assert im.size == (32, 16)
        eight = np.asarray(im.convert("RGBA"))[..., 0].astype(float)
    assert np.abs(eight - table * 255).max() <= 1.0
    p = run("lut", "-o", tmp_path / "t.tif", "--size", "32x16")
    assert_one_line_error(p, 2)
    assert "must end in .exr" in p.stderr and ".png" in p.stderr and not (tmp_path / "t.tif").exists()


# --- sigma too small to see -------------------------------------------------------------------------

def test_lambert_difference_is_the_blurred_terminator():
    """For a small sigma the largest change is at theta = pi/2: E[max(X, 0)], X ~ N(0, sigma) = sigma / sqrt(2 pi)."""
    from cdrf_bake.analysis.visibility import FAINT, lambert_difference

    for s in (1e-3, 1e-2):
        assert lambert_difference(s) == pytest.approx(s / math.sqrt(2 * math.pi), rel=2e-3)
    assert lambert_difference(0.0) == 0.0
    assert lambert_difference(0.015) < FAINT < lambert_difference(0.025)  # the edge is sigma ~ 0.0197 rad


@pytest.mark.parametrize("radius, warns", [(0.5, True), (0.02, False)])
def test_a_sphere_too_big_for_its_sigma0_warns_once(tmp_path, radius, warns):
    """sigma = sigma0 / r on a sphere: 2 mm / 0.5 m = 0.004 rad (0.0016 from Lambert) warns; 2 mm / 2 cm =
    0.1 rad (0.04) does not."""
    _ball_obj(tmp_path, radius)
    p = run("bake", tmp_path / "ball.obj", "-o", tmp_path / "o", *TINY, "--sigma0", "2mm", "--scales", "0",
            "--outputs", "textures")
    assert p.returncode == 0, p.stderr
    lines = [x for x in p.stderr.splitlines() if "W190" in x]
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    vis = m["stats"]["visibility"]
    assert vis["sigma_p99"] == pytest.approx(0.002 / radius, rel=0.05)
    assert vis["lambert_difference_max"] == pytest.approx(vis["sigma_p99"] / math.sqrt(2 * math.pi), rel=0.02)
    if warns:
        assert len(lines) == 1 and all(f in lines[0] for f in ("--units", "--scale", "--sigma0", "equals Lambert"))
        assert [w["code"] for w in m["warnings"]].count("W190") == 1
    else:
        assert lines == [] and "W190" not in [w["code"] for w in m["warnings"]]

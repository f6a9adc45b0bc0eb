"""A fitted material model with a transmission term, baked: ``bake --profile skin1`` (the preset's best model,
fitted by scripts/fit_presets.py) writes the material table, the thickness map its transmission term reads
(without --outputs asking), the term's values in extras.cdrf and the snippet's cdrf_transmission; --outputs
without the thickness map says what the term lacks.  On a sphere of radius R the baked thickness is 2R, the
thickness the fit gave the transmission (cdrf_bake.physics.fit_profile), so the asset's T is the fitted one."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import surfaces as S
from helpers import run
from cdrf_bake.model import materials
from cdrf_bake.model.analytic import literal

R = 0.01  # m: skin1's spheres were 2.6-41 mm
SMALL = ("--target-faces", "1500", "--texture-size", "128", "--preview-size", "128x64", "--formats", "glb")


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    v, f, *_ = S.sphere(r=R, faces=3000)
    folder = tmp_path_factory.mktemp("skin1")
    path = folder / "ball.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    out = folder / "out"
    p = run("bake", path, "-o", out, "--units", "m", "--profile", "skin1", "--no-cache", *SMALL)
    assert p.returncode == 0, p.stderr
    return path, out


def test_the_preset_model_and_its_thickness_map_are_baked(baked):
    from cdrf_bake.io.exr import read_exr

    _, out = baked
    model = materials.get("skin1").profile()
    assert model.transmission is not None and materials.get("skin1").best_model.endswith("+transmission")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["options"]["profile"]["model"] == model.to_dict()
    assert manifest["outputs"]["thickness_exr"]["file"] == "thickness.exr"
    chans, header = read_exr(out / "thickness.exr")
    covered = chans["A"] > 0.5
    assert covered.sum() > 300 and header["cdrf:units"] == "m"
    assert np.abs(chans["G"][covered] / (2 * R) - 1).max() < 0.01  # the fit's thickness of a sphere
    glsl = (out / "cdrf.glsl").read_text()
    assert "cdrf_transmission(" in glsl and "CDRF_TRANSMISSION_TAU" in glsl
    tau = ", ".join(literal(float(v)) for v in model.transmission.tau)
    assert f"CDRF_TRANSMISSION_TAU = vec3({tau})" in glsl
    doc = json.loads(_glb_json(out / "ball.glb"))
    extras = doc["materials"][0]["extras"]["cdrf"]
    assert extras["profile"]["transmission"] == model.transmission.to_dict()
    assert extras["lut"]["v_axis"] == "curvature"


def test_outputs_without_the_thickness_map_warn(baked, tmp_path):
    path, _ = baked
    p = run("bake", path, "-o", tmp_path / "o", "--units", "m", "--profile", "skin1", "--outputs", "assets,lut,shaders",
            *SMALL)
    assert p.returncode == 0, p.stderr
    assert "W165" in p.stderr and "thickness" in p.stderr
    assert not (tmp_path / "o" / "thickness.exr").exists()


def _glb_json(path) -> str:
    import struct

    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    return data[20:20 + length].decode()

"""``batch --shared-lut DIR`` for assets that bake a material model (``--profile``): one material table
f_c(n.l, |kappa|) for all of them, |kappa| up to the largest kappa_max of theirs, checked on two spheres
(radius R: |kappa| = 1/R at every scale) against the model's closed form (Profile.reflectance); assets of
different models, or of one Gaussian beside a material model, refused before any bake."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

import surfaces as S
from helpers import assert_one_line_error, run
from cdrf_bake.model.cdrf import DEON_SKIN, Profile

RADII = {"small": 0.005, "large": 0.010}  # m: |kappa| 200 and 100 1/m
DEFAULTS = ('units = "m"\ntarget_faces = 800\ntexture_size = 64\npreview = false\nformats = "glb"\n'
            'lut_size = "32x16"\n')


@pytest.fixture(scope="module")
def spheres(tmp_path_factory):
    d = tmp_path_factory.mktemp("in")
    for name, r in RADII.items():
        v, f, *_ = S.sphere(r=r, faces=3000)
        trimesh.Trimesh(v, f, process=False).export(d / f"{name}.ply")
    return d


def _manifest(folder: Path, spheres: Path, defaults: str, per_asset: dict[str, str], batch: str = "") -> Path:
    text = batch + "[defaults]\n" + defaults + "".join(
        f'\n[[asset]]\nname = "{n}"\ninput = "{spheres / (n + ".ply")}"\n{per_asset.get(n, "")}' for n in RADII)
    path = folder / "batch.toml"
    path.write_text(text)
    return path


def test_assets_of_one_model_share_its_material_table(spheres, tmp_path):
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import nodes
    from cdrf_bake.model.shaders import ShaderOptions, generate

    path = _manifest(tmp_path, spheres, DEFAULTS + 'profile = "deon-skin"\n', {}, '[batch]\nshared_lut = "shared"\n')
    p = run("batch", path, "-j", "2", "--json")
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout.splitlines()[-1])["shared_lut"]
    own = {n: json.loads((tmp_path / "out" / n / "manifest.json").read_text())["stats"]["lut"] for n in RADII}
    assert all(st["v_axis"] == "curvature" for st in own.values())
    # each sphere's table covers its own curvature; the shared one the larger, the small sphere's 1/R
    assert own["large"]["v_max"] == pytest.approx(1 / RADII["large"], rel=0.01)
    assert rec["v_max"] == pytest.approx(1 / RADII["small"], rel=0.01)
    assert rec["v_max"] == max(st["v_max"] for st in own.values()) and rec["widest"] == "small"
    assert (rec["v_axis"], rec["v_units"], rec["profile"], rec["identical"]) == ("curvature", "1/m", "deon-skin", False)
    lut = read_lut(tmp_path / "shared" / "cdrf_lut.exr")
    assert (lut.v_axis, lut.width, lut.height, lut.precision, lut.domain) == ("curvature", 32, 16, "half", "line")
    assert lut.v_max == rec["v_max"] and lut.profile.to_dict() == DEON_SKIN.to_dict()
    # its texels against d'Eon's closed form: row j at |kappa| = v_max j / (H - 1), column i at n.l = 2 i / (W - 1) - 1
    theta = np.arccos(np.clip(2 * nodes(lut.width) - 1, -1, 1))
    exact = DEON_SKIN.reflectance(theta[None, :], nodes(lut.height)[:, None] * rec["v_max"], "line")
    assert np.abs(lut.table - exact).max() <= rec["max_error"] < 0.05
    assert np.abs(lut.table - exact).max() < 2e-3  # at the texels: the half floats' rounding
    # the widest asset's own table is the shared one (same model, size and range), and the snippets are its
    assert (tmp_path / "shared" / "cdrf_lut.exr").read_bytes() == (tmp_path / "out" / "small" / "lut.exr").read_bytes()
    assert (tmp_path / "shared" / "cdrf.glsl").read_text() == generate(ShaderOptions("glsl"), (lut,))
    assert (tmp_path / "shared" / "cdrf.hlsl").read_text() == generate(ShaderOptions("hlsl"), (lut,))
    assert (tmp_path / "shared" / "cdrf.glsl").read_bytes() != (tmp_path / "out" / "large" / "cdrf.glsl").read_bytes()


def _fit_json(folder: Path) -> Path:
    path = folder / "fit.json"
    path.write_text(json.dumps({"profiles": {"two": Profile("two", (0.5e-3, 3e-3), ((0.7, 0.3),) * 3).to_dict()},
                                "best": "two"}))
    return path


@pytest.mark.parametrize("per_asset, what", [
    ({"small": 'profile = "deon-skin"\n', "large": 'sigma0 = "2mm"\n'},
     "asset large bakes the generic (sigma) table of one Gaussian per channel, asset small the material table of "
     "deon-skin"),
    ({"small": 'profile = "deon-skin"\n', "large": 'profile = "fit.json#two"\n'},
     "assets small and large bake different material models (deon-skin; two)"),
])
def test_assets_of_different_models_are_one_error_before_any_bake(spheres, tmp_path, per_asset, what):
    _fit_json(tmp_path)
    path = _manifest(tmp_path, spheres, DEFAULTS, per_asset, '[batch]\nshared_lut = "shared"\n')
    p = run("batch", path)
    assert_one_line_error(p, 2)
    assert what in p.stderr, p.stderr
    assert not (tmp_path / "out").exists() and not (tmp_path / "shared").exists()


def _baked(folder: Path, name: str, model, v_max: float, size=(32, 16), tolerance=None):
    """An Asset whose OUTDIR holds what a material bake's manifest says of its table (and stand-in bytes)."""
    from cdrf_bake.pipeline import batch as B

    out = folder / name
    out.mkdir()
    (out / "lut.exr").write_bytes(b"x" + name.encode())
    lut = {"v_axis": "curvature", "v_max": v_max, "width": size[0], "height": size[1], "precision": "half",
           "tolerance": tolerance}
    (out / "manifest.json").write_text(json.dumps({
        "stats": {"lut": lut}, "outputs": {"lut": {"file": "lut.exr"}},
        "options": {"stages": {"lut": {"domain": "line"}}, "profile": {"model": model.to_dict(), "lut": "material"}}}))
    return B.Asset(name=name, input=folder / "x.obj", output=out)


def test_the_baked_manifests_models_are_checked_again(tmp_path):
    """After the bakes the tables are read from the manifests: a model that differs there is refused too."""
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.pipeline.shared_lut import write_shared_lut

    assets = [_baked(tmp_path, "a", DEON_SKIN, 100.0),
              _baked(tmp_path, "b", Profile("two", (0.5e-3, 3e-3), ((0.7, 0.3),) * 3), 100.0)]
    with pytest.raises(InputError, match=r"assets a and b bake different material models \(deon-skin; two\)"):
        write_shared_lut(assets, tmp_path / "shared")
    assert not (tmp_path / "shared").exists()


def test_a_tolerance_sizes_the_shared_table_at_the_shared_range(tmp_path):
    """Assets sized by one --lut-tolerance (their tables differ in size with their ranges): the shared table is
    sized by that tolerance at the widest range, as a bake of that range would be, and reaches it."""
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import nodes
    from cdrf_bake.pipeline.shared_lut import shared_lut_line, write_shared_lut

    tol = 4e-3
    assets = [_baked(tmp_path, "a", DEON_SKIN, 50.0, (16, 8), tol),
              _baked(tmp_path, "b", DEON_SKIN, 400.0, (64, 32), tol)]
    rec = write_shared_lut(assets, tmp_path / "shared")
    assert rec["widest"] == "b" and rec["v_max"] == 400.0 and rec["tolerance"] == tol
    assert rec["max_error"] <= tol
    lut = read_lut(tmp_path / "shared" / "cdrf_lut.exr")
    assert (lut.width, lut.height) == (rec["width"], rec["height"])
    theta = np.arccos(np.clip(2 * nodes(lut.width) - 1, -1, 1))
    exact = DEON_SKIN.reflectance(theta[None, :], nodes(lut.height)[:, None] * 400.0, "line")
    assert np.abs(lut.table - exact).max() <= rec["max_error"]
    line = shared_lut_line(rec)
    assert "material table of deon-skin" in line and "|kappa| up to 400 1/m, the widest asset's (b) range" in line

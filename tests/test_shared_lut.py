"""One LUT and one snippet for many assets: a fixed sigma range (--lut-clamp RADIANS), a project LUT
(--lut PATH), and the batch's shared LUT (--shared-lut DIR); the per-asset values stay in each
asset's metadata (extras.cdrf)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

import surfaces as S
from helpers import assert_one_line_error, run

SMALL = ("--target-faces", "800", "--texture-size", "64", "--no-preview", "--formats", "glb")



@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    """Two different meshes: a sphere r = 2 cm (H = 50 1/m) and a torus of tube 5 mm (H up to 150 1/m)."""
    d = tmp_path_factory.mktemp("in")
    v, f, *_ = S.sphere(r=0.02, faces=4000)
    trimesh.Trimesh(v, f, process=False).export(d / "ball.obj")
    v, f, *_ = S.torus(ring=0.02, tube=0.005, faces=4000)
    trimesh.Trimesh(v, f, process=False).export(d / "ring.obj")
    return d / "ball.obj", d / "ring.obj"


def _bake(mesh, out, *args):
    p = run("bake", mesh, "-o", out, *SMALL, *args)
    assert p.returncode == 0, p.stderr
    return json.loads((out / "manifest.json").read_text())


def _cdrf(out: Path) -> dict:
    """extras.cdrf of the baked glb's material."""
    data = next(out.glob("*.glb")).read_bytes()
    n = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + n])
    return doc["materials"][0]["extras"]["cdrf"]


SHARED_FILES = ("lut.exr", "cdrf.glsl", "cdrf.hlsl")


def test_fixed_range_gives_byte_identical_lut_and_snippets(meshes, tmp_path):
    a = _bake(meshes[0], tmp_path / "a", "--sigma0", "2mm", "--lut-clamp", "1.5", "--lut-size", "64x32")
    b = _bake(meshes[1], tmp_path / "b", "--sigma0", "3mm,2mm,1mm", "--scales", "0,4mm", "--lut-clamp", "1.5", "--lut-size", "64x32")
    for name in SHARED_FILES:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert a["stats"]["lut"]["v_max"] == b["stats"]["lut"]["v_max"] == pytest.approx(1.5)
    ea, eb = _cdrf(tmp_path / "a"), _cdrf(tmp_path / "b")
    assert ea["lut"] == eb["lut"] and ea["lut"]["v_max"] == float(np.float32(1.5))
    # what differs per asset is in its metadata: the shader's uniforms
    assert ea["sigma0_m"] == [0.002] * 3 and eb["sigma0_m"] == [0.003, 0.002, 0.001]
    assert ea["png_decode"] != eb["png_decode"]
    assert ea["scales_m"] != eb["scales_m"] and len(eb["png_decode"]) == len(eb["scales_m"]) == 2
    # without a fixed range each scene sizes its own LUT (p99.9 of its sigma): different tables
    c = _bake(meshes[0], tmp_path / "c", "--sigma0", "2mm")
    d = _bake(meshes[1], tmp_path / "d", "--sigma0", "3mm,2mm,1mm")
    assert c["stats"]["lut"]["v_max"] != d["stats"]["lut"]["v_max"]
    assert (tmp_path / "c" / "cdrf.glsl").read_bytes() != (tmp_path / "d" / "cdrf.glsl").read_bytes()


@pytest.fixture(scope="module")
def project_lut(tmp_path_factory):
    path = tmp_path_factory.mktemp("project") / "project_lut.exr"
    p = run("lut", "-o", path, "--size", "96x48", "--sigma-max", "2.0")
    assert p.returncode == 0, p.stderr
    return path


def test_project_lut_is_copied_and_drives_the_snippet(meshes, project_lut, tmp_path):
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.shaders import ShaderOptions, generate

    outs = [tmp_path / "a", tmp_path / "b"]
    ms = [_bake(m, o, "--sigma0", s, "--lut", project_lut) for m, o, s in zip(meshes, outs, ("2mm", "1mm"))]
    table = read_lut(project_lut)
    for out, m in zip(outs, ms):
        assert (out / "lut.exr").read_bytes() == project_lut.read_bytes()
        assert (out / "cdrf.glsl").read_text() == generate(ShaderOptions("glsl"), (table,))
        assert (out / "cdrf.hlsl").read_text() == generate(ShaderOptions("hlsl"), (table,))
        lut = _cdrf(out)["lut"]
        assert (lut["width"], lut["height"], lut["v_max"]) == (96, 48, float(np.float32(2.0)))
        st = m["stats"]["lut"]
        assert st["clamp"] == "project LUT" and st["v_max"] == pytest.approx(2.0)
        assert st["project_lut_sha256"] == m["options"]["project_lut"]["sha256"]
        assert 0 < st["max_error"] < 0.02  # measured against the exact model, as `lut` does
        assert m["options"]["config"]["lut_size"] == "96x48"
        assert m["stats"]["measure"]["shader"] == "lut"
    assert ms[0]["stats"]["lut"]["max_error"] == ms[1]["stats"]["lut"]["max_error"]


def test_project_lut_bytes_are_in_the_cache_key(meshes, project_lut, tmp_path):
    """Same path, new bytes: the bake runs again (the run's key and the LUT stage's key change)."""
    lut = tmp_path / "p.exr"
    lut.write_bytes(project_lut.read_bytes())
    cache = tmp_path / "cache"
    args = ("--sigma0", "2mm", "--lut", lut, "--cache-dir", cache)
    first = _bake(meshes[0], tmp_path / "o", *args)
    p = run("bake", meshes[0], "-o", tmp_path / "o", *SMALL, *args, "--json")
    assert json.loads(p.stdout.splitlines()[-1])["up_to_date"] is True
    p = run("bake", meshes[1], "-o", tmp_path / "o2", *SMALL, *args, "--json")  # another copy, same bytes
    p = run("lut", "-o", lut, "--size", "96x48", "--sigma-max", "2.5")
    assert p.returncode == 0, p.stderr
    p = run("bake", meshes[0], "-o", tmp_path / "o", *SMALL, *args, "--json")
    done = json.loads(p.stdout.splitlines()[-1])
    assert done["up_to_date"] is False and "lut" not in done["cached"] and "bake" in done["cached"]
    third = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert third["stats"]["lut"]["v_max"] == pytest.approx(2.5)
    assert third["options"]["project_lut"]["sha256"] != first["options"]["project_lut"]["sha256"]
    assert (tmp_path / "o" / "lut.exr").read_bytes() == lut.read_bytes()


def test_project_lut_path_in_a_config_is_relative_to_it(meshes, project_lut, tmp_path):
    d = tmp_path / "cfg"
    d.mkdir()
    (d / "shared.exr").write_bytes(project_lut.read_bytes())
    (d / "bake.toml").write_text('lut = "shared.exr"\nsigma0 = "2mm"\n')
    p = run("bake", meshes[0], "-o", tmp_path / "o", *SMALL, "--config", d / "bake.toml",
            "--depfile", tmp_path / "o.d", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "o" / "lut.exr").read_bytes() == project_lut.read_bytes()
    deps = (tmp_path / "o.d").read_text().split(": ", 1)[1].split()
    assert str(d / "shared.exr") in deps  # a new project LUT rebuilds the asset


@pytest.mark.parametrize("make, args, what", [
    (None, ("--lut", "{d}/none.exr"), "no such file"),
    ("text", ("--lut", "{d}/bad.exr"), "not a valid OpenEXR"),
    ("png", ("--lut", "{d}/lut.png"), "OpenEXR file (.exr)"),
    ("material", ("--lut", "{d}/marble.exr"), "material table"),
    ("circle", ("--lut", "{d}/circle.exr", "--domain", "line"), "circle-domain table"),
    ("generic", ("--lut", "{d}/generic.exr", "--lut-size", "64x32"), "drop --lut-size"),
    ("generic", ("--lut", "{d}/generic.exr", "--lut-clamp", "2"), "drop --lut-clamp"),
    ("generic", ("--lut", "{d}/generic.exr", "--error-budget", "5e-3"), "drop --error-budget"),
    ("wrong", ("--lut", "{d}/wrong.exr"), "not a CDRF table"),
])
def test_bad_project_lut_is_one_error(meshes, tmp_path, make, args, what):
    from cdrf_bake.io.lutfile import write_lut
    from cdrf_bake.model.cdrf import DEON_SKIN
    from cdrf_bake.model.lut import LutOptions, bake_generic, bake_material

    small = LutOptions(width=16, height=8)
    if make == "text":
        (tmp_path / "bad.exr").write_text("not an exr")
    elif make == "png":
        write_lut(tmp_path / "lut.png", bake_generic(small, measure=False))
    elif make == "material":
        write_lut(tmp_path / "marble.exr", bake_material(DEON_SKIN, 100.0, small, measure=False))
    elif make == "circle":
        write_lut(tmp_path / "circle.exr", bake_generic(LutOptions(width=16, height=8, domain="circle"), measure=False))
    elif make == "generic":
        write_lut(tmp_path / "generic.exr", bake_generic(small, measure=False))
    elif make == "wrong":  # a generic header over the wrong values (its sigma axis upside down)
        from dataclasses import replace

        t = bake_generic(LutOptions(width=16, height=8, sigma_max=3.0), measure=False)
        write_lut(tmp_path / "wrong.exr", replace(t, table=t.table[::-1].copy()))
    argv = [a.format(d=tmp_path) if isinstance(a, str) else a for a in args]
    p = run("bake", meshes[0], "-o", tmp_path / "o", *SMALL, "--sigma0", "2mm", *argv)
    assert_one_line_error(p, 2)
    assert what in p.stderr
    assert not (tmp_path / "o").exists()


# --- the batch: one LUT and snippet for all its assets ------------------------------------

def _manifest(folder: Path, meshes, defaults: str, batch_table: str = "") -> Path:
    text = batch_table + "[defaults]\n" + defaults + "".join(
        f'\n[[asset]]\nname = "{n}"\ninput = "{m}"\nsigma0 = "{s}"\n'
        for n, m, s in (("ball", meshes[0], "2mm"), ("ring", meshes[1], "3mm,2mm,1mm")))
    path = folder / "batch.toml"
    path.write_text(text)
    return path


DEFAULTS = 'target_faces = 800\ntexture_size = 64\npreview = false\nformats = "glb"\nlut_size = "64x32"\n'


def test_batch_shared_lut_covers_every_asset(meshes, tmp_path):
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import LutOptions, bake_generic
    from cdrf_bake.model.shaders import ShaderOptions, generate

    path = _manifest(tmp_path, meshes, DEFAULTS, '[batch]\nshared_lut = "shared"\n')
    p = run("batch", path, "-j", "2", "--json")
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout.splitlines()[-1])["shared_lut"]
    own = {n: json.loads((tmp_path / "out" / n / "manifest.json").read_text())["stats"]["lut"]["v_max"]
           for n in ("ball", "ring")}
    assert own["ball"] != own["ring"] and rec["identical"] is False
    assert rec["v_max"] == max(own.values()) and rec["widest"] == max(own, key=own.get)
    shared = tmp_path / "shared"
    lut = read_lut(shared / "cdrf_lut.exr")
    assert (lut.width, lut.height, lut.precision, lut.domain) == (64, 32, "half", "line")
    assert lut.v_max == rec["v_max"]
    # the widest asset's own table is the shared one: same options, same bytes
    assert (shared / "cdrf_lut.exr").read_bytes() == (tmp_path / "out" / rec["widest"] / "lut.exr").read_bytes()
    assert (shared / "cdrf.glsl").read_text() == generate(ShaderOptions("glsl"), (lut,))
    assert (shared / "cdrf.hlsl").read_text() == generate(ShaderOptions("hlsl"), (lut,))
    # its error, measured as `cdrf-bake lut` measures it
    assert rec["max_error"] == pytest.approx(bake_generic(LutOptions(width=64, height=32, sigma_max=lut.v_max))
                                             .stats["max_error"])
    assert sorted(rec["written"]) == ["cdrf.glsl", "cdrf.hlsl", "cdrf_lut.exr"]
    # again: every asset up to date, the shared files unchanged and not rewritten
    mtime = (shared / "cdrf.glsl").stat().st_mtime_ns
    p = run("batch", path, "-j", "2")
    assert p.returncode == 0, p.stderr
    assert "shared LUT:" in p.stdout and "(unchanged)" in p.stdout
    assert (shared / "cdrf.glsl").stat().st_mtime_ns == mtime


def test_batch_fixed_range_makes_the_assets_luts_the_shared_one(meshes, tmp_path):
    path = _manifest(tmp_path, meshes, DEFAULTS + "lut_clamp = 1.5\n")
    p = run("batch", path, "-j", "2", "--shared-lut", tmp_path / "flag")  # the flag, without [batch]
    assert p.returncode == 0, p.stderr
    assert "are identical" in p.stdout
    for n in ("ball", "ring"):
        assert (tmp_path / "out" / n / "lut.exr").read_bytes() == (tmp_path / "flag" / "cdrf_lut.exr").read_bytes()
        assert (tmp_path / "out" / n / "cdrf.glsl").read_bytes() == (tmp_path / "flag" / "cdrf.glsl").read_bytes()


@pytest.mark.parametrize("defaults, per_asset, batch_table, what", [
    (DEFAULTS, 'lut_size = "32x32"\n', '[batch]\nshared_lut = "s"\n', "differ in size"),
    (DEFAULTS, 'outputs = "textures"\n', '[batch]\nshared_lut = "s"\n', "writes no LUT"),
    (DEFAULTS, "", '[batch]\nshared_lut = "out/ball/s"\n', "inside the output of asset ball"),
    (DEFAULTS, "", '[batch]\nshared = "s"\n', "unknown key(s) shared"),
    (DEFAULTS, "", '[batch]\nshared_lut = 3\n', "must be a folder name"),
])
def test_bad_shared_lut_is_one_error_before_any_bake(meshes, tmp_path, defaults, per_asset, batch_table, what):
    path = _manifest(tmp_path, meshes, defaults, batch_table)
    path.write_text(path.read_text() + per_asset)  # the last asset's own key
    p = run("batch", path)
    assert_one_line_error(p, 2)
    assert what in p.stderr
    assert not (tmp_path / "out").exists()


def test_shared_lut_of_assets_sized_while_baking_must_agree(tmp_path):
    """--lut-tolerance / --error-budget choose each asset's size in its bake: checked from the manifests."""
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.pipeline import batch as B
    from cdrf_bake.pipeline.shared_lut import write_shared_lut

    assets = []
    for name, (w, h) in (("a", (64, 32)), ("b", (128, 32))):
        out = tmp_path / name
        out.mkdir()
        (out / "lut.exr").write_bytes(b"x" + name.encode())
        (out / "manifest.json").write_text(json.dumps({
            "stats": {"lut": {"v_max": 1.0, "width": w, "height": h, "precision": "half"}},
            "outputs": {"lut": {"file": "lut.exr"}}, "options": {"stages": {"lut": {"domain": "line"}}}}))
        assets.append(B.Asset(name=name, input=tmp_path / "x.obj", output=out))
    with pytest.raises(InputError, match=r"differ in size.*64x32 half line: a; 128x32 half line: b"):
        write_shared_lut(assets, tmp_path / "shared")
    assert not (tmp_path / "shared").exists()
    (tmp_path / "b" / "manifest.json").unlink()
    with pytest.raises(InputError, match="asset b has no LUT"):
        write_shared_lut(assets, tmp_path / "shared")


def test_batch_with_a_failed_asset_writes_no_shared_lut(meshes, tmp_path):
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n")
    path = _manifest(tmp_path, meshes, DEFAULTS, '[batch]\nshared_lut = "shared"\n')
    path.write_text(path.read_text() + '\n[[asset]]\ninput = "nan.obj"\nsigma0 = "2mm"\n')
    p = run("batch", path, "--json")
    assert p.returncode == 1
    last = json.loads(p.stdout.splitlines()[-1])
    assert last["shared_lut"]["skipped"] == "1 of 3 assets did not bake" and last["shared_lut"]["written"] == []
    assert not (tmp_path / "shared").exists()

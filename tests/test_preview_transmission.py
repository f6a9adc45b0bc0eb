"""``cdrf-bake preview`` of a material model with a transmission term (``bake --profile skin1``): the CDRF panel
shades f_table + T(thickness, n.l) with the baked thickness map, read from the bake folder (thickness.exr) or
from the GLB alone (the volume slot's PNG x extras.cdrf.thickness.factor_m); without a thickness map it shades
the table alone and says so.

Oracle: on a sphere of radius R the curvature is 1/R and the thickness 2R everywhere, so every covered pixel is
``model.reflectance(theta, 1/R) + model.transmission.evaluate(2R, cos theta)`` at the pixel's own n.l
(cdrf_bake.model.cdrf, cdrf_bake.model.transmission), within the table's measured error (lut.measure_error), the
texture's curvature error (as tests/test_profile_bake.py bounds it) and the thickness map's (2R within 1 %,
through exp(-d / ell))."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh

import surfaces as S
from helpers import run
from cdrf_bake.core.errors import InputError
from cdrf_bake.model import materials

R = 0.01  # m: skin1's spheres were 2.6-41 mm
SMALL = ("--target-faces", "1500", "--texture-size", "128", "--preview-size", "128x64", "--formats", "glb")
SIDE = (1.0, 0.0, 0.0)  # the camera's right (Y-up front view looks along -z): half the disc faces away
D_REL = 0.01  # the thickness map reads 2R within 1 % (asserted below)


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The sphere baked with skin1 (thickness map by default; into a fresh stage cache, which
    test_the_bakes_preview_follows_the_map reuses), and with --outputs lacking the map."""
    v, f, *_ = S.sphere(r=R, faces=3000)
    folder = tmp_path_factory.mktemp("ptrans")
    path = folder / "ball.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    out, bare = folder / "out", folder / "bare"
    p = run("bake", path, "-o", out, "--units", "m", "--profile", "skin1", "--cache-dir", folder / "cache", *SMALL)
    assert p.returncode == 0, p.stderr
    p = run("bake", path, "-o", bare, "--units", "m", "--profile", "skin1", "--outputs", "assets,lut,shaders",
            "--no-cache", *SMALL)
    assert p.returncode == 0 and "W165" in p.stderr, p.stderr
    return out, bare


def _model():
    model = materials.get("skin1").profile()
    assert model.transmission is not None
    return model


def _render(folder, thickness=True):
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import PreviewOptions, render_asset
    from cdrf_bake.render.preview_thickness import load_thickness

    asset, image, lut = load_asset(folder)
    t, source = load_thickness(folder, asset) if thickness else (None, None)
    r = render_asset(asset, image, lut, PreviewOptions(size=(96, 96), layout="cdrf", light_dir=SIDE), thickness=t)
    return asset, lut, r, t, source


def test_every_pixel_is_the_table_plus_the_transmission(baked):
    from cdrf_bake.model.lut import exact_fn, measure_error

    out, _ = baked
    model = _model()
    asset, lut, r, t, source = _render(out)
    assert source == "thickness.exr" and r.stats["transmission"]["shaded"]
    assert np.abs(t[t > 0] / (2 * R) - 1).max() < D_REL  # the map the bound below assumes
    m = r.mask
    assert m.sum() > 3000
    gpu = r.image[m].astype(np.float64)
    ndl = r.n_dot_l[m].astype(np.float64)
    theta = np.arccos(np.clip(ndl, -1, 1))
    kappa = r.sigma[m].astype(np.float64) / np.asarray(asset.sigma0_m)
    assert np.abs(kappa * R - 1).max() < 0.01
    trans = model.transmission.evaluate(2 * R, ndl)
    truth = model.reflectance(theta, np.full(ndl.shape, 1 / R), lut.domain) + trans
    table_error = measure_error(lut.table, exact_fn("curvature", lut.v_max, lut.domain, model),
                                lut.precision)["max_error"]
    slope = np.abs(model.reflectance(theta, np.full(ndl.shape, 1.01 / R), lut.domain)
                   - model.reflectance(theta, np.full(ndl.shape, 1 / R), lut.domain)) / 0.01
    # d within D_REL of 2R moves T by at most T(2R) (exp(D_REL 2R / ell) - 1), per channel
    ell = np.asarray(model.transmission.ell_m)
    thick_error = trans * (np.exp(D_REL * 2 * R / ell) - 1)
    bound = table_error + slope * np.abs(kappa * R - 1)[:, None] + thick_error + 1e-5
    assert (np.abs(gpu - truth) <= bound).all()
    # the term alone, against the table alone on the same pixels: T within the thickness map's error
    _, _, bare, _, _ = _render(out, thickness=False)
    assert bare.stats["transmission"]["shaded"] is False and np.array_equal(bare.mask, r.mask)
    alone = bare.image[m].astype(np.float64)
    assert (np.abs(gpu - alone - trans) <= thick_error + 2e-6).all()
    # the dark side: T is seen where it is; where the table alone is 0 the preview is not
    lit_through = trans > 1e-4
    assert lit_through[:, 0].sum() > 1000 and (gpu[lit_through] > alone[lit_through]).all()
    shadow = (alone == 0) & lit_through
    assert shadow.sum() > 0 and (gpu[shadow] > 0).all()
    assert np.abs(gpu - alone).max() > 0.01  # red at the antipode: tau exp(-2R / ell)


def test_the_glb_alone_reads_its_embedded_thickness(baked, tmp_path):
    """Without the sidecars the thickness is the volume slot's 16-bit PNG x factor_m: the sidecar's map
    within their two roundings, the same render within the PNG curvature's."""
    out, _ = baked
    alone = tmp_path / "ball.glb"
    shutil.copy(out / "ball.glb", alone)
    _, _, r, t, source = _render(alone)
    _, _, ref, t_ref, _ = _render(out)
    assert source == "embedded" and r.stats["transmission"]["shaded"]
    covered = t_ref > 0
    # the sidecar is half floats (half an ulp at 2R: 9.8e-6 m), the PNG 16 bits of factor ~2R (7.6e-8 m)
    step = float(np.spacing(np.float16(2 * R))) / 2 + 2 * R / 131070
    assert np.abs(t[covered] - t_ref[covered]).max() <= step * 1.01
    assert np.array_equal(r.mask, ref.mask)
    # the table is rebuilt from extras (it equals the sidecar) and the curvature is the PNG's (16 bits)
    assert np.abs(r.image[r.mask] - ref.image[ref.mask]).max() < 2e-4


def test_the_cli_reports_what_it_shaded(baked, tmp_path):
    out, _ = baked
    p = run("preview", out, "-o", tmp_path / "t.png", "--size", "96x48", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)["transmission"]
    assert doc["shaded"] and doc["thickness_from"] == "thickness.exr"
    assert doc["tau"] == list(_model().transmission.tau)
    p = run("preview", out, "-o", tmp_path / "t.png", "--size", "96x48")
    assert p.returncode == 0 and "transmission: the CDRF panel shades f_table + T" in p.stdout, p.stdout


def test_without_a_thickness_map_the_table_alone_and_a_note(baked, tmp_path):
    """--outputs assets,lut,shaders bakes no thickness map: the preview says so (no error) and shades the
    table alone, the same pixels as the full bake's asset rendered without its map."""
    from cdrf_bake.io.exr import read_exr

    out, bare = baked
    p = run("preview", bare, "-o", tmp_path / "b.png", "--size", "96x96", "--layout", "cdrf", "--light-dir", "1,0,0",
            "--linear", tmp_path / "b.exr", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)["transmission"]
    assert doc["shaded"] is False and "no thickness map" in doc["note"] and "thickness_from" not in doc
    p = run("preview", bare, "-o", tmp_path / "b.png", "--size", "96x48")
    assert p.returncode == 0 and "transmission: " in p.stdout and "table alone" in p.stdout, p.stdout
    chans, _ = read_exr(tmp_path / "b.exr")
    image = np.stack([chans[c] for c in "RGB"], -1)
    _, _, table_alone, _, _ = _render(out, thickness=False)
    mask = chans["A"] > 0.5
    assert np.array_equal(mask, table_alone.mask)
    assert np.abs(image[mask] - table_alone.image[mask]).max() < 1e-6
    # the bake's own preview (bare's --outputs has none) shaded T with its in-memory map
    assert not (bare / "preview.png").exists()
    assert json.loads((out / "manifest.json").read_text())["stats"]["preview"]["transmission"]["shaded"] is True


def test_other_models_say_nothing_and_a_bad_map_is_an_input_error(baked):
    """A table whose model has no term (the generic table, deon-skin's) has no "transmission" entry, with or
    without a map; a map with NaN or negative values, or not (H, W), is refused."""
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.cdrf import DEON_SKIN
    from cdrf_bake.model.lut import LutOptions, bake_generic, bake_material
    from cdrf_bake.render.preview_thickness import checked_thickness, transmission_shading

    small = LutOptions(width=8, height=4).validate()
    for lut in (None, bake_generic(small, measure=False), bake_material(DEON_SKIN, 1 / R, small, measure=False)):
        assert transmission_shading(lut, np.ones((4, 4))) == (False, None)
    assert transmission_shading(read_lut(baked[0] / "lut.exr"), None).shaded is False
    for bad in (np.full((4, 4), np.nan), -np.ones((4, 4)), np.ones(4)):
        with pytest.raises(InputError, match="thickness map"):
            checked_thickness(bad)


def test_the_bakes_preview_follows_the_map(baked, tmp_path):
    """The bake's preview.png shades T with its map, and a rebake of the same OUTDIR without the map renders
    it again (the preview's stage key holds the plan's thickness options), saying why the table is alone."""
    out, _ = baked
    cache = out.parent / "cache"
    path = out.parent / "ball.ply"
    again = tmp_path / "again"
    args = ("bake", path, "-o", again, "--units", "m", "--profile", "skin1", "--cache-dir", cache, *SMALL)
    assert run(*args).returncode == 0
    stats = json.loads((again / "manifest.json").read_text())["stats"]["preview"]
    assert stats["transmission"]["shaded"] is True
    with_t = (again / "preview.png").read_bytes()
    p = run(*args, "--outputs", "assets,lut,shaders,preview")
    assert p.returncode == 0 and "W165" in p.stderr, p.stderr
    m = json.loads((again / "manifest.json").read_text())
    assert "preview" not in m["cached"] and m["stats"]["preview"]["transmission"]["shaded"] is False
    assert (again / "preview.png").read_bytes() != with_t

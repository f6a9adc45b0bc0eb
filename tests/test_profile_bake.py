"""``bake --profile``: a material model (d'Eon and Luebke's six-Gaussian skin, a fit's model) baked as the
material table f_c(n.l, |kappa|), checked on a sphere of radius R, whose curvature is 1/R at every scale,
against the model's closed form (cdrf_bake.model.cdrf.Profile.reflectance): the table's texels, the CPU
measurement and the GPU preview; kappa_max sized to the scene; a one-Gaussian model baked exactly as
--sigma0; specs that are wrong; determinism.  --burley only through a stand-in cdrf_bake.model.burley
(the real one is another change's)."""

from __future__ import annotations

import hashlib
import json
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import trimesh

import surfaces as S
from helpers import assert_one_line_error, run
from cdrf_bake.core.errors import InputError
from cdrf_bake.model import profiles
from cdrf_bake.model.cdrf import DEON_SKIN, Profile

R = 0.005  # m: kappa = 200 1/m; skin's widths 0.08-2.7 mm blur by 0.016-0.54 rad
SMALL = ("--target-faces", "2000", "--texture-size", "128", "--preview-size", "128x64", "--formats", "glb,usda")


def _hashes(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(out.iterdir())
            if p.is_file() and p.name != "manifest.json"}


def _manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


@pytest.fixture(scope="module")
def sphere_ply(tmp_path_factory):
    v, f, *_ = S.sphere(r=R, faces=4000)
    path = tmp_path_factory.mktemp("in") / "ball.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    return path


def _fit_json(folder: Path, models: dict, best: str | None) -> Path:
    """A FIT.json as ``cdrf-bake fit -o`` will write it: "profiles" by model name, "best"."""
    doc = {"profiles": {k: m.to_dict() for k, m in models.items()}}
    if best is not None:
        doc["best"] = best
    path = folder / "fit.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture(scope="module")
def skin(sphere_ply, tmp_path_factory):
    """The sphere baked with the built-in skin, and again (--no-cache) from a FIT.json#MODEL holding it."""
    folder = tmp_path_factory.mktemp("skin")
    out = folder / "builtin"
    p = run("bake", sphere_ply, "-o", out, "--units", "m", "--profile", "deon-skin", "--no-cache", *SMALL)
    assert p.returncode == 0, p.stderr
    fit = _fit_json(folder, {"one": Profile.single(1e-3), "skin": DEON_SKIN}, "one")
    again = folder / "from_fit"
    p = run("bake", sphere_ply, "-o", again, "--units", "m", "--profile", f"{fit}#skin", "--no-cache",
            "--depfile", folder / "again.d", *SMALL)
    assert p.returncode == 0, p.stderr
    return out, again, fit


# --- the spec -------------------------------------------------------------------

def test_load_builtin_fit_best_and_named(tmp_path):
    assert profiles.load("deon-skin") is DEON_SKIN and "deon-skin" in profiles.builtin_names()
    two = Profile("two", (1e-3, 4e-3), ((0.5, 0.5), (0.7, 0.3), (1.0, 0.0)))
    fit = _fit_json(tmp_path, {"single": Profile.single((2e-3, 1e-3, 5e-4)), "two": two}, "two")
    assert profiles.load(str(fit)) == two
    assert profiles.load(f"{fit}#single") == Profile.single((2e-3, 1e-3, 5e-4))
    assert profiles.from_dict(two.to_dict()) == two


@pytest.mark.parametrize("case, match", [
    ("missing", "no such file"), ("folder", "a folder"), ("not-json", "not JSON"), ("no-profiles", 'no "profiles"'),
    ("bad-best", "names none of its profiles"), ("unknown-model", "no model 'nope'.*known: one"),
    ("malformed", "not a diffusion profile"), ("unknown-kind", "unknown material model kind 'spline'"),
    ("name", "no such file.*built-in name \\(deon-skin\\)")])
def test_bad_specs_are_one_input_error(tmp_path, case, match):
    fit = tmp_path / "fit.json"
    good = {"profiles": {"one": Profile.single(1e-3).to_dict()}, "best": "one"}
    docs = {"not-json": "{", "no-profiles": json.dumps({"best": "x"}),
            "bad-best": json.dumps({**good, "best": "other"}),
            "malformed": json.dumps({"profiles": {"one": {"kind": "gaussians", "weights": [[1]]}}, "best": "one"}),
            "unknown-kind": json.dumps({"profiles": {"one": {"kind": "spline"}}, "best": "one"})}
    if case in docs:
        fit.write_text(docs[case])
    elif case == "unknown-model":
        fit.write_text(json.dumps(good))
    spec = {"missing": tmp_path / "absent.json", "folder": tmp_path, "unknown-model": f"{fit}#nope",
            "name": "skin-of-nobody"}.get(case, fit)
    with pytest.raises(InputError, match=match):
        profiles.load(str(spec))


@pytest.mark.parametrize("args", [
    ("--profile", "skin-of-nobody"), ("--profile", "deon-skin", "--sigma0", "2mm"),
    ("--profile", "deon-skin", "--burley", "1mm"), ("--profile", "deon-skin", "--lut-clamp", "2.5"),
    ("--profile", "{fit}#nope")])
def test_bad_profile_flags_are_one_line_and_exit_2(tmp_path, sphere_ply, args):
    fit = _fit_json(tmp_path, {"one": Profile.single(1e-3)}, "one")
    argv = [a.replace("{fit}", str(fit)) for a in args]
    p = run("bake", sphere_ply, "-o", tmp_path / "out", *argv)
    assert_one_line_error(p, 2)
    assert not (tmp_path / "out").exists()


def test_burley_flag_goes_through_parse_spec(monkeypatch):
    """--burley R,G,B is cdrf_bake.model.burley.parse_spec's model (a stand-in here: the real module is
    another change's); a model that is no cdrf.Profile bakes its table through its reflectance, and a
    "burley" dict goes to its class's from_dict."""
    from cdrf_bake.model.lut import LutOptions, bake_material, exact_fn, nodes
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    class Fake:  # a material model of another kind: two Gaussians per channel behind another class
        def __init__(self, scale):
            self.inner = Profile("fake-burley", (scale, 3 * scale), ((0.6, 0.4),) * 3)
            self.name, self.source, self.is_single, self.sigma0_m = "fake-burley", "test", False, self.inner.sigma0_m

        def reflectance(self, theta, kappa, domain="line"):
            return self.inner.reflectance(theta, kappa, domain)

        def to_dict(self):
            return {"kind": "burley", "name": self.name, "d_m": self.inner.sigmas_m[0]}

        @classmethod
        def from_dict(cls, d):
            return cls(float(d["d_m"]))

    seen = []
    fake = types.ModuleType("cdrf_bake.model.burley")
    fake.parse_spec = lambda text: seen.append(text) or Fake(1e-3)
    fake.BurleyProfile = Fake
    monkeypatch.setitem(sys.modules, "cdrf_bake.model.burley", fake)
    plan = resolve(BakeConfig(burley="1mm,0.5mm,0.3mm"))
    assert seen == ["1mm,0.5mm,0.3mm"] and plan.material_table and plan.profile_spec == "--burley 1mm,0.5mm,0.3mm"
    assert plan.sigma0_m == pytest.approx((1.8e-3,) * 3) and plan.material == "fake-burley"
    back = profiles.from_dict(plan.profile.to_dict())
    assert isinstance(back, Fake) and back.inner == plan.profile.inner
    lut = bake_material(plan.profile, 300.0, LutOptions(width=32, height=16), measure=False)
    exact = exact_fn("curvature", lut.v_max, "line", plan.profile.inner)(nodes(32), nodes(16))
    assert lut.v_axis == "curvature" and lut.sigma0_m is None and np.array_equal(lut.table, exact)
    with pytest.raises(InputError, match="--burley and --sigma0"):
        resolve(BakeConfig(burley="1mm", sigma0="2mm"))


def test_burley_without_its_module_is_an_input_error(monkeypatch):
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    monkeypatch.setitem(sys.modules, "cdrf_bake.model.burley", None)  # import fails
    with pytest.raises(InputError, match="needs cdrf_bake.model.burley"):
        resolve(BakeConfig(burley="1mm"))
    with pytest.raises(InputError, match="kind 'burley' needs cdrf_bake.model.burley"):
        profiles.from_dict({"kind": "burley"})


# --- the bake -------------------------------------------------------------------

def test_lut_texels_are_the_model_at_the_nodes(skin):
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import QUANTIZATION_ERROR, nodes

    out, _, _ = skin
    lut = read_lut(out / "lut.exr")
    assert lut.v_axis == "curvature" and lut.channels == ("R", "G", "B") and lut.profile.name == DEON_SKIN.name
    # the EXR header holds the Gaussians as 32-bit floats
    assert np.allclose(lut.profile.sigmas_m, DEON_SKIN.sigmas_m, rtol=1e-7, atol=0)
    assert np.allclose(lut.profile.weights, DEON_SKIN.weights, rtol=1e-7, atol=0)
    theta = np.arccos(np.clip(2 * nodes(lut.width) - 1, -1, 1))
    exact = DEON_SKIN.reflectance(theta[None, :], (nodes(lut.height) * lut.v_max)[:, None])
    # half storage: within its rounding of values in [0, 1]
    assert np.abs(lut.table - exact).max() <= QUANTIZATION_ERROR["half"]
    # the channels differ (red blurs most), so a single Gaussian could not have made it
    assert np.abs(lut.table[-1, :, 0] - lut.table[-1, :, 2]).max() > 0.02


def test_kappa_max_follows_the_scene_and_the_manifest_records_the_profile(skin):
    out, _, _ = skin
    m = _manifest(out)
    lu = m["stats"]["lut"]
    # a sphere of radius R: |H| = 1/R at every scale; the p99.9 clamp lands on it
    assert lu["v_axis"] == "curvature" and lu["v_max"] == pytest.approx(1 / R, rel=0.01)
    assert lu["kappa_scene_max"] == pytest.approx(1 / R, rel=0.01) and lu["clamp_error_max"] < 1e-4
    rec = m["options"]["profile"]
    assert rec["spec"] == "--profile deon-skin" and rec["lut"] == "material" and not rec["is_single"]
    assert Profile.from_dict(rec["model"]) == DEON_SKIN
    assert m["options"]["sigma0_m"] == pytest.approx(list(DEON_SKIN.sigma0_m))
    assert m["options"]["sigma0_source"] == "--profile deon-skin"


def test_asset_extras_carry_the_material_table_and_profile(skin):
    from cdrf_bake.io.gltf_read import load_asset, rebuild_lut
    from cdrf_bake.io.usd import read_cdrf_params
    from pxr import Usd, UsdShade

    out, _, _ = skin
    asset, _, lut = load_asset(out)
    assert asset.lut["v_axis"] == "curvature" and asset.lut["v_max"] == pytest.approx(lut.v_max)
    assert Profile.from_dict(asset.profile) == DEON_SKIN
    # without the sidecar the table is rebuilt from extras.cdrf.lut and .profile: the same values
    rebuilt = rebuild_lut(asset.lut, asset.profile)
    assert np.array_equal(rebuilt.table, lut.table)
    stage = Usd.Stage.Open(str(out / "ball.usda"))
    mats = [p for p in stage.Traverse() if p.IsA(UsdShade.Material)]
    params = read_cdrf_params(mats[0])
    assert Profile.from_dict(params["profile"]) == DEON_SKIN and params["lut"]["v_axis"] == "curvature"


def test_cpu_measure_is_within_the_tables_measured_error(skin):
    """The measure stage (50k points, random lights) against the model's closed form: its LUT part is
    bounded by the table's own error as lut.measure_error measures it on its check grid."""
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import exact_fn, measure_error

    out, _, _ = skin
    m = _manifest(out)
    lut = read_lut(out / "lut.exr")
    table_error = measure_error(lut.table, exact_fn("curvature", lut.v_max, lut.domain, DEON_SKIN), lut.precision)
    me = m["stats"]["measure"]
    assert me["shader"] == "lut" and 1e-5 < table_error["max_error"] < 2e-3
    assert me["lut_max"] <= table_error["max_error"] * 1.05 + m["stats"]["lut"]["clamp_error_max"]
    assert me["curvature_p99"] < 1e-3  # the texture holds 1/R (half storage)


def test_gpu_preview_matches_the_model_on_the_sphere(skin):
    """The preview's GPU render (llvmpipe), pixel by pixel: against DEON_SKIN.reflectance(theta, 1/R) at
    the pixel's own n.l within the table's error (plus the texture's curvature error), and against the
    CPU emulation of the same fetches (analysis.measure.fetch_material_lut) within float32 filtering."""
    from cdrf_bake.analysis.measure import fetch_material_lut
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.model.lut import exact_fn, measure_error
    from cdrf_bake.render.preview import PreviewOptions, render_asset

    out, _, _ = skin
    asset, image, lut = load_asset(out)
    r = render_asset(asset, image, lut, PreviewOptions(size=(96, 96), layout="cdrf"))
    mask = r.mask
    assert mask.sum() > 3000
    gpu = r.image[mask].astype(np.float64)
    ndl = r.n_dot_l[mask].astype(np.float64)
    kappa = r.sigma[mask].astype(np.float64) / np.asarray(asset.sigma0_m)
    assert np.abs(kappa - 1 / R).max() < 0.01 / R
    truth = DEON_SKIN.reflectance(np.arccos(np.clip(ndl, -1, 1)), np.full(ndl.shape, 1 / R))
    table_error = measure_error(lut.table, exact_fn("curvature", lut.v_max, lut.domain, DEON_SKIN),
                                lut.precision)["max_error"]
    slope = np.abs(DEON_SKIN.reflectance(np.arccos(np.clip(ndl, -1, 1)), np.full(ndl.shape, 1.01 / R)) - truth) / 0.01
    assert np.abs(gpu - truth).max() <= table_error + (slope * np.abs(kappa * R - 1)).max() + 1e-5
    cpu = fetch_material_lut(lut, np.repeat(ndl[:, None], 3, axis=1), kappa)
    assert np.abs(gpu - cpu).max() <= 1e-4
    # the preview is the skin, not a single Gaussian: red blurs into the shadow, blue does not
    dark = (ndl < -0.15) & (ndl > -0.3)
    assert (gpu[dark, 0] > 3 * gpu[dark, 2]).all()


def test_same_input_is_byte_identical_and_a_fit_json_model_is_the_builtin(skin):
    out, again, fit = skin
    assert _hashes(out) == _hashes(again)
    m = _manifest(again)["options"]["profile"]
    assert m["spec"] == f"--profile {fit}#skin" and m["path"] == str(fit)
    assert m["sha256"] == hashlib.sha256(fit.read_bytes()).hexdigest()
    deps = (again.parent / "again.d").read_text().split(":", 1)[1].split()
    assert str(fit) in deps  # a build system reruns the bake when the fit changes


def test_single_gaussian_profile_bakes_exactly_as_sigma0(sphere_ply, tmp_path):
    """A model one Gaussian per channel holds (is_single): the generic table and today's bake, byte for byte."""
    from cdrf_bake.core.units import parse_lengths

    text = "2mm,1mm,0.5mm"
    fit = _fit_json(tmp_path, {"g1": Profile.single(parse_lengths(text, "--sigma0"))}, "g1")
    outs = []
    for name, flags in (("profile", ("--profile", str(fit))), ("sigma0", ("--sigma0", text))):
        out = tmp_path / name
        p = run("bake", sphere_ply, "-o", out, "--units", "m", "--material", "jade", "--no-cache", *flags, *SMALL)
        assert p.returncode == 0, p.stderr
        outs.append(out)
    assert _hashes(outs[0]) == _hashes(outs[1])
    m = _manifest(outs[0])
    assert m["stats"]["lut"].get("v_axis", "sigma") == "sigma" and m["options"]["profile"]["lut"] == "generic"


def test_lut_tolerance_and_error_budget_size_the_material_table(sphere_ply, tmp_path):
    """--lut-tolerance: the smallest material table whose measured max error (against the exact model) is
    within it; --error-budget: the search measures the written table against the model."""
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.lut import exact_fn, measure_error

    out = tmp_path / "tol"
    p = run("bake", sphere_ply, "-o", out, "--units", "m", "--profile", "deon-skin", "--quality", "draft",
            "--lut-tolerance", "2e-3", "--precision", "float", "--outputs", "lut", "--no-cache", *SMALL)
    assert p.returncode == 0, p.stderr
    lu = _manifest(out)["stats"]["lut"]
    lut = read_lut(out / "lut.exr")
    again = measure_error(lut.table, exact_fn("curvature", lut.v_max, lut.domain, DEON_SKIN), lut.precision)
    assert lu["tolerance"] == 2e-3 and again["max_error"] <= 2e-3
    assert again["max_error"] == pytest.approx(lu["max_error"], rel=1e-6)
    assert (lut.width, lut.height) != (512, 128)  # sized, not the default
    out = tmp_path / "budget"
    p = run("bake", sphere_ply, "-o", out, "--units", "m", "--profile", "deon-skin", "--quality", "draft",
            "--error-budget", "1e-3", "--no-cache", *SMALL)
    assert p.returncode == 0, p.stderr
    m = _manifest(out)
    assert m["stats"]["search"]["met"] and m["stats"]["lut"]["v_axis"] == "curvature"
    assert m["stats"]["measure"]["cdrf_p99"] <= 1e-3
    # the preview command reads the asset's material table back
    p = run("preview", out, "-o", tmp_path / "p.png", "--size", "96x48")
    assert p.returncode == 0 and (tmp_path / "p.png").is_file(), p.stderr

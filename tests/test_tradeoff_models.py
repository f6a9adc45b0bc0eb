"""The trade-off's ``model`` knob: a material preset's fitted models against its simulated spheres.

Oracles: spheres made from a known closed form (fit.synthetic_reference: the CDRF of a known sigma0,
ring-averaged) and from data linear in theta and curvature (which the interpolation must reproduce
exactly); the fit's own RMS for the preset; the table's texels from its size.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from cdrf_bake.model.cdrf import Profile, reflectance
from cdrf_bake.physics.fit import Reference, synthetic_reference
from cdrf_bake.studies import model_error as ME
from helpers import assert_one_line_error, run

RADII = (0.002, 0.004, 0.008, 0.016)
SIGMA0 = (0.003, 0.0015, 0.0006)


def test_interpolation_is_exact_on_data_linear_in_theta_and_curvature():
    """v(theta, kappa) = (1 - theta / pi)(1 + c kappa): linear between bin centres and between spheres, so the
    reference at any covered point is v itself; points flatter, sharper or concave are not covered."""
    theta = np.linspace(0.01, math.pi - 0.01, 60)
    scale = np.array([0.5, 0.3, 0.2])
    vals = tuple(((1 - theta / math.pi) * (1 + 0.004 / r))[:, None] * scale for r in RADII)
    sph = ME.SphereData.of(Reference(RADII, tuple(theta for _ in RADII), vals, tuple(scale)))
    rng = np.random.default_rng(1)
    t = rng.uniform(0.01, math.pi - 0.01, 4000)
    k = rng.uniform(1 / RADII[-1], 1 / RADII[0], 4000)
    for c in range(3):
        v, _, cov = sph.at(t, k, c)
        assert cov.all()
        np.testing.assert_allclose(v, (1 - t / math.pi) * (1 + 0.004 * k), rtol=0, atol=1e-12)
    _, _, cov = sph.at(np.array([1.0, 1.0, 1.0]), np.array([0.9 / RADII[-1], 1.1 / RADII[0], 1 / RADII[1]]), 0)
    assert cov.tolist() == [False, False, True]
    kap = np.stack([k, k, np.where(np.arange(4000) < 1000, -k, k)], axis=1)  # a quarter concave in blue
    assert ME.scene_error(Profile.single(SIGMA0), sph, t, kap)["covered"] == pytest.approx(0.75)


def test_the_generating_model_has_no_error_and_a_wrong_one_its_closed_form_error():
    ref = synthetic_reference(SIGMA0, RADII, flat=(0.6, 0.4, 0.2))
    sph = ME.SphereData.of(ref)
    right, wrong = Profile.single(SIGMA0), Profile.single(tuple(1.5 * s for s in SIGMA0))
    assert max(ME.sphere_error(right, sph)) < 1e-12  # ring-averaged as the data are
    # at points on the spheres' own curvatures, the data interpolated between bin centres: 2 degree bins of
    # ring averages, linear interpolation errs ~ h^2/8 |f''| (measured 1.1-2.3e-4 RMS)
    rng = np.random.default_rng(2)
    t = np.arccos(rng.uniform(-1, 1, 20_000))
    k = np.repeat(1 / np.asarray(RADII), 5_000)
    kap = np.stack([k] * 3, axis=1)
    ok = ME.scene_error(right, sph, t, kap)
    assert ok["covered"] == 1.0 and max(ok["rms"]) < 4e-4
    bad = ME.scene_error(wrong, sph, t, kap)
    for c in range(3):  # against the closed forms at the points, not the data
        exact = reflectance(t, 1.5 * SIGMA0[c] * k) - reflectance(t, SIGMA0[c] * k)
        assert bad["rms"][c] == pytest.approx(np.sqrt(np.mean(exact**2)), abs=3e-4)
        assert bad["rms"][c] > 0.01


def test_sphere_error_is_the_fits_rms():
    """The fit's RMS of the one Gaussian it fitted to noisy spheres (physics/fit.py's own figures) is what
    sphere_error computes from that sigma0 and the data alone."""
    from cdrf_bake.physics.fit import fit

    ref = synthetic_reference(SIGMA0, RADII, flat=(0.6, 0.4, 0.2), noise=0.01, seed=3)
    res = fit(ref, models=("cdrf",))
    got = ME.sphere_error(Profile.single(res.sigma0_m), ME.SphereData.of(ref))
    np.testing.assert_allclose(got, res.rms, rtol=1e-9)
    assert min(got) > 0.005  # the noise is in it


def test_scene_radii_extend_only_where_the_scene_is_flatter():
    k_flat = np.full(100, 0.5 / RADII[-1])
    assert ME.scene_radii(RADII, k_flat) == (*RADII, 0.032)  # 1/32 mm > kappa: one doubling covers it
    assert ME.scene_radii(RADII, np.full(100, 0.1 / RADII[-1])) == (*RADII, 0.032, 0.064, 0.128)  # at most 3
    assert ME.scene_radii(RADII, np.full(100, 1 / RADII[0])) == RADII


def test_pick_is_the_cheapest_tier_within_ten_percent_of_the_best():
    def row(kind, rms):
        return {"value": kind, "scene_rms": rms}

    assert ME.pick([row("cdrf", 0.08), row("two+albedo", 0.021), row("cdrf+albedo", 0.03),
                    row("two+albedo+transmission", 0.02)]) == "two+albedo"
    assert ME.pick([row("cdrf", 0.0109), row("two+albedo", 0.01)]) == "cdrf"
    assert ME.pick([row("cdrf", 0.2), row("cdrf+albedo", 0.12), row("cdrf+albedo+transmission", 0.09)]) \
        == "cdrf+albedo+transmission"
    assert ME.pick([row("cdrf", float("nan"))]) is None


@pytest.fixture(scope="module")
def sphere_report(tmp_path_factory):
    """The model knob swept on a 10 mm sphere (mm units: curvature 100 / m, inside skin1's radii), the
    reference at 128^2 to keep it small; the report written as the CLI writes it."""
    from cdrf_bake.cli.bake import config
    from cdrf_bake.cli.main import build_parser
    from cdrf_bake.cli.tradeoff import OPTIONS
    from cdrf_bake.pipeline.plan import with_knobs
    from cdrf_bake.pipeline.stages import Stages
    from cdrf_bake.studies.tradeoff import settings, sweep, write_report

    src = tmp_path_factory.mktemp("in") / "sphere.obj"
    trimesh.creation.icosphere(3, radius=10.0).export(src)
    out = tmp_path_factory.mktemp("report")
    args = build_parser().parse_args(["tradeoff", str(src), "-o", str(out), "--units", "mm", "--material", "skin1"])
    todo = [(n, k, v, with_knobs(p, texture_size=128, supersample=1), s)
            for n, k, v, p, s in settings(config(args, OPTIONS), ("model",))]
    models = {"material": "skin1", "photons": 30_000}
    rows = sweep(Stages(src), todo, render_size=32, models=models)
    write_report(out, {"input": str(src), "reference": {}, "render_size": 32, "rows": rows, "models": models})
    return json.loads((out / "tradeoff.json").read_text()), (out / "tradeoff.md").read_text()


def test_every_fitted_model_is_a_row_with_its_cost_and_error(sphere_report):
    from cdrf_bake.model import materials
    from cdrf_bake.physics.fit_profile import BAKEABLE

    rep, md = sphere_report
    rows = {r["value"]: r for r in rep["rows"] if r["knob"] == "model"}
    fitted = materials.get("skin1").fitted
    assert list(rows) == [k for k in BAKEABLE if k in fitted["profiles"]]
    from cdrf_bake.pipeline.options import QUALITY

    w, h = (int(x) for x in QUALITY["final"]["lut_size"].split("x"))  # the reference's LUT: the final preset's
    size = w * h
    for kind, r in rows.items():
        assert r["lut_texels"] == size * (1 if kind == "cdrf" else 3)
        assert r["scene_covered"] == 1.0  # a 10 mm sphere: convex, between 2.6 and 41 mm
        assert r["scene_curved"] > 0.9 and r["scene_rms_curved"] == pytest.approx(r["scene_rms"], rel=0.1)  # < 10.4 mm
        assert (r["thickness_s"] is not None) == kind.endswith("transmission")
        assert r["render_total_rms"] is None  # not compared against the reference's render
        # a sphere mesh's points are the simulated sphere's: their error is the sphere at its radius
        assert r["scene_rms"] < r["sphere_rms"] + 0.02
    assert [rows[k]["shader_fetches"] for k in ("cdrf", "two+albedo", "two+albedo+transmission")] == [3, 3, 4]
    assert rows["cdrf"]["scene_rms"] > 1.5 * rows["two+albedo+transmission"]["scene_rms"]
    assert rep["models"]["pick"] == ME.pick(list(rows.values()))
    assert rep["models"]["radii_m"] == pytest.approx(fitted["radii_m"])  # nothing flatter than 41 mm to add
    assert "## Material models of skin1" in md and f"Pick by measurement: **{rep['models']['pick']}**" in md


def test_the_knob_needs_a_material_preset(tmp_path):
    src = tmp_path / "s.obj"
    trimesh.creation.icosphere(1, radius=10.0).export(src)
    p = run("tradeoff", src, "-o", tmp_path / "r", "--sigma0", "2mm", "--knobs", "model")
    assert_one_line_error(p, 2)
    assert "--knobs model" in p.stderr and "--sigma0" in p.stderr
    p = run("tradeoff", src, "-o", tmp_path / "r", "--profile", "deon-skin", "--knobs", "model")
    assert_one_line_error(p, 2)
    assert "not a material preset" in p.stderr
    p = run("tradeoff", src, "-o", tmp_path / "r", "--material", "skin1", "--knobs", "model", "--photons", "10")
    assert_one_line_error(p, 2)
    assert "--photons" in p.stderr


def test_every_knob_by_default_but_model_without_a_preset():
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.studies.tradeoff import KNOBS, default_knobs

    assert default_knobs(BakeConfig(material="skin1")) == KNOBS
    assert default_knobs(BakeConfig(sigma0="2mm")) == tuple(k for k in KNOBS if k != "model")


def test_a_bakes_model_records_its_own_error(tmp_path):
    """options.profile.fit (cdrf_bake.model.profiles.figures): the preset's or the FIT.json's figures of the model
    baked, none for a published profile."""
    from cdrf_bake.model import materials
    from cdrf_bake.model.profiles import figures

    f = materials.get("skin1").fitted
    got = figures("skin1")
    assert got["model"] == f["best"] and got["rms"] == f["models_rms"][f["best"]]
    assert got["rms_lit"] == f["models_rms_lit"][f["best"]] and got["photons"] == int(f["photons"])
    assert figures("skin1#cdrf")["rms"] == f["models_rms"]["cdrf"]
    assert figures("deon-skin") is None
    doc = {"best": "cdrf", "radii_m": [0.001, 0.002], "reference_info": {"photons": 5000},
           "models": {"cdrf": [{"rms": 0.1 * (c + 1), "rms_lit": 0.2} for c in range(3)]},
           "profiles": {"cdrf": Profile.single(SIGMA0).to_dict()}}
    path = tmp_path / "fit.json"
    path.write_text(json.dumps(doc))
    assert figures(str(path)) == {"model": "cdrf", "rms": [0.1, 0.2, pytest.approx(0.3)], "rms_lit": [0.2] * 3,
                                  "radii_m": [0.001, 0.002], "photons": 5000}
    assert figures(str(path) + "#two_gaussian") is None  # not in it: load() says so, figures has none

"""Quality presets, --error-budget, --outputs, the LUT's sigma clamp and scale merging, end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import surfaces as S
from cdrf_bake.pipeline.budget import clamp_error
from cdrf_bake.pipeline.options import QUALITY, BakeConfig
from cdrf_bake.pipeline.plan import resolve
from oracle import f_line
from helpers import assert_one_line_error, run

SMALL = ("--sigma0", "6mm,3mm,1.5mm", "--target-faces", "1500", "--preview-size", "128x64", "--formats", "glb")


@pytest.fixture(scope="module")
def torus_obj(tmp_path_factory):
    """A 4 cm torus (tube 1.5 cm): H from -17 to +52 1/m, both signs."""
    v, f, *_ = S.torus(ring=0.04, tube=0.015, faces=12_000, jitter=0.2)
    path = tmp_path_factory.mktemp("in") / "torus.obj"
    trimesh.Trimesh(v, f, process=False).export(path)
    return path


def _bake(src, out, *args):
    p = run("bake", src, "-o", out, *SMALL, *args)
    assert p.returncode == 0, p.stderr
    return json.loads((out / "manifest.json").read_text())


def test_quality_presets_set_the_knobs_and_flags_win():
    for name, knobs in QUALITY.items():
        plan = resolve(BakeConfig(quality=name))
        assert (plan.bake.size, plan.bake.supersample, plan.simplify.target_faces, plan.simplify.simplifier,
                plan.lut.width, plan.lut.precision, plan.config.precision) == (
            knobs["texture_size"], knobs["supersample"], knobs["target_faces"], knobs["simplifier"],
            int(knobs["lut_size"].split("x")[0]), knobs["precision"], knobs["precision"])
    plan = resolve(BakeConfig(quality="draft", texture_size=2048, uv="keep"))
    assert plan.bake.size == 2048 and plan.unwrap.resolution == 2048 and plan.simplify.target_faces == 5000
    assert plan.simplify.simplifier == "quality"  # --uv keep needs the UV-keeping simplifier whatever the preset
    default = resolve(BakeConfig())
    assert (default.bake.size, default.lut.width, default.lut.height, default.simplify.target_faces) == (1024, 512, 128, 20000)


def test_toml_takes_the_new_keys_as_numbers_and_lists(tmp_path):
    cfg = tmp_path / "bake.toml"
    cfg.write_text('quality = "draft"\nerror_budget = 5e-3\nlut_clamp = 2.5\noutputs = ["textures", "lut"]\n')
    plan = resolve(BakeConfig().with_overrides(BakeConfig.from_toml(cfg)))
    assert (plan.quality, plan.error_budget, plan.lut_clamp, plan.outputs) == ("draft", 5e-3, ("sigma", 2.5),
                                                                               ("textures", "lut"))
    assert plan.preview is None and plan.bake.size == 512


def test_bad_quality_budget_clamp_and_outputs_are_one_line_errors(torus_obj, tmp_path):
    for flags, needle in ((("--quality", "best"), "--quality"), (("--error-budget", "2"), "--error-budget"),
                          (("--error-budget", "x"), "--error-budget"), (("--lut-clamp", "p10"), "--lut-clamp"),
                          (("--outputs", "meshes"), "--outputs"),
                          (("--error-budget", "1e-2", "--lut-tolerance", "1e-3"), "--lut-tolerance")):
        p = run("bake", torus_obj, "-o", tmp_path / "x", *flags)
        assert_one_line_error(p, 2 if flags[0] != "--quality" else 64)
        assert needle in p.stderr
        assert not (tmp_path / "x").exists()


def test_outputs_run_only_the_stages_they_need(torus_obj, tmp_path):
    m = _bake(torus_obj, tmp_path / "tex", "--outputs", "textures", "--texture-size", "128")
    files = sorted(p.name for p in (tmp_path / "tex").iterdir())
    assert files == ["curvature.exr", "curvature.png", "manifest.json"]
    assert m["stats"]["skipped"] == ["lut", "shaders", "preview"] and "lut" not in m["timings"]
    assert m["stats"]["measure"]["shader"] == "analytic"  # no table baked: the error of the analytic shader
    m = _bake(torus_obj, tmp_path / "lut", "--outputs", "lut,shaders", "--texture-size", "128")
    files = sorted(p.name for p in (tmp_path / "lut").iterdir())
    assert files == ["cdrf.glsl", "cdrf.hlsl", "lut.exr", "manifest.json"]
    assert m["stats"]["skipped"] == ["preview"] and set(m["outputs"]) == {"lut", "glsl", "hlsl"}


def test_lut_sigma_range_is_the_texels_percentile_with_its_clamp_error(torus_obj, tmp_path):
    from cdrf_bake.io.exr import read_exr

    m = _bake(torus_obj, tmp_path / "c", "--lut-clamp", "p90", "--texture-size", "128", "--precision", "float",
              "--scales", "0", "--outputs", "textures,lut")
    chans, _ = read_exr(tmp_path / "c" / "curvature.exr")
    covered = chans["A"] > 0.5
    sigma = 0.006 * np.abs(chans["R"][covered].astype(np.float64))  # one scale, the widest channel decides
    lut = m["stats"]["lut"]
    assert lut["v_max"] == pytest.approx(np.percentile(sigma, 90), rel=1e-6)
    assert lut["clamped_texel_fraction"] == pytest.approx(0.1, abs=2e-3)
    assert lut["sigma_scene_max"] == pytest.approx(sigma.max(), rel=1e-6)
    theta = np.linspace(0, np.pi, 91)
    want = max(abs(f_line(float(t), float(sigma.max())) - f_line(float(t), lut["v_max"])) for t in theta)
    assert lut["clamp_error_max"] == pytest.approx(want, rel=2e-2)
    assert clamp_error(np.array([0.1]), 0.2) == 0.0  # nothing above the clamp costs nothing


def test_a_scale_below_the_mesh_resolution_is_baked_as_the_finest(torus_obj, tmp_path):
    """0.05 mm holds no neighbour on a 1.5 mm-edge mesh: every vertex falls back, so it *is* the finest."""
    args = ("--sigma0", "3mm", "--texture-size", "128", "--outputs", "textures")
    merged = _bake(torus_obj, tmp_path / "m", *args, "--scales", "0.05mm")
    finest = _bake(torus_obj, tmp_path / "f", *args, "--scales", "0")
    assert merged["stats"]["curvature"]["merged_into_finest_m"] == [5e-5]
    assert merged["options"]["scales_m"] == [0.0] == finest["options"]["scales_m"]
    assert (tmp_path / "m" / "curvature.exr").read_bytes() == (tmp_path / "f" / "curvature.exr").read_bytes()
    # the measurement's truth stays the requested scale (identical here), so both measure the same
    assert merged["stats"]["measure"]["cdrf_p99"] == finest["stats"]["measure"]["cdrf_p99"]


def test_error_budget_picks_the_cheapest_rung_within_it_and_says_what_it_measured(torus_obj, tmp_path, monkeypatch):
    m = _bake(torus_obj, tmp_path / "b", "--error-budget", "4e-3", "--no-preview")
    se = m["stats"]["search"]
    assert se["met"] and se["cdrf_p99"] <= 4e-3
    nm = m["stats"]["normal_map_decision"]  # the normal map, decided after the search: with it the
    assert nm["normal_map"] and m["stats"]["measure"]["cdrf_p99"] <= 4e-3  # asset is measured again
    tried = {(c["texture_size"], c["supersample"]): c["cdrf_p99"] for c in se["candidates"]}
    import cdrf_bake.pipeline.budget as Q
    from cdrf_bake.pipeline.budget import TEXTURE_LADDER

    i = TEXTURE_LADDER.index((se["texture_size"], se["supersample"]))
    if i > 0:  # the next cheaper rung was measured and failed
        assert tried[TEXTURE_LADDER[i - 1]] > 4e-3
    assert m["options"]["config"]["texture_size"] == se["texture_size"]
    assert m["options"]["stages"]["lut"]["width"] == int(se["lut_size"].split("x")[0])
    # the same settings given explicitly give the same bytes and the same measured error
    again = _bake(torus_obj, tmp_path / "x", "--no-preview", "--texture-size", str(se["texture_size"]),
                  "--lut-size", se["lut_size"], "--lut-clamp", f"p{se['lut_clamp'][1]:g}",
                  "--outputs", ",".join(m["options"]["outputs"]), *(("--normal-map-size", str(nm["size"]))
                                                                    if nm["normal_map"] else ()))
    assert again["stats"]["measure"]["cdrf_p99"] == m["stats"]["measure"]["cdrf_p99"]
    for role in ("curvature_exr", "lut", "glb"):
        assert again["outputs"][role]["sha256"] == m["outputs"][role]["sha256"], role
    # a budget no texture can meet walks up every rung from the start (1024) and keeps the best, the
    # ladder's last, and warns.  The walk is the same on the ladder without its top rung, which spares
    # the 4096^2 bake (most of this test's time)
    monkeypatch.setattr(Q, "TEXTURE_LADDER", TEXTURE_LADDER[:-1])
    p = run("bake", torus_obj, "-o", tmp_path / "t", *SMALL, "--error-budget", "1e-6", "--no-preview",
            "--outputs", "textures")
    assert p.returncode == 0 and "--error-budget 1e-06 not met" in p.stderr
    t = json.loads((tmp_path / "t" / "manifest.json").read_text())["stats"]["search"]
    assert not t["met"] and t["texture_size"] == TEXTURE_LADDER[-2][0] == 2048
    assert [c["texture_size"] for c in t["candidates"]] == [1024, 2048]


def test_stage_seconds_are_their_own_when_an_upstream_stage_runs_inside(monkeypatch):
    """Asking for the bake first computes the unwrap inside it: the bake's seconds must not include it."""
    import time as _time

    from cdrf_bake.pipeline.stages import Stages

    st = Stages("unused")
    st._get(("a",), lambda: st._get(("b",), lambda: _time.sleep(0.2)) or _time.sleep(0.05))
    assert 0.19 < st.seconds[("b",)] < 0.4 and st.seconds[("a",)] < 0.15

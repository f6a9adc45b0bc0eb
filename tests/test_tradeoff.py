"""`cdrf-bake tradeoff` end to end on a small torus: the report's numbers against independent checks."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import trimesh

import surfaces as S
from cdrf_bake.studies.tradeoff import COLUMNS
from helpers import assert_one_line_error, run


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    v, f, *_ = S.torus(ring=0.04, tube=0.015, faces=8_000, jitter=0.2)
    src = tmp_path_factory.mktemp("in") / "torus.obj"
    trimesh.Trimesh(v, f, process=False).export(src)
    out = tmp_path_factory.mktemp("report") / "r"
    p = run("tradeoff", src, "-o", out, "--sigma0", "20mm", "--target-faces", "1500",
            "--knobs", "texture,lut,shader,ambient", "--render-size", "192", "--json")
    assert p.returncode == 0, p.stderr
    events = [json.loads(line) for line in p.stdout.splitlines()]
    rows = {r["setting"]: r for r in json.loads((out / "tradeoff.json").read_text())["rows"]}
    return out, events, rows


def test_report_files_hold_one_row_per_setting(report):
    out, events, rows = report
    assert events[-1]["event"] == "done" and events[-1]["settings"] == len(rows) == 15
    assert events[-1]["peak_rss_mb"] > 0  # the run's peak memory, as the text output prints it
    assert [e["setting"] for e in events[:-1]] == list(rows)
    with open(out / "tradeoff.csv") as fh:
        table = list(csv.DictReader(fh))
    assert tuple(table[0]) == COLUMNS and [r["setting"] for r in table] == list(rows)
    assert float(table[1]["surface_cdrf_p99"]) == rows["texture_256"]["surface_cdrf_p99"]  # repr round-trips
    md = (out / "tradeoff.md").read_text()
    assert all(f"| {name} |" in md for name in rows) and "Pareto front" in md
    from PIL import Image

    with Image.open(out / "pareto.png") as im:
        assert im.format == "PNG" and im.size[0] > 800


def test_the_ambient_rows_measure_each_way_of_shading_the_environment(report):
    """sigma0 20 mm on a 15 mm tube: sigma ~ 1, where Lambert ambient is far from the CDRF integral."""
    out, _, rows = report
    amb = {m: rows[f"ambient_{m}"] for m in ("lambert", "faceworks", "cdrf_sh1", "cdrf_sh2", "cdrf_sh3", "cdrf_env")}
    assert amb["lambert"]["ambient_rms"] > 0.15 and amb["cdrf_sh2"]["ambient_rms"] < 0.3 * amb["lambert"]["ambient_rms"]
    assert amb["faceworks"]["ambient_rms"] == amb["lambert"]["ambient_rms"]       # no normal map: one normal
    assert amb["cdrf_sh3"]["ambient_rms"] <= amb["cdrf_sh2"]["ambient_rms"] < amb["cdrf_sh1"]["ambient_rms"]
    assert amb["cdrf_env"]["ambient_max"] < 0.011                                  # the chain's stated error
    cost = [amb[m]["ambient_instructions"] for m in ("cdrf_sh1", "cdrf_sh2", "cdrf_sh3")]
    assert 0 < cost[0] < cost[1] < cost[2] and amb["faceworks"]["ambient_instructions"] == \
        3 * amb["lambert"]["ambient_instructions"]
    for m, row in amb.items():  # the reference's bake: its own errors, and no place on the Pareto front
        assert row["surface_cdrf_p99"] == rows["reference"]["surface_cdrf_p99"], m
    assert "ambient_" not in (out / "tradeoff.md").read_text().split("Pareto front")[1]
    assert rows["reference"]["ambient_rms"] is None


def test_reference_is_exactly_zero_against_itself_and_knobs_order_by_error(report):
    _, _, rows = report
    ref = rows["reference"]
    for k in ("render_total_rms", "render_total_p99", "render_total_max", "render_cdrf_p99"):
        assert ref[k] == 0.0, k
    assert ref["render_excluded_fraction"] < 0.05
    # texture size: the surface error against the source falls as the texture grows
    errs = [rows[f"texture_{n}"]["surface_curvature_p99"] for n in (256, 512, 1024)] + [ref["surface_curvature_p99"]]
    assert all(a > b for a, b in zip(errs, errs[1:])), errs
    # the same LUT knob, measured on the surface and on the render: both fall with the table size up to
    # 256x64; at 512x128 the half-float table's own rounding (2^-12 of f <= 1) is what is left, so the
    # last step may only not grow beyond noise
    for prefix in ("surface_lut_p99", "render_cdrf_rms"):
        lut = [rows[f"lut_{s}"][prefix] for s in ("64x16", "128x32", "256x64", "512x128")]
        assert lut[0] > lut[1] > lut[2] and lut[3] < 1.1 * lut[2], (prefix, lut)
    assert rows["lut_512x128"]["surface_lut_p99"] < 2.0 ** -12
    # the render of the same asset differs only where the LUT does: no geometric part
    assert rows["lut_64x16"]["render_geometric_rms"] == 0.0 and rows["analytic"]["render_geometric_rms"] == 0.0


def test_lut_and_analytic_rows_match_their_own_error_bounds(report):
    from cdrf_bake.model.lut import LutOptions, bake_generic

    _, _, rows = report
    for size in ("64x16", "256x64"):
        w, h = map(int, size.split("x"))
        bound = bake_generic(LutOptions(width=w, height=h, sigma_max=rows[f"lut_{size}"]["lut_v_max"],
                                        precision="half"), measure=True).stats["max_error"]
        assert rows[f"lut_{size}"]["surface_lut_p99"] <= bound + 1e-9
    assert rows["analytic"]["surface_lut_p99"] < 2.5e-4  # the texture-free shader's own error
    ref_lut = bake_generic(LutOptions(width=1024, height=256, sigma_max=rows["reference"]["lut_v_max"],
                                      precision="float"), measure=True).stats["max_error"]
    assert rows["analytic"]["render_cdrf_max"] <= ref_lut + 2.5e-4  # against the 1024x256 float reference render
    assert rows["texture_256"]["faces"] == rows["reference"]["faces"]
    assert all(np.isfinite(r["wall_s"]) and r["wall_s"] > 0 for r in rows.values())


def test_bad_knob_is_a_one_line_error(tmp_path):
    p = run("tradeoff", "examples/data/spot.obj", "-o", tmp_path / "r", "--knobs", "texture,colour")
    assert_one_line_error(p, 2)
    assert "colour" in p.stderr


def test_progress_on_a_terminal_only(tmp_path):
    from helpers import run_on_terminal

    text = run_on_terminal("tradeoff", "examples/data/spot.obj", "-o", tmp_path / "r", "--sigma0", "4cm",
                           "--target-faces", "800", "--knobs", "shader", "--render-size", "64")
    assert "tradeoff: 0/2 reference" in text and "tradeoff: 2/2 analytic" in text
    p = run("tradeoff", "examples/data/spot.obj", "-o", tmp_path / "q", "--sigma0", "4cm", "--target-faces", "800",
            "--knobs", "shader", "--render-size", "64")
    assert p.returncode == 0 and p.stderr == "" and "Pareto front" in p.stdout


def test_scale_and_allow_refs_reach_every_setting(tmp_path):
    """tradeoff reads an input as bake does: --scale and --allow-refs are in every setting's plan."""
    from cdrf_bake.cli.bake import config
    from cdrf_bake.cli.main import build_parser
    from cdrf_bake.cli.tradeoff import OPTIONS
    from cdrf_bake.studies.tradeoff import settings

    args = build_parser().parse_args(["tradeoff", "in.obj", "-o", str(tmp_path / "r"), "--scale", "0.5",
                                      "--allow-refs", str(tmp_path)])
    todo = settings(config(args, OPTIONS), ("texture",))
    assert todo and all(plan.load.scale == 0.5 and plan.load.allow_refs == (str(tmp_path.resolve()),)
                        for _, _, _, plan, _ in todo)

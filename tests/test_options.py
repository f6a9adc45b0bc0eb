"""The option table of ``bake`` (cdrf_bake.pipeline.options): each option declared once, and the parsers,
TOML, manifests, presets and the plan all reading it; the plan frozen once resolved (issue 15)."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import pytest
import trimesh

from cdrf_bake.cli.main import build_parser, main
from cdrf_bake.core.errors import InputError
from cdrf_bake.pipeline import options as O
from cdrf_bake.pipeline.plan import resolve

PKG = Path(__file__).resolve().parent.parent / "cdrf_bake"
NOT_OPTIONS = {"help", "input", "output", "config", "depfile", "no_cache", "cache_dir", "lock_timeout", "json", "quiet"}  # run flags, not bake options


def _subparser(name):
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    sub.choices[name].format_help()  # a parser that defers its table's flags adds them now
    return sub.choices[name]


def _flags(parser) -> dict[str, tuple[str, ...]]:
    return {a.dest: tuple(a.option_strings) for a in parser._actions}


def test_every_option_is_declared_once_and_nowhere_else():
    assert len(O.NAMES) == len(set(O.NAMES)) == len(O.OPTIONS)
    source = {p: p.read_text() for p in PKG.rglob("*.py")}
    for o in O.OPTIONS:
        declared = [p for p, text in source.items() if re.search(rf'Option\("{o.name}",', text)]
        assert declared == [PKG / "pipeline" / "options.py"], o.name
        # no parser spells the flag itself: they build it from the table
        for p in (PKG / "cli" / "bake.py", PKG / "cli" / "tradeoff.py"):
            assert f'"{o.flag_name}"' not in source[p], (o.name, p)
        assert o.type in (str, int, bool) and o.stage and o.help
        if o.choices and o.default is not None:
            assert o.default in o.choices, o.name
        if o.range and o.default is not None:
            lo, hi = o.range
            assert (lo is None or o.default >= lo) and (hi is None or o.default <= hi), o.name
    assert [f.name for f in O.BakeConfig.__dataclass_fields__.values()] == list(O.NAMES)
    assert all(getattr(O.BakeConfig(), n) is None for n in O.NAMES)  # None = not given


def test_defaults_are_the_stages_own():
    from cdrf_bake.geometry.bake import BakeOptions
    from cdrf_bake.geometry.simplify import DEFAULT_TARGET_FACES
    from cdrf_bake.geometry.unwrap import UnwrapOptions
    from cdrf_bake.model.lut import LutOptions

    d = O.DEFAULTS
    assert d["texture_size"] == BakeOptions().size == UnwrapOptions().resolution
    assert d["target_faces"] == DEFAULT_TARGET_FACES
    assert d["lut_size"] == f"{LutOptions().width}x{LutOptions().height}" and d["precision"] == LutOptions().precision
    assert O.QUALITY["balanced"] == {o.name: o.default for o in O.OPTIONS if o.quality}
    plan = resolve(O.BakeConfig())
    assert (plan.bake.size, plan.unwrap.resolution, plan.simplify.target_faces) == (
        d["texture_size"], d["texture_size"], d["target_faces"])


def test_the_bake_and_tradeoff_parsers_are_the_table():
    bake = _flags(_subparser("bake"))
    assert set(bake) - NOT_OPTIONS == set(O.NAMES)
    for o in O.OPTIONS:
        assert bake[o.name] == tuple(o.flag.get("flags", (o.flag_name,))), o.name
    tradeoff = _flags(_subparser("tradeoff"))
    from cdrf_bake.cli.tradeoff import OPTIONS as SCENE

    assert set(tradeoff) - NOT_OPTIONS - {"knobs", "render_size", "photons"} == set(SCENE) <= set(O.NAMES)
    args = build_parser().parse_args(["bake", "in.obj", "-o", "out"])
    assert all(getattr(args, n) is None for n in O.NAMES)  # a flag not given leaves the TOML's or the default


def test_toml_keys_are_the_table(tmp_path):
    sample = {str: "x", int: 3, bool: True}
    data = {o.name: sample[o.type] for o in O.OPTIONS}
    assert O.from_mapping(data, "here") == data
    for o in O.OPTIONS:
        wrong = {str: {"a": 1}, int: "3", bool: "yes"}[o.type]
        with pytest.raises(InputError, match=f"here: {o.name} must be"):
            O.from_mapping({o.name: wrong}, "here")


# option -> (flag text, TOML value): each resolves to the same plan either way
SAME = {"sigma0": ("3mm", '"3mm"'), "units": ("cm", '"cm"'), "quality": ("draft", '"draft"'),
        "error_budget": ("0.005", "0.005"), "lut_clamp": ("2.5", "2.5"), "outputs": ("textures,lut", '["textures", "lut"]'),
        "simplifier": ("quality", '"quality"'), "target_faces": ("1500", "1500"), "scales": ("0,2mm", '["0", "2mm"]'),
        "uv": ("keep", '"keep"'), "chart_padding": ("2", "2"), "texels_per_unit": ("200", "200"),
        "texture_size": ("512", "512"), "supersample": ("2", "2"), "padding": ("3", '"3"'),
        "transfer": ("closest", '"closest"'), "normals": ("fitted", '"fitted"'), "crease_angle": ("30", "30"), "cage": ("2mm", '"2mm"'), "precision": ("float", '"float"'),
        "lut_size": ("256x64", '"256x64"'), "lut_tolerance": ("0.004", "4e-3"),
        "domain": ("circle", '"circle"'), "formats": ("glb,usdc", '["glb", "usdc"]'),
        "preview_size": ("512x256", '"512x256"'), "light_dir": ("1,1,1", '"1,1,1"'), "view_dir": ("0,0,-1", '"0,0,-1"'),
        "material": ("jade", '"jade"'), "scale": ("0.01", "1e-2"), "allow_refs": ("/tmp", '["/tmp"]'),
        "lut": ("{tmp}/project.exr", '"project.exr"'), "thickness": ("cone", '"cone"'),
        "normal_map_size": ("256", "256"), "env": ("sky", '"sky"'), "env_intensity": ("2", "2"),
        "env_rotate": ("-45", "-45"), "env_bands": ("3", "3"), "profile": ("deon-skin", '"deon-skin"'),
        "burley": ("1mm,0.5mm,0.3mm", '["1mm", "0.5mm", "0.3mm"]')}  # a TOML path is relative to the file


@pytest.mark.parametrize("name", sorted(O.NAMES))
def test_a_toml_value_and_its_flag_resolve_to_the_same_plan(name, tmp_path):
    from cdrf_bake.cli.bake import config

    o = O.BY_NAME[name]
    if o.type is bool:
        flag, toml = (list(o.flag.get("flags", (o.flag_name,))), "false" if o.flag.get("const") is False else "true")
    else:
        text, toml = SAME[name]
        flag = [o.flag_name, text.format(tmp=tmp_path)]
    if name == "lut":
        from cdrf_bake.io.lutfile import write_lut
        from cdrf_bake.model.lut import LutOptions, bake_generic

        write_lut(tmp_path / "project.exr", bake_generic(LutOptions(width=16, height=8), measure=False))
    cfg = tmp_path / "bake.toml"
    cfg.write_text(f"{name} = {toml}\n")
    by_flag = config(build_parser().parse_args(["bake", "in.obj", "-o", "out", *flag]), O.NAMES)
    by_toml = config(build_parser().parse_args(["bake", "in.obj", "-o", "out", "--config", str(cfg)]), O.NAMES)
    if name == "lut":  # the file's relative path is the flag's absolute one
        assert by_toml.lut == str(tmp_path / "project.exr")
    assert by_flag == by_toml and getattr(by_flag, name) is not None
    if name == "burley":  # --burley's model is cdrf_bake.model.burley's (merged separately)
        pytest.importorskip("cdrf_bake.model.burley")
    assert resolve(by_flag) == resolve(by_toml)


def test_a_quality_preset_sets_only_the_options_marked_q():
    from cdrf_bake.pipeline.budget import PRESETS

    marked = {o.name for o in O.OPTIONS if o.quality}
    for name, changes in PRESETS.items():
        assert set(changes) <= marked, name
        assert set(O.QUALITY[name]) == marked
    for o in O.OPTIONS:
        assert o.help.startswith("(q)") == o.quality, o.name


@pytest.mark.parametrize("key, want", [("texture_sise", "texture_size"), ("texture-size", "texture_size"),
                                       ("lut-clamp", "lut_clamp"), ("presicion", "precision")])
def test_an_unknown_toml_key_says_did_you_mean(key, want, tmp_path):
    cfg = tmp_path / "bake.toml"
    cfg.write_text(f"{key} = 1\n")
    with pytest.raises(InputError, match=f"did you mean '{want}'") as e:
        O.BakeConfig.from_toml(cfg)
    assert e.value.code == "E105" and str(cfg) in str(e.value)


def test_an_unknown_manifest_key_says_did_you_mean(tmp_path):
    from cdrf_bake.pipeline.batch import load_manifest

    (tmp_path / "a.obj").write_text("v 0 0 0\n")
    m = tmp_path / "batch.toml"
    m.write_text('[defaults]\ntexture-size = 64\n\n[[asset]]\ninput = "a.obj"\n')
    with pytest.raises(InputError, match=r"\[defaults\]: unknown key 'texture-size' \(did you mean 'texture_size'\?\)"):
        load_manifest(m)
    m.write_text('[[asset]]\ninput = "a.obj"\nmaterail = "jade"\n')
    with pytest.raises(InputError, match=r"asset 1 \(input a.obj\): unknown key 'materail' \(did you mean 'material'\?\)"):
        load_manifest(m)


@pytest.mark.parametrize("flag, value, bound", [("--sigma0", "-1", ">= 0"), ("--sigma0", "2mm,-1mm,1mm", ">= 0"),
                                                ("--scales", "0,-2mm", ">= 0"), ("--cage", "-1", "> 0")])
def test_a_negative_length_says_it_must_be_non_negative(flag, value, bound, capsys):
    """Not that it needs a unit ("e.g. -1mm"), which would then be refused as negative."""
    code = main(["bake", "missing.obj", "-o", "out", flag, value])
    err = capsys.readouterr().err
    assert code == 2 and f"{flag} must be {bound} (got {value!r})" in err and "needs a unit" not in err, err


def _ball(tmp_path) -> Path:
    s = trimesh.creation.icosphere(3)
    trimesh.Trimesh(s.vertices * 0.05, s.faces).export(tmp_path / "ball.obj")
    return tmp_path / "ball.obj"


def test_the_plan_is_frozen_and_the_manifest_records_what_the_stages_learned(tmp_path, monkeypatch):
    import cdrf_bake.pipeline.budget as Q
    from cdrf_bake.pipeline.run import run_bake

    ball = _ball(tmp_path)
    # a scale no ball resolves (merged into the finest) and a budget search over a two-rung ladder
    monkeypatch.setattr(Q, "TEXTURE_LADDER", ((64, 1), (128, 1)))
    plan = resolve(O.BakeConfig(target_faces=300, sigma0="4mm", scales="0.01mm", error_budget="1e-9",
                                texture_size=64, preview=False, outputs="textures,lut"))
    before = copy.deepcopy(plan)
    m = run_bake(ball, tmp_path / "out", plan)
    assert plan == before and plan.scales_m == (1e-5,) and plan.config.texture_size == 64 and plan.lut_clamp is None
    se, curv = m["stats"]["search"], m["stats"]["curvature"]
    assert curv["merged_into_finest_m"] == [1e-5] and curv["baked_scales_m"] == [0.0]
    assert m["options"]["scales_m"] == [0.0] and m["options"]["requested_channel_scale"] == [0, 0, 0]
    assert m["options"]["config"]["texture_size"] == se["texture_size"] == m["stats"]["bake"]["size"] == 128
    assert m["options"]["lut_clamp"] == se["lut_clamp"]
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["options"] == m["options"]

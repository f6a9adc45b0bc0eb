"""The normal map in ``cdrf-bake bake`` (--outputs ...,normal) against an analytic ellipsoid.

A 20k-face ellipsoid (semi-axes 10, 7, 5 mm) simplified to 300 faces: the low poly's interpolated
vertex normals are off the ellipsoid's normal at the ray's hit by a few degrees (p99 3.6 measured),
the asset's normal map decoded in its MikkTSpace frame by a ninth of that (p99 0.39).  The analytic
normal at the hit is the oracle: the ray from the surface point along the interpolated normal, as
the bake casts it, meets the ellipsoid sum (x_i / a_i)^2 = 1 at a closed-form t, where the normal
is x / a^2.  Then the file: 16-bit RGB, the stage's image exactly, listed with its role, the same
bytes on a rebake, off unless asked; and the glTF asset: TANGENT and normalTexture, glTF-Validator
clean, read back by cdrf_bake.io.gltf_read to the same mapped normal.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import surfaces
from helpers import decode_png16, run, validated

AXES = np.array([1.0, 0.7, 0.5]) * 0.01
BAKE = ("--target-faces", "300", "--texture-size", "128", "--no-preview", "--units", "m")
SAMPLES, SEED = 20_000, 0


@pytest.fixture(scope="module")
def ellipsoid_obj(tmp_path_factory):
    v, f = surfaces.ellipsoid(tuple(AXES), faces=20_000)[:2]
    p = tmp_path_factory.mktemp("ellipsoid") / "ellipsoid.obj"
    trimesh.Trimesh(v, f, process=False).export(p)
    return p


@pytest.fixture(scope="module")
def normal_bake(ellipsoid_obj, tmp_path_factory):
    out = tmp_path_factory.mktemp("normal")
    p = run("bake", ellipsoid_obj, "-o", out, *BAKE, "--outputs", "assets,normal", "--formats", "glb,gltf,usda,usdz")
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def stages(ellipsoid_obj):
    """(plan, Stages) of the same bake in this process: the asset's geometry and the stage's map."""
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve
    from cdrf_bake.pipeline.stages import Stages

    plan = resolve(BakeConfig().with_overrides({"target_faces": 300, "texture_size": 128, "units": "m",
                                                "preview": False, "outputs": "textures,normal"}))
    return plan, Stages(ellipsoid_obj)


def _hit_normals(pts, n):
    """Unit normal of the ellipsoid where the ray pts + t n (t >= 0 the far root) meets it."""
    q, d = pts / AXES, n / AXES
    a, b, c = (d * d).sum(1), 2 * (q * d).sum(1), (q * q).sum(1) - 1
    t = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    g = (pts + t[:, None] * n) / AXES ** 2
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def _angles_deg(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(1), -1.0, 1.0)))


def test_the_png_is_the_stage_map_in_16_bits_and_listed(normal_bake, stages):
    plan, st = stages
    img, text = decode_png16((normal_bake / "normal.png").read_bytes())
    nm = st.normal_map(plan)
    assert img.shape == (128, 128, 3)
    assert np.array_equal(img, np.rint(nm.image.astype(np.float64) * 65535))
    assert text["cdrf:color_space"] == "linear data" and "MikkTSpace" in text["cdrf:decode"]
    manifest = json.loads((normal_bake / "manifest.json").read_text())
    assert manifest["outputs"]["normal_png"]["file"] == "normal.png"
    assert manifest["use"]["normal_map"] == "normal.png"
    s = manifest["stats"]["normal_map"]
    assert s["png_bits"] == 16 and s["size"] == 128 and s["covered_texels"] == nm.stats.covered_texels > 3000


def _mapped_errors(pos, nrm, uv, f, corner_tangents, rgb):
    """(angle of the mapped normal, angle of the interpolated normal) to the ellipsoid's at the ray's hit,
    degrees, at SAMPLES random points of the faces ``f``; rgb: the map (H, W, 3) in [0, 1]."""
    from cdrf_bake.analysis.measure import fetch_texture
    from cdrf_bake.geometry.normalmap import Frames, decode

    rng = np.random.default_rng(SEED)
    face, bary = rng.integers(0, len(f), SAMPLES), rng.dirichlet([1, 1, 1], SAMPLES)
    pts = np.einsum("nk,nkd->nd", bary, pos[f[face]])
    at = np.einsum("nk,nkd->nd", bary, uv[f[face]])
    interp = np.einsum("nk,nkd->nd", bary, nrm[f[face]])
    interp /= np.linalg.norm(interp, axis=1, keepdims=True)
    truth = _hit_normals(pts, interp)
    mapped = decode(Frames(uv[f], nrm[f], corner_tangents), face, at[:, 0], at[:, 1], fetch_texture(rgb, at))
    return _angles_deg(mapped, truth), _angles_deg(interp, truth)


def test_the_mapped_normal_is_the_ellipsoids(normal_bake, stages):
    """The PNG decoded in the asset's frame (the split vertices' normals, UVs and MikkTSpace tangents)
    at 20k random surface points: within 0.75 degree of the analytic normal at p99, where the
    interpolated vertex normals are over 2.5 degrees off (measured 0.39 and 3.6)."""
    plan, st = stages
    geo = st.bake(plan)[1]
    f = np.asarray(geo["faces"], np.int64)
    pos, uv, nrm = (np.asarray(geo[k], np.float64) for k in ("positions", "uv", "normals"))
    rgb = decode_png16((normal_bake / "normal.png").read_bytes())[0] / 65535.0
    err_map, err_today = _mapped_errors(pos, nrm, uv, f, st.normal_map(plan).tangents, rgb)
    assert np.percentile(err_map, 99) < 0.75
    assert np.percentile(err_today, 99) > 2.5
    assert np.median(err_map) < 0.1 * np.median(err_today)


@pytest.mark.parametrize("name", ["ellipsoid.glb", "ellipsoid.gltf"])
def test_the_asset_read_back_shades_with_the_map(normal_bake, name):
    """load_asset's TANGENT, NORMAL, UVs and normalTexture give the ellipsoid's normal as the stage's did:
    the asset carries the frame the map was baked in (per-vertex tangents after the split)."""
    from cdrf_bake.io.gltf_read import load_asset

    asset = load_asset(normal_bake / name)[0]
    f = np.asarray(asset.faces, np.int64)
    assert asset.tangents.shape == (len(asset.positions), 4) and set(np.unique(asset.tangents[:, 3])) <= {-1.0, 1.0}
    err_map, err_today = _mapped_errors(asset.positions, asset.normals, asset.uv, f, asset.tangents[f],
                                        asset.normal_map)
    assert np.percentile(err_map, 99) < 0.75 and np.percentile(err_today, 99) > 2.5


def test_the_gltf_has_tangents_and_a_normal_texture_and_validates(normal_bake):
    doc = json.loads((normal_bake / "ellipsoid.gltf").read_text())
    prim, material = doc["meshes"][0]["primitives"][0], doc["materials"][0]
    assert list(prim["attributes"])[:3] == ["POSITION", "NORMAL", "TANGENT"]
    tangent = doc["accessors"][prim["attributes"]["TANGENT"]]
    assert (tangent["type"], tangent["componentType"]) == ("VEC4", 5126)
    assert material["normalTexture"] == {"index": 1, "texCoord": 0}  # the curvature's UV set; curvature stays 0
    assert doc["textures"][material["extras"]["cdrf"]["curvature_texture"]]["name"] == "curvature"
    for name in ("ellipsoid.glb", "ellipsoid.gltf"):
        report = validated(normal_bake / name)
        assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"]


def test_a_file_missing_half_of_the_map_reads_without_it_and_a_wrong_uv_set_is_an_error(normal_bake, tmp_path):
    import shutil

    from cdrf_bake.core.errors import InputError
    from cdrf_bake.io.gltf_read import load_asset

    shutil.copy(normal_bake / "ellipsoid.bin", tmp_path / "ellipsoid.bin")
    doc = json.loads((normal_bake / "ellipsoid.gltf").read_text())
    del doc["meshes"][0]["primitives"][0]["attributes"]["TANGENT"]  # a tool dropped it
    (tmp_path / "a.gltf").write_text(json.dumps(doc))
    asset = load_asset(tmp_path / "a.gltf")[0]
    assert asset.tangents is None and asset.normal_map is None
    doc = json.loads((normal_bake / "ellipsoid.gltf").read_text())
    doc["materials"][0]["normalTexture"]["texCoord"] = 1
    (tmp_path / "b.gltf").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="normalTexture reads TEXCOORD_1"):
        load_asset(tmp_path / "b.gltf")


def test_the_measurement_shades_with_the_map(normal_bake, stages):
    """The manifest's geometric part is the mapped asset's: on the ellipsoid 0.0017 with the map against
    0.034 with the interpolated normals (measured; the same 50k points and lights), asserted 8x apart."""
    from dataclasses import replace

    plan, st = stages
    measured = json.loads((normal_bake / "manifest.json").read_text())["stats"]["measure"]
    assert measured["normal_map"] is True
    without = st.error(replace(plan, outputs=("assets",)), "lut")
    assert "normal_map" not in without and without["geometric_p99"] > 0.02
    assert measured["geometric_p99"] < without["geometric_p99"] / 8
    assert measured["geometric_p99"] == pytest.approx(st.error(plan, "lut")["geometric_p99"], rel=1e-9)


def test_the_preview_shades_with_the_map(normal_bake):
    """The preview's fragment normal with the map against the ellipsoid's at the ray's hit from each pixel's
    surface point along its interpolated normal (the render of the same asset without its map, same
    pixels): p99 under 0.75 degree, where the interpolated normals are over 2.5 degrees off."""
    from dataclasses import replace

    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import PreviewOptions, render_asset

    asset, image, lut = load_asset(normal_bake / "ellipsoid.glb")
    opts = PreviewOptions(size=(256, 256)).validate()
    mapped = render_asset(asset, image, lut, opts)
    vertex = render_asset(replace(asset, tangents=None, normal_map=None), image, lut, opts)
    m = mapped.mask[:, :mapped.normal.shape[1]]
    assert np.array_equal(m, vertex.mask[:, :vertex.normal.shape[1]]) and m.sum() > 5000
    interp = vertex.normal[m].astype(np.float64)
    truth = _hit_normals(vertex.position[m], interp)
    errors = {name: np.percentile(_angles_deg(n, truth), 99)
              for name, n in (("map", mapped.normal[m].astype(np.float64)), ("vertex", interp))}
    assert errors["map"] < 0.75 and errors["vertex"] > 2.5, errors


def test_the_usd_feeds_the_map_to_the_normal_input(normal_bake):
    """UsdPreviewSurface normal <- UsdUVTexture normal.png (raw, scale 2, bias -1), the tangents as
    primvars:tangents equal to the glTF's TANGENT; usdchecker clean, the PNG packed in the usdz."""
    import zipfile

    from pxr import Usd, UsdGeom, UsdShade

    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.io.validate import check_usd

    stage = Usd.Stage.Open(str(normal_bake / "ellipsoid.usda"))
    surface = UsdShade.Shader(stage.GetPrimAtPath("/ellipsoid/Looks/cdrf/PreviewSurface"))
    source = surface.GetInput("normal").GetConnectedSources()[0][0]
    node = UsdShade.Shader(source.source.GetPrim())
    assert node.GetIdAttr().Get() == "UsdUVTexture" and source.sourceName == "rgb"
    assert node.GetInput("file").Get().path == "./normal.png" and node.GetInput("sourceColorSpace").Get() == "raw"
    assert tuple(node.GetInput("scale").Get()) == (2, 2, 2, 1) and tuple(node.GetInput("bias").Get()) == (-1, -1, -1, 0)
    mesh = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/ellipsoid/mesh"))
    tangents = np.asarray(mesh.GetPrimvar("tangents").Get())
    assert np.allclose(tangents, load_asset(normal_bake / "ellipsoid.glb")[0].tangents, rtol=0, atol=1e-6)
    assert check_usd(normal_bake / "ellipsoid.usda") == [] and check_usd(normal_bake / "ellipsoid.usdz") == []
    assert "normal.png" in zipfile.ZipFile(normal_bake / "ellipsoid.usdz").namelist()


def test_a_rebake_writes_the_same_bytes(ellipsoid_obj, normal_bake, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # computed again, not read from the cache
    p = run("bake", ellipsoid_obj, "-o", tmp_path / "again", *BAKE, "--outputs", "normal")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "again" / "normal.png").read_bytes() == (normal_bake / "normal.png").read_bytes()
    manifest = json.loads((tmp_path / "again" / "manifest.json").read_text())
    assert set(manifest["outputs"]) == {"normal_png"}


def test_outputs_given_decide_and_otherwise_the_measurement_does():
    from cdrf_bake.pipeline.budget import NORMAL_MAP_P99
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve, stages_run

    given = resolve(BakeConfig().with_overrides({"outputs": "assets,lut"}))
    assert "normal_map" not in stages_run(given) and given.normal_map_bound is None
    assert "normal_map" in stages_run(resolve(BakeConfig().with_overrides({"outputs": "assets,normal"})))
    for q, bound in NORMAL_MAP_P99.items():
        assert resolve(BakeConfig().with_overrides({"quality": q})).normal_map_bound == bound
    assert resolve(BakeConfig().with_overrides({"error_budget": "3e-3"})).normal_map_bound == 3e-3


def test_the_rule_adds_the_smallest_map_within_the_bound_and_only_one_that_helps():
    from cdrf_bake.pipeline.budget import decide_normal_map

    tried = []

    def with_map(errors):
        def f(n):
            tried.append(n)
            return errors[n]
        return f

    assert not decide_normal_map(0.01, 0.009, (512, 1024), with_map({}))["normal_map"] and tried == []
    d = decide_normal_map(0.01, 0.1, (512, 1024, 2048), with_map({512: 0.02, 1024: 0.008, 2048: 0.001}))
    assert (d["normal_map"], d["size"], d["geometric_p99"], tried) == (True, 1024, 0.008, [512, 1024])
    d = decide_normal_map(0.001, 0.1, (512, 1024), with_map({512: 0.02, 1024: 0.03}))  # none within: the best
    assert (d["normal_map"], d["size"], d["geometric_p99"]) == (True, 512, 0.02)
    d = decide_normal_map(0.01, 0.05, (1024,), with_map({1024: 0.06}))  # the map shades worse: left out
    assert (d["normal_map"], d["size"], d["geometric_p99"]) == (False, None, 0.05)


def test_a_default_bake_adds_the_map_where_the_low_poly_needs_it(ellipsoid_obj, normal_bake, tmp_path):
    """--outputs not given: the 300-face ellipsoid's own normals shade at geometric p99 0.034, over the
    balanced bound: the bake adds the map, the same bytes as asked for; the same ellipsoid not
    simplified (its normals are the source's) gets none."""
    p = run("bake", ellipsoid_obj, "-o", tmp_path / "auto", *BAKE, "--formats", "glb")
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "auto" / "manifest.json").read_text())
    d = m["stats"]["normal_map_decision"]
    assert d["bound"] == 0.01 and d["geometric_p99_without"] > 0.02 and d["normal_map"] and d["size"] == 128
    assert d["geometric_p99"] < d["geometric_p99_without"] / 10
    assert m["stats"]["measure"]["geometric_p99"] == d["geometric_p99"]  # the asset is measured with it
    for name in ("normal.png", "ellipsoid.glb"):  # as asked for with --outputs ...,normal
        assert (tmp_path / "auto" / name).read_bytes() == (normal_bake / name).read_bytes(), name
    assert m["options"]["outputs"][-1] == "normal" and m["use"]["normal_map"] == "normal.png"
    assert f"normal map     128^2: geometric p99 {d['geometric_p99_without']:.2g} -> " in p.stdout

    p = run("bake", ellipsoid_obj, "-o", tmp_path / "full", *BAKE, "--target-faces", "30000", "--outputs", "textures")
    p2 = run("bake", ellipsoid_obj, "-o", tmp_path / "full2", *BAKE, "--target-faces", "30000", "--formats", "glb")
    assert p.returncode == 0 and p2.returncode == 0, p.stderr + p2.stderr
    assert "normal_map_decision" not in json.loads((tmp_path / "full" / "manifest.json").read_text())["stats"]
    d = json.loads((tmp_path / "full2" / "manifest.json").read_text())["stats"]["normal_map_decision"]
    assert not d["normal_map"] and d["geometric_p99_without"] < 1e-3 and d["candidates"] == []
    assert not (tmp_path / "full2" / "normal.png").exists()
    assert "normal map     none: geometric p99 " in p2.stdout


def test_the_error_budget_sizes_the_map(ellipsoid_obj, tmp_path):
    """--error-budget E: the map where the geometric p99 is over E, at the smallest ladder size within it."""
    p = run("bake", ellipsoid_obj, "-o", tmp_path / "b", *BAKE, "--formats", "glb", "--error-budget", "5e-3")
    assert p.returncode == 0, p.stderr
    d = json.loads((tmp_path / "b" / "manifest.json").read_text())["stats"]["normal_map_decision"]
    assert d["bound"] == 5e-3 and d["normal_map"] and d["geometric_p99"] <= 5e-3
    assert d["size"] == d["candidates"][-1]["size"] and all(c["geometric_p99"] > 5e-3 for c in d["candidates"][:-1])
    assert decode_png16((tmp_path / "b" / "normal.png").read_bytes())[0].shape[:2] == (d["size"],) * 2


def test_tradeoff_reports_the_maps_cost_and_effect(ellipsoid_obj, tmp_path):
    """The normal knob's rows (at the reference's 2048^2, 1024^2, 512^2): bake seconds (added to wall) and
    PNG bytes growing with the size, and the geometric error the mapped asset's: on the ellipsoid over
    5x below the reference's (the same low poly without it)."""
    out = tmp_path / "r"
    p = run("tradeoff", ellipsoid_obj, "-o", out, "--target-faces", "300", "--units", "m",
            "--knobs", "normal", "--render-size", "96")
    assert p.returncode == 0, p.stderr
    rows = {r["setting"]: r for r in json.loads((out / "tradeoff.json").read_text())["rows"]}
    assert set(rows) == {"reference", "normal_on", "normal_512", "normal_1024"}
    ref, on = rows["reference"], rows["normal_on"]
    assert rows["normal_512"]["normal_map_bytes"] < rows["normal_1024"]["normal_map_bytes"] < on["normal_map_bytes"]
    assert rows["normal_512"]["surface_geometric_p99"] < ref["surface_geometric_p99"] / 5
    assert ref["normal_map_s"] is None and on["normal_map_s"] > 0 and on["wall_s"] >= ref["wall_s"]
    assert on["normal_map_bytes"] > 100_000  # 16-bit RGB at the reference's texture size, mostly charts
    assert on["surface_geometric_p99"] < ref["surface_geometric_p99"] / 5
    assert on["render_geometric_rms"] > 0  # its render differs from the reference's, by the normals


def test_a_scene_graphs_tangents_follow_its_nodes(tmp_path):
    """The rig of tests/test_scene_graph.py (a rotated, a mirrored and a two-part node under a scaled
    root): each part is written in its node's local frame, tangents included (T by the inverse of the
    node's linear part, w flipped under the mirror), and read back in the world.  Oracle: MikkTSpace
    of the read-back world mesh itself, corner by corner: within 0.01 degree, the same sign."""
    from cdrf_bake.geometry.tangents import mikktspace
    from cdrf_bake.io.gltf_read import load_asset
    from scene_rig import BOX, FAST, NODES, PAIR, SPHERE, glb

    (tmp_path / "rig.glb").write_bytes(glb(NODES, [[SPHERE], [BOX], PAIR], [0, 4]))
    p = run("bake", tmp_path / "rig.glb", "-o", tmp_path / "out", *FAST, "--simplifier", "none",
            "--outputs", "assets,normal", "--formats", "glb")
    assert p.returncode == 0, p.stderr
    asset = load_asset(tmp_path / "out" / "rig.glb")[0]
    f = np.asarray(asset.faces, np.int64)
    want = mikktspace(asset.positions, f, asset.normals[f], asset.uv[f])
    got = asset.tangents[f]
    assert np.array_equal(got[..., 3], want[..., 3]) and (got[..., 3] < 0).any() and (got[..., 3] > 0).any()
    cos = (got[..., :3] * want[..., :3]).sum(-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.01


def test_the_map_size_is_its_own(stages):
    """--normal-map-size bakes the map at that size on the same atlas; the curvature texture keeps its."""
    from dataclasses import replace

    plan, st = stages
    small = replace(plan, normal_map_size=64)
    nm = st.normal_map(small)
    assert nm.image.shape == (64, 64, 3) and st.bake(small)[0].image.shape[:2] == (128, 128)
    without = st.error(replace(plan, outputs=("assets",)), "lut")["geometric_p99"]
    assert st.error(small, "lut")["geometric_p99"] < without / 4

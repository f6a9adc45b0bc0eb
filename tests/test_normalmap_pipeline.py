"""The normal map in ``cdrf-bake bake`` (--outputs ...,normal) against an analytic ellipsoid.

A 20k-face ellipsoid (semi-axes 10, 7, 5 mm) simplified to 300 faces: the low poly's interpolated
vertex normals are off the ellipsoid's normal at the ray's hit by a few degrees (p99 3.6 measured),
the asset's normal map decoded in its MikkTSpace frame by a tenth of that (p99 0.49).  The analytic
normal at the hit is the oracle: the ray from the surface point along the interpolated normal, as
the bake casts it, meets the ellipsoid sum (x_i / a_i)^2 = 1 at a closed-form t, where the normal
is x / a^2.  Then the file: 16-bit RGB, the stage's image exactly, listed with its role, the same
bytes on a rebake, off unless asked.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import surfaces
from helpers import decode_png16, run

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
    p = run("bake", ellipsoid_obj, "-o", out, *BAKE, "--outputs", "textures,normal")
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


def test_the_mapped_normal_is_the_ellipsoids(normal_bake, stages):
    """The PNG decoded in the asset's frame (the split vertices' normals, UVs and MikkTSpace tangents)
    at 20k random surface points: within 0.75 degree of the analytic normal at p99, where the
    interpolated vertex normals are over 2.5 degrees off (measured 0.49 and 3.6)."""
    from cdrf_bake.analysis.measure import fetch_texture
    from cdrf_bake.geometry.normalmap import Frames, decode

    plan, st = stages
    geo = st.bake(plan)[1]
    f = np.asarray(geo["faces"], np.int64)
    pos, uv, nrm = (np.asarray(geo[k], np.float64) for k in ("positions", "uv", "normals"))
    rng = np.random.default_rng(SEED)
    face, bary = rng.integers(0, len(f), SAMPLES), rng.dirichlet([1, 1, 1], SAMPLES)
    pts = np.einsum("nk,nkd->nd", bary, pos[f[face]])
    at = np.einsum("nk,nkd->nd", bary, uv[f[face]])
    interp = np.einsum("nk,nkd->nd", bary, nrm[f[face]])
    interp /= np.linalg.norm(interp, axis=1, keepdims=True)
    truth = _hit_normals(pts, interp)
    rgb = decode_png16((normal_bake / "normal.png").read_bytes())[0] / 65535.0
    mapped = decode(Frames(uv[f], nrm[f], st.normal_map(plan).tangents), face, at[:, 0], at[:, 1],
                    fetch_texture(rgb, at))
    err_map, err_today = _angles_deg(mapped, truth), _angles_deg(interp, truth)
    assert np.percentile(err_map, 99) < 0.75
    assert np.percentile(err_today, 99) > 2.5
    assert np.median(err_map) < 0.1 * np.median(err_today)


def test_a_rebake_writes_the_same_bytes(ellipsoid_obj, normal_bake, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # computed again, not read from the cache
    p = run("bake", ellipsoid_obj, "-o", tmp_path / "again", *BAKE, "--outputs", "normal")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "again" / "normal.png").read_bytes() == (normal_bake / "normal.png").read_bytes()
    manifest = json.loads((tmp_path / "again" / "manifest.json").read_text())
    assert set(manifest["outputs"]) == {"normal_png"}


def test_off_unless_asked():
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve, stages_run

    assert "normal_map" not in stages_run(resolve(BakeConfig()))
    assert "normal_map" in stages_run(resolve(BakeConfig().with_overrides({"outputs": "assets,normal"})))

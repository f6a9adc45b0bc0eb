"""Stages.ahead: the simplify and the unwrap computed in a background thread beside the curvature
give the same results as computed in turn, once each, raise their own errors where they are read,
and leave the run's "cached" bookkeeping as it was."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

import surfaces as S
from helpers import run


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    v, f = S.sphere(r=0.05, faces=3000)[:2]
    src = tmp_path_factory.mktemp("in") / "sphere.obj"
    trimesh.Trimesh(v, f, process=False).export(src)
    return src


def _plan():
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    return resolve(BakeConfig().with_overrides({"target_faces": 600, "texture_size": 256, "units": "m",
                                                "sigma0": "20mm", "preview": False}))


def test_ahead_gives_the_results_computed_in_turn(sphere):
    from cdrf_bake.pipeline.stages import Stages

    plan = _plan()
    turn = Stages(sphere)
    turn.load(plan)
    simp, unw = turn.simplify(plan), turn.unwrap(plan)

    st = Stages(sphere)
    st.load(plan)
    before = st.computed
    thread = st.ahead(plan, ("simplify", "unwrap"))
    st.curvature(plan)  # the foreground's own stage meanwhile
    assert st.computed == before + 1  # the background's results are not counted until they are read
    got_u = st.unwrap(plan)  # read out of order: the unwrap waits, the simplify is still the thread's
    got_s = st.simplify(plan)
    thread.join()
    assert st.computed == before + 3 and not st._ahead
    assert st.simplify(plan) is got_s and st.unwrap(plan) is got_u  # memoised now: computed once
    np.testing.assert_array_equal(got_s.mesh.faces, simp.mesh.faces)
    np.testing.assert_array_equal(got_s.mesh.vertices, simp.mesh.vertices)
    np.testing.assert_array_equal(got_u.mesh.corner_uv, unw.mesh.corner_uv)
    assert st.seconds[st._k_unwrap(plan)] > 0 and st.seconds[st._k_simplify(plan)] > 0


def test_an_error_in_the_background_is_raised_where_its_stage_is_read(sphere, monkeypatch):
    import cdrf_bake.geometry.simplify as simplify_module
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.pipeline.stages import Stages

    def broken(*a, **k):
        raise InputError("simplify: the test's own error", code="E101")

    plan = _plan()
    st = Stages(sphere)
    st.load(plan)
    monkeypatch.setattr(simplify_module, "simplify", broken)
    thread = st.ahead(plan, ("simplify", "unwrap"))
    thread.join()
    with pytest.raises(InputError, match="the test's own error"):
        st.simplify(plan)
    with pytest.raises(InputError, match="the test's own error"):
        st.unwrap(plan)


def test_cached_stages_are_still_named_when_only_the_background_computes(sphere, tmp_path):
    """With the stage cache, a second bake at another face count reads the load and the curvature from
    the cache while its simplify and unwrap run: the manifest names exactly the first two cached."""
    cache = tmp_path / "cache"
    base = ["bake", str(sphere), "--sigma0", "20mm", "--texture-size", "256", "--cache-dir", str(cache),
            "--json", "--outputs", "textures"]
    for faces, out in (("600", "a"), ("500", "b")):
        p = run(*base, "-o", tmp_path / out, "--target-faces", faces)
        assert p.returncode == 0, p.stderr
    first = json.loads((tmp_path / "a" / "manifest.json").read_text())
    second = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert first["cached"] == []
    assert second["cached"] == ["load", "curvature"]

"""unwrap: one exact, non-overlapping, deterministic atlas; crash avoidance; --uv keep checks."""

import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import cdrf_bake.geometry.unwrap as uw
from corpus import CORPUS
from cdrf_bake.core.errors import InputError, NativeCrash
from cdrf_bake.core.isolate import run_isolated
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.geometry.repair import load_and_repair
from cdrf_bake.geometry.unwrap import UnwrapOptions, planar_region, unwrap
from cdrf_bake.geometry.uvcheck import _signed_area2, check_uvs, coverage, stretch, uv_islands

# trimesh, scipy.spatial and surfaces are imported inside the tests: the crash-injecting workers
# below import this module, and that should cost them milliseconds, not seconds.
ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "examples" / "data" / "spot.obj"
LPS = CORPUS / "LeePerrySmith" / "LeePerrySmith.obj"


# --- worker functions for injected crashes: top level, so the worker can import them -----------

def _exact_sphere(positions):
    p = np.asarray(positions, np.float64)
    r = np.linalg.norm(p - p.mean(0), axis=1)
    return r.std() / r.mean() < 1e-5


def crash_unless_jittered(positions, faces, chart, pack, parts=None):
    """xatlas that segfaults on the exact sphere (like ico6) and works once it is jittered."""
    if _exact_sphere(positions):
        os.kill(os.getpid(), signal.SIGSEGV)
    return uw._xatlas_chart(positions, faces, chart, pack, parts)


def always_crash(positions, faces, chart, pack, parts=None):
    os.kill(os.getpid(), signal.SIGSEGV)


def _icosphere(subdivisions):
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    return Mesh(np.asarray(ico.vertices), np.asarray(ico.faces, np.int64))


@pytest.fixture(scope="module")
def sphere5k():
    import surfaces

    v, f, *_ = surfaces.sphere(r=1.0, faces=5000)
    return Mesh(v, f)


@pytest.fixture(scope="module")
def spot():
    _, rep = load_and_repair(SPOT)
    return rep.mesh


def assert_valid_atlas(mesh, result, resolution=1024):
    out, st = result
    assert out.vertices is mesh.vertices and out.faces is mesh.faces
    uv = out.corner_uv
    assert uv.shape == (len(mesh.faces), 3, 2) and np.isfinite(uv).all()
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    assert (st.atlas_width, st.atlas_height, st.atlas_count) == (resolution, resolution, 1)
    report = check_uvs(out, resolution)  # measured again, independently of the stats
    assert report.overlap_texels == 0 and st.overlap_texels == 0
    assert report.flipped_faces == 0 and st.flipped_faces == 0
    assert report.degenerate_faces == 0 and report.out_of_range_faces == 0
    return report


# --- the atlas on analytic surfaces ----------------------------------------------------------

@pytest.mark.parametrize("name", ["sphere", "torus"])
def test_analytic_surface_gets_exact_atlas_without_overlap_or_stretch(name, sphere5k):
    import surfaces

    mesh = sphere5k if name == "sphere" else Mesh(*surfaces.torus(faces=5000)[:2])
    messages = []
    result = unwrap(mesh, progress=messages.append)
    st = result.stats
    report = assert_valid_atlas(mesh, result)
    # measured: sphere L2 1.005, util 0.54; torus L2 1.005, util 0.52
    assert 1.0 <= st.stretch_l2 < 1.03 and st.stretch_linf < 1.5
    assert st.utilization > 0.5 and abs(st.utilization - report.utilization) < 1e-12
    assert st.method == "xatlas" and not st.jittered and st.fallback == ""
    assert all(re.fullmatch(r"xatlas \d+ s", m) for m in messages)


def test_output_is_byte_identical_across_runs():
    import surfaces

    mesh = Mesh(*surfaces.sphere(faces=2000, seed=3)[:2])
    a, b = unwrap(mesh), unwrap(mesh)
    assert a.mesh.corner_uv.tobytes() == b.mesh.corner_uv.tobytes()
    assert a.stats.charts == b.stats.charts


def test_metre_scale_5mm_sphere_is_normalised_past_the_flt_epsilon_trap():
    import surfaces

    v, f, *_ = surfaces.sphere(r=0.005, faces=5000)
    # the trap is real: raw xatlas drops every face of area <= FLT_EPSILON (here 6e-8 m²)
    raw = run_isolated(uw._xatlas_chart, v.astype(np.float32), f.astype(np.uint32), {}, {},
                       stage="unwrap", library="xatlas")
    raw_uv = raw["uvs"][raw["indices"]].astype(np.float64)
    lost = ~(np.abs(_signed_area2(raw_uv)) > 0)  # zero or NaN UV area
    q = v[f]
    below = 0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1) <= 1.1920929e-7
    assert below.mean() > 0.9 and lost.mean() > 0.9, (below.mean(), lost.mean())
    mesh = Mesh(v, f)
    result = unwrap(mesh)
    assert_valid_atlas(mesh, result)
    assert result.stats.charts >= 1 and result.stats.stretch_l2 < 1.03


def test_fixed_texels_per_unit_gives_that_density():
    import surfaces

    mesh = Mesh(*surfaces.sphere(r=1.0, faces=2000, seed=1)[:2])
    result = unwrap(mesh, UnwrapOptions(texels_per_unit=150.0))
    assert_valid_atlas(mesh, result)
    uv = result.mesh.corner_uv * 1024
    q = mesh.vertices[mesh.faces]
    uv_area = 0.5 * np.abs(_signed_area2(uv)).sum()
    area = 0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1).sum()
    assert np.sqrt(uv_area / area) == pytest.approx(150.0, rel=0.02)  # texels per metre


# --- the crash predictor and the retry -------------------------------------------------------

def test_predictor_fires_on_the_crashing_icosphere_only(sphere5k):
    import surfaces

    ico6 = _icosphere(6)  # SIGSEGV in xatlas 0.0.11 (jpcy/xatlas#146)
    faces, spread = planar_region(ico6.vertices, ico6.faces)
    assert faces == 81920 and spread == 180.0
    ico5 = _icosphere(5)  # does not crash
    assert planar_region(ico5.vertices, ico5.faces)[0] < uw.PLANAR_MIN_FACES
    assert planar_region(sphere5k.vertices, sphere5k.faces)[0] < 10
    v, f, *_ = surfaces.plane(faces=2000)  # one big flat region: the planar chart xatlas is right to make
    faces, spread = planar_region(v, f)
    assert faces > 1900 and spread < 1e-3


def test_crash_is_retried_with_the_jitter(monkeypatch):
    mesh = _icosphere(3)
    monkeypatch.setattr(uw, "_xatlas_chart", crash_unless_jittered)
    result = unwrap(mesh)
    assert_valid_atlas(mesh, result)
    st = result.stats
    assert st.crash_retried and st.jittered and st.stretch_l2 < 1.05
    assert any("crashed and was retried" in w for w in st.warnings)


def test_crash_after_the_retry_is_one_e500_line_naming_stage_and_hint(monkeypatch):
    monkeypatch.setattr(uw, "_xatlas_chart", always_crash)
    with pytest.raises(NativeCrash) as e:
        unwrap(_icosphere(2))
    msg = str(e.value)
    assert msg.startswith("unwrap: xatlas crashed (SIGSEGV)") and "\n" not in msg
    assert "retried with positions jittered" in msg and "--target-faces" in msg
    assert e.value.exit_code == 6 and e.value.code == "E500"


def test_heartbeat_reports_while_the_worker_runs_and_respects_the_timeout():
    beats = []
    t0 = time.perf_counter()
    # time.sleep: the worker need not import this module (trimesh, scipy: slower than the timeout)
    assert run_isolated(time.sleep, 1.3, stage="unwrap", heartbeat=beats.append) is None
    wall = time.perf_counter() - t0
    assert len(beats) >= 2 and beats == sorted(beats) and beats[-1] < wall
    assert np.diff(beats).min() > 0.4 and len(beats) <= wall / 0.5 + 1
    beats.clear()
    t0 = time.perf_counter()
    with pytest.raises(NativeCrash, match="did not finish within 1.2 s"):
        run_isolated(time.sleep, 30, stage="unwrap", timeout=1.2, heartbeat=beats.append)
    assert time.perf_counter() - t0 < 10 and 1 <= len(beats) <= 3


# --- the UV check and --uv keep --------------------------------------------------------------

def test_coverage_of_a_triangulated_square_is_exactly_one_everywhere():
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(0)
    for n in (16, 256):
        centres = (np.arange(n)[:, None] + 0.5) / n * np.ones((1, 2))  # points on texel centres
        pts = np.vstack([[0, 0], [1, 0], [0, 1], [1, 1], rng.random((500, 2)), centres])
        uv = pts[Delaunay(pts).simplices]
        counts, over, outside = coverage(uv, n)
        assert counts.min() == counts.max() == 1 and not over.any() and outside == 0
        uv[::2, [1, 2]] = uv[::2, [2, 1]]  # orientation does not matter
        assert np.array_equal(coverage(uv, n)[0], counts)
    big = np.array([[[0.1, 0.1], [0.9, 0.2], [0.3, 0.8]]])
    counts, over, _ = coverage(np.concatenate([uv, big]), 256)
    assert (counts > 1).sum() == (coverage(big, 256)[0] > 0).sum() > 10000 and over[-1]


def test_overlapping_finds_the_faces_coverage_finds_without_the_image():
    from cdrf_bake.geometry.uvcheck import coverage_summary, overlapping

    # two unit-square halves side by side, and a small triangle over the left one's interior only
    uv = np.array([[[0.1, 0.1], [0.5, 0.1], [0.1, 0.9]], [[0.5, 0.1], [0.5, 0.9], [0.1, 0.9]],
                   [[0.5, 0.1], [0.9, 0.1], [0.5, 0.9]], [[0.15, 0.15], [0.3, 0.15], [0.15, 0.3]]])
    assert overlapping(uv, 64).tolist() == [True, False, False, True]  # shared edges never overlap
    assert not overlapping(uv[:3], 64).any()
    rng = np.random.default_rng(0)
    for n in (16, 64, 512):
        for trial in range(12):
            m = int(rng.integers(1, 300))
            tri = rng.random((m, 1, 2)) * 1.2 - 0.1 + (rng.random((m, 3, 2)) - 0.5) * rng.random() * 0.3
            if trial % 3 == 0:
                tri = np.round(tri * 2 * n) / (2 * n)  # corners on texel centres and edges: the tie rule
            counts, over, outside = coverage(tri, n)
            assert np.array_equal(overlapping(tri, n), over), (n, trial)
            summary = coverage_summary(tri, n)
            assert summary[:3] == ((counts > 0).sum(), (counts > 1).sum(), counts.max())
            assert np.array_equal(summary[3], over) and summary[4] == outside
            no_overlap = tri[~over]  # the spans-only path
            counts = coverage(no_overlap, n)[0]
            assert coverage_summary(no_overlap, n)[:3] == ((counts > 0).sum(), 0, counts.max(initial=0))


def test_stretch_is_one_for_an_isometry_and_analytic_for_a_squash():
    import surfaces

    v, f, *_ = surfaces.plane(faces=800)
    uv = v[f][..., :2]
    assert stretch(v, f, uv * 0.37) == pytest.approx((1.0, 1.0))
    # u = x, v = y / 2: singular values 1 and 2 of d(xyz)/d(uv), UV area / area = 1/2
    l2, linf = stretch(v, f, uv * [1.0, 0.5])
    assert l2 == pytest.approx(np.sqrt(5) / 2) and linf == pytest.approx(np.sqrt(2))


def test_keep_reuses_valid_uvs_as_they_are(spot):
    result = unwrap(spot, UnwrapOptions(method="keep"))
    assert result.stats.method == "keep" and result.stats.fallback == ""
    assert result.mesh.corner_uv.tobytes() == spot.corner_uv.tobytes()
    st = result.stats
    assert st.overlap_texels == 0 and st.charts == 13 and 0.45 < st.utilization < 0.55
    # Spot's own UVs reach u = -0.052 on 10 faces: 681 texels (0.13 %), within the tolerance
    assert any("reach outside" in w for w in st.warnings)


def _islands_moved_onto_each_other(mesh):
    _, label = uv_islands(mesh.faces, mesh.corner_uv)
    big, second = np.argsort(np.bincount(label))[-2:]
    uv = mesh.corner_uv.copy()
    uv[label == big] += uv[label == second].reshape(-1, 2).mean(0) - uv[label == big].reshape(-1, 2).mean(0)
    return np.clip(uv, 0, 1)


def _folds(mesh, k=40):
    """k vertices' UVs reflected across the opposite edge of one of their faces: folds that
    stay connected to their island (every corner of the vertex with that UV moves alike)."""
    uv = mesh.corner_uv.copy()
    for face in np.random.default_rng(0).choice(len(uv), k, replace=False):
        p, a, b = uv[face, 0].copy(), uv[face, 1], uv[face, 2]
        d = (b - a) / np.linalg.norm(b - a)
        mirror = 2 * (a + d * np.dot(p - a, d)) - p
        same = (mesh.faces == mesh.faces[face, 0]) & (uv == p).all(axis=2)
        uv[same] = mirror
    return np.clip(uv, 0, 1)


@pytest.mark.parametrize("plant, reason", [(_islands_moved_onto_each_other, "overlap"),
                                           (_folds, "flipped against their UV island")])
def test_keep_falls_back_to_xatlas_on_planted_defects(spot, plant, reason):
    bad = Mesh(spot.vertices, spot.faces, plant(spot))
    result = unwrap(bad, UnwrapOptions(method="keep"))
    st = result.stats
    assert st.method == "xatlas" and reason in st.fallback
    assert any(w.startswith("--uv keep: ") and reason in w for w in st.warnings)
    assert_valid_atlas(bad, result)


@pytest.mark.skipif(not LPS.is_file(), reason="corpus not present")
def test_check_measures_the_real_defects_of_the_lee_perry_smith_uvs():
    _, rep = load_and_repair(LPS)
    report = check_uvs(rep.mesh, 1024)
    assert (report.overlap_texels, report.flipped_faces, report.degenerate_faces) == (208, 162, 16)
    assert report.overlap_faces == 193 and report.max_layers == 2
    assert "flipped" in "; ".join(report.problems())


def test_keep_without_uvs_falls_back(sphere5k):
    st = unwrap(sphere5k, UnwrapOptions(method="keep")).stats
    assert st.method == "xatlas" and st.fallback == "the input has no UVs"


# --- validation --------------------------------------------------------------------------------

@pytest.mark.parametrize("kw, flag", [
    ({"method": "lscm"}, "--uv"), ({"resolution": 8}, "--texture-size"),
    ({"resolution": 1024.0}, "--texture-size"), ({"padding": -1}, "--chart-padding"),
    ({"padding": 300}, "--chart-padding"), ({"texels_per_unit": 0.0}, "--texels-per-unit"),
    ({"texels_per_unit": float("nan")}, "--texels-per-unit"), ({"brute_force": "yes"}, "--brute-force"),
    ({"max_cost": -1.0}, "--max-cost"), ({"roundness_weight": float("inf")}, "--roundness-weight"),
    ({"max_iterations": 1.5}, "--max-iterations"),
    ({"keep_overlap_tolerance": 2.0}, "--keep-overlap-tolerance"),
    ({"keep_outside_tolerance": float("nan")}, "--keep-outside-tolerance"),
    ({"keep_flipped_tolerance": -0.1}, "--keep-flipped-tolerance"), ({"seed": -1}, "--seed"),
])
def test_bad_options_are_input_errors_naming_the_flag(kw, flag):
    with pytest.raises(InputError, match=re.escape(flag)):
        UnwrapOptions(**kw).validate()


def test_empty_mesh_and_uvless_check_are_input_errors():
    with pytest.raises(InputError, match="no faces"):
        unwrap(Mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64)))
    with pytest.raises(InputError, match="no UVs"):
        check_uvs(Mesh(np.eye(3), np.array([[0, 1, 2]])), 64)
    with pytest.raises(InputError, match="--texture-size"):
        check_uvs(Mesh(np.eye(3), np.array([[0, 1, 2]]), np.zeros((1, 3, 2))), 0)


def _separate_triangles(n: int) -> Mesh:
    """n disconnected small triangles: every one its own chart, like a faceted CAD model."""
    rng = np.random.default_rng(0)
    tri = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0.005]])
    v = (rng.uniform(0, 1, (n, 3))[:, None, :] + tri[None]).reshape(-1, 3)
    return Mesh(v, np.arange(3 * n).reshape(-1, 3))


def test_many_charts_lower_the_padding_to_fit():
    """Each chart needs (1 + 2 padding)² texels: 300 charts cannot keep padding 4 in 64² (24 300 > 4 096).
    (The corpus's counter STL, 732 charts at 256², raised an internal error before this.)"""
    res = unwrap(_separate_triangles(300), UnwrapOptions(resolution=64))
    assert res.stats.atlas_count == 1 and res.stats.charts == 300
    assert any("chart padding lowered from 4" in w for w in res.stats.warnings)
    assert check_uvs(res.mesh, 64).overlap_texels == 0
    assert (res.mesh.corner_uv >= 0).all() and (res.mesh.corner_uv <= 1).all()


def test_charts_that_cannot_fit_are_one_input_error():
    with pytest.raises(InputError, match="300 charts do not fit one 16² atlas"):
        unwrap(_separate_triangles(300), UnwrapOptions(resolution=16, padding=2))

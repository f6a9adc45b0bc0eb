"""Property tests: random small meshes with defects through every bake stage, in process.

Each example is a base (icosphere, UV sphere, torus, plane grid, one triangle, two triangles,
box) with some of: duplicate vertices, zero-area faces (a repeated corner, three collinear
corners), isolated far vertices, a non-manifold fin, flipped faces; then scaled by 1e5 or
1e-6 and/or offset by 1e6 m.  It is written to an OBJ and run through
:class:`cdrf_bake.pipeline.stages.Stages` in the order ``bake`` runs them (load and repair ->
curvature -> merge -> simplify -> unwrap -> bake -> LUT -> measure), with sigma0 a fixed
share of the mesh's size so that its curvature scales mean the same at every scale factor.

The property: every stage returns a valid result, or raises InputError (and the example
stops there); any other exception fails, and no output array holds NaN or infinity.
pyproject makes a numpy RuntimeWarning (overflow, invalid value) an error here too.
"""

from __future__ import annotations

import numbers

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cdrf_bake.core.errors import InputError
from cdrf_bake.model.lut import SIGMA_MAX_RANGE, LutOptions, bake_generic, sample_bilinear
from cdrf_bake.pipeline.options import BakeConfig
from cdrf_bake.pipeline.plan import resolve
from cdrf_bake.pipeline.stages import Stages

SIGMA0_SHARE = (0.02, 0.1, 0.3)  # of the base's bounding-box diagonal: three distinct curvature scales
SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

# --- meshes ----------------------------------------------------------------------


def _grid(n: int):
    """An n x n quad grid on the unit square (z = 0), two triangles per quad."""
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    f = np.r_[np.c_[i, i + 1, i + n + 2], np.c_[i, i + n + 2, i + n + 1]]
    return v, f


BASES = {
    "icosphere": lambda n: trimesh.creation.icosphere(subdivisions=1 + n % 2),
    "uv_sphere": lambda n: trimesh.creation.uv_sphere(count=[4 + n, 4 + n]),
    "torus": lambda n: trimesh.creation.torus(1.0, 0.3, major_sections=6 + 2 * n, minor_sections=4 + n),
    "plane": lambda n: _grid(1 + n),
    "triangle": lambda n: (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2]])),
    "two_triangles": lambda n: (np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.5 * (n % 2)]], float),
                                np.array([[0, 1, 2], [0, 2, 3]])),
    "box": lambda n: trimesh.creation.box(extents=(1.0, 0.5 + 0.1 * n, 0.25)),
}
DEFECTS = ("duplicate_vertices", "repeated_corner", "collinear", "isolated", "fin", "flipped")


def base_mesh(name: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    m = BASES[name](n)
    v, f = (m.vertices, m.faces) if isinstance(m, trimesh.Trimesh) else m
    return np.array(v, np.float64), np.array(f, np.int64)


def with_defects(v: np.ndarray, f: np.ndarray, defects: frozenset, seed: int):
    """``(v, f)`` with the defects applied, at the base's size (the scale comes after, so a fin
    or a far vertex shrinks and grows with the mesh)."""
    rng = np.random.default_rng(seed)
    v, f = v.copy(), f.copy()
    size = float(np.linalg.norm(np.ptp(v, axis=0)))
    if "duplicate_vertices" in defects:  # copies of a third of the vertices, half the faces use them
        ids = rng.choice(len(v), size=max(1, len(v) // 3), replace=False)
        copy = np.arange(len(v))
        copy[ids] = len(v) + np.arange(len(ids))
        v = np.r_[v, v[ids]]
        rows = rng.random(len(f)) < 0.5
        f[rows] = copy[f[rows]]
    if "repeated_corner" in defects:
        a, b = f[0, 0], f[0, 1]
        f = np.r_[f, [[a, a, b], [b, b, b]]]
    if "collinear" in defects:  # the midpoint of an edge and that edge: a zero-area sliver
        a, b = f[-1, 0], f[-1, 1]
        v = np.r_[v, [(v[a] + v[b]) / 2]]
        f = np.r_[f, [[a, len(v) - 1, b]]]
    if "isolated" in defects:  # unreferenced vertices, far out
        v = np.r_[v, v.mean(axis=0) + 10 * size * rng.normal(size=(3, 3))]
    if "fin" in defects:  # a third face on an edge: non-manifold
        a, b, c = f[0]
        normal = np.cross(v[b] - v[a], v[c] - v[a])
        normal = normal / (np.linalg.norm(normal) or 1.0)
        v = np.r_[v, [(v[a] + v[b]) / 2 + 0.3 * size * normal]]
        f = np.r_[f, [[a, b, len(v) - 1], [b, a, len(v) - 1]]] if len(f) == 1 else np.r_[f, [[a, b, len(v) - 1]]]
    if "flipped" in defects:
        rows = rng.random(len(f)) < 0.3
        f[rows] = f[rows][:, ::-1]
    return v, f


meshes = st.fixed_dictionaries({
    "base": st.sampled_from(sorted(BASES)),
    "n": st.integers(0, 4),
    "defects": st.frozensets(st.sampled_from(DEFECTS), min_size=1, max_size=3),  # none: the clean test below
    "scale": st.sampled_from([1.0, 1e5, 1e-6]),
    "offset": st.sampled_from([0.0, 1e6]),
    "seed": st.integers(0, 2**16),
})


def write_obj(path, v: np.ndarray, f: np.ndarray, hard_normals: bool = False) -> None:
    """Full float64 precision: at an offset of 1e6 m a 1e-6 m mesh still resolves.  hard_normals:
    each face gets its own ``vn`` (its geometric normal, zero where it is degenerate): every edge hard."""
    text = "".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in v)
    if not hard_normals:
        path.write_text(text + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
        return
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    text += "".join(f"vn {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in n)
    path.write_text(text + "".join(f"f {a + 1}//{i + 1} {b + 1}//{i + 1} {c + 1}//{i + 1}\n"
                                   for i, (a, b, c) in enumerate(f)))


# --- checks ----------------------------------------------------------------------


def finite(what: str, *arrays) -> None:
    for a in arrays:
        a = np.asarray(a, dtype=np.float64)
        assert np.isfinite(a).all(), f"{what}: {np.count_nonzero(~np.isfinite(a))} of {a.size} values are NaN or inf"


def finite_numbers(what: str, d: dict) -> None:
    """Every number in a (nested) stats dict is finite (None and text are allowed)."""
    for k, x in d.items():
        if isinstance(x, dict):
            finite_numbers(f"{what}.{k}", x)
        elif isinstance(x, numbers.Real) and not isinstance(x, bool):
            assert np.isfinite(x), f"{what}.{k} = {x}"


def check_mesh(what: str, mesh) -> None:
    assert len(mesh.faces) > 0, f"{what}: no faces"
    finite(f"{what} vertices", mesh.vertices)
    assert mesh.faces.min() >= 0 and mesh.faces.max() < len(mesh.vertices), f"{what}: face index out of range"


def run_stages(path, plan) -> str:
    """Every stage of ``plan`` on ``path``, checked; the name of the last stage that ran, or
    "refused at STAGE" when one raised InputError."""
    st = Stages(path)
    stage = "load"
    try:
        loaded, repaired = st.load(plan)
        check_mesh("repaired", repaired.mesh)

        stage = "curvature"
        curv, finest = st.curvature(plan)
        finite("curvature", curv.mean_curvature, curv.k1, curv.k2, curv.normals, finest)
        assert curv.mean_curvature.shape == (len(repaired.mesh.vertices), len(plan.scales_m))
        assert (curv.k1 >= curv.k2).all()
        layout = st.layout(plan)  # as the bake does: scales nothing resolves bake as the finest

        stage = "simplify"
        simp = st.simplify(plan)
        check_mesh("simplified", simp.mesh)
        finite_numbers("simplify stats", simp.stats.as_dict())

        stage = "unwrap"
        unw = st.unwrap(plan)
        check_mesh("unwrapped", unw.mesh)
        uv = unw.mesh.corner_uv
        assert uv.shape == (len(unw.mesh.faces), 3, 2)
        finite("uv", uv)
        assert uv.min() >= 0 and uv.max() <= 1, f"uv outside [0, 1]: {uv.min()}..{uv.max()}"

        stage = "bake"
        baked, geo = st.bake(plan)
        assert baked.image.shape == (32, 32, len(layout.scales_m)) and baked.coverage.shape == (32, 32)
        assert baked.coverage.any(), "no texel covered"
        finite("baked texels", baked.image[baked.coverage])
        finite("asset geometry", geo["positions"], geo["normals"], geo["uv"], geo["curvature"])
        length = np.linalg.norm(geo["normals"], axis=1)
        assert np.abs(length - 1).max() < 1e-6, f"asset normals not unit: {length.min()}..{length.max()}"
        assert geo["faces"].max() < len(geo["positions"]) and len(geo["uv"]) == len(geo["positions"])

        stage = "lut"
        lut, lut_stats = st.lut(plan)
        finite("lut", lut.table)
        assert lut.table.min() >= 0 and lut.table.max() <= 1
        finite_numbers("lut stats", lut_stats)

        stage = "measure"
        finite_numbers("measured error", st.error(plan, "lut", also_analytic=True))
    except InputError:
        return f"refused at {stage}"
    return stage


@settings(max_examples=30, **SETTINGS)
@given(meshes)
@example({"base": "icosphere", "n": 1, "defects": frozenset(DEFECTS), "scale": 1e-6, "offset": 1e6, "seed": 0})
@example({"base": "plane", "n": 4, "defects": frozenset({"fin", "isolated"}), "scale": 1e-6, "offset": 0.0, "seed": 0})
@example({"base": "box", "n": 0, "defects": frozenset({"duplicate_vertices", "fin", "flipped"}), "scale": 1e5,
          "offset": 1e6, "seed": 1})
@example({"base": "torus", "n": 4, "defects": frozenset({"repeated_corner", "collinear", "isolated"}), "scale": 1e5,
          "offset": 0.0, "seed": 2})
def test_every_stage_is_valid_or_an_input_error(tmp_path_factory, case):
    v, f = with_defects(*base_mesh(case["base"], case["n"]), case["defects"], case["seed"])
    size = float(np.linalg.norm(np.ptp(base_mesh(case["base"], case["n"])[0], axis=0))) * case["scale"]
    path = tmp_path_factory.mktemp("mesh") / "mesh.obj"
    write_obj(path, v * case["scale"] + case["offset"], f, hard_normals=case["seed"] % 2 == 1)
    sigma0 = ",".join(f"{share * size:.6g}m" for share in SIGMA0_SHARE)
    plan = resolve(BakeConfig(sigma0=sigma0, quality="draft", target_faces=200, texture_size=32,
                              lut_size="32x16", preview=False, formats="glb"))
    run_stages(path, plan)


def test_the_generator_makes_what_it_says():
    """The defects are there: a fin makes a non-manifold edge, isolated vertices are unreferenced."""
    v, f = base_mesh("icosphere", 0)
    v2, f2 = with_defects(v, f, frozenset({"fin", "isolated", "repeated_corner"}), seed=0)
    proper = f2[(f2[:, 0] != f2[:, 1]) & (f2[:, 1] != f2[:, 2]) & (f2[:, 2] != f2[:, 0])]
    edges = np.sort(np.r_[proper[:, [0, 1]], proper[:, [1, 2]], proper[:, [2, 0]]], axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() >= 3
    assert len(v2) - len(np.unique(f2)) == 3
    assert (f2[:, 0] == f2[:, 1]).sum() >= 2


def test_a_clean_sphere_runs_every_stage(tmp_path):
    """The harness itself: a defect-free sphere is not refused anywhere (so the property is not vacuous)."""
    v, f = base_mesh("icosphere", 1)
    write_obj(tmp_path / "s.obj", v, f)
    plan = resolve(BakeConfig(sigma0="0.04m,0.2m,0.6m", quality="draft", target_faces=200, texture_size=32,
                              lut_size="32x16", preview=False, formats="glb"))
    assert run_stages(tmp_path / "s.obj", plan) == "measure"


# --- the LUT at the ends of its range ------------------------------------------------
# tests/test_model.py and tests/test_analytic.py cover the model and the analytic shader at
# extreme sigma; this covers the baked table: its sigma_max (the bake's clamp, 1e-9 to 1e9 rad)
# and its size, and the GPU-style fetch far outside [0, 1].

@settings(max_examples=60, **SETTINGS)
@given(sigma_max=st.one_of(st.floats(*SIGMA_MAX_RANGE), st.sampled_from([*SIGMA_MAX_RANGE, 1e-3, 3.0, 1e8])),
       width=st.integers(2, 40), height=st.integers(2, 40), domain=st.sampled_from(["line", "circle"]),
       precision=st.sampled_from(["half", "float"]))
def test_lut_at_extreme_sigma_max_is_finite_and_in_range(sigma_max, width, height, domain, precision):
    """Any sigma_max the options accept (SIGMA_MAX_RANGE): a finite table in [0, 1], Lambert in row 0, finite measured error,
    and a finite fetch well outside [0, 1] (clamp to edge)."""
    lut = bake_generic(LutOptions(width=width, height=height, sigma_max=sigma_max, domain=domain,
                                  precision=precision), measure=True)
    t = lut.table[..., 0]
    assert t.shape == (height, width)
    assert np.isfinite(t).all() and t.min() >= 0 and t.max() <= 1
    np.testing.assert_allclose(t[0], np.maximum(np.linspace(-1, 1, width), 0), atol=1e-12)  # sigma 0: Lambert
    assert np.isfinite(lut.v_max) and lut.v_max > 0
    assert np.isfinite(lut.stats["max_error"]) and np.isfinite(lut.stats["rms_error"])
    far = np.array([-10.0, -1.0, 0.0, 0.5, 1.0, 2.0, 10.0])
    fetched = sample_bilinear(lut.table, far, far)
    assert np.isfinite(fetched).all() and fetched.min() >= 0 and fetched.max() <= 1


@pytest.mark.parametrize("sigma_max", [1e-300, 1e-46, 3.5e38, 1e39])
def test_lut_sigma_max_that_float32_cannot_hold_is_refused_or_held(sigma_max):
    """v_max is stored as float32 (file, shader constants): a positive finite sigma_max that rounds
    to 0 or to inf must be an InputError, or give a usable table -- never v_max 0 (a shader divides
    by it) nor a NaN table.  (``cdrf-bake lut --sigma-max 1e-300`` and ``bake --lut-clamp 1e39``.)"""
    try:
        lut = bake_generic(LutOptions(width=8, height=4, sigma_max=sigma_max), measure=False)
    except InputError:
        return
    assert np.isfinite(lut.v_max) and lut.v_max > 0, f"sigma_max {sigma_max:g} baked with v_max {lut.v_max}"
    assert np.isfinite(lut.table).all()

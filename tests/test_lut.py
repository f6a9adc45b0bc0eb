"""LUT baking, error measurement, tolerance sizing and the EXR file."""

import numpy as np
import pytest

from cdrf_bake.model import lut as L

from cdrf_bake.io import lutfile

from cdrf_bake.studies import lut_report
from cdrf_bake.core.errors import InputError
from cdrf_bake.model.cdrf import DEON_SKIN, Profile, reflectance_ndl


def test_texels_hold_exact_values_at_their_axis_values():
    t = L.bake_generic(L.LutOptions(width=33, height=17, sigma_max=2.0), measure=False)
    ndl = -1 + 2 * np.arange(33) / 32
    sigma = 2.0 * np.arange(17) / 16
    np.testing.assert_allclose(t.table[..., 0], reflectance_ndl(ndl[None, :], sigma[:, None]), atol=1e-15)
    # row 0 is sigma = 0, the Lambert row
    np.testing.assert_allclose(t.table[0, :, 0], np.maximum(ndl, 0), rtol=0, atol=1e-15)


def test_bilinear_fetch_reproduces_texel_centres_and_clamps():
    rng = np.random.default_rng(1)
    table = rng.random((5, 7, 1))
    u = L.to_texcoord(np.arange(7) / 6, 7)
    v = L.to_texcoord(np.arange(5) / 4, 5)
    np.testing.assert_allclose(L.sample_bilinear(table, u, v), table, atol=1e-15)
    # beyond the edges the value is held (clamp-to-edge)
    np.testing.assert_allclose(L.sample_bilinear(table, np.array([-1.0, 2.0]), np.array([0.0])),
                               table[[0], :, :][:, [0, -1]], atol=1e-15)
    # halfway between two centres: the mean
    mid = L.sample_bilinear(table, np.array([(1.5 + 0.5) / 7]), np.array([(0.5) / 5]))
    assert abs(mid[0, 0, 0] - 0.5 * (table[0, 1, 0] + table[0, 2, 0])) < 1e-15


def test_measured_error_matches_an_independent_dense_check():
    t = L.bake_generic(L.LutOptions(width=64, height=64, precision="half"))
    # independent: random points, exact model, own bilinear via numpy.interp on each axis
    rng = np.random.default_rng(0)
    ndl = rng.uniform(-1, 1, 4000)
    sigma = rng.uniform(0, 3, 4000)
    q = t.table[..., 0].astype(np.float16).astype(np.float64)
    x = (ndl + 1) / 2 * 63
    y = sigma / 3 * 63
    i0 = np.clip(np.floor(x).astype(int), 0, 62)
    j0 = np.clip(np.floor(y).astype(int), 0, 62)
    a, b = x - i0, y - j0
    fetch = ((1 - a) * (1 - b) * q[j0, i0] + a * (1 - b) * q[j0, i0 + 1]
             + (1 - a) * b * q[j0 + 1, i0] + a * b * q[j0 + 1, i0 + 1])
    err = np.abs(fetch - reflectance_ndl(ndl, sigma)).max()
    assert err <= t.stats["max_error"] + 1e-12
    assert err >= 0.3 * t.stats["max_error"]  # the measurement is not wildly pessimistic


def test_default_256_half_table_error():
    t = L.bake_generic(L.LutOptions())
    assert t.stats["max_error"] <= 3e-3
    assert t.stats["rms_error"] <= 1.5e-4


def test_tolerance_picks_smallest_passing_size():
    tol = 6e-3
    t = L.bake_generic(L.LutOptions(tolerance=tol))
    assert t.stats["max_error"] <= tol
    w, h = t.width, t.height
    ladder = list(L.SIZE_LADDER)
    exact = L.exact_fn("sigma", t.v_max, "line")
    # every ladder size of smaller area fails the same measurement
    for sw in ladder:
        for sh in ladder:
            if sw * sh < w * h:
                tab = exact(L.nodes(sw), L.nodes(sh))
                assert L.measure_error(tab, exact, "half")["max_error"] > tol, (sw, sh)


def test_error_falls_with_size_along_each_axis():
    exact = L.exact_fn("sigma", 3.0, "line")
    errs_w = [L.measure_error(exact(L.nodes(n), L.nodes(64)), exact, "float")["max_error"] for n in (16, 32, 64, 128)]
    errs_h = [L.measure_error(exact(L.nodes(64), L.nodes(n)), exact, "float")["max_error"] for n in (16, 32, 64, 128)]
    assert errs_w == sorted(errs_w, reverse=True)
    assert errs_h == sorted(errs_h, reverse=True)


def test_tolerance_below_storage_floor_is_an_input_error():
    with pytest.raises(InputError, match="storage floor"):
        L.LutOptions(tolerance=1e-4, precision="half").validate()


@pytest.mark.parametrize("bad", [dict(width=1), dict(height=10**6), dict(sigma_max=0.0), dict(sigma_max=float("nan")),
                                 dict(domain="x"), dict(precision="int8")])
def test_option_validation(bad):
    with pytest.raises(InputError):
        L.LutOptions(**bad).validate()


def test_material_table_is_indexed_by_curvature():
    prof = Profile.single((2e-3, 1e-3, 0.5e-3))
    t = L.bake_material(prof, kappa_max=400.0, opts=L.LutOptions(width=17, height=9, precision="float"))
    assert t.channels == ("R", "G", "B") and t.sigma0_m == (2e-3, 1e-3, 0.5e-3)
    kappa = 400.0 * np.arange(9) / 8
    theta = np.arccos(-1 + 2 * np.arange(17) / 16)
    np.testing.assert_allclose(t.table, prof.reflectance(theta[None, :], kappa[:, None]), atol=1e-15)
    skin = L.bake_material(DEON_SKIN, 1000.0, L.LutOptions(width=64, height=64))
    assert skin.sigma0_m is None and skin.profile.name == "deon-skin"


def test_exr_round_trip_with_attributes(tmp_path):
    import OpenEXR

    t = L.bake_material(Profile.single((2.2e-3, 1.8e-3, 1.5e-3)), 500.0, L.LutOptions(width=32, height=16))
    path = tmp_path / "m.exr"
    lutfile.write_lut(path, t)
    # read with the plain OpenEXR bindings, as a client would
    f = OpenEXR.File(str(path), separate_channels=True)
    h = f.header()
    assert h["cdrf:u_axis"] == "n_dot_l" and h["cdrf:v_axis"] == "curvature"
    assert h["cdrf:v_max"] == 500.0 and h["cdrf:domain"] == "line" and h["cdrf:version"]
    np.testing.assert_allclose(h["cdrf:sigma0_m"], [2.2e-3, 1.8e-3, 1.5e-3], rtol=1e-6)
    assert h["compression"] == OpenEXR.ZIP_COMPRESSION
    assert set(f.channels()) == {"R", "G", "B"}
    assert f.channels()["R"].pixels.dtype == np.float16 and f.channels()["R"].pixels.shape == (16, 32)
    back = lutfile.read_lut(path)
    np.testing.assert_array_equal(back.table, t.table.astype(np.float16).astype(np.float64))
    assert (back.v_axis, back.v_max, back.domain, back.precision) == ("curvature", 500.0, "line", "half")


def test_profile_table_carries_its_gaussians(tmp_path):
    t = L.bake_material(DEON_SKIN, 1000.0, L.LutOptions(width=16, height=8))
    lutfile.write_lut(tmp_path / "skin.exr", t)
    back = lutfile.read_lut(tmp_path / "skin.exr").profile
    assert back.name == "deon-skin"
    np.testing.assert_allclose(back.sigmas_m, DEON_SKIN.sigmas_m, rtol=1e-6)
    np.testing.assert_allclose(back.weights, DEON_SKIN.weights, rtol=1e-6)


def test_exr_is_byte_identical_across_runs(tmp_path):
    t = L.bake_generic(L.LutOptions(width=64, height=32))
    lutfile.write_lut(tmp_path / "a.exr", t)
    lutfile.write_lut(tmp_path / "b.exr", L.bake_generic(L.LutOptions(width=64, height=32)))
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()


def test_read_lut_rejects_non_lut_files(tmp_path):
    bad = tmp_path / "x.exr"
    bad.write_bytes(b"not an exr at all")
    with pytest.raises(InputError, match="not a valid OpenEXR"):
        lutfile.read_lut(bad)
    from cdrf_bake.io.exr import write_exr

    write_exr(tmp_path / "plain.exr", {"Y": np.zeros((2, 2))}, {})
    with pytest.raises(InputError, match="not a cdrf LUT"):
        lutfile.read_lut(tmp_path / "plain.exr")


def test_report_rows():
    rows = lut_report.report(L.LutOptions(), sizes=(32, 64))
    assert [(r["size"], r["storage"]) for r in rows] == [(s, st) for s in ("32x32", "64x64") for st in L.STORAGES]
    by = {(r["size"], r["storage"]): r for r in rows}
    assert by[("64x64", "float")]["max_error"] < by[("32x32", "float")]["max_error"]
    assert by[("64x64", "unorm8")]["rms_error"] > by[("64x64", "half")]["rms_error"] > by[("64x64", "float")]["rms_error"]
    assert by[("64x64", "half")]["file_bytes"] < by[("64x64", "float")]["file_bytes"]


def test_profile_with_albedo_factor_round_trips_and_scales_the_table(tmp_path):
    """The albedo factor multiplies the profile's reflectance, interpolated linearly in |kappa|, and the
    table's header carries it back."""
    base = Profile.single((2e-3, 1.5e-3, 1e-3))
    prof = Profile("fitted", base.sigmas_m, base.weights, albedo_kappa=(0.0, 500.0, 1000.0),
                   albedo=((1.0, 1.2, 1.5), (1.0, 1.0, 1.0), (1.0, 0.9, 0.8)))
    assert not prof.is_single and base.is_single
    theta, kappa = np.array([0.3, 1.2, 2.0]), np.array([250.0, 750.0, 2000.0])
    want = base.reflectance(theta, kappa) * np.array([[1.1, 1.0, 0.95], [1.35, 1.0, 0.85], [1.5, 1.0, 0.8]])
    np.testing.assert_allclose(prof.reflectance(theta, kappa), want, rtol=1e-14)
    t = L.bake_material(prof, 1000.0, L.LutOptions(width=16, height=8))
    assert t.sigma0_m is None
    lutfile.write_lut(tmp_path / "p.exr", t)
    back = lutfile.read_lut(tmp_path / "p.exr").profile
    assert Profile.from_dict(prof.to_dict()) == prof
    np.testing.assert_allclose(back.albedo, prof.albedo, rtol=1e-6)  # the header stores float32
    np.testing.assert_allclose(back.albedo_kappa, prof.albedo_kappa, rtol=1e-6)

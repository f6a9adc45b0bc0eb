"""sigma0 fitting: recovery of a known sigma0 from synthetic data, the CSV path, the CLI, the
presets (one re-derived from the simulator), and what the comparison models report."""

import csv
import json
import math

import numpy as np
import pytest
from PIL import Image

from cdrf_bake.physics import fit as F
from cdrf_bake.physics.fit_profile import PROFILE_MODELS
from cdrf_bake.model import materials
from cdrf_bake.core.errors import InputError
from helpers import assert_one_line_error, run, run_on_terminal

RADII = (1e-3, 2e-3, 4e-3, 8e-3, 16e-3)
FLAT = (0.86, 0.83, 0.80)


@pytest.mark.parametrize("normalize", F.NORMALIZATIONS)
def test_noise_free_synthetic_sigma0_is_recovered(normalize):
    truth = (0.5e-3, 2e-3, 8e-3)
    ref = F.synthetic_reference(truth, RADII, FLAT)
    res = F.fit(ref, normalize, models=("cdrf",))
    assert np.allclose(res.sigma0_m, truth, rtol=1e-4), res.sigma0_m
    assert max(res.rms) < 1e-5


@pytest.mark.parametrize("normalize", ["flat", "free"])
def test_noisy_synthetic_sigma0_within_5_percent(normalize):
    truth = (2.2e-3, 1.8e-3, 1.5e-3)
    # 2 % of the flat reflectance per 2-degree bin: the noise of ~30k photons per sphere
    ref = F.synthetic_reference(truth, RADII, FLAT, noise=0.02 * np.array(FLAT), seed=5)
    res = F.fit(ref, normalize, models=("cdrf",))
    err = np.abs(np.array(res.sigma0_m) / truth - 1)
    assert np.all(err < 0.05), err
    assert np.all(err > 0)  # the noise is really there


def test_circle_domain_and_two_gaussian_are_recovered():
    ref = F.synthetic_reference((3e-3,) * 3, RADII, FLAT, domain="circle")
    res = F.fit(ref, domain="circle", models=("cdrf", "lambert"))
    assert res.sigma0_m[0] == pytest.approx(3e-3, rel=1e-4)
    assert res.fits[0]["lambert"].rms > 0.05
    # a two-lobe truth: the single Gaussian leaves an error the two-Gaussian model removes
    a = F.synthetic_reference((1e-3,) * 3, RADII, FLAT)
    b = F.synthetic_reference((6e-3,) * 3, RADII, FLAT)
    mix = F.Reference(a.radii_m, a.theta, tuple(0.8 * x + 0.2 * y for x, y in zip(a.values, b.values)), a.flat,
                      edges=a.edges)
    res = F.fit(mix, models=("cdrf", "two_gaussian"))
    two = res.fits[0]["two_gaussian"]
    assert two.rms < 1e-4 < res.fits[0]["cdrf"].rms
    assert two.params == pytest.approx((1e-3, 6e-3, 0.8), rel=2e-3)


def write_csv(path, ref, std=False, rd=(1.0, 1.0, 1.0)):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["radius_m", "theta_rad", "r", "g", "b"] + (["std_r", "std_g", "std_b"] if std else []))
        for r, th, v in zip(ref.radii_m, ref.theta, ref.values):
            for t, row in zip(th, v):
                w.writerow([repr(r), repr(float(t)), *(repr(float(x)) for x in row)] + ([0.01, 0.01, 0.01] if std else []))


#: the CSV test's models: every classic one, and of the profile models the one with the most terms but the
#: fewest parameters (albedo, transmission); the default (all of them) is the marble fit's
CSV_MODELS = ("cdrf", "circle", "lambert", "two_gaussian", "cdrf+albedo+transmission")


def test_fit_command_on_a_reference_csv(tmp_path):
    # point samples (no bins): the model at the points, data in absolute units with --flat
    truth = (2.2e-3, 1.8e-3, 1.5e-3)
    theta = np.linspace(0, math.pi, 61)
    ref = F.Reference(RADII, tuple(theta for _ in RADII),
                      tuple(np.stack([FLAT[c] * F.reflectance(theta, truth[c] / r) for c in range(3)], 1) for r in RADII),
                      FLAT)
    write_csv(tmp_path / "ref.csv", ref, std=True)
    out, png = tmp_path / "fit.json", tmp_path / "fit.png"
    models = ("--models", ",".join(CSV_MODELS))
    p = run("fit", "--reference", tmp_path / "ref.csv", "--flat", ",".join(map(str, FLAT)), *models, "-o", out,
            "--plot", png)
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    assert np.allclose(doc["sigma0_m"], truth, rtol=1e-4)
    assert max(doc["rms"]) < 1e-5 and len(doc["rms_per_radius"][0]) == 5
    assert set(doc["models"]) == set(CSV_MODELS)
    assert doc["models"]["lambert"][0]["rms"] > 0.1
    # data one Gaussian describes get one Gaussian: the cheapest model within the targets (two_gaussian and the
    # transmission model fit them as well)
    assert max(m["rms"] for m in doc["models"]["cdrf+albedo+transmission"]) < 1e-3
    assert doc["best"] == "cdrf" and doc["profiles"]["cdrf"]["sigmas_m"] == pytest.approx(doc["sigma0_m"])
    assert "2.2" in p.stdout and "RMS" in p.stdout and "best model (*): cdrf" in p.stdout
    img = Image.open(png)  # one column per radius; the two CDRF rows, then one per profile model
    assert img.format == "PNG" and img.size[0] / img.size[1] == pytest.approx(3.0 * 5 / (2.8 * (2 + 1)), rel=0.01)
    # the same input gives the same bytes
    p2 = run("fit", "--reference", tmp_path / "ref.csv", "--flat", ",".join(map(str, FLAT)), *models,
             "-o", tmp_path / "b.json", "--plot", tmp_path / "b.png")
    assert p2.returncode == 0
    assert (tmp_path / "b.png").read_bytes() == png.read_bytes()
    assert (tmp_path / "b.json").read_bytes() == out.read_bytes()


@pytest.mark.parametrize("content, message", [
    ("radius_m,theta_rad,r,g\n0.001,0,1,1\n", "missing column"),
    ("radius_m,theta_rad,r,g,b\n0.001,0,1,1,x\n", "line 2"),
    ("radius_m,theta_rad,r,g,b\n0.001,0,1,1,1\n0.001,0.1,nan,1,1\n", "line 3: NaN"),
    ("radius_m,theta_rad,r,g,b\n0.001,4,1,1,1\n", "theta_rad"),
    ("radius_m,theta_rad,r,g,b\n-0.001,0,1,1,1\n", "radius_m must be > 0"),
    ("radius_m,theta_rad,r,g,b,std_r\n0.001,0,1,1,1,0\n", "std_r, std_g, std_b"),
    ("radius_m,theta_rad,r,g,b\n0.001,0,1,1,1\n0.001,1,1,1,1\n", "need >= 3"),
    ("", "empty"),
])
def test_bad_reference_files_are_one_line_errors(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    p = run("fit", "--reference", path)
    assert_one_line_error(p, 2)
    assert message in p.stderr, p.stderr
    with pytest.raises(InputError):
        F.read_reference(path)


@pytest.mark.parametrize("args, code", [
    ([], 2),                                                     # neither source
    (["--reference", "x.csv", "--simulate"], 2),                 # both
    (["--simulate"], 2),                                          # nothing to simulate
    (["--simulate", "--material", "unobtainium"], 2),
    (["--simulate", "--material", "marble", "--flat", "0.8"], 2),
    (["--simulate", "--material", "marble", "--radii", "1,2"], 2),  # no units
    (["--simulate", "--material", "marble", "--photons", "10"], 2),
    (["--simulate", "--material", "marble", "--flat-photons", "10"], 2),
    (["--simulate", "--sigma-s", "1,2", "--sigma-a", "0.1"], 2),
    (["--simulate", "--sigma-s", "0", "--sigma-a", "0"], 2),      # no medium: was a ZeroDivisionError
    (["--simulate", "--material", "marble", "-o", "fit.txt"], 2),
    (["--reference", "missing.csv"], 2),
    (["--simulate", "--normalize", "median"], 64),
])
def test_bad_fit_flags_are_one_line_errors(tmp_path, args, code):
    assert_one_line_error(run("fit", *args, cwd=tmp_path), code)


def _brighter_when_curved(path):
    """A reference CSV of one Gaussian per channel times a brightness per radius (1.5 at 1 mm .. 1.0 at 8 mm):
    what one Gaussian cannot fit (it misses the brightness) and an albedo factor fits exactly."""
    radii, alb = RADII[:4], (1.5, 1.3, 1.1, 1.0)
    theta = np.linspace(0, math.pi, 46)
    values = tuple(np.stack([a * F.reflectance(theta, s / r) for s in (2e-3, 1.5e-3, 1e-3)], 1)
                   for r, a in zip(radii, alb))
    write_csv(path, F.Reference(radii, tuple(theta for _ in radii), values, (1.0,) * 3))
    return path


def test_models_flag_fits_those_models_and_chooses_among_them(tmp_path):
    """--models: only the models listed (and cdrf) are fitted, shown and written, and best is the cheapest
    fitted one within the targets: here the transmission model (exact: tau = 0), as cdrf+albedo, which the
    full fit would choose (a tier cheaper, also exact), is not fitted."""
    from cdrf_bake.model.profiles import load

    csv_path, out = _brighter_when_curved(tmp_path / "ref.csv"), tmp_path / "fit.json"
    p = run("fit", "--reference", csv_path, "--models", "lambert, cdrf+albedo+transmission", "-o", out)
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    assert set(doc["models"]) == {"cdrf", "lambert", "cdrf+albedo+transmission"}
    assert set(doc["profiles"]) == {"cdrf", "cdrf+albedo+transmission"}
    assert min(m["rms"] for m in doc["models"]["cdrf"]) > 0.05  # one Gaussian misses the brightness
    assert max(m["rms"] for m in doc["models"]["cdrf+albedo+transmission"]) < 1e-3
    assert doc["models"]["cdrf+albedo+transmission"][0]["scale_over_flat"] == pytest.approx([1.5, 1.3, 1.1, 1.0],
                                                                                          rel=1e-3)
    assert doc["best"] == "cdrf+albedo+transmission"
    assert "best model (*): cdrf+albedo+transmission among the models fitted (cdrf, lambert, " in p.stdout
    assert "one G. x alb. + trans." in p.stdout and "Lambert" in p.stdout
    assert "two Gaussians" not in p.stdout and "circle domain" not in p.stdout and "one G. x albedo" not in p.stdout
    assert load(f"{out}#cdrf+albedo+transmission").transmission is not None
    # a model the fit left out is one error line when a bake asks for it
    p = run("bake", tmp_path / "none.obj", "-o", tmp_path / "o", "--profile", f"{out}#cdrf+albedo")
    assert_one_line_error(p, 2)
    assert "no model 'cdrf+albedo'" in p.stderr and "known: cdrf, cdrf+albedo+transmission" in p.stderr
    # no bakeable model but cdrf: it is best, within the targets or not
    p = run("fit", "--reference", csv_path, "--models", "circle", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert set(doc["models"]) == {"cdrf", "circle"} and set(doc["profiles"]) == {"cdrf"} and doc["best"] == "cdrf"


@pytest.mark.parametrize("models, message", [
    ("cdrf,two", "unknown model(s) two;"),
    ("CDRF", "unknown model(s) CDRF;"),
    (",", "no model named"),
])
def test_unknown_models_are_one_error_naming_the_valid_ones(tmp_path, models, message):
    p = run("fit", "--simulate", "--material", "marble", "--models", models, "-o", tmp_path / "fit.json")
    assert_one_line_error(p, 2)
    assert message in p.stderr and "cdrf, circle, lambert, two_gaussian, cdrf+albedo, two+albedo, " \
        "cdrf+albedo+transmission, two+albedo+transmission (cdrf is always fitted)" in p.stderr
    assert not (tmp_path / "fit.json").exists()
    p = run("fit", "--simulate", "--material", "marble", "--models", "two+albedo", "--normalize", "free")
    assert_one_line_error(p, 2)
    assert "need --normalize flat" in p.stderr


def test_unwritable_output_is_a_write_error(tmp_path):
    ref = F.synthetic_reference((2e-3,) * 3, RADII[:2], bins=30)
    write_csv(tmp_path / "ref.csv", ref)
    p = run("fit", "--reference", tmp_path / "ref.csv", "-o", tmp_path / "no" / "such" / "fit.json")
    assert_one_line_error(p, 4)


def test_thin_spheres_are_flagged(tmp_path):
    # skin1 red: 1/sigma_t' = 1.3 mm, so a 1 mm sphere passes light straight through
    p = run("fit", "--simulate", "--material", "skin1", "--radii", "1mm,2mm,4mm", "--photons", "2000",
            "--flat-photons", "2000", "--json", "--no-cache", "--models", "cdrf")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert any("transport lengths" in w and "r = 1 mm" in w for w in doc["warnings"]), doc["warnings"]
    assert doc["material"]["name"] == "skin1" and doc["radii_m"] == pytest.approx([1e-3, 2e-3, 4e-3])


@pytest.fixture(scope="module")
def marble_fit(tmp_path_factory):
    """The shipped marble preset, re-derived with 10x fewer photons than scripts/fit_presets.py."""
    out = tmp_path_factory.mktemp("fit") / "marble.json"
    p = run("fit", "--material", "marble", "--simulate", "--photons", "100000", "-o", out, "--plot",
            out.with_suffix(".png"))
    assert p.returncode == 0, p.stderr
    return json.loads(out.read_text()), p.stdout, Image.open(out.with_suffix(".png"))


def test_the_default_fit_fits_and_plots_every_model(marble_fit):
    doc, _, img = marble_fit
    assert set(doc["models"]) == {"cdrf", "circle", "lambert", "two_gaussian", *PROFILE_MODELS}
    assert set(doc["profiles"]) == {"cdrf", "two_gaussian", *PROFILE_MODELS}
    # one column per radius; the two CDRF rows, then one per profile model
    rows = 2 + len(PROFILE_MODELS)
    assert img.format == "PNG" and img.size[0] / img.size[1] == pytest.approx(3.0 * 5 / (2.8 * rows), rel=0.01)


def test_marble_preset_is_rederived(marble_fit):
    doc, text, _ = marble_fit
    shipped = materials.get("marble").sigma0_m
    assert materials.get("marble").fitted["photons"] >= 10 * 100_000
    # 100k photons per sphere: sigma0 noise ~0.7 % (docs/design/fit-research.md)
    assert np.allclose(doc["sigma0_m"], shipped, rtol=0.03), (doc["sigma0_m"], shipped)
    assert doc["radii_m"] == pytest.approx(materials.get("marble").fitted["radii_m"])
    assert "sigma0 (mm)" in text


def test_marble_fit_shows_what_each_model_buys(marble_fit):
    doc, _, _ = marble_fit
    m = doc["models"]
    r4 = doc["radii_m"].index(pytest.approx(4e-3))
    for c in range(3):
        # the blur is the point: one Gaussian cuts Lambert's error by > 3x
        assert m["lambert"][c]["rms"] > 3 * m["cdrf"][c]["rms"]
        assert m["cdrf"][c]["rms"] < 0.05
        # the dark side: one Gaussian's tail carries under half of the light beyond 120 degrees at
        # r = 4 mm; the two-Gaussian profile most of it
        assert m["cdrf"][c]["dark_model_over_data"][r4] < 0.5
        assert m["two_gaussian"][c]["dark_model_over_data"][r4] > 0.7
    assert m["two_gaussian"][0]["rms"] < m["cdrf"][0]["rms"]


def test_marble_dark_side_is_within_the_target_with_the_transmission(marble_fit):
    """Issue 20's target on the simulated marble spheres r = 1-16 mm: the dark side's light (theta > 120 deg)
    model / data within 0.8-1.25 wherever it holds over 1 % of the peak, the lit side no worse than the one
    Gaussian's.  The one Gaussian misses it (0.41 at 4 mm, 0.03 at 8 mm)."""
    doc, text, _ = marble_fit
    m, counts = doc["models"], doc["dark_counts"]
    r8 = doc["radii_m"].index(pytest.approx(8e-3))
    assert counts[0][r8] and not counts[0][-1]  # red's dark side holds > 1 % of the peak up to 8 mm, not at 16
    for c in range(3):
        for kind in ("cdrf+albedo+transmission", "two+albedo+transmission"):
            t = m[kind][c]
            dark = [v for v, n in zip(t["dark_model_over_data"], counts[c]) if n]
            assert all(0.8 <= v <= 1.25 for v in dark), (kind, c, t["dark_model_over_data"])
            assert t["rms_lit"] <= m["cdrf"][c]["rms_lit"] and t["rms"] < m["cdrf"][c]["rms"]
        assert not all(0.8 <= v <= 1.25 for v, n in zip(m["cdrf"][c]["dark_model_over_data"], counts[c]) if n)
    assert doc["best"] in doc["profiles"] and "best model (*)" in text
    assert doc["profiles"]["cdrf+albedo+transmission"]["transmission"]["ell_m"][0] > 0


def test_materials_command_lists_the_fitted_presets():
    p = run("materials", "--json")
    assert p.returncode == 0, p.stderr
    rows = {m["name"]: m for m in json.loads(p.stdout)["materials"]}
    names = {"apple", "chicken1", "chicken2", "cream", "ketchup", "marble", "potato", "skimmilk", "skin1", "skin2",
             "wholemilk", "jade"}
    assert set(rows) == names
    for name, row in rows.items():
        assert row["sigma0_m"] == pytest.approx(list(materials.get(name).sigma0_m)), name
        assert len(row["rms"]) == 3 and row["quality"] in ("good", "fair", "poor")
    assert rows["marble"]["quality"] == "good"
    assert rows["ketchup"]["quality"] == "poor"  # absorption-dominated: one Gaussian does not fit
    assert rows["jade"]["source"].startswith("assumed")
    text = run("materials")
    assert text.returncode == 0 and "marble" in text.stdout and "assumed" in text.stdout


def test_materials_shows_what_each_model_of_a_preset_costs_and_buys():
    """Every preset's best model is within RMS 0.05 per channel (issue 20's target; the one Gaussian is not for
    five of them), and `materials NAME` lists each model with its shader cost and its figures."""
    p = run("materials", "--json")
    rows = {m["name"]: m for m in json.loads(p.stdout)["materials"]}
    assert all(max(r["best_rms"]) <= 0.05 for r in rows.values()), {k: r["best_rms"] for k, r in rows.items()}
    assert sum(r["quality"] == "poor" for r in rows.values()) >= 4
    p = run("materials", "skin1", "--json")
    assert p.returncode == 0, p.stderr
    models = {r["model"]: r for r in json.loads(p.stdout)["models"]}
    fitted = materials.get("skin1").fitted
    assert set(models) == set(fitted["models_rms"]) and models[fitted["best"]]["best"]
    assert models["cdrf"]["rms"] == fitted["rms"]
    fetches = {k: r["shader"]["fetches"] for k, r in models.items()}
    assert fetches["cdrf"] == fetches["two+albedo"] == 3 and fetches["two+albedo+transmission"] == 4
    alu = {k: r["shader"]["alu_scalar"] for k, r in models.items()}
    assert alu["two+albedo+transmission"] > alu["two+albedo"] + 10  # exp, pow and a division per channel
    assert models["cdrf"]["table_texels"] * 3 == models["two+albedo"]["table_texels"]
    lo, hi = models[fitted["best"]]["dark_held"]
    assert 0.8 <= lo <= hi <= 1.25
    assert_one_line_error(run("materials", "nosuch"), 2)


def test_simulated_data_round_trips_through_the_csv(tmp_path):
    # --save-reference writes what --reference reads: the fit of the saved points (at bin centres)
    # agrees with the fit of the bins themselves
    csv_path = tmp_path / "sim.csv"
    p = run("fit", "--material", "cream", "--simulate", "--photons", "5000", "--flat-photons", "5000",
            "--radii", "1mm,3mm", "--save-reference", csv_path, "--json", "--no-cache", "--models", "cdrf")
    assert p.returncode == 0, p.stderr
    sim = json.loads(p.stdout)
    first = csv_path.read_text().splitlines()[0]
    assert first.startswith("# flat_reflectance=")
    flat = first.split("=")[1].split(";")[0]
    ref = F.read_reference(csv_path, [float(v) for v in flat.split(",")])
    assert ref.radii_m == pytest.approx((1e-3, 3e-3)) and ref.std is not None and len(ref.theta[0]) == 90
    q = run("fit", "--reference", csv_path, "--flat", flat, "--json", "--models", "cdrf")
    assert q.returncode == 0, q.stderr
    again = json.loads(q.stdout)
    assert np.allclose(again["sigma0_m"], sim["sigma0_m"], rtol=0.01), (again["sigma0_m"], sim["sigma0_m"])


def test_simulation_progress_shows_on_a_terminal_only():
    args = ["fit", "--material", "cream", "--simulate", "--photons", "2000", "--flat-photons", "2000", "--radii", "1mm",
            "--no-cache", "--models", "cdrf"]
    text = run_on_terminal(*args)
    assert "simulate cream: 1/6 R r = 1 mm done" in text and "6/6 B flat reflectance done" in text
    piped = run(*args)
    assert piped.returncode == 0 and "\r" not in piped.stderr and "simulate" not in piped.stderr

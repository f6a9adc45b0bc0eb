"""The CLI on temporary files: its main() in-process, and its real entry points (the installed
program, the checkout shim) as programs."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from helpers import ROOT, assert_one_line_error, run, run_process

def test_help_and_version():
    p = run("--help")
    assert p.returncode == 0 and "lut" in p.stdout and "shader" in p.stdout
    v = run("--version")
    assert v.returncode == 0 and v.stdout.startswith("cdrf-bake ")


def test_installed_program_runs():
    p = run_process("--help")
    assert p.returncode == 0 and "lut" in p.stdout and "shader" in p.stdout
    v = run_process("--version")
    assert v.returncode == 0 and v.stdout.startswith("cdrf-bake ")


def test_checkout_shim_runs():
    p = subprocess.run([sys.executable, str(ROOT / "cli.py"), "--version"], capture_output=True, text=True)
    assert p.returncode == 0 and "cdrf-bake" in p.stdout


def test_lut_generic_writes_exr_and_json(tmp_path):
    from cdrf_bake.io.lutfile import read_lut
    from cdrf_bake.model.cdrf import reflectance_ndl

    out = tmp_path / "lut.exr"
    p = run("lut", "-o", out, "--size", "65x33", "--sigma-max", "2", "--precision", "float", "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert (info["width"], info["height"], info["channels"], info["v_max"]) == (65, 33, ["Y"], 2.0)
    lut = read_lut(out)
    ndl = -1 + 2 * np.arange(65) / 64
    np.testing.assert_allclose(lut.table[10, :, 0], reflectance_ndl(ndl, 2.0 * 10 / 32), atol=1e-7)
    assert info["max_error"] == pytest.approx(lut.stats.get("max_error", info["max_error"]))


def test_lut_material_with_units(tmp_path):
    from cdrf_bake.io.lutfile import read_lut

    out = tmp_path / "m.exr"
    p = run("lut", "-o", out, "--sigma0", "2.2mm,1.8mm,1.5mm", "--min-radius", "2mm", "--size", "32x16")
    assert p.returncode == 0, p.stderr
    lut = read_lut(out)
    assert lut.v_axis == "curvature" and lut.v_max == 500.0
    np.testing.assert_allclose(lut.sigma0_m, (2.2e-3, 1.8e-3, 1.5e-3), rtol=1e-6)
    assert "curvature in [0, 500] 1/m" in p.stdout


def test_lut_tolerance_reports_chosen_size(tmp_path):
    p = run("lut", "-o", tmp_path / "t.exr", "--tolerance", "5e-3", "--json")
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["max_error"] <= 5e-3 and info["tolerance"] == 5e-3
    assert info["width"] * info["height"] < 256 * 256


def test_lut_report_writes_csv_and_markdown(tmp_path):
    p = run("lut", "--report", tmp_path / "rep", "--report-sizes", "16,32")
    assert p.returncode == 0, p.stderr
    csv = (tmp_path / "rep" / "lut_report.csv").read_text().splitlines()
    assert csv[0] == "size,storage,max_error,rms_error,file_bytes,bake_seconds" and len(csv) == 7
    assert "| 32x32 | half |" in (tmp_path / "rep" / "lut_report.md").read_text()
    assert "| 32x32 | half |" in p.stdout


def test_lut_is_byte_identical_across_runs(tmp_path):
    for name in ("a.exr", "b.exr"):
        assert run("lut", "-o", tmp_path / name, "--size", "64x64").returncode == 0
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()


@pytest.mark.parametrize("args,code", [
    (["lut", "-o", "x.exr", "--sigma0", "2"], 2),              # no unit
    (["lut", "-o", "x.exr", "--sigma0", "2mm", "--profile", "deon-skin"], 2),
    (["lut", "-o", "x.exr", "--profile", "nope"], 2),
    (["lut", "-o", "x.exr", "--size", "1x1"], 2),
    (["lut", "-o", "x.exr", "--sigma-max", "-1"], 2),
    (["lut", "-o", "x.exr", "--tolerance", "1e-5"], 2),           # below half floor
    (["lut", "-o", "x.exr", "--kappa-max", "100"], 2),            # curvature without material
    (["lut"], 2),                                                 # no output
    (["lut", "--report", "r", "--report-sizes", "a,b"], 2),
    (["lut", "--report", "r", "--report-sizes", "1"], 2),
    (["lut", "-o", "x.exr", "--domain", "sphere"], 64),           # usage
    (["frobnicate"], 64),
    (["shader", "--lang", "glsl", "-o", "s.glsl", "--lut", "missing.exr"], 2),
])
def test_bad_input_is_one_line_and_exit_code(tmp_path, args, code):
    assert_one_line_error(run(*args, cwd=tmp_path), code)


def test_unwritable_output_keeps_existing_file(tmp_path):
    target = tmp_path / "ro" / "lut.exr"
    target.parent.mkdir()
    target.write_bytes(b"precious")
    os.chmod(target.parent, 0o555)
    try:
        if os.access(target.parent, os.W_OK):  # root ignores permissions: use a missing folder instead
            p = run("lut", "-o", tmp_path / "missing" / "lut.exr")
        else:
            p = run("lut", "-o", target)
        assert_one_line_error(p, 4)
        assert target.read_bytes() == b"precious"
    finally:
        os.chmod(target.parent, 0o755)


def test_non_exr_lut_is_an_input_error(tmp_path):
    junk = tmp_path / "junk.exr"
    junk.write_text("hello")
    assert_one_line_error(run("shader", "-o", tmp_path / "s.glsl", "--lut", junk), 2)
    assert not (tmp_path / "s.glsl").exists()


def test_progress_only_on_a_terminal():
    import io

    from cdrf_bake.core.progress import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        with Progress("work", 2, stream) as p:
            p.step("a")
            p.step("b")
    assert "work: 2/2 b" in tty.getvalue() and pipe.getvalue() == ""
    Progress.enabled = False
    try:
        quiet = Tty()
        with Progress("work", 1, quiet) as p:
            p.step()
        assert quiet.getvalue() == ""
    finally:
        Progress.enabled = True

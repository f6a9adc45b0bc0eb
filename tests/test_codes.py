"""Every stable error and warning code (cdrf_bake.core.errors) is listed in docs/codes.md and triggered here:
errors through the CLI's ``main`` in-process, and those about the process (a library missing at
start-up, a native crash, a bug: fault injected at interpreter start-up) through the real program
(one line ``cdrf-bake: error[Ennn]: ...``, its exit code),
warnings by the input or call that causes them (the message's ``.code``)."""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import sys
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from helpers import ROOT, assert_one_line_error, run

from cdrf_bake.core.errors import ERRORS, WARNINGS, code_of

SPOT = ROOT / "examples" / "data" / "spot.obj"
SMALL = ("--quality", "draft", "--target-faces", "1200", "--texture-size", "128", "--no-preview", "--formats", "glb",
         "--sigma0", "8cm", "--scales", "0")  # no warning on Spot: errors are then the only line
NOISY = ("--quality", "draft", "--target-faces", "500", "--texture-size", "64", "--no-preview", "--formats", "glb")
EXIT = {"E0": 64, "E1": 2, "E2": 3, "E3": 4, "E4": 5, "E5": 6, "E9": 70}


def _docs_table() -> dict[str, str]:
    text = (ROOT / "docs" / "codes.md").read_text()
    return dict(re.findall(r"^\| `([EW]\d{3})` \| (.+?) \|$", text, re.M))


def test_docs_list_exactly_the_registered_codes():
    assert _docs_table() == {**ERRORS, **WARNINGS}


def test_every_code_in_the_source_is_registered():
    used = set()
    for p in (ROOT / "cdrf_bake").rglob("*.py"):
        text = p.read_text()
        used |= set(re.findall(r'code="([EW]\d{3})"', text)) | set(re.findall(r'warning\("(W\d{3})"', text))
    assert used <= set(ERRORS) | set(WARNINGS), used - set(ERRORS) - set(WARNINGS)


# --- errors: the program's one line ---------------------------------------------------------------

def _site(tmp_path: Path, body: str) -> dict:
    """Environment whose Python runs ``body`` at start-up (a sitecustomize on PYTHONPATH) in the
    supervised bake process only: fault injection without a hook in the product."""
    d = tmp_path / "site"
    d.mkdir()
    (d / "sitecustomize.py").write_text("import os\nif os.environ.get('CDRF_BAKE_SUPERVISED'):\n"
                                        + textwrap.indent(textwrap.dedent(body), "    "))
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(d), os.environ.get("PYTHONPATH", "")])}


def _program(*args, env=None):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "cdrf_bake", *map(str, args)], capture_output=True, text=True,
                          env=env)


def _e001(tmp):
    return run("bake", SPOT, "-o", tmp / "o", "--bogus-flag")


def _e100(tmp):
    return run("bake", SPOT, "-o", tmp / "o", "--lut-size", "7x")


def _e101(tmp):
    return run("bake", tmp / "missing.obj", "-o", tmp / "o")


def _e102(tmp):
    (tmp / "bad.glb").write_bytes(b"glTF\x02\x00\x00\x00" + b"\xff" * 40)
    return run("bake", tmp / "bad.glb", "-o", tmp / "o")


def _e103(tmp):
    (tmp / "nan.obj").write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    return run("bake", tmp / "nan.obj", "-o", tmp / "o")


def _e104(tmp):
    (tmp / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    return run("bake", tmp / "points.obj", "-o", tmp / "o")


def _e105(tmp):
    (tmp / "bake.toml").write_text('texture_sise = 64\n')
    return run("bake", SPOT, "-o", tmp / "o", "--config", tmp / "bake.toml")


def _e106(tmp):
    (tmp / "far.bin").write_bytes(bytes(36))
    (tmp / "in").mkdir()
    (tmp / "in" / "tri.gltf").write_text(json.dumps({"asset": {"version": "2.0"},
                                                     "buffers": [{"uri": "../far.bin", "byteLength": 36}]}))
    return run("bake", tmp / "in" / "tri.gltf", "-o", tmp / "o")


def _e107(tmp):
    return run("view", tmp, "--screenshot", tmp / "a.png")  # a folder without manifest.json


def _baked(tmp):
    # --no-cache: a cached bake stage would keep the fault-injection triggers (E501, E900) from running it
    p = run("bake", SPOT, "-o", tmp / "o", *SMALL, "--no-cache")
    assert p.returncode == 0, p.stderr
    return tmp / "o"


def _e201(tmp):
    """A stand-in browser that posts the error a page without WebGL2 would (tests/test_view.py has the real page)."""
    fake = tmp / "fake-browser"
    fake.write_text(f"#!{sys.executable}\nimport sys, urllib.request\nurllib.request.urlopen(urllib.request.Request("
                    "sys.argv[-1] + 'error', data=b'no WebGL2', method='POST'))\n")
    fake.chmod(0o755)
    env = {**os.environ, "CDRF_BAKE_CHROMIUM": str(fake)}
    return _program("view", _baked(tmp), "--screenshot", tmp / "a.png", "--size", "64x64", env=env)


def _e302(tmp):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        return run("view", _baked(tmp), "--port", str(s.getsockname()[1]))


def _e200(tmp):
    env = _site(tmp, "import sys\nsys.modules['embreex'] = None  # as if not installed\n")
    return _program("bake", SPOT, "-o", tmp / "o", *SMALL, env=env)


def _e300(tmp):
    (tmp / "file").write_text("a file, not a folder")
    return run("bake", SPOT, "-o", tmp / "file" / "o", *SMALL)


def _e301(tmp):
    from cdrf_bake.pipeline.outdir import lock_path

    out = tmp / "o"
    fd = os.open(lock_path(out), os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        p = run("bake", SPOT, "-o", out, *SMALL, "--lock-timeout", "0")
    finally:
        os.close(fd)
    p.stderr = p.stderr.splitlines()[-1] + "\n"  # after the one "waiting for ..." line
    return p


def _e108(tmp):
    (tmp / "b.toml").write_text(f'[[asset]]\ninput = "{SPOT}"\n')
    return run("batch", tmp / "b.toml", "--scheduler", "udp://nowhere")


def _e501(tmp):
    env = _site(tmp, """
        import signal
        import cdrf_bake.pipeline.stages as p
        def crash(*a, **k):
            os.kill(os.getpid(), signal.SIGSEGV)
        p._bake = crash
    """)
    p = _program("bake", SPOT, "-o", tmp / "o", *SMALL, env=env)
    assert "stage bake:" in p.stderr and "SIGSEGV" in p.stderr, p.stderr
    assert not (tmp / "o").exists() and sorted(x.name for x in tmp.iterdir()) == [".o.cdrf-lock", "site"]
    return p


def _e900(tmp):
    env = _site(tmp, """
        import cdrf_bake.pipeline.stages as p
        def bug(*a, **k):
            raise RuntimeError("a bug")
        p._bake = bug
    """)
    p = _program("bake", SPOT, "-o", tmp / "o", *SMALL, env=env)
    assert "internal error: RuntimeError: a bug" in p.stderr
    return p


def _env_map(tmp, name, rgb=None, raw=None):
    """A --env map of the preview (E109-E112): checked before the asset is read, so none is needed."""
    if raw is not None:
        (tmp / name).write_bytes(raw)
    else:
        from cdrf_bake.io.exr import write_exr

        write_exr(tmp / name, {c: rgb[..., i].astype(np.float32) for i, c in enumerate("RGB")}, {}, precision="float")
    return run("preview", tmp / "no-asset", "-o", tmp / "p.png", "--env", tmp / name)


def _e109(tmp):
    return _env_map(tmp, "junk.hdr", raw=b"not a radiance file")


def _e110(tmp):
    return _env_map(tmp, "square.exr", np.ones((4, 4, 3)))


def _e111(tmp):
    return _env_map(tmp, "nan.exr", np.full((4, 8, 3), np.nan))


def _e112(tmp):
    return _env_map(tmp, "neg.exr", -np.ones((4, 8, 3)))


CLI_ERRORS = {"E001": _e001, "E100": _e100, "E101": _e101, "E102": _e102, "E103": _e103, "E104": _e104,
              "E105": _e105, "E106": _e106, "E107": _e107, "E108": _e108, "E109": _e109, "E110": _e110, "E111": _e111, "E112": _e112, "E200": _e200, "E201": _e201, "E300": _e300, "E301": _e301,
              "E302": _e302, "E501": _e501, "E900": _e900}


@pytest.mark.parametrize("code", sorted(CLI_ERRORS))
def test_error_code_on_the_command_line(tmp_path, code):
    p = CLI_ERRORS[code](tmp_path)
    assert_one_line_error(p, EXIT[code[:2]])
    assert f"error[{code}]: " in p.stderr, p.stderr


def test_e400_shader_error():
    from cdrf_bake.render import reference
    from cdrf_bake.core.errors import ShaderError

    with pytest.raises(ShaderError) as e:
        reference.hlsl_to_glsl("float4 main() : SV_Target { return undeclared_thing; }")
    assert e.value.code == "E400" and e.value.exit_code == 5


def test_e500_native_crash_in_a_worker():
    from cdrf_bake.core.errors import NativeCrash
    from cdrf_bake.core.isolate import run_isolated

    with pytest.raises(NativeCrash) as e:
        run_isolated(os.abort, stage="unwrap", library="xatlas")
    assert e.value.code == "E500" and str(e.value).startswith("unwrap: xatlas crashed (SIGABRT)")


def test_every_error_code_has_a_trigger():
    assert set(CLI_ERRORS) | {"E400", "E500", "E502"} == set(ERRORS)  # E502: tests/test_batch_limits.py


# --- warnings -----------------------------------------------------------------------------------

def _load_warnings(path):
    from cdrf_bake.io.meshes import LoadOptions, load

    return load(path, LoadOptions()).info.warnings


def _w100(tmp):
    return ["a message nobody coded"]  # what code_of gives an uncoded string: the fallback


def _w101(tmp):
    v, f = trimesh.creation.icosphere(1).vertices * 150, trimesh.creation.icosphere(1).faces  # 300 m across
    trimesh.Trimesh(v, f).export(tmp / "big.obj")
    return _load_warnings(tmp / "big.obj")


def _w102(tmp):
    trimesh.Scene([trimesh.creation.box(), trimesh.PointCloud(np.random.default_rng(0).random((10, 3)))]).export(
        tmp / "points.glb")
    return _load_warnings(tmp / "points.glb")


def _w103(tmp):
    (tmp / "nanuv.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt nan 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    return _load_warnings(tmp / "nanuv.obj")


def _w104(tmp):
    (tmp / "ref.usda").write_text(textwrap.dedent("""\
        #usda 1.0
        (
            metersPerUnit = 1
        )
        def Mesh "tri" (
            references = @missing_file.usda@
        )
        {
            int[] faceVertexCounts = [3]
            int[] faceVertexIndices = [0, 1, 2]
            point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
        }
        """))
    return _load_warnings(tmp / "ref.usda")


def _w105(tmp):
    (tmp / "tex.obj").write_text("mtllib /etc/cdrf-bake-absent.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    return _load_warnings(tmp / "tex.obj")


def _w106(tmp):
    """A textured material on a mesh without UVs: its texture cannot be sampled, its factors are kept."""
    from PIL import Image

    box = trimesh.creation.box((0.02, 0.02, 0.02))
    box.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
        name="m1", baseColorTexture=Image.new("RGB", (4, 4), (200, 10, 10))))
    (tmp / "box.glb").write_bytes(trimesh.Scene([box]).export(file_type="glb"))
    return _load_warnings(tmp / "box.glb")


def _w107(tmp):
    """An OBJ whose normals include a zero vector: its normals are not used."""
    (tmp / "zero.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 0\nvn 0 0 1\nvn 1 0 0\n"
                                  "f 1//2 2//2 3//2\nf 1//1 3//3 4//3\n")
    return _load_warnings(tmp / "zero.obj")


def _w110(tmp):
    from cdrf_bake.geometry.curvature import CurvatureOptions, curvature

    s = trimesh.creation.icosphere(1)
    return curvature(s.vertices, s.faces, CurvatureOptions(scales=(0.0, 0.01))).warnings  # balls far below an edge


def _mesh_with_uvs():
    from cdrf_bake.core.mesh import Mesh

    s = trimesh.creation.icosphere(2)
    return Mesh(np.asarray(s.vertices, np.float64), np.asarray(s.faces, np.int64),
                np.zeros((len(s.faces), 3, 2)))


def _w120(tmp):
    from cdrf_bake.geometry.simplify import SimplifyOptions, simplify

    return simplify(_mesh_with_uvs(), SimplifyOptions(simplifier="fast", target_faces=100)).stats.warnings


def _w130(tmp):
    from cdrf_bake.geometry.unwrap import UnwrapOptions, unwrap

    return unwrap(_mesh_with_uvs(), UnwrapOptions(method="keep", resolution=64)).stats.warnings  # all UVs at 0


def _w140(tmp):
    from cdrf_bake.geometry.bake import _warnings

    uv = np.full((4, 3, 2), 0.5)
    uv[0] = 1.5
    return _warnings(uv, 10, 0, 0, 10, 1e-3, "ray")


def _w150(tmp):
    from cdrf_bake.io.textures import write_curvature_exr

    image = np.full((8, 8, 1), 1e5, np.float32)  # 1/m: a 10 µm radius, beyond half floats
    return write_curvature_exr(tmp / "c.exr", image, np.ones((8, 8), bool), (0.0,), precision="half")


def _w160(tmp):
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    return resolve(BakeConfig(material="chicken1")).material_warnings


def _w165(tmp):
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve

    return resolve(BakeConfig(profile="skin1", outputs="assets,textures,lut,shaders")).material_warnings


def _w170(tmp, monkeypatch):
    import cdrf_bake.pipeline.budget as Q
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve
    from cdrf_bake.pipeline.run import _Run, _stages
    from cdrf_bake.pipeline.stages import Stages

    # a budget below what the largest texture reaches (a two-rung ladder keeps it quick): every rung
    # measured, the best one kept
    monkeypatch.setattr(Q, "TEXTURE_LADDER", ((64, 1), (128, 1)))
    monkeypatch.setattr(Q, "NORMAL_MAP_LADDER", (64, 128))  # the normal map's, which the budget sizes too
    s = trimesh.creation.icosphere(3)
    trimesh.Trimesh(s.vertices * 0.05, s.faces).export(tmp / "ball.obj")
    plan = resolve(BakeConfig(quality="draft", target_faces=300, sigma0="4mm", error_budget="1e-9", preview=False,
                              texture_size=64))
    run = _Run(None, None)
    _stages(tmp / "ball.obj", tmp, plan, run, Stages(tmp / "ball.obj"))
    return [w for w in run.warnings if "error-budget" in w]


def _w175(tmp):
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve
    from cdrf_bake.pipeline.stages import normal_warnings

    # a CAD part baked with --crease-angle off: the truth splits its 700 folded edges, the asset does not
    plan = resolve(BakeConfig(crease_angle="off"))
    asset = {"normals_from": "fitted", "crease_angle_deg": None, "sharp_edges": 0, "split_vertices": 0}
    truth = {"normals_from": "crease", "crease_angle_deg": 44.0, "sharp_edges": 700, "split_vertices": 680}
    assert normal_warnings({"geometric_p99": 0.2}, plan, asset, truth, (12946, 12946)) == []
    return normal_warnings({"geometric_p99": 0.48}, plan, asset, truth, (12946, 12946))


def _w180(tmp):
    from cdrf_bake.physics import fit as F

    # data from a two-Gaussian truth that one Gaussian cannot fit, with a brightness that varies by radius
    radii = (1e-3, 2e-3, 4e-3, 8e-3)
    ref = F.synthetic_reference((2e-3,) * 3, radii, bins=30)
    values = [v * (1.5 if k == 0 else 1.0) for k, v in enumerate(ref.values)]
    return F.fit(dataclasses.replace(ref, values=tuple(values))).warnings


def _w190(tmp):
    from types import SimpleNamespace

    from cdrf_bake.analysis.visibility import faint_warnings, visibility

    info = SimpleNamespace(bbox_min=[-0.5] * 3, bbox_max=[0.5] * 3)
    return faint_warnings(visibility(np.full(100, 0.004), "line"), info)  # 2 mm on a 0.5 m sphere


def _w200(tmp):
    from cdrf_bake.pipeline.jobs import choose_jobs

    choice = choose_jobs([("scan", 10_000_000, "header"), ("bunny", 69_451, "header")], 2, 8 * 2**30, given=2)
    return [choice.warning]


WARNING_TRIGGERS = {"W100": _w100, "W101": _w101, "W102": _w102, "W103": _w103, "W104": _w104, "W105": _w105, "W106": _w106, "W107": _w107, "W110": _w110,
                    "W120": _w120, "W130": _w130, "W140": _w140, "W150": _w150, "W160": _w160, "W165": _w165, "W170": _w170,
                    "W175": _w175, "W180": _w180, "W190": _w190, "W200": _w200}


def test_every_warning_code_has_a_trigger():
    assert set(WARNING_TRIGGERS) == set(WARNINGS)


@pytest.mark.parametrize("code", sorted(WARNING_TRIGGERS))
def test_warning_code(tmp_path, monkeypatch, code):
    trigger = WARNING_TRIGGERS[code]
    warnings = trigger(tmp_path, monkeypatch) if code == "W170" else trigger(tmp_path)
    assert warnings, code
    assert [code_of(w) for w in warnings] == [code] * len(warnings), [(code_of(w), str(w)) for w in warnings]


def test_warnings_carry_their_code_to_stderr_json_and_the_manifest(tmp_path):
    """Spot at metre scale with marble's millimetre scales (W110), its UVs kept by the simplifier (W120:
    seam vertices locked, budget not reached) in a 64² atlas (W130), its 576 faces too coarse for its
    normals (W175: geometric p99 0.72), as a user sees it."""
    p = run("bake", SPOT, "-o", tmp_path / "o", *NOISY)
    lines = [x for x in p.stderr.splitlines() if x]
    assert p.returncode == 0 and len(lines) == 5, p.stderr
    assert lines[0].startswith("cdrf-bake: warning[W110]: curvature: ")  # one line for all scales
    assert lines[1].startswith("cdrf-bake: warning[W120]: 572 vertices on UV seams")
    assert lines[3].startswith("cdrf-bake: warning[W130]: 44 charts fit one 64² atlas only")  # 2 relaid faces
    assert lines[4].startswith("cdrf-bake: warning[W175]: the asset's normals shade far") and "too coarse" in lines[4]
    codes = ["W110"] + ["W120"] * 2 + ["W130", "W175"]
    p = run("bake", SPOT, "-o", tmp_path / "j", *NOISY, "--json")
    events = [json.loads(x) for x in p.stdout.splitlines()]
    assert [e["code"] for e in events if e["event"] == "warning"] == codes
    m = json.loads((tmp_path / "j" / "manifest.json").read_text())
    assert [w["code"] for w in m["warnings"]] == codes and p.stderr == ""

"""The content-hash stage cache (cdrf_bake.pipeline.cache) and the up-to-date check of bake."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from helpers import SPOT, run
from helpers import SPOT_SMALL as SMALL
COMPUTED = ("load", "curvature", "simplify", "unwrap", "bake", "normal_map", "lut", "measure")


def bake(out, *extra, cache_dir=None):
    """(done event, cached stages by the stage events) of a --json bake."""
    args = ["bake", SPOT, "-o", out, *SMALL, *extra, "--json"]
    if cache_dir is not None:
        args += ["--cache-dir", cache_dir]
    p = run(*args)
    assert p.returncode == 0, p.stderr
    events = [json.loads(line) for line in p.stdout.splitlines()]
    return events[-1], *stages(events)


def mtimes(folder: Path) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in [folder, *folder.iterdir()]}


def stages(events) -> tuple[list, list]:
    """(cached, ran): the stages a --json bake's events report done from the cache and computed."""
    done = [e for e in events if e.get("event") == "stage" and e["status"] == "done"]
    return [e["stage"] for e in done if e["cached"]], [e["stage"] for e in done if not e["cached"]]


@pytest.fixture
def baked(spot_bake, tmp_path):
    """The session's bake of Spot at SMALL with a fresh cache (conftest.spot_bake), copied here."""
    shared_out, shared_cache, events = spot_bake
    cached, ran = stages(events)
    assert cached == [] and ran == [*COMPUTED, "export", "shaders", "preview"]
    out, cache = tmp_path / "out", tmp_path / "cache"
    shutil.copytree(shared_out, out)
    shutil.copytree(shared_cache, cache)
    return out, cache


def test_unchanged_rerun_does_no_work_and_says_so(baked):
    out, cache = baked
    before = mtimes(out)
    done, cached, ran = bake(out, cache_dir=cache)
    assert done["up_to_date"] is True and ran == [] and cached == []  # no stage even started
    assert mtimes(out) == before  # OUTDIR not touched: a build system sees nothing new
    p = run("bake", SPOT, "-o", out, *SMALL, "--cache-dir", cache)
    assert p.returncode == 0 and p.stdout.startswith("up to date: ") and "no stage ran" in p.stdout
    # the same lengths written differently are the same stage options (keys come from resolved values);
    # the manifest records the text as given, so the run itself is not "up to date"
    done, cached, ran = bake(out, "--sigma0", "2.165mm,1.747mm,1.465mm", cache_dir=cache)
    assert cached == ["load", "simplify", "unwrap"], cached  # not marble's fitted values exactly
    done, cached, ran = bake(out, "--sigma0", "0.2165cm,1747um,0.001465m", cache_dir=cache)
    assert done["up_to_date"] is False and cached == [*COMPUTED, "shaders"] and ran == ["export", "preview"]


def test_one_changed_option_reruns_only_what_depends_on_it(baked):
    out, cache = baked
    # formats: only export writes anything new
    done, cached, ran = bake(out, "--formats", "glb,usda", cache_dir=cache)
    assert ran == ["export"] and cached == [*COMPUTED, "shaders", "preview"]
    assert "usd" in done["outputs"]
    # the preview light: only the preview
    done, cached, ran = bake(out, "--formats", "glb,usda", "--light-dir", "1,0.5,1", cache_dir=cache)
    assert ran == ["preview"], ran
    # the face budget: simplify and everything downstream; load and curvature (of the source) are reused
    done, cached, ran = bake(out, "--target-faces", "400", cache_dir=cache)
    assert cached == ["load", "curvature"] and ran == ["simplify", "unwrap", "bake", "normal_map", "lut", "measure", "export",
                                                      "shaders", "preview"], (cached, ran)
    # the texture size: unwrap (the atlas resolution) and downstream
    done, cached, ran = bake(out, "--texture-size", "128", cache_dir=cache)
    assert cached == ["load", "curvature", "simplify"], cached


def test_outputs_from_the_cache_are_the_computed_bytes(baked, tmp_path):
    out, cache = baked
    other = tmp_path / "other"
    done, cached, ran = bake(other, cache_dir=cache)
    assert cached == list(COMPUTED) and ran == ["export", "shaders", "preview"]
    fresh = tmp_path / "fresh"
    bake(fresh, "--no-cache")
    for name in ("spot.glb", "curvature.exr", "lut.exr", "cdrf.glsl", "preview.png"):
        assert (other / name).read_bytes() == (out / name).read_bytes() == (fresh / name).read_bytes(), name


def test_a_file_edited_in_outdir_is_rebaked(baked):
    out, cache = baked
    good = (out / "lut.exr").read_bytes()
    (out / "lut.exr").write_bytes(b"edited")
    done, cached, ran = bake(out, cache_dir=cache)
    assert done["up_to_date"] is False and "export" in ran and "shaders" in cached
    assert (out / "lut.exr").read_bytes() == good


def test_changed_input_and_damaged_cache(baked, tmp_path):
    out, cache = baked
    entries = sorted(cache.glob("*.pkl"))
    assert len(entries) >= len(COMPUTED)
    for e in entries:
        e.write_bytes(b"not a pickle")  # a damaged entry is a miss, never an error
    other = tmp_path / "other"
    done, cached, ran = bake(other, cache_dir=cache)
    assert cached == [] and (other / "spot.glb").read_bytes() == (out / "spot.glb").read_bytes()
    # the same file content under another name shares the stage results; different bytes do not
    copy = tmp_path / "copy.obj"
    shutil.copy(SPOT, copy)
    p = run("bake", copy, "-o", tmp_path / "c", *SMALL, "--cache-dir", cache, "--json")
    events = [json.loads(line) for line in p.stdout.splitlines()]
    assert [e["stage"] for e in events if e.get("event") == "stage" and e.get("cached")] == list(COMPUTED)
    with open(copy, "a") as f:
        f.write("# a comment changes the bytes\n")
    p = run("bake", copy, "-o", tmp_path / "c", *SMALL, "--cache-dir", cache, "--json")
    events = [json.loads(line) for line in p.stdout.splitlines()]
    assert not [e for e in events if e.get("event") == "stage" and e.get("cached")]


def test_keys_and_gltf_fingerprint(tmp_path):
    from cdrf_bake.pipeline.cache import StageCache, input_fingerprint, key

    assert key("a", 0.004) == key("a", 0.004) != key("a", 0.0040000001)
    gltf = tmp_path / "m.gltf"
    gltf.write_text(json.dumps({"asset": {"version": "2.0"}, "buffers": [{"uri": "m.bin", "byteLength": 4}]}))
    (tmp_path / "m.bin").write_bytes(b"\0\0\0\0")
    a = input_fingerprint(gltf)
    (tmp_path / "m.bin").write_bytes(b"\0\0\0\1")
    assert input_fingerprint(gltf) != a  # the buffer is part of the input
    # a USD layer's references are part of it too
    (tmp_path / "part.usda").write_text('#usda 1.0\ndef Mesh "m" {\n    point3f[] points = [(0, 0, 0)]\n}\n')
    (tmp_path / "root.usda").write_text('#usda 1.0\ndef Xform "r" (\n    references = @part.usda@</m>\n)\n{\n}\n')
    r = input_fingerprint(tmp_path / "root.usda")
    (tmp_path / "part.usda").write_text('#usda 1.0\ndef Mesh "m" {\n    point3f[] points = [(1, 0, 0)]\n}\n')
    r2 = input_fingerprint(tmp_path / "root.usda")
    assert r2 != r
    (tmp_path / "unrelated.txt").write_text("x")
    assert input_fingerprint(tmp_path / "root.usda") == r2  # only what the layer pulls in counts
    c = StageCache(tmp_path / "c", max_bytes=3000)
    for k in range(5):
        c.put(f"k{k}", bytes(1000))
        os.utime(c.folder / f"k{k}.pkl", (k + 1, k + 1))
    assert c.get("k4") == (True, bytes(1000))
    total = sum(p.stat().st_size for p in c.folder.glob("*.pkl"))
    assert total <= 3000 and not c.get("k0")[0]  # the least recently used went first


def test_no_cache_computes_and_writes_everything(baked):
    out, cache = baked
    (out / "mine.txt").write_text("mine")
    done, cached, ran = bake(out, "--no-cache")
    assert done["up_to_date"] is False and cached == [] and ran == [*COMPUTED, "export", "shaders", "preview"]
    m = json.loads((out / "manifest.json").read_text())
    assert sorted(p.name for p in out.iterdir()) == sorted([o["file"] for o in m["outputs"].values()]
                                                           + ["manifest.json", "mine.txt"])


def test_gltf_buffers_are_inputs_of_the_cache_and_the_depfile(tmp_path):
    """A .gltf's geometry lives in its .bin: the depfile names it and a changed .bin rebakes."""
    import struct

    import trimesh

    for name, data in trimesh.creation.icosphere(3, radius=0.05).export(file_type="gltf").items():
        (tmp_path / ("ball.gltf" if name.endswith(".gltf") else name)).write_bytes(data)
    bins = sorted(p for p in tmp_path.iterdir() if p.suffix == ".bin")
    assert len(bins) == 2  # trimesh writes indices and positions apart
    args = ("bake", tmp_path / "ball.gltf", "-o", tmp_path / "o", *SMALL, "--sigma0", "5mm", "--cache-dir",
            tmp_path / "c", "--depfile", tmp_path / "o.d")
    assert run(*args).returncode == 0
    assert all(str(b) in (tmp_path / "o.d").read_text() for b in bins)
    assert run(*args).stdout.startswith("up to date")
    data = bytearray(bins[1].read_bytes())
    data[-4:] = struct.pack("<f", 0.0123)  # the last vertex's z moves
    assert bytes(data) != bins[1].read_bytes()
    bins[1].write_bytes(bytes(data))
    p = run(*args)
    assert p.returncode == 0 and not p.stdout.startswith("up to date") and "cached" not in p.stdout, p.stdout


def test_keys_hash_the_code_of_every_stage_and_the_shaders():
    """A change to any stage's code must miss the cache: the hashed files are the whole package's
    modules (the CLI shells aside) and the shader templates -- not only the cache module's folder."""
    from cdrf_bake.pipeline.cache import stage_files

    root = Path(__file__).resolve().parents[1]
    names = {p.resolve().relative_to(root).as_posix() for p in stage_files()}
    for needed in ("cdrf_bake/geometry/transfer.py", "cdrf_bake/geometry/curvature.py", "cdrf_bake/io/gltf.py",
                   "cdrf_bake/model/lut.py", "cdrf_bake/pipeline/stages.py", "shaders/asset.frag"):
        assert needed in names
    assert not any(n.startswith("cdrf_bake/cli/") for n in names)
    assert "cdrf_bake/pipeline/batch.py" not in names
    assert len(names) >= len(list((root / "cdrf_bake").rglob("*.py"))) - len(list((root / "cdrf_bake" / "cli").rglob("*.py"))) - 5

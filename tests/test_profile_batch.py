"""``profile`` in a config file or batch manifest: a FIT.json named relative to that file (a built-in name is
no path), a batch bake of it, and the file carried to a cluster worker (cdrf_bake.pipeline.cluster's
payload and mirror, as a --lut table is) with its #MODEL kept."""

from __future__ import annotations

import json

from helpers import SPOT, run
from cdrf_bake.model.cdrf import Profile
from cdrf_bake.pipeline import batch as B
from cdrf_bake.pipeline import cluster as C
from cdrf_bake.pipeline.options import from_mapping

MODEL = Profile("two", (0.01, 0.04), ((0.5, 0.5), (0.8, 0.2), (1.0, 0.0)))


def _fit(folder):
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "fit.json"
    path.write_text(json.dumps({"profiles": {"two": MODEL.to_dict()}, "best": "two"}))
    return path


def test_a_relative_fit_is_relative_to_its_file_and_a_name_is_no_path(tmp_path):
    got = from_mapping({"profile": "fits/fit.json#two"}, "config x", folder=tmp_path)
    assert got["profile"] == f"{tmp_path}/fits/fit.json#two"
    assert from_mapping({"profile": "deon-skin"}, "config x", folder=tmp_path)["profile"] == "deon-skin"


def test_a_batch_bakes_the_manifests_fit(tmp_path):
    fit = _fit(tmp_path / "fits")
    manifest = tmp_path / "batch.toml"
    manifest.write_text('[defaults]\nquality = "draft"\ntexture_size = 64\ntarget_faces = 500\nformats = "glb"\n'
                        f'preview = false\n\n[[asset]]\nname = "cow"\ninput = "{SPOT}"\n'
                        'profile = "fits/fit.json#two"\n')
    p = run("batch", manifest, "-o", tmp_path / "out", "-j", "1", "--json")
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "out" / "cow" / "manifest.json").read_text())
    assert m["options"]["profile"]["path"] == str(fit) and m["stats"]["lut"]["v_axis"] == "curvature"
    assert Profile.from_dict(m["options"]["profile"]["model"]) == MODEL


def test_the_fit_travels_to_a_worker_with_its_model_name(tmp_path, monkeypatch):
    fit = _fit(tmp_path / "proj" / "fits")
    monkeypatch.chdir(tmp_path / "proj")
    asset = B.Asset("a", SPOT, tmp_path / "out", options={"profile": "fits/fit.json#two"})
    spec, blobs = C.payload(asset)
    carried = dict(spec["files"])
    assert str(fit.resolve()) in carried and blobs[carried[str(fit.resolve())]] == fit.read_bytes()
    root = str(tmp_path / "mirror")
    mirrored = C._mirrored_options(spec["options"], root)
    assert mirrored["profile"] == root + str(fit) + "#two"
    # a built-in name carries nothing and stays as it is
    spec, _ = C.payload(B.Asset("b", SPOT, tmp_path / "out", options={"profile": "deon-skin"}))
    assert len(spec["files"]) == 1 and C._mirrored_options(spec["options"], root)["profile"] == "deon-skin"

"""End to end on the real meshes in ../shared/corpus: load, repair, curvature; numbers from MANIFEST.tsv."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from corpus import CORPUS, corpus_files  # noqa: E402

pytestmark = pytest.mark.skipif(not CORPUS.is_dir(), reason="corpus not beside the checkout")


def manifest():
    with open(CORPUS / "MANIFEST.tsv", newline="") as fh:
        return {row["local_filename"]: row for row in csv.DictReader(fh, delimiter="\t")}


def test_every_corpus_mesh_gives_finite_curvature_or_an_input_error():
    """The issue's "no NaN or inf on any corpus mesh", at the finest scale and 1 % of the diagonal."""
    from cdrf_bake.geometry.curvature import CurvatureOptions, curvature
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.io.meshes import LoadOptions
    from cdrf_bake.geometry.repair import load_and_repair

    files = corpus_files()
    assert len(files) >= 20
    done, refused = [], []
    for path in files:
        units = "mm" if "unitsmm" in path.name else "m"
        try:
            _, rep = load_and_repair(path, LoadOptions(units=units))
        except InputError as e:
            assert str(path.name) in str(e)
            refused.append(path.name)
            continue
        m = rep.mesh
        res = curvature(m.vertices, m.faces, CurvatureOptions(scales=(0.0, 0.01 * m.bbox_diagonal)))
        for arr in (res.mean_curvature, res.k1, res.k2, res.normals):
            assert np.isfinite(arr).all(), path.name
        assert (res.k1 >= res.k2).all(), path.name
        done.append(path.name)
    assert refused == ["utf8mangled_duck.glb"], refused  # the one corrupt file, and only it


def test_manifest_counts_and_convex_sign():
    """Loaded face counts match MANIFEST.tsv; closed scans come out with outward normals (H > 0 mostly)."""
    from cdrf_bake.geometry.curvature import curvature
    from cdrf_bake.geometry.repair import load_and_repair

    rows = manifest()
    for name in ("igl_bunny.off", "lm_dragon.obj", "keenan_bob/bob_tri.obj"):
        loaded, rep = load_and_repair(CORPUS / name)
        assert loaded.info.faces == int(rows[name]["face_count"]), name
        h = curvature(rep.mesh.vertices, rep.mesh.faces).mean_curvature[:, 0]
        assert np.median(h) > 0, name  # closed, outward: more convex than concave

"""End to end on the real meshes in ../shared/corpus: load, repair, curvature; numbers from MANIFEST.tsv."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from corpus import CORPUS, corpus_files  # noqa: E402

pytestmark = pytest.mark.skipif(not CORPUS.is_dir(), reason="corpus not beside the checkout")


def manifest():
    with open(CORPUS / "MANIFEST.tsv", newline="") as fh:
        return {row["local_filename"]: row for row in csv.DictReader(fh, delimiter="\t")}


@pytest.fixture(scope="module")
def corpus_curvature():
    """Every corpus mesh loaded (default units, mm where the name says so), repaired and its curvature
    measured at the finest scale and 1 % of the diagonal, once for this module: path name ->
    (LoadResult, RepairResult, CurvatureResult), or the InputError it was refused with."""
    from cdrf_bake.geometry.curvature import CurvatureOptions, curvature
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.io.meshes import LoadOptions
    from cdrf_bake.geometry.repair import load_and_repair

    out = {}
    for path in corpus_files():
        units = "mm" if "unitsmm" in path.name else "m"
        try:
            loaded, rep = load_and_repair(path, LoadOptions(units=units))
        except InputError as e:
            out[path.relative_to(CORPUS).as_posix()] = e
            continue
        m = rep.mesh
        out[path.relative_to(CORPUS).as_posix()] = (
            loaded, rep, curvature(m.vertices, m.faces, CurvatureOptions(scales=(0.0, 0.01 * m.bbox_diagonal))))
    return out


def test_every_corpus_mesh_gives_finite_curvature_or_an_input_error(corpus_curvature):
    """The issue's "no NaN or inf on any corpus mesh", at the finest scale and 1 % of the diagonal."""
    from cdrf_bake.core.errors import InputError

    assert len(corpus_curvature) >= 20
    refused = []
    for name, got in corpus_curvature.items():
        if isinstance(got, InputError):
            assert Path(name).name in str(got)
            refused.append(Path(name).name)
            continue
        res = got[2]
        for arr in (res.mean_curvature, res.k1, res.k2, res.normals):
            assert np.isfinite(arr).all(), name
        assert (res.k1 >= res.k2).all(), name
    assert refused == ["utf8mangled_duck.glb"], refused  # the one corrupt file, and only it


def test_manifest_counts_and_convex_sign(corpus_curvature):
    """Loaded face counts match MANIFEST.tsv; closed scans come out with outward normals (H > 0 mostly).
    The finest-scale H is the first column of the module's curvature (the same numbers as a
    finest-only run: each scale is fitted on its own)."""
    rows = manifest()
    for name in ("igl_bunny.off", "lm_dragon.obj", "keenan_bob/bob_tri.obj"):
        loaded, _, res = corpus_curvature[name]
        assert loaded.info.faces == int(rows[name]["face_count"]), name
        h = res.mean_curvature[:, 0]
        assert np.median(h) > 0, name  # closed, outward: more convex than concave

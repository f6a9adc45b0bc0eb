"""Where the shared corpus of real meshes is: $CDRF_CORPUS, ../shared/corpus beside the
checkout, or /work/shared/corpus (a clone elsewhere on these machines still finds it); and its
mesh files."""

from __future__ import annotations

import os
from pathlib import Path

_CANDIDATES = [Path(p) for p in (os.environ.get("CDRF_CORPUS"),) if p] + [
    Path(__file__).resolve().parents[2] / "shared" / "corpus",
    Path("/work/shared/corpus"),
]
CORPUS = next((p for p in _CANDIDATES if (p / "MANIFEST.tsv").is_file()), _CANDIDATES[0])
MESH_SUFFIXES = {".obj", ".ply", ".stl", ".off", ".gltf", ".glb", ".usd", ".usda", ".usdc", ".usdz"}


def corpus_files():
    if not CORPUS.is_dir():
        return []
    return sorted(p for p in CORPUS.rglob("*") if p.suffix.lower() in MESH_SUFFIXES)

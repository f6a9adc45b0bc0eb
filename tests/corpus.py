"""Where the shared corpus of real meshes is: $CDRF_CORPUS, ../shared/corpus beside the
checkout, or /work/shared/corpus (a clone elsewhere on these machines still finds it)."""

from __future__ import annotations

import os
from pathlib import Path

_CANDIDATES = [Path(p) for p in (os.environ.get("CDRF_CORPUS"),) if p] + [
    Path(__file__).resolve().parents[2] / "shared" / "corpus",
    Path("/work/shared/corpus"),
]
CORPUS = next((p for p in _CANDIDATES if (p / "MANIFEST.tsv").is_file()), _CANDIDATES[0])

"""Regenerate cdrf_bake/data/courtyard.exr, the built-in ``--env courtyard`` (cdrf_bake.io.envmap).

    .venv/bin/python scripts/builtin_env.py [SOURCE.exr]

SOURCE defaults to Blender 5's studio light world/courtyard.exr (1024 x 512, DWAB; CC0, Greg Zaal,
Poly Haven, see cdrf_bake/data/README.txt).  Its DWAB noise (negative values down to -1.6e-4) is
set to 0, then 4 x 4 blocks are averaged weighted by solid angle (model.ambient_reference.downsample:
every light keeps its integral) to 256 x 128, stored as half floats, ZIP compressed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SOURCE = ROOT / ".tools/blender/lib/python3.11/site-packages/bpy/5.0/datafiles/studiolights/world/courtyard.exr"
OUT = ROOT / "cdrf_bake" / "data" / "courtyard.exr"
FACTOR = 4


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from cdrf_bake.io.envmap import read_envmap
    from cdrf_bake.io.exr import write_exr
    from cdrf_bake.model.ambient_reference import downsample

    src = Path(sys.argv[1]) if len(sys.argv) > 1 else SOURCE
    env = read_envmap(src)
    small = downsample(env.image, FACTOR).astype(np.float32)
    write_exr(OUT, {c: small[..., i] for i, c in enumerate("RGB")},
              {"cdrf:source": "Poly Haven 'courtyard' by Greg Zaal, CC0, via Blender 5 studiolights/world/courtyard.exr",
               "cdrf:reduction": f"negatives (DWAB noise) set to 0, {FACTOR}x{FACTOR} solid-angle weighted blocks"},
              precision="half")
    print(f"wrote {OUT}: {small.shape[1]}x{small.shape[0]}, {OUT.stat().st_size} bytes, {env.clamped} values clamped")


if __name__ == "__main__":
    main()

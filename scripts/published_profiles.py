"""How published real-time skin profiles and ours fit the simulated spheres of a preset (flat normalization).

Penner's pre-integrated skin and NVIDIA FaceWorks shade with d'Eon and Luebke's six-Gaussian skin profile
pre-integrated over a ring; Unity HDRP's default skin is Burley's diffusion with d = 0.757 / 0.325 / 0.202 mm
(tests/data/hdrp_skin.asset).  Each is evaluated as a material table (no fit: its published widths), times
the flat albedo Rd, on the spheres scripts/fit_presets.py fitted, beside the preset's one Gaussian and its
best fitted model.  Usage: python scripts/published_profiles.py [NAME ...] (default skin1 skin2 marble);
prints a markdown table (RMS R/G/B in units of Rd, lit side, dark side red per radius).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cdrf_bake.model import materials  # noqa: E402
from cdrf_bake.model.burley import BurleyProfile  # noqa: E402
from cdrf_bake.model.cdrf import DEON_SKIN  # noqa: E402
from cdrf_bake.physics import fit as F  # noqa: E402
from cdrf_bake.physics.fit_profile import on_sphere  # noqa: E402

HDRP_SKIN = BurleyProfile("hdrp-skin", (0.757e-3, 0.325e-3, 0.202e-3), "Unity HDRP default skin diffusion profile")


def figures(ref, model):
    out = []
    for c in range(3):
        ch = F._Channel(ref, c, "flat")
        fitted = []
        for i, r in enumerate(ref.radii_m):
            t, w = ch.samples[i]
            f = on_sphere(model, t.ravel(), r).reshape(t.shape + (3,))[..., c]
            fitted.append(ch.rd * (f * w).sum(axis=1))
        out.append(F.figures(ch, model.name, (), fitted, [ch.rd] * len(fitted)))
    return out


def main() -> int:
    names = sys.argv[1:] or ["skin1", "skin2", "marble"]
    print("| material | model | RMS R / G / B | lit side R / G / B | dark side (R) per radius |")
    print("|---|---|---|---|---|")
    for name in names:
        mat = materials.get(name)
        f = mat.fitted
        ref = F.simulate_reference(mat, tuple(f["radii_m"]), f["photons"], f["seed"])
        models = [("ours, one Gaussian", mat.profile("cdrf")), ("d'Eon skin (Penner, FaceWorks)", DEON_SKIN),
                  ("HDRP default skin (Burley)", HDRP_SKIN), (f"ours, best ({mat.best_model})", mat.profile())]
        for label, model in models:
            m = figures(ref, model)
            dark = " ".join("-" if not np.isfinite(v) else f"{v:.2f}" for v in m[0].dark_ratio)
            print(f"| {name} | {label} | {' / '.join(f'{x.rms:.3f}' for x in m)} | "
                  f"{' / '.join(f'{x.rms_lit:.3f}' for x in m)} | {dark} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Regenerate cdrf_bake/model/presets.json: run `cdrf-bake fit --material NAME --simulate` for every preset.

The shipped sigma0 of every material is whatever this produced; tests/test_fit.py re-derives
marble's with fewer photons.  Usage: python scripts/fit_presets.py [--photons N] [NAME ...]
(about 1-2 minutes per material on 2 cores at the default 1 000 000 photons per sphere).
Also writes docs/fit_marble.png, the README's figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cdrf_bake import __version__
from cdrf_bake.model import materials  # noqa: E402
from cdrf_bake.core.files import write_text  # noqa: E402


# Photons per sphere where 1 000 000 leave a channel's Monte Carlo noise above 0.02 of the flat reflectance:
# ketchup's blue and green (albedo 0.02 and 0.07: nearly every photon is absorbed at once, so the few that
# leave carry noise 0.055 and 0.017 RMS in units of Rd, a floor under any model's RMS).  Such photons are
# cheap: 16 M for ketchup take about as long as 1 M for marble.
PHOTONS = {"ketchup": 16_000_000}


def fit_one(name: str, photons: int, seed: int, folder: Path) -> dict:
    out = folder / f"{name}.json"
    cmd = [sys.executable, "-m", "cdrf_bake", "fit", "--material", name, "--simulate", "--photons", str(photons),
           "--seed", str(seed), "-o", str(out)]
    if name == "marble":
        cmd += ["--plot", str(ROOT / "docs" / "fit_marble.png")]
    subprocess.run(cmd, check=True, stdout=sys.stderr)
    doc = json.loads(out.read_text())
    two = doc["models"]["two_gaussian"]
    return {
        "sigma0_m": doc["sigma0_m"], "rms": doc["rms"], "rms_per_radius": doc["rms_per_radius"],
        "radii_m": doc["radii_m"], "flat_reflectance": doc["flat_reflectance"], "normalize": doc["normalize"],
        "photons": photons, "seed": seed,
        "lambert_rms": [m["rms"] for m in doc["models"]["lambert"]],
        "circle_sigma0_m": [m["params_m"][0] for m in doc["models"]["circle"]],
        "two_gaussian": [m["params"] for m in two], "two_gaussian_rms": [m["rms"] for m in two],
        "free_sigma0_m": [m["params_m"][0] for m in doc["free_scale"]],
        "free_brightness": [m["scale_over_flat"] for m in doc["free_scale"]],
        "warnings": doc["warnings"],
        # the models a bake can use (cdrf_bake.physics.fit_profile): each as a material model, its RMS and
        # dark-side model / data per channel, and the one the fit recommends
        "best": doc["best"], "profiles": doc["profiles"], "noise_rms": doc["noise_rms"],
        "dark_counts": doc["dark_counts"],
        "models_rms": {k: [m["rms"] for m in doc["models"][k]] for k in doc["profiles"]},
        "models_rms_lit": {k: [m["rms_lit"] for m in doc["models"][k]] for k in doc["profiles"]},
        "models_dark": {k: [m["dark_model_over_data"] for m in doc["models"][k]] for k in doc["profiles"]},
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="presets to refit (default: all)")
    p.add_argument("--photons", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    path = materials.PRESETS_FILE
    doc = json.loads(path.read_text()) if path.exists() else {"materials": {}}
    names = args.names or list(materials.MATERIALS)
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            materials.get(name)
            print(f"fitting {name} ...", file=sys.stderr, flush=True)
            doc["materials"][name] = fit_one(name, max(args.photons, PHOTONS.get(name, 0)), args.seed, Path(tmp))
    doc["generated_by"] = "scripts/fit_presets.py (cdrf-bake fit --material NAME --simulate)"
    doc["version"] = __version__
    doc["materials"] = dict(sorted(doc["materials"].items()))
    write_text(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env bash
# Quick start: bash examples/quickstart.sh [OUT]   (outputs in OUT, default out/)
# Installs cdrf-bake into .venv (scripts/install.sh: what the main job needs, not the test extras),
# then runs with .venv/bin/cdrf-bake, in this order: the generic LUT and a marble material LUT; the
# GLSL and HLSL snippets with their ranges baked in; spheres of 1-16 mm, Lambert beside CDRF
# (spheres.png); the mesh front half on Keenan Crane's Spot (examples/data/spot.obj, public domain,
# read as a 1.4 m cow): inspect, simplify, multiscale curvature; the main job, `cdrf-bake bake` of
# Spot into OUT/spot/ (curvature EXR + 16-bit PNG, the scene-sized LUT, GLB and USD, GLSL/HLSL, a
# preview, manifest.json), a preview from behind and a screenshot of the web viewer; the same bake again (up to date: nothing runs);
# three materials at once with `cdrf-bake batch`; a draft bake within an error budget and the
# speed/accuracy report (`cdrf-bake tradeoff`); the material presets and marble's sigma0 fitted to
# simulated spheres.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
out=${1:-out}
mkdir -p "$out"
.venv/bin/cdrf-bake lut -o "$out/cdrf_lut.exr"
.venv/bin/cdrf-bake lut -o "$out/marble_lut.exr" --sigma0 2mm --min-radius 1mm
.venv/bin/cdrf-bake shader --lang glsl --lut "$out/cdrf_lut.exr" --lut "$out/marble_lut.exr" -o "$out/cdrf.glsl"
.venv/bin/cdrf-bake shader --lang hlsl --lut "$out/cdrf_lut.exr" --lut "$out/marble_lut.exr" -o "$out/cdrf.hlsl"
.venv/bin/python examples/spheres.py -o "$out/spheres.png"
.venv/bin/cdrf-bake inspect examples/data/spot.obj --scales 0,10cm,20cm
.venv/bin/cdrf-bake simplify examples/data/spot.obj --target-faces 2000 -o "$out/spot_2k.glb"
.venv/bin/cdrf-bake curvature examples/data/spot.obj --scales 0,10cm,20cm -o "$out/spot_curvature.ply"
.venv/bin/cdrf-bake curvature examples/data/spot.obj --scales 0,10cm,20cm -o "$out/spot_curvature.npz"
.venv/bin/cdrf-bake bake examples/data/spot.obj -o "$out/spot" --sigma0 4cm,2.5cm,1.5cm --scales 0 --target-faces 4000 \
  --texture-size 1024 --depfile "$out/spot.d"
.venv/bin/cdrf-bake preview "$out/spot" -o "$out/spot_preview_back.png" --light-dir=-1,0.3,-0.5
# the same asset in three.js (cdrf_bake/web/cdrf.js) in headless Chromium, with the preview's camera;
# `cdrf-bake view out/spot` serves it on http://127.0.0.1:8765/ with live sigma0 sliders
.venv/bin/cdrf-bake view "$out/spot" --screenshot "$out/spot_view.png" --size 1024x512
# the same bake again: nothing changed, so no stage runs and OUTDIR is not touched ("up to date")
.venv/bin/cdrf-bake bake examples/data/spot.obj -o "$out/spot" --sigma0 4cm,2.5cm,1.5cm --scales 0 --target-faces 4000 \
  --texture-size 1024 --depfile "$out/spot.d"
# many assets at once, each with its own options (examples/batch.toml: Spot as a marble, jade and skin figurine)
.venv/bin/cdrf-bake batch examples/batch.toml -o "$out/batch" -j 2
# the speed/accuracy trade on Spot: a draft bake within an error budget, and the texture/LUT/shader knobs measured
.venv/bin/cdrf-bake bake examples/data/spot.obj -o "$out/spot_budget" --sigma0 4cm,2.5cm,1.5cm --quality draft --error-budget 3e-3 --no-preview
.venv/bin/cdrf-bake tradeoff examples/data/spot.obj -o "$out/spot_tradeoff" --sigma0 4cm,2.5cm,1.5cm --target-faces 4000 \
  --knobs texture,lut,shader --render-size 256
# sigma0 from physics: the presets, and marble re-fitted from simulated spheres (a quick 200k photons)
.venv/bin/cdrf-bake materials
.venv/bin/cdrf-bake fit --material marble --simulate --photons 200000 -o "$out/fit_marble.json" --plot "$out/fit_marble.png"
echo "quickstart: outputs in $out/"
ls -l "$out"

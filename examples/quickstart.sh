#!/usr/bin/env bash
# Quick start: install cdrf-bake, then run the main job on the bundled example:
# `cdrf-bake bake` turns Keenan Crane's Spot (examples/data/spot.obj, public domain, read as
# a 1.4 m cow) into a skin-like asset in out/spot/: curvature textures (EXR + 16-bit PNG),
# the scene-sized LUT, GLB and USD, GLSL/HLSL snippets, a preview and manifest.json.
# Then bakes it again (up to date: nothing runs) and bakes three materials with `cdrf-bake batch`.
# Also bakes the generic LUT and a marble material LUT, writes the GLSL and HLSL snippets
# with their ranges baked in, and renders spheres of 1-16 mm Lambert beside CDRF; lists the
# material presets and fits marble's sigma0 to simulated spheres.
# Then the mesh front half on Keenan Crane's Spot (examples/data/spot.obj, public
# domain), read as a 1.4 m marble cow: inspect, simplify, multiscale curvature.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
out=${1:-out}
mkdir -p "$out"
cdrf-bake lut -o "$out/cdrf_lut.exr"
cdrf-bake lut -o "$out/marble_lut.exr" --sigma0 2mm --min-radius 1mm
cdrf-bake shader --lang glsl --lut "$out/cdrf_lut.exr" --lut "$out/marble_lut.exr" -o "$out/cdrf.glsl"
cdrf-bake shader --lang hlsl --lut "$out/cdrf_lut.exr" --lut "$out/marble_lut.exr" -o "$out/cdrf.hlsl"
python3 examples/spheres.py -o "$out/spheres.png"
cdrf-bake inspect examples/data/spot.obj --scales 0,10cm,20cm
cdrf-bake simplify examples/data/spot.obj --target-faces 2000 -o "$out/spot_2k.glb"
cdrf-bake curvature examples/data/spot.obj --scales 0,10cm,20cm -o "$out/spot_curvature.ply"
cdrf-bake curvature examples/data/spot.obj --scales 0,10cm,20cm -o "$out/spot_curvature.npz"
cdrf-bake bake examples/data/spot.obj -o "$out/spot" --sigma0 4cm,2.5cm,1.5cm --scales 0 --target-faces 4000 \
  --texture-size 1024 --depfile "$out/spot.d"
cdrf-bake preview "$out/spot" -o "$out/spot_preview_back.png" --light-dir=-1,0.3,-0.5
# the same bake again: nothing changed, so no stage runs and OUTDIR is not touched ("up to date")
cdrf-bake bake examples/data/spot.obj -o "$out/spot" --sigma0 4cm,2.5cm,1.5cm --scales 0 --target-faces 4000 \
  --texture-size 1024 --depfile "$out/spot.d"
# many assets at once, each with its own options (examples/batch.toml: Spot as a marble, jade and skin figurine)
cdrf-bake batch examples/batch.toml -o "$out/batch" -j 2
# the speed/accuracy trade on Spot: a draft bake within an error budget, and the texture/LUT/shader knobs measured
cdrf-bake bake examples/data/spot.obj -o "$out/spot_budget" --sigma0 4cm,2.5cm,1.5cm --quality draft --error-budget 3e-3 --no-preview
cdrf-bake tradeoff examples/data/spot.obj -o "$out/spot_tradeoff" --sigma0 4cm,2.5cm,1.5cm --target-faces 4000 \
  --knobs texture,lut,shader --render-size 256
# sigma0 from physics: the presets, and marble re-fitted from simulated spheres (a quick 200k photons)
cdrf-bake materials
cdrf-bake fit --material marble --simulate --photons 200000 -o "$out/fit_marble.json" --plot "$out/fit_marble.png"
echo "quickstart: outputs in $out/"
ls -l "$out"

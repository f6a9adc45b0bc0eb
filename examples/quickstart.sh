#!/usr/bin/env bash
# Quick start: install cdrf-bake, then run the main job on the bundled example.
# Bakes the generic LUT and a marble material LUT, writes the GLSL and HLSL snippets
# with their ranges baked in, and renders spheres of 1-16 mm Lambert beside CDRF.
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
echo "quickstart: outputs in $out/"
ls -l "$out"

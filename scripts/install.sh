#!/usr/bin/env bash
# Install cdrf-bake and everything its tests use, on a fresh Debian machine.
# System packages only when missing (needs root or sudo); then the Python package with its test extras.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
command -v glslangValidator >/dev/null || need+=(glslang-tools)
command -v spirv-cross >/dev/null || need+=(spirv-cross)
command -v node >/dev/null || need+=(nodejs)   # node + npm: the glTF validator below
command -v npm >/dev/null || need+=(npm)
# Mesa's EGL and llvmpipe, for the headless moderngl render
ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so' || need+=(libegl-mesa0)
ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || need+=(libegl1)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -e /usr/lib/aarch64-linux-gnu/dri/swrast_dri.so ] || need+=(libgl1-mesa-dri)
if [ ${#need[@]} -gt 0 ]; then
  echo "install.sh: apt packages: ${need[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

# The Khronos glTF-Validator (npm gltf-validator, pinned) for the export tests, into the git-ignored
# .tools/ (scripts/validate_gltf.mjs looks there); skipped when that version is already installed
GLTF_VALIDATOR=2.0.0-dev.3.10
if [ "$(node -p "require('./.tools/node_modules/gltf-validator/package.json').version" 2>/dev/null)" != "$GLTF_VALIDATOR" ]; then
  echo "install.sh: npm gltf-validator@$GLTF_VALIDATOR into .tools/"
  npm install --prefix .tools --no-audit --no-fund --loglevel=error --save-exact "gltf-validator@$GLTF_VALIDATOR" >/dev/null
fi

python3 -m pip install -q --disable-pip-version-check -e ".[test]"
echo "install.sh: cdrf-bake $(python3 -c 'import cdrf_bake; print(cdrf_bake.__version__)') installed"

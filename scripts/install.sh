#!/usr/bin/env bash
# Install cdrf-bake into .venv, a virtual environment in the checkout (never the system Python).
#
#   bash scripts/install.sh          what the main job needs: the package and its runtime
#                                    dependencies, and Mesa's EGL + llvmpipe for the headless render
#   bash scripts/install.sh --test   also what the tests use: the test extras (.[test]), glslang-tools,
#                                    spirv-cross, node/npm and the pinned Khronos glTF-Validator in .tools/
#
# Debian/Ubuntu system packages are installed with apt only when missing (needs root or sudo);
# python3-venv too, when `python3 -m venv` cannot make an environment. Run it again at any time:
# what is there already is kept. Afterwards: .venv/bin/cdrf-bake, .venv/bin/python.
set -euo pipefail
cd "$(dirname "$0")/.."

tests=0
case "${1:-}" in
  "") ;;
  --test) tests=1 ;;
  -h | --help) sed -n '2,11s/^# \{0,1\}//p' "$0"; exit 0 ;;
  *) echo "usage: bash scripts/install.sh [--test]" >&2; exit 64 ;;
esac

need=()
# Debian's python3 ships venv without ensurepip unless python3-venv is installed
python3 -c 'import ensurepip, venv' 2>/dev/null || need+=(python3-venv)
# Mesa's EGL and llvmpipe, for the headless moderngl render (bake's preview, `cdrf-bake preview`)
ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so' || need+=(libegl-mesa0)
ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || need+=(libegl1)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -e /usr/lib/aarch64-linux-gnu/dri/swrast_dri.so ] || need+=(libgl1-mesa-dri)
if [ "$tests" = 1 ]; then
  command -v glslangValidator >/dev/null || need+=(glslang-tools)
  command -v spirv-cross >/dev/null || need+=(spirv-cross)
  command -v node >/dev/null || need+=(nodejs)   # node + npm: the glTF validator below
  command -v npm >/dev/null || need+=(npm)
fi
if [ ${#need[@]} -gt 0 ]; then
  echo "install.sh: apt packages: ${need[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

# .venv: made once, remade when its interpreter no longer runs (e.g. the Python it came from is gone)
if ! .venv/bin/python -c '' 2>/dev/null; then
  rm -rf .venv
  echo "install.sh: python3 -m venv .venv ($(python3 --version))"
  python3 -m venv .venv
fi

if [ "$tests" = 1 ]; then
  # The Khronos glTF-Validator (npm gltf-validator, pinned) for the export tests, into the git-ignored
  # .tools/ (scripts/validate_gltf.mjs looks there); skipped when that version is already installed
  GLTF_VALIDATOR=2.0.0-dev.3.10
  if [ "$(node -p "require('./.tools/node_modules/gltf-validator/package.json').version" 2>/dev/null)" != "$GLTF_VALIDATOR" ]; then
    echo "install.sh: npm gltf-validator@$GLTF_VALIDATOR into .tools/"
    npm install --prefix .tools --no-audit --no-fund --loglevel=error --save-exact "gltf-validator@$GLTF_VALIDATOR" >/dev/null
  fi
  spec=".[test]"
else
  spec="."
fi

# editable: the checkout is the package, so a `git pull` needs no reinstall
.venv/bin/python -m pip install -q --disable-pip-version-check -e "$spec"
echo "install.sh: cdrf-bake $(.venv/bin/python -c 'import cdrf_bake; print(cdrf_bake.__version__)') installed in .venv ($spec)"

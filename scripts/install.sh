#!/usr/bin/env bash
# Install cdrf-bake into .venv, a virtual environment in the checkout (never the system Python).
#
#   bash scripts/install.sh          what the main job needs: the package and its runtime
#                                    dependencies, Mesa's EGL + llvmpipe for the headless render, and
#                                    for `cdrf-bake view` Chromium and three.js (scripts/vendor_three.py)
#   bash scripts/install.sh --test   also what the tests use: the test extras (.[test]), glslang-tools,
#                                    spirv-cross, node/npm; pinned in the git-ignored .tools/: the Khronos
#                                    glTF-Validator, glTF-Transform's CLI, gltfpack and playwright-core;
#                                    and Blender as a module (bpy, pinned) in its own venv .tools/blender
#                                    (Python 3.11)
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
  -h | --help) sed -n '2,13s/^# \{0,1\}//p' "$0"; exit 0 ;;
  *) echo "usage: bash scripts/install.sh [--test]" >&2; exit 64 ;;
esac

need=()
# the linker's cache, read once: `ldconfig -p | grep -q` would fail under pipefail whenever grep exits
# at its first match before ldconfig has written everything (SIGPIPE)
libs=$(ldconfig -p 2>/dev/null || true)
# Debian's python3 ships venv without ensurepip unless python3-venv is installed
python3 -c 'import ensurepip, venv' 2>/dev/null || need+=(python3-venv)
# Mesa's EGL and llvmpipe, for the headless moderngl render (bake's preview, `cdrf-bake preview`)
grep -q 'libEGL_mesa.so' <<<"$libs" || need+=(libegl-mesa0)
grep -q 'libEGL.so.1' <<<"$libs" || need+=(libegl1)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -e /usr/lib/aarch64-linux-gnu/dri/swrast_dri.so ] || need+=(libgl1-mesa-dri)
# Chromium, for `cdrf-bake view --screenshot` (headless, WebGL2 through ANGLE's SwiftShader)
command -v chromium >/dev/null || need+=(chromium)
if [ "$tests" = 1 ]; then
  command -v glslangValidator >/dev/null || need+=(glslang-tools)
  command -v spirv-cross >/dev/null || need+=(spirv-cross)
  command -v node >/dev/null || need+=(nodejs)   # node + npm: the glTF validator below
  command -v npm >/dev/null || need+=(npm)
  # the X11 client libraries bpy's module links against (it runs headless; nothing opens a display)
  for lib in libX11.so.6:libx11-6 libXrender.so.1:libxrender1 libXfixes.so.3:libxfixes3 libXi.so.6:libxi6 \
             libxkbcommon.so.0:libxkbcommon0; do
    grep -q "${lib%%:*}" <<<"$libs" || need+=("${lib#*:}")
  done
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
  # Blender 5 as a Python module (bpy 5.0.1, for the interop and Blender import tests) in a venv of its
  # own, .tools/blender: it pins numpy below 2 and carries its own USD, neither of which the product's
  # .venv should get.  It is built for CPython 3.11 only, and CI must have every tool: without a
  # python3.11 (or python3 being 3.11) stop here with the fix
  BPY=5.0.1
  BLENDER_PY=.tools/blender/bin/python
  if [ "$("$BLENDER_PY" -c 'import importlib.metadata as m; print(m.version("bpy"))' 2>/dev/null)" != "$BPY" ]; then
    py311=$(command -v python3.11 || true)
    if [ -z "$py311" ] && [ "$(python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])')" = 3.11 ]; then
      py311=$(command -v python3)
    fi
    if [ -z "$py311" ]; then
      echo "install.sh: bpy $BPY (Blender 5, for the interop tests) needs Python 3.11: install python3.11 and run this again" >&2
      exit 1
    fi
    echo "install.sh: pip bpy==$BPY into .tools/blender (a venv of $($py311 --version))"
    rm -rf .tools/blender
    "$py311" -m venv .tools/blender
    "$BLENDER_PY" -m pip install -q --disable-pip-version-check "bpy==$BPY"
  fi
  # npm packages, pinned, into the git-ignored .tools/: the Khronos glTF-Validator for the export tests
  # (scripts/validate_gltf.mjs looks there), glTF-Transform's CLI and gltfpack for the interop tests
  # (scripts/interop.py looks in .tools/node_modules/.bin), and playwright-core to drive Chromium in the
  # web viewer's tests (scripts/browser_page.mjs)
  NPM_TOOLS=(gltf-validator@2.0.0-dev.3.10 @gltf-transform/cli@4.5.1 gltfpack@1.3.0 playwright-core@1.66.1)
  missing=()
  for pkg in "${NPM_TOOLS[@]}"; do
    have=$(node -p "require('./.tools/node_modules/${pkg%@*}/package.json').version" 2>/dev/null || true)
    [ "$have" = "${pkg##*@}" ] || missing+=("$pkg")
  done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "install.sh: npm ${missing[*]} into .tools/"
    npm install --prefix .tools --no-audit --no-fund --loglevel=error --save-exact "${NPM_TOOLS[@]}" >/dev/null
  fi
  spec=".[test,cluster]"  # the cluster extra too: tests/test_batch_cluster.py runs a real Dask cluster
else
  spec="."
fi

# three.js r187 (pinned, integrity-checked) into the git-ignored package data cdrf_bake/web/vendor/three,
# which `cdrf-bake view` serves: the viewer works offline
.venv/bin/python scripts/vendor_three.py

# editable: the checkout is the package, so a `git pull` needs no reinstall; the libraries at the versions
# scripts/constraints.txt pins (the bytes of the outputs depend on them)
.venv/bin/python -m pip install -q --disable-pip-version-check -c scripts/constraints.txt -e "$spec"
echo "install.sh: cdrf-bake $(.venv/bin/python -c 'import cdrf_bake; print(cdrf_bake.__version__)') installed in .venv ($spec)"

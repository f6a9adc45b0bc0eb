#!/usr/bin/env bash
# Install cdrf-bake with its test extras and tools into .venv (scripts/install.sh --test), then run
# the whole test suite with that environment's Python. Arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh --test
# as if the venv were activated: a test that runs `cdrf-bake` finds .venv's, not another install's
export PATH="$PWD/.venv/bin:$PATH"
# both cores (and more where there are): test files spread over workers, each file's tests together
.venv/bin/python -m pytest -q -n auto --dist loadfile "$@"

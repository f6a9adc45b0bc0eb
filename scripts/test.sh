#!/usr/bin/env bash
# Install everything, then run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
# both cores (and more where there are): test files spread over workers, each file's tests together
python3 -m pytest -q -n auto --dist loadfile "$@"

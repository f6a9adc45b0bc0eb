import os
import shutil
import sys
from pathlib import Path

import tempfile

import pytest

sys.path.insert(0, str(Path(__file__).parent))

# The simulator caches results (and numba its compiled code) under $XDG_CACHE_HOME: tests use a
# fresh one, inherited by the CLI subprocesses, so a user's cache can neither help nor hide a bug.
os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="cdrf-test-cache-")

# Tests skip only where a tool is genuinely absent; CI installs every tool, so there a
# missing one is an install bug and fails the run instead of skipping.
REQUIRED_TOOLS = ("glslangValidator", "spirv-cross")


def pytest_configure(config):
    if os.environ.get("CI"):
        missing = [t for t in REQUIRED_TOOLS if shutil.which(t) is None]
        if missing:
            raise pytest.UsageError(f"CI is missing {', '.join(missing)}: fix scripts/install.sh")

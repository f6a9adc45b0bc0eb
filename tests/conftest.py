import os
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

# Tests skip only where a tool is genuinely absent; CI installs every tool, so there a
# missing one is an install bug and fails the run instead of skipping.
REQUIRED_TOOLS = ("glslangValidator", "spirv-cross")


def pytest_configure(config):
    if os.environ.get("CI"):
        missing = [t for t in REQUIRED_TOOLS if shutil.which(t) is None]
        if missing:
            raise pytest.UsageError(f"CI is missing {', '.join(missing)}: fix scripts/install.sh")

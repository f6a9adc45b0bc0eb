"""`python -m cdrf_bake` runs the CLI (as the ``cdrf-bake`` program does)."""

import sys

from cdrf_bake.cli.main import entry

sys.exit(entry())

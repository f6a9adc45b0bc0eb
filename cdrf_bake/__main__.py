"""`python -m cdrf_bake` runs the CLI (as the ``cdrf-bake`` program does)."""

import sys

from .cli import entry

sys.exit(entry())

#!/usr/bin/env python3
"""Shim so `python cli.py ...` works in a checkout; the real CLI is cdrf_bake.cli.main."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cdrf_bake.cli.main import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())

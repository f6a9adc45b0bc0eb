"""`python -m cdrf_bake` runs the CLI."""

import sys

from .cli import main

sys.exit(main())

"""What the command modules of the CLI share: warnings on stderr and the supervisor's stage file."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

STAGE_FILE_ENV = "CDRF_BAKE_STAGE_FILE"


def warn(args, messages) -> None:
    """Each warning once on stderr with its code (with --json they travel in the JSON instead)."""
    from cdrf_bake.core.errors import code_of

    if getattr(args, "json", False):
        return
    for m in dict.fromkeys(messages):
        sys.stderr.write(f"cdrf-bake: warning[{code_of(m)}]: {m}\n")


def coded(event: dict):
    """A warning event back as a coded warning."""
    from cdrf_bake.core.errors import warning

    return warning(event.get("code", "W100"), event["message"])


def stage_recorder():
    """An event callback that writes the name of each stage as it starts to the file the
    supervisor (cdrf_bake.cli.main.entry) reads, so a signal death in native code names its stage."""
    path = os.environ.get(STAGE_FILE_ENV)

    def record(event: dict) -> None:
        if path and event.get("event") == "stage" and event.get("status") == "start":
            with contextlib.suppress(OSError):
                Path(path).write_text(event["stage"])
    return record

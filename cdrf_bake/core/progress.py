"""Progress for long stages: a one-line display on a terminal, silent otherwise.

Silent when stderr is not a terminal (build systems, CI, pipes) or when the
command runs with --json, so machine-readable output is never interleaved.
"""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress("LUT report", total) as p: ... p.step(label)``."""

    enabled = True  # the CLI turns this off for --json

    def __init__(self, title: str, total: int, stream=None):
        self.title, self.total, self.done = title, total, 0
        self.stream = stream or sys.stderr
        self.live = Progress.enabled and getattr(self.stream, "isatty", lambda: False)()
        self.t0 = time.perf_counter()

    def step(self, label: str = "") -> None:
        self.done += 1
        self.note(label)

    def note(self, label: str) -> None:
        """Show ``label`` (an inner step of the current item) without advancing."""
        if self.live:
            t = time.perf_counter() - self.t0
            self.stream.write(f"\r\x1b[K{self.title}: {self.done}/{self.total} {label} ({t:.1f} s)")
            self.stream.flush()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self.live:
            self.stream.write("\r\x1b[K")
            self.stream.flush()

"""Progress for long stages: a one-line display on a terminal, silent otherwise; and ``message``,
the one way to print a line (a warning, a notice) while that display may be on screen.

Silent when stderr is not a terminal (build systems, CI, pipes) or when the
command runs with --json, so machine-readable output is never interleaved.
"""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress("LUT report", total) as p: ... p.step(label)``."""

    enabled = True  # the CLI turns this off for --json
    shown: "Progress | None" = None  # the bar whose line is on the terminal now

    def __init__(self, title: str, total: int, stream=None):
        self.title, self.total, self.done = title, total, 0
        self.stream = stream or sys.stderr
        self.live = Progress.enabled and getattr(self.stream, "isatty", lambda: False)()
        self.t0 = time.perf_counter()
        self.line = ""

    def step(self, label: str = "") -> None:
        self.done += 1
        self.note(label)

    def note(self, label: str) -> None:
        """Show ``label`` (an inner step of the current item) without advancing."""
        if self.live:
            t = time.perf_counter() - self.t0
            self.line = f"{self.title}: {self.done}/{self.total} {label} ({t:.1f} s)"
            self.stream.write(f"\r\x1b[K{self.line}")
            self.stream.flush()
            Progress.shown = self

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self.live:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
        if Progress.shown is self:
            Progress.shown = None


def message(text: str, stream=None) -> None:
    """Write ``text`` as one line on ``stream`` (default stderr).  A progress line on that stream
    is cleared first and drawn again below, so the two never run together on one line."""
    stream = stream or sys.stderr
    bar = Progress.shown
    on_bar = bar is not None and bar.stream is stream
    if on_bar:
        stream.write("\r\x1b[K")
    stream.write(text.rstrip("\n") + "\n")
    if on_bar:
        stream.write(bar.line)
    stream.flush()

"""One exception hierarchy; the CLI maps each class to an exit code in one place."""

from __future__ import annotations


class CdrfError(Exception):
    """Base of every error cdrf-bake reports to a user as one line."""

    exit_code = 1
    code = "E000"


class InputError(CdrfError, ValueError):
    """Bad input: unreadable or invalid file, bad option value, out-of-range argument."""

    exit_code = 2
    code = "E100"


class DependencyError(CdrfError):
    """A tool or library the requested work needs is missing or broken."""

    exit_code = 3
    code = "E200"


class WriteError(CdrfError):
    """An output could not be written (permissions, disk full, bad path)."""

    exit_code = 4
    code = "E300"


class ShaderError(CdrfError):
    """A generated shader failed to compile or link; the message carries the compiler's log."""

    exit_code = 5
    code = "E400"


class NativeCrash(CdrfError):
    """A native library (pymeshlab, libigl, xatlas) crashed or aborted in an isolated worker.

    The message names the stage and the signal; the parent process and its outputs are intact.
    """

    exit_code = 6
    code = "E500"

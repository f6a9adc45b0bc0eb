"""The ``cdrf-bake`` program: the parser, dispatch to the command modules, and the one place where
errors become exit codes.

Each command lives in its own module of this folder (``add_parser(sub)`` and ``run(args)``).
Every error a user can cause ends as one line on stderr and an exit code from
``cdrf_bake.core.errors`` (2 input, 3 missing dependency, 4 write error, 64 usage);
no traceback unless CDRF_BAKE_DEBUG=1.  Heavy modules are imported inside the
commands (or when a command's arguments are declared, ``Parser.arguments``) so
``cdrf-bake --help`` starts instantly.  ``entry`` runs ``bake`` under the crash
supervisor (cdrf_bake.core.supervise).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from cdrf_bake import __version__
from cdrf_bake.cli.common import EXIT_INTERNAL, EXIT_USAGE
from cdrf_bake.cli.common import Parser as _Parser
from cdrf_bake.core.errors import CdrfError

SUPERVISED = ("bake",)  # commands whose in-process native code (embree, OpenEXR, usd-core, moderngl) can crash

# --- parser ------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    # the command modules here, not at the top: the supervisor (entry) runs none of them, its bake child all
    from cdrf_bake.cli import (ambient, bake, batch, curvature, envchain, fit, inspect, lut, materials, preview, shader,
                               simplify, tradeoff, view)

    p = _Parser(prog="cdrf-bake", description="Curvature-dependent reflectance (Kubo et al. 2010) asset pipeline.")
    p.add_argument("--version", action="version", version=f"cdrf-bake {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for command in (lut, shader, inspect, simplify, curvature, bake, tradeoff, preview, view, fit, materials, ambient,
                    envchain, batch):
        command.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_USAGE
    from cdrf_bake.core.progress import Progress

    enabled = Progress.enabled
    if getattr(args, "json", False) or getattr(args, "quiet", False):
        Progress.enabled = False
    try:
        return args.func(args)
    except CdrfError as e:
        see = f" (see cdrf-bake {args.command} --help)" if e.code == "E100" else ""  # a bad option value
        sys.stderr.write(f"cdrf-bake: error[{e.code}]: {e}{see}\n")
        return e.exit_code
    except KeyboardInterrupt:
        sys.stderr.write("cdrf-bake: interrupted\n")
        return 130
    except Exception as e:  # a bug: still one line, unless debugging
        if os.environ.get("CDRF_BAKE_DEBUG", "") not in ("", "0"):
            raise
        sys.stderr.write(f"cdrf-bake: error[E900]: internal error: {type(e).__name__}: {e} "
                         "(set CDRF_BAKE_DEBUG=1 for details)\n")
        return EXIT_INTERNAL
    finally:
        Progress.enabled = enabled  # main may be called again in one process (tests, batch.main)


def entry() -> int:
    """The ``cdrf-bake`` program: ``main``, with a ``bake`` run in a supervised child process
    (cdrf_bake.core.supervise: a signal death in native code is one line, E501, exit 6, and
    OUTDIR is as it was).  CDRF_BAKE_ISOLATE=0 runs in-process."""
    from cdrf_bake.core.supervise import entry as supervised

    return supervised(main, sys.argv[1:], SUPERVISED, clean_up=_clean_after)


def _clean_after(argv: list[str]) -> None:
    """Remove the staging folder a bake that died by a signal left beside its OUTDIR (if no other
    run holds OUTDIR's lock; else that run's own start-up cleans it)."""
    from cdrf_bake.pipeline import outdir as od
    from cdrf_bake.pipeline.run import check_outdir

    with contextlib.suppress(SystemExit, CdrfError, OSError):
        args = build_parser().parse_args(argv)
        out = check_outdir(Path(args.output))
        with od.locked(out, timeout=0):
            od.clean_leftovers(out)


if __name__ == "__main__":
    sys.exit(entry())

"""What the test modules share (no test module imports another; tests/test_layers.py checks it):
where the checkout and its bundled mesh are, the CLI run in this process (``run``, fast: no new
interpreter) or as a program in a child process (``run_process``, ``run_on_terminal``: for what is
about the process itself), and the check that an error is one coded line.

``run`` calls ``cdrf_bake.cli.main.main(argv)`` as ``python -m cdrf_bake`` would after its
supervisor (``entry``) hands a bake to the child: same arguments, same exit codes, the text it
writes to ``sys.stdout``/``sys.stderr`` captured.  It returns a ``subprocess.CompletedProcess`` so a
test reads ``returncode``, ``stdout`` and ``stderr`` either way.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "examples" / "data" / "spot.obj"
# the smallest bake of Spot that still runs every stage and writes every kind of file (conftest.spot_bake)
SPOT_SMALL = ("--quality", "draft", "--target-faces", "500", "--texture-size", "64", "--formats", "glb",
              "--preview-size", "96x48")


def run(*args, cwd=None) -> subprocess.CompletedProcess:
    """The CLI's ``main`` in this process, in ``cwd``; what it printed and its exit code.

    The working directory and the environment are restored afterwards, and ``main`` restores its
    progress switch, so calls do not leak into one another.
    """
    from cdrf_bake.cli.main import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    here, env = os.getcwd(), dict(os.environ)
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as e:  # argparse: --help, --version, a usage error
                if e.code is None or isinstance(e.code, int):
                    code = e.code or 0
                else:  # sys.exit("message"), as the interpreter would show it
                    err.write(f"{e.code}\n")
                    code = 1
    finally:
        os.chdir(here)
        if dict(os.environ) != env:
            os.environ.clear()
            os.environ.update(env)
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def run_process(*args, cwd=None, env=None) -> subprocess.CompletedProcess:
    """The ``cdrf-bake`` program installed beside this interpreter (else ``python -m cdrf_bake``)
    in a child process: its supervisor, signals and exit status are those a user gets.  (Not the
    first ``cdrf-bake`` on PATH: that may be another installation's.)"""
    exe = Path(sys.executable).with_name("cdrf-bake")
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-m", "cdrf_bake"]
    return subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, env=env)


def run_on_terminal(*args) -> str:
    """Run the CLI with stderr on a pseudo-terminal (as a user at a shell); its stderr text."""
    code, text = on_terminal([sys.executable, "-m", "cdrf_bake", *map(str, args)])
    assert code == 0
    return text


def on_terminal(cmd: list, env=None, cwd=None) -> tuple[int, str]:
    """Run ``cmd`` with stderr on a pseudo-terminal: (exit code, what it wrote there)."""
    import pty

    master, slave = pty.openpty()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave, env=env, cwd=cwd)
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    code = proc.wait()
    os.close(master)
    return code, seen.decode(errors="replace")


def assert_one_line_error(p, code):
    assert p.returncode == code, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cdrf-bake") and ": error[E" in lines[0], p.stderr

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
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "examples" / "data" / "spot.obj"
# Blender 5 as a module (bpy) lives in a venv of its own (scripts/install.sh --test): it caps numpy below 2
BLENDER_PYTHON = Path(os.environ.get("CDRF_BLENDER_PYTHON") or ROOT / ".tools" / "blender" / "bin" / "python")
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


def decode_png16(data: bytes) -> tuple[np.ndarray, dict]:
    """(H, W, 4) int64 and the tEXt chunks of a 16-bit RGBA PNG ((H, W, 3) of a 16-bit RGB one): a minimal
    decoder from the specification (any of the five filters), the oracle for the PNGs cdrf-bake writes."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, hdr, text = 8, b"", None, {}
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        kind, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        assert struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])[0] == zlib.crc32(kind + body)
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        elif kind == b"tEXt":
            key, value = body.split(b"\0", 1)
            text[key.decode("latin-1")] = value.decode("latin-1")
        pos += 12 + n
    w, h, depth, ctype = hdr[:4]
    assert depth == 16 and ctype in (2, 6)
    ch = 4 if ctype == 6 else 3
    bpp, stride = 2 * ch, w * 2 * ch
    raw = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, stride + 1)
    out = np.zeros((h, stride), np.int64)
    prev = np.zeros(stride, np.int64)
    for y in range(h):  # a test decoder: clarity over speed
        ft, line = raw[y, 0], raw[y, 1:].astype(np.int64)
        cur = np.zeros(stride, np.int64)
        for x in range(stride):
            a = cur[x - bpp] if x >= bpp else 0
            b = prev[x]
            c = prev[x - bpp] if x >= bpp else 0
            if ft == 0:
                pred = 0
            elif ft == 1:
                pred = a
            elif ft == 2:
                pred = b
            elif ft == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            cur[x] = (line[x] + pred) & 0xFF
        out[y], prev = cur, cur
    return (out[:, 0::2] * 256 + out[:, 1::2]).reshape(h, w, ch), text


def srgb_to_linear(srgb) -> np.ndarray:
    """8-bit sRGB codes -> linear radiance, float64 (IEC 61966-2-1): what a screenshot's pixels shade."""
    s = np.asarray(srgb, dtype=np.float64) / 255
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)


def need(ok: bool, what: str) -> None:
    """Skip a test whose tool is absent, except under CI, which must have every tool (a failure there)."""
    import pytest

    if not ok:
        if os.environ.get("CI"):
            pytest.fail(f"CI is missing {what}: fix scripts/install.sh")
        pytest.skip(f"{what} is not installed (scripts/install.sh --test installs it)")


def validated(path) -> dict:
    """The Khronos glTF-Validator's issues for ``path``; skip without node / gltf-validator, except in CI."""
    import pytest

    from cdrf_bake.core.errors import DependencyError
    from cdrf_bake.io.validate import validate_gltf

    try:
        return validate_gltf(path)
    except DependencyError as e:
        if os.environ.get("CI"):
            pytest.fail(f"CI is missing the glTF validator ({e}): fix scripts/install.sh")
        pytest.skip(str(e))


def mutated(data: bytes, rng, count: int):
    """`count` corrupt copies of a file's bytes: bytes overwritten, the end cut off, or a stretch deleted."""
    for _ in range(count):
        b = bytearray(data)
        kind = rng.integers(3)
        if kind == 0:
            for _ in range(rng.integers(1, 12)):
                b[rng.integers(len(b))] = rng.integers(256)
        elif kind == 1:
            b = b[:rng.integers(1, len(b))]
        else:
            i, j = sorted(rng.integers(len(b), size=2))
            del b[i:j]
        yield bytes(b)

"""Atomic file output: every writer goes through here, so no output is ever half-written.

A file is written to a temporary name in the destination folder and renamed over
the destination only once it is complete; a failure leaves what was on disk.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

from cdrf_bake.core.errors import WriteError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` on success.

    suffix: extension for the temporary file (some writers pick the format from
    it); defaults to ``path``'s own.
    """
    dest = Path(path)
    folder = dest.parent if str(dest.parent) else Path(".")
    if not folder.is_dir():
        raise WriteError(f"cannot write {dest}: folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=suffix or dest.suffix, dir=folder)
        os.close(fd)
    except OSError as e:
        raise WriteError(f"cannot write {dest}: {e.strerror or e}") from None
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o644)
        os.replace(tmp_path, dest)
    except OSError as e:
        raise WriteError(f"cannot write {dest}: {e.strerror or e}") from None
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically, with Unix newlines."""
    write_bytes(path, text.encode("utf-8"))


def sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_output(path: str | os.PathLike, suffixes: tuple[str, ...] | None = None) -> Path:
    """Fail before any work if ``path`` cannot be written: wrong suffix (InputError),
    missing or read-only folder (WriteError)."""
    from cdrf_bake.core.errors import InputError

    dest = Path(path)
    if suffixes and dest.suffix.lower() not in suffixes:
        raise InputError(f"{dest}: output must end in {', '.join(suffixes)}")
    folder = dest.parent if str(dest.parent) else Path(".")
    if not folder.is_dir():
        raise WriteError(f"cannot write {dest}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise WriteError(f"cannot write {dest}: folder {folder} is not writable")
    if dest.is_dir():
        raise WriteError(f"cannot write {dest}: it is a folder")
    return dest


def shader_dir() -> Path:
    """The folder of the shader templates and GLSL sources: package data ``cdrf_bake.shaders`` when
    installed, ``shaders/`` in a checkout."""
    from importlib import resources

    try:  # a namespace package: files() is a MultiplexedPath, whose str() is not a path; a file in it is
        probe = resources.files("cdrf_bake.shaders") / "cdrf_eval.in"
        if probe.is_file():
            return Path(str(probe)).parent
    except ModuleNotFoundError:
        pass
    return Path(__file__).resolve().parents[2] / "shaders"


def shader_source(name: str) -> str:
    """The text of ``shaders/NAME`` (e.g. ``"raster.vert"``)."""
    return (shader_dir() / name).read_text()

"""Content-hash keys and the per-user cache of stage results.

A stage's key is the sha256 of what its result depends on: the input's bytes (and the files
it refers to that may be read: an OBJ's .mtl and maps, a glTF's buffers and images, USD layers), the stage's resolved options and its upstream's,
the source of cdrf_bake itself and the versions of the libraries that compute it.  Keys are
taken from the resolved option dataclasses (``repr``), never from the command line's text, so
"4mm" and "0.4cm" share a key.  The same key always means the same result bytes: the stages
are deterministic (tested), so a hit is exactly what recomputing would give.

:class:`StageCache` keeps results in ``$CDRF_BAKE_CACHE_DIR``, else ``$XDG_CACHE_HOME/cdrf-bake/stages``
(default ``~/.cache/cdrf-bake/stages``), one pickle per key, written atomically (bakes on many
machines may share one folder on shared storage: a key is its result whoever computed it); least recently used
entries go beyond ``max_bytes``.  The folder is created private (0700) and an entry that is not
the user's own, or does not load, is ignored: the cache is as trusted as the user's home.
Measured (docs/design/robustness-research.md §3): a hit costs milliseconds where the dragon's
curvature takes 5 s and its unwrap 12.5 s.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from pathlib import Path

from cdrf_bake.core.mirror import client_text

LIBRARIES = ("numpy", "scipy", "trimesh", "libigl", "pymeshlab", "fast-simplification", "xatlas",
             "embreex", "numba", "OpenEXR", "usd-core", "moderngl", "pillow", "DracoPy")
DEFAULT_MAX_BYTES = 2 << 30
NOT_STAGE_CODE = ("cli", "pipeline/batch.py", "studies/tradeoff.py", "core/progress.py", "__main__.py")  # no stage result depends on these

_environment = None


def stage_files() -> list[Path]:
    """The files every cache key hashes: cdrf_bake's own source (every module but the command-line
    shells in NOT_STAGE_CODE) and the shader templates, in a stable order."""
    package = Path(__file__).resolve().parents[1]  # cdrf_bake/ (this module is in cdrf_bake/pipeline/)
    files = [p for p in sorted(package.rglob("*"))
             if p.suffix in (".py", ".json", ".in", ".txt") and "__pycache__" not in p.parts
             and not p.relative_to(package).as_posix().startswith(NOT_STAGE_CODE)]
    shaders = package.parent / "shaders"
    return files + (sorted(shaders.glob("*")) if shaders.is_dir() else [])


def environment() -> str:
    """sha256 of the stage files (:func:`stage_files`) and the versions of the libraries the stages
    use: any change to either misses every key."""
    global _environment
    if _environment is None:
        from importlib import metadata

        h = hashlib.sha256()
        top = Path(__file__).resolve().parents[2]
        for p in stage_files():  # named by path: every package has an __init__.py
            h.update(p.relative_to(top).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
        for lib in LIBRARIES:
            try:
                version = metadata.version(lib)
            except metadata.PackageNotFoundError:
                version = "-"
            h.update(f"{lib}={version}\0".encode())
        _environment = h.hexdigest()
    return _environment


def key(*parts) -> str:
    """sha256 of ``repr(parts)``: parts are strings, numbers, tuples and option dataclasses; paths in
    a cluster task's mirror named as on the client (cdrf_bake.core.mirror.client_text)."""
    return hashlib.sha256(client_text(repr(parts)).encode("utf-8")).hexdigest()


def input_fingerprint(path: Path, allow=()) -> str:
    """sha256 of the input's bytes and of every file it may refer to (cdrf_bake.io.refs: its own
    folder's and the ``allow`` folders'; a refused reference is never read, so never hashed), each
    named by its path (as on the client in a cluster task's mirror: cdrf_bake.core.mirror): a
    missing one counts as missing, so its appearing misses the cache."""
    from cdrf_bake.core.files import sha256
    from cdrf_bake.io.refs import references

    h = hashlib.sha256(sha256(path).encode())
    for ref in references(path, allow):
        if ref.refused or ref.path is None:
            continue
        h.update(client_text(str(ref.path)).encode() + b"\0" + (sha256(ref.path).encode() if ref.path.is_file() else b"missing"))
    return h.hexdigest()


def input_dependencies(path: Path, allow=()) -> list[Path]:
    """The files an input mesh refers to that may be read and are there (cdrf_bake.io.refs): an OBJ's
    .mtl files and their maps, a .gltf's (or .glb's) buffer and image files, a USD layer's sublayers,
    references, payloads and asset paths.  The depfile lists them."""
    from cdrf_bake.io.refs import references

    seen: dict[Path, None] = {}
    for ref in references(path, allow):
        if ref.readable:
            seen.setdefault(ref.path)
    return list(seen)


CACHE_DIR_ENV = "CDRF_BAKE_CACHE_DIR"  # the default folder, when set (batch --cache-dir sets it for its bakes)


def default_folder() -> Path:
    """``$CDRF_BAKE_CACHE_DIR``, else ``$XDG_CACHE_HOME/cdrf-bake/stages`` (``~/.cache`` without it)."""
    if os.environ.get(CACHE_DIR_ENV):
        return Path(os.environ[CACHE_DIR_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "cdrf-bake" / "stages"


class StageCache:
    """Stage results by key, on disk."""

    def __init__(self, folder: str | os.PathLike | None = None, max_bytes: int = DEFAULT_MAX_BYTES):
        self.folder = Path(folder) if folder else default_folder()
        self.max_bytes = max_bytes

    def _path(self, k: str) -> Path:
        return self.folder / f"{k}.pkl"

    def get(self, k: str) -> tuple[bool, object]:
        """(True, value) on a hit, (False, None) on a miss or an unusable entry."""
        p = self._path(k)
        try:
            st = p.stat()
            if hasattr(os, "getuid") and st.st_uid != os.getuid():  # Windows has no uids
                return False, None
            with open(p, "rb") as f:
                value = pickle.load(f)
            os.utime(p)  # recently used
            return True, value
        except FileNotFoundError:
            return False, None
        except Exception:  # noqa: BLE001 - a truncated or foreign entry is a miss, and goes
            p.unlink(missing_ok=True)
            return False, None

    def put(self, k: str, value) -> None:
        """Store ``value``; a cache that cannot be written is skipped silently (it only saves time)."""
        from cdrf_bake.core.errors import WriteError
        from cdrf_bake.core.files import atomic_path

        try:
            self.folder.mkdir(parents=True, exist_ok=True, mode=0o700)
            with atomic_path(self._path(k)) as tmp, open(tmp, "wb") as f:
                pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
        except (OSError, WriteError, pickle.PicklingError, TypeError, AttributeError):
            return
        self._evict()

    def _evict(self) -> None:
        try:
            entries = [(e.stat().st_mtime, e.stat().st_size, e.path) for e in os.scandir(self.folder)
                       if e.name.endswith(".pkl")]
        except OSError:
            return
        total = sum(s for _, s, _ in entries)
        for _, size, path in sorted(entries):
            if total <= self.max_bytes:
                break
            try:
                os.unlink(path)
                total -= size
            except OSError:
                pass

"""A bake of a copy of another machine's files: a cluster task's mirror (cdrf_bake.pipeline.cluster).

A Dask worker has none of the client's files.  The task writes the input and every file it may read
(its references, the --allow-refs folders' files it names, a --lut table) into a scratch folder
ROOT at their absolute paths on the client: the client's ``/proj/meshes/a.obj`` is the worker's
``ROOT/proj/meshes/a.obj``.  Relative references then resolve as on the client, between the input's
folder and the --allow-refs folders alike, and the bake child, told ROOT by the environment
(``CDRF_BAKE_ROOT``), reads an absolute reference (``/proj/textures/a.png``, a file: URI) inside the
mirror too (:func:`inside`), so it judges and reads every reference as a bake on the client would.

Its cache keys are the client's: :func:`client_text` removes ROOT from every text a key hashes
(cdrf_bake.pipeline.cache), so a stage the worker computes is a hit for the client and any other
worker, whichever scratch folder each used.  Texts the bake publishes (the manifest, warnings,
errors) name the client's paths: :func:`unmirrored` removes any task's ROOT from them, also from a
warning cached by another worker's task.

Conventions: ROOT is ``<scratch>/cdrf-task-<id>/root`` (MIRROR_PREFIX; tempfile.mkdtemp's letters,
digits and _), on a POSIX worker for a POSIX client: Windows paths are not mirrored.  Unset (every
bake but a cluster task's child), every function here returns its argument.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

ROOT_ENV = "CDRF_BAKE_ROOT"
MIRROR_PREFIX = "cdrf-task-"  # the scratch folder's name starts so (cdrf_bake.pipeline.cluster.bake_task)
# a root: the scratch folder's path (components without blanks, quotes, : , or ;), the task's folder, /root
_ANY_ROOT = re.compile(r"(?:/[^/\s\"'\\:;,]+)*?/" + MIRROR_PREFIX + r"[A-Za-z0-9_]+/root(?=/)")


def root() -> str | None:
    """This bake's mirror root (no trailing /), or None when it bakes the files where they are."""
    return os.environ.get(ROOT_ENV) or None


def inside(path: Path) -> Path:
    """An absolute path the input names, as this bake reads it: inside the mirror when there is one."""
    r = root()
    return Path(r + str(path)) if r and path.is_absolute() and not str(path).startswith(r + "/") else path


def mirrored(root_folder: str, client_path: str) -> Path:
    """Where the client's absolute path ``client_path`` is in the mirror at ``root_folder``."""
    return Path(root_folder + os.path.abspath(client_path))


def client_text(text: str) -> str:
    """``text`` with this bake's mirror root removed (its paths as the client names them): what a
    cache key hashes."""
    r = root()
    return text.replace(r, "") if r and r in text else text


def unmirrored(text: str, own: str | None = None) -> str:
    """``text`` with the mirror root ``own`` (whatever its path) and every other cluster task's
    (this worker's or another's, a warning cached by it) removed."""
    if own:
        text = text.replace(own, "")
    return _ANY_ROOT.sub("", text) if MIRROR_PREFIX in text else text

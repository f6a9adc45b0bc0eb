"""Vendor three.js into the package data: cdrf_bake/web/vendor/three/ (git-ignored).

    python scripts/vendor_three.py        (scripts/install.sh runs it)

`cdrf-bake view` serves the viewer page and cdrf_bake/web/cdrf.js with three.js from that folder, so
the page works offline on 127.0.0.1.  The files come from the npm registry's tarball of the pinned
version, checked against its published sha512 integrity, and only the files the page imports are
kept (the build, GLTFLoader, EXRLoader, OrbitControls and what they import, the MikkTSpace port cdrf.js
rebuilds a missing TANGENT with, and the licence).
Nothing is done when the folder already holds that version.  Needs no node or npm.
"""

from __future__ import annotations

import base64
import hashlib
import io
import os
import shutil
import sys
import tarfile
import tempfile
import urllib.request
from pathlib import Path

VERSION = "0.187.0"  # three r187
INTEGRITY = "sha512-Qiu7R+Cmh8CstZsY1uJOSWnVlfo7ZtNLV7mF8Jltk3LB3AtDu9cRZlcnRKkAk8Y4z6KKw35z7Y7Urd7jWY8etA=="
REGISTRY = os.environ.get("npm_config_registry", "https://registry.npmjs.org").rstrip("/")
FILES = ("LICENSE", "package.json", "build/three.module.js", "build/three.core.js",
         "examples/jsm/loaders/GLTFLoader.js", "examples/jsm/loaders/EXRLoader.js",
         "examples/jsm/controls/OrbitControls.js", "examples/jsm/utils/BufferGeometryUtils.js",
         "examples/jsm/utils/SkeletonUtils.js",
         "examples/jsm/libs/fflate.module.js", "examples/jsm/libs/mikktspace.module.js")
DEST = Path(__file__).resolve().parent.parent / "cdrf_bake" / "web" / "vendor" / "three"


def _current() -> bool:
    stamp = DEST / "VERSION"
    return stamp.is_file() and stamp.read_text().strip() == VERSION and all((DEST / f).is_file() for f in FILES)


def _download() -> bytes:
    url = f"{REGISTRY}/three/-/three-{VERSION}.tgz"
    with urllib.request.urlopen(url, timeout=120) as r:
        data = r.read()
    algo, want = INTEGRITY.split("-", 1)
    got = base64.b64encode(hashlib.new(algo, data).digest()).decode()
    if got != want:
        raise SystemExit(f"vendor_three: {url} does not match its pinned {algo} integrity")
    return data


def main() -> int:
    if _current():
        return 0
    data = _download()
    DEST.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".three-", dir=DEST.parent))
    tmp.chmod(0o755)
    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
            for name in FILES:
                member = tar.getmember(f"package/{name}")
                target = tmp / name
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(tar.extractfile(member).read())
        (tmp / "VERSION").write_text(VERSION + "\n")
        if DEST.exists():
            shutil.rmtree(DEST)
        tmp.rename(DEST)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"vendor_three: three {VERSION} into {DEST.relative_to(DEST.parents[3])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

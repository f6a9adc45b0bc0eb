"""Whether OUTDIR already holds the bake of an input: its manifest, the run key, the outputs' hashes.

``run_bake`` asks under OUTDIR's lock before it bakes; ``cdrf-bake batch --scheduler`` asks
(``up_to_date``) before it sends an asset to the cluster, so an unchanged asset is "up to date"
without any worker computing it.

The run key hashes the code and libraries, the input's content (its bytes and those of the files
it refers to, by path: cdrf_bake.pipeline.cache.input_fingerprint), the input's path as given and
the plan.  A cluster task bakes a mirror of the client's files (cdrf_bake.core.mirror), whose paths
every key names as the client does; the input's path as the client gave it (which may differ from
its mirrored, resolved one) is ``CDRF_BAKE_KEY_INPUT``.  Unset (every bake but a cluster task's),
the keys are those of the input itself.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from cdrf_bake.pipeline.plan import Plan
from cdrf_bake.pipeline.stages import Stages

KEY_INPUT_ENV = "CDRF_BAKE_KEY_INPUT"


def stages_of(input_path: Path, plan: Plan, cache=None) -> Stages:
    """The Stages of a bake of ``input_path``."""
    return Stages(input_path, cache=cache, allow_refs=plan.load.allow_refs)


def run_key(st: Stages, input_path: Path, plan: Plan) -> str:
    """The key of the whole bake (manifest ``cache.run``)."""
    from cdrf_bake.pipeline.cache import key as hash_key

    return hash_key(*st.root(), "run", os.environ.get(KEY_INPUT_ENV) or str(input_path), plan)


def up_to_date(input_path: str | os.PathLike, outdir: str | os.PathLike, plan: Plan) -> dict | None:
    """OUTDIR's manifest when it already holds this bake (a bake with the stage cache on would do
    nothing), else None.  Read without OUTDIR's lock: a bake running there may change it after."""
    outdir = Path(os.path.abspath(outdir))
    if outdir.is_symlink() and outdir.is_dir():
        outdir = Path(os.path.realpath(outdir))
    old = previous(outdir)
    if old is None or not Path(input_path).is_file():
        return None
    key = run_key(stages_of(Path(input_path), plan), Path(input_path), plan)
    return old if old.get("cache", {}).get("run") == key and intact(outdir, old) else None


def previous(outdir: Path) -> dict | None:
    """The manifest of the bake in OUTDIR, or None (no bake there, or not one of ours)."""
    try:
        m = json.loads((outdir / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return m if isinstance(m, dict) and m.get("tool") == "cdrf-bake" and isinstance(m.get("outputs"), dict) else None


def ours(manifest: dict | None) -> set[str]:
    """The names in OUTDIR the bake of ``manifest`` wrote (the rest is carried over)."""
    if manifest is None:
        return set()
    return {"manifest.json"} | {o.get("file") for o in manifest["outputs"].values() if isinstance(o, dict)}


def intact(outdir: Path, manifest: dict, roles=None) -> bool:
    """Every output (of ``roles``, default all) is in OUTDIR with the sha256 the manifest lists."""
    from cdrf_bake.core.files import sha256

    try:
        return all(sha256(outdir / o["file"]) == o["sha256"] for r, o in manifest["outputs"].items()
                   if roles is None or r in roles)
    except (OSError, KeyError, TypeError):
        return False

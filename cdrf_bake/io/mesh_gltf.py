"""glTF and GLB: the container checked here, the geometry read by trimesh.

Before trimesh sees the file, its JSON (and GLB chunk structure) is parsed here so a broken,
truncated or re-encoded container says so in one line, and its buffer and image URIs are judged
(cdrf_bake.io.refs: only the input's own files, or those under ``--allow-refs``; a refused
buffer is E106, a refused image W105, and trimesh reads through a resolver that refuses them too);
Draco-compressed primitives (``KHR_draco_mesh_compression``) need DracoPy, which trimesh calls;
triangle fans (mode 6), which trimesh skips, are relabelled and decoded by a trimesh primitive handler registered here; point
and line primitives are skipped with a warning.  glTF is metres and +Y up by definition; trimesh
flips glTF UVs to a bottom-left origin.
"""

from __future__ import annotations

import contextlib
import io
import json
import struct
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import DependencyError, InputError, warning
from cdrf_bake.io.mesh_raw import RawMesh, captured, first_line, library_errors
from cdrf_bake.io.gltf_data import read_container
from cdrf_bake.io.gltf_plain import needs_plain, plain_glb
from cdrf_bake.io.mesh_trimesh import flatten_scene
from cdrf_bake.io.refs import gltf_refs
from cdrf_bake.io.refs import resolver as checked_resolver

_GL_TRIANGLES, _GL_TRIANGLE_STRIP, _GL_TRIANGLE_FAN = 4, 5, 6
_FAN_EXTENSION = "CDRF_triangle_fan"  # private marker the fan decoder hooks into trimesh with
_DRACO = "KHR_draco_mesh_compression"


def read_gltf(path: Path, fmt: str, head: bytes, allow=()) -> RawMesh:
    """glTF/GLB (``fmt`` "gltf" or "glb") through trimesh, after checking the container, decoders
    and the files it refers to ourselves (cdrf_bake.io.refs; ``allow``: LoadOptions.allow_refs)."""
    import trimesh

    data = path.read_bytes()
    tree, chunks = _gltf_json(path, fmt, data)
    with library_errors(path, fmt):  # a JSON tree of the wrong shape
        modes, draco = _gltf_primitives(tree)
        refs = gltf_refs(path, tree, allow)
    bad_buffer = next((r for r in refs if r.refused and r.kind == "buffer"), None)
    if bad_buffer is not None:
        raise bad_buffer.error(path)
    if draco:
        _require_draco(path, draco)
    notes: list[str] = []
    resolver = checked_resolver(path, allow)  # reads only what gltf_refs allowed
    with library_errors(path, fmt), captured(notes):
        if needs_plain(tree):  # meshopt, quantization, texture transforms: trimesh reads the plain rewrite
            try:
                plain = plain_glb(tree, read_container(path)[1])
            except InputError as e:
                raise InputError(f"{path}: {e}", code="E102") from None
            scene = trimesh.load_scene(io.BytesIO(plain), file_type="glb", resolver=resolver, process=False)
        elif modes.get(_GL_TRIANGLE_FAN):
            _register_fan_decoder()
            source = _fans_marked(tree, fmt, chunks)
            scene = trimesh.load_scene(io.BytesIO(source), file_type=fmt, resolver=resolver, process=False)
        else:
            scene = trimesh.load_scene(str(path), file_type=fmt, resolver=resolver, process=False)
    undecoded = [n for n in notes if "didn't decode" in n or "failed to process extension" in n]
    if undecoded:
        raise InputError(f"{path}: {undecoded[0]}", code="E102")
    raw = flatten_scene(path, scene, tree.get("materials"), tree.get("nodes") or [], tree.get("meshes"))
    raw.warnings += [r.warning() for r in refs if r.refused]
    raw.warnings += [r.missing_warning() for r in refs if r.missing and r.kind == "image"]
    raw.warnings += [warning("W104", f"trimesh: {n}") for n in notes]
    skipped = sum(c for m, c in modes.items() if m not in (_GL_TRIANGLES, _GL_TRIANGLE_STRIP, _GL_TRIANGLE_FAN))
    if skipped:
        raw.warnings.append(warning("W102", f"skipped {skipped} point or line primitives (only triangles are read)"))
    raw.metres_per_unit, raw.source_units = 1.0, "m"
    with contextlib.suppress(LookupError, TypeError):  # trimesh read it, so it is only a count
        raw.file_vertices = sum(tree["accessors"][p["attributes"]["POSITION"]]["count"]
                                for m in tree.get("meshes", []) for p in m.get("primitives", [])
                                if "POSITION" in p.get("attributes", {}))
    raw.file_faces, raw.polygons_triangulated = len(raw.faces), 0
    raw.nodes, raw.up_axis = len(tree.get("nodes", [])), "Y"
    return raw


def _gltf_json(path: Path, fmt: str, data: bytes) -> tuple[dict, list[bytes]]:
    """The glTF JSON and, for GLB, the raw chunks after it; InputError if the container is broken."""
    if fmt == "gltf":
        try:
            return json.loads(data.decode("utf-8")), []
        except (UnicodeDecodeError, ValueError) as e:
            raise InputError(f"{path}: not valid glTF JSON ({first_line(e)})", code="E102") from None
    hint = (" (it contains U+FFFD replacement bytes: it was re-encoded as UTF-8 text, "
            "e.g. committed to git as text)") if b"\xef\xbf\xbd" in data else ""
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF":
        raise InputError(f"{path}: not a GLB file (no glTF magic){hint}", code="E102")
    if version != 2:
        raise InputError(f"{path}: GLB version {version} is not supported (glTF 2.0 only){hint}", code="E102")
    if length > len(data):
        raise InputError(f"{path}: truncated or corrupt GLB: header says {length} bytes, "
                         f"file has {len(data)}{hint}", code="E102")
    json_len, json_type = struct.unpack_from("<I4s", data, 12)
    if json_type != b"JSON" or 20 + json_len > length:
        raise InputError(f"{path}: corrupt GLB: the first chunk is not a JSON chunk{hint}", code="E102")
    try:
        tree = json.loads(data[20:20 + json_len].decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise InputError(f"{path}: corrupt GLB: its JSON chunk does not parse ({first_line(e)}){hint}", code="E102") from None
    if not isinstance(tree, dict):
        raise InputError(f"{path}: corrupt GLB: its JSON chunk is not an object{hint}", code="E102")
    return tree, [data[20 + json_len + ((4 - json_len % 4) % 4):length]]


def _gltf_primitives(tree: dict) -> tuple[dict, int]:
    """({mode: primitive count}, Draco-compressed primitives) of a glTF JSON tree."""
    modes: dict[int, int] = {}
    draco = 0
    for m in tree.get("meshes", []):
        for p in m.get("primitives", []):
            mode = p.get("mode", _GL_TRIANGLES)
            modes[mode] = modes.get(mode, 0) + 1
            draco += _DRACO in p.get("extensions", {})
    return modes, draco


def _require_draco(path: Path, count: int) -> None:
    try:
        import DracoPy  # noqa: F401  (trimesh's decoder calls it)
    except ImportError:
        raise DependencyError(f"{path}: {count} primitives are Draco-compressed ({_DRACO}); "
                              "install DracoPy (pip install DracoPy) to read them") from None


def _register_fan_decoder() -> None:
    """Teach trimesh triangle fans (glTF mode 6), which it otherwise skips.

    Fan primitives are relabelled mode 4 and marked with a private extension;
    this handler, run by trimesh before it reads the primitive, replaces their
    indices by the fan's triangles (v0, v_i, v_i+1).
    """
    from trimesh.exchange.gltf.extensions import register_handler, unregistered

    if not unregistered([_FAN_EXTENSION], "primitive_preprocess"):
        return

    @register_handler(_FAN_EXTENSION, scope="primitive_preprocess")
    def _fan_to_triangles(context) -> None:
        prim, access = context["primitive"], context["accessors"]
        if "indices" in prim:
            fan = np.asarray(access[prim["indices"]]).reshape(-1).astype(np.int64)
        else:
            fan = np.arange(len(access[prim["attributes"]["POSITION"]]), dtype=np.int64)
        k = max(len(fan) - 2, 0)
        tris = np.column_stack([np.repeat(fan[:1], k), fan[1:1 + k], fan[2:2 + k]])
        access.append(tris.reshape(-1))
        prim["indices"] = len(access) - 1


def _fans_marked(tree: dict, fmt: str, chunks: list[bytes]) -> bytes:
    """The file re-packed with fan primitives marked for the fan decoder."""
    for m in tree.get("meshes", []):
        for p in m.get("primitives", []):
            if p.get("mode") == _GL_TRIANGLE_FAN:
                p["mode"] = _GL_TRIANGLES
                p.setdefault("extensions", {})[_FAN_EXTENSION] = {}
    text = json.dumps(tree, separators=(",", ":")).encode("utf-8")
    if fmt == "gltf":
        return text
    text += b" " * ((4 - len(text) % 4) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + b"".join(chunks)
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body

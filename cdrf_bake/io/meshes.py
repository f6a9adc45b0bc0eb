"""
Conventions: every length is metres; faces are triangles (quads and n-gons are
triangulated on load) with counter-clockwise winding seen from outside, so
normals point outward on closed parts; UVs have their origin at the bottom left
(OpenGL / OBJ convention) and are kept per face corner, so welding vertices by
position never destroys a UV seam.

Reading is done by libraries: trimesh for OBJ, PLY, STL, OFF and glTF/GLB (plus
DracoPy, through trimesh, for Draco-compressed glTF), usd-core (pxr) for
usda/usdc/usdz. What this module adds is the boundary around them: every
failure becomes one ``InputError`` line naming the file; formats are checked by
their magic bytes so a mislabelled or truncated file says so; glTF triangle
fans, which trimesh skips, are decoded; scenes are flattened with their world
transforms; lengths are converted to metres.

UVs are per corner. A scene whose primitives have UVs on some parts only
loads without UVs (with a warning): a partial UV set cannot be baked into, and
the unwrap stage makes a complete one. glTF UVs are flipped to a bottom-left
origin (by trimesh). trimesh reads glTF TEXCOORD_0 only on primitives that have
a material.
"""


from __future__ import annotations

import contextlib
import io
import json
import logging
import re
import struct
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import CdrfError, DependencyError, InputError, warning
from cdrf_bake.core.units import LENGTH_UNITS
from cdrf_bake.core.mesh import Mesh



FORMATS = {
    ".obj": "obj", ".ply": "ply", ".stl": "stl", ".off": "off",
    ".gltf": "gltf", ".glb": "glb",
    ".usd": "usd", ".usda": "usd", ".usdc": "usd", ".usdz": "usd",
}
#: formats that carry no unit: LoadOptions.units applies to these only.
UNITLESS_FORMATS = ("obj", "ply", "stl", "off")
#: units a unitless file may be declared in (--units).
LOAD_UNITS = ("m", "cm", "mm", "in")
_UNIT_NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres", "in": "inches"}
# a largest bounding box side outside this range, in metres, is implausible for
# an asset baked for subsurface scattering (1 mm .. 50 m)
_PLAUSIBLE_EXTENT = (1e-3, 50.0)
_TYPICAL_EXTENT = 0.3  # the unit suggested is the one that brings the extent nearest this

_GL_TRIANGLES, _GL_TRIANGLE_STRIP, _GL_TRIANGLE_FAN = 4, 5, 6
_FAN_EXTENSION = "CDRF_triangle_fan"  # private marker the fan decoder hooks into trimesh with
_DRACO = "KHR_draco_mesh_compression"


@dataclass(frozen=True)
class LoadOptions:
    """Options of the load stage; the CLI reads its defaults from here.

    units: length unit of formats that carry none (OBJ, PLY, STL, OFF): m, cm,
        mm or in. glTF is metres by definition and USD states metersPerUnit, so
        for those this is ignored (with a warning if it is not "m").
    """

    units: str = "m"

    def validate(self) -> "LoadOptions":
        if self.units not in LOAD_UNITS:
            raise InputError(f"--units must be one of {', '.join(LOAD_UNITS)} (got {self.units!r})")
        return self


@dataclass
class LoadInfo:
    """What load found, for the manifest and ``inspect``.

    format: obj, ply, stl, off, gltf, glb or usd.
    source_units: the unit the file's numbers were taken to be in ("mm", "m",
        "metersPerUnit=0.01", ...); unit_scale: the factor applied to reach metres.
    file_vertices / file_faces: counts as stored in the file (polygons, before
        triangulation; vertex rows before any seam split), None where the reader
        does not tell.
    vertices / faces: counts of the loaded Mesh (faces are triangles).
    polygons_triangulated: file faces with more than 3 corners (None if unknown).
    primitives: geometry instances concatenated (glTF primitives x nodes, USD
        mesh prims, OBJ material groups); nodes: scene nodes (glTF, USD prims).
    has_uv: the Mesh has corner UVs.
    warnings: each problem once, as a sentence.
    """

    path: str
    format: str
    source_units: str
    unit_scale: float
    vertices: int
    faces: int
    file_vertices: int | None = None
    file_faces: int | None = None
    polygons_triangulated: int | None = None
    primitives: int = 1
    nodes: int = 0
    has_uv: bool = False
    up_axis: str | None = None
    bbox_min: list = field(default_factory=list)
    bbox_max: list = field(default_factory=list)
    seconds: float = 0.0
    warnings: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class LoadResult:
    mesh: Mesh
    info: LoadInfo


@dataclass
class _Raw:
    """What a reader returns: geometry in file units plus what it learned."""

    vertices: np.ndarray
    faces: np.ndarray
    corner_uv: np.ndarray | None
    metres_per_unit: float | None = None  # None: unitless, LoadOptions.units decides
    source_units: str | None = None
    file_vertices: int | None = None
    file_faces: int | None = None
    polygons_triangulated: int | None = None
    primitives: int = 1
    nodes: int = 0
    points_only: int = 0  # vertices in point-cloud geometry (to explain "no faces")
    up_axis: str | None = None
    warnings: list = field(default_factory=list)


def load(path, opts: LoadOptions = LoadOptions()) -> LoadResult:
    """Read a mesh file into a triangle Mesh in metres.

    Supported: OBJ (triangles, quads, n-gons), PLY and STL (ASCII and binary),
    OFF, glTF/GLB (every node and primitive, world transforms applied; strips,
    fans and unindexed primitives; Draco with DracoPy installed) and USD
    (usda/usdc/usdz; metersPerUnit, world transforms, n-gons, leftHanded,
    primvars:st). Raises InputError, naming the file, for anything unreadable
    or invalid; DependencyError if a decoder is missing.

    UVs: corner_uv is set when every primitive has UVs. When only some do, the
    UVs are dropped with a warning: a partial UV set cannot be baked into, and
    the unwrap stage makes a complete one.
    """
    t0 = time.perf_counter()
    opts.validate()
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not a mesh file", code="E101")
    fmt = _format_of(path)
    head, size = _probe(path)
    _check_signature(path, fmt, head, size)
    raw = _READERS[fmt](path, head)
    if raw.metres_per_unit is None:
        scale, units = LENGTH_UNITS[opts.units], opts.units
    else:
        scale, units = raw.metres_per_unit, raw.source_units
        if opts.units != "m":
            raw.warnings.append(warning("W101", f"--units {opts.units} ignored: {fmt} states its own units ({units})"))
    mesh = _validated(path, raw)
    if scale != 1.0:
        mesh = Mesh(mesh.vertices * scale, mesh.faces, mesh.corner_uv)
    warns = list(raw.warnings)
    if raw.metres_per_unit is None:
        warns += _unit_warnings(float(np.ptp(mesh.bounds, axis=0).max()), opts.units)
    lo, hi = mesh.bounds
    info = LoadInfo(
        path=str(path), format=fmt, source_units=units, unit_scale=float(scale),
        vertices=len(mesh.vertices), faces=len(mesh.faces),
        file_vertices=raw.file_vertices, file_faces=raw.file_faces,
        polygons_triangulated=raw.polygons_triangulated, primitives=raw.primitives,
        nodes=raw.nodes, has_uv=mesh.corner_uv is not None, up_axis=raw.up_axis,
        bbox_min=lo.tolist(), bbox_max=hi.tolist(),
        seconds=time.perf_counter() - t0, warnings=_unique(warns),
    )
    return LoadResult(mesh, info)


def _format_of(path: Path) -> str:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        known = ", ".join(sorted(FORMATS))
        what = f"extension {path.suffix!r}" if path.suffix else "no extension"
        raise InputError(f"{path}: unsupported mesh format ({what}); supported: {known}", code="E102")
    return fmt


def _probe(path: Path) -> tuple[bytes, int]:
    """First bytes and size of a readable, non-empty file (InputError otherwise)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
            size = f.seek(0, io.SEEK_END)
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror or e}", code="E101") from None
    if size == 0:
        raise InputError(f"{path}: file is empty (0 bytes)", code="E102")
    return head, size


def _sniff(head: bytes) -> str | None:
    """The format a file's magic bytes prove, or None if they prove nothing."""
    text = head.lstrip()
    if head.startswith(b"glTF"):
        return "glb"
    if head.startswith(b"ply") and head[3:4] in (b"\n", b"\r"):
        return "ply"
    if head.startswith(b"PK\x03\x04"):
        return "usdz"
    if head.startswith(b"PXR-USDC"):
        return "usdc"
    if text.startswith(b"#usda"):
        return "usda"
    if text.startswith(b"{"):
        return "json"
    return None


_SNIFF_NAMES = {"glb": ("binary glTF (GLB)", ".glb"), "ply": ("PLY", ".ply"),
                "usdz": ("zip (USDZ?)", ".usdz"), "usdc": ("binary USD (usdc)", ".usdc"),
                "usda": ("USD text (usda)", ".usda"), "json": ("JSON (glTF?)", ".gltf")}
_ACCEPTS = {"obj": (), "ply": ("ply",), "stl": (), "off": (), "gltf": ("json",),
            "glb": ("glb",), "usd": ("usdz", "usdc", "usda")}


def _check_signature(path: Path, fmt: str, head: bytes, size: int) -> None:
    """Refuse a file whose bytes say it is another format, or a broken STL/GLB container."""
    sniffed = _sniff(head)
    if sniffed is not None and sniffed not in _ACCEPTS[fmt]:
        kind, ext = _SNIFF_NAMES[sniffed]
        raise InputError(f"{path}: looks like a {kind} file, not {path.suffix}: "
                         f"rename it to {path.with_suffix(ext).name}", code="E102")
    if fmt == "ply" and sniffed != "ply":
        raise InputError(f"{path}: not a PLY file (it does not start with a 'ply' line)", code="E102")
    if fmt == "off" and not _OFF_HEADER.match(head):
        raise InputError(f"{path}: not an OFF file (no 'OFF' header line)", code="E102")
    if fmt == "glb" and size < 20:
        raise InputError(f"{path}: truncated GLB ({size} bytes, the header alone is 20)", code="E102")
    if fmt == "stl":
        _check_stl(path, head, size)


_OFF_HEADER = re.compile(rb"(?:\s*#[^\n]*\n)*\s*[A-Z0-9]*OFF(?:\s|$)")


def _check_stl(path: Path, head: bytes, size: int) -> None:
    """A binary STL's size is 84 + 50 n; anything else must be ASCII ('solid ...')."""
    count = struct.unpack_from("<I", head, 80)[0] if len(head) >= 84 else None
    if count is not None and size == 84 + 50 * count:
        return
    if head.lstrip()[:5].lower() == b"solid" and b"\0" not in head[:1024]:
        return
    if count is None:
        raise InputError(f"{path}: not an STL file: too short for binary ({size} bytes) "
                         "and not ASCII (no 'solid' line)", code="E102")
    raise InputError(f"{path}: truncated or invalid STL: not ASCII (no 'solid' line), and as binary "
                     f"its header says {count} triangles = {84 + 50 * count} bytes, "
                     f"but the file has {size}", code="E102")


def _validated(path: Path, raw: _Raw) -> Mesh:
    """The Mesh of a reader's output, or InputError for anything that is not a surface."""
    v = np.ascontiguousarray(raw.vertices, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(raw.faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        if raw.points_only or len(v):
            n = raw.points_only or len(v)
            raise InputError(f"{path}: has {n} vertices but no faces (only points or lines): "
                             "a surface mesh is needed", code="E104")
        raise InputError(f"{path}: no faces found (empty, or not a valid {path.suffix[1:].upper()} file)", code="E104")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise InputError(f"{path}: {int(bad.sum())} of {len(v)} vertices have NaN or infinite coordinates", code="E103")
    out = (f < 0) | (f >= len(v))
    if out.any():
        raise InputError(f"{path}: {int(out.any(axis=1).sum())} faces have vertex indices outside "
                         f"0..{len(v) - 1}", code="E102")
    uv = raw.corner_uv
    if uv is not None:
        uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(len(f), 3, 2)
        if not np.isfinite(uv).all():
            raw.warnings.append(warning("W103", "UVs contain NaN or infinite values: UVs dropped"))
            uv = None
    return Mesh(v, f, uv)


def _unit_warnings(extent_m: float, units: str) -> list[str]:
    """One warning if the largest bounding box side, metres, is implausible for the declared unit."""
    lo, hi = _PLAUSIBLE_EXTENT
    if lo <= extent_m <= hi or extent_m == 0:
        return []
    in_file_units = extent_m / LENGTH_UNITS[units]
    best = min(LOAD_UNITS, key=lambda u: abs(np.log(in_file_units * LENGTH_UNITS[u] / _TYPICAL_EXTENT)))
    if best == units:
        return []
    return [warning("W101", f"extent {extent_m:.3g} m suggests {_UNIT_NAMES[best]}: pass --units {best}")]


def _unique(items: list[str]) -> list[str]:
    return list(dict.fromkeys(items))


@contextlib.contextmanager
def _library_errors(path: Path, fmt: str):
    """Turn whatever a library raises into one InputError line naming the file."""
    try:
        yield
    except CdrfError:
        raise
    except MemoryError:
        raise InputError(f"{path}: out of memory reading it as {fmt.upper()} (corrupt counts?)", code="E102") from None
    except FileNotFoundError as e:
        raise InputError(f"{path}: cannot read as {fmt.upper()}: a file it refers to is missing "
                         f"({e.filename or e})", code="E102") from None
    except IndexError as e:
        raise InputError(f"{path}: cannot read as {fmt.upper()}: an index is out of range ({_first_line(e)})", code="E102") from None
    except Exception as e:  # noqa: BLE001 - the libraries raise anything at all
        why = _first_line(e)
        if "bad_alloc" in why:
            why = "it asks for more memory than the file can hold (corrupt array sizes?)"
        raise InputError(f"{path}: cannot read as {fmt.upper()}: {why}", code="E102") from None


def _first_line(e: BaseException) -> str:
    try:
        text = str(e).strip()
    except Exception:  # noqa: BLE001 - pxr fails to decode messages quoting binary garbage
        text = "(the library's message is not readable text)"
    # pxr wraps the useful sentence as "Error in 'fn' at line N in file F : 'message'"
    if text.startswith("Error in ") and " : '" in text:
        text = text.split("\n\tError in ")[0].split(" : '", 1)[1].rstrip().rstrip("'")
        text = " ".join(text.split())
    line = text.splitlines()[0] if text else ""
    return f"{type(e).__name__}: {line}" if line else type(e).__name__


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@contextlib.contextmanager
def _captured(messages: list):
    """Collect trimesh's log warnings and Python warnings into ``messages``."""
    logger = logging.getLogger("trimesh")
    handler = _Collect()
    logger.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield
    finally:
        logger.removeHandler(handler)
        messages += handler.messages + [str(w.message) for w in caught]


# --- trimesh formats: OBJ, PLY, STL, OFF, glTF -------------------------------

def _read_trimesh(path: Path, head: bytes) -> _Raw:
    import trimesh

    fmt = FORMATS[path.suffix.lower()]
    notes: list[str] = []
    kwargs = {"skip_materials": True} if fmt == "obj" else {}
    with _library_errors(path, fmt), _captured(notes):
        scene = trimesh.load_scene(str(path), file_type=fmt, process=False, **kwargs)
    raw = _flatten_scene(path, scene)
    raw.warnings += [warning("W104", f"trimesh: {n}") for n in notes]
    raw.file_vertices, raw.file_faces, raw.polygons_triangulated = _file_counts(path, fmt, head, len(raw.faces))
    raw.nodes = 0
    return raw


_OBJ_NGON = re.compile(rb"^f[ \t]+\S+[ \t]+\S+[ \t]+\S+[ \t]+[^\s#]", re.M)


def _file_counts(path: Path, fmt: str, head: bytes, triangles: int):
    """(vertices, polygons, polygons with > 3 corners) as the file states them, where cheap."""
    if fmt == "obj":
        data = b"\n" + path.read_bytes()
        nv, nf = data.count(b"\nv ") + data.count(b"\nv\t"), data.count(b"\nf ") + data.count(b"\nf\t")
        ngons = 0 if nf == triangles else len(_OBJ_NGON.findall(data))
        return nv, nf, ngons
    if fmt == "stl":  # a triangle soup: three vertices per triangle
        return 3 * triangles, triangles, 0
    counts = None
    if fmt == "ply":
        text = head.split(b"end_header")[0].decode("latin-1")
        nv = re.search(r"element\s+vertex\s+(\d+)", text)
        nf = re.search(r"element\s+face\s+(\d+)", text)
        if nv and nf:
            counts = int(nv.group(1)), int(nf.group(1))
    elif fmt == "off":
        lines = [ln.split("#")[0].split() for ln in head.decode("latin-1").splitlines()]
        lines = [ln for ln in lines if ln]
        if lines and lines[0][0].endswith("OFF"):
            nums = lines[0][1:] if len(lines[0]) > 1 else (lines[1] if len(lines) > 1 else [])
            if len(nums) >= 2 and all(n.isdigit() for n in nums[:2]):
                counts = int(nums[0]), int(nums[1])
    if counts is None:
        return None, None, None
    # all-triangle files triangulate to themselves; otherwise the count is unknown
    return counts[0], counts[1], 0 if counts[1] == triangles else None


def _flatten_scene(path: Path, scene) -> _Raw:
    """Concatenate every mesh instance of a trimesh Scene with its world transform."""
    import trimesh

    verts, faces, uvs = [], [], []
    points = skipped = offset = 0
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        g = scene.geometry[name]
        if isinstance(g, trimesh.PointCloud):
            points += len(g.vertices)
            continue
        if not isinstance(g, trimesh.Trimesh):
            skipped += 1
            continue
        v = np.asarray(g.vertices, dtype=np.float64)
        f = np.asarray(g.faces, dtype=np.int64).reshape(-1, 3)
        if len(f) and (f.min() < 0 or f.max() >= len(v)):  # checked per part: offsets would hide it
            raise InputError(f"{path}: {name}: faces index vertices outside 0..{len(v) - 1}", code="E102")
        t = np.asarray(transform, dtype=np.float64)
        if not np.allclose(t, np.eye(4)):
            v = v @ t[:3, :3].T + t[:3, 3]
            if np.linalg.det(t[:3, :3]) < 0:
                f = f[:, [0, 2, 1]]  # a mirroring transform turns the winding inside out
        uv = getattr(g.visual, "uv", None) if g.visual is not None else None
        uv = None if uv is None else np.asarray(uv, dtype=np.float64)
        has_uv = uv is not None and uv.ndim == 2 and uv.shape[1] >= 2 and len(uv) == len(v) > 0
        uvs.append(uv[:, :2][f] if has_uv else None)
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
    warns = []
    if skipped:
        warns.append(warning("W102", f"skipped {skipped} line or curve geometries (only surfaces are read)"))
    if points and faces:
        warns.append(warning("W102", f"skipped {points} point-cloud vertices (only surfaces are read)"))
    corner_uv = _merge_uvs(uvs, faces, warns)
    if not verts:
        return _Raw(np.zeros((0, 3)), np.zeros((0, 3), np.int64), None, points_only=points, warnings=warns)
    return _Raw(np.concatenate(verts), np.concatenate(faces), corner_uv,
                primitives=len(verts), nodes=len(scene.graph.nodes), points_only=points, warnings=warns)


def _merge_uvs(uvs: list, faces: list, warns: list) -> np.ndarray | None:
    """Corner UVs of all parts, or None (with a warning) unless every part has them."""
    have = [u is not None for u, f in zip(uvs, faces) if len(f)]
    if not have or not any(have):
        return None
    if not all(have):
        warns.append(warning("W103", f"only {sum(have)} of {len(have)} primitives have UVs: UVs dropped "
                             "(the unwrap stage makes a complete set)"))
        return None
    return np.concatenate([u for u, f in zip(uvs, faces) if len(f)])


def _read_gltf(path: Path, head: bytes) -> _Raw:
    """glTF/GLB through trimesh, after checking the container and decoders ourselves."""
    import trimesh

    fmt = FORMATS[path.suffix.lower()]
    data = path.read_bytes()
    tree, chunks = _gltf_json(path, fmt, data)
    with _library_errors(path, fmt):  # a JSON tree of the wrong shape
        modes, draco = _gltf_primitives(tree)
    if draco:
        _require_draco(path, draco)
    notes: list[str] = []
    resolver = trimesh.resolvers.FilePathResolver(str(path))
    with _library_errors(path, fmt), _captured(notes):
        if modes.get(_GL_TRIANGLE_FAN):
            _register_fan_decoder()
            source = _fans_marked(tree, fmt, chunks)
            scene = trimesh.load_scene(io.BytesIO(source), file_type=fmt, resolver=resolver, process=False)
        else:
            scene = trimesh.load_scene(str(path), file_type=fmt, resolver=resolver, process=False)
    undecoded = [n for n in notes if "didn't decode" in n or "failed to process extension" in n]
    if undecoded:
        raise InputError(f"{path}: {undecoded[0]}", code="E102")
    raw = _flatten_scene(path, scene)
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
            raise InputError(f"{path}: not valid glTF JSON ({_first_line(e)})", code="E102") from None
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
        raise InputError(f"{path}: corrupt GLB: its JSON chunk does not parse ({_first_line(e)}){hint}", code="E102") from None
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


# --- USD ---------------------------------------------------------------------

def _read_usd(path: Path, head: bytes) -> _Raw:
    """USD in an isolated worker: a corrupt file can crash usd-core or ask it for terabytes,
    and the address-space cap that turns the latter into an error must not bind the parent."""
    from cdrf_bake.core.isolate import run_isolated

    return run_isolated(_read_usd_here, path, head, stage="load", library="usd-core")


def _read_usd_here(path: Path, head: bytes) -> _Raw:
    try:
        from pxr import Usd, UsdGeom
    except ImportError:
        raise DependencyError(f"{path}: reading USD needs usd-core (pip install usd-core)") from None
    native: list[str] = []
    budget = _usd_memory_budget(path)
    with _library_errors(path, "usd"), _native_stderr(native), _address_space_limit(budget):
        stage = Usd.Stage.Open(str(path))
        if stage is None:
            raise InputError(f"{path}: USD could not open the stage", code="E102")
        time_code = Usd.TimeCode.EarliestTime()
        parts, warns, nodes = [], [], 0
        for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
            nodes += 1
            if prim.IsA(UsdGeom.PointInstancer):
                warns.append(warning("W102", "skipped PointInstancer prims (instanced geometry is not expanded)"))
            if not prim.IsA(UsdGeom.Mesh):
                continue
            img = UsdGeom.Imageable(prim)
            if img.ComputeVisibility(time_code) == UsdGeom.Tokens.invisible:
                continue
            if img.ComputePurpose() in (UsdGeom.Tokens.proxy, UsdGeom.Tokens.guide):
                continue
            parts.append(_usd_mesh(path, UsdGeom.Mesh(prim), time_code, warns))
        metres = float(UsdGeom.GetStageMetersPerUnit(stage))
        authored = UsdGeom.StageHasAuthoredMetersPerUnit(stage)
        up_axis = str(UsdGeom.GetStageUpAxis(stage))
    warns += [warning("W104", f"usd: {line}") for line in native]
    if not authored:
        warns.append(warning("W101", f"metersPerUnit is not authored: using the USD fallback {metres:g}"))
    if not metres > 0:
        raise InputError(f"{path}: metersPerUnit must be > 0 (got {metres})", code="E102")
    parts = [p for p in parts if p is not None]
    if not parts:
        return _Raw(np.zeros((0, 3)), np.zeros((0, 3), np.int64), None, nodes=nodes, warnings=warns)
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    corner_uv = _merge_uvs([p[2] for p in parts], [p[1] for p in parts], warns)
    return _Raw(
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] + o for p, o in zip(parts, offsets)]),
        corner_uv, metres_per_unit=metres, source_units=f"metersPerUnit={metres:g}",
        file_vertices=sum(len(p[0]) for p in parts), file_faces=sum(p[3] for p in parts),
        polygons_triangulated=sum(p[4] for p in parts), primitives=len(parts), nodes=nodes,
        up_axis=up_axis, warnings=warns)


def _usd_memory_budget(path: Path) -> int:
    """Bytes of address space USD may add while reading ``path``: 2 GiB or 64x the file
    (plus 128 MiB a core), at most the machine's memory. A corrupt usdc can ask for terabytes (it states array
    sizes); with a limit USD reports std::bad_alloc instead of being killed for memory."""
    import os

    # plus thread stacks and malloc arenas, which USD's worker threads reserve per core
    want = max(2 << 30, 64 * path.stat().st_size) + (128 << 20) * (os.cpu_count() or 1)
    try:
        return min(want, os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return want


@contextlib.contextmanager
def _address_space_limit(extra: int):
    """Cap this process's address space at its current size plus ``extra`` bytes, for the block."""
    import os

    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        with open("/proc/self/statm") as f:
            limit = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE") + extra
    except (ImportError, OSError, ValueError):  # not Linux: no cap
        yield
        return
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    if soft != resource.RLIM_INFINITY and soft <= limit:  # already capped tighter
        yield
        return
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@contextlib.contextmanager
def _native_stderr(lines: list):
    """Collect what native code writes to file descriptor 2 (USD's diagnostics) into ``lines``."""
    import os
    import sys
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable descriptor 2: let it be
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(1 << 16).decode("utf-8", "replace")
            # "Warning: in _ReportErrors at line 3326 of .../stage.cpp -- In </m>: ..." -> "In </m>: ..."
            text = re.sub(r"(?m)^(Warning|Error|Coding Error): in \S+ at line \d+ of \S+ -- ", "", text)
            lines += _unique([" ".join(ln.split()) for ln in text.splitlines() if ln.strip()])[:5]


def _usd_mesh(path: Path, mesh, time_code, warns: list):
    """(world vertices, triangles, corner UVs or None, polygons, n-gons) of one UsdGeom.Mesh."""
    from pxr import UsdGeom

    points = mesh.GetPointsAttr().Get(time_code)
    counts = mesh.GetFaceVertexCountsAttr().Get(time_code)
    indices = mesh.GetFaceVertexIndicesAttr().Get(time_code)
    if points is None or counts is None or indices is None or len(counts) == 0:
        return None
    v = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    name = mesh.GetPath()
    if counts.sum() != len(indices) or (counts < 0).any():
        raise InputError(f"{path}: faceVertexCounts of {name} sum to {counts.sum()}, "
                         f"but it has {len(indices)} faceVertexIndices", code="E102")
    corners = _fan_corners(counts)  # (t, 3) positions into faceVertexIndices
    if (counts < 3).any():
        warns.append(warning("W102", f"{name}: skipped {int((counts < 3).sum())} faces with fewer than 3 vertices"))
    if len(indices) and (indices.min() < 0 or indices.max() >= len(v)):
        raise InputError(f"{path}: faceVertexIndices of {name} are outside 0..{len(v) - 1}", code="E102")
    faces = indices[corners]
    uv = _usd_uv(mesh, time_code, len(v), len(indices), corners, faces, warns)
    world = np.array(mesh.ComputeLocalToWorldTransform(time_code), dtype=np.float64)
    v = v @ world[:3, :3] + world[3, :3]  # Gf matrices act on row vectors
    left = mesh.GetOrientationAttr().Get(time_code) == UsdGeom.Tokens.leftHanded
    if left != (np.linalg.det(world[:3, :3]) < 0):
        faces = faces[:, [0, 2, 1]]
        uv = None if uv is None else uv[:, [0, 2, 1]]
    return v, faces, uv, len(counts), int((counts > 3).sum())


def _fan_corners(counts: np.ndarray) -> np.ndarray:
    """(t, 3) face-vertex positions of the fan triangulation of polygons with these counts."""
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = np.maximum(counts - 2, 0)
    poly = np.repeat(np.arange(len(counts)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # 0.. within a polygon
    s = start[poly]
    return np.column_stack([s, s + k + 1, s + k + 2])


def _usd_uv(mesh, time_code, n_points, n_corners, corners, faces, warns):
    """Corner UVs from primvars:st (or the first texCoord2f primvar), or None."""
    from pxr import Sdf, UsdGeom

    api = UsdGeom.PrimvarsAPI(mesh)
    pv = api.GetPrimvar("st")
    if not (pv and pv.HasValue()):
        pv = next((p for p in api.GetPrimvarsWithValues()
                   if p.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray), None)
    if not pv:
        return None
    values = pv.ComputeFlattened(time_code)
    if values is None:
        return None
    st = np.asarray(values, dtype=np.float64)
    interp = pv.GetInterpolation()
    if st.ndim != 2 or st.shape[1] != 2:
        warns.append(warning("W103", f"{mesh.GetPath()}: {pv.GetName()} is {pv.GetTypeName()}, not 2D: not used as UVs"))
        return None
    if interp == UsdGeom.Tokens.faceVarying and len(st) == n_corners:
        return st[corners]
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(st) == n_points:
        return st[faces]
    warns.append(warning("W103", f"{mesh.GetPath()}: {pv.GetName()} has {interp} interpolation with "
                         f"{len(st)} values: not used as UVs"))
    return None


_READERS = {"obj": _read_trimesh, "ply": _read_trimesh, "stl": _read_trimesh, "off": _read_trimesh,
            "gltf": _read_gltf, "glb": _read_gltf, "usd": _read_usd}


# --- topology ----------------------------------------------------------------


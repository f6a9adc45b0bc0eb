"""The files an input mesh refers to, and which of them may be read.

Build farms bake files they did not write, so a mesh file may only pull in its own files: a
reference (a glTF buffer or image URI, an OBJ ``mtllib`` or ``map_*``, a USD sublayer, reference,
payload or asset path) is read when it resolves (symlinks followed) inside the input's folder,
or inside a folder the user allows (``--allow-refs DIR``, LoadOptions.allow_refs).  It is refused
when it is absolute, escapes the folder (``..``, a symlink out), or is a URI with a scheme
(``file:``, ``http:``, ...): a ``file:`` URI is allowed only inside an allowed folder, a network
URI never.  ``data:`` URIs carry their bytes and are no file.  A refused buffer the geometry needs
is an InputError (E106); a refused texture or material file is a warning (W105) naming it, and
the bake goes on without it.  Nothing refused is read, embedded in an output, named in the
depfile or hashed into the cache key (cdrf_bake.pipeline.cache.input_dependencies asks here).
In a cluster task's bake of a mirror of the client's files, an absolute path or file: URI is read
in the mirror (cdrf_bake.core.mirror.inside), so it is judged as on the client.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlparse

from cdrf_bake.core.errors import InputError, warning
from cdrf_bake.core.mirror import inside

_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")
_DRIVE = re.compile(r"^[A-Za-z]:[\\/]")  # C:\x or C:/x: an absolute Windows path, not a scheme


@dataclass(frozen=True)
class Ref:
    """One reference of an input: ``name`` as the file spells it, what it is (``kind``: "buffer",
    "image", "material library", "texture (map_Kd)", "USD layer", "USD asset"), the file it resolves
    to (None: a data: URI or a network URI) and why it is refused ("" when it may be read)."""

    name: str
    kind: str
    path: Path | None
    refused: str = ""

    @property
    def readable(self) -> bool:
        """Allowed, and a file that is there: what the depfile lists and the cache key hashes."""
        return not self.refused and self.path is not None and self.path.is_file()

    @property
    def missing(self) -> bool:
        """Allowed, but no file is there."""
        return not self.refused and self.path is not None and not self.path.is_file()

    def _hint(self) -> str:
        no_folder_helps = "are never read" in self.refused or "usable" in self.refused
        return "" if no_folder_helps else "; pass --allow-refs DIR to allow a folder"

    def warning(self):
        """The W105 warning of a refused texture or material file (without the input's name: a load
        result is cached by content, and a copy elsewhere shares it)."""
        return warning("W105", f"{self.kind} {self.name!r} not read: {self.refused}" + self._hint())

    def missing_warning(self):
        """The W105 warning of an allowed texture or material file that is not there."""
        return warning("W105", f"{self.kind} {self.name!r} not read: no such file beside the input; "
                       "the asset keeps the material's factors without it")

    def error(self, input_path) -> InputError:
        """The E106 error of a refused file the geometry needs."""
        return InputError(f"{input_path}: {self.kind} {self.name!r} not read: {self.refused}" + self._hint(),
                          code="E106")


def input_folder(input_path) -> Path:
    """The folder whose files an input may read: its parent, symlinks resolved."""
    return Path(os.path.abspath(input_path)).parent.resolve()


def allowed_folders(allow) -> tuple[Path, ...]:
    """The ``--allow-refs`` folders, resolved."""
    return tuple(Path(os.path.abspath(os.path.expanduser(str(d)))).resolve() for d in allow or ())


def _inside(path: Path, folders) -> bool:
    return any(path == f or path.is_relative_to(f) for f in folders)


def check(input_path, name: str, kind: str, allow=(), base: Path | None = None) -> Ref:
    """The reference ``name`` of ``input_path`` (relative to ``base``, default the input's folder; a USD
    layer's paths are relative to that layer), resolved and judged by the rules above."""
    try:
        return _check(input_path, name, kind, allow, base)
    except (OSError, RuntimeError, ValueError):  # a NUL byte, a symlink loop: nothing to read
        return Ref(name, kind, None, "not a usable file name")


def _check(input_path, name: str, kind: str, allow, base) -> Ref:
    text = name.strip()
    folder, allowed = input_folder(input_path), allowed_folders(allow)
    base = Path(os.path.abspath(base)) if base is not None else Path(os.path.abspath(input_path)).parent
    if text.startswith("data:"):
        return Ref(name, kind, None)
    if _SCHEME.match(text) and not _DRIVE.match(text):
        url = urlparse(text)
        if url.scheme.lower() != "file":
            return Ref(name, kind, None, f"{url.scheme}: URIs are never read (only files, and data: URIs)")
        path = inside(Path(unquote(url.path))).resolve()
        if _inside(path, allowed):
            return Ref(name, kind, path)
        return Ref(name, kind, path, "a file: URI (outside every --allow-refs folder)")
    raw = Path(text.replace("\\", "/"))
    plain = Path(unquote(text).replace("\\", "/"))  # glTF URIs are percent-encoded
    if raw.is_absolute() or plain.is_absolute() or _DRIVE.match(text):
        path = inside(plain).resolve()
        if _inside(path, allowed):
            return Ref(name, kind, path)
        return Ref(name, kind, path, "an absolute path")
    candidates = [(base / plain).resolve(), (base / raw).resolve()]
    path = next((c for c in candidates if c.exists()), candidates[0])
    if all(_inside(c, (folder, *allowed)) for c in candidates):
        return Ref(name, kind, path)
    return Ref(name, kind, path, f"it resolves outside the input's folder {folder}")


# --- what each format refers to -------------------------------------------------------------------

def gltf_refs(input_path, tree: dict, allow=()) -> list[Ref]:
    """The buffer and image URIs of a glTF JSON tree (GLB included: its extra buffers and images)."""
    refs = []
    for kind, items in (("buffer", tree.get("buffers")), ("image", tree.get("images"))):
        for item in items if isinstance(items, list) else ():
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str):
                refs.append(check(input_path, uri, kind, allow))
    return refs


_MTLLIB = re.compile(rb"^[ \t]*mtllib[ \t]+([^\r\n#]+)", re.M)
_MAP = re.compile(r"^[ \t]*(map_\w+|bump|disp|decal|refl|norm)[ \t]+([^\r\n#]+)", re.M | re.I)


def _map_name(args: str) -> str:
    """The file name of an .mtl map statement's arguments: the options (-o u v w, -bm f, ...) skipped."""
    words = args.split()
    takes = {"-blendu": 1, "-blendv": 1, "-boost": 1, "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1,
             "-clamp": 1, "-bm": 1, "-imfchan": 1, "-type": 1}
    i = 0
    while i < len(words) and words[i].startswith("-") and words[i].lower() in takes:
        n = takes[words[i].lower()]
        i += 1
        while n and i < len(words):  # -o/-s/-t take one to three numbers
            try:
                float(words[i])
            except ValueError:
                break
            i, n = i + 1, n - 1
    return " ".join(words[i:])


def obj_refs(input_path, allow=()) -> list[Ref]:
    """An OBJ's ``mtllib`` files and, of each one that may be read, its map files (relative to the
    OBJ's folder, where trimesh looks for them)."""
    try:
        data = Path(input_path).read_bytes()
    except OSError:
        return []
    refs = []
    libs = []
    for m in _MTLLIB.finditer(data):
        name = m.group(1).decode("utf-8", "replace").strip()
        whole = check(input_path, name, "material library", allow)
        # "mtllib a.mtl b.mtl" names two files (the OBJ spec); a name with spaces is one file that is there
        libs += [whole] if whole.readable or len(name.split()) == 1 else \
            [check(input_path, n, "material library", allow) for n in name.split()]
    for lib in libs:
        refs.append(lib)
        if not lib.readable:
            continue
        try:
            text = lib.path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            continue
        for mm in _MAP.finditer(text):
            tex = _map_name(mm.group(2))
            if tex:
                refs.append(check(input_path, tex, f"texture ({mm.group(1)})", allow))  # trimesh: beside the OBJ
    return refs


def usd_refs(input_path, allow=()) -> list[Ref]:
    """Every sublayer, reference and payload (kind "USD layer") and asset path ("USD asset": textures
    and the like) of a USD file and of the layers it may read, authored paths judged before any
    of those layers is opened.  [] when usd-core is missing or the root does not parse (the
    loader says so).  A .usdz is a package: the files it holds (relative paths that stay inside
    it) are not listed; what its layers name outside it (absolute, ``..``, URIs) is judged as any."""
    try:
        from pxr import Sdf, UsdUtils
    except ImportError:
        return []
    refs, seen, todo = [], set(), [Path(os.path.abspath(input_path))]
    while todo:
        layer_path = todo.pop(0)
        if layer_path.resolve() in seen:
            continue
        seen.add(layer_path.resolve())
        try:
            layer = Sdf.Layer.FindOrOpen(str(layer_path))
            layers = set(layer.GetCompositionAssetDependencies()) if layer is not None else set()
            sub, ref, pay = UsdUtils.ExtractExternalReferences(str(layer_path))
        except Exception:  # noqa: BLE001 - a layer that does not parse: usd-core reports it when composing
            continue
        package = layer_path.suffix.lower() == ".usdz"
        for name in sorted(set(sub) | set(ref) | set(pay)):
            kind = "USD layer" if name in layers else "USD asset"
            if package and _in_package(name):
                continue
            r = check(input_path, name, kind, allow, base=layer_path.parent)
            if any(x.path == r.path and x.kind == r.kind for x in refs if r.path is not None):
                continue
            refs.append(r)
            if kind == "USD layer" and r.readable and r.path.suffix.lower() != ".usdz":
                todo.append(r.path)
    return refs


def _in_package(name: str) -> bool:
    """A path a .usdz layer names that stays inside the package: relative, no scheme, not escaping."""
    text = name.strip().replace("\\", "/")
    if not text or _SCHEME.match(text) or _DRIVE.match(text) or text.startswith("/"):
        return False
    return not os.path.normpath(text).startswith("..")


def references(input_path, allow=()) -> list[Ref]:
    """Every reference of an input file, judged (the depfile and the cache key take the readable ones)."""
    import json
    import struct

    path = Path(input_path)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        return obj_refs(path, allow)
    if suffix in (".usd", ".usda", ".usdc", ".usdz"):
        return usd_refs(path, allow)
    if suffix not in (".gltf", ".glb"):
        return []
    try:
        data = path.read_bytes()
        if suffix == ".glb":
            data = data[20:20 + struct.unpack_from("<I", data, 12)[0]]
        tree = json.loads(data.decode("utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, struct.error):
        return []  # the loader reports what is wrong with it
    return gltf_refs(path, tree, allow) if isinstance(tree, dict) else []


def resolver(input_path, allow=(), refused: list | None = None):
    """A trimesh resolver for ``input_path`` that reads only what :func:`check` allows (a refused
    name raises ValueError and is appended to ``refused``): trimesh's own FilePathResolver would
    also try the name's last component beside the input, and follows absolute paths in trimesh 4."""
    import trimesh

    class Checked(trimesh.resolvers.FilePathResolver):
        def get(self, name):
            ref = check(input_path, name, "file", allow)
            if ref.refused or ref.path is None:
                if refused is not None:
                    refused.append(ref)
                raise ValueError(f"{name!r} not read: {ref.refused}")
            return ref.path.read_bytes()

        def namespaced(self, namespace):
            return self

    return Checked(str(input_path))

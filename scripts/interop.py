"""Which tool keeps what of a cdrf-bake asset: bake a small mesh once, run each tool of a real
pipeline on its GLB, and measure what came out (issue 16's table in the README).

    python scripts/interop.py [--json] [--mesh PATH | --glb PATH] [--material-uvs] [--normal-map]
                              [--keep DIR] [--size WxH] [--no-render]

The tools are the ones scripts/install.sh --test installs, pinned: glTF-Transform's CLI 4.5.1 and
gltfpack 1.3.0 (npm, in the git-ignored .tools/node_modules/.bin, else on PATH) and Blender 5.0.1 as
a Python module (bpy, in its own venv .tools/blender; each round trip runs in a subprocess of it).  The bake is
the bundled Spot at BAKE_ARGS (500 faces, read in centimetres so that the curvature matters), or
--mesh / --glb; --material-uvs rewrites it as for a textured input (two UV sets).  Each step reads
the bake's GLB and writes a GLB into a folder of its own, without the bake's sidecars (EXR, PNG,
LUT): the loader must find the curvature and the CDRF parameters in the file itself, as when the
output travels alone; the reference render is of the bake's GLB copied alone the same way.  Per
step the table gives:

* attributes: the primitive's vertex attributes afterwards;
* images / textures: how many entries the file has;
* extras.cdrf: whether the material still holds the CDRF parameters;
* curvature via volume / diffuse transmission: whether KHR_materials_volume.thicknessTexture /
  KHR_materials_diffuse_transmission.diffuseTransmissionTexture still reaches an image, with that
  image's PNG bit depth (the bake writes 16 bits) and whether it is byte-identical to the bake's;
* normal map (with --normal-map, the bake with NORMAL_ARGS): TANGENT's component type after the step,
  and whether material.normalTexture still reaches the bake's 16-bit PNG on the curvature's UV set (its
  texCoord and KHR_texture_transform equal to the curvature slot's: one UV set serves both maps);
* p99 |render - ref|: cdrf_bake's loader (load_asset, rebuilding MikkTSpace tangents when a tool
  dropped TANGENT, as ``cdrf-bake preview`` does) reads the output and render_asset draws it
  (Lambert | CDRF, --size per panel, the unprocessed asset's camera); the 99th percentile over the
  pixels either render covers of the largest per-channel |difference| to the render of the
  unprocessed asset, linear radiance (unit light), in the CDRF panel; in brackets the same in the
  Lambert panel, which the curvature does not enter: what the geometry alone moved (quantized
  normals: about 5e-3 after gltf-transform optimize and gltfpack -cc).  Otherwise the loader's
  one-line error.

Importable (tests/test_interop.py loads it by path): bake, with_material_uvs, STEPS, have, run_step,
inspect, Renderer, load_with_tangents.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOOLS_BIN = ROOT / ".tools" / "node_modules" / ".bin"
# Blender 5 as a module (bpy) in a venv of its own (scripts/install.sh --test): it caps numpy below 2
BLENDER_PYTHON = Path(os.environ.get("CDRF_BLENDER_PYTHON") or ROOT / ".tools" / "blender" / "bin" / "python")
DEFAULT_MESH = ROOT / "examples" / "data" / "spot.obj"
# the smallest bake that runs every stage (tests/helpers.SPOT_SMALL: a 500-face Spot bakes in seconds),
# its OBJ numbers read as centimetres: a 1.7 cm Spot, whose curvature (sigma up to ~0.3 rad with
# marble) makes CDRF differ visibly from Lambert, so a lost or wrong curvature shows in the render
BAKE_ARGS = ("--quality", "draft", "--target-faces", "500", "--texture-size", "64", "--formats", "glb",
             "--preview-size", "96x48", "--units", "cm")
# the normal-map case (issue 18): the same bake with the tangent-space normal map (TANGENT + normalTexture,
# 16-bit RGB PNG on the curvature's UV set); --quality draft alone leaves it out
NORMAL_ARGS = ("--outputs", "assets,textures,lut,shaders,preview,normal")
_COMPONENT = {5126: "float", 5120: "8-bit", 5121: "8-bit", 5122: "16-bit", 5123: "16-bit"}
CURVATURE_SLOTS = (("volume", "KHR_materials_volume", "thicknessTexture"),
                   ("diffuse_transmission", "KHR_materials_diffuse_transmission", "diffuseTransmissionTexture"))


@dataclass(frozen=True)
class Step:
    """One tool run: ``tool`` is an executable name ("gltf-transform", "gltfpack") or "bpy" (a
    Blender round trip; ``args`` then are export_scene.gltf keyword arguments as "key=value", and
    "active_uv=n" makes UV map n the active one before the export)."""

    name: str
    tool: str
    args: tuple[str, ...] = ()


STEPS = (
    Step("gltf-transform copy", "gltf-transform", ("copy", "{in}", "{out}")),
    Step("gltf-transform prune", "gltf-transform", ("prune", "{in}", "{out}")),
    Step("gltf-transform optimize", "gltf-transform", ("optimize", "{in}", "{out}")),
    Step("gltf-transform optimize --texture-compress false", "gltf-transform",
         ("optimize", "{in}", "{out}", "--texture-compress", "false")),
    Step("gltf-transform optimize --texture-compress false --simplify false --meshopt-level medium", "gltf-transform",
         ("optimize", "{in}", "{out}", "--texture-compress", "false", "--simplify", "false", "--meshopt-level",
          "medium")),
    Step("gltfpack", "gltfpack", ("-i", "{in}", "-o", "{out}")),
    Step("gltfpack -ke", "gltfpack", ("-i", "{in}", "-o", "{out}", "-ke")),
    Step("gltfpack -cc", "gltfpack", ("-i", "{in}", "-o", "{out}", "-cc")),
    Step("gltfpack -cc -ke", "gltfpack", ("-i", "{in}", "-o", "{out}", "-cc", "-ke")),
    Step("gltfpack -cc -ke -vn 12", "gltfpack", ("-i", "{in}", "-o", "{out}", "-cc", "-ke", "-vn", "12")),
    Step("Blender 5 import/export", "bpy"),
    Step("Blender 5, export_extras", "bpy", ("export_extras=True",)),
    Step("Blender 5, export_extras + export_attributes", "bpy", ("export_extras=True", "export_attributes=True")),
    # with a normal map: Blender computes the tangents it exports on the ACTIVE UV map (TEXCOORD_0), not the
    # normal texture's, and even on the right one its MikkTSpace splits at its own per-corner normal jitter
    # (active_uv=1, a pseudo-argument of the BLENDER script); gltfpack -gt replaces the tangents with its own
    Step("Blender 5, export_extras + export_tangents", "bpy", ("export_extras=True", "export_tangents=True")),
    Step("Blender 5, export_extras + export_tangents, the curvature's UV map active", "bpy",
         ("export_extras=True", "export_tangents=True", "active_uv=1")),
    Step("gltfpack -ke -gt", "gltfpack", ("-i", "{in}", "-o", "{out}", "-ke", "-gt")),
)
STEP_BY_NAME = {s.name: s for s in STEPS}

# a Blender 5 round trip in a fresh interpreter: the factory settings' empty scene, the glTF add-on's
# import and export with its defaults but for the keyword arguments given
BLENDER = """
import json, sys
import bpy
src, dst, kwargs = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=src)
active = kwargs.pop("active_uv", None)  # not the exporter's: make UV map n the active one (tangents use it)
for ob in bpy.data.objects:
    if active is not None and ob.type == "MESH" and len(ob.data.uv_layers) > active:
        ob.data.uv_layers.active_index = active
bpy.ops.export_scene.gltf(filepath=dst, export_format="GLB", **kwargs)
"""


def tool_path(tool: str) -> str | None:
    """The executable of ``tool``: .tools/node_modules/.bin first (install.sh puts the pinned ones
    there), else PATH; None when absent."""
    local = TOOLS_BIN / tool
    if local.is_file() and os.access(local, os.X_OK):
        return str(local)
    return shutil.which(tool)


def have(tool: str) -> bool:
    """Whether ``tool`` ("bpy" or an executable name) can run here."""
    if tool == "bpy":
        return BLENDER_PYTHON.is_file()
    return tool_path(tool) is not None


def bake(mesh: Path, outdir: Path, extra: tuple[str, ...] = ()) -> Path:
    """Bake ``mesh`` into ``outdir`` with BAKE_ARGS (a subprocess of this Python, this checkout's
    package first); the GLB written."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-m", "cdrf_bake.cli.main", "bake", str(mesh), "-o", str(outdir),
                        *BAKE_ARGS, *extra], capture_output=True, text=True, env=env)
    if p.returncode:
        raise RuntimeError(f"bake of {mesh} failed ({p.returncode}): {p.stderr.strip()[-2000:]}")
    glbs = sorted(outdir.glob("*.glb"))
    if len(glbs) != 1:
        raise RuntimeError(f"bake of {mesh} wrote {len(glbs)} GLB files in {outdir}")
    return glbs[0]


def slug(name: str) -> str:
    """A folder name for a step's name."""
    out = "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-")
    while "--" in out:
        out = out.replace("--", "-")
    return out


def alone(glb: Path, folder: Path) -> Path:
    """``glb`` copied into ``folder`` (made) without the bake's sidecars (EXR, PNG, LUT), as a tool's
    output travels: the loader must read the curvature and the CDRF parameters from the file itself."""
    folder.mkdir(parents=True, exist_ok=True)
    dst = folder / glb.name
    shutil.copyfile(glb, dst)
    return dst


def run_step(step: Step, src: Path, dst: Path) -> subprocess.CompletedProcess:
    """Run ``step`` on ``src`` writing ``dst``; the finished process (check returncode)."""
    if step.tool == "bpy":
        kwargs = {}
        for a in step.args:  # "key=value", value a Python literal spelled as JSON but for True / False
            k, v = a.split("=", 1)
            kwargs[k] = json.loads({"True": "true", "False": "false"}.get(v, v))
        cmd = [str(BLENDER_PYTHON), "-c", BLENDER, str(src), str(dst), json.dumps(kwargs)]
    else:
        exe = tool_path(step.tool)
        if exe is None:
            raise FileNotFoundError(f"{step.tool} is not installed: run scripts/install.sh --test")
        cmd = [exe, *(a.replace("{in}", str(src)).replace("{out}", str(dst)) for a in step.args)]
    return subprocess.run(cmd, capture_output=True, text=True)


def base_colour_png(w: int = 16, h: int = 16) -> bytes:
    """A small 8-bit RGB PNG (a colour ramp), the stand-in for an input's own base colour image."""
    import zlib

    rows = b"".join(b"\0" + b"".join(bytes([16 * x % 256, 16 * y % 256, 128]) for x in range(w)) for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def with_material_uvs(glb: Path, out: Path) -> Path:
    """``glb`` (a bake with one UV set) rewritten by cdrf_bake's glTF writer as if the input had its
    own UVs and base colour image: uv_material = 1 - uv (mirrored, so the two sets differ everywhere)
    and base_colour_png() on TEXCOORD_0, the curvature on TEXCOORD_1 (the asset contract's layout
    for a textured input); ``out``."""
    from dataclasses import replace

    from cdrf_bake.io.asset import SourceMaterial
    from cdrf_bake.io.gltf import write_gltf

    asset, _, _ = _load_asset()(glb)
    doc, blob = read_glb(glb)
    info = inspect_slot(doc, "KHR_materials_volume", "thicknessTexture")
    if info is None:
        raise ValueError(f"{glb}: no KHR_materials_volume.thicknessTexture to take the curvature PNG from")
    png = image_bytes(doc, blob, doc["textures"][info["index"]]["source"])
    textured = replace(asset, uv_material=1.0 - asset.uv,
                       source_material=SourceMaterial(name="textured", base_color_image=base_colour_png(),
                                                      base_color_mime="image/png"))
    out.parent.mkdir(parents=True, exist_ok=True)
    write_gltf(out, textured, png)
    return out


def inspect_slot(doc: dict, ext: str, slot: str) -> dict | None:
    """Material 0's textureInfo in extension ``ext``'s ``slot``, or None."""
    mat = (doc.get("materials") or [{}])[0]
    return mat.get("extensions", {}).get(ext, {}).get(slot)


# --- what a GLB holds --------------------------------------------------------------

def read_glb(path: Path) -> tuple[dict, bytes]:
    """(JSON, BIN chunk) of a GLB."""
    data = path.read_bytes()
    if data[:4] != b"glTF":
        raise ValueError(f"{path}: not a GLB")
    off, doc, blob = 12, None, b""
    while off + 8 <= len(data):
        size, kind = struct.unpack_from("<II", data, off)
        chunk = data[off + 8: off + 8 + size]
        if kind == 0x4E4F534A and doc is None:
            doc = json.loads(chunk)
        elif kind == 0x004E4942 and not blob:
            blob = chunk
        off += 8 + size
    return doc, blob


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    """A GLB of ``doc`` and the BIN chunk ``blob`` (both padded to 4 bytes)."""
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    return (struct.pack("<4sII", b"glTF", 2, 28 + len(text) + len(blob)) + struct.pack("<II", len(text), 0x4E4F534A)
            + text + struct.pack("<II", len(blob), 0x004E4942) + blob)


def image_bytes(doc: dict, blob: bytes, index: int) -> bytes | None:
    """The encoded bytes of image ``index`` (bufferView of the GLB's buffer 0); None if elsewhere."""
    img = doc["images"][index]
    if "bufferView" not in img:
        return None
    view = doc["bufferViews"][img["bufferView"]]
    start = view.get("byteOffset", 0)
    return blob[start: start + view["byteLength"]]


def png_depth(data: bytes | None) -> str:
    """"16-bit PNG", "8-bit PNG", or the image's kind."""
    if data is None:
        return "external"
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        return "not PNG"
    return f"{data[24]}-bit PNG"


def inspect(path: Path, reference: Path | None = None) -> dict:
    """What ``path`` holds of a cdrf-bake asset (the module docstring's columns but the render)."""
    doc, blob = read_glb(path)
    ref_images, ref_texcoord = set(), {}
    if reference is not None:
        rdoc, rblob = read_glb(reference)
        ref_images = {image_bytes(rdoc, rblob, i) for i in range(len(rdoc.get("images", [])))}
        rmat = (rdoc.get("materials") or [{}])[0]
        ref_texcoord = {key: rmat.get("extensions", {}).get(ext, {}).get(slot, {}).get("texCoord", 0)
                        for key, ext, slot in CURVATURE_SLOTS}
    mats = doc.get("materials", [])
    mat = mats[0] if mats else {}
    prims = [p for m in doc.get("meshes", []) for p in m.get("primitives", [])]
    out = {
        "attributes": sorted(prims[0]["attributes"]) if prims else [],
        "primitives": len(prims),
        "images": len(doc.get("images", [])),
        "textures": len(doc.get("textures", [])),
        "extras_cdrf": any("cdrf" in (m.get("extras") or {}) for m in mats),
        "extensions_used": sorted(doc.get("extensionsUsed", [])),
        "material_extensions": sorted(mat.get("extensions", {})),
    }
    for key, ext, slot in CURVATURE_SLOTS:
        info = mat.get("extensions", {}).get(ext, {}).get(slot)
        entry = None
        if info is not None and info.get("index", -1) < len(doc.get("textures", [])):
            source = doc["textures"][info["index"]].get("source")
            if source is not None and source < len(doc.get("images", [])):
                data = image_bytes(doc, blob, source)
                entry = {"texCoord": info.get("texCoord", 0), "texCoord_in": ref_texcoord.get(key, 0),
                         "image": png_depth(data),
                         "identical": data in ref_images,
                         "texture_transform": "KHR_texture_transform" in info.get("extensions", {})}
        out[key] = entry
    out["tangent"] = _tangent(doc, prims)
    out["normal"] = _normal_slot(doc, blob, mat, out, reference)
    return out


def _tangent(doc: dict, prims: list) -> str | None:
    """The TANGENT accessor's component type ("float", "8-bit", "16-bit"), None without one."""
    index = prims[0]["attributes"].get("TANGENT") if prims else None
    if index is None:
        return None
    return _COMPONENT.get(doc["accessors"][index]["componentType"], str(doc["accessors"][index]["componentType"]))


def _normal_slot(doc: dict, blob: bytes, mat: dict, kept: dict, reference: Path | None) -> dict | None:
    """material.normalTexture as the loader needs it: its texCoord and KHR_texture_transform against the
    curvature's (the diffuse transmission slot's; without it, Blender's rule: extras.cdrf.curvature_texcoord),
    its image's depth and whether the bytes are the bake's normal PNG."""
    info = mat.get("normalTexture")
    if info is None or info.get("index", -1) >= len(doc.get("textures", [])):
        return None
    source = doc["textures"][info["index"]].get("source")
    data = image_bytes(doc, blob, source) if source is not None and source < len(doc.get("images", [])) else None
    ref = None
    if reference is not None:
        rdoc, rblob = read_glb(reference)
        rinfo = ((rdoc.get("materials") or [{}])[0]).get("normalTexture")
        ref = image_bytes(rdoc, rblob, rdoc["textures"][rinfo["index"]]["source"]) if rinfo else None
    curvature = mat.get("extensions", {}).get("KHR_materials_diffuse_transmission", {}).get(
        "diffuseTransmissionTexture")
    texcoord = (curvature.get("texCoord", 0) if curvature is not None
                else ((mat.get("extras") or {}).get("cdrf") or {}).get("curvature_texcoord", 0))
    transform = (info.get("extensions") or {}).get("KHR_texture_transform")
    curvature_transform = ((curvature or {}).get("extensions") or {}).get("KHR_texture_transform")
    return {"texCoord": info.get("texCoord", 0), "curvature_texCoord": texcoord,
            "same_transform": transform == curvature_transform if curvature is not None else transform is None,
            "texture_transform": transform is not None, "image": png_depth(data),
            "identical": data is not None and data == ref}


# --- render against the unprocessed asset -------------------------------------------

def _load_asset():
    """cdrf_bake's asset loader (io/gltf_read.py since issue 16, io/gltf.py before)."""
    try:
        from cdrf_bake.io.gltf_read import load_asset
    except ImportError:
        from cdrf_bake.io.gltf import load_asset
    return load_asset


def load_with_tangents(path: Path):
    """load_asset(path) rebuilding the MikkTSpace tangents of a normal map whose TANGENT a tool dropped, as
    ``cdrf-bake preview`` reads it."""
    from cdrf_bake.geometry.tangents import vertex_tangents

    return _load_asset()(path, tangent_frame=vertex_tangents)


@dataclass
class Renderer:
    """Renders assets with the camera of ``reference``'s render (Lambert | CDRF panels of ``size``
    each); ``p99(path)`` compares with it."""

    reference: Path
    size: tuple[int, int] = (128, 128)
    ref: object = field(init=False, default=None)

    def __post_init__(self):
        self.ref = self.render(self.reference)

    def render(self, path: Path, camera=None):
        from cdrf_bake.render.preview import PreviewOptions, render_asset

        asset, image, lut = load_with_tangents(path)
        opts = PreviewOptions(size=(2 * self.size[0], self.size[1]), layout="figure1")
        return render_asset(asset, image, lut, opts, camera=camera)

    def p99(self, path: Path, panel: str = "cdrf") -> float:
        """p99 over the pixels either render covers of max over RGB |render(path) - reference render|,
        in ``panel`` ("cdrf"; "lambert" shows what the geometry alone, e.g. quantized normals, moves)."""
        return self.compare(path)[panel]

    def compare(self, path: Path) -> dict:
        """{"cdrf": p99, "lambert": p99} of ``path`` against the reference (see p99)."""
        import numpy as np

        r = self.render(path, camera=self.ref.camera)
        diff = np.abs(r.image.astype(np.float64) - self.ref.image.astype(np.float64)).max(axis=-1)
        covered = r.mask | self.ref.mask
        out = {}
        for k, name in enumerate(self.ref.panels):
            cols = slice(k * self.size[0], (k + 1) * self.size[0])
            c = covered[:, cols]
            out[name] = float(np.percentile(diff[:, cols][c], 99)) if c.any() else float("inf")
        return out


def measure_step(step: Step, src: Path, workdir: Path, renderer: Renderer | None) -> dict:
    """Run ``step`` on the bake ``src`` into workdir/<slug>/ and measure its output (a table row)."""
    row = {"step": step.name}
    if not have(step.tool):
        return row | {"status": f"{step.tool} not installed"}
    (workdir / slug(step.name)).mkdir(parents=True, exist_ok=True)
    dst = workdir / slug(step.name) / src.name
    t0 = time.perf_counter()
    p = run_step(step, src, dst)
    row["seconds"] = round(time.perf_counter() - t0, 2)
    if p.returncode or not dst.is_file():
        return row | {"status": f"failed ({p.returncode}): {p.stderr.strip()[-300:]}"}
    row |= {"status": "ok", "file": str(dst), "bytes": dst.stat().st_size} | inspect(dst, src)
    warnings = [ln.strip() for ln in (p.stdout + p.stderr).splitlines()
                if "warn" in ln.lower() or "ignoring" in ln.lower()]
    row["tool_warnings"] = warnings[:5]
    if renderer is not None:
        row |= render_row(renderer, dst)
    return row


def render_row(renderer: Renderer, path: Path) -> dict:
    """{"p99": ..., "p99_lambert": ...} or {"render_error": "..."} for ``path``."""
    try:
        p99 = renderer.compare(path)
        return {"p99": p99["cdrf"], "p99_lambert": p99["lambert"]}
    except Exception as e:  # the loader's InputError, or anything a half-kept asset trips
        return {"render_error": error_line(e).replace(f"{path}: ", "")}


def error_line(e: BaseException) -> str:
    """``e`` as one short line."""
    text = str(e).splitlines()[0][:200] if str(e) else ""
    return f"{type(e).__name__}: {text}"


def measure(mesh: Path, workdir: Path, size=(128, 128), steps=STEPS, render: bool = True,
            glb: Path | None = None, material_uvs: bool = False, normal_map: bool = False) -> dict:
    """Bake ``mesh`` into workdir/bake (with ``normal_map``, NORMAL_ARGS too; or take the baked ``glb``;
    with ``material_uvs`` rewritten by with_material_uvs), run every step, measure:
    {"mesh": ..., "rows": [the input's row, then a row per step]}."""
    src = glb if glb is not None else bake(mesh, workdir / "bake", NORMAL_ARGS if normal_map else ())
    if material_uvs:
        src = with_material_uvs(src, workdir / "textured" / src.name)
    ref = alone(src, workdir / "input")
    renderer, input_row = None, {"step": "(the bake)", "status": "ok", "file": str(ref)} | inspect(ref, src)
    if render:
        try:
            renderer = Renderer(ref, size)
            input_row |= {"p99": 0.0, "p99_lambert": 0.0}
        except Exception as e:
            input_row["render_error"] = error_line(e)
    return {"mesh": str(glb or mesh), "rows": [input_row] + [measure_step(s, src, workdir, renderer) for s in steps]}


# --- the table --------------------------------------------------------------------

def _slot(entry) -> str:
    if not entry:
        return "no"
    bits = [entry["image"], "same bytes" if entry["identical"] else "re-encoded"]
    if entry["texCoord"] != entry["texCoord_in"]:
        bits.append(f"**texCoord {entry['texCoord_in']} → {entry['texCoord']}**")
    elif entry["texCoord"]:
        bits.append(f"texCoord {entry['texCoord']}")
    if entry["texture_transform"]:
        bits.append("+ texture transform")
    return "yes (" + ", ".join(bits) + ")"


def _normal(row: dict) -> str:
    entry = row.get("normal")
    if not entry:
        return "no normalTexture" + (f", TANGENT {row['tangent']}" if row.get("tangent") else "")
    bits = [entry["image"], "same bytes" if entry["identical"] else "re-encoded",
            f"TANGENT {row['tangent']}" if row.get("tangent") else "**no TANGENT** (rebuilt)"]
    if entry["texCoord"] != entry["curvature_texCoord"] or not entry["same_transform"]:
        bits.append(f"**texCoord {entry['texCoord']}, the curvature's {entry['curvature_texCoord']}**")
    if entry["texture_transform"]:
        bits.append("+ texture transform")
    return ", ".join(bits)


def markdown(result: dict) -> str:
    """The rows as a Markdown table."""
    head = ("| step | attributes | images / textures | extras.cdrf | curvature via volume | "
            "curvature via diffuse transmission | normal map | p99 \\|render − ref\\| (Lambert alone) |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        if r.get("status") != "ok":
            lines.append(f"| {r['step']} | {r.get('status')} | | | | | | |")
            continue
        render = (f"{r['p99']:.2e} ({r['p99_lambert']:.2e})" if "p99" in r
                  else r.get("render_error", "not rendered").replace("|", "\\|"))
        lines.append(f"| {r['step']} | {', '.join(r['attributes'])} | {r['images']} / {r['textures']} | "
                     f"{'yes' if r['extras_cdrf'] else 'no'} | {_slot(r['volume'])} | "
                     f"{_slot(r['diffuse_transmission'])} | {_normal(r)} | {render} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print the measurements as JSON instead of the table")
    ap.add_argument("--mesh", type=Path, default=DEFAULT_MESH, help="the mesh to bake (default: the bundled Spot)")
    ap.add_argument("--glb", type=Path, help="measure this baked GLB instead of baking --mesh")
    ap.add_argument("--material-uvs", action="store_true",
                    help="rewrite the bake as if the input had its own UVs and base colour image (two UV sets)")
    ap.add_argument("--normal-map", action="store_true",
                    help="bake with the tangent-space normal map (NORMAL_ARGS) and report TANGENT and normalTexture")
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it (default: a temporary one)")
    ap.add_argument("--size", default="128x128", help="render size WxH of each panel (default 128x128)")
    ap.add_argument("--no-render", action="store_true", help="skip the load + render comparison")
    a = ap.parse_args(argv)
    size = tuple(int(n) for n in a.size.lower().split("x"))
    if a.keep:
        a.keep.mkdir(parents=True, exist_ok=True)
        result = measure(a.mesh, a.keep, size, render=not a.no_render, glb=a.glb, material_uvs=a.material_uvs,
                             normal_map=a.normal_map)
    else:
        with tempfile.TemporaryDirectory(prefix="cdrf-interop-") as tmp:
            result = measure(a.mesh, Path(tmp), size, render=not a.no_render, glb=a.glb, material_uvs=a.material_uvs,
                             normal_map=a.normal_map)
    print(json.dumps(result, indent=1) if a.json else markdown(result))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))  # this checkout's package, as bake's subprocess uses
    sys.exit(main())

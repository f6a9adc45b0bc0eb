"""The input's material as trimesh read it, as one :class:`~cdrf_bake.io.asset.SourceMaterial`.

trimesh gives every part a TextureVisuals whose material is a PBRMaterial (glTF) or a
SimpleMaterial (OBJ ``.mtl``: ``Kd``, ``d``, ``Ns``, ``map_Kd``; the PBR extension's ``Pm``, ``Pr``).
What this module adds:

* Factors as the file states them: trimesh rounds a glTF baseColorFactor to 8 bits, so the glTF
  material of the same name (and rounded factors) in the file's JSON gives the exact floats.
  glTF's defaults apply where the file is silent (base colour 1, metallic 1, roughness 1); an
  ``.mtl`` without ``Kd`` is white, its roughness is Blender's ``1 - sqrt(Ns / 1000)``.
* The base colour image as the input's own encoded bytes (the GLB bufferView, the glTF URI's or
  the ``map_Kd`` file's content, which trimesh hands PIL as a stream); re-encoded as PNG
  (deterministic) only when the bytes are gone or are neither PNG nor JPEG (glTF's core formats).
* One material per mesh: the one covering the most faces; the faces of any other are counted
  for a warning (W106).  A part without a material (trimesh's placeholder SimpleMaterial, or
  vertex colours) has none.

Colours are linear RGBA (glTF baseColorFactor; an ``.mtl``'s Kd is taken as linear, as Blender
does); the image stays sRGB-encoded, as glTF's baseColorTexture is.
"""

from __future__ import annotations

import io
import math

import numpy as np

from cdrf_bake.core.errors import warning
from cdrf_bake.io.asset import SourceMaterial

_MIME = {"PNG": "image/png", "JPEG": "image/jpeg"}


def material_of(geometry):
    """The trimesh material of a part, or None: no visual, vertex colours, or trimesh's placeholder."""
    visual = getattr(geometry, "visual", None)
    material = getattr(visual, "material", None) if visual is not None else None
    if material is None:
        return None
    kind = type(material).__name__
    if kind == "PBRMaterial":
        return material
    # trimesh gives a part with UVs and no .mtl material an unnamed SimpleMaterial with a
    # synthetic image; a material of the file always has its newmtl name
    if kind == "SimpleMaterial" and hasattr(material, "_name"):
        return material
    return None


def source_material(material, gltf_materials=None, warns: list | None = None) -> SourceMaterial:
    """The SourceMaterial of a trimesh PBRMaterial or SimpleMaterial (see the module docstring).

    gltf_materials: the glTF JSON's "materials" list, for the exact factors, or None.
    warns: gets a W106 warning when the texture is not kept (it reads a UV set other than TEXCOORD_0,
    the only one trimesh reads).
    """
    name = _name(material) or ""
    if type(material).__name__ == "PBRMaterial":
        color, metallic, roughness = _pbr_factors(material, gltf_materials)
        image = material.baseColorTexture
        texcoord = _texcoord(_gltf_entry(material, gltf_materials))
        if image is not None and texcoord != 0:
            image = None
            if warns is not None:
                warns.append(warning("W106", f"material {name!r}: its base colour texture reads TEXCOORD_{texcoord}, "
                                     "which is not read: only its factors are kept"))
    else:
        color, metallic, roughness = _mtl_factors(getattr(material, "kwargs", {}) or {})
        image = material.image
    data, mime = encoded_image(image) if image is not None else (None, "")
    return SourceMaterial(name=name, base_color=color, metallic=metallic, roughness=roughness,
                          base_color_image=data, base_color_mime=mime)


def encoded_image(image) -> tuple[bytes | None, str]:
    """(encoded bytes, MIME type) of a PIL image: the input's own bytes where PIL still holds them
    and they are PNG or JPEG, else a PNG encoding; (None, "") if it cannot be encoded."""
    fmt = (getattr(image, "format", None) or "").upper()
    fp = getattr(image, "fp", None)
    if isinstance(fp, io.BytesIO) and fmt in _MIME:
        return fp.getvalue(), _MIME[fmt]
    try:
        im = image if image.mode in ("1", "L", "LA", "I", "I;16", "P", "RGB", "RGBA") else image.convert("RGBA")
        buf = io.BytesIO()
        im.save(buf, format="PNG", compress_level=6)  # no timestamp or text chunk: deterministic
        return buf.getvalue(), "image/png"
    except Exception:  # noqa: BLE001 - a broken image is a warning, not an error
        return None, ""


def dominant(parts: list, path_name: str) -> tuple[SourceMaterial | None, list]:
    """The material covering the most faces among ``parts`` [(SourceMaterial or None, faces)], and
    the warning naming how many faces use others (or no material) when there are several."""
    faces: dict = {}
    for material, n in parts:
        faces[material] = faces.get(material, 0) + int(n)
    real = {m: n for m, n in faces.items() if m is not None}
    if not real:
        return None, []
    best = max(real, key=lambda m: real[m])  # first seen wins a tie: dicts keep insertion order
    others = sum(faces.values()) - real[best]
    warns = []
    if others:
        label = f"{best.name!r}" if best.name else "the first"
        warns.append(warning("W106", f"{path_name}: {len(real)} materials"
                             + (" and faces without one" if None in faces else "")
                             + f": the asset keeps one, {label} ({real[best]} faces); "
                             f"{others} faces use others and get it too"))
    return best, warns


# --- factors ---------------------------------------------------------------------------

def _pbr_factors(material, gltf_materials):
    entry = _gltf_entry(material, gltf_materials)
    if entry is not None:
        pbr = entry.get("pbrMetallicRoughness", {})
        pbr = pbr if isinstance(pbr, dict) else {}
        color = _rgba(pbr.get("baseColorFactor"), (1.0, 1.0, 1.0, 1.0))
        return color, unit_factor(pbr.get("metallicFactor"), 1.0), unit_factor(pbr.get("roughnessFactor"), 1.0)
    rgba = material.baseColorFactor
    color = (1.0, 1.0, 1.0, 1.0) if rgba is None else _rgba(np.asarray(rgba, np.float64) / 255.0, (1.0,) * 4)
    return color, unit_factor(material.metallicFactor, 1.0), unit_factor(material.roughnessFactor, 1.0)


def _texcoord(entry: dict | None) -> int:
    """The TEXCOORD_n a glTF material's baseColorTexture reads (0 when unsaid or unknown)."""
    try:
        return int(entry["pbrMetallicRoughness"]["baseColorTexture"].get("texCoord", 0))
    except (KeyError, TypeError, ValueError, AttributeError):
        return 0


def _gltf_entry(material, gltf_materials) -> dict | None:
    """The glTF JSON material trimesh made ``material`` from: same name, factors that round alike."""
    if not isinstance(gltf_materials, list):
        return None
    from trimesh.visual.color import to_rgba

    for entry in gltf_materials:
        if not isinstance(entry, dict) or entry.get("name") != _name(material):
            continue
        pbr = entry.get("pbrMetallicRoughness", {})
        pbr = pbr if isinstance(pbr, dict) else {}
        try:
            ours = material.baseColorFactor
            theirs = pbr.get("baseColorFactor")
            same_color = (ours is None and theirs is None) or (
                ours is not None and theirs is not None and np.array_equal(to_rgba(theirs), ours))
        except (TypeError, ValueError):
            same_color = False
        if same_color and pbr.get("metallicFactor") == material.metallicFactor \
                and pbr.get("roughnessFactor") == material.roughnessFactor:
            return entry
    return None


def _name(material) -> str | None:
    """The name the file gave the material (None: unnamed; trimesh's "material_0" is its placeholder)."""
    if type(material).__name__ == "PBRMaterial":
        name = material.name
    else:
        name = getattr(material, "_name", None)
    return None if name is None else str(name)


def _mtl_factors(kw: dict):
    kd = _floats(kw.get("kd"))
    rgb = (kd * 3)[:3] if len(kd) == 1 else kd[:3] if len(kd) >= 3 else [1.0, 1.0, 1.0]
    d = _floats(kw.get("d"))
    color = _rgba([*rgb, d[0] if d else 1.0], (1.0, 1.0, 1.0, 1.0))
    pm, pr, ns = _floats(kw.get("pm")), _floats(kw.get("pr")), _floats(kw.get("ns"))
    metallic = unit_factor(pm[0] if pm else None, 0.0)
    if pr:
        roughness = unit_factor(pr[0], 0.5)
    elif ns:
        roughness = unit_factor(1.0 - math.sqrt(min(max(ns[0], 0.0), 1000.0) / 1000.0), 0.5)
    else:
        roughness = 0.5
    return color, metallic, roughness


def _floats(value) -> list[float]:
    """An .mtl value (a float, or a list of numbers or strings) as floats; [] if it is not numbers."""
    if value is None:
        return []
    items = value if isinstance(value, (list, tuple, np.ndarray)) else [value]
    try:
        out = [float(x) for x in items]
    except (TypeError, ValueError):
        return []
    return out if all(math.isfinite(x) for x in out) else []


def unit_factor(value, default: float) -> float:
    """A factor in [0, 1] (clamped), or ``default`` when it is missing or not a number."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return default
    return min(max(x, 0.0), 1.0) if math.isfinite(x) else default


def _rgba(value, default: tuple) -> tuple[float, float, float, float]:
    v = _floats(value)
    if len(v) != 4:
        return default
    return tuple(min(max(x, 0.0), 1.0) for x in v)

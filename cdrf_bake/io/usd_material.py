"""The material of a USD input (UsdPreviewSurface), as one :class:`~cdrf_bake.io.asset.SourceMaterial`.

Runs inside :mod:`~cdrf_bake.io.mesh_usd`'s isolated reader, on the open stage.  For each mesh
prim read: its bound material (``ComputeBoundMaterial`` with the ``full`` purpose, which falls back
to the all-purpose binding; the ``materialBind`` GeomSubsets of the mesh count their own faces) ->
the material's universal surface -> a ``UsdPreviewSurface`` shader -> a SourceMaterial:

* ``diffuseColor``: a value (linear RGB, as UsdPreviewSurface states it), or a connected
  ``UsdUVTexture``: its ``inputs:file`` image, encoded bytes as the file holds them (PNG / JPEG;
  other formats Pillow reads are re-encoded as PNG), taken as sRGB colour as glTF's base colour
  is (``sourceColorSpace`` is not looked at), and its ``inputs:scale`` as the factor glTF
  multiplies the image by.  When the image is not kept the colour is the texture's authored
  ``inputs:fallback`` (what a USD renderer shows without it), else the scale.  ``bias`` is not kept.
  Anything else connected keeps UsdPreviewSurface's default colour 0.18.
* alpha = ``opacity`` (a value; 1 when unauthored or connected) x the texture's scale alpha
  (cdrf_bake.io.usd writes the input's alpha there).
* ``metallic`` and ``roughness``: values; connected to a texture they keep UsdPreviewSurface's
  defaults 0 and 0.5 (a SourceMaterial has no metallic-roughness image); ``metallic`` is 0 under
  ``useSpecularWorkflow = 1``, where UsdPreviewSurface ignores it.
* The image is resolved relative to the layer that authored ``inputs:file`` and read only where
  cdrf_bake.io.refs allows (the input's folder, the ``--allow-refs`` folders): refused or missing
  is a W105 warning naming it, and the material keeps its factors.  A path a .usdz package holds
  (``pkg.usdz[tex.png]``) is read from inside the package; a relative path in a package layer
  that the package does not hold is missing (it is not looked up beside the package).
* The texture's UV set is its ``UsdPrimvarReader_float2``'s ``varname``; it must be the primvar
  mesh_usd reads as the mesh's UVs (``st``, else the first texCoord2f primvar), else the texture
  is dropped with a W106 warning and the factors are kept.  A texture whose ``st`` is not
  connected is taken to read those UVs.
* One material per mesh prim: the one covering most of its triangles (cdrf_bake.io.mesh_material.dominant,
  W106 for the others its GeomSubsets bind); each prim keeps its own.  A material whose surface is
  not a UsdPreviewSurface is none (W106).
"""

from __future__ import annotations

import io
import math
import re
from pathlib import Path

from cdrf_bake.core.errors import warning
from cdrf_bake.io.asset import SourceMaterial
from cdrf_bake.io.mesh_material import unit_factor as _unit
from cdrf_bake.io.mesh_raw import first_line

_PREVIEW = "UsdPreviewSurface"
_TEXTURE = "UsdUVTexture"
_PACKAGED = re.compile(r"^.+\[.+\]$")  # Ar's package-relative path: /x/a.usdz[textures/b.png]
_OUTER = re.compile(r"(?i)(\.usdz)\[.*\]$")  # a path inside the outermost package
# UsdPreviewSurface's defaults (its specification, usdShade/shaderDefs)
_DIFFUSE, _METALLIC, _ROUGHNESS = (0.18, 0.18, 0.18), 0.0, 0.5


def usd_material(path: Path, meshes: list, allow=()) -> tuple[SourceMaterial | None, list, tuple]:
    """(the material covering the most triangles, warnings, each mesh's own material) of ``meshes``
    [(Usd.Prim of a UsdGeom.Mesh, its triangles)] of the stage read from ``path``; ``allow``: the
    --allow-refs folders.  A mesh's own material is the one covering most of its triangles (its
    GeomSubsets may bind several: W106 counts the others)."""
    from cdrf_bake.io.mesh_material import dominant

    converted: dict = {}  # (material path, UV primvar) -> (SourceMaterial or None, its warnings)
    parts, own, warns = [], [], []
    for prim, triangles in meshes:
        uv_name = uv_primvar_name(prim)
        mine = []
        for material, n in _bound_materials(prim, triangles):
            if material is not None:
                key = (str(material.GetPath()), uv_name)
                if key not in converted:
                    converted[key] = _read_material(path, material, uv_name, allow)
                material = converted[key][0]
            mine.append((material, n))
        parts += mine
        best, several = dominant(mine, f"{path.name} {prim.GetPath()}")
        own.append(best)
        warns += several
    best, _ = dominant(parts, path.name)
    kept = [w for m, notes in converted.values() if m is not None and m in own for w in notes]
    if best is None:  # why the materials that are there were not kept
        return None, [w for _, notes in converted.values() for w in notes], tuple(own)
    return best, warns + kept, tuple(own)


def uv_primvar_name(prim) -> str | None:
    """The primvar mesh_usd reads as a mesh's UVs: ``st``, else the first texCoord2f one (None: none)."""
    from pxr import Sdf, UsdGeom

    api = UsdGeom.PrimvarsAPI(prim)
    pv = api.GetPrimvar("st")
    if pv and pv.HasValue():
        return "st"
    pv = next((p for p in api.GetPrimvarsWithValues()
               if p.GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray), None)
    return None if pv is None else str(pv.GetPrimvarName())


def _bound_materials(prim, triangles: int) -> list:
    """[(UsdShade.Material or None, triangles)] of a mesh prim: its materialBind subsets' own, the
    rest of its faces the prim's binding."""
    import numpy as np
    from pxr import UsdGeom, UsdShade

    def bound(p):
        material, _ = UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial(UsdShade.Tokens.full)
        return material if material and material.GetPrim().IsValid() else None

    subsets = UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets()
    counts = UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get()
    if not subsets or counts is None:
        return [(bound(prim), triangles)]
    per_face = np.maximum(np.asarray(counts, dtype=np.int64) - 2, 0)  # fan triangles of each polygon
    rest = np.ones(len(per_face), dtype=bool)
    out = []
    for subset in subsets:
        faces = np.asarray(subset.GetIndicesAttr().Get() or [], dtype=np.int64)
        faces = np.unique(faces[(faces >= 0) & (faces < len(per_face))])
        faces = faces[rest[faces]]  # a face in two subsets counts once, for the first
        rest[faces] = False
        out.append((bound(subset.GetPrim()), int(per_face[faces].sum())))
    out.append((bound(prim), int(per_face[rest].sum())))
    return [(m, n) for m, n in out if n]


def _read_material(path: Path, material, uv_name: str | None, allow) -> tuple[SourceMaterial | None, list]:
    """(the SourceMaterial of a UsdShade.Material or None, its warnings); a shading network pxr
    fails on costs the material (W106), not the mesh."""
    notes: list = []
    try:
        return _source_material(path, material, uv_name, allow, notes), notes
    except Exception as e:  # noqa: BLE001 - pxr raises anything at all on a broken network
        return None, [warning("W106", f"{path.name}: material {material.GetPrim().GetName()!r} could not be read "
                              f"({first_line(e)}): not kept")]


def _source_material(path: Path, material, uv_name: str | None, allow, warns: list) -> SourceMaterial | None:
    """The SourceMaterial of a UsdShade.Material whose surface is a UsdPreviewSurface, else None (W106)."""
    from pxr import UsdShade

    name = material.GetPrim().GetName()
    surface, _, _ = material.ComputeSurfaceSource()
    valid = bool(surface) and surface.GetPrim().IsValid()
    shader_id = surface.GetShaderId() if valid else None
    if shader_id != _PREVIEW:
        what = f"a {shader_id} shader" if shader_id else "a shader without an id" if valid else "no universal surface"
        warns.append(warning("W106", f"{path.name}: material {name!r} has {what}, not a {_PREVIEW}: not kept"))
        return None
    metallic = _unit(_value(surface, "metallic"), _METALLIC)
    if _value(surface, "useSpecularWorkflow") == 1:
        metallic = 0.0
    roughness = _unit(_value(surface, "roughness"), _ROUGHNESS)
    alpha = _unit(_value(surface, "opacity"), 1.0)
    rgb, image, mime = _DIFFUSE, None, ""
    source = _source(surface, "diffuseColor")
    if isinstance(source, UsdShade.Shader) and source.GetShaderId() == _TEXTURE:
        scale = _floats(_value(source, "scale"), 4) or (1.0, 1.0, 1.0, 1.0)
        alpha *= _unit(scale[3], 1.0)
        image, mime = _texture_image(path, name, source, uv_name, allow, warns)
        fallback = _floats(_value(source, "fallback"), 4)
        rgb = scale[:3] if image is not None or not fallback else fallback[:3]
    elif source is not None and not isinstance(source, UsdShade.Shader):
        rgb = _floats(source, 3) or _DIFFUSE
    color = tuple(_unit(c, d) for c, d in zip((*rgb, alpha), (*_DIFFUSE, 1.0)))
    return SourceMaterial(name=name, base_color=color, metallic=metallic, roughness=roughness,
                          base_color_image=image, base_color_mime=mime)


# --- the shading network ---------------------------------------------------------------------

def _producer(shader, input_name: str):
    """The attribute that gives ``shader``'s input its value (through connections and the material's
    interface inputs): a shader's output, or an input holding a value; None when unauthored."""
    inp = shader.GetInput(input_name)
    if not inp:
        return None
    attrs = inp.GetValueProducingAttributes()
    return attrs[0] if attrs else None


def _source(shader, input_name: str):
    """What an input reads: the UsdShade.Shader whose output it is connected to, its value, or None."""
    from pxr import UsdShade

    attr = _producer(shader, input_name)
    if attr is None:
        return None
    if UsdShade.Output.IsOutput(attr):
        return UsdShade.Shader(attr.GetPrim())
    return attr.Get()


def _value(shader, input_name: str):
    """An input's value (None when it is unauthored or connected to a shader's output)."""
    from pxr import UsdShade

    got = _source(shader, input_name)
    return None if isinstance(got, UsdShade.Shader) else got


def _texture_image(path: Path, material: str, texture, uv_name, allow, warns: list) -> tuple[bytes | None, str]:
    """(encoded bytes, MIME type) of a UsdUVTexture's image, or (None, "") with a warning."""
    from pxr import UsdShade

    reader = _source(texture, "st")
    if isinstance(reader, UsdShade.Shader):
        varname = _value(reader, "varname")
        varname = None if varname is None else str(varname)
        if varname is not None and varname != uv_name:
            warns.append(warning("W106", f"{path.name}: material {material!r}: its diffuse texture reads primvar "
                                 f"{varname!r}, not the mesh's UVs {uv_name!r}: only its factors are kept"))
            return None, ""
    attr = _producer(texture, "file")
    asset = attr.Get() if attr is not None else None
    if asset is None or not getattr(asset, "path", ""):
        return None, ""
    data = _asset_bytes(path, attr, asset, allow, warns)
    return (None, "") if data is None else _encoded(data, asset.path, warns)


def _asset_bytes(path: Path, attr, asset, allow, warns: list) -> bytes | None:
    """The bytes of an asset path, read only where cdrf_bake.io.refs allows (W105 otherwise)."""
    from cdrf_bake.io.refs import check

    resolved = asset.resolvedPath or ""
    layer = _authoring_layer(attr)
    if _PACKAGED.match(resolved):  # inside a .usdz the stage composed: the package's own file
        return _packaged_bytes(resolved)
    real = _OUTER.sub(r"\1", layer.realPath or layer.identifier or "") if layer is not None else ""
    in_package = real.lower().endswith(".usdz")  # the package's root layer, or a layer inside it
    base = Path(real).parent if real else None
    ref = check(path, asset.path, "USD asset", allow, base=base)
    if ref.refused:
        warns.append(ref.warning())
        return None
    relative = not (Path(asset.path).is_absolute() or ":" in asset.path)
    if ref.path is None or not ref.path.is_file() or (in_package and relative):
        warns.append(ref.missing_warning())
        return None
    try:
        return ref.path.read_bytes()
    except OSError:
        warns.append(ref.missing_warning())
        return None


def _authoring_layer(attr):
    """The Sdf.Layer of the strongest opinion that holds ``attr``'s value (None if none is found)."""
    from pxr import Usd

    stack = attr.GetPropertyStack(Usd.TimeCode.Default())
    spec = next((s for s in stack if s.HasDefaultValue()), stack[0] if stack else None)
    return None if spec is None else spec.layer


def _packaged_bytes(resolved: str) -> bytes | None:
    """A file inside a .usdz package, through Ar (nested packages included)."""
    from pxr import Ar

    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    return None if asset is None else bytes(asset.GetBuffer())


def _encoded(data: bytes, name: str, warns: list) -> tuple[bytes | None, str]:
    """(bytes, MIME type): PNG and JPEG as they are, other images Pillow decodes as PNG; a file that
    does not decode is a W105 warning."""
    from PIL import Image

    from cdrf_bake.io.mesh_material import encoded_image

    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()  # a truncated or corrupt image is refused here, not by the writers
        out, mime = encoded_image(Image.open(io.BytesIO(data)))
    except Exception:  # noqa: BLE001 - Pillow raises anything at all on a broken file
        out, mime = None, ""
    if out is None:
        warns.append(warning("W105", f"USD asset {name!r} not read: not an image Pillow decodes; "
                             "the asset keeps the material's factors without it"))
    return out, mime


# --- numbers ---------------------------------------------------------------------------------

def _floats(value, n: int) -> tuple | None:
    """A Gf vector (or sequence) of ``n`` finite numbers as floats, else None."""
    try:
        out = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        return None
    return out if len(out) == n and all(math.isfinite(x) for x in out) else None


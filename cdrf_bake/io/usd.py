"""USD writer for a baked ExportAsset: .usda (text), .usdc / .usd (crate) or .usdz (package).

Layout "cdrf-bake/2" (docs/asset-schema.md is the reference):

    /<name>                    Xform, kind component, the defaultPrim
    /<name>/mesh               Mesh: points (m), normals (vertex), primvars:st (texCoord2f, vertex,
                               bottom-left origin) = the input's own UVs (asset.uv_material) when
                               kept, else the curvature UVs; primvars:st1 = the curvature UVs when
                               st holds the input's; primvars:_CURVATURE (float / float2 / float3 /
                               float4, vertex, 1/m: the first 1..4 scales, the glTF attribute's
                               name); primvars:displayColor (constant) = the material's colour;
                               MaterialBindingAPI
    /<name>/Looks/<material>   Material (named as the input's material, made a valid identifier;
                               "cdrf" when the input has none): cdrf:* attributes = asset.cdrf_params() (the sidecars,
                               the LUT among them, named by cdrf:textures:*); surface from
        PreviewSurface         UsdPreviewSurface, every input valued or connected: diffuseColor
                               <- basecolor.rgb or the constant colour (input's base colour, else
                               asset.color); metallic, roughness (input's, else 0 / 0.5);
                               clearcoat 0 and clearcoatRoughness <- curvature.a, an input that
                               changes no look (clearcoat is 0) but keeps the image node connected
                               in importers (Blender 5 builds its Image Texture node from it)
        stReader, st1Reader    UsdPrimvarReader_float2 of "st" (and "st1")
        basecolor              UsdUVTexture of the input's base colour image (sRGB, repeat, scale =
                               its base colour factor), a sidecar basecolor.png/.jpg written here
        curvature              UsdUVTexture of the 16-bit PNG with scale/bias = png_decode (or of
                               the EXR when there is no PNG): rgb = curvature in 1/m at scales
                               0..2, a = coverage; raw, clamp, st from the curvature UV reader
        thickness              (with a thickness map) UsdUVTexture of thickness.exr: outputs:g =
                               thickness in metres, same UVs; connected to no input (none means it)
        normal                 (with a normal map) UsdUVTexture of normal.png, raw, clamp, scale
                               (2, 2, 2, 1), bias (-1, -1, -1, 0), same UVs: outputs:rgb -> the
                               surface's normal input (tangent space).  UsdPreviewSurface leaves the
                               tangent frame unspecified: the map's is MikkTSpace of the curvature
                               UVs, B = w N x T, authored as primvars:tangents (float4, vertex: the
                               glTF TANGENT attribute's values)

With the input's scene graph (asset.scene), its nodes replace ``/<name>/mesh``: each node a prim
under /<name> named as the input names it, with its own xformOp:transform, its parts Mesh prims
in its local coordinates (the layout above, per part), each bound to its part's material (one
Material per distinct one, names made unique); a unit other than metres is a scale op on /<name>.

The LUT is not a texture node (a CDRF shader indexes it by (n.l, sigma), not by the mesh's UVs):
it is the sidecar ``cdrf:textures:lut`` described by the ``cdrf:lut:*`` attributes.
Stage metadata: metersPerUnit 1, upAxis = asset.up_axis, defaultPrim.  Texture paths are
"./name", relative to the layer; a .usdz packs the layer (as usdc) with every sidecar.  usda and
usdc bytes depend on the asset only.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError, WriteError
from cdrf_bake.core.files import atomic_path, check_output, write_bytes
from cdrf_bake.io.asset import ExportAsset, node_meshes
from cdrf_bake.io.validate import IMAGE_SUFFIX, check_asset, image_mime, plain_params

SUFFIXES = (".usda", ".usdc", ".usd", ".usdz")
MAX_SCALES = 4  # primvars:_CURVATURE is at most a float4, as glTF's _CURVATURE; cdrf:scales_m lists all
CURVATURE_PRIMVAR = "_CURVATURE"  # the glTF attribute's name
TANGENTS_PRIMVAR = "tangents"  # with a normal map: MikkTSpace tangent and sign per vertex (glTF TANGENT)


def _curvature_types():
    """The primvars:_CURVATURE value type and Vt array by scale count (float, float2, float3, float4)."""
    from pxr import Sdf, Vt

    types = {1: Sdf.ValueTypeNames.FloatArray, 2: Sdf.ValueTypeNames.Float2Array,
             3: Sdf.ValueTypeNames.Float3Array, 4: Sdf.ValueTypeNames.Float4Array}
    return types, {2: Vt.Vec2fArray, 3: Vt.Vec3fArray, 4: Vt.Vec4fArray}


def write_usd(path, asset: ExportAsset, curvature_png_name: str | None = None,
              basecolor: str | None = None) -> list[Path]:
    """Write ``asset`` to ``path``; the format comes from the suffix.  Returns the files written.

    curvature_png_name: the PNG sidecar to reference (default: asset.textures["curvature_png"]).
    basecolor: the file name of the input's base colour image (default ``basecolor.png`` /
    ``.jpg`` by its type), written beside ``path`` from ``asset.source_material`` (a .usda/.usdc
    returns [path, that file]; a .usdz packs it).  For .usdz every sidecar named in
    asset.textures must exist beside ``path``: it is packed.
    """
    path = check_output(path, SUFFIXES)
    suffix = path.suffix.lower()
    check_asset(asset)
    textures = dict(asset.textures)
    if curvature_png_name is not None:
        textures["curvature_png"] = curvature_png_name
    names = basecolor_names(asset, basecolor)
    stage = build_stage(asset, textures, names)
    layer = stage.GetRootLayer()
    if suffix == ".usdz":
        _write_usdz(path, layer, textures, {name: image for image, name in names.items()})
        return [path]
    written = [path]
    for image, name in names.items():
        side = check_output(path.parent / name)
        write_bytes(side, image)
        written.append(side)
    with atomic_path(path) as tmp:
        _export(layer, tmp)
    return written


def _export(layer, dest: Path) -> None:
    from pxr import Tf

    try:
        ok = layer.Export(str(dest))
    except Tf.ErrorException as e:
        raise WriteError(f"cannot write {dest}: {str(e).strip().splitlines()[-1]}") from None
    if not ok:
        raise WriteError(f"cannot write {dest}: USD could not export the layer")


def _write_usdz(path: Path, layer, textures: dict[str, str], files: dict[str, bytes]) -> None:
    """Pack the layer with the sidecars named in ``textures`` (read beside ``path``) and ``files``
    (name -> bytes, written into the package only)."""
    from pxr import Tf, UsdUtils

    folder = path.parent if str(path.parent) else Path(".")
    missing = [n for n in textures.values() if not (folder / n).is_file()]
    if missing:
        raise InputError(f"cannot package {path}: sidecar {', '.join(missing)} not found in {folder} (write the textures first)")
    with tempfile.TemporaryDirectory(prefix="cdrf-usdz-") as work:
        # the package's first file is the layer; the sidecars sit beside it so "./name" resolves
        root = Path(work) / f"{path.stem}.usdc"
        _export(layer, root)
        for name in textures.values():
            (Path(work) / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(folder / name, Path(work) / name)
        for name, data in files.items():
            (Path(work) / name).write_bytes(data)
        with atomic_path(path) as tmp:
            try:
                ok = UsdUtils.CreateNewUsdzPackage(str(root), str(tmp))
            except Tf.ErrorException as e:
                raise WriteError(f"cannot write {path}: {str(e).strip().splitlines()[-1]}") from None
            if not ok:
                raise WriteError(f"cannot write {path}: USD could not create the package")
            _fix_zip_times(tmp)


_DOS_EPOCH = (0, (0 << 9) | (1 << 5) | 1)  # 1980-01-01 00:00:00 as DOS (time, date)


def _fix_zip_times(path: Path) -> None:
    """Set every zip entry's modification time to 1980-01-01 so equal packages are equal bytes.

    USD stamps the packing time into each local header (offset 10) and central directory
    entry (offset 12); nothing else in the archive depends on it.
    """
    import struct
    import zipfile

    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        entries = z.infolist()
    stamp = struct.pack("<HH", *_DOS_EPOCH)
    central = data.rfind(b"PK\x05\x06")  # end of central directory record
    cd_offset = struct.unpack_from("<I", data, central + 16)[0]
    pos = cd_offset
    for info in entries:
        if data[info.header_offset:info.header_offset + 4] != b"PK\x03\x04" or data[pos:pos + 4] != b"PK\x01\x02":
            raise WriteError(f"cannot write {path}: unexpected zip layout from USD")
        data[info.header_offset + 10:info.header_offset + 14] = stamp
        data[pos + 12:pos + 16] = stamp
        name_len, extra_len, comment_len = struct.unpack_from("<HHH", data, pos + 28)
        pos += 46 + name_len + extra_len + comment_len
    path.write_bytes(bytes(data))


def build_stage(asset: ExportAsset, textures: dict[str, str], basecolor: "str | dict | None" = None):
    """An in-memory stage as described in the module docstring (keep it alive while using its layer).

    basecolor: the sidecar names of the input's base colour images ({image bytes: name},
    :func:`basecolor_names`), or the first one's name."""
    from pxr import Kind, Sdf, Tf, Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if asset.up_axis == "Z" else UsdGeom.Tokens.y)
    root = UsdGeom.Xform.Define(stage, "/" + Tf.MakeValidIdentifier(asset.name))
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    stage.SetDefaultPrim(root.GetPrim())
    from pxr import UsdShade

    names = basecolor if isinstance(basecolor, dict) else basecolor_names(asset, basecolor)
    if asset.scene is None:
        meshes = [(_define_mesh(stage, root.GetPath().AppendChild("mesh"), asset), asset)]
    else:
        meshes = _define_scene(stage, root, asset)
    materials: dict = {}  # (input material, colour) -> Material: one per distinct part material
    taken: set = set()
    for mesh, part in meshes:
        key = (part.source_material, tuple(part.color))
        if key not in materials:
            name = _material_name(part, taken)
            image = part.source_material.base_color_image if part.source_material is not None else None
            materials[key] = _define_material(stage, root.GetPath().AppendPath(Sdf.Path(f"Looks/{name}")), part,
                                              textures, names.get(image) if image is not None else None)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(materials[key])
    return stage


def _material_name(asset: ExportAsset, taken: set) -> str:
    """The Material prim's name: the input material's (a valid identifier), else ``cdrf``; unique."""
    from pxr import Tf

    source = asset.source_material
    base = Tf.MakeValidIdentifier(source.name) if source is not None and source.name else "cdrf"
    name, k = base, 1
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def _define_scene(stage, root, asset: ExportAsset) -> list:
    """The input's nodes under the root prim, named as the input names them (made valid and unique
    among siblings), each with its own transform (xformOp:transform); the root scales by the unit
    (metres_per_unit) when it is not 1.  A node with one part and no children is that part's Mesh
    prim; otherwise an Xform whose parts are Mesh children ``mesh``, ``mesh_1``, ...  Returns the
    (Mesh prim, part asset) pairs."""
    from pxr import Gf, Tf, UsdGeom

    scene, parts = asset.scene, node_meshes(asset)
    if scene.metres_per_unit != 1.0:
        root.AddScaleOp().Set(Gf.Vec3f(*[float(scene.metres_per_unit)] * 3))
    children = [[] for _ in scene.nodes]
    for i, node in enumerate(scene.nodes):
        if node.parent >= 0:
            children[node.parent].append(i)
    paths, taken, meshes = {}, {}, []

    def child_path(parent, name):
        used = taken.setdefault(str(parent), {"Looks"} if parent == root.GetPath() else set())
        base = Tf.MakeValidIdentifier(name or "node")
        name, k = base, 1
        while name in used:
            name, k = f"{base}_{k}", k + 1
        used.add(name)
        return parent.AppendChild(name)
    for i, node in enumerate(scene.nodes):
        paths[i] = child_path(paths[node.parent] if node.parent >= 0 else root.GetPath(), node.name)
        here = parts.get(i, [])
        if len(here) == 1 and not children[i]:
            prim = _define_mesh(stage, paths[i], here[0])
            meshes.append((prim, here[0]))
        else:
            prim = UsdGeom.Xform.Define(stage, paths[i])
            for part in here:
                meshes.append((_define_mesh(stage, child_path(paths[i], "mesh"), part), part))
        matrix = np.asarray(node.matrix, np.float64).reshape(4, 4)
        if not np.array_equal(matrix, np.eye(4)):
            UsdGeom.Xformable(prim).AddTransformOp().Set(Gf.Matrix4d(matrix.T.tolist()))  # USD: row vectors
    return meshes


def _define_mesh(stage, path, asset: ExportAsset):
    from pxr import Gf, Sdf, UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    points = np.ascontiguousarray(asset.positions, dtype=np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)])))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(asset.normals, dtype=np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    faces = np.ascontiguousarray(asset.faces, dtype=np.int32)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # a render mesh: use its normals as they are
    # what a viewer without materials shows: the material's colour, not white
    mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*_diffuse_color(asset))]))
    primvars = UsdGeom.PrimvarsAPI(mesh)
    uv_sets = [asset.uv] if asset.uv_material is None else [asset.uv_material, asset.uv]
    for name, uv in zip(("st", "st1"), uv_sets):
        pv = primvars.CreatePrimvar(name, Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(uv, dtype=np.float32)))
    curvature = np.ascontiguousarray(np.asarray(asset.curvature, dtype=np.float32)[:, :MAX_SCALES])
    n = curvature.shape[1]
    types, arrays = _curvature_types()
    pv = primvars.CreatePrimvar(CURVATURE_PRIMVAR, types[n], UsdGeom.Tokens.vertex)
    pv.Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(curvature[:, 0])) if n == 1 else arrays[n].FromNumpy(curvature))
    if asset.tangents is not None:  # the frame the normal map was baked in (MikkTSpace, w = bitangent sign)
        pv = primvars.CreatePrimvar(TANGENTS_PRIMVAR, Sdf.ValueTypeNames.Float4Array, UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec4fArray.FromNumpy(np.ascontiguousarray(asset.tangents, dtype=np.float32)))
    return mesh


def _diffuse_color(asset: ExportAsset) -> tuple[float, float, float]:
    """The constant diffuse colour: the input's base colour factor, else the fallback colour."""
    m = asset.source_material
    return tuple(float(c) for c in (m.base_color[:3] if m is not None else asset.color))


def basecolor_name(asset: ExportAsset) -> str | None:
    """The sidecar name of the input's (first) base colour image (basecolor.png / .jpg), or None."""
    return next(iter(basecolor_names(asset).values()), None)


def basecolor_names(asset: ExportAsset, first: str | None = None) -> dict[bytes, str]:
    """{image bytes: sidecar name} of the input's base colour images, in first-use order:
    basecolor.png / .jpg (or ``first``), then basecolor_1.png, ...; one file per distinct image."""
    used = [asset.source_material] if asset.scene is None or not asset.part_materials else [
        asset.part_materials[p] for p in sorted(asset.scene.part_nodes())]
    names: dict[bytes, str] = {}
    for m in used:
        if m is None or m.base_color_image is None or m.base_color_image in names:
            continue
        suffix = IMAGE_SUFFIX[image_mime(m.base_color_image, m.base_color_mime)]
        names[m.base_color_image] = (first if first and not names else
                                     "basecolor" + (f"_{len(names)}" if names else "") + suffix)
    return names


def _define_material(stage, path, asset: ExportAsset, textures: dict[str, str], basecolor: str | None):
    from pxr import Gf, Sdf, UsdGeom, UsdShade

    UsdGeom.Scope.Define(stage, path.GetParentPath())
    material = UsdShade.Material.Define(stage, path)
    _author_params(material.GetPrim(), plain_params(asset) | {"textures": dict(sorted(textures.items()))})

    def shader(name: str, shader_id: str):
        s = UsdShade.Shader.Define(stage, path.AppendChild(name))
        s.CreateIdAttr(shader_id)
        return s

    def texture(name: str, file: str, st_reader, color_space: str, wrap: str):
        tex = shader(name, "UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./" + file))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
        for axis in ("wrapS", "wrapT"):
            tex.CreateInput(axis, Sdf.ValueTypeNames.Token).Set(wrap)
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_reader.ConnectableAPI(), "result")
        return tex

    surface = shader("PreviewSurface", "UsdPreviewSurface")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    readers = {}
    for name in ("st", "st1")[: 1 if asset.uv_material is None else 2]:
        readers[name] = shader(f"{name}Reader", "UsdPrimvarReader_float2")
        readers[name].CreateInput("varname", Sdf.ValueTypeNames.String).Set(name)
        readers[name].CreateOutput("result", Sdf.ValueTypeNames.Float2)

    diffuse = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    m = asset.source_material
    if basecolor is not None:
        tex = texture("basecolor", basecolor, readers["st"], "sRGB", "repeat")
        if tuple(m.base_color) != (1.0, 1.0, 1.0, 1.0):  # glTF multiplies the image by the factor; so does scale
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*(float(c) for c in m.base_color)))
        diffuse.ConnectToSource(tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    else:
        diffuse.Set(Gf.Vec3f(*_diffuse_color(asset)))
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(float(m.metallic) if m else 0.0)
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(m.roughness) if m else 0.5)

    role = next((r for r in ("curvature_png", "curvature_exr") if r in textures), None)
    if role is not None:
        # outputs:rgb = curvature in 1/m at scales 0..2, outputs:a = coverage.  Its a drives
        # clearcoatRoughness with clearcoat 0: no look changes, and importers (Blender) keep the
        # image node connected
        reader = readers["st" if asset.curvature_texcoord == 0 else "st1"]
        tex = texture("curvature", textures[role], reader, "raw", "clamp")
        decode = list(asset.png_decode)[:3]
        if role == "curvature_png" and decode:
            # UsdUVTexture returns texel * scale + bias: the PNG decode, channel by channel
            scale = [a for a, _ in decode] + [1.0] * (3 - len(decode))
            bias = [b for _, b in decode] + [0.0] * (3 - len(decode))
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale, 1.0))
            tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias, 0.0))
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        coverage = tex.CreateOutput("a", Sdf.ValueTypeNames.Float)
        surface.CreateInput("clearcoat", Sdf.ValueTypeNames.Float).Set(0.0)
        surface.CreateInput("clearcoatRoughness", Sdf.ValueTypeNames.Float).ConnectToSource(coverage)
    if "thickness_exr" in textures:
        # the thickness map in metres on outputs:g (as glTF's G): UsdPreviewSurface has no input that
        # means thickness, so it feeds none -- a transmission shader connects it (cdrf:thickness:*)
        reader = readers["st" if asset.curvature_texcoord == 0 else "st1"]
        texture("thickness", textures["thickness_exr"], reader, "raw", "clamp").CreateOutput(
            "g", Sdf.ValueTypeNames.Float)
    if "normal_png" in textures and asset.tangents is not None:
        # UsdUVTexture returns texel * scale + bias: the tangent-space normal 2 rgb - 1 (UsdPreviewSurface's
        # normal input expects exactly that)
        reader = readers["st" if asset.curvature_texcoord == 0 else "st1"]
        tex = texture("normal", textures["normal_png"], reader, "raw", "clamp")
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(2.0, 2.0, 2.0, 1.0))
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(-1.0, -1.0, -1.0, 0.0))
        surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(
            tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    return material


# --- the cdrf:* attributes ---------------------------------------------------

def _value_type(key: str, value):
    """The Sdf value type and value for one cdrf parameter (doubles: the floats stay exact)."""
    from pxr import Gf, Sdf

    if key == "sigma0_m":
        return Sdf.ValueTypeNames.Double3, Gf.Vec3d(*value)
    if key == "channel_scale":
        return Sdf.ValueTypeNames.Int3, Gf.Vec3i(*value)
    if key == "png_decode":
        return Sdf.ValueTypeNames.Double2Array, [Gf.Vec2d(*pair) for pair in value]
    if key.startswith("textures:"):
        return Sdf.ValueTypeNames.Asset, Sdf.AssetPath("./" + value)
    if isinstance(value, bool):
        return Sdf.ValueTypeNames.Bool, value
    if isinstance(value, int):
        return Sdf.ValueTypeNames.Int, value
    if isinstance(value, float):
        return Sdf.ValueTypeNames.Double, value
    if isinstance(value, str):
        return Sdf.ValueTypeNames.String, value
    if isinstance(value, (list, tuple)):
        if all(isinstance(v, str) for v in value):
            return Sdf.ValueTypeNames.StringArray, list(value)
        if all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return Sdf.ValueTypeNames.IntArray, list(value)
        return Sdf.ValueTypeNames.DoubleArray, [float(v) for v in value]
    raise InputError(f"cdrf parameter {key!r}: cannot store {type(value).__name__} in USD")


def _flatten(params: dict, prefix: str = "") -> list[tuple[str, object]]:
    import json

    out = []
    for key, value in params.items():
        if not prefix and key == "profile":  # the material model: its to_dict as JSON text (any kind, nested lists)
            out.append((key, json.dumps(value, sort_keys=True)))
        elif isinstance(value, dict):
            out += _flatten(value, f"{prefix}{key}:")
        else:
            out.append((prefix + key, value))
    return out


def _author_params(prim, params: dict) -> None:
    for key, value in _flatten(params):
        type_name, v = _value_type(key, value)
        attr = prim.CreateAttribute(f"cdrf:{key}", type_name, custom=True)
        attr.Set(v)


def read_cdrf_params(prim) -> dict:
    """The cdrf parameters back from a material prim's cdrf:* attributes (inverse of the writer).

    Asset paths come back as written minus the leading "./"; arrays as lists.
    """
    from pxr import Sdf

    params: dict = {}
    for attr in prim.GetAuthoredAttributes():
        name = attr.GetName()
        if not name.startswith("cdrf:"):
            continue
        value = attr.Get()
        if isinstance(value, Sdf.AssetPath):
            value = value.path.removeprefix("./")
        elif hasattr(value, "__len__") and not isinstance(value, str):
            value = [list(v) if hasattr(v, "__len__") else v for v in value]
        if name == "cdrf:profile" and isinstance(value, str):
            import json

            value = json.loads(value)
        node = params
        *parents, leaf = name.split(":")[1:]
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    if params:  # empty tables author no attribute
        params.setdefault("textures", {})
        params.setdefault("lut", {})
    return params

"""The baked asset as the exporters (glTF, USD) write it and the preview reads it back.

Conventions (the contract between bake, export and preview; see docs/bake.md):

* Lengths in metres, curvature in 1/m, positive where the surface is convex
  (a sphere of radius r has mean curvature +1/r).
* ``uv`` has its origin at the bottom left (OpenGL / OBJ / USD ``st``).  glTF
  stores ``1 - v``; USD stores ``st`` as is.
* Texture images (``curvature`` here, the EXR and PNG files) are ordinary
  images: row 0 of the array is the *top* of the UV square (v = 1 in the
  bottom-left convention, glTF v = 0), the first scanline of the file.  So a
  texel in row ``i`` of an (H, W) image has its centre at
  ``v = 1 - (i + 0.5) / H`` and column ``j`` at ``u = (j + 0.5) / W``.
* Shading channel c (R, G, B) uses curvature scale ``channel_scale[c]``:
  ``sigma_c = sigma0_m[c] * |curvature[..., channel_scale[c]]|`` and
  ``f_c = cdrf_eval(lut, n.l, sigma_c)`` (the generic LUT, v axis sigma); with a material
  model's table (``profile``, v axis curvature) ``f_c`` is channel c of
  ``cdrf_eval_profile(lut, n.l, |curvature[..., channel_scale[c]]|)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

SCHEMA = "cdrf-bake/2"  # the layout of docs/asset-schema.md; readers check it


@dataclass(frozen=True)
class SourceMaterial:
    """The input's own material, kept in the output (glTF pbrMetallicRoughness, USD UsdPreviewSurface).

    base_color: linear RGBA factor; metallic, roughness: factors; base_color_image: the encoded image
    bytes as the input holds them (PNG or JPEG, ``base_color_mime``), or None; it is sampled with the
    input's UVs (ExportAsset.uv_material, or ExportAsset.uv when that is None).
    """

    name: str = ""
    base_color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    metallic: float = 0.0
    roughness: float = 0.5
    base_color_image: bytes | None = None
    base_color_mime: str = ""

    def sampled(self, has_uv: bool) -> "SourceMaterial":
        """The material as a mesh can show it: without UVs to sample its image with, its factors only."""
        if has_uv or self.base_color_image is None:
            return self
        return replace(self, base_color_image=None, base_color_mime="")


@dataclass(frozen=True)
class SceneNode:
    """One node of the input's scene graph, as the input names and places it.

    name: the input's node name (glTF node name, USD prim name, OBJ object); parent: index of the
    parent node in SceneGraph.nodes, -1 for a root; matrix: (4, 4) local transform as 16 floats,
    row-major, acting on column vectors (x_parent = M x_local), in the input's own length unit;
    parts: the mesh parts this node carries (indices into the loaded parts, each a glTF primitive
    or USD mesh), in file order; mesh: the input's name of the node's mesh ("" where none).
    """

    name: str
    parent: int = -1
    matrix: tuple = tuple(float(i == j) for i in range(4) for j in range(4))
    parts: tuple[int, ...] = ()
    mesh: str = ""


@dataclass(frozen=True)
class SceneGraph:
    """The input's node hierarchy, kept so the asset has the input's node names and transforms.

    nodes: parents before children; metres_per_unit: what one of the input's length units is in
    metres (its unit times ``--scale``), applied above the roots so the asset's world is metres
    while every node keeps its own transform and the mesh its own local coordinates.  A part's
    world transform (file units) is :meth:`world`; the loaded mesh's vertices are
    metres_per_unit x world(part) x local.
    """

    nodes: tuple[SceneNode, ...]
    metres_per_unit: float = 1.0

    def world(self, node: int) -> np.ndarray:
        """(4, 4) float64 transform of ``node`` to the input's world, file units."""
        m = np.eye(4)
        while node >= 0:
            m = np.asarray(self.nodes[node].matrix, np.float64).reshape(4, 4) @ m
            node = self.nodes[node].parent
        return m

    def part_nodes(self) -> dict[int, int]:
        """{part: the node carrying it}."""
        return {p: i for i, n in enumerate(self.nodes) for p in n.parts}

    def scaled(self, factor: float) -> "SceneGraph":
        """The same graph with metres_per_unit multiplied by ``factor`` (units, --scale)."""
        return SceneGraph(self.nodes, self.metres_per_unit * float(factor))


@dataclass(frozen=True)
class ExportAsset:
    """Everything an exporter writes, already split at UV seams.

    positions:   (k, 3) float64, metres
    normals:     (k, 3) float64 unit vertex normals (smooth across UV seams)
    uv:          (k, 2) float64, bottom-left origin, in [0, 1]
    faces:       (m, 3) int64 indices into positions, counter-clockwise from outside
    curvature:   (k, S) float64 mean curvature per vertex at each scale, 1/m
                 (the ``_CURVATURE`` vertex attribute in glTF and ``primvars:_CURVATURE`` in USD,
                 the first 4 scales)
    scales_m:    (S,) curvature scales in metres (0 = the finest, per-vertex fit)
    sigma0_m:    (3,) sigma0 per shading channel R, G, B, metres
    channel_scale: (3,) index into scales_m used by each shading channel
    material:    preset name, or "custom" for --sigma0
    up_axis:     "Y" or "Z", the input's up axis (coordinates are not rotated)
    textures:    file names relative to the asset, by role:
                 "curvature_exr", "curvature_png", "lut" (any may be absent)
    png_decode:  (min(S, 3),) pairs (scale, offset), one per used PNG channel R, G, B:
                 curvature = offset + scale * (png / 65535)
    lut:         the LUT mapping: dict with "v_axis", "v_max", "width",
                 "height", "domain", "u_map", "v_map" (from Lut.attributes())
    name:        mesh / prim name
    uv_material: (k, 2) float64 or None: the input's own UVs (bottom-left origin), which the input's
                 material textures use.  None: the input had no UVs, or the curvature kept them
                 (``--uv keep``); then ``uv`` is the only UV set.  When set, glTF writes it as
                 TEXCOORD_0 and the curvature ``uv`` as TEXCOORD_1; USD as ``primvars:st`` and
                 ``primvars:st1``.
    source_material: the input's material (cdrf_bake.io.asset.SourceMaterial), or None
    color:       (3,) linear RGB of the fallback material a viewer without CDRF shows: the input's
                 base colour when it has one, else the preset's flat-slab reflectance
    scene:       the input's SceneGraph (node names and transforms), or None: one node named
                 ``name``.  With a scene the writers put each face's part (``face_part``) under its
                 node, in that node's local coordinates; positions here stay world metres.
    face_part:   (m,) int64 the part of each face (SceneGraph node parts), with ``scene``
    part_materials: with ``scene``, each part's own material (SourceMaterial or None: the fallback
                 material), or () for ``source_material`` everywhere
    thickness_m: the thickness map's full scale in metres (the embedded thickness PNG holds
                 thickness = thickness_m * G/65535, cdrf_bake.io.textures.encode_thickness_png), or
                 None: no thickness map (``--outputs`` without thickness); thickness_mode: its estimator
                 ("normal" or "cone", cdrf_bake.geometry.thickness)
    tangents:    (k, 4) float64 or None: per vertex the MikkTSpace tangent (unit, orthogonal to the
                 normal) and bitangent sign w = +-1 (B = w N x T) of the curvature UVs, the frame the
                 normal map was baked in (glTF ``TANGENT``; cdrf_bake.geometry.tangents.split_vertices
                 split the vertices for it).  None: no normal map (``--outputs`` without normal)
    normal_map:  (H, W, 3) float32 or None, with ``tangents``: the tangent-space normal map, RGB = 0.5 c + 0.5
                 in [0, 1], row 0 = top of the UV square, read with the curvature UVs
                 (cdrf_bake.geometry.normalmap; glTF ``normalTexture``)
    profile:     the material model's ``to_dict()`` (cdrf_bake.model.profiles) whose material table the LUT
                 is (``lut["v_axis"] == "curvature"``), or None: one Gaussian per channel (sigma0_m)
    """

    positions: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    curvature: np.ndarray
    scales_m: tuple[float, ...]
    sigma0_m: tuple[float, float, float]
    channel_scale: tuple[int, int, int]
    material: str = "custom"
    up_axis: str = "Y"
    textures: dict[str, str] = field(default_factory=dict)
    png_decode: tuple[tuple[float, float], ...] = ()
    lut: dict = field(default_factory=dict)
    name: str = "mesh"
    uv_material: np.ndarray | None = None
    source_material: "SourceMaterial | None" = None
    color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    scene: SceneGraph | None = None
    face_part: np.ndarray | None = None
    part_materials: tuple = ()
    thickness_m: float | None = None
    thickness_mode: str = ""
    tangents: np.ndarray | None = None
    normal_map: np.ndarray | None = None
    profile: dict | None = None

    def with_vertices(self, index, faces, **changes) -> "ExportAsset":
        """This asset on its vertices ``index`` (k',) with ``faces`` over them: every per-vertex array
        (VERTEX_ARRAYS) taken at ``index``, then ``changes`` (e.g. the tangents of the split vertices)."""
        taken = {n: None if getattr(self, n) is None else np.asarray(getattr(self, n))[index] for n in VERTEX_ARRAYS}
        return replace(self, **{**taken, "faces": faces, **changes})

    @property
    def curvature_texcoord(self) -> int:
        """The glTF TEXCOORD_n (USD st / st1) the curvature textures are read with."""
        return 0 if self.uv_material is None else 1

    def cdrf_params(self) -> dict:
        """The CDRF block stored in glTF material extras["cdrf"] and as USD attributes (JSON-ready).

        The glTF writer adds ``curvature_texture`` (the index of the embedded curvature PNG's
        texture) when it embeds one; docs/asset-schema.md lists every key.
        """
        params = {
            "schema": SCHEMA,
            "model": "kubo2010",
            "sigma0_m": [float(s) for s in self.sigma0_m],
            "channel_scale": [int(i) for i in self.channel_scale],
            "scales_m": [float(s) for s in self.scales_m],
            "curvature_units": "1/m",
            "curvature_sign": "positive convex",
            "material": self.material,
            "textures": dict(sorted(self.textures.items())),
            "png_decode": [[float(a), float(b)] for a, b in self.png_decode],
            "lut": {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in sorted(self.lut.items())},
            "curvature_texcoord": self.curvature_texcoord,
        }
        if self.profile is not None:  # only then: a single-Gaussian asset keeps its bytes
            params["profile"] = self.profile
        if self.thickness_m is not None:  # only then: an asset without a thickness map keeps its bytes
            params["thickness"] = {"units": "m", "factor_m": float(self.thickness_m), "mode": self.thickness_mode,
                                   "channel": "G"}
        return params


#: ExportAsset's per-vertex arrays (one row per vertex): what follows a re-indexing of its vertices
VERTEX_ARRAYS = ("positions", "normals", "uv", "curvature", "uv_material", "tangents")


def node_meshes(asset: ExportAsset) -> dict[int, list[ExportAsset]]:
    """{scene node: the asset's part meshes under it}, each in its node's local coordinates (file units).

    Each part's faces (``face_part``) with the vertices they use, in first-use order; positions
    x_local = W^-1 (x / metres_per_unit), W the node's world transform (SceneGraph.world), normals
    by W's linear part transposed (the inverse of the world's A^-T), faces re-wound where W mirrors
    (the reader wound them for the world); source_material and color are the part's own.  Parts the
    simplifier left without faces are absent.
    """
    scene = asset.scene
    out: dict[int, list[ExportAsset]] = {}
    if scene is None or asset.face_part is None:
        return out
    owner = scene.part_nodes()
    parts = np.asarray(asset.face_part, np.int64)
    by_part = np.argsort(parts, kind="stable")  # each part's faces in file order, one sort for all
    bounds = np.searchsorted(parts[by_part], np.arange(len(owner) + 1))
    for part in sorted(owner):
        faces = np.asarray(asset.faces)[by_part[bounds[part]:bounds[part + 1]]]
        if len(faces) == 0:
            continue
        used, first, inverse = np.unique(faces.reshape(-1), return_index=True, return_inverse=True)
        order = np.argsort(first, kind="stable")  # vertices in first-use order: stable output
        keep = used[order]
        rank = np.empty(len(order), np.int64)
        rank[order] = np.arange(len(order))
        node = owner[part]
        world = scene.world(node)
        a = world[:3, :3]
        local = np.linalg.solve(a, (np.asarray(asset.positions)[keep] / scene.metres_per_unit - world[:3, 3]).T).T
        normals = np.asarray(asset.normals)[keep] @ a
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        local_faces = rank[inverse.reshape(-1)].reshape(-1, 3)
        if np.linalg.det(a) < 0:
            local_faces = local_faces[:, [0, 2, 1]]
        tangents = None
        if asset.tangents is not None:  # a surface direction maps by A^-1; a mirror flips the bitangent's sign
            t = np.asarray(asset.tangents, np.float64)[keep]
            xyz = np.linalg.solve(a, t[:, :3].T).T
            xyz /= np.maximum(np.linalg.norm(xyz, axis=1, keepdims=True), 1e-300)
            tangents = np.c_[xyz, t[:, 3] * np.sign(np.linalg.det(a))]
        material = asset.part_materials[part] if asset.part_materials else asset.source_material
        color = asset.color if material is None else tuple(float(c) for c in material.base_color[:3])
        out.setdefault(node, []).append(asset.with_vertices(
            keep, local_faces, positions=local, normals=normals, tangents=tangents, scene=None, face_part=None,
            part_materials=(), source_material=material, color=color))
    return out

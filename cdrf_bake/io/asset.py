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
  ``f_c = cdrf_eval(lut, n.l, sigma_c)`` (the generic LUT, v axis sigma).
"""

from __future__ import annotations

from dataclasses import dataclass, field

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

    @property
    def curvature_texcoord(self) -> int:
        """The glTF TEXCOORD_n (USD st / st1) the curvature textures are read with."""
        return 0 if self.uv_material is None else 1

    def cdrf_params(self) -> dict:
        """The CDRF block stored in glTF material extras["cdrf"] and as USD attributes (JSON-ready).

        The glTF writer adds ``curvature_texture`` (the index of the embedded curvature PNG's
        texture) when it embeds one; docs/asset-schema.md lists every key.
        """
        return {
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

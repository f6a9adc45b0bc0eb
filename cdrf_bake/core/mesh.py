"""The triangle mesh every stage passes on: metres, counter-clockwise faces, UVs per face corner
(origin bottom left).

A mesh carries up to two UV sets, both per corner: ``corner_uv``, the set the curvature is baked
with, and ``material_uv``, the input's own UVs (what its material's textures are sampled with),
which every stage carries unchanged so the asset keeps them.  On load both are the input's UVs
(the same array); the unwrap replaces ``corner_uv`` by an atlas and leaves ``material_uv`` as it was.
"""


from __future__ import annotations

from dataclasses import dataclass

import numpy as np



@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in metres.

    vertices:  (n, 3) float64, metres
    faces:     (m, 3) int64 indices into vertices
    corner_uv: (m, 3, 2) float64 UV per face corner, or None: the UVs the curvature is baked with
    material_uv: (m, 3, 2) float64 or None: the input's own UVs per face corner (its material's
               texture coordinates), carried through every stage; None when the input had none or a
               stage could not keep them (the fast simplifier).  It may be the very array corner_uv is.
    corner_normals: (m, 3, 3) float64 unit or None: the input's own normals per face corner (split
               where the input splits them: hard edges), as loaded and repaired; the simplifier
               drops them (the bake looks them up on the source).
    """

    vertices: np.ndarray
    faces: np.ndarray
    corner_uv: np.ndarray | None = None
    material_uv: np.ndarray | None = None
    corner_normals: np.ndarray | None = None

    @property
    def uv_sets_shared(self) -> bool:
        """The curvature UVs are the input's own (none replaced them): one UV set serves both."""
        a, b = self.corner_uv, self.material_uv
        return a is not None and b is not None and (a is b or np.array_equal(a, b))

    @property
    def bbox_diagonal(self) -> float:
        """Length of the axis-aligned bounding box diagonal, metres (0 for an empty mesh)."""
        if len(self.vertices) == 0:
            return 0.0
        return float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 bounding box [min, max], metres; zeros for an empty mesh."""
        if len(self.vertices) == 0:
            return np.zeros((2, 3))
        return np.array([self.vertices.min(0), self.vertices.max(0)])

    def signed_volume(self) -> float:
        """Signed volume enclosed by the faces, m^3; positive for a closed outward mesh."""
        v = self.vertices - self.bounds.mean(0)  # centring keeps the sum well conditioned
        a, b, c = v[self.faces[:, 0]], v[self.faces[:, 1]], v[self.faces[:, 2]]
        return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


# --- formats -----------------------------------------------------------------

#: extension -> format name; the CLI lists these in its help.

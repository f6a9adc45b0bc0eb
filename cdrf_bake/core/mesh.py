"""The triangle mesh every stage passes on: metres, counter-clockwise faces, UVs per face corner
(origin bottom left).
"""


from __future__ import annotations

from dataclasses import dataclass

import numpy as np



@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in metres.

    vertices:  (n, 3) float64, metres
    faces:     (m, 3) int64 indices into vertices
    corner_uv: (m, 3, 2) float64 UV per face corner, or None
    """

    vertices: np.ndarray
    faces: np.ndarray
    corner_uv: np.ndarray | None = None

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

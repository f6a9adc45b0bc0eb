"""Load any real mesh into metres, validate it and repair it, with a report.

Conventions: every length is metres; faces are triangles (quads and n-gons are
triangulated on load) with counter-clockwise winding seen from outside, so
normals point outward on closed parts; UVs have their origin at the bottom left
(OpenGL / OBJ convention) and are kept per face corner, so welding vertices by
position never destroys a UV seam.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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

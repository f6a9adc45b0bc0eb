"""vertex_tangents (cdrf_bake.geometry.tangents): the TANGENT a glTF client rebuilds for a file without one,
on a file whose corners were re-encoded.  MikkTSpace welds corners only when position, normal and UV are
bit-equal; a tool that stores normals per corner (Blender's 16-bit corner frames: ~0.02 degrees apart
after its round trip) would split every vertex and give each corner its own face's tangent.  The oracle:
mikktspace on the clean, indexed UV sphere (itself checked against Blender in test_tangents.py)."""

from __future__ import annotations

import numpy as np

from cdrf_bake.geometry.tangents import mikktspace, vertex_tangents
from uvsphere import R, uv_sphere


def _angles_deg(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def _deindexed(jitter_deg: float, seed: int = 0):
    """The 16 x 10 UV sphere with one vertex per corner (as a de-indexing tool writes it), each corner's
    normal turned by ``jitter_deg`` about a random axis; and the clean mesh's MikkTSpace per corner."""
    p, n, uv, f = uv_sphere(R, 16, 10)
    clean = mikktspace(p, f, n[f], uv[f])
    rng = np.random.default_rng(seed)
    cn = n[f].reshape(-1, 3)
    axis = np.cross(cn, rng.normal(size=cn.shape))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    t = np.radians(jitter_deg)
    jittered = cn * np.cos(t) + np.cross(axis, cn) * np.sin(t)  # axis is orthogonal to cn
    return p[f].reshape(-1, 3), jittered, uv[f].reshape(-1, 2), np.arange(3 * len(f)).reshape(-1, 3), clean


def test_jittered_corner_normals_weld_back_to_the_clean_frame():
    """0.02 degree per-corner jitter: within 0.05 degrees of the clean mesh's tangents at every corner, the
    same signs (measured 0.020: the jitter itself); without the pre-weld (weld_deg 0) corners drift by
    degrees (measured max 10.7)."""
    positions, normals, uv, faces, clean = _deindexed(0.02)
    index, out_faces, tangents = vertex_tangents(positions, normals, uv, faces)
    got = tangents[out_faces]
    assert np.array_equal(index[out_faces], faces)
    assert _angles_deg(got[..., :3], clean[..., :3]).max() < 0.05
    assert np.array_equal(got[..., 3], clean[..., 3])
    _, raw_faces, raw = vertex_tangents(positions, normals, uv, faces, weld_deg=0.0)
    assert _angles_deg(raw[raw_faces][..., :3], clean[..., :3]).max() > 2.0


def test_exact_corners_are_exactly_mikktspace():
    """No jitter: the pre-weld changes nothing, the result is mikktspace's to the last bit."""
    positions, normals, uv, faces, clean = _deindexed(0.0)
    _, out_faces, tangents = vertex_tangents(positions, normals, uv, faces)
    assert np.array_equal(tangents[out_faces], clean)


def test_normals_apart_by_more_than_the_weld_stay_apart():
    """A real crease is not welded: corner k of each face turned by 2k degrees (the corners of a vertex are
    then bit-equal or 2-4 degrees apart, over weld_deg 0.1): the result is mikktspace of the corners as
    they are."""
    positions, normals, uv, faces, _ = _deindexed(0.0)
    axis = np.cross(normals, [0.6, 0.0, 0.8])
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    t = np.radians(2.0 * np.tile([0.0, 1.0, 2.0], len(faces)))[:, None]
    turned = normals * np.cos(t) + np.cross(axis, normals) * np.sin(t)
    _, out_faces, tangents = vertex_tangents(positions, turned, uv, faces)
    assert np.array_equal(tangents[out_faces], mikktspace(positions, faces, turned[faces], uv[faces]))

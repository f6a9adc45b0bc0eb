"""OBJ smoothing groups (``s`` lines) as per-corner normals, for an OBJ that has no ``vn``.

trimesh reads an OBJ's ``vn`` but ignores its ``s`` lines, so without this an OBJ whose author set
smoothing groups would get the bake's crease-angle normals instead.  A face's group is the last ``s``
line before it (the state carries across ``usemtl``, ``o`` and ``g``; faces before any ``s`` line are
flat, as the OBJ spec's default is off); ``s off`` and ``s 0`` make flat faces, which take their face
normal; faces that share a vertex and a nonzero group share one normal there, the angle-weighted mean
of their face normals (Blender's vertex normals; independent of how a polygon is triangulated, so a
cube corner in one group gets (+-1, +-1, +-1)/sqrt(3)).  That is 3ds Max's rule with group numbers as
IDs, not bitmasks (the OBJ spec's numbers; Max writes one bit per number), and Blender's importer's
("surround smooth groups by sharp edges") except at a vertex where one group's faces form two fans
apart.  A vertex is a position: two ``v`` rows at the same point (an exporter's split at a UV seam)
still smooth across.

The faces are matched to the triangles trimesh made through their corners' positions, not their
order: trimesh regroups faces by material and triangulates quads and n-gons as fans from the first
corner (quads as two halves stacked), and a triangle's three positions name its polygon whatever the
order.  Only files with an ``s`` line and no ``vn`` line pay for the parse (two byte searches
decide).  Lengths are file units (normals have none).
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.core.errors import warning


def has_smoothing_groups(data: bytes) -> bool:
    """The OBJ text ``data`` has an ``s`` line and no ``vn`` line (its groups are its normals)."""
    return _has_line(data, b"s") and not _has_line(data, b"vn")


def _has_line(data: bytes, key: bytes) -> bool:
    """A line of ``data`` starts with ``key`` and a blank: one scan of the text where none does (this runs
    on every OBJ, so no copy of it)."""
    n = len(key)
    if data[:n] == key and data[n:n + 1] in (b" ", b"\t"):
        return True
    at = data.find(b"\n" + key)
    while at >= 0:
        if data[at + 1 + n:at + 2 + n] in (b" ", b"\t"):
            return True
        at = data.find(b"\n" + key, at + 1)
    return False


def smoothing_normals(data: bytes, vertices: np.ndarray, faces: np.ndarray, name: str = "") -> tuple:
    """(normals, group, warnings) of the smoothing groups of OBJ text ``data`` on the triangles trimesh
    loaded from it: ``vertices`` (n, 3) and ``faces`` (m, 3) int, the flattened scene.

    normals: (m, 3, 3) float64 unit, per corner (:func:`group_normals`); group: (m,) int64 each
    triangle's group, 0 for flat (``s off``/``s 0``), 1.. the file's groups in order of first use;
    both None (with a W107 warning) when some triangle matches no polygon of the file."""
    vertices, faces = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    polygons = _parse(data)
    group, same = (None, None) if polygons is None else _triangle_groups(polygons, vertices, faces)
    if group is None:
        return None, None, [warning("W107", f"{name}: its smoothing groups (s lines) could not be matched to the "
                                    "triangles read: they are not used (the bake splits its own normals at creases)")]
    return group_normals(vertices, faces, group, same), group, []


def group_normals(v: np.ndarray, f: np.ndarray, group: np.ndarray, same: np.ndarray | None = None) -> np.ndarray:
    """(m, 3, 3) unit corner normals of triangles ``f`` (m, 3) on ``v`` (n, 3) in smoothing groups
    ``group`` (m,) int: the face's own on flat faces (group 0); else the angle-weighted mean of the
    normals of the faces in its group at its position (``same``: (n,) an id per distinct position;
    default: computed), a face repeated on the same positions counted once (the first: a double-sided
    pair would cancel).  A corner whose normal has no length (a zero-area face alone) takes its
    face's, or +z.  The winding decides which side a normal is on: on a mesh wound inconsistently
    they are only as good as its winding (cdrf_bake.geometry.repair.load_and_repair computes them
    again after the repair has made it consistent)."""
    v, f, group = np.asarray(v, np.float64), np.asarray(f, np.int64), np.asarray(group, np.int64)
    same = position_ids(v) if same is None else same
    p = v[f]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    twice_area = np.linalg.norm(fn, axis=1)
    fn = np.divide(fn, twice_area[:, None], out=np.zeros_like(fn), where=twice_area[:, None] > 0)
    edge = p[:, [1, 2, 0]] - p  # edge k runs from corner k to corner k + 1
    dot = -(edge * edge[:, [2, 0, 1]]).sum(2)  # at corner k: its outgoing edge against its incoming one
    angle = np.arctan2(twice_area[:, None], dot)  # |a x b| is twice the area at every corner
    first = np.zeros(len(f), bool)  # a face repeated on the same corners (either winding) counts once,
    first[np.unique(_keys(same[f], len(same)), return_index=True)[1]] = True  # as repair keeps one
    pair = same[f] * (int(group.max(initial=0)) + 1) + group[:, None]  # (position, group) of each corner
    _, slot = np.unique(pair, return_inverse=True)
    slot = slot.reshape(f.shape)
    weighted = (angle * first[:, None]).ravel()[:, None] * np.repeat(fn, 3, axis=0)
    total = _unit(np.stack([np.bincount(slot.ravel(), weighted[:, c], slot.max() + 1) for c in range(3)], 1))
    out = total[slot]
    flat = group == 0
    out[flat] = fn[flat, None, :]
    zero = ~out.any(axis=2)
    if zero.any():  # no length: a zero-area face alone in its group there, or flat
        out[zero] = np.broadcast_to(fn[:, None, :], out.shape)[zero]
        out[~out.any(axis=2)] = (0.0, 0.0, 1.0)
    return out


def _parse(data: bytes):
    """(positions (k, 3), corners (c,) int 0-based vertex rows, counts (p,) corners per polygon,
    groups (p,) int 0 = flat), from the ``v``, ``f`` and ``s`` lines; None if they do not parse.

    Vectorized over the bytes (a per-line Python loop costs 0.5 s on a 100k-face file): lines and
    tokens are found with masks over the text, and numpy parses each kind's numbers in one call."""
    text = data.replace(b"\r\n", b"\n").replace(b"\\\n", b"").replace(b"\r", b" ")  # as trimesh reads them
    text = np.frombuffer(b"\n" + text + b"\n", np.uint8)
    ends = np.flatnonzero(text == 10)
    start, end = ends[:-1] + 1, ends[1:]  # line i is text[start[i]:end[i]]
    first, second = text[np.minimum(start, len(text) - 1)], text[np.minimum(start + 1, len(text) - 1)]
    blank = ((second == 32) | (second == 9)) & (end - start >= 2)
    is_v, is_f, is_s = ((first == ord(c)) & blank for c in "vfs")
    kind = np.r_[0, np.repeat((is_v + 2 * is_f).astype(np.int8), np.diff(ends))]  # per byte: 1 v, 2 f lines
    body = (text != 32) & (text != 9) & (text != 10) & (kind > 0)
    body[start[is_v | is_f]] = False  # the keyword (its blank is already out)
    token = body & np.r_[True, ~body[:-1]]  # a token starts after whitespace
    counted = np.cumsum(token)
    tokens = counted[end - 1] - counted[start]  # per line, after its keyword
    positions = _vertex_rows(text, body & (kind == 1), tokens[is_v])
    corners = _corner_refs(text, body & (kind == 2), token, tokens[is_f], np.cumsum(is_v)[is_f])
    if positions is None or corners is None or not len(corners) or corners.min() < 0 \
            or corners.max() >= len(positions):
        return None
    face_at, s_at = np.flatnonzero(is_f), np.flatnonzero(is_s)
    ids: dict = {}
    values = [_group_id(bytes(text[start[i] + 2:end[i]]), ids) for i in s_at]
    groups = np.asarray([0] + values, np.int64)[np.searchsorted(s_at, face_at)]  # before any s line: flat
    return positions, corners, tokens[is_f], groups


def _group_id(value: bytes, ids: dict) -> int:
    """A group's ID: 0 for ``off``/``0``, else a positive int per distinct name (``1`` and ``01`` agree)."""
    token = value.split(b"#")[0].strip().lower()
    if token in (b"", b"off", b"0"):
        return 0
    try:
        token = int(token)
    except ValueError:
        pass
    return ids.setdefault(token, len(ids) + 1)


def _numbers(text: np.ndarray, keep: np.ndarray, dtype):
    """The numbers in the bytes ``text[keep]``, the others read as blanks; None if one does not parse."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy warns, and stops, at the first thing not a number
        try:
            return np.fromstring(np.where(keep, text, 32).astype(np.uint8).tobytes(), dtype=dtype, sep=" ")
        except (ValueError, DeprecationWarning):
            return None


def _vertex_rows(text: np.ndarray, keep: np.ndarray, width: np.ndarray):
    """(k, 3) float64 the first three numbers of each ``v`` line (a colour after them is dropped)."""
    values = _numbers(text, keep, np.float64)
    if values is None or len(values) != width.sum() or (width < 3).any():
        return None
    return values[(np.cumsum(width) - width)[:, None] + np.arange(3)]


def _corner_refs(text, keep, token, tokens, seen):
    """(c,) 0-based vertex rows of the ``f`` lines' corners ``v``, ``v/vt``, ``v//vn`` (negative: relative
    to the ``v`` lines before, ``seen`` per face line), or None if they do not parse.  ``tokens``: corners
    per face line."""
    numbers = _numbers(text, keep & (text != ord("/")), np.int64)  # the '/'s as blanks: 1-3 per corner
    per = None if numbers is None else len(numbers) / max(tokens.sum(), 1)
    if per in (1, 2, 3) and (per == 1 or _same_corners(text, keep, token, int(per))):
        refs = numbers[::int(per)]
    else:  # mixed corner forms: each token up to its first '/'
        slash = np.cumsum(text == ord("/"))
        token_start = np.maximum.accumulate(np.where(token, np.arange(len(text)), 0))
        refs = _numbers(text, keep & (slash == slash[token_start]), np.int64)
        if refs is None or len(refs) != tokens.sum():
            return None
    if (refs < 0).any():  # relative indices count the v lines read so far
        refs = np.where(refs < 0, np.repeat(seen, tokens) + refs + 1, refs)
    return refs - 1


def _same_corners(text, keep, token, per: int) -> bool:
    """Every corner token of the face lines splits into ``per`` numbers (its '/'s: per - 1, or 2 with
    ``//``), so every ``per``-th number is a vertex."""
    counted = np.cumsum(keep & (text == ord("/")))
    before = counted[np.flatnonzero(token)]  # the slashes before each token (none between tokens)
    inside = np.diff(np.r_[before, counted[-1]])
    return bool(((inside == per - 1) | ((per == 2) & (inside == 2))).all())


def _triangle_groups(polygons, vertices: np.ndarray, faces: np.ndarray) -> tuple:
    """(group, same): (m,) the group of each loaded triangle, that of the file polygon whose fan has its
    corners' positions, or None if a triangle matches none (a triangulation other than a fan, a position
    changed); (n,) an id per distinct position of ``vertices``."""
    positions, corners, counts, groups = polygons
    every = np.concatenate([positions, vertices])
    same = position_ids(every)
    mine, loaded = same[:len(positions)], same[len(positions):]
    keep = counts >= 3
    start = (np.cumsum(counts) - counts)[keep]
    tris = counts[keep] - 2
    poly = np.repeat(np.arange(len(start)), tris)
    j = np.arange(len(poly)) - np.repeat(np.cumsum(tris) - tris, tris) + 1
    fans = mine[corners[np.stack([start[poly], start[poly] + j, start[poly] + j + 1], 1)]]
    both = _keys(np.concatenate([fans, loaded[faces]]), len(every))  # one call: comparable ids
    keys, want = both[:len(fans)], both[len(fans):]
    order = np.argsort(keys, kind="stable")
    at = np.minimum(np.searchsorted(keys[order], want), len(keys) - 1)
    if len(keys) == 0 or not np.array_equal(keys[order][at], want):
        return None, loaded
    return groups[keep][poly[order[at]]], loaded


def position_ids(x: np.ndarray) -> np.ndarray:
    """(n,) int64 one id per distinct row of ``x`` (n, 3) float (0.0 and -0.0 are one position): the
    rows hashed to one int each, checked against the rows (a collision falls back to a lexsort)."""
    bits = np.ascontiguousarray(x + 0.0).view(np.uint64)
    mix = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], np.uint64)
    key = (bits[:, 0] * mix[0]) ^ (bits[:, 1] * mix[1]) ^ (bits[:, 2] * mix[2])
    _, first, ids = np.unique(key ^ (key >> np.uint64(31)), return_index=True, return_inverse=True)
    if (x[first][ids.ravel()] == x).all():
        return ids.ravel()
    order = np.lexsort(x.T[::-1])  # pragma: no cover - a 64-bit collision
    new = np.r_[True, (x[order][1:] != x[order][:-1]).any(1)]
    ids = np.empty(len(x), np.int64)
    ids[order] = np.cumsum(new) - 1
    return ids


def _keys(tris: np.ndarray, n: int) -> np.ndarray:
    """One int per triangle for its set of corners (ids below ``n``), whatever their order: the sorted
    ids packed into 63 bits, or over 2M ids their rank among these triangles' (comparable within a call)."""
    t = np.sort(tris, axis=1).astype(np.int64)
    if n < 2 ** 21:
        return (t[:, 0] << 42) | (t[:, 1] << 21) | t[:, 2]
    return np.unique(t, axis=0, return_inverse=True)[1].ravel()


def _unit(x: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.divide(x, length, out=np.zeros_like(x), where=length > 0)

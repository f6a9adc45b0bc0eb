"""The bake's sample grid: which low-poly face covers each sample centre, where the samples are
in UV, and how they resolve into texels (phases 1 and 3 of :func:`cdrf_bake.geometry.bake.bake`).

Two rasterizers of a (m, 3, 2) corner UV atlas onto an (h, w) grid of sample centres:

* ``"numpy"``: per (face, sample row) the column span is solved from the three edge half-planes,
  then every candidate is tested exactly; a sample on an edge shared by two faces belongs to
  exactly one of them (top-left rule on canonically ordered edges, evaluated with the same
  arithmetic from both sides), so double coverage measures real UV overlaps.
* ``"gl"``: moderngl R32I face ids plus an additively blended hit count (GLSL in
  ``shaders/raster.vert`` and ``shaders/raster.frag``).  Mesa's 8-bit subpixel snapping moves
  ownership on 0.02 % of texels, all on shared edges.

Conventions: UV origin at the bottom left; grid row 0 is the *top* of the UV square, so sample
(i, j) of an (h, w) grid has its centre at u = (j + 0.5)/w, v = 1 − (i + 0.5)/h.  Where UV
triangles overlap, the face later in face order wins (both rasterizers).  Supersample (a, b) of
texel (i, j) is sample (iN + a, jN + b) of the (hN, wN) grid.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import DependencyError

RASTERIZERS = ("auto", "numpy", "gl")
AUTO_GL_MIN_SAMPLES = 256 * 256  # "auto" rasterizes smaller grids with numpy (GL set-up dominates)
GL_STRIP_TEXELS = 1 << 22  # texels per GL write / read-back (mesa keeps a staging buffer of the largest)


def rasterize(corner_uv: np.ndarray, h: int, w: int, which: str) -> tuple[np.ndarray, np.ndarray, str]:
    """(fid (h, w) int32 face per sample centre or -1, overlap (h, w) bool, rasterizer used).

    which: one of RASTERIZERS; "auto" takes GL for grids of at least AUTO_GL_MIN_SAMPLES
    samples when a context can be made, numpy otherwise."""
    if which == "gl" or (which == "auto" and h * w >= AUTO_GL_MIN_SAMPLES):
        try:
            return (*_raster_gl(corner_uv, h, w), "gl")
        except DependencyError:
            if which == "gl":
                raise
    return (*_raster_numpy(corner_uv, h, w), "numpy")


def _pixel_triangles(corner_uv: np.ndarray, h: int, w: int) -> np.ndarray:
    """(m, 3, 2) corners in sample units: x = u w, y = (1 - v) h (row 0 at the top)."""
    t = np.empty_like(corner_uv)
    t[..., 0] = corner_uv[..., 0] * w
    t[..., 1] = (1.0 - corner_uv[..., 1]) * h
    return t


def _raster_numpy(corner_uv: np.ndarray, h: int, w: int, chunk: int = 1 << 22):
    """Row-span rasterizer with an exact tie rule; see the module docstring."""
    tri = _pixel_triangles(corner_uv, h, w)
    m = len(tri)
    # edge k joins the two corners other than k, endpoints in lexicographic order so a shared
    # edge is evaluated with identical arithmetic from both faces; sgn makes corner k positive
    opp = np.array([[1, 2], [2, 0], [0, 1]])
    a, b = tri[:, opp[:, 0]], tri[:, opp[:, 1]]
    swap = (a[..., 0] > b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] > b[..., 1]))
    A = np.where(swap[..., None], b, a)
    B = np.where(swap[..., None], a, b)
    ex, ey = B[..., 0] - A[..., 0], B[..., 1] - A[..., 1]
    sgn = np.sign(ex * (tri[..., 1] - A[..., 1]) - ey * (tri[..., 0] - A[..., 0]))
    # a sample exactly on an edge belongs to the face on its "top-left" side only
    owner_pos = (ey < 0) | ((ey == 0) & (ex > 0))
    keep_zero = np.where(sgn > 0, owner_pos, ~owner_pos)
    area_ok = (sgn != 0).all(1)
    lo, hi = tri.min(1), tri.max(1)
    x0 = np.clip(np.ceil(lo[:, 0] - 0.5), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(hi[:, 0] - 0.5), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(lo[:, 1] - 0.5), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(hi[:, 1] - 0.5), -1, h - 1).astype(np.int64)
    ny = np.maximum(y1 - y0 + 1, 0) * area_ok
    fid = np.full(h * w, -1, np.int32)
    overlap = np.zeros(h * w, bool)
    if ny.sum() == 0:
        return fid.reshape(h, w), overlap.reshape(h, w)
    # one entry per (face, sample row): along a row the edge function is C - K x
    rt = np.repeat(np.arange(m), ny)
    ry = y0[rt] + (np.arange(len(rt)) - np.repeat(np.cumsum(ny) - ny, ny))
    py = ry + 0.5
    RC = ex[rt] * (py[:, None] - A[rt, :, 1]) + ey[rt] * A[rt, :, 0]
    RK = ey[rt]
    RS = sgn[rt]
    RZ = keep_zero[rt]
    lo_x = x0[rt].astype(np.float64) - 1.0
    hi_x = x1[rt].astype(np.float64) + 1.0
    for j in range(3):  # column span from the three half-planes (one texel of slack each side)
        c, k = RS[:, j] * RC[:, j], RS[:, j] * RK[:, j]
        with np.errstate(divide="ignore", invalid="ignore"):
            xb = c / k
        hi_x = np.where(k > 0, np.minimum(hi_x, xb), hi_x)
        lo_x = np.where(k < 0, np.maximum(lo_x, xb), lo_x)
        hi_x = np.where((k == 0) & (c < 0), -np.inf, hi_x)
    cx0 = np.maximum(np.ceil(lo_x - 0.5) - 1, x0[rt])             # finite: x0 bounds it
    cx1 = np.minimum(np.floor(hi_x - 0.5) + 1, x1[rt])             # -inf for an empty row
    cn = np.clip(cx1 - cx0 + 1, 0, None).astype(np.int64)
    cx0 = cx0.astype(np.int64)
    csum = np.cumsum(cn)
    bounds = np.searchsorted(csum, np.arange(chunk, csum[-1] + chunk, chunk), side="left") + 1
    for s0, e0 in zip(np.r_[0, bounds[:-1]], np.minimum(bounds, len(cn))):
        c = cn[s0:e0]
        tot = int(c.sum())
        if tot == 0:
            continue
        r = np.repeat(np.arange(s0, e0), c)
        ix = cx0[r] + (np.arange(tot) - np.repeat(np.cumsum(c) - c, c))
        px = ix + 0.5
        inside = np.ones(tot, bool)
        for j in range(3):
            e = (RC[r, j] - RK[r, j] * px) * RS[r, j]
            inside &= (e > 0) | ((e == 0) & RZ[r, j])
        r = r[inside]
        t = rt[r].astype(np.int32)
        lin = ry[r] * w + ix[inside]
        overlap[lin[fid[lin] >= 0]] = True        # covered by an earlier chunk
        fid[lin] = t                              # duplicates: the later face wins
        overlap[lin[fid[lin] != t]] = True        # covered twice within this chunk
    return fid.reshape(h, w), overlap.reshape(h, w)


_GL_PROGRAMS: dict = {}  # one linked program per GL context


def _raster_gl(corner_uv: np.ndarray, h: int, w: int):
    """moderngl: R32I face id (later primitive wins) + R32F fragment count (additive blend)."""
    try:
        import moderngl
    except ImportError as e:
        raise DependencyError(f"--rasterizer gl needs moderngl (pip install moderngl): {e}") from None
    from cdrf_bake.core.files import shader_source
    from cdrf_bake.core.gl import gl_context

    ctx = gl_context()
    prog = _GL_PROGRAMS.get(id(ctx))
    if prog is None:
        prog = _GL_PROGRAMS[id(ctx)] = ctx.program(vertex_shader=shader_source("raster.vert"),
                                                   fragment_shader=shader_source("raster.frag"))
    data = np.ascontiguousarray(corner_uv.reshape(-1, 2), np.float32)  # unindexed: primitive i = face i
    vbo = ctx.buffer(data.tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "2f", "in_uv")])
    tid = ctx.texture((w, h), 1, dtype="i4")
    tcount = ctx.texture((w, h), 1, dtype="f4")
    strip = max(1, GL_STRIP_TEXELS // w)  # rows written and read per call: mesa keeps a staging buffer that size
    strips = [(y, min(strip, h - y)) for y in range(0, h, strip)]
    for y, rows in strips:  # glClear of an integer target is undefined: write the initial values
        tid.write(np.full(rows * w, -1, np.int32).tobytes(), viewport=(0, y, w, rows))
        tcount.write(np.zeros(rows * w, np.float32).tobytes(), viewport=(0, y, w, rows))
    fbo = ctx.framebuffer(color_attachments=[tid, tcount])
    fid = np.empty((h, w), np.int32)
    overlap = np.empty((h, w), bool)
    try:
        fbo.use()
        ctx.viewport = (0, 0, w, h)
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.enable(moderngl.BLEND)  # ignored by the integer attachment, counts on the float one
        ctx.blend_func = moderngl.ONE, moderngl.ONE
        vao.render(moderngl.TRIANGLES)
        for y, rows in strips:
            view = (0, y, w, rows)
            fid[y:y + rows] = np.frombuffer(fbo.read(view, components=1, dtype="i4", attachment=0),
                                            np.int32).reshape(rows, w)
            hits = np.frombuffer(fbo.read(view, components=1, dtype="f4", attachment=1), np.float32)
            overlap[y:y + rows] = hits.reshape(rows, w) > 1.5
    finally:
        ctx.disable(moderngl.BLEND)  # the context is shared with the preview: restore its state
        ctx.blend_func = moderngl.DEFAULT_BLENDING
        for o in (vao, vbo, fbo, tid, tcount):
            o.release()
        _unbind(ctx)
    return fid, overlap


def _unbind(ctx) -> None:
    """Make llvmpipe drop its references to the released attachments: its draw state keeps the last
    framebuffer's surfaces (their memory, 2 x 4 B a sample) until another framebuffer is drawn to."""
    tex = ctx.texture((1, 1), 1, dtype="f1")
    fbo = ctx.framebuffer(color_attachments=[tex])
    fbo.use()
    fbo.clear()
    fbo.release()
    tex.release()


# --- samples and texels ----------------------------------------------------

def centres(lin: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """UV (bottom-left origin) of the centres of flat sample indices on an (h, w) grid."""
    i, j = np.divmod(lin, w)
    return (j + 0.5) / w, 1.0 - (i + 0.5) / h


BAND_SAMPLES = 1 << 22  # samples per band of texel rows (SampleGrid): ~100 MB of temporaries


class Groups(NamedTuple):
    """How the covered samples of an (h n, w n) grid average into the texels of an (h, w) image."""

    n: int                     # supersample: samples (iN + a, jN + b) belong to texel (i, j)
    count: np.ndarray | None   # (h w,) samples per texel; None for n = 1
    covered: np.ndarray        # (h, w) bool, texels with a covered sample
    rep: np.ndarray            # (h, w) int64 face of each covered texel (-1 elsewhere)


class SampleGrid:
    """The covered samples of an (h n, w n) grid of sample centres, stored as the grid of their faces
    (face + 1, 0 where uncovered) in the smallest unsigned dtype that holds them: 2 B a sample below
    65 535 faces, against 8 B for a sample index and a face each.  The covered samples, numbered in
    row-major order (``lin``, flat indices on the grid, ascending), are handed out in bands of texel
    rows (:meth:`bands`, ~``per`` samples each, default BAND_SAMPLES); a texel's samples all fall in one band, so per-texel
    work done band by band equals the whole-grid one, whatever the band size.

    fid: (h n, w n) int face per sample centre or -1 (:func:`rasterize`); h, w: texels; n: supersample.
    """

    def __init__(self, fid: np.ndarray, h: int, w: int, n: int, per: int | None = None):
        assert fid.shape == (h * n, w * n)
        per = BAND_SAMPLES if per is None else per
        self.h, self.w, self.n = h, w, n
        top = int(fid.max(initial=-1)) + 1
        self.cells = np.empty(fid.shape, np.uint16 if top < 1 << 16 else np.uint32)
        step = max(1, (1 << 22) // (w * n))
        for y in range(0, h * n, step):  # face + 1 in blocks of rows: no whole-grid temporary
            np.add(fid[y:y + step], 1, out=self.cells[y:y + step], casting="unsafe")
        rows = max(1, per // (w * n * n))
        self.edges = np.r_[np.arange(0, h, rows), h].astype(np.int64)
        counts = [np.count_nonzero(self.cells[r0 * n:r1 * n]) for r0, r1 in zip(self.edges[:-1], self.edges[1:])]
        self.cuts = np.r_[0, np.cumsum(counts, dtype=np.int64)].astype(np.int64)

    @property
    def samples(self) -> int:
        """Covered samples."""
        return int(self.cuts[-1])

    def bands(self):
        """(r0, r1, a, b): texel rows [r0, r1) whose covered samples are numbers [a, b)."""
        for r0, r1, a, b in zip(self.edges[:-1], self.edges[1:], self.cuts[:-1], self.cuts[1:]):
            yield int(r0), int(r1), int(a), int(b)

    def band(self, r0: int, r1: int) -> tuple[np.ndarray, np.ndarray]:
        """(lin (k,) int64 flat sample indices on the grid, faces (k,) int64) of texel rows [r0, r1)."""
        cells = self.cells[r0 * self.n:r1 * self.n].ravel()
        at = np.flatnonzero(cells)
        faces = cells[at].astype(np.int64) - 1
        at += r0 * self.n * self.w * self.n
        return at, faces


def texel_of(lin: np.ndarray, w: int, n: int) -> np.ndarray:
    """(k,) int64 texel of an (h, w) image holding each flat sample index of the (h n, w n) grid."""
    fi, fj = np.divmod(lin.astype(np.int64), w * n)
    return (fi // n) * w + fj // n


def groups(grid: SampleGrid) -> Groups:
    """How the covered samples of ``grid`` group into texels, band by band (:meth:`SampleGrid.bands`).

    The face of a texel (for its ring neighbours) is that of its covered sample nearest the
    texel centre, first in row-major order among equals.
    """
    h, w, n = grid.h, grid.w, grid.n
    rep = np.full(h * w, -1, np.int64)
    cnt = None if n == 1 else np.zeros(h * w, np.int64)
    for r0, r1, a, b in grid.bands():
        if a == b:  # no covered sample in these rows
            continue
        lin, faces = grid.band(r0, r1)
        if n == 1:
            rep[lin] = faces
            continue
        fi, fj = np.divmod(lin, w * n)
        texel = (fi // n) * w + fj // n
        cnt[r0 * w:r1 * w] = np.bincount(texel - r0 * w, minlength=(r1 - r0) * w)
        # representative face: rank samples by distance to the texel centre, keep the best per texel
        fa, fb = fi % n, fj % n
        del fi, fj, lin
        d = (2 * fa + 1 - n) ** 2 + (2 * fb + 1 - n) ** 2
        rank = d * (n * n) + fa * n + fb                  # unique per sample within a texel
        del d, fa, fb
        order = np.lexsort((rank, texel))
        del rank
        ts = texel[order]
        first = order[np.r_[True, ts[1:] != ts[:-1]]]
        del ts, order
        rep[texel[first]] = faces[first]
    covered = (rep >= 0) if n == 1 else (cnt > 0)
    return Groups(n, cnt, covered.reshape(h, w), rep.reshape(h, w))


def average_into(image: np.ndarray, vals: np.ndarray, lin: np.ndarray, r0: int, r1: int, g: Groups) -> None:
    """Write into ``image`` (h w, S) float32 texel rows [r0, r1): each covered texel the mean of its
    samples' ``vals`` (k, S) (the samples ``lin`` of that band, :func:`bands`); the rest is left as is."""
    h, w = g.covered.shape
    if g.count is None:
        image[lin] = vals
        return
    texel = texel_of(lin, w, g.n) - r0 * w
    count = g.count[r0 * w:r1 * w]
    cov = count > 0
    rows = image[r0 * w:r1 * w]
    for c in range(vals.shape[1]):
        total = np.bincount(texel, vals[:, c], minlength=(r1 - r0) * w)
        rows[cov, c] = total[cov] / count[cov]


def blocks_any(mask: np.ndarray, n: int) -> np.ndarray:
    """(h n, w n) bool -> (h, w): any sample of each texel set."""
    if n == 1:
        return mask
    hn, wn = mask.shape
    return mask.reshape(hn // n, n, wn // n, n).any(axis=(1, 3))


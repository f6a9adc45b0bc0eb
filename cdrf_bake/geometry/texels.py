"""The bake's texel lookups, computed once per atlas and reused by every texture baked on it.

:class:`Texels` holds what :func:`cdrf_bake.geometry.bake.bake` works out before it looks at any
value (phases 1-5 of its recipe, without the values): which low-poly face covers each sample
centre, the source face and barycentrics each sample's cage ray (or closest point) finds, how the
samples average into texels, the extrapolated ring texels and their hits, and which known texel
each padded texel copies.  The curvature channels, the thickness map and the normal map of one
asset are different values interpolated over the same hits, so :meth:`Texels.bake` of each costs
one gather per sample (plus the normal map's per-sample tangent frame), on two threads.  The
per-sample loops (the rays' starts, the interpolation, the padding copy) are compiled
(:mod:`cdrf_bake.geometry.texel_kernels`), bit for bit the numpy they replace.

What a Texels fits (:meth:`Texels.fits`): the same low-poly corners (positions, UVs, the normals the
rays are cast along), the same source triangles (an indexed mesh and its triangle soup are the
same: cdrf_bake.geometry.transfer.corner_source), the same options and cage.  The values it bakes
belong to any mesh with those triangles (:meth:`Texels.bake`'s ``faces``).

Memory: per grid sample the low-poly face + 1 (uint16 below 65 535 faces:
cdrf_bake.geometry.raster.SampleGrid), per covered sample the source face (int32) and two float32
barycentrics (14 B: 32 MB for the dragon's 2.3M samples at 2048²), per ring texel an int32 texel,
low and source face and two barycentrics, per padded texel two int32.  Barycentrics are kept as
embree returns them (float32: exact for ray hits; the closest points of the few rays that miss are
rounded to float32, ~1e-7 relative).  No per-sample index or float64 array is ever whole: the
covered samples' indices and faces come from the grid band by band of texel rows (~4M samples a
band), the rays are cast band by band (their misses answered together at the end), and the grouping
into texels and :meth:`Texels.bake`'s interpolation and averaging run band by band (a texel's
samples never straddle two bands, so the sums are the whole grid's).
The Source (and so its embree scene, cdrf_bake.geometry.transfer.shared_scene) lives as long as the
Texels; drop the Texels when the last texture on the atlas is baked.
"""

from __future__ import annotations

import hashlib
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.mesh import Mesh
from cdrf_bake.core.threads import threads
from cdrf_bake.geometry.padding import pad, pad_map, ring
from cdrf_bake.geometry.raster import SampleGrid, average_into, blocks_any, centres, groups, rasterize
from cdrf_bake.geometry.transfer import LowTables, Source, cast, check_cage, check_mesh, hits, settle

_CHUNK = 1 << 14   # samples per interpolation chunk (two threads write disjoint rows)
_THREADS = 2


class Texels:
    """The texel lookups of one bake (module docstring).  Build: rasterize, transfer, ring, pad map.

    low: the mesh the textures are for, with corner_uv; source: the full-resolution mesh, metres;
    opts: a cdrf_bake.geometry.bake.BakeOptions (validated here); cage: metres, None for the default
    (CAGE_FACTOR x the low poly's distance); ray_normals: optional (m, 3, 3) corner normals the rays
    are cast along (default the low poly's area-weighted vertex normals); progress: callable(label)
    after "rasterize", "transfer" and "ring".
    """

    def __init__(self, low: Mesh, source: Mesh, opts, cage: float | None = None, ray_normals=None,
                 progress=None):
        opts = opts.validate()
        check_low(low)
        check_mesh(source, "source")
        if cage is not None:
            cage = check_cage(cage)
        step = progress or (lambda label: None)
        self.opts, self.cage_arg = opts, cage
        self.key = _low_key(low, ray_normals, cage)
        corner_uv = np.asarray(low.corner_uv, np.float64)
        n, h, w = opts.supersample, opts.size, opts.size
        self.shape = (h, w)

        t0 = time.perf_counter()
        fid, overlap, self.rasterizer = rasterize(corner_uv, h * n, w * n, opts.rasterizer)
        self.overlap_texels = int(blocks_any(overlap, n).sum())
        del overlap
        self.grid = SampleGrid(fid, h, w, n)  # 2 B a sample (below 65 535 faces) instead of 8 for lin and face
        del fid
        self.raster_seconds = time.perf_counter() - t0
        step("rasterize")

        t1 = time.perf_counter()
        self.src = Source(source, np.zeros((0, 1)))  # its triangles only: values come with each bake
        self.source_key = self.src.digest()
        self.n_source_faces = len(source.faces)
        lowt = LowTables(low, corner_uv, self.src.origin, ray_normals)
        self.cage_m = 0.0 if opts.transfer != "ray" else (cage if cage is not None else self.src.default_cage(low))
        k = self.grid.samples
        self.face, self.bary = np.full(k, -1, np.int32), np.zeros((k, 2), np.float32)
        missed: list = []
        for r0, r1, a, b in self.grid.bands():  # band by band: no per-sample index array is ever whole
            lin, faces = self.grid.band(r0, r1)
            cast(lowt, self.src, faces, lin, (h * n, w * n), opts.transfer, self.cage_m, self.face[a:b],
                 self.bary[a:b], a, missed)
            del lin, faces
        self.ray_hits, self.misses = settle(self.src, self.face, self.bary, missed, opts.transfer)
        del missed
        self.groups = groups(self.grid)
        step("transfer")

        covered = self.groups.covered
        known = covered.copy()
        self.ring_lin = self.ring_face = np.zeros(0, np.int32)
        self.ring_src, self.ring_bary = np.zeros(0, np.int32), np.zeros((0, 2), np.float32)
        self.ring_misses = 0
        if opts.ring and opts.padding != 0 and covered.any():
            rlin, rface = ring(covered, self.groups.rep)
            rsrc, rbary, rhits, self.ring_misses = hits(lowt, self.src, rface, rlin, (h, w), opts.transfer,
                                                        self.cage_m, fallback=False)
            found = rsrc >= 0  # a ring ray that misses leaves its texel to the padding copy
            self.ring_lin, self.ring_face = rlin[found].astype(np.int32), rface[found].astype(np.int32)
            self.ring_src, self.ring_bary = rsrc[found], rbary[found]
            known.ravel()[self.ring_lin] = True
            self.ray_hits += rhits
        step("ring")
        self.transfer_seconds = time.perf_counter() - t1

        t2 = time.perf_counter()
        self.pad_dst, self.pad_src = pad_map(known, covered, opts.padding)
        self.pad_seconds = time.perf_counter() - t2
        self.built = False  # the first bake reports the build's time

    def fits(self, low: Mesh, source: Mesh, opts, cage: float | None = None, ray_normals=None) -> bool:
        """The lookups are those a bake of ``low`` on ``source`` with these options would compute."""
        if opts != self.opts or cage != self.cage_arg or len(source.faces) != self.n_source_faces:
            return False
        if low.corner_uv is None or self.key != _low_key(low, ray_normals, cage):
            return False
        return self.source_key == Source(source, np.zeros((0, 1))).digest()

    @property
    def samples(self) -> int:
        return self.grid.samples

    @property
    def covered(self) -> np.ndarray:
        """(H, W) bool, texels covered by a chart (before ring and padding)."""
        return self.groups.covered

    def bake(self, faces: np.ndarray, values: np.ndarray, per_sample=None, progress=None):
        """(image (H, W, S) float32, stats dict) of per-vertex ``values`` (n, S) float64 of a mesh whose
        ``faces`` (m, 3) are the source's triangles (the source's own, or its soup's), interpolated at
        every hit and resolved, ringed and padded as the bake does.  per_sample: as
        :func:`cdrf_bake.geometry.bake.bake`'s, applied per chunk of samples."""
        t0 = time.perf_counter()
        faces = np.asarray(faces, np.int64)
        if len(faces) != self.n_source_faces:
            raise InputError(f"bake: the values' mesh has {len(faces)} faces, the lookups' source "
                             f"{self.n_source_faces}")
        h, w = self.shape
        n = self.opts.supersample
        image = np.zeros((h * w, values.shape[1]), np.float32)
        with ThreadPoolExecutor(threads(_THREADS)) as ex:
            for r0, r1, a, b in self.grid.bands():  # samples reduced to texels band by band
                lin, low_face = self.grid.band(r0, r1)
                vals = self._values(ex, faces, values, self.face[a:b], self.bary[a:b], low_face, lin,
                                    h * n, w * n, per_sample)
                average_into(image, vals, lin, r0, r1, self.groups)
                del vals, lin, low_face
            if len(self.ring_lin):
                image[self.ring_lin] = self._values(ex, faces, values, self.ring_src, self.ring_bary, self.ring_face,
                                                    self.ring_lin, h, w, per_sample)
        image = image.reshape(h, w, -1)
        image, padded = pad(image, self.pad_dst, self.pad_src)
        (progress or (lambda label: None))("pad")
        seconds = time.perf_counter() - t0
        first, self.built = not self.built, True
        build = (self.raster_seconds, self.transfer_seconds, self.pad_seconds) if first else (0.0, 0.0, 0.0)
        return image, {"raster_seconds": build[0], "transfer_seconds": build[1] + seconds,
                       "pad_seconds": build[2], "padded_texels": padded, "reused": not first}

    def _values(self, ex, faces, values, src_face, bary, low_face, lin, gh, gw, per_sample) -> np.ndarray:
        """(k, S) float64 values at the hits (src_face, bary) of the samples lin on a (gh, gw) grid."""
        k = len(src_face)
        out = np.empty((k, values.shape[1]))

        from cdrf_bake.geometry.texel_kernels import interpolate_into

        def run(s: slice) -> None:  # chunks write disjoint rows: the result does not depend on the threads
            interpolate_into(values, faces, src_face[s], bary[s], out[s])  # interpolate(), compiled
            if per_sample is not None:
                u, v = centres(lin[s].astype(np.int64), gh, gw)
                out[s] = per_sample(low_face[s].astype(np.int64), u, v, out[s])

        slices = [slice(a, min(a + _CHUNK, k)) for a in range(0, k, _CHUNK)]
        if len(slices) <= 1:
            for s in slices:
                run(s)
        else:
            list(ex.map(run, slices))
        return out


def interpolate(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(k, S) values (n, S) at barycentrics (1 - b1 - b2, b1, b2) of ``faces[face]``; bary (k, 2) float32."""
    f = np.take(faces, face, axis=0)
    b1 = bary[:, 0:1].astype(np.float64)
    b2 = bary[:, 1:2].astype(np.float64)
    out = np.take(values, f[:, 0], axis=0) * (1.0 - b1 - b2)
    out += np.take(values, f[:, 1], axis=0) * b1
    out += np.take(values, f[:, 2], axis=0) * b2
    return out


def check_low(low: Mesh) -> None:
    """InputError unless ``low`` has faces, finite vertices and finite (faces, 3, 2) corner UVs."""
    check_mesh(low, "low-poly")
    if low.corner_uv is None:
        raise InputError("bake: the low-poly mesh has no UVs: unwrap it first (--uv xatlas)")
    uv = np.asarray(low.corner_uv)
    if uv.shape != (len(low.faces), 3, 2):
        raise InputError(f"bake: corner_uv must be (faces, 3, 2) = ({len(low.faces)}, 3, 2) (got {uv.shape})")
    if not np.isfinite(uv).all():
        raise InputError("bake: the low-poly mesh has NaN or infinite UVs")


def _low_key(low: Mesh, ray_normals, cage) -> bytes:
    """Digest of what the lookups read of the low poly: its corner positions and UVs and the normals the
    rays are cast along -- given, or by default the area-weighted vertex normals, which depend on the
    whole mesh (its vertices and faces, as also the default cage does)."""
    h = hashlib.blake2b(digest_size=20)
    v = np.asarray(low.vertices, np.float64)
    f = np.asarray(low.faces, np.int64)
    rays = (np.asarray(ray_normals, np.float64),) if ray_normals is not None else (v, f)
    for a in (v[f], np.asarray(low.corner_uv, np.float64)) + rays + ((v,) if cage is None else ()):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(b"given" if ray_normals is not None else b"vertex normals")
    return h.digest()

"""Curvature texture files: OpenEXR (float data) and 16-bit RGBA PNG (for glTF, which embeds PNG).

Input is the bake's output (``cdrf_bake.geometry.bake.BakeResult``): ``image`` (H, W, S) mean curvature
in 1/m per scale (positive convex), ``coverage`` (H, W) bool.

Orientation (both files, stated in each file's metadata as ``cdrf:v_origin``): row 0 of the array
is the first scanline of the file and the *top* of the UV square: v = 1 with our bottom-left UVs,
glTF v = 0.  So sampling at glTF's TEXCOORD (u, v_gltf) reads the right texel with no flip, and so
does sampling at USD ``st`` with UsdUVTexture (whose st = (0, 0) is the image's bottom-left corner).  In three.js:
GLTFLoader and TextureLoader-with-``flipY = false`` read the PNG in this order (use the glTF UVs as
they are); three's EXRLoader returns the rows bottom-up (its row 0 is the file's last scanline) with
``flipY = false``, so an EXR is sampled at (u, 1 - v_gltf) (= our bottom-left v), or uploaded with
``flipY = true``.  See docs/asset-schema.md.

EXR layout (ZIP, half floats by default), always R, G, B and A, so that every common loader takes
it (three.js's EXRLoader refuses R,A and R,G,A):

* ``R``, ``G``, ``B`` = scales 0, 1, 2; with fewer than three scales the unused colour channels
  are written as 0 and said to be so in ``cdrf:channels`` (e.g. ``R=H@0m G=0 B=0 A=coverage``);
* ``A`` = coverage, 1 inside a chart, 0 in the padding;
* scales 3 and up as further layers ``scale3.Y``, ``scale4.Y``, ...;
* header: ``cdrf:channels`` (what each channel holds, e.g. ``R=H@0m G=H@0.002m B=0 A=coverage``),
  ``cdrf:scales_m``, ``cdrf:units`` = ``1/m``, ``cdrf:sign`` = ``positive convex``,
  ``cdrf:quantity``, ``cdrf:v_origin``, ``cdrf:three_js``, plus the caller's attributes.

Half floats hold |x| ≤ 65504; a curvature beyond that (radius < 15 µm, noise at the finest
scale of a scan) would become inf, so the file is then written with 32-bit floats instead and
the writer returns a warning saying so: lossless and never inf.

PNG layout: 16-bit RGBA, R, G, B = scales 0, 1, 2 (unused channels 0), A = coverage (65535/0).
Each used channel c is quantised over the range of its covered texels:
``curvature = offset_c + scale_c * png / 65535`` (error ≤ scale_c / 131070 inside that range;
padding and ring texels outside it are clamped to it).  The PNG holds linear data, and says so:
a ``gAMA`` chunk of 1.0 (100000: the samples are linear, no transfer curve) and
``tEXt`` ``cdrf:color_space`` = ``linear data``, with ``cdrf:decode``, ``cdrf:units``,
``cdrf:v_origin`` and ``cdrf:three_js``.  The encoder is numpy + zlib (Pillow and imageio cannot
write 16-bit RGBA): PNG "Up" filter, zlib level PNG_LEVEL (4), one IDAT chunk holding one zlib stream
deflated in 1 MiB pieces on every core (:func:`deflate_blocks`); the same input gives the same bytes
whatever the number of cores.
"""

from __future__ import annotations

import functools
import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from cdrf_bake.core.errors import InputError, warning
from cdrf_bake.core.files import write_bytes
from cdrf_bake.core.threads import cpus, threads
from cdrf_bake.io.exr import PRECISIONS, write_exr

HALF_MAX = 65504.0
PNG_LEVEL = 4        # zlib level: bench/bench_export.py measures 1..9 (docs/benchmarks.md, "Export")
PNG_BLOCK = 1 << 20  # bytes of filtered scanlines per deflate block, compressed in parallel
_WINDOW = 1 << 15    # deflate's window: each block is primed with the 32 KiB before it
_RGB = "RGB"
GAMMA_LINEAR = 100000  # PNG gAMA: gamma times 100000; 1.0 = the samples are linear
V_ORIGIN = ("row 0 (the first scanline) is the top of the UV square: texel row i has its centre at "
            "v = 1 - (i + 0.5)/H with bottom-left UVs (glTF v = (i + 0.5)/H); sample at glTF TEXCOORD "
            "(u, v) as is, or at USD st with UsdUVTexture")
THREE_EXR = ("three.js EXRLoader returns the rows bottom-up with flipY = false: sample at "
             "(u, 1 - v) of the glTF TEXCOORD, or upload with flipY = true")
THREE_PNG = ("three.js: flipY = false (what GLTFLoader sets for glTF textures; set it on a "
             "TextureLoader texture), sample at the glTF TEXCOORD as is")


def _check(image, coverage) -> tuple[np.ndarray, np.ndarray]:
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    cov = np.asarray(coverage, bool)
    if img.ndim != 3 or img.shape[2] < 1 or cov.shape != img.shape[:2]:
        raise InputError(f"curvature texture: image must be (H, W, S) and coverage (H, W) "
                         f"(got {np.shape(image)} and {np.shape(coverage)})")
    if not np.isfinite(img).all():
        raise InputError("curvature texture: the image holds NaN or infinite values")
    # float32 stays float32 (no 100 MB copy): every value is exact in float64, where the arithmetic on it happens
    return (img if img.dtype in (np.float32, np.float64) else img.astype(np.float64)), cov


def _scale_label(s: float) -> str:
    return f"H@{float(s):.6g}m"


def exr_channels(image: np.ndarray, coverage: np.ndarray, scales_m) -> tuple[dict, str]:
    """EXR channels {name: (H, W)} for a curvature image, and the cdrf:channels description."""
    img, cov = _check(image, coverage)
    s = img.shape[2]
    scales = [float(x) for x in scales_m]
    if len(scales) != s:
        raise InputError(f"curvature texture: {s} image channels but {len(scales)} scales")
    chans, words = {}, []
    for c in range(3):  # always R, G, B: unused ones 0, so every loader takes the file
        chans[_RGB[c]] = img[..., c] if c < s else np.zeros(img.shape[:2], np.float32)
        words.append(f"{_RGB[c]}={_scale_label(scales[c])}" if c < s else f"{_RGB[c]}=0")
    chans["A"] = cov.astype(np.float32)
    words.append("A=coverage")
    for c in range(3, s):
        chans[f"scale{c}.Y"] = img[..., c]
        words.append(f"scale{c}.Y={_scale_label(scales[c])}")
    return chans, " ".join(words)


def write_curvature_exr(path: str | os.PathLike, image: np.ndarray, coverage: np.ndarray, scales_m,
                        precision: str = "half", attributes: dict | None = None) -> list[str]:
    """Write the curvature EXR (layout in the module docstring), atomically.

    scales_m: (S,) metres, one per image channel.  precision "half" or "float"; "half" becomes
    "float" when a value exceeds the half range (returned warning).  attributes: further header
    attributes (str, float or float sequences), added after ours.  Returns warnings.
    """
    if precision not in PRECISIONS:
        raise InputError(f"--precision must be half or float (got {precision!r})")
    chans, desc = exr_channels(image, coverage, scales_m)
    warnings = []
    peak = max(float(np.abs(a).max()) if a.size else 0.0 for a in chans.values())
    if precision == "half" and peak > HALF_MAX:
        precision = "float"
        warnings.append(warning("W150", f"curvature EXR: |curvature| reaches {peak:.4g} 1/m, beyond the half-float "
                        f"range ({HALF_MAX:g}): written as 32-bit float"))
    attrs = {
        "cdrf:channels": desc,
        "cdrf:quantity": "mean curvature H = (k1 + k2)/2",
        "cdrf:scales_m": [float(x) for x in scales_m],
        "cdrf:units": "1/m",
        "cdrf:sign": "positive convex",
        "cdrf:v_origin": V_ORIGIN,
        "cdrf:three_js": THREE_EXR,
    }
    attrs.update(attributes or {})
    write_exr(path, chans, attrs, precision)
    return warnings


# --- PNG ---------------------------------------------------------------------

def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


_PNG_COLOUR_TYPE = {1: 0, 3: 2, 4: 6}  # channels -> PNG colour type: 16-bit greyscale, RGB, RGBA


def encode_png16(rgba: np.ndarray, text: dict[str, str] | None = None, workers: int | None = None) -> bytes:
    """(H, W, 4) uint16 -> PNG bytes (16-bit RGBA, "Up" filter, zlib level PNG_LEVEL); (H, W, 3) -> 16-bit
    RGB; (H, W, 1) -> 16-bit greyscale (a reader's R, G and B are the grey value).

    The samples are data: a gAMA chunk of 1.0 (GAMMA_LINEAR) says they are linear, and
    ``text`` (key -> latin-1 value) becomes tEXt chunks, in order, after it.  The IDAT is one zlib
    stream deflated in PNG_BLOCK pieces on ``workers`` threads (default: every core; see
    :func:`deflate_blocks`): the bytes do not depend on ``workers``.
    """
    a = np.ascontiguousarray(rgba, np.uint16)
    h, w, c = a.shape
    if c not in _PNG_COLOUR_TYPE or h < 1 or w < 1:
        raise InputError(f"PNG: expected an (H, W, 4), (H, W, 3) or (H, W, 1) image (got {a.shape})")
    body = up_filtered(a)
    out = [b"\x89PNG\r\n\x1a\n", _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, _PNG_COLOUR_TYPE[c], 0, 0, 0)),
           _chunk(b"gAMA", struct.pack(">I", GAMMA_LINEAR))]  # before IDAT, as the PNG spec requires
    for key, value in (text or {}).items():
        out.append(_chunk(b"tEXt", key.encode("latin-1") + b"\0" + value.encode("latin-1")))
    out += [_chunk(b"IDAT", deflate_blocks(body.reshape(-1), PNG_LEVEL, workers=workers)), _chunk(b"IEND", b"")]
    return b"".join(out)


def deflate_blocks(data, level: int = PNG_LEVEL, block: int = PNG_BLOCK, workers: int | None = None) -> bytes:
    """One zlib stream (RFC 1950) of ``data`` (bytes-like), deflated in ``block``-byte pieces at once.

    pigz's scheme: each piece is a raw deflate stream primed with the 32 KiB of input before it
    (so matches reach back across the cut as in one stream) and ended by a sync flush (an empty
    stored block, byte-aligned), the last one by the final block; the zlib header and the Adler-32
    of the whole input frame them.  Any inflater reads it as one stream.  The pieces depend on
    ``block`` only, so the bytes are the same for any ``workers`` (threads; zlib releases the GIL;
    default ``cdrf_bake.core.threads.threads(cpus())``).  The cuts cost 0.01-0.03 % of the size at 1 MiB pieces (the dragon's maps, against
    one zlib.compress stream).
    """
    view = memoryview(data).cast("B")
    starts = range(0, max(len(view), 1), block)

    def piece(k: int) -> bytes:
        s = starts[k]
        prime = {"zdict": bytes(view[max(s - _WINDOW, 0):s])} if s else {}
        z = zlib.compressobj(level, zlib.DEFLATED, -15, 8, zlib.Z_DEFAULT_STRATEGY, **prime)
        last = k == len(starts) - 1
        return z.compress(view[s:s + block]) + z.flush(zlib.Z_FINISH if last else zlib.Z_SYNC_FLUSH)

    n = min(len(starts), workers or threads(cpus()))
    if n > 1:
        with ThreadPoolExecutor(n) as pool:
            parts = list(pool.map(piece, range(len(starts))))
    else:
        parts = [piece(k) for k in range(len(starts))]
    return _zlib_header(level) + b"".join(parts) + struct.pack(">I", zlib.adler32(view))


def _zlib_header(level: int) -> bytes:
    """The 2-byte zlib header zlib itself writes for ``level`` (32 KiB window, its FLEVEL bits)."""
    flevel = 0 if level < 2 else 1 if level < 6 else 2 if level == 6 or level == -1 else 3
    cmf, flg = 0x78, flevel << 6
    return bytes((cmf, flg + 31 - (cmf * 256 + flg) % 31))


def encode_curvature_png(image: np.ndarray,
                         coverage: np.ndarray) -> tuple[bytes, tuple[tuple[float, float], ...]]:
    """16-bit RGBA PNG bytes of a curvature image and its decode pairs (module docstring).

    Returns (png bytes, ((scale, offset), ...)) with one pair per used channel (min(S, 3)):
    curvature = offset + scale * png / 65535.
    """
    img, cov = _check(image, coverage)
    h, w, s = img.shape
    rgba = np.zeros((h, w, 4), np.uint16)
    decode, any_covered = [], bool(cov.any())
    for c in range(min(s, 3)):
        x = img[..., c]
        covered = x[cov] if any_covered else None  # gathered once for both ends
        lo, hi = (float(covered.min()), float(covered.max())) if any_covered else (0.0, 0.0)
        scale = hi - lo
        if scale > 0:
            rgba[..., c] = unit_to_16(x, lo, scale)
        decode.append((scale, lo))
    rgba[..., 3] = cov
    rgba[..., 3] *= 65535
    rule = "; ".join(f"{_RGB[c]}: H = {o!r} + {k!r} * value/65535" for c, (k, o) in enumerate(decode))
    text = {"cdrf:color_space": "linear data", "cdrf:decode": rule + "; A: coverage", "cdrf:units": "1/m",
            "cdrf:v_origin": V_ORIGIN, "cdrf:three_js": THREE_PNG}
    return encode_png16(rgba, text), tuple(decode)


def write_curvature_png(path: str | os.PathLike, image: np.ndarray,
                        coverage: np.ndarray) -> tuple[tuple[float, float], ...]:
    """Write the 16-bit curvature PNG atomically; returns its decode pairs (scale, offset)."""
    data, decode = encode_curvature_png(image, coverage)
    write_bytes(path, data)
    return decode


# --- thickness (cdrf_bake.geometry.thickness) ----------------------------------

THICKNESS_QUANTITY = "local thickness: distance to the opposite surface, metres"


def write_thickness_exr(path: str | os.PathLike, image: np.ndarray, coverage: np.ndarray, mode: str,
                        precision: str = "half") -> None:
    """Write the thickness EXR atomically: R, G, B = thickness in metres (the same value: every loader
    takes RGBA, and glTF reads thickness from G), A = coverage; ``cdrf:thickness_mode`` = ``mode``."""
    if precision not in PRECISIONS:
        raise InputError(f"--precision must be half or float (got {precision!r})")
    img, cov = _check(image, coverage)
    t = img[..., 0]
    chans = {"R": t, "G": t, "B": t, "A": cov.astype(np.float32)}
    attrs = {"cdrf:channels": "R=G=B=thickness A=coverage", "cdrf:quantity": THICKNESS_QUANTITY,
             "cdrf:units": "m", "cdrf:thickness_mode": mode, "cdrf:v_origin": V_ORIGIN, "cdrf:three_js": THREE_EXR}
    write_exr(path, chans, attrs, precision)


def encode_thickness_png(image: np.ndarray, coverage: np.ndarray) -> tuple[bytes, float]:
    """16-bit greyscale PNG of a thickness image (metres) and its full scale ``factor`` (metres):
    grey = round(65535 t / factor) -- a reader's R = G = B -- so that glTF's thickness, G x
    thicknessFactor with thicknessFactor = factor, is t (error <= factor / 131070).  factor = the
    largest thickness in the image (1e-6 m for an all-zero image: a glTF factor of 0 would mean
    thin-walled everywhere anyway).  Greyscale, a quarter of RGBA's samples: the glTF slot reads G only."""
    img, _ = _check(image, coverage)
    t = np.maximum(img[..., 0].astype(np.float64), 0.0)
    factor = float(max(t.max(), 1e-6))
    q = unit_to_16(t / factor)
    text = {"cdrf:color_space": "linear data", "cdrf:decode": f"thickness = {factor!r} * grey/65535 (m)",
            "cdrf:units": "m", "cdrf:v_origin": V_ORIGIN, "cdrf:three_js": THREE_PNG}
    return encode_png16(q[..., None], text), factor


def unit_to_16(x: np.ndarray, offset: float = 0.0, scale: float = 1.0, workers: int | None = None) -> np.ndarray:
    """Values (x - offset) / scale in [0, 1] (clipped) as the 16-bit samples a PNG stores:
    round(65535 (x - offset) / scale), uint16, x's shape; the arithmetic in float64 whatever x's dtype.

    Computed in ROWS-sized pieces in a float64 buffer on ``workers`` threads (numpy's ufuncs release
    the GIL; default every core): the same operations as ``np.rint(np.clip((x - offset) / scale, 0, 1)
    * 65535)`` element by element, so the same samples, without the whole-image float64 temporaries."""
    x = np.asarray(x)
    src = x.reshape(-1) if x.flags.c_contiguous else np.ascontiguousarray(x).reshape(-1)
    out = np.empty(src.shape, np.uint16)
    identity = offset == 0.0 and scale == 1.0

    def piece(s: int) -> None:
        buf = src[s:s + ROWS].astype(np.float64)
        if not identity:
            buf -= offset
            buf /= scale
        np.maximum(buf, 0.0, out=buf)  # = np.clip(buf, 0, 1) for finite values
        np.minimum(buf, 1.0, out=buf)
        buf *= 65535.0
        np.rint(buf, out=buf)
        out[s:s + ROWS] = buf
    _each(piece, range(0, len(src), ROWS), workers)
    return out.reshape(x.shape)


ROWS = 1 << 21  # elements per piece of unit_to_16 (16 MB of float64): few enough pieces that a thread
# doing Python work beside it (the export's) costs each piece's numpy steps little waiting for the GIL


def _each(fn, items, workers: int | None) -> None:
    """fn(item) for every item, on ``workers`` threads (default every core) when there are several."""
    items = list(items)
    n = min(len(items), workers or threads(cpus()))
    if n > 1:
        with ThreadPoolExecutor(n) as pool:
            list(pool.map(fn, items))
    else:
        for item in items:
            fn(item)


def up_filtered(a: np.ndarray) -> np.ndarray:
    """(H, 1 + 2 W C) uint8: the PNG scanlines of 16-bit samples ``a`` (H, W, C) uint16, each behind
    its filter byte 2 ("Up": each byte minus the byte above, mod 256; row 0 as is), big-endian samples.
    (Whole-image numpy: two passes over the bytes, faster than pieces on threads; bench_export.py.)"""
    h, w, c = a.shape
    raw = a.astype(">u2").view(np.uint8).reshape(h, w * 2 * c)
    body = np.empty((h, 1 + w * 2 * c), np.uint8)
    body[:, 0] = 2
    body[:, 1:] = raw
    body[1:, 1:] -= raw[:-1]
    return body


# --- normal map (cdrf_bake.geometry.normalmap) ----------------------------------

def stored_normal_map(image: np.ndarray, dtype=np.float64) -> np.ndarray:
    """(H, W, 3) ``dtype`` (float64 or float32): the normal map as normal.png stores it (16-bit), what a
    renderer fetches: round(65535 x) / 65535, looked up in a table of the 65536 quotients (the same
    values as dividing; float32 = the float64 quotient rounded, which equals float32 division for
    every 16-bit sample)."""
    return _unit16_table(np.dtype(dtype).name)[unit_to_16(image)]


@functools.lru_cache(maxsize=2)
def _unit16_table(dtype: str) -> np.ndarray:
    return (np.arange(65536) / 65535.0).astype(dtype)


def encode_normal_png(image: np.ndarray, path: str | os.PathLike | None = None) -> bytes:
    """16-bit RGB PNG of a tangent-space normal map (RGB = 0.5 c + 0.5 in [0, 1], linear, +Y = bitangent,
    glTF's convention).  16-bit, not 8: 0.5 is no byte, so 8 bits tilt even the unperturbed normal by
    ~0.3 degrees, which on an unsimplified mesh is the whole error (docs/design/normal-map-research.md:
    the head's geometric p99 0 -> 0.0054 at 8 bits, 0 at 16).  ``path``: also written there, atomically."""
    img = np.asarray(image)
    if img.dtype not in (np.float32, np.float64):
        img = img.astype(np.float64)
    if img.ndim != 3 or img.shape[2] != 3 or not np.isfinite(img).all():
        raise InputError(f"normal map: expected a finite (H, W, 3) image (got {img.shape})")
    q = unit_to_16(img)
    text = {"cdrf:color_space": "linear data", "cdrf:decode": "tangent-space normal = 2 * RGB/65535 - 1, "
            "in the MikkTSpace frame (T, B = w N x T, N) of the asset's TANGENT and NORMAL; +Y = B (OpenGL)",
            "cdrf:v_origin": V_ORIGIN, "cdrf:three_js": THREE_PNG}
    data = encode_png16(q, text)
    if path is not None:
        write_bytes(path, data)
    return data

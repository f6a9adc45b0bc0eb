"""Decoding the images a glTF asset embeds or refers to: 16-bit PNG exactly, everything else via Pillow.

Pillow reads 16-bit RGBA (and RGB) PNGs as 8-bit, losing the curvature PNG's precision
(cdrf_bake.io.textures writes 16-bit RGBA), so :func:`decode_png` is a small PNG decoder of its own:
non-interlaced, bit depth 8 or 16, colour types 0 (grey), 2 (RGB), 4 (grey + alpha) and 6 (RGBA),
every filter type 0-4 (None, Sub, Up, Average, Paeth; ISO/IEC 15948 section 9).  Rows filtered with
None, Sub or Up are undone with numpy; Average and Paeth depend on the decoded left neighbour, so an
image holding them is undone by a numba loop (compiled once, cached like the scatter kernels).  8-bit
PNG of other kinds, JPEG and WebP go through Pillow.

Images are ordinary images: row 0 is the first scanline, the top (glTF v = 0).  :func:`decode_image`
returns (H, W, 4) float64 RGBA in [0, 1] (value / 65535 or / 255; grey is copied to R, G, B; no alpha
reads 1).
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from cdrf_bake.core.errors import InputError

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}  # PNG colour type -> samples per pixel
_MAX_PIXELS = 1 << 28  # 16 k x 16 k: refuse a header that would need gigabytes


def decode_image(data: bytes, mime: str = "") -> np.ndarray:
    """(H, W, 4) float64 RGBA in [0, 1] of a PNG, JPEG or WebP (by signature; ``mime`` names it in errors)."""
    if data[:8] == PNG_SIGNATURE:
        header = _png_header(data)
        if header[2] in (8, 16) and header[3] in _CHANNELS and header[6] == 0:
            px = decode_png(data)
            return _rgba(px.astype(np.float64) / (65535.0 if px.dtype == np.uint16 else 255.0))
        if header[2] == 16:
            raise InputError("an interlaced 16-bit PNG is not supported (re-save it without interlacing)")
    elif not (data[:3] == b"\xff\xd8\xff" or (data[:4] == b"RIFF" and data[8:12] == b"WEBP")):
        kind = mime or repr(data[:12])
        raise InputError(f"image {kind} is not PNG, JPEG or WebP (KTX2/Basis textures are not read)")
    return _pillow(data)


def decode_png(data: bytes) -> np.ndarray:
    """(H, W, C) uint8 or uint16 samples of a non-interlaced 8- or 16-bit PNG (colour type 0, 2, 4, 6)."""
    w, h, depth, ctype, compression, filtering, interlace = _png_header(data)
    if depth not in (8, 16) or ctype not in _CHANNELS or interlace or compression or filtering:
        raise InputError(f"PNG bit depth {depth}, colour type {ctype}, interlace {interlace}: not decoded here")
    bpp = _CHANNELS[ctype] * depth // 8
    idat, off = [], 8
    while off + 8 <= len(data):
        size, kind = struct.unpack_from(">I4s", data, off)
        if kind == b"IDAT":
            idat.append(data[off + 8: off + 8 + size])
        elif kind == b"IEND":
            break
        off += 12 + size
    try:
        raw = zlib.decompressobj().decompress(b"".join(idat), h * (1 + w * bpp))
    except zlib.error as e:
        raise InputError(f"PNG image data is corrupt ({e})") from None
    if len(raw) < h * (1 + w * bpp):
        raise InputError(f"PNG image data holds {len(raw)} of its {h * (1 + w * bpp)} bytes")
    rows = np.frombuffer(raw, np.uint8, h * (1 + w * bpp)).reshape(h, 1 + w * bpp)
    filters = rows[:, 0]
    if filters.max(initial=0) > 4:
        raise InputError(f"PNG row filter {int(filters.max())} is not one of 0-4")
    body = np.ascontiguousarray(rows[:, 1:])
    out = _unfilter_numpy(body, filters, bpp) if filters.max(initial=0) <= 2 else _unfilter_numba(body, filters, bpp)
    if depth == 16:
        return np.ascontiguousarray(out).view(">u2").reshape(h, w, _CHANNELS[ctype]).astype(np.uint16)
    return out.reshape(h, w, _CHANNELS[ctype])


def _png_header(data: bytes) -> tuple[int, ...]:
    """(width, height, bit depth, colour type, compression, filter, interlace) from IHDR."""
    if len(data) < 33 or data[:8] != PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise InputError("not a PNG (bad signature or no IHDR)")
    head = struct.unpack_from(">IIBBBBB", data, 16)
    if not (0 < head[0] and 0 < head[1] and head[0] * head[1] <= _MAX_PIXELS):
        raise InputError(f"PNG size {head[0]}x{head[1]} is empty or too large")
    return head


def _unfilter_numpy(body: np.ndarray, filters: np.ndarray, bpp: int) -> np.ndarray:
    """Undo filters None (0), Sub (1) and Up (2) row by row (uint8 arithmetic wraps mod 256)."""
    out = body.copy()
    for i, f in enumerate(filters):
        if f == 1:
            out[i] = np.cumsum(out[i].reshape(-1, bpp), axis=0, dtype=np.uint8).reshape(-1)
        elif f == 2 and i:
            out[i] += out[i - 1]
    return out


_KERNEL = None


def _unfilter_numba(body: np.ndarray, filters: np.ndarray, bpp: int) -> np.ndarray:
    """Undo any of the five filters (the Average and Paeth predictors need the decoded left byte)."""
    global _KERNEL
    if _KERNEL is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(base, "cdrf-bake", "numba"))
        from numba import njit

        _KERNEL = njit(cache=True)(_unfilter_loop)
    out = body.astype(np.int32)
    _KERNEL(out, filters.astype(np.int32), bpp)
    return out.astype(np.uint8)


def _unfilter_loop(x, filters, bpp):  # pragma: no cover - compiled by numba
    h, n = x.shape
    for i in range(h):
        f = filters[i]
        for j in range(n):
            a = x[i, j - bpp] if j >= bpp else 0
            b = x[i - 1, j] if i > 0 else 0
            c = x[i - 1, j - bpp] if i > 0 and j >= bpp else 0
            if f == 1:
                p = a
            elif f == 2:
                p = b
            elif f == 3:
                p = (a + b) // 2
            elif f == 4:
                pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            else:
                p = 0
            x[i, j] = (x[i, j] + p) & 255


def _pillow(data: bytes) -> np.ndarray:
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I"):  # 16-bit grey
                return _rgba(np.asarray(im, np.float64)[..., None] / 65535.0)
            px = np.asarray(im.convert("RGBA"), np.float64) / 255.0
    except (OSError, UnidentifiedImageError, ValueError) as e:
        raise InputError(f"cannot decode the image ({type(e).__name__}: {e})") from None
    return px


def _rgba(px: np.ndarray) -> np.ndarray:
    """(H, W, C) with C in 1..4 -> (H, W, 4): grey to R, G, B; alpha 1 where there is none."""
    c = px.shape[2]
    grey = px[..., :1] if c <= 2 else None
    rgb = np.repeat(grey, 3, axis=2) if grey is not None else px[..., :3]
    alpha = px[..., -1:] if c in (2, 4) else np.ones_like(px[..., :1])
    return np.concatenate([rgb, alpha], axis=2)

"""Curvature texture files: OpenEXR (float data) and 16-bit RGBA PNG (for glTF, which embeds PNG).

Input is the bake's output (``cdrf_bake.geometry.bake.BakeResult``): ``image`` (H, W, S) mean curvature
in 1/m per scale (positive convex), ``coverage`` (H, W) bool.  Both files are ordinary images:
row 0 of the array is the first scanline, the *top* of the UV square (v = 1 with bottom-left UVs,
glTF v = 0); see ``export/asset.py``.

EXR layout (ZIP, half floats by default):

* ``R``, ``G``, ``B`` = scales 0, 1, 2, as many as there are scales: one scale writes R and A
  only, two write R, G and A (a shader reading ``.g`` of a one-scale file gets 0);
* ``A`` = coverage, 1 inside a chart, 0 in the padding;
* scales 3 and up as further layers ``scale3.Y``, ``scale4.Y``, ...;
* header: ``cdrf:channels`` (what each channel holds, e.g. ``R=H@0m G=H@0.002m A=coverage``),
  ``cdrf:scales_m``, ``cdrf:units`` = ``1/m``, ``cdrf:sign`` = ``positive convex``,
  ``cdrf:quantity``, ``cdrf:v_origin``, plus the caller's attributes.

Half floats hold |x| ≤ 65504; a curvature beyond that (radius < 15 µm, noise at the finest
scale of a scan) would become inf, so the file is then written with 32-bit floats instead and
the writer returns a warning saying so: lossless and never inf.

PNG layout: 16-bit RGBA, R, G, B = scales 0, 1, 2 (unused channels 0), A = coverage (65535/0).
Each used channel c is quantised over the range of its covered texels:
``curvature = offset_c + scale_c * png / 65535`` (error ≤ scale_c / 131070 inside that range;
padding and ring texels outside it are clamped to it).  The encoder is numpy + zlib (Pillow and
imageio cannot write 16-bit RGBA): PNG "Up" filter, zlib level 6, one IDAT chunk, a ``tEXt``
chunk with the decode rule; the same input gives the same bytes.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from cdrf_bake.core.errors import InputError, warning
from cdrf_bake.core.files import write_bytes
from cdrf_bake.io.exr import PRECISIONS, write_exr

HALF_MAX = 65504.0
PNG_LEVEL = 6
_RGB = "RGB"
V_ORIGIN = ("row 0 (the first scanline) is the top of the UV square: texel row i has its centre at "
            "v = 1 - (i + 0.5)/H with bottom-left UVs (glTF v = (i + 0.5)/H)")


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
    return img.astype(np.float64), cov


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
    for c in range(min(s, 3)):
        chans[_RGB[c]] = img[..., c]
        words.append(f"{_RGB[c]}={_scale_label(scales[c])}")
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
    }
    attrs.update(attributes or {})
    write_exr(path, chans, attrs, precision)
    return warnings


# --- PNG ---------------------------------------------------------------------

def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png16(rgba: np.ndarray, text: dict[str, str] | None = None) -> bytes:
    """(H, W, 4) uint16 -> PNG bytes (16-bit RGBA, "Up" filter, zlib level PNG_LEVEL)."""
    a = np.ascontiguousarray(rgba, np.uint16)
    h, w, c = a.shape
    if c != 4 or h < 1 or w < 1:
        raise InputError(f"PNG: expected an (H, W, 4) image (got {a.shape})")
    raw = a.astype(">u2").view(np.uint8).reshape(h, w * 8)
    body = np.empty((h, 1 + w * 8), np.uint8)
    body[:, 0] = 2                      # filter type Up: byte minus the byte above, mod 256
    body[:, 1:] = raw
    body[1:, 1:] -= raw[:-1]
    out = [b"\x89PNG\r\n\x1a\n", _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 6, 0, 0, 0))]
    for key, value in (text or {}).items():
        out.append(_chunk(b"tEXt", key.encode("latin-1") + b"\0" + value.encode("latin-1")))
    out += [_chunk(b"IDAT", zlib.compress(body.tobytes(), PNG_LEVEL)), _chunk(b"IEND", b"")]
    return b"".join(out)


def encode_curvature_png(image: np.ndarray,
                         coverage: np.ndarray) -> tuple[bytes, tuple[tuple[float, float], ...]]:
    """16-bit RGBA PNG bytes of a curvature image and its decode pairs (module docstring).

    Returns (png bytes, ((scale, offset), ...)) with one pair per used channel (min(S, 3)):
    curvature = offset + scale * png / 65535.
    """
    img, cov = _check(image, coverage)
    h, w, s = img.shape
    rgba = np.zeros((h, w, 4), np.uint16)
    decode = []
    for c in range(min(s, 3)):
        x = img[..., c]
        lo, hi = (float(x[cov].min()), float(x[cov].max())) if cov.any() else (0.0, 0.0)
        scale = hi - lo
        if scale > 0:
            q = np.rint(np.clip((x - lo) / scale, 0.0, 1.0) * 65535.0)
            rgba[..., c] = q.astype(np.uint16)
        decode.append((scale, lo))
    rgba[..., 3] = np.where(cov, 65535, 0).astype(np.uint16)
    rule = "; ".join(f"{_RGB[c]}: H = {o!r} + {k!r} * value/65535" for c, (k, o) in enumerate(decode))
    text = {"cdrf:decode": rule + "; A: coverage", "cdrf:units": "1/m",
            "cdrf:v_origin": "row 0 is the top of the UV square"}
    return encode_png16(rgba, text), tuple(decode)


def write_curvature_png(path: str | os.PathLike, image: np.ndarray,
                        coverage: np.ndarray) -> tuple[tuple[float, float], ...]:
    """Write the 16-bit curvature PNG atomically; returns its decode pairs (scale, offset)."""
    data, decode = encode_curvature_png(image, coverage)
    write_bytes(path, data)
    return decode

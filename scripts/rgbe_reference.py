"""Blender 5's Radiance .hdr writer and reader as the reference for cdrf_bake.io.envmap.read_hdr.

    .venv/bin/python scripts/rgbe_reference.py        # regenerate tests/data/rgbe_blender.hdr and .npz

A 64 x 32 float image with a known formula (smooth gradients over five decades, a few exact zeros,
a saturated "sun" texel) goes to Blender (bpy in its own venv, .tools/blender, a subprocess of this
file with ``--bpy IN HDR OUT``), which saves it as Radiance HDR (its RLE writer: widths 8..32767
are run-length encoded) and reads the file back with its own decoder.  The test compares ours with
both: Blender's read-back (the decode convention) and the source floats (RGBE's quantisation).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BLENDER_PYTHON = Path(os.environ.get("CDRF_BLENDER_PYTHON") or ROOT / ".tools" / "blender" / "bin" / "python")
STORE_HDR = ROOT / "tests" / "data" / "rgbe_blender.hdr"
STORE_NPZ = ROOT / "tests" / "data" / "rgbe_blender.npz"
H, W = 32, 64


def source_image() -> np.ndarray:
    """(H, W, 3) float32, row 0 = top: values from 1e-3 to 1e2, zeros in one block, one 5e3 texel."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    r = 10.0 ** (-3 + 5 * x / (W - 1))
    g = 0.5 + 0.4 * np.sin(y / 3.0) * np.cos(x / 5.0)
    b = 10.0 ** (-2 + 3 * y / (H - 1))
    img = np.stack([r, g, b], -1)
    img[20:24, 4:12] = 0.0
    img[5, 40] = (5e3, 4e3, 3e3)
    return img.astype(np.float32)


def _bpy_main(src: str, hdr: str, dst: str) -> None:
    import bpy

    img = np.load(src)["image"]
    h, w, _ = img.shape
    im = bpy.data.images.new("src", w, h, alpha=True, float_buffer=True)
    im.colorspace_settings.name = "Non-Color"  # no view transform on save: the file holds these values
    rgba = np.concatenate([img, np.ones((h, w, 1), np.float32)], -1)[::-1]  # Blender's row 0 is the bottom
    im.pixels.foreach_set(np.ascontiguousarray(rgba).ravel())
    im.filepath_raw = hdr
    im.file_format = "HDR"
    im.save()
    back = bpy.data.images.load(hdr)
    back.colorspace_settings.name = "Non-Color"
    px = np.empty(w * h * 4, np.float32)
    back.pixels.foreach_get(px)
    np.savez(dst, image=img, blender_read=px.reshape(h, w, 4)[::-1, :, :3].copy())


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "src.npz", Path(tmp) / "out.npz"
        np.savez(src, image=source_image())
        env = dict(os.environ, PYTHONPATH="")
        subprocess.run([str(BLENDER_PYTHON), __file__, "--bpy", str(src), str(STORE_HDR), str(out)], check=True, env=env)
        data = np.load(out)
        np.savez_compressed(STORE_NPZ, image=data["image"], blender_read=data["blender_read"])
    print(f"wrote {STORE_HDR} ({STORE_HDR.stat().st_size} bytes) and {STORE_NPZ}")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--bpy"]:
        _bpy_main(*sys.argv[2:5])
    else:
        main()

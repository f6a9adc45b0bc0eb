"""Environment maps: latitude-longitude radiance read from .hdr (Radiance RGBE) or .exr, or built in.

Layout (cdrf_bake.model.sh): a 2:1 image, row 0 = the top (+up), column ``c`` at longitude
``phi = 2 pi (c + 0.5) / W - pi`` measured from +X towards +Z, so the centre column looks along +X
and the left edge along -X -- the layout of Poly Haven's maps, Blender's world textures and
three.js's ``equirectUv``.  Values are linear radiance, float32, finite and >= 0.

Readers
-------
* ``.exr``: channels R, G, B (or Y, grey) through cdrf_bake.io.exr.read_exr.
* ``.hdr`` / ``.pic``: Radiance RGBE (Greg Ward's format) read here (:func:`read_hdr`): no light,
  pure-Python library reads it (imageio needs the FreeImage binary, OpenCV and OpenImageIO are tens
  of MB).  Header ``#?RADIANCE`` or ``#?RGBE``, ``FORMAT=32-bit_rle_rgbe`` (XYZE is refused), the
  standard orientation ``-Y H +X W`` only; scanlines flat or new-style run-length encoded (what
  Radiance, Blender, Photoshop and Poly Haven write).  A texel (r, g, b, e) decodes as OpenImageIO (so
  Blender), stb_image and Bruce Walter's rgbe.c do: 0 for e = 0, else ``c 2^(e - 136)`` (Radiance's
  own colr_color adds 0.5 to c: half a quantisation step, at most 0.4 % of the texel's largest channel).
  ``EXPOSURE=`` lines are ignored,
  as stb_image, Blender and three.js ignore them.  Checked against Blender's own writer and reader
  (tests/test_envmap.py, fixture from scripts/rgbe_reference.py).

Validation (one coded InputError line each): E109 cannot read or not an environment (unreadable,
empty, truncated, unknown format, no RGB/Y channels); E110 not 2:1; E111 NaN or inf; E112 negative
radiance.  Lossy EXR codecs (DWAA/DWAB) leave small negative values where the map is dark (Blender's
own studio lights: down to -0.0022 in forest.exr, -0.014 of the mean in night.exr, 826 texels): when
the negative texels' light (solid-angle weighted) is at most ``NEGATIVE_TOLERANCE`` of the positive
light they are that noise and become 0 (counted in ``Environment.clamped``; Blender's maps: at most
3e-7); more is E112.

Built-in environments (:data:`BUILTINS`, named instead of a file):
* ``courtyard``: Poly Haven's "courtyard" by Greg Zaal (CC0), from Blender's studio lights, reduced
  to 256 x 128 by solid-angle weighted 4 x 4 blocks (cdrf_bake.model.ambient_reference.downsample,
  so every light's integral is kept), stored as half-float ZIP EXR in cdrf_bake/data/ with its
  licence (cdrf_bake/data/README.txt).
* ``sky``: the analytic sky of :func:`sky`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cdrf_bake.core.errors import InputError

BUILTINS = ("courtyard", "sky")
SUFFIXES = (".hdr", ".pic", ".exr")
NEGATIVE_TOLERANCE = 1e-3  # negative light / positive light (solid-angle weighted) that is still codec noise
MAX_TEXELS = 16384 * 8192  # 2 GB of float32 RGB: a larger map is surely a mistake
_MAGIC = (b"#?RADIANCE", b"#?RGBE")


class Environment(NamedTuple):
    """A lat-long environment. image: (H, W, 3) float32 linear radiance, W = 2 H, row 0 = up;
    name: the built-in's name or the file's path; clamped: codec-noise negatives set to 0."""

    image: np.ndarray
    name: str
    clamped: int = 0


def data_dir() -> Path:
    """The folder of the package's data files (cdrf_bake/data)."""
    return Path(__file__).resolve().parent.parent / "data"


def check_spec(spec: str | os.PathLike) -> Path | None:
    """None for a built-in name, else the file's path if it may be an environment (.hdr/.pic/.exr, a
    file); InputError E109 otherwise.  Cheap: what a bake checks before it runs."""
    s = str(spec)
    if s in BUILTINS:
        return None
    p = Path(os.path.expanduser(s))
    if p.suffix.lower() not in SUFFIXES:
        raise InputError(f"--env {s}: not a built-in environment ({', '.join(BUILTINS)}) nor a .hdr or .exr file",
                         code="E109")
    if not p.is_file():
        raise InputError(f"cannot read environment {p}: " + ("a folder" if p.is_dir() else "no such file"),
                         code="E109")
    return p


def load_env(spec: str | os.PathLike) -> Environment:
    """A built-in environment by name (BUILTINS) or a .hdr / .exr file; InputError (E109-E112)."""
    p = check_spec(spec)
    if p is not None:
        return read_envmap(p)
    if str(spec) == "sky":
        return Environment(sky(), "sky")
    return _checked(_read_exr_rgb(data_dir() / "courtyard.exr"), "courtyard")


def read_envmap(path: str | os.PathLike) -> Environment:
    """A lat-long .hdr/.pic or .exr file, validated (see the module docstring)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"cannot read environment {p}: " + ("a folder" if p.is_dir() else "no such file"),
                         code="E109")
    if p.suffix.lower() == ".exr":
        from cdrf_bake.core.errors import CdrfError

        try:
            rgb = _read_exr_rgb(p)
        except CdrfError as e:
            raise InputError(f"environment {e}", code="E109") from None
    else:
        rgb = read_hdr(p)
    return _checked(rgb, str(p))


def _read_exr_rgb(path: Path) -> np.ndarray:
    from cdrf_bake.io.exr import read_exr

    channels, _ = read_exr(path)
    if all(c in channels for c in "RGB"):
        planes = [channels[c] for c in "RGB"]
    elif "Y" in channels:
        planes = [channels["Y"]] * 3
    else:
        raise InputError(f"environment {path}: has channels {', '.join(sorted(channels)) or 'none'}, "
                         "needs R, G, B (or Y)", code="E109")
    return np.stack([np.asarray(c, dtype=np.float32) for c in planes], axis=-1)


def _checked(rgb: np.ndarray, name: str) -> Environment:
    """Validate a decoded map: size, 2:1, finite, not negative (codec noise clamped)."""
    h, w = rgb.shape[:2]
    if h == 0 or w == 0:
        raise InputError(f"environment {name}: the image is empty ({w} x {h})", code="E109")
    if w != 2 * h:
        raise InputError(f"environment {name}: a latitude-longitude map is 2:1, this one is {w} x {h} "
                         f"(resize it to {2 * h} x {h} or {w} x {w // 2})", code="E110")
    bad = ~np.isfinite(rgb)
    if bad.any():
        raise InputError(f"environment {name}: {int(bad.any(axis=-1).sum())} of {h * w} texels hold NaN or "
                         "inf", code="E111")
    neg = rgb < 0
    clamped = int(neg.sum())
    if clamped:
        from cdrf_bake.model.sh import equirect_directions

        omega = equirect_directions(h, w)[1][..., None]
        lost = float(np.sum(np.maximum(-rgb, 0) * omega))
        light = float(np.sum(np.maximum(rgb, 0) * omega))
        if not lost <= NEGATIVE_TOLERANCE * light:
            raise InputError(f"environment {name}: {int(neg.any(axis=-1).sum())} of {h * w} texels are negative "
                             f"(down to {float(rgb.min()):.3g}, {lost / light if light > 0 else np.inf:.2g} of the "
                             "map's light); radiance is >= 0", code="E112")
    if clamped:
        rgb = np.maximum(rgb, 0.0)
    return Environment(np.ascontiguousarray(rgb, dtype=np.float32), name, clamped)


# --- Radiance RGBE -----------------------------------------------------------------------

def read_hdr(path: str | os.PathLike) -> np.ndarray:
    """A Radiance .hdr file as (H, W, 3) float32, row 0 = the top; InputError E109 on anything else."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read environment {p}: {e.strerror or e}", code="E109") from None

    def bad(why: str) -> InputError:
        return InputError(f"environment {p}: not a readable Radiance HDR file ({why})", code="E109")

    if not data.startswith(_MAGIC):
        raise bad("no #?RADIANCE header" if data else "the file is empty")
    pos, fmt = 0, None
    while True:  # header lines up to the blank line
        end = data.find(b"\n", pos)
        if end < 0:
            raise bad("the header never ends")
        line = data[pos:end].strip()
        pos = end + 1
        if not line:
            break
        if line.startswith(b"FORMAT="):
            fmt = line[7:].decode("ascii", "replace")
    if fmt not in (None, "32-bit_rle_rgbe"):
        raise bad(f"FORMAT={fmt}; only 32-bit_rle_rgbe is read")
    end = data.find(b"\n", pos)
    words = data[pos:end if end >= 0 else len(data)].split()
    if len(words) != 4 or words[0] != b"-Y" or words[2] != b"+X" or not (words[1].isdigit() and words[3].isdigit()):
        raise bad(f"resolution line {data[pos:pos + 40]!r}; only the standard -Y H +X W is read")
    h, w = int(words[1]), int(words[3])
    if h * w == 0:
        raise InputError(f"environment {p}: the image is empty ({w} x {h})", code="E109")
    if h * w > MAX_TEXELS:
        raise bad(f"{w} x {h} texels is more than {MAX_TEXELS}")
    texels = _scanlines(memoryview(data)[end + 1:], h, w, bad)
    return _rgbe_to_float(texels)


def _scanlines(buf: memoryview, h: int, w: int, bad) -> np.ndarray:
    """(H, W, 4) uint8 RGBE texels from the pixel data: each scanline flat or new-style RLE."""
    raw = np.frombuffer(buf, dtype=np.uint8)
    out = np.empty((h, w, 4), np.uint8)
    pos = 0
    for row in range(h):
        head = raw[pos:pos + 4]
        if len(head) < 4:
            raise bad(f"truncated at scanline {row} of {h}")
        rle = 8 <= w <= 0x7FFF and head[0] == 2 and head[1] == 2 and not head[2] & 0x80
        if not rle:  # flat: W texels of 4 bytes
            if pos + 4 * w > len(raw):
                raise bad(f"truncated at scanline {row} of {h}")
            out[row] = raw[pos:pos + 4 * w].reshape(w, 4)
            pos += 4 * w
            continue
        if (int(head[2]) << 8 | int(head[3])) != w:
            raise bad(f"scanline {row} says width {int(head[2]) << 8 | int(head[3])}, the header {w}")
        pos += 4
        for c in range(4):
            pos = _rle_channel(raw, pos, out[row, :, c], w, row, bad)
    return out


def _rle_channel(raw: np.ndarray, pos: int, dst: np.ndarray, w: int, row: int, bad) -> int:
    """Decode one channel of one RLE scanline into ``dst`` (W,); the position after it."""
    x, n = 0, len(raw)
    while x < w:
        if pos >= n:
            raise bad(f"truncated at scanline {row}")
        count = int(raw[pos])
        if count > 128:  # a run: count - 128 copies of the next byte
            count -= 128
            if x + count > w or pos + 1 >= n:
                raise bad(f"a run overflows scanline {row}")
            dst[x:x + count] = raw[pos + 1]
            pos += 2
        else:  # a dump: count literal bytes
            if count == 0 or x + count > w or pos + 1 + count > n:
                raise bad(f"a literal overflows scanline {row}")
            dst[x:x + count] = raw[pos + 1:pos + 1 + count]
            pos += 1 + count
        x += count
    return pos


def _rgbe_to_float(texels: np.ndarray) -> np.ndarray:
    """(..., 4) uint8 RGBE -> (..., 3) float32: c 2^(e - 136), 0 where e = 0 (OpenImageIO's, stb_image's)."""
    e = texels[..., 3:4].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(1.0, e - 136), 0.0)
    return (texels[..., :3].astype(np.float64) * scale).astype(np.float32)


# --- the analytic sky -----------------------------------------------------------------------

SKY_SIZE = (128, 256)                       # (H, W)
SKY_ZENITH = (0.15, 0.30, 0.80)             # radiance overhead
SKY_HORIZON = (0.80, 0.85, 0.95)            # radiance at the horizon
SKY_GROUND = (0.20, 0.18, 0.15)             # below the horizon: a uniform ground
SKY_SUN = (60.0, 55.0, 45.0)                # radiance at the sun's centre
SKY_SUN_DIR = (0.7071, 0.5736, 0.4132)      # unit: elevation 35 deg, azimuth 30 deg from +X towards +Z
SKY_SUN_WIDTH = np.radians(4.0)             # angular radius (1/e of the sun's lobe), resolved at 256 x 128


def sky(height: int = SKY_SIZE[0]) -> np.ndarray:
    """The built-in ``sky``: (H, 2H, 3) float32 radiance at the texel centres of a lat-long map.

    With ``s = sin(elevation)`` (the direction's up component) and ``g`` the angle to SKY_SUN_DIR::

        s >= 0:  L = SKY_HORIZON + (SKY_ZENITH - SKY_HORIZON) (1 - (1 - s)^3)
                     + SKY_SUN exp(-(g / SKY_SUN_WIDTH)^2)
        s <  0:  L = SKY_GROUND

    A blue gradient, a sun up and to the right of the default camera (for a Y-up asset seen along -Z
    its light falls from the upper right, slightly in front) and a darker ground.
    """
    from cdrf_bake.model.sh import equirect_directions

    dirs, _ = equirect_directions(height, 2 * height)
    s = dirs[..., 1:2]
    sun = np.asarray(SKY_SUN_DIR) / np.linalg.norm(SKY_SUN_DIR)
    g = np.arccos(np.clip(dirs @ sun, -1.0, 1.0))[..., None]
    zen, hor = np.asarray(SKY_ZENITH), np.asarray(SKY_HORIZON)
    sun_lobe = np.asarray(SKY_SUN) * np.exp(-(g / SKY_SUN_WIDTH) ** 2)
    above = hor + (zen - hor) * (1 - (1 - np.clip(s, 0, 1)) ** 3) + sun_lobe
    return np.where(s >= 0, above, np.asarray(SKY_GROUND)).astype(np.float32)

"""Environment maps (cdrf_bake.io.envmap): the RGBE reader against Blender's writer and reader, the EXR
path, the validators (each raises its one coded line), and the built-in environments.

The .hdr fixture (tests/data/rgbe_blender.hdr, run-length encoded) was written by Blender 5 (its
OpenImageIO writer) from a known float image and read back by Blender: scripts/rgbe_reference.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.io import envmap
from cdrf_bake.io.exr import write_exr
from cdrf_bake.model import sh

DATA = Path(__file__).resolve().parent / "data"
BLENDER_COURTYARD = (Path(__file__).resolve().parent.parent / ".tools/blender/lib/python3.11/site-packages/bpy/5.0"
                     / "datafiles/studiolights/world/courtyard.exr")


def rgbe_encode(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) float -> (..., 4) uint8, Ward's float2rgbe (truncating), written here independently."""
    v = rgb.max(-1)
    mant, e = np.frexp(v)
    scale = np.where(v > 1e-32, mant * 256.0 / np.where(v > 0, v, 1), 0.0)
    out = np.zeros(rgb.shape[:-1] + (4,), np.uint8)
    out[..., :3] = np.clip(rgb * scale[..., None], 0, 255).astype(np.uint8)
    out[..., 3] = np.where(v > 1e-32, e + 128, 0)
    return out


def write_flat_hdr(path: Path, rgbe: np.ndarray, header=b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n", res=None) -> None:
    h, w, _ = rgbe.shape
    path.write_bytes(header + (res or f"-Y {h} +X {w}\n".encode()) + rgbe.tobytes())


def test_hdr_reads_what_blender_wrote_as_blender_reads_it():
    fixture = np.load(DATA / "rgbe_blender.npz")
    got = envmap.read_hdr(DATA / "rgbe_blender.hdr")
    assert got.shape == (32, 64, 3) and got.dtype == np.float32
    raw = (DATA / "rgbe_blender.hdr").read_bytes()
    first = raw.index(b"+X 64\n") + 6
    assert raw[first:first + 4] == b"\x02\x02\x00\x40" and len(raw) < 32 * 64 * 4  # the fixture is RLE
    assert np.array_equal(got, fixture["blender_read"])
    # and the source floats within RGBE's quantisation: one step of the shared exponent, <= 1/128 of the largest channel
    src = fixture["image"]
    rel = np.abs(got - src).max(-1) / np.where(src.max(-1) > 0, src.max(-1), 1)
    assert rel.max() <= 1 / 128 and rel.max() > 1e-4  # measured 7.8e-3: quantised, not a copy
    assert np.all(got[src.max(-1) == 0] == 0)
    assert got[5, 40, 0] == pytest.approx(5000, rel=1 / 128)  # row 0 = the top, not flipped


def test_flat_scanlines_and_tiny_widths(tmp_path):
    rng = np.random.default_rng(3)
    img = (10.0 ** rng.uniform(-4, 3, size=(4, 8, 3))).astype(np.float32)
    img[0, 0] = 0
    rgbe = rgbe_encode(img)
    want = np.where(rgbe[..., 3:] > 0, rgbe[..., :3] * np.ldexp(1.0, rgbe[..., 3:].astype(int) - 136), 0.0)
    for w in (8, 4):  # width 8 may be RLE but need not be; width 4 cannot be
        write_flat_hdr(tmp_path / "f.hdr", np.ascontiguousarray(rgbe[:w // 2, :w]))
        got = envmap.read_hdr(tmp_path / "f.hdr")
        assert np.array_equal(got, want[:w // 2, :w].astype(np.float32))
    env = envmap.read_envmap(tmp_path / "f.hdr")
    assert env.image.shape == (2, 4, 3) and env.clamped == 0


def test_exr_rgb_and_grey(tmp_path):
    img = np.random.default_rng(1).uniform(0, 5, size=(8, 16, 3)).astype(np.float32)
    write_exr(tmp_path / "rgb.exr", {c: img[..., i] for i, c in enumerate("RGB")}, {}, precision="float")
    assert np.array_equal(envmap.load_env(tmp_path / "rgb.exr").image, img)
    write_exr(tmp_path / "y.exr", {"Y": img[..., 0]}, {}, precision="float")
    assert np.array_equal(envmap.load_env(str(tmp_path / "y.exr")).image, np.repeat(img[..., :1], 3, -1))


def _exr(path: Path, rgb) -> Path:
    rgb = np.asarray(rgb, np.float32)
    write_exr(path, {c: rgb[..., i] for i, c in enumerate("RGB")}, {}, precision="float")
    return path


def test_bad_maps_are_one_coded_line(tmp_path):
    def fails(spec, code, match):
        with pytest.raises(InputError, match=match) as e:
            envmap.load_env(spec)
        assert e.value.code == code and "\n" not in str(e.value), (code, str(e.value))

    good = np.ones((8, 16, 3))
    fails(tmp_path / "missing.hdr", "E109", "no such file")
    (tmp_path / "dir.exr").mkdir()
    fails(tmp_path / "dir.exr", "E109", "a folder")
    fails("sunny", "E109", "not a built-in environment")
    (tmp_path / "empty.hdr").write_bytes(b"")
    fails(tmp_path / "empty.hdr", "E109", "empty")
    (tmp_path / "junk.hdr").write_bytes(b"P6\n2 1\n255\n" + bytes(6))
    fails(tmp_path / "junk.hdr", "E109", "#\\?RADIANCE")
    data = (DATA / "rgbe_blender.hdr").read_bytes()
    (tmp_path / "short.hdr").write_bytes(data[: len(data) // 2])
    fails(tmp_path / "short.hdr", "E109", "truncated|overflows")
    (tmp_path / "xyz.hdr").write_bytes(data.replace(b"32-bit_rle_rgbe", b"32-bit_rle_xyze"))
    fails(tmp_path / "xyz.hdr", "E109", "xyze")
    (tmp_path / "flip.hdr").write_bytes(data.replace(b"-Y 32 +X 64", b"+Y 32 +X 64"))
    fails(tmp_path / "flip.hdr", "E109", "-Y H \\+X W")
    (tmp_path / "zero.hdr").write_bytes(b"#?RADIANCE\n\n-Y 0 +X 0\n")
    fails(tmp_path / "zero.hdr", "E109", "empty")
    (tmp_path / "garbage.exr").write_bytes(b"not an exr at all")
    fails(tmp_path / "garbage.exr", "E109", "not a valid OpenEXR")
    write_exr(tmp_path / "alpha.exr", {"A": good[..., 0].astype(np.float32)}, {}, precision="float")
    fails(tmp_path / "alpha.exr", "E109", "needs R, G, B")
    fails(_exr(tmp_path / "square.exr", np.ones((8, 8, 3))), "E110", "2:1.*8 x 8")
    write_flat_hdr(tmp_path / "square.hdr", rgbe_encode(np.ones((4, 4, 3))))
    fails(tmp_path / "square.hdr", "E110", "2:1")
    nan = good.copy()
    nan[2, 3, 1] = np.nan
    nan[4, 4, 0] = np.inf
    fails(_exr(tmp_path / "nan.exr", nan), "E111", "2 of 128 texels hold NaN")
    neg = good.copy()
    neg[3:5, 1] = -0.1  # 2.5e-3 of the map's light (solid-angle weighted): more than codec noise
    fails(_exr(tmp_path / "neg.exr", neg), "E112", "2 of 128 texels are negative")
    fails(_exr(tmp_path / "allneg.exr", -good), "E112", "negative")


def test_codec_noise_is_clamped_not_refused(tmp_path):
    noisy = np.ones((8, 16, 3))
    noisy[3, 1, 2] = -0.05  # 2e-4 of the map's light: noise, as DWAB leaves in the dark
    env = envmap.load_env(_exr(tmp_path / "noisy.exr", noisy))
    assert env.clamped == 1 and env.image[3, 1, 2] == 0 and env.image.min() == 0
    if not BLENDER_COURTYARD.is_file():
        pytest.skip("Blender's studio lights are not installed (.tools/blender)")
    for name in ("forest", "night", "sunrise"):  # Blender's own DWAB maps: 826, 250, 358 noisy texels
        env = envmap.load_env(BLENDER_COURTYARD.with_name(f"{name}.exr"))
        assert env.clamped > 100 and env.image.min() == 0


def test_builtin_courtyard_is_the_blender_map_reduced():
    env = envmap.load_env("courtyard")
    assert env.image.shape == (128, 256, 3) and env.name == "courtyard" and env.image.min() >= 0
    assert (envmap.data_dir() / "courtyard.exr").stat().st_size < 300_000
    assert (envmap.data_dir() / "README.txt").read_text().count("CC0") >= 2
    if not BLENDER_COURTYARD.is_file():
        pytest.skip("Blender's studio lights are not installed (.tools/blender)")
    src = envmap.read_envmap(BLENDER_COURTYARD).image
    # the reduction keeps every light's integral: the SH up to band 2 agree to the half-float storage
    big, small = sh.project_equirect(src, 2), sh.project_equirect(env.image, 2)
    assert np.abs(small - big).max() <= 2e-3 * np.abs(big).max()
    assert np.abs(small[0] - big[0]).max() <= 1e-3 * big[0].max()


def test_builtin_sky_is_the_documented_formula():
    img = envmap.load_env("sky").image
    h, w = envmap.SKY_SIZE
    assert img.shape == (h, w, 3) and img.dtype == np.float32
    dirs, _ = sh.equirect_directions(h, w)
    # top row: nearly the zenith colour; bottom half: the ground; the brightest texel looks at the sun
    s = dirs[0, 0, 1]
    want = np.array(envmap.SKY_HORIZON) + (np.array(envmap.SKY_ZENITH) - envmap.SKY_HORIZON) * (1 - (1 - s) ** 3)
    assert np.allclose(img[0].mean(0), want, atol=1e-6)
    assert np.all(img[h // 2:] == np.float32(envmap.SKY_GROUND))
    sun = np.asarray(envmap.SKY_SUN_DIR) / np.linalg.norm(envmap.SKY_SUN_DIR)
    peak = np.unravel_index(img[..., 0].argmax(), (h, w))
    assert np.degrees(np.arccos(dirs[peak] @ sun)) < 1.5  # within a texel (1.4 deg)
    assert sun[0] > 0.6 and sun[1] > 0.5 and sun[2] > 0.3  # up, from +X, in front of a camera looking along -Z
    assert np.array_equal(envmap.sky(), img)  # deterministic

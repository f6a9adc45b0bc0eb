"""The PNG writer's block-parallel deflate (cdrf_bake.io.textures.deflate_blocks): one valid zlib stream,
read back by independent inflaters (zlib's own, Pillow's PNG decoder, tests/helpers.decode_png16),
bytes independent of the thread count, and the size within a fraction of a percent of one stream."""

import io
import zlib

import numpy as np
import pytest

from helpers import decode_png16

from cdrf_bake.io.textures import PNG_BLOCK, PNG_LEVEL, _zlib_header, deflate_blocks, encode_png16


def smooth_bytes(n: int, seed: int = 0) -> bytes:
    """n bytes that compress like image data: a random walk, with repeats across any block cut."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.integers(-2, 3, n), dtype=np.int64).astype(np.uint8).tobytes()


@pytest.mark.parametrize("n", [0, 1, 4096, 3 * 4096, 3 * 4096 + 1, 10 * 4096 + 17])
@pytest.mark.parametrize("level", [1, 4, 6, 9])
def test_one_stream_whatever_the_blocks_and_threads(n, level):
    data = smooth_bytes(n)
    z = deflate_blocks(data, level, block=4096, workers=1)
    assert zlib.decompress(z) == data
    d = zlib.decompressobj()
    assert d.decompress(z) == data and d.eof and d.unused_data == b""  # one stream, nothing after it
    assert z[:2] == zlib.compress(b"", level)[:2]  # zlib's own header for the level
    for workers in (2, 3, 8):
        assert deflate_blocks(data, level, block=4096, workers=workers) == z


def test_header_is_zlibs_for_every_level():
    assert [_zlib_header(k) for k in range(10)] == [zlib.compress(b"", k)[:2] for k in range(10)]


def test_primed_blocks_cost_little_size():
    """Each block is primed with the 32 KiB before it: matches across a cut survive, so the
    blocked stream is within 0.5 % (and ~20 bytes of flush and restarted codes per cut) of one
    zlib.compress stream; unprimed blocks of a period-5000 pattern lose the matches to the previous
    period at every cut."""
    period = smooth_bytes(5000, seed=1)
    data = period * 200  # 1 MB
    one = zlib.compress(data, PNG_LEVEL)
    blocked = deflate_blocks(data, PNG_LEVEL, block=16384, workers=2)
    assert zlib.decompress(blocked) == data
    cuts = len(data) // 16384
    assert len(blocked) <= 1.005 * len(one) + 20 * cuts
    unprimed = sum(len(zlib.compress(data[s:s + 16384], PNG_LEVEL)) for s in range(0, len(data), 16384))
    assert unprimed > 1.5 * len(blocked)  # the priming is what keeps the size


def test_png_of_many_blocks_reads_back_exactly():
    """A 16-bit image larger than PNG_BLOCK (so several blocks) decodes to its samples in Pillow
    (greyscale, mode I;16) and in the specification decoder (RGBA)."""
    from PIL import Image

    rng = np.random.default_rng(2)
    h, w = 700, 800  # 700 * (1 + 1600) bytes of grey rows > 1 MiB
    assert h * (1 + 2 * w) > PNG_BLOCK
    grey = np.cumsum(rng.integers(-40, 41, (h, w)), axis=1).astype(np.uint16)
    png = encode_png16(grey[..., None])
    assert png == encode_png16(grey[..., None], workers=1)
    with Image.open(io.BytesIO(png)) as im:
        assert im.mode in ("I;16", "I;16B", "I")
        assert np.array_equal(np.asarray(im, np.int64), grey.astype(np.int64))
    rgba = np.stack([grey, grey[::-1], 65535 - grey, np.full_like(grey, 65535)], axis=-1)
    assert np.array_equal(decode_png16(encode_png16(rgba))[0], rgba.astype(np.int64))


@pytest.mark.parametrize("workers", [1, 2])
def test_quantization_in_pieces_is_the_formula_element_by_element(monkeypatch, workers):
    """unit_to_16 (pieces of ROWS elements on ``workers`` threads) = rint(clip((x - o) / s, 0, 1) * 65535),
    float64 arithmetic for a float32 input too; the table-looked-up stored normal map = q / 65535."""
    from cdrf_bake.io import textures

    monkeypatch.setattr(textures, "ROWS", 997)  # many pieces, the last one short
    rng = np.random.default_rng(3)
    x = rng.normal(0.3, 2.0, (41, 37, 3)).astype(np.float32)
    x[0, 0] = [0.0, -0.0, 1.0]
    lo, scale = -1.7, 3.9
    want = np.rint(np.clip((x.astype(np.float64) - lo) / scale, 0.0, 1.0) * 65535.0).astype(np.uint16)
    assert np.array_equal(textures.unit_to_16(x, lo, scale, workers=workers), want)
    assert np.array_equal(textures.unit_to_16(x[:, ::2, 1], lo, scale, workers=workers), want[:, ::2, 1])  # strided
    unit = np.clip(x, 0, 1).astype(np.float64)
    q = np.rint(unit * 65535.0).astype(np.uint16)
    assert np.array_equal(textures.stored_normal_map(unit), q / 65535.0)
    assert np.array_equal(textures.stored_normal_map(unit, np.float32), (q / 65535.0).astype(np.float32))

"""The export stage's encoders on the everyday bake's own images: time and size per format, ratios
against the previous settings in the same run.

    python bench/bench_export.py [OUTDIR] [--repeat 3]

OUTDIR is a finished bake (curvature.png, normal.png, curvature.exr, the .glb); without it the
corpus dragon is baked first as bench_bake_e2e.py does (100k -> 20k faces, 2048^2, three scales;
the stage cache makes a repeat quick).  The PNGs are decoded back to their samples (our encoder
writes the Up filter only, so that is a few numpy lines) and the EXR read back, so every encoder
sees the bake's real data.  Tables (markdown):

* PNG: the previous encoder (``zlib.compress`` level 6, one thread) against
  :func:`cdrf_bake.io.textures.deflate_blocks` at levels 1..9 on one thread and at the chosen
  level (PNG_LEVEL) on every core; MB, size ratio, wall s, CPU s (user + system of this process:
  the machine is shared, CPU time is the steadier figure), speed ratio = previous wall / wall.
* EXR: OpenEXR's lossless compressions (ZIP, the previous setting, and the others) on the
  curvature channels: MB, wall s, whether they read back bit for bit.
* GLB and USD: write_gltf / write_usd of an asset rebuilt from the bake's GLB (its 20k faces,
  tangents and both PNGs), wall s, MB.
* Texture preparation: the previous quantization (whole-image float64 numpy, kept here as the
  reference) against :func:`cdrf_bake.io.textures.unit_to_16` (L2-sized pieces on every core), the
  samples checked equal (the Up filter went back to its whole-image form: pieces on threads cost more); and the three texture files written
  one after the other against the export stage's order (curvature.exr and normal.png on a thread
  beside curvature.png), the bytes checked equal.

Times are the best of --repeat; the load average is printed around each table.
"""

from __future__ import annotations

import argparse
import resource
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _machine import describe, load  # noqa: E402
from cdrf_bake.io import textures  # noqa: E402
from cdrf_bake.io.textures import PNG_LEVEL, deflate_blocks  # noqa: E402

DRAGON = ROOT.parent / "shared" / "corpus" / "lm_dragon.obj"
BAKE_ARGS = ["--texture-size", "2048", "--target-faces", "20000", "--sigma0", "4mm,2.5mm,1.5mm", "--units", "cm"]
PREVIOUS_LEVEL = 6
EXR_METHODS = ("ZIP", "PIZ", "ZIPS", "RLE", "NO", "ZSTD", "HTJ2K256")


def cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def best(fn, repeat: int):
    """(result, wall s, CPU s) of the fastest of ``repeat`` calls."""
    out = []
    for _ in range(repeat):
        c, t = cpu(), time.perf_counter()
        r = fn()
        out.append((time.perf_counter() - t, cpu() - c, r))
    wall, c, r = min(out, key=lambda x: x[0])
    return r, wall, c


def png_rows(path: Path) -> tuple[np.ndarray, bytes]:
    """(the filtered scanlines our encoder deflates, (H, 1 + row bytes) uint8; the IHDR) of our PNG."""
    data, p, idat, ihdr = path.read_bytes(), 8, [], b""
    while p < len(data):
        (n,), kind = struct.unpack(">I", data[p:p + 4]), data[p + 4:p + 8]
        if kind == b"IHDR":
            ihdr = data[p + 8:p + 8 + n]
        elif kind == b"IDAT":
            idat.append(data[p + 8:p + 8 + n])
        p += 12 + n
    w, h, _, colour = struct.unpack(">IIBB", ihdr[:10])
    rows = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8).reshape(h, -1)
    assert (rows[:, 0] == 2).all(), "not written by cdrf-bake (Up filter only)"
    return rows, ihdr


def samples(rows: np.ndarray, ihdr: bytes) -> np.ndarray:
    """(H, W, C) uint16 samples of the Up-filtered rows."""
    w, h, _, colour = struct.unpack(">IIBB", ihdr[:10])
    raw = np.cumsum(rows[:, 1:], axis=0, dtype=np.uint8)
    return raw.view(">u2").reshape(h, w, {0: 1, 2: 3, 6: 4}[colour]).astype(np.uint16)


def png_table(outdir: Path, repeat: int) -> None:
    import os

    print(f"\n### PNG (IDAT deflate of the Up-filtered rows; {os.cpu_count()} cores) [{load()}]\n")
    print("| image | encoder | MB | size ratio | wall s | CPU s | speed ratio |")
    print("|---|---|---|---|---|---|---|")
    for name in ("curvature.png", "normal.png"):
        rows, ihdr = png_rows(outdir / name)
        flat = rows.reshape(-1)
        ref, ref_wall, ref_cpu = best(lambda: zlib.compress(flat, PREVIOUS_LEVEL), repeat)
        print(f"| {name} | previous: zlib.compress level {PREVIOUS_LEVEL}, 1 thread | {len(ref) / 1e6:.2f} | 1 "
              f"| {ref_wall:.3f} | {ref_cpu:.3f} | 1 |", flush=True)
        variants = [(level, 1) for level in range(1, 10)] + [(PNG_LEVEL, None)]
        for level, workers in variants:
            z, wall, c = best(lambda: deflate_blocks(flat, level, workers=workers), repeat)
            assert zlib.decompress(z) == flat.tobytes()
            label = f"deflate_blocks level {level}, " + ("1 thread" if workers == 1 else "every core")
            chosen = " (chosen)" if level == PNG_LEVEL and workers is None else ""
            print(f"| | {label}{chosen} | {len(z) / 1e6:.2f} | {len(z) / len(ref):.3f} | {wall:.3f} | {c:.3f} "
                  f"| {ref_wall / wall:.2f}x |", flush=True)
        img = samples(rows, ihdr)
        full, wall, c = best(lambda: textures.encode_png16(img), repeat)  # with the filter and chunks
        print(f"| | encode_png16 as shipped (filter, chunks, deflate) | {len(full) / 1e6:.2f} "
              f"| {len(full) / len(ref):.3f} | {wall:.3f} | {c:.3f} | {ref_wall / wall:.2f}x |", flush=True)


def exr_table(outdir: Path, repeat: int) -> None:
    import OpenEXR

    from cdrf_bake.io.exr import read_exr

    chans, _ = read_exr(outdir / "curvature.exr")
    data = {k: np.ascontiguousarray(v) for k, v in chans.items()}
    print(f"\n### EXR (curvature.exr's {len(data)} channels, {next(iter(data.values())).dtype}) [{load()}]\n")
    print("| compression | MB | size ratio | wall s | speed ratio | reads back bit for bit |")
    print("|---|---|---|---|---|---|")
    ref = None
    with tempfile.TemporaryDirectory() as tmp:
        for method in EXR_METHODS:
            comp = getattr(OpenEXR, f"{method}_COMPRESSION", None)
            if comp is None:
                continue
            path = Path(tmp) / f"{method}.exr"
            header = {"compression": comp, "type": OpenEXR.scanlineimage}
            # a fresh dict each time: OpenEXR.File replaces its values by Channel objects
            _, wall, _ = best(lambda: OpenEXR.File(header, dict(data)).write(str(path)), repeat)
            back, _ = read_exr(path)
            same = all(np.array_equal(back[k].view(np.uint16 if back[k].dtype == np.float16 else np.uint32),
                                      data[k].view(np.uint16 if data[k].dtype == np.float16 else np.uint32))
                       for k in data)
            size = path.stat().st_size
            ref = ref or (size, wall)
            note = " (previous and kept)" if method == "ZIP" else ""
            print(f"| {method}{note} | {size / 1e6:.2f} | {size / ref[0]:.3f} | {wall:.3f} | {ref[1] / wall:.2f}x "
                  f"| {'yes' if same else 'NO'} |", flush=True)


def asset_table(outdir: Path, repeat: int) -> None:
    import json

    from cdrf_bake.io.asset import ExportAsset
    from cdrf_bake.io.gltf import write_gltf
    from cdrf_bake.io.usd import write_usd

    glb = next(outdir.glob("*.glb"))
    data = glb.read_bytes()
    (n_json,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20:20 + n_json])
    (n_bin,) = struct.unpack_from("<I", data, 20 + n_json)
    blob = data[28 + n_json:28 + n_json + n_bin]
    prim = doc["meshes"][0]["primitives"][0]

    def acc(i):
        a = doc["accessors"][i]
        view = doc["bufferViews"][a["bufferView"]]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[a["type"]]
        dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}[a["componentType"]]
        return np.frombuffer(blob, dtype, a["count"] * width, view.get("byteOffset", 0)).reshape(a["count"], width)

    at = prim["attributes"]
    cdrf = doc["materials"][0]["extras"]["cdrf"]
    curvature_png = (outdir / "curvature.png").read_bytes()
    normal_png = (outdir / "normal.png").read_bytes()
    rows, ihdr = png_rows(outdir / "normal.png")
    uv = acc(at["TEXCOORD_0"]).astype(np.float64)
    asset = ExportAsset(
        acc(at["POSITION"]).astype(np.float64), acc(at["NORMAL"]).astype(np.float64), np.c_[uv[:, 0], 1 - uv[:, 1]],
        acc(prim["indices"]).reshape(-1, 3).astype(np.int64), acc(at["_CURVATURE"]).astype(np.float64),
        scales_m=tuple(cdrf["scales_m"]), sigma0_m=tuple(cdrf["sigma0_m"]), channel_scale=tuple(cdrf["channel_scale"]),
        material=cdrf["material"], textures=dict(cdrf["textures"]), png_decode=tuple(map(tuple, cdrf["png_decode"])),
        lut=cdrf["lut"], name="dragon", tangents=acc(at["TANGENT"]).astype(np.float64),
        normal_map=samples(rows, ihdr) / 65535.0)
    print(f"\n### Assets ({len(asset.faces)} faces, {len(asset.positions)} vertices, both PNGs embedded / "
          f"referenced) [{load()}]\n")
    print("| writer | MB | wall s |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for f in ("curvature.png", "normal.png", "curvature.exr", "lut.exr"):
            (Path(tmp) / f).write_bytes((outdir / f).read_bytes())
        for suffix, write in ((".glb", lambda p: write_gltf(p, asset, curvature_png, None, normal_png)),
                              (".usda", lambda p: write_usd(p, asset)), (".usdc", lambda p: write_usd(p, asset))):
            path = Path(tmp) / f"dragon{suffix}"
            _, wall, _ = best(lambda: write(path), repeat)
            print(f"| {suffix[1:]} | {path.stat().st_size / 1e6:.2f} | {wall:.3f} |", flush=True)


def previous_unit_to_16(x: np.ndarray) -> np.ndarray:
    """The quantization before 2026-12-24 (round 2): whole-image float64 temporaries."""
    return np.rint(np.clip(np.asarray(x, np.float64), 0.0, 1.0) * 65535.0).astype(np.uint16)


def prepare_table(outdir: Path, repeat: int) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from cdrf_bake.io.exr import read_exr
    from cdrf_bake.io.textures import encode_curvature_png, encode_normal_png, write_curvature_exr

    rows, ihdr = png_rows(outdir / "normal.png")
    normal = samples(rows, ihdr) / 65535.0  # (H, W, 3) float64 in [0, 1], as the bake's map
    chans, _ = read_exr(outdir / "curvature.exr")
    image = np.stack([chans[c].astype(np.float32) for c in "RGB"], axis=-1)  # the bake's image is float32
    coverage = chans["A"] > 0.5
    print(f"\n### Texture preparation (the normal map's {normal.shape[0]}^2 x 3 samples; curvature.exr's "
          f"channels) [{load()}]\n")
    print("| step | previous wall s | CPU s | this wall s | CPU s | speed ratio | same output |")
    print("|---|---|---|---|---|---|---|")
    q_old, w0, c0 = best(lambda: previous_unit_to_16(normal), repeat)
    q_new, w1, c1 = best(lambda: textures.unit_to_16(normal), repeat)
    print(f"| quantize (unit_to_16) | {w0:.3f} | {c0:.3f} | {w1:.3f} | {c1:.3f} | {w0 / w1:.2f}x "
          f"| {'yes' if np.array_equal(q_old, q_new) else 'NO'} |", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "a", Path(tmp) / "b"
        a.mkdir(), b.mkdir()

        def serial():
            write_curvature_exr(a / "curvature.exr", image, coverage, (0.004, 0.0025, 0.0015))
            (a / "curvature.png").write_bytes(encode_curvature_png(image, coverage)[0])
            (a / "normal.png").write_bytes(encode_normal_png(normal))

        def beside():  # the export stage's order (cdrf_bake.pipeline.run._export)
            with ThreadPoolExecutor(1) as background:
                done = [background.submit(write_curvature_exr, b / "curvature.exr", image, coverage,
                                          (0.004, 0.0025, 0.0015)),
                        background.submit(lambda: (b / "normal.png").write_bytes(encode_normal_png(normal)))]
                (b / "curvature.png").write_bytes(encode_curvature_png(image, coverage)[0])
                [f.result() for f in done]
        _, w0, c0 = best(serial, repeat)
        _, w1, c1 = best(beside, repeat)
        same = all((a / n).read_bytes() == (b / n).read_bytes() for n in ("curvature.exr", "curvature.png", "normal.png"))
        print(f"| curvature.exr + curvature.png + normal.png: one after the other, this code's encoders / "
              f"EXR and normal.png on a thread beside | {w0:.3f} | {c0:.3f} | {w1:.3f} | {c1:.3f} | {w0 / w1:.2f}x "
              f"| {'yes' if same else 'NO'} |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("outdir", nargs="?", help="a finished bake (default: bake the corpus dragon first)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-png", action="store_true", help="only the EXR, asset and preparation tables")
    a = ap.parse_args()
    print(describe())
    with tempfile.TemporaryDirectory() as tmp:
        outdir = Path(a.outdir) if a.outdir else Path(tmp)
        if not a.outdir:
            print(f"[{load()}] baking {DRAGON.name} ...", flush=True)
            subprocess.run([sys.executable, "-m", "cdrf_bake", "bake", str(DRAGON), "-o", tmp, *BAKE_ARGS],
                           check=True, capture_output=True, cwd=ROOT)
        if not a.skip_png:
            png_table(outdir, a.repeat)
        exr_table(outdir, a.repeat)
        asset_table(outdir, a.repeat)
        prepare_table(outdir, a.repeat)
    print(f"\n[{load()}]")


if __name__ == "__main__":
    main()

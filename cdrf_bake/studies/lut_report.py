"""The LUT's speed/accuracy report (``cdrf-bake lut --report``): size x storage -> max/RMS error, file size, bake time."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cdrf_bake.io.lutfile import write_lut
from cdrf_bake.model.cdrf import Profile, reflectance
from cdrf_bake.model.lut import (
    STORAGES,
    Lut,
    LutOptions,
    bake_generic,
    bake_material,
    exact_fn,
    measure_error,
)

REPORT_SIZES = (32, 64, 128, 256, 512, 1024)


def report(opts: LutOptions = LutOptions(), profile: Profile | None = None, kappa_max: float | None = None,
           sizes: tuple[int, ...] = REPORT_SIZES) -> list[dict]:
    """Measure size x storage -> max/RMS error, file size and bake time.

    One row per (square size, storage).  Errors are those of a bilinear fetch
    of the stored table against the exact model (see measure_error); file
    sizes are of the EXR as written (float, half), and of an 8-bit PNG for
    unorm8; bake time is the time to evaluate the table.
    """
    from cdrf_bake.core.progress import Progress

    reflectance(0.0, 0.1)  # import scipy.special before the first timing
    rows = []
    with Progress("LUT report", len(sizes)) as progress:
        for n in sizes:
            as_float = replace(opts, width=n, height=n, tolerance=None, precision="float")
            lut = bake_generic(as_float, measure=False) if profile is None else \
                bake_material(profile, kappa_max, as_float, measure=False)
            exact = exact_fn(lut.v_axis, lut.v_max, lut.domain, profile)
            for storage in STORAGES:
                rows.append({"size": f"{n}x{n}", "storage": storage, **measure_error(lut.table, exact, storage),
                             "file_bytes": _stored_bytes(lut, storage), "bake_seconds": lut.stats["bake_seconds"]})
            progress.step(f"{n}x{n}")
    return rows


def _stored_bytes(lut: Lut, storage: str) -> int:
    """Size of the table as an EXR (float, half) or an 8-bit PNG (unorm8)."""
    import io
    import tempfile
    from pathlib import Path

    from PIL import Image

    if storage == "unorm8":
        img = np.round(np.clip(lut.table, 0, 1) * 255).astype(np.uint8)
        buf = io.BytesIO()
        Image.fromarray(img[:, :, 0] if img.shape[2] == 1 else img).save(buf, "PNG")
        return len(buf.getvalue())
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "lut.exr"
        write_lut(path, replace(lut, precision=storage))
        return path.stat().st_size


def report_markdown(rows: list[dict], title: str) -> str:
    lines = [f"# {title}", "", "| size | storage | max error | RMS error | file bytes | bake s |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['size']} | {r['storage']} | {r['max_error']:.3g} | {r['rms_error']:.3g} | "
              f"{r['file_bytes']} | {r['bake_seconds']:.3f} |" for r in rows]
    return "\n".join(lines) + "\n"


def report_csv(rows: list[dict]) -> str:
    keys = ["size", "storage", "max_error", "rms_error", "file_bytes", "bake_seconds"]
    return "\n".join([",".join(keys)] + [",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k])
                                                for k in keys) for r in rows]) + "\n"

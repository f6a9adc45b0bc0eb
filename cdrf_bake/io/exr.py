"""OpenEXR reading and writing (the OpenEXR Python bindings, >= 3.3).

Images are (H, W) arrays per channel; row 0 is the first scanline of the file
(OpenEXR's INCREASING_Y line order) and is uploaded as texture row 0, which
both OpenGL and Direct3D address as texture coordinate v = 0.  Outputs are
ZIP compressed and written atomically.  Attributes whose name starts with
``cdrf:`` carry our metadata as plain EXR strings, floats and float vectors,
readable by any EXR client.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cdrf_bake.core.errors import InputError
from cdrf_bake.core.units import PRECISIONS  # noqa: F401  (callers read it here too)
from cdrf_bake.core.files import atomic_path

_DTYPES = {"half": np.float16, "float": np.float32}


def write_exr(path: str | os.PathLike, channels: dict[str, np.ndarray], attributes: dict, precision: str = "half") -> None:
    """Write channels (name -> (H, W) array) with ``attributes`` to ``path``.

    precision: "half" (float16) or "float" (float32) storage for every channel.
    Attribute values may be str, float or a sequence of floats.
    """
    import OpenEXR

    if precision not in PRECISIONS:
        raise InputError(f"precision must be half or float (got {precision!r})")
    dtype = _DTYPES[precision]
    data = {name: np.ascontiguousarray(np.asarray(a), dtype=dtype) for name, a in channels.items()}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in attributes.items():
        if isinstance(value, (list, tuple, np.ndarray)):
            value = [float(v) for v in value]
        elif isinstance(value, (int, float, np.floating)) and not isinstance(value, bool):
            value = float(value)
        header[key] = value
    with atomic_path(path) as tmp:
        OpenEXR.File(header, data).write(str(tmp))


def read_exr(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """Read every channel of an EXR as (H, W) arrays and its header dict."""
    import OpenEXR

    p = Path(path)
    if not p.is_file():
        raise InputError(f"cannot read {p}: no such file")
    try:
        f = OpenEXR.File(str(p), separate_channels=True)
    except Exception as e:  # the bindings raise bare RuntimeError on any corruption
        raise InputError(f"cannot read {p}: not a valid OpenEXR file ({e})") from None
    return {name: ch.pixels for name, ch in f.channels().items()}, dict(f.header())

"""GL plumbing shared by the reference renderer and the asset preview: shader sources from
``shaders/``, programs, the LUT texture, uniforms and float framebuffer readback.

Conventions
-----------
* Shader sources are files in ``shaders/`` (:func:`cdrf_bake.core.files.shader_dir`).
  :func:`shader_text` fills their brace tokens (``{snippet}``, ``{w}``...: a lower-case name in
  braces, as in the ``.in`` templates) in one pass; a variant is chosen by a token in a
  ``#define`` line that the file's ``#if`` blocks test, so every variant's code is in the file.
* LUTs (:func:`lut_texture`): ``lut.table`` row 0 is texture row 0 (t near 0), stored as
  half ('f2') or float ('f4') as ``lut.precision`` says, LINEAR filtering, clamp-to-edge,
  no mipmaps: the sampling :mod:`cdrf_bake.model.lut` documents and
  :func:`cdrf_bake.model.lut.sample_bilinear` emulates.
* Readback (:func:`read_rgba32f`): (H, W, 4) float32 exactly as the framebuffer holds it,
  row 0 = the framebuffer's bottom row (GL's lower-left origin); callers that want an
  ordinary image (row 0 at the top) flip it.
"""

from __future__ import annotations

import re

import numpy as np

from cdrf_bake.core.errors import InputError, ShaderError
from cdrf_bake.core.files import shader_source
from cdrf_bake.model.lut import Lut

_TOKEN = re.compile(r"\{([a-z_]+)\}")


def shader_text(name: str, **values) -> str:
    """The text of ``shaders/NAME`` with every ``{key}`` token replaced by ``str(values[key])``.

    One pass, so a value (e.g. the generated snippet) is never scanned for tokens itself.
    A token without a value, or a value without a token, is a bug here: AssertionError.
    """
    text = shader_source(name)
    found = set(_TOKEN.findall(text))
    if found != set(values):
        raise AssertionError(f"shaders/{name}: tokens {sorted(found)}, values for {sorted(values)}")
    return _TOKEN.sub(lambda m: str(values[m.group(1)]), text)


def program(ctx, vertex: str, fragment: str, what: str = "the shader"):
    """Link a moderngl program; a compile or link error is a ShaderError quoting the driver."""
    import moderngl

    try:
        return ctx.program(vertex_shader=vertex, fragment_shader=fragment)
    except moderngl.Error as e:
        raise ShaderError(f"GL rejected {what}:\n{e}") from None


def set_uniforms(prog, values: dict) -> None:
    """Set the uniforms ``prog`` has; GL drops those a variant does not read, so skip them."""
    for name, value in values.items():
        if name in prog:
            prog[name].value = value


def lut_texture(ctx, lut: Lut):
    """Upload ``lut.table`` as a LINEAR, clamp-to-edge, mipmap-free texture; row 0 is texture row 0."""
    h, w, c = lut.table.shape
    if c not in (1, 3):
        raise InputError(f"a LUT has 1 or 3 channels (got {c})")
    dtype = {"half": "f2", "float": "f4"}[lut.precision]
    data = np.ascontiguousarray(lut.table.astype(np.float16 if dtype == "f2" else np.float32))
    return linear_clamp(ctx.texture((w, h), c, data.tobytes(), dtype=dtype, alignment=1))


def linear_clamp(tex):
    """``tex`` with LINEAR min/mag filtering and clamp-to-edge on both axes (no mipmaps)."""
    import moderngl

    tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    tex.repeat_x = tex.repeat_y = False
    return tex


def read_rgba32f(fbo, size: tuple[int, int], attachment: int = 0) -> np.ndarray:
    """(H, W, 4) float32 copy of colour ``attachment`` of ``fbo`` (W x H = size), row 0 at the bottom."""
    w, h = size
    data = fbo.read(components=4, dtype="f4", attachment=attachment, alignment=1)
    return np.frombuffer(data, np.float32).reshape(h, w, 4).copy()

"""The CDRF under a prefiltered environment map: a chain of blurred lat-long levels in one texture.

Level ``i`` of the chain is the environment convolved with the CDRF kernel at ``sigma_i``
(cdrf_bake.model.ambient_reference.convolve at the level's texel directions), so a shader reads
``E(n, sigma) = int L(omega) f(angle(n, omega), sigma) domega`` with two bilinear fetches per
channel and a linear blend between the two levels around ``sigma`` -- the engine's prefiltered mip
chain, but blurred by the CDRF's kernel instead of a specular lobe (a GGX chain cannot stand in:
docs/model.md, "Under a prefiltered environment map").

Levels (:func:`level_sigmas`): uniform in ``log(1 + sigma / KNEE)``, ``sigma_0 = 0`` and
``sigma_(LEVELS-1) = SIGMA_MAX``; a sigma maps to the continuous level
``(LEVELS - 1) log(1 + min(sigma, SIGMA_MAX) / KNEE) / log(1 + SIGMA_MAX / KNEE)``
(:func:`level_of`), which the shader computes too.  The spacing was chosen by measurement
(docs/model.md): ``E`` bends fastest in sigma below about 2 (a light near the terminator, and the
line kernel's loss past pi), and as ``1 / sigma`` beyond; with 31 levels and KNEE = 0.2 the blend
between neighbouring levels errs by at most 0.73 % of the mean (RMS 0.23 %) on sun-lit studio maps,
against 3.9 % for levels uniform in ``sqrt(sigma)``.  The whole lookup against the brute force at
full resolution: :data:`STATED_ERROR` (docs/model.md has the table).
Beyond SIGMA_MAX the last level is used; in the line domain it is scaled by ``SIGMA_MAX / sigma``
(there ``f -> 2 / (sigma sqrt(2 pi))``, so ``E sigma`` has converged), in the circle domain it is
the converged value itself.

Texture layout (:func:`layout`; ``h`` = level rows, ``w = 2 h``): one 2-D float texture of
``(w + 2)`` x ``LEVELS (h + 2)`` texels, RGB.  Level ``i`` occupies rows ``i (h + 2)`` to
``i (h + 2) + h + 1``: a guard row (a copy of the level's first row), the level's ``h`` rows
(sh.py's lat-long layout: first row +Y, column c at longitude ``2 pi (c + 0.5) / w - pi`` from +X
towards +Z), and a guard row (a copy of its last).  Column 0 is a copy of the level's last column and
column ``w + 1`` of its first.  A direction's texel coordinate within a level then lies in
``[1, w + 1] x [1, h + 1]``, within half a texel of the guards, so bilinear filtering never reads
another level, the seam wraps with either a clamp or a repeat sampler, and the poles clamp.  Row 0
of the array is the texture's row 0 (v = 0 in OpenGL and Direct3D alike; the EXR's first
scanline).  Sampler: LINEAR, no mipmaps.

Sampling (:func:`texcoord`, :func:`sample`): the numpy mirror of shaders/cdrf_ambient_env.in,
the same formulas and the same bilinear weights, so a GPU render can be checked pixel by pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdrf_bake.model.cdrf import DOMAINS

SIGMA_MAX = 50.0        # radians: the study's range; beyond it, the tail rule above
LEVELS = 31             # blurred levels: LEVELS (LEVEL_HEIGHT + 2) = 2046 rows, within GL ES 3.0's 2048
KNEE = 0.2              # radians: levels are uniform in log(1 + sigma / KNEE)
LEVEL_HEIGHT = 64       # rows per level; width 2 x
SOURCE_HEIGHT = 256     # the map is averaged down to at most this many rows before convolving
_TINY = 1e-30           # sigma floor of the line tail's division (a float32 normal number)


@dataclass(frozen=True)
class EnvChainOptions:
    """levels, height (rows per level), sigma_max (radians), domain ("line" | "circle"),
    source_height: the map is averaged (ambient_reference.downsample) to at most this many rows
    before the convolution; the shader snippet assumes the defaults of the first three."""

    levels: int = LEVELS
    height: int = LEVEL_HEIGHT
    sigma_max: float = SIGMA_MAX
    domain: str = "line"
    source_height: int = SOURCE_HEIGHT


@dataclass(frozen=True)
class EnvChain:
    """texture: (levels (h + 2), 2 h + 2, C) float32 in the layout of the module docstring;
    sigmas: (levels,) radians; source_shape: (H, W) of the map given; factor: its downsampling."""

    texture: np.ndarray
    sigmas: np.ndarray
    options: EnvChainOptions
    source_shape: tuple[int, int]
    factor: int = 1

    def level(self, i: int) -> np.ndarray:
        """Level ``i`` without its guards: (h, 2 h, C)."""
        h = self.options.height
        base = i * (h + 2)
        return self.texture[base + 1: base + 1 + h, 1: 2 * h + 1]

    def attributes(self) -> dict:
        """The EXR attributes that describe the chain (cdrf:* names, plain strings and floats)."""
        o = self.options
        return {
            "cdrf:kind": "ambient_env_chain",
            "cdrf:domain": o.domain,
            "cdrf:levels": float(o.levels),
            "cdrf:level_height": float(o.height),
            "cdrf:level_width": float(2 * o.height),
            "cdrf:sigma_max": float(o.sigma_max),
            "cdrf:knee": float(KNEE),
            "cdrf:sigma": [float(s) for s in self.sigmas],
            "cdrf:level_of_sigma": f"(levels - 1) * log(1 + min(sigma, sigma_max) / {KNEE}) / log(1 + sigma_max / {KNEE})",
            "cdrf:layout": ("level i: rows i*(h+2) .. i*(h+2)+h+1 = guard, h lat-long rows (first +Y), guard; "
                            "columns: guard (copy of last), 2h columns (longitude from -pi, +X towards +Z), "
                            "guard (copy of first)"),
            "cdrf:tail": "line: last level * sigma_max / sigma beyond sigma_max; circle: last level",
            "cdrf:source_size": [float(s) for s in self.source_shape],
        }


def level_sigmas(levels: int = LEVELS, sigma_max: float = SIGMA_MAX) -> np.ndarray:
    """``sigma_i = KNEE ((1 + sigma_max / KNEE)^(i / (levels - 1)) - 1)``: (levels,) radians, from 0
    to sigma_max (both exactly)."""
    out = KNEE * np.expm1(np.log1p(sigma_max / KNEE) * np.arange(levels) / (levels - 1.0))
    out[0], out[-1] = 0.0, sigma_max
    return out


def level_of(sigma, levels: int = LEVELS, sigma_max: float = SIGMA_MAX) -> np.ndarray:
    """The continuous level of ``sigma`` (radians): ``(levels - 1) log(1 + s / KNEE) / log(1 +
    sigma_max / KNEE)`` with ``s = clamp(sigma, 0, sigma_max)``, the inverse of :func:`level_sigmas`."""
    s = np.clip(np.asarray(sigma, dtype=np.float64), 0.0, sigma_max)
    return (levels - 1) * np.log1p(s / KNEE) / np.log1p(sigma_max / KNEE)


def layout(levels: int = LEVELS, height: int = LEVEL_HEIGHT) -> tuple[int, int]:
    """(rows, columns) of the chain's texture."""
    return levels * (height + 2), 2 * height + 2


def check_map(image) -> np.ndarray:
    """A lat-long radiance map as (H, W, C) float64; InputError unless it is 2:1, finite and >= 0."""
    from cdrf_bake.core.errors import InputError

    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 3) or img.shape[0] < 2:
        raise InputError(f"an environment map must be (H, 2H) with 1 or 3 channels (got shape {img.shape})")
    if img.shape[1] != 2 * img.shape[0]:
        raise InputError(f"an environment map must be latitude-longitude, twice as wide as high "
                         f"(got {img.shape[1]} x {img.shape[0]})")
    img = img.astype(np.float64)
    bad = ~np.isfinite(img)
    if bad.any():
        raise InputError(f"the environment map has {int(bad.any(axis=2).sum())} pixels with NaN or infinite radiance")
    if (img < 0).any():
        raise InputError(f"the environment map has {int((img < 0).any(axis=2).sum())} pixels with negative radiance "
                         f"(down to {img.min():.3g}); clamp them to 0 first")
    return img


def _check_options(opts: EnvChainOptions) -> None:
    from cdrf_bake.core.errors import InputError

    if opts.domain not in DOMAINS:
        raise InputError(f"domain must be one of {', '.join(DOMAINS)} (got {opts.domain!r})")
    if not (2 <= opts.levels <= 256 and 2 <= opts.height <= 512 and 1 <= opts.source_height):
        raise InputError(f"an environment chain needs 2-256 levels of 2-512 rows (got {opts.levels}, {opts.height})")
    if not (np.isfinite(opts.sigma_max) and opts.sigma_max > 0):
        raise InputError(f"sigma_max must be finite and > 0 (got {opts.sigma_max})")


def source_factor(height: int, source_height: int) -> int:
    """The largest power-of-two divisor of ``height`` that brings it to ``source_height`` rows or
    fewer (1 when it already is, or when no power of two divides it far enough)."""
    factor = 1
    while height // factor > source_height and height % (2 * factor) == 0:
        factor *= 2
    return factor


def build_chain(image, opts: EnvChainOptions = EnvChainOptions()) -> EnvChain:
    """The chain of a lat-long map (H, 2H) or (H, 2H, C), linear radiance: see the module docstring.

    Each level is ambient_reference.convolve's sum over every pixel of the map (averaged down to at
    most ``opts.source_height`` rows first) at the level's texel directions, computed as in
    :func:`convolve_level`.  About 1 s per level of 64 x 128 from a 256 x 512 map.
    """
    from cdrf_bake.model import ambient_reference

    img = check_map(image)
    _check_options(opts)
    factor = source_factor(img.shape[0], opts.source_height)
    src = ambient_reference.downsample(img, factor) if factor > 1 else img
    h = opts.height
    sigmas = level_sigmas(opts.levels, opts.sigma_max)
    tex = np.zeros(layout(opts.levels, h) + (img.shape[2],), np.float32)
    for i, s in enumerate(sigmas):
        tex[i * (h + 2): (i + 1) * (h + 2)] = _guarded(convolve_level(src, h, s, opts.domain))
    return EnvChain(tex, sigmas, opts, img.shape[:2], factor)


def convolve_level(image, height: int, sigma: float, domain: str = "line") -> np.ndarray:
    """``ambient_reference.convolve`` of a lat-long ``image`` (H, W, C) at the texel directions of
    an (height, 2 height) lat-long level: (height, 2 height, C) float64.

    The same sum, taken along longitude as a circular correlation: the angle between a level texel
    and a pixel depends on their rows and the difference of their longitudes only.  Level column j
    sits ``j W / w = m_j + q_j / w`` pixel columns from column 0, so for each distinct remainder
    q_j (one when w divides W, ``w / gcd(w, W)`` in general) the kernel is tabulated once for a
    level column at that sub-pixel offset (height x H x W values instead of height x w x H x W) and
    the sum over pixel columns is an FFT; column j is the correlation's entry m_j.  It equals
    convolve to rounding (tests/test_ambient_env.py).
    """
    from cdrf_bake.model import ambient_reference
    from cdrf_bake.model.sh import equirect_directions

    img = np.asarray(image, dtype=np.float64)
    big_h, big_w, c = img.shape
    w = 2 * height
    first = equirect_directions(height, w)[0][:, 0]                          # (height, 3), column 0
    theta, f = ambient_reference.kernel_table(sigma, domain)
    src, omega = equirect_directions(big_h, big_w)
    light = np.fft.rfft(img * omega[..., None], axis=1)                      # (H, K, C)
    shift, rem = np.divmod(np.arange(w) * big_w, w)
    out = np.zeros((height, w, c))
    for q in np.unique(rem):
        cols = np.flatnonzero(rem == q)
        a = 2 * np.pi * q / (w * big_w)                                      # longitude offset, +X towards +Z
        dirs = np.stack([first[:, 0] * np.cos(a) - first[:, 2] * np.sin(a), first[:, 1],
                         first[:, 0] * np.sin(a) + first[:, 2] * np.cos(a)], axis=-1)
        spectrum = np.zeros((height, light.shape[1], c), complex)
        for r in range(height):                                              # one level row at a time
            k = np.interp(np.arccos(np.clip(src @ dirs[r], -1.0, 1.0)), theta, f)   # (H, W)
            spectrum[r] = np.einsum("hk,hkc->kc", np.conj(np.fft.rfft(k, axis=1)), light)
        out[:, cols] = np.fft.irfft(spectrum, n=big_w, axis=1)[:, shift[cols]]
    return out


def _guarded(level: np.ndarray) -> np.ndarray:
    """(h, w, C) -> (h + 2, w + 2, C): the guard rows repeat the edge rows, the guard columns wrap."""
    rows = np.concatenate([level[:1], level, level[-1:]], axis=0)
    return np.concatenate([rows[:, -1:], rows, rows[:, :1]], axis=1)


def texcoord(normals, level, levels: int = LEVELS, height: int = LEVEL_HEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """Texture coordinates (u, v) in [0, 1] of unit ``normals`` (..., 3) in (integer) ``level``.

    As the shader computes them, with acos only (GLSL and HLSL spell atan2 differently): longitude
    ``phi = +-acos(x / |(x, z)|)``, the sign of z (+ at z = 0; phi = pi / 2 at the poles), and
    colatitude ``acos(y)``; the texel coordinate within the level is ``1 + w (phi + pi) / 2 pi``
    across and ``1 + h colatitude / pi`` down from the level's first (guard) row.
    """
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    rows, cols = layout(levels, height)
    w = 2 * height
    rxz = np.hypot(x, z)
    phi = np.arccos(np.clip(x / np.maximum(rxz, _TINY), -1.0, 1.0))
    phi = np.where(z < 0, -phi, phi)
    tx = 1.0 + w * (phi / (2 * np.pi) + 0.5)
    ty = np.asarray(level) * (height + 2) + 1.0 + height * np.arccos(np.clip(y, -1.0, 1.0)) / np.pi
    return tx / cols, ty / rows


def bilinear(texture: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """GL's LINEAR fetch of ``texture`` (rows, cols, C) at (u, v), clamp-to-edge: (..., C) float64."""
    rows, cols = texture.shape[:2]
    x = np.clip(np.asarray(u) * cols - 0.5, 0.0, cols - 1.0)
    y = np.clip(np.asarray(v) * rows - 0.5, 0.0, rows - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), cols - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), rows - 2)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    t = texture.astype(np.float64)
    top = t[y0, x0] * (1 - fx) + t[y0, x0 + 1] * fx
    bottom = t[y0 + 1, x0] * (1 - fx) + t[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def sample(chain: EnvChain, normals, sigma) -> np.ndarray:
    """The shader's lookup in numpy: E(n, sigma) for (N, 3) unit normals, (N, C) float64.

    sigma: radians, >= 0: a scalar, one per channel (C,) or per normal and channel (N, C) (the
    shader's vec3), as numpy broadcasts it to (N, C).
    """
    o = chain.options
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    c = chain.texture.shape[2]
    s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n.shape[0], c))
    x = level_of(s, o.levels, o.sigma_max)
    i0 = np.minimum(np.floor(x), o.levels - 2)
    t = x - i0
    out = np.zeros((n.shape[0], c))
    for ch in range(c):
        lo = bilinear(chain.texture, *texcoord(n, i0[:, ch], o.levels, o.height))[:, ch]
        hi = bilinear(chain.texture, *texcoord(n, i0[:, ch] + 1, o.levels, o.height))[:, ch]
        out[:, ch] = lo + (hi - lo) * t[:, ch]
    return out * tail(s, o.sigma_max, o.domain)


def tail(sigma, sigma_max: float = SIGMA_MAX, domain: str = "line") -> np.ndarray:
    """The factor on the last level beyond sigma_max: ``min(1, sigma_max / sigma)`` (line), 1 (circle)."""
    s = np.asarray(sigma, dtype=np.float64)
    if domain == "circle":
        return np.ones_like(s)
    return np.minimum(1.0, sigma_max / np.maximum(s, _TINY))


#: the stated errors of the chain's lookup against ambient_reference.convolve at full resolution
#: (scripts/env_chain_error.py; docs/model.md): max and RMS over normals and sigma in [0, SIGMA_MAX],
#: relative to the mean of the reference over the normals at each sigma and channel
STATED_ERROR = {"max": 0.011, "rms": 0.0021}
STATED_ERROR_TEXT = ("max 1.1 %, RMS 0.21 % of the mean over 8 studio HDRIs, random normals, sigma in [0, 50] "
                     "(0.2 % past it)")


def template_values(domain: str = "line") -> dict:
    """The values of shaders/cdrf_ambient_env.in's tokens: the default chain's layout and the tail."""
    from cdrf_bake.model.analytic import literal

    if domain not in DOMAINS:
        from cdrf_bake.core.errors import InputError

        raise InputError(f"domain must be one of {', '.join(DOMAINS)} (got {domain!r})")
    line = domain == "line"
    return {
        "ENV_LEVELS": literal(LEVELS), "ENV_W": literal(2 * LEVEL_HEIGHT), "ENV_H": literal(LEVEL_HEIGHT),
        "ENV_LEVELS_INT": LEVELS, "ENV_W_INT": 2 * LEVEL_HEIGHT, "ENV_H_INT": LEVEL_HEIGHT,
        "ENV_SIGMA_MAX": literal(SIGMA_MAX), "ENV_KNEE": literal(KNEE), "ENV_DOMAIN": domain,
        "ENV_TAIL": f"min(@vec3(1.0, 1.0, 1.0), {literal(SIGMA_MAX)} / max(sigma, @vec3(1e-30, 1e-30, 1e-30)))"
                    if line else "1.0",
        "ENV_TAIL_NOTE": "Beyond SIGMA_MAX: the last level times SIGMA_MAX / sigma (line: E sigma has converged)."
                         if line else "Beyond SIGMA_MAX: the last level (circle: E has converged).",
        "ENV_ERROR": STATED_ERROR_TEXT,
    }

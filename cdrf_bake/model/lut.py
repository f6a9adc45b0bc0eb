"""The 2D CDRF lookup table: bake, measure, size to a tolerance, write and read.

Axes (documented for clients that read the EXR without our code):

* a_u = (n.l + 1) / 2 maps n.l in [-1, 1] linearly to [0, 1], along the image
  width W.  a_v = sigma / sigma_max (generic table, channel Y) or
  |kappa| / kappa_max (material table, channels R, G, B), along the height H.
* Texel centres sit at texture coordinates (i + 0.5) / W and (j + 0.5) / H.
  The table is sampled so that its outermost texel centres are the ends of
  each range: texel i holds f at a_u = i / (W - 1) (n.l = -1 + 2 i / (W - 1)),
  row j holds a_v = j / (H - 1).  A shader therefore fetches at

      s = (a_u * (W - 1) + 0.5) / W,   t = (a_v * (H - 1) + 0.5) / H

  and bilinear sampling with clamp-to-edge reproduces f exactly at every
  texel centre, including n.l = -1, n.l = 1, sigma = 0 (the Lambert row) and
  sigma_max; between centres it interpolates.  (Holding the edge texels of a
  table sampled at a = (i + 0.5) / W instead costs 8.6e-3 at n.l = -1 for a
  256 x 256 table, three times the interior error: measured, see docs/lut.md.)
* Image row 0 (the first scanline of the EXR) is a_v = 0.  It is uploaded as
  texture row 0, which OpenGL and Direct3D both address as t near 0, so no
  flip is needed in either API.  Past v_max the fetch clamps to the last row.

The error left by interpolation and storage rounding is measured by
:func:`measure_error`, which emulates the GPU's bilinear fetch on the stored
(quantized) values.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from cdrf_bake import __version__
from cdrf_bake.core.errors import InputError
from cdrf_bake.core.units import PRECISIONS
from cdrf_bake.model.cdrf import DOMAINS, Profile, reflectance_ndl

STORAGES = ("float", "half", "unorm8")
SIZE_LADDER = (16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048, 3072, 4096)
MAX_SIZE = 4096  # the error measurement of larger tables needs gigabytes
DEFAULT_KAPPA_MAX = 1000.0  # 1/m, material tables: down to a 1 mm radius
# Largest rounding error of each storage for values in [0, 1].
QUANTIZATION_ERROR = {"float": 2.0**-25, "half": 2.0**-12, "unorm8": 0.5 / 255}


SIGMA_MAX_RANGE = (1e-9, 1e9)  # radians: a float32 v_max the shaders can divide by, far past any blur

@dataclass(frozen=True)
class LutOptions:
    """Options of the LUT stage; the CLI reads its defaults from here.

    width, height: texels along n.l and along sigma (or curvature).
    sigma_max: top of the sigma axis, radians (generic table).
    domain: "line" or "circle" (see cdrf_bake.model.cdrf).
    precision: "half" or "float" storage in the EXR.
    tolerance: if set, choose the smallest size whose measured max error
        (bilinear interpolation plus storage rounding) is at most this.
    """

    width: int = 512   # same texels as 256 x 256, 30 % less error: the error lives along n.l
    height: int = 128
    sigma_max: float = 3.0
    domain: str = "line"
    precision: str = "half"
    tolerance: float | None = None

    def validate(self) -> "LutOptions":
        for name in ("width", "height"):
            n = getattr(self, name)
            if not (isinstance(n, (int, np.integer)) and 2 <= n <= MAX_SIZE):
                raise InputError(f"LUT {name} must be an integer from 2 to {MAX_SIZE} (got {n})")
        lo, hi = SIGMA_MAX_RANGE
        if not (np.isfinite(self.sigma_max) and lo <= self.sigma_max <= hi):
            raise InputError(f"--sigma-max must be from {lo:g} to {hi:g} radians (got {self.sigma_max}): the "
                             "table stores it as a 32-bit float and indexes by sigma / sigma_max")
        if self.domain not in DOMAINS:
            raise InputError(f"--domain must be line or circle (got {self.domain!r})")
        if self.precision not in PRECISIONS:
            raise InputError(f"--precision must be half or float (got {self.precision!r})")
        if self.tolerance is not None:
            floor = QUANTIZATION_ERROR[self.precision]
            if not (np.isfinite(self.tolerance) and self.tolerance > floor):
                raise InputError(
                    f"--tolerance must be above the {self.precision} storage floor {floor:.2g}"
                    + (" (use --precision float)" if self.precision == "half" else "")
                )
        return self


@dataclass(frozen=True)
class Lut:
    """A baked table and everything a shader or client needs to index it.

    table: (H, W, C) float64, f at the texel centres (C = 1 for Y, 3 for RGB).
    v_axis: "sigma" (generic, radians) or "curvature" (material, 1/m).
    v_max: top of the v axis (sigma_max in radians, or kappa_max in 1/m),
        rounded to float32 so the file, the shader constants and the table agree.
    sigma0_m: per-channel sigma0 in metres (single-Gaussian material), or None.
    profile: the material model of a material table (a cdrf.Profile, a burley.BurleyProfile: anything with
        reflectance(theta, kappa, domain) and to_dict()), or None.
    stats: measured errors and timings.
    """

    table: np.ndarray
    v_axis: str
    v_max: float
    domain: str
    precision: str
    sigma0_m: tuple[float, ...] | None = None
    profile: Profile | None = None
    stats: dict = field(default_factory=dict)

    @property
    def width(self) -> int:
        return self.table.shape[1]

    @property
    def height(self) -> int:
        return self.table.shape[0]

    @property
    def channels(self) -> tuple[str, ...]:
        return ("Y",) if self.table.shape[2] == 1 else ("R", "G", "B")

    def attributes(self) -> dict:
        """The EXR header attributes (see the module docstring)."""
        attrs = {
            "cdrf:u_axis": "n_dot_l",
            "cdrf:u_map": "texel i holds n_dot_l = -1 + 2 i / (W - 1); fetch at s = ((n_dot_l + 1) / 2 * (W - 1) + 0.5) / W",
            "cdrf:v_axis": self.v_axis,
            "cdrf:v_map": "row j holds "
            + ("sigma" if self.v_axis == "sigma" else "|curvature|")
            + " = v_max * j / (H - 1); fetch at t = (a * (H - 1) + 0.5) / H; row 0 is 0",
            "cdrf:v_max": self.v_max,
            "cdrf:v_units": "rad" if self.v_axis == "sigma" else "1/m",
            "cdrf:domain": self.domain,
            "cdrf:version": __version__,
        }
        if self.sigma0_m is not None:
            attrs["cdrf:sigma0_m"] = list(self.sigma0_m)
        if self.profile is not None:
            attrs["cdrf:profile"] = self.profile.name
            # the whole material model (any kind: Gaussians, Burley), read back by io.lutfile.read_lut
            attrs["cdrf:profile_model"] = json.dumps(self.profile.to_dict(), sort_keys=True)
        if isinstance(self.profile, Profile):  # its Gaussians also as numbers, for clients without JSON
            attrs["cdrf:profile_sigmas_m"] = list(self.profile.sigmas_m)
            for c, row in zip("rgb", self.profile.weights):
                attrs[f"cdrf:profile_weights_{c}"] = list(row)
            if self.profile.albedo_kappa:
                attrs["cdrf:profile_albedo_kappa_per_m"] = list(self.profile.albedo_kappa)
                for c, row in zip("rgb", self.profile.albedo):
                    attrs[f"cdrf:profile_albedo_{c}"] = list(row)
        return attrs


# --- axes and exact values -------------------------------------------------

def nodes(n: int) -> np.ndarray:
    """(n,) axis values a in [0, 1] held by the n texels: i / (n - 1)."""
    return np.arange(n) / (n - 1)


def to_texcoord(a: np.ndarray, n: int) -> np.ndarray:
    """Texture coordinate at which to fetch axis value a from n texels."""
    return (np.asarray(a, float) * (n - 1) + 0.5) / n


def exact_fn(v_axis: str, v_max: float, domain: str, profile: Profile | None = None) -> Callable:
    """f(a_u, a_v) -> (len(a_v), len(a_u), C) exact values on a grid of axis values."""
    def generic(u, v):
        return reflectance_ndl(2 * u[None, :] - 1, v[:, None] * v_max, domain)[..., None]

    def material(u, v):
        theta = np.arccos(np.clip(2 * u[None, :] - 1, -1, 1))
        return profile.reflectance(theta, v[:, None] * v_max, domain)

    return generic if v_axis == "sigma" else material


def quantize(table: np.ndarray, storage: str) -> np.ndarray:
    """The values a GPU reads back from ``storage`` (float, half or unorm8), as float64."""
    if storage == "float":
        return table.astype(np.float32).astype(np.float64)
    if storage == "half":
        return table.astype(np.float16).astype(np.float64)
    if storage == "unorm8":
        return np.round(np.clip(table, 0, 1) * 255) / 255
    raise InputError(f"unknown storage {storage!r}")


def sample_bilinear(table: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """GPU-style bilinear fetch with clamp-to-edge on the grid u (Nu,) x v (Nv,).

    table: (H, W, C).  Returns (Nv, Nu, C).
    """
    H, W = table.shape[:2]

    def weights(coord, n):
        x = coord * n - 0.5
        i0 = np.floor(x)
        a = x - i0
        i0 = i0.astype(np.int64)
        return np.clip(i0, 0, n - 1), np.clip(i0 + 1, 0, n - 1), a

    i0, i1, a = weights(np.asarray(u, float), W)
    j0, j1, b = weights(np.asarray(v, float), H)
    rows = table[:, i0] * (1 - a)[None, :, None] + table[:, i1] * a[None, :, None]
    return rows[j0] * (1 - b)[:, None, None] + rows[j1] * b[:, None, None]


def check_grid(n: int) -> np.ndarray:
    """Axis values where errors are measured along an axis of n texels.

    Every texel centre (both ends included), every midpoint between centres
    and the quarter points: 4(n - 1) + 1 samples, 2(n - 1) + 1 above 1024
    texels to bound the cost.
    """
    m = 4 * (n - 1) if n <= 1024 else 2 * (n - 1)
    return np.arange(m + 1) / m


def measure_error(table: np.ndarray, exact: Callable, storage: str) -> dict:
    """Max and RMS abs error of the bilinear fetch of ``table`` stored as ``storage``."""
    H, W = table.shape[:2]
    a_u, a_v = check_grid(W), check_grid(H)
    fetched = sample_bilinear(quantize(table, storage), to_texcoord(a_u, W), to_texcoord(a_v, H))
    err = np.abs(fetched - exact(a_u, a_v))
    return {"max_error": float(err.max()), "rms_error": float(np.sqrt(np.mean(err**2)))}


# --- baking ---------------------------------------------------------------

def _bake(opts: LutOptions, v_axis: str, v_max: float, profile: Profile | None, measure: bool) -> Lut:
    """Evaluate the table (sized to opts.tolerance if set) and measure its error."""
    exact = exact_fn(v_axis, v_max, opts.domain, profile)
    search = None
    if opts.tolerance is not None:
        w, h, search = choose_size(exact, opts.tolerance, opts.precision)
        opts = replace(opts, width=w, height=h)
    t0 = time.perf_counter()
    table = exact(nodes(opts.width), nodes(opts.height))
    stats = {"bake_seconds": time.perf_counter() - t0}
    if search is not None:
        stats.update(search.pop("measured"), tolerance=opts.tolerance, size_search=search)
    elif measure:
        stats.update(measure_error(table, exact, opts.precision))
    single = isinstance(profile, Profile) and profile.is_single and np.array_equal(profile.weights, np.eye(3))
    return Lut(table, v_axis, v_max, opts.domain, opts.precision,
               tuple(profile.sigmas_m) if single else None, profile, stats)


def bake_generic(opts: LutOptions = LutOptions(), measure: bool = True) -> Lut:
    """The material-independent table f(n.l, sigma), channel Y.

    measure: also measure its error (stats max_error, rms_error).
    """
    opts.validate()
    return _bake(opts, "sigma", float(np.float32(opts.sigma_max)), None, measure)


def bake_material(profile: Profile, kappa_max: float = DEFAULT_KAPPA_MAX, opts: LutOptions = LutOptions(),
                  measure: bool = True) -> Lut:
    """The RGB table of one material, indexed by (n.l, |kappa| / kappa_max).

    kappa_max: largest |curvature| the table covers, 1/m (default: a 1 mm radius).
    """
    opts.validate()
    if not (np.isfinite(kappa_max) and kappa_max > 0):
        raise InputError(f"kappa_max must be a positive curvature in 1/m (got {kappa_max})")
    return _bake(opts, "curvature", float(np.float32(kappa_max)), profile, measure)


# --- sizing to a tolerance -------------------------------------------------

def choose_size(exact: Callable, tolerance: float, precision: str) -> tuple[int, int, dict]:
    """Least-area (W, H) from SIZE_LADDER whose measured max error is <= tolerance.

    The one-axis errors (interpolating along u alone, or v alone) bound the
    sizes from below: no width whose u-error exceeds the tolerance can pass.
    From the smallest feasible width upwards, heights are tried in ascending
    order with the full 2D measurement of :func:`measure_error` (the same one
    reported for the result) until one passes or the area cannot beat the best
    found.  The ladder is geometric, so the cost is a few times that of the
    final measurement.  Returns (W, H, search record); the record's
    "measured" holds the winner's measure_error, so it is not measured twice.
    """
    ladder = list(SIZE_LADDER)
    floor = QUANTIZATION_ERROR[precision]
    w_min = _smallest_passing(ladder, lambda n: _axis_error(exact, n, 0) + floor <= tolerance)
    h_min = _smallest_passing(ladder, lambda n: _axis_error(exact, n, 1) + floor <= tolerance)
    if w_min is None or h_min is None:
        raise InputError(f"no LUT up to {ladder[-1]}x{ladder[-1]} reaches --tolerance {tolerance:g}; raise it")
    tried: list[dict] = []
    best = None  # (area, w, h, measurement)
    for w in ladder[ladder.index(w_min):]:
        if best is not None and w * h_min >= best[0]:
            break
        for h in ladder[ladder.index(h_min):]:
            if best is not None and w * h >= best[0]:
                break
            measured = measure_error(exact(nodes(w), nodes(h)), exact, precision)
            tried.append({"size": f"{w}x{h}", "max_error": measured["max_error"]})
            if measured["max_error"] <= tolerance:
                best = (w * h, w, h, measured)
                break
    if best is None:
        raise InputError(f"no LUT up to {ladder[-1]}x{ladder[-1]} reaches --tolerance {tolerance:g}; raise it")
    return best[1], best[2], {"tried": tried, "measured": best[3]}


def _smallest_passing(ladder: list[int], passes: Callable[[int], bool]) -> int | None:
    for n in ladder:
        if passes(n):
            return n
    return None


def _axis_error(exact: Callable, n: int, axis: int) -> float:
    """Max error of interpolating along one axis only, the other axis exact.

    A lower bound on the 2D error of any table with n texels on that axis
    (up to the sampling of the other axis, 257 values including both ends).
    """
    cross = check_grid(65)
    grid, centres = check_grid(n), nodes(n)
    if axis == 0:
        approx = _interp_1d(exact(centres, cross), grid, axis=1)
        ref = exact(grid, cross)
    else:
        approx = _interp_1d(exact(cross, centres), grid, axis=0)
        ref = exact(cross, grid)
    return float(np.abs(approx - ref).max())


def _interp_1d(tab: np.ndarray, coords: np.ndarray, axis: int) -> np.ndarray:
    """Linear interpolation of nodes i / (n - 1) along ``axis`` at axis values ``coords``."""
    n = tab.shape[axis]
    x = coords * (n - 1)
    i0 = np.clip(np.floor(x).astype(np.int64), 0, n - 2)
    a = x - i0
    shape = [1] * tab.ndim
    shape[axis] = -1
    a = a.reshape(shape)
    return np.take(tab, i0, axis=axis) * (1 - a) + np.take(tab, i0 + 1, axis=axis) * a

"""The shading error of a bake, measured on its own surface (no camera, no GPU).

What the shader computes at a surface point, against what it would compute with
perfect data, over ``n`` area-weighted points of the baked low poly and one
uniformly random light direction per point (a fixed seed: the same bake gives
the same numbers):

* truth: the source's curvature and normal at the point, looked up exactly as
  the bake looks up a texel centre (``bake.transfer_to_points``: ray within the
  cage, closest point where it misses), at the scale each channel *asked* for
  (so merging a scale into the finest is measured too), and the closed form
  ``model.reflectance`` in float64;
* shaded: the curvature texture as stored (half or float) fetched bilinearly at
  the point's UV the way a GPU does (texel centres, clamp to edge, row 0 = top
  of the UV square), the interpolated vertex normal -- or, with a normal map,
  the map as stored (16-bit) fetched the same way and decoded in the asset's
  MikkTSpace frame (:func:`mapped_normals`) -- and the LUT fetched bilinearly
  as stored (its sigma clamp included), or the analytic shader.  The truth's
  ray is cast along the interpolated normal either way, as the bake casts it.

The difference splits exactly into three parts (per channel c, unit light,
linear radiance, f in [0, 1]):

    geometric = f(theta_low, sigma_true) - f(theta_true, sigma_true)   the shading normal
    curvature = f(theta_low, sigma_tex)  - f(theta_low, sigma_true)    the texture (size, supersample,
                                                                        padding, storage, scale merge)
    lut       = shaded                   - f(theta_low, sigma_tex)     the table, its size, storage, clamp

``cdrf`` is curvature + lut: what the bake's CDRF knobs control, and what
``--error-budget`` binds (the geometric part is the mesh's, set by the face
count).  Percentiles are over points of the worst channel's |error|; budgets use
p99, never the max (a handful of crease points decide the max).  Also reported:
``dsigma`` = max_c |sigma_tex - sigma_true| in radians, the curvature error as the
shader sees it (unit-free, finite where H crosses 0), and ``dh`` = the same in 1/m.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from typing import NamedTuple

import numpy as np

SAMPLES = 50_000
SEED = 0
PARTS = ("total", "geometric", "curvature", "lut", "cdrf")


class Samples(NamedTuple):
    """Points on the low poly with what the bake's inputs say is true there.

    points, normals (n, 3): surface points (metres) and the interpolated unit vertex normal;
    uv (n, 2) bottom-left origin; light (n, 3) unit; true_h (n, S) 1/m at the source's scales;
    true_normals (n, 3) unit.
    """

    points: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    light: np.ndarray
    true_h: np.ndarray
    true_normals: np.ndarray


def sample_faces(geo: dict, n: int = SAMPLES, seed: int = SEED) -> tuple[np.ndarray, np.ndarray]:
    """(face (n,) int64, barycentrics (n, 3)) of area-weighted points of ``geo["faces"]``: the points of
    :func:`sample_surface` (the same ``seed`` gives the same points)."""
    pos, faces = np.asarray(geo["positions"], np.float64), np.asarray(geo["faces"], np.int64)
    tri = pos[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    total = area.sum()
    face = rng.choice(len(faces), size=n, p=area / total) if total > 0 else rng.integers(0, len(faces), n)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return face, np.stack([1 - s, s * (1 - r2), s * r2], axis=1)


def sample_surface(geo: dict, n: int = SAMPLES, seed: int = SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-weighted points of the triangles ``geo["faces"]`` over ``geo["positions"]``.

    Returns (points (n, 3), normals (n, 3) unit, interpolated from geo["normals"] as a GPU does,
    uv (n, 2)); the same ``seed`` gives the same points.
    """
    pos, faces = np.asarray(geo["positions"], np.float64), np.asarray(geo["faces"], np.int64)
    tri = pos[faces]
    face, bary = sample_faces(geo, n, seed)

    def interp(a):
        return np.einsum("nk,nkd->nd", bary, np.asarray(a, np.float64)[faces[face]])

    normals = interp(geo["normals"])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    fn = np.cross(tri[face, 1] - tri[face, 0], tri[face, 2] - tri[face, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-300), fn)
    return interp(pos), normals, interp(geo["uv"])


def samples(geo: dict, source, values: np.ndarray, source_normals: np.ndarray, cage: float, transfer: str,
            n: int = SAMPLES, seed: int = SEED) -> Samples:
    """Sample the low poly and look the truth up on the source (values (v, S) 1/m per source vertex).

    The true normal is the source surface's own, whatever the asset's normals are: its corner
    normals where ``source`` carries them (the input's own, or split at its creases:
    cdrf_bake.geometry.transfer.shading_source; at a crease the face's normal, not a blend of
    the two sides), its fitted normals (``source_normals``) where it is smooth."""
    from cdrf_bake.geometry.bake import transfer_to_points
    from cdrf_bake.geometry.transfer import corner_source

    points, normals, uv = sample_surface(geo, n, seed)
    rng = np.random.default_rng(seed + 1)
    light = rng.normal(size=(n, 3))
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    s = values.shape[1]
    if source.corner_normals is not None:
        soup, corner_values = corner_source(source, values)
        looked = transfer_to_points(points, normals, soup, corner_values, cage=cage, transfer=transfer)
    else:
        looked = transfer_to_points(points, normals, source, np.c_[values, source_normals], cage=cage,
                                    transfer=transfer)
    tn = looked[:, s:]
    length = np.linalg.norm(tn, axis=1, keepdims=True)
    tn = np.where(length > 1e-6, tn / np.maximum(length, 1e-300), normals)
    return Samples(points, normals, uv, light, looked[:, :s], tn)


def mapped_normals(smp: Samples, geo: dict, normal_map: np.ndarray, corner_tangents: np.ndarray,
                   seed: int = SEED) -> np.ndarray:
    """(n, 3) unit normals a glTF renderer shades ``smp``'s points with, given the normal map
    (H, W, 3) RGB in [0, 1] (cdrf_bake.geometry.normalmap) stored as the asset stores it (16-bit),
    fetched bilinearly and decoded in the frame of geo's normals, UVs and the (m, 3, 4) corner
    tangents it was baked against.  smp: :func:`samples` of ``geo`` with the same ``seed``."""
    from cdrf_bake.geometry.normalmap import Frames, decode
    from cdrf_bake.io.textures import stored_normal_map

    face = sample_faces(geo, len(smp.points), seed)[0]
    faces = np.asarray(geo["faces"], np.int64)
    frames = Frames(np.asarray(geo["uv"], np.float64)[faces], np.asarray(geo["normals"], np.float64)[faces],
                    corner_tangents)
    rgb = fetch_texture(normal_map, smp.uv, stored_normal_map)  # stored 16-bit, at the texels read only
    return decode(frames, face, smp.uv[:, 0], smp.uv[:, 1], rgb)


def fetch_texture(image: np.ndarray, uv: np.ndarray, texel=None) -> np.ndarray:
    """GPU bilinear fetch of an (H, W, C) image (row 0 = top, v up) at uv (n, 2); clamp to edge.

    texel: an elementwise map from ``image``'s values to the stored texels' (float64), applied to the four
    texels each point reads rather than to the whole image (e.g. the 16-bit storage of a normal map:
    the same numbers for a fraction of the work); None: image as float64."""
    h, w = image.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    a, b = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    xi = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    yi = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
    img = np.asarray(image) if texel is not None else np.asarray(image, np.float64)
    look = (lambda r, c: texel(img[r, c])) if texel is not None else (lambda r, c: img[r, c])
    top = look(yi[0], xi[0]) * (1 - a) + look(yi[0], xi[1]) * a
    bottom = look(yi[1], xi[0]) * (1 - a) + look(yi[1], xi[1]) * a
    return top * (1 - b) + bottom * b


def fetch_lut(lut, n_dot_l: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The generic LUT as the shader reads it (cdrf_lut_uv, stored precision, clamp to edge), shape of n_dot_l."""
    from cdrf_bake.model.lut import quantize

    return _table_fetch(quantize(lut.table, lut.precision)[..., 0], n_dot_l, sigma, lut.v_max)


def fetch_material_lut(lut, n_dot_l: np.ndarray, kappa: np.ndarray) -> np.ndarray:
    """The material table (v axis |curvature|, channels R, G, B) as the snippet's cdrf_eval_profile_rgb reads it:
    channel c of a fetch at (n_dot_l[:, c], |kappa[:, c]| / kappa_max), stored precision, clamp to edge.
    n_dot_l, kappa: (n, 3); returns (n, 3)."""
    from cdrf_bake.model.lut import quantize

    table = quantize(lut.table, lut.precision)
    ndl, kap = np.asarray(n_dot_l, np.float64), np.abs(np.asarray(kappa, np.float64))
    return np.stack([_table_fetch(table[..., c], ndl[:, c], kap[:, c], lut.v_max) for c in range(3)], axis=1)


def _table_fetch(table: np.ndarray, n_dot_l, v, v_max: float) -> np.ndarray:
    """Bilinear clamp-to-edge fetch of one (H, W) channel at axis values (n.l, v / v_max) (lut.to_texcoord)."""
    h, w = table.shape
    au = np.clip(np.asarray(n_dot_l, np.float64) * 0.5 + 0.5, 0, 1)
    av = np.clip(np.asarray(v, np.float64) / v_max, 0, 1)
    # texel coordinate of axis value a on n texels is a (n - 1): the end texels' centres hold the range ends
    x, y = au * (w - 1), av * (h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2)
    a, b = x - x0, y - y0
    return ((table[y0, x0] * (1 - a) + table[y0, x0 + 1] * a) * (1 - b)
            + (table[y0 + 1, x0] * (1 - a) + table[y0 + 1, x0 + 1] * a) * b)


def stored(image: np.ndarray, precision: str) -> np.ndarray:
    """The texture values an engine reads back from the EXR (half, or float as asked or where half overflows)."""
    return storage(image, precision)(image)


def storage(image: np.ndarray, precision: str):
    """The elementwise map from ``image``'s values to those the EXR stores (float64 of half, or of float as
    asked or where half overflows: the whole image decides, as the writer does)."""
    from cdrf_bake.io.textures import HALF_MAX

    image = np.asarray(image)
    peak = max(float(image.max(initial=0.0)), -float(image.min(initial=0.0)))  # = |image|.max(), no temporary
    dtype = np.float16 if precision == "half" and peak <= HALF_MAX else np.float32
    return lambda x: np.asarray(x).astype(dtype).astype(np.float64)


def shading_error(smp: Samples, image: np.ndarray, precision: str, sigma0_m, channel_scale, true_scale,
                  lut=None, domain: str = "line", also_analytic: bool = False, model=None) -> dict:
    """The error split of the module docstring, as a flat dict of floats.

    image (H, W, S): the baked curvature (1/m) per scale; channel_scale[c]: the image column channel c
    reads; true_scale[c]: the column of ``smp.true_h`` it should have read (the requested scale).
    lut: the generic LUT, or None for the analytic shader (cdrf_bake.model.analytic, as the GPU evaluates it).
    Keys ``<part>_p50|p95|p99|max|rms`` for PARTS, ``dsigma_p50|p95|p99`` (radians), ``dh_p50|p95|p99``
    (|H_texture - H_true|, 1/m, worst channel), ``samples``; with
    also_analytic (and a LUT) the analytic shader's ``cdrf`` and ``lut`` parts too, as ``analytic_*``.
    model: a material model (cdrf_bake.model.profiles) that is the truth instead of the single Gaussian:
    channel c is ``model.reflectance(theta, |kappa_c|)[c]`` at that channel's curvature, ``lut`` its material
    table (channel c of a fetch at |kappa_c|, :func:`fetch_material_lut`) or None: the exact model is the
    shader (its lut part 0; no analytic shader); sigma0_m is then the model's widths (dsigma only).
    """
    from cdrf_bake.model.analytic import analytic
    from cdrf_bake.model.cdrf import reflectance_ndl

    s0 = np.asarray(sigma0_m, np.float64)
    tex = fetch_texture(image, smp.uv, storage(image, precision))  # as stored, at the texels read only
    sig_tex = s0[None, :] * np.abs(tex[:, list(channel_scale)])
    ndl_low, sig_true, f_true, f_geo = _geometric(smp, s0, true_scale, domain, model)
    if model is not None:
        kappa_tex = np.abs(tex[:, list(channel_scale)])
        f_tex = model_rgb(model, ndl_low, kappa_tex, domain)
        shaded = f_tex if lut is None else fetch_material_lut(lut, ndl_low, kappa_tex)
        also_analytic = False
    else:
        f_tex = reflectance_ndl(ndl_low, sig_tex, domain)
        shaded = analytic(ndl_low, sig_tex, domain) if lut is None else fetch_lut(lut, ndl_low, sig_tex)
    out = {"samples": int(len(smp.points))}
    out.update(_stats({"total": shaded - f_true, "geometric": f_geo - f_true, "curvature": f_tex - f_geo,
                       "lut": shaded - f_tex, "cdrf": shaded - f_geo}))
    if also_analytic and lut is not None:
        a = analytic(ndl_low, sig_tex, domain)
        out.update({f"analytic_{k}": v for k, v in _stats({"cdrf": a - f_geo, "lut": a - f_tex}).items()})
    ds = np.abs(sig_tex - sig_true).max(axis=1)
    dh = np.abs(tex[:, list(channel_scale)] - smp.true_h[:, list(true_scale)]).max(axis=1)
    for q, v, w in zip((50, 95, 99), np.percentile(ds, (50, 95, 99)), np.percentile(dh, (50, 95, 99))):
        out[f"dsigma_p{q}"], out[f"dh_p{q}"] = float(v), float(w)
    return out


def geometric_p99(smp: Samples, sigma0_m, true_scale, domain: str = "line", model=None) -> float:
    """shading_error's ``geometric_p99`` alone (the shading normal's share: no texture or LUT read), as
    the normal map's decision needs it before the LUT exists (model: shading_error's)."""
    *_, f_true, f_geo = _geometric(smp, np.asarray(sigma0_m, np.float64), true_scale, domain, model)
    return _stats({"geometric": f_geo - f_true})["geometric_p99"]


def _geometric(smp: Samples, s0: np.ndarray, true_scale, domain: str, model=None) -> tuple:
    """(n.l of the shading normal (n, 3), the true sigma (n, 3), f_true, f_geo): the true sigma shaded with
    the true normal and with the shading normal (the module docstring's geometric part is f_geo - f_true);
    with a material ``model``, f is the model at the true curvature (:func:`model_rgb`)."""
    sig_true = s0[None, :] * np.abs(smp.true_h[:, list(true_scale)])
    ndl_low = np.einsum("nd,nd->n", smp.normals, smp.light)[:, None] * np.ones((1, 3))
    ndl_true = np.einsum("nd,nd->n", smp.true_normals, smp.light)[:, None] * np.ones((1, 3))
    if model is not None:
        kappa = np.abs(smp.true_h[:, list(true_scale)])
        return ndl_low, sig_true, model_rgb(model, ndl_true, kappa, domain), model_rgb(model, ndl_low, kappa, domain)
    return ndl_low, sig_true, _reflectance(ndl_true, sig_true, domain), _reflectance(ndl_low, sig_true, domain)


def model_rgb(model, n_dot_l: np.ndarray, kappa: np.ndarray, domain: str = "line") -> np.ndarray:
    """(n, 3) channel c of ``model.reflectance(arccos n_dot_l[:, c], kappa[:, c])``: each channel at its own
    curvature (its own scale), the model evaluated once per distinct (n.l, curvature) column -- or, for a model
    with ``reflectance_channel`` (Burley's, whose exact kernel at scattered points is ~20 us a point), channel c
    alone; remembered as :func:`_reflectance` is (a bake measures the same truth in the normal map's decision and
    in the measure stage)."""
    import json

    ndl, kap = np.ascontiguousarray(n_dot_l, np.float64), np.ascontiguousarray(np.abs(kappa), np.float64)

    def compute():
        out = np.empty(ndl.shape)
        done: list[tuple[int, np.ndarray]] = []
        one = getattr(model, "reflectance_channel", None)
        for c in range(3):
            theta = np.arccos(np.clip(ndl[:, c], -1.0, 1.0))
            if one is not None:
                out[:, c] = one(theta, kap[:, c], c, domain)
                continue
            same = next((f for j, f in done
                         if np.array_equal(ndl[:, j], ndl[:, c]) and np.array_equal(kap[:, j], kap[:, c])), None)
            f = same if same is not None else np.asarray(model.reflectance(theta, kap[:, c], domain), np.float64)
            done.append((c, f))
            out[:, c] = f[:, c]
        return out
    return _remembered((_digest(ndl, kap), domain, json.dumps(model.to_dict(), sort_keys=True)), compute)


def _remembered(key, compute) -> np.ndarray:
    """compute()'s array under ``key`` in _MEMO (the last _MEMO_SIZE), read-only: what recomputing would give."""
    with _MEMO_LOCK:
        if key in _MEMO:
            _MEMO.move_to_end(key)
            return _MEMO[key]
    out = compute()
    out.flags.writeable = False
    with _MEMO_LOCK:
        _MEMO[key] = out
        while len(_MEMO) > _MEMO_SIZE:
            _MEMO.popitem(last=False)
    return out


def _digest(*arrays: np.ndarray) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    for x in arrays:
        h.update(repr(x.shape).encode())
        h.update(memoryview(x).cast("B"))
    return h.digest()


#: reflectance_ndl results by the digest of their inputs: a bake measures the same truth (f_true, and f_geo
#: with the asset's normals) in the normal map's decision and in the measure stage; 50k points x 3 channels
#: of the closed form (complex erf) cost ~25 ms each, their digest ~1 ms.  A few entries of 1.2 MB.
_MEMO: OrderedDict = OrderedDict()
_MEMO_SIZE = 6
_MEMO_LOCK = threading.Lock()


def _reflectance(n_dot_l: np.ndarray, sigma: np.ndarray, domain: str) -> np.ndarray:
    """cdrf_bake.model.cdrf.reflectance_ndl, remembered for the last _MEMO_SIZE distinct inputs (read-only
    result: the same values recomputing would give, the closed form being deterministic)."""
    from cdrf_bake.model.cdrf import reflectance_ndl

    a, b = np.ascontiguousarray(n_dot_l, np.float64), np.ascontiguousarray(sigma, np.float64)
    return _remembered((_digest(a, b), domain), lambda: reflectance_ndl(a, b, domain))


def _stats(parts: dict) -> dict:
    """p50/p95/p99/max of the worst channel's |error| per point, and the RMS over points and channels."""
    out = {}
    for name, err in parts.items():
        e = np.abs(err).max(axis=1)
        p = np.percentile(e, (50, 95, 99)) if len(e) else (np.nan,) * 3
        out.update({f"{name}_p50": float(p[0]), f"{name}_p95": float(p[1]), f"{name}_p99": float(p[2]),
                    f"{name}_max": float(e.max(initial=0.0)), f"{name}_rms": float(np.sqrt(np.mean(err**2)))})
    return out

"""Cross-check of the sphere simulator (cdrf_bake.physics.scatter) against Mitsuba 3 at eta = 1.

Set-up as in docs/design/fit-research.md, "Mitsuba set-up": Mitsuba's ``scalar_rgb`` variant,
``volpathmis`` with unlimited depth, a ``sphere`` with a ``null`` BSDF around a ``homogeneous``
isotropic medium (radius in mm, sigma_t in 1/mm), a ``directional`` emitter along -z with
irradiance 1, and two orthographic cameras scaled to the sphere's disk: the one at the light sees
theta < 90 deg (pixel at radius rho -> theta = asin rho), the one opposite sees theta > 90 deg.
At eta = 1 Mitsuba's image cannot contain the unscattered beam (a delta direction toward a delta
light), which is why ``radiance_front`` / ``radiance_back`` exclude it.

Both sides are compared in a few wide theta rings as the *projected-area-weighted* mean radiance
(what the mean of the pixels whose centre lies in the ring estimates):

* ours: the simulator's 2-degree radiance bins averaged with weights int max(+-cos theta, 0) dA;
  the standard error of a bin's cone tally is derived from the same run: the cone photons are a
  random subset of the bin's exits, so var(sum of cone weights) ~ (sum of cone weights) *
  <w^2> / <w> of all the bin's exits, and <w^2>, <w> follow from ``exitance`` and
  ``exitance_se`` (checked against the spread over 40 seeds: ratio 0.88-1.24, mean 1.06);
* Mitsuba: each camera rendered with SEEDS independent sampler seeds; the ring's error is
  sqrt(sum of per-pixel variances over seeds / seeds) / pixels.

Measured (this set-up, 16 M photons, 64^2 px x 64 spp x 4 seeds per camera): ours 1.0-1.7 %,
Mitsuba 0.2-0.4 % per ring; rms z 0.96, max |z| 1.70.  Perturbing our side only (shift of the
rings measured at 20 M photons, same seed): sigma_a x 1.1 (-2 ... -4 %) gives rms z 2.13, max |z|
4.47, eta = 1.05 (-3 ... +15 %) rms z 5.62, max |z| 9.3: both fail; sigma_a x 1.05 (-1 ... -2 %)
is below the resolution (rms z 1.13, passes).
Known bias, below the noise: the 5-degree cone average (~ -0.3 % on the back side).
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest

from cdrf_bake.physics.scatter import simulate_sphere

# radius (mm), sigma_s, sigma_a (1/mm)
MATERIAL = (2.0, 1.0, 0.1)
PHOTONS = 16_000_000
SEED = 1
CONE_DEG = 5.0  # the default; the cone average biases the radiance by ~c^2, -0.3 % at 5 deg (back)
FRONT_EDGES = (0.0, 30.0, 46.0, 60.0, 80.0)  # degrees, on the 2-degree bin edges; ~equal projected area
BACK_EDGES = tuple(180.0 - e for e in FRONT_EDGES[::-1])
RES, SPP, SEEDS = 64, 64, (1, 2, 3, 4)

RMS_Z_MAX = 1.5
MAX_Z = 4.0
REL_SE_MAX = 0.02  # per ring, combined: keeps the test able to see a few-percent error


def _scene(radius_mm: float, sigma_s: float, sigma_a: float, front: bool, res: int, spp: int, seed: int):
    z = 10.0 * radius_mm if front else -10.0 * radius_mm
    T = mi.ScalarTransform4f()
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "volpathmis", "max_depth": -1, "rr_depth": 100_000},
        "sensor": {
            "type": "orthographic",
            "to_world": T.look_at(origin=[0, 0, z], target=[0, 0, 0], up=[0, 1, 0])
            @ T.scale([radius_mm, radius_mm, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
        },
        "light": {"type": "directional", "direction": [0, 0, -1], "irradiance": {"type": "rgb", "value": 1.0}},
        "ball": {
            "type": "sphere", "radius": radius_mm, "bsdf": {"type": "null"},
            "interior": {"type": "homogeneous", "albedo": {"type": "rgb", "value": sigma_s / (sigma_s + sigma_a)},
                         "sigma_t": sigma_s + sigma_a, "phase": {"type": "isotropic"}},
        },
    })


def mitsuba_rings(radius_mm, sigma_s, sigma_a, front: bool, edges_deg, res=RES, spp=SPP, seeds=SEEDS):
    """(mean radiance, standard error) per theta ring seen by the front or back camera."""
    mi.set_variant("scalar_rgb")
    imgs = np.array([np.array(mi.render(_scene(radius_mm, sigma_s, sigma_a, front, res, spp, s), spp=spp))[..., 0]
                     for s in seeds], dtype=np.float64)
    c = (np.arange(res) + 0.5) / res * 2.0 - 1.0
    rho = np.hypot(*np.meshgrid(c, c))
    theta = np.degrees(np.arcsin(np.clip(rho, 0.0, 1.0)))
    if not front:
        theta = 180.0 - theta
    theta[rho >= 1.0] = np.nan
    mean = imgs.mean(0)
    var_mean = imgs.var(0, ddof=1) / len(seeds)  # of each pixel's mean over the seeds
    L, se = [], []
    for a, b in zip(edges_deg[:-1], edges_deg[1:]):
        m = (theta >= a) & (theta < b)
        L.append(mean[m].mean())
        se.append(math.sqrt(var_mean[m].sum()) / m.sum())
    return np.array(L), np.array(se)


def ours_rings(tally, front: bool, edges_deg):
    """(mean radiance, standard error) per theta ring from a SphereTally's 2-degree cone tally."""
    e = tally.edges
    n = tally.photons
    ca, cb = np.cos(e[:-1]), np.cos(e[1:])
    if front:  # int max(cos, 0) dA per bin, up to a constant
        P = np.maximum(ca, 0.0) ** 2 - np.maximum(cb, 0.0) ** 2
        Li = tally.radiance_front
    else:
        P = np.maximum(-cb, 0.0) ** 2 - np.maximum(-ca, 0.0) ** 2
        Li = tally.radiance_back
    # per-bin error: invert the tally's normalisation for the cone weight sum C = L / k, then
    # var(C) ~ C <w^2>/<w>, i.e. var(L) = L k <w^2>/<w> (k mirrors scatter._sphere_result; a
    # change of its normalisation by a few 0.1 % does not matter for an error estimate)
    scale = 1.0 / (2.0 * n * (ca - cb))
    s1 = tally.exitance / scale                  # sum of exit weights per bin
    sd = tally.exitance_se / (n * scale)         # sqrt(var of the mean weight)
    s2 = n * (n * sd**2 + (s1 / n) ** 2)         # sum of squared weights
    w_ratio = np.where(s1 > 0, s2 / np.maximum(s1, 1e-300), 0.0)
    proj = math.pi * math.sin(math.radians(tally.cone_deg)) ** 2
    k = scale / (proj * np.maximum(P / (2.0 * (ca - cb)), 1e-9))
    var_i = Li * k * w_ratio
    th = np.degrees(e)
    L, se = [], []
    for a, b in zip(edges_deg[:-1], edges_deg[1:]):
        m = (th[:-1] >= a - 1e-9) & (th[1:] <= b + 1e-9)
        assert m.any() and math.isclose(th[:-1][m][0], a) and math.isclose(th[1:][m][-1], b), \
            "ring edges must be bin edges"
        L.append((Li[m] * P[m]).sum() / P[m].sum())
        se.append(math.sqrt((var_i[m] * P[m] ** 2).sum()) / P[m].sum())
    return np.array(L), np.array(se)


def compare(material=MATERIAL, *, eta=1.0, sigma_a_scale=1.0, photons=PHOTONS, seed=SEED):
    """Rows (view, theta_lo, theta_hi, ours, ours_se, mitsuba, mitsuba_se, z) for both cameras.

    ``eta`` and ``sigma_a_scale`` perturb our side only (to show the test would catch an error).
    """
    r, ss, sa = material
    tally = simulate_sphere(r * 1e-3, ss * 1e3, sa * sigma_a_scale * 1e3, g=0.0, eta=eta, photons=photons,
                            seed=seed, cone_deg=CONE_DEG, cache=False)
    rows = []
    for front, edges in ((True, FRONT_EDGES), (False, BACK_EDGES)):
        Lo, so = ours_rings(tally, front, edges)
        Lm, sm = mitsuba_rings(r, ss, sa, front, edges)
        z = (Lo - Lm) / np.hypot(so, sm)
        for i in range(len(Lo)):
            rows.append(("front" if front else "back", edges[i], edges[i + 1], Lo[i], so[i], Lm[i], sm[i], z[i]))
    return rows


@pytest.fixture(scope="module")
def rows():
    return compare()


def test_radiance_matches_mitsuba(rows):
    z = np.array([row[-1] for row in rows])
    table = "\n".join(f"{v:5s} {a:5.0f}-{b:3.0f}  ours {lo:.5f} +- {so:.5f}  mitsuba {lm:.5f} +- {sm:.5f}  z {zz:+.2f}"
                      for v, a, b, lo, so, lm, sm, zz in rows)
    rms = float(np.sqrt(np.mean(z**2)))
    assert rms < RMS_Z_MAX and np.abs(z).max() < MAX_Z, f"rms z {rms:.2f}, max |z| {np.abs(z).max():.2f}\n{table}"


def test_comparison_is_sensitive(rows):
    # the noise must stay small enough that a few-percent discrepancy fails the test above
    rel = np.array([math.hypot(so, sm) / lm for _, _, _, _, so, lm, sm, _ in rows])
    assert rel.max() < REL_SE_MAX, rel
    assert all(lm > 0 and lo > 0 for _, _, _, lo, _, lm, _, _ in rows)

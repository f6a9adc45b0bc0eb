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
# Mitsuba seeds each pixel's generator from seed + a pixel index, so seeds 1, 2, 3, 4 rendered permuted copies
# of one noise image (measured on a uniform slab: seeds 0 and 1 share most pixel values, their image means are
# 0.03 % apart, 1/10 of their noise); seeds a million apart are independent
SEED_STEP = 1_000_003
RES, SPP, SEEDS = 64, 64, tuple(1 + k * SEED_STEP for k in range(4))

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


# --------------------------------------------------------------------------- the dark side and thin slabs (issue 20)
#
# Exitance, not radiance: Mitsuba's ``irradiancemeter`` on a shape measures the power per unit area
# arriving through it.  On the dark side of the sphere the shape is a triangulated spherical cap
# theta in [120, 180] deg just outside the ball (radius x 1.001, normals toward the centre, null
# BSDF so it neither blocks nor reflects): what it measures is the sphere's exitance there, the
# quantity issue 20's dark-side fits use, without the ballistic beam (a delta direction from a delta
# light, which a sampled direction never finds) -- as the simulator's ``exitance`` tally.  Below a
# wide slab a null rectangle 0.1 d under the far face measures the scattered transmittance (the slab
# is laterally invariant, so the gap does not matter; a diffuse meter reflected 2-13 % back into it).

MARBLE_RED = (2.19, 0.0021)  # sigma_s', sigma_a (1/mm), Jensen et al. 2001
DARK_DEG = 120.0
DARK_RADII_MM = (1.0, 2.0)
DARK_PHOTONS = 400_000
METER_SPP, METER_SEEDS = 16384, tuple(1 + k * SEED_STEP for k in range(16))  # 15 dof for the error: heavy tails
SLABS = ((1.0, 0.9, 0.1), (0.5, 1.8, 0.02))  # thickness (mm), sigma_s, sigma_a (1/mm): tau 1 and 0.91
SLAB_PHOTONS, SLAB_BINS = 400_000, 50
CAM_RES, CAM_SPP = 32, 64
Z_MAX = 4.0
DARK_REL_SE_MAX = 0.03  # combined: a 12 % error of the dark side fails
SLAB_REL_SE_MAX = 0.01


def _binary_ply(path, v, f):
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    faces = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, f
    path.write_bytes(head.encode() + np.asarray(v, "<f4").tobytes() + faces.tobytes())


def cap_mesh(path, radius, theta_lo_deg, rings=30, segments=120, lift=1e-3):
    """Write the cap theta in [theta_lo, 180] deg at radius (1 + lift) with inward normals; returns its area."""
    th = np.radians(np.linspace(theta_lo_deg, 180.0, rings + 1))
    ph = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = (radius * (1 + lift) * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1)).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a, b = (i * segments + j).ravel(), (i * segments + (j + 1) % segments).ravel()
    f = np.concatenate([np.stack([a, b, b + segments], 1), np.stack([a, b + segments, a + segments], 1)])
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    keep = np.linalg.norm(n, axis=1) > 1e-12 * radius**2  # the triangles collapsed at the pole
    f, n = f[keep], n[keep]
    out = (n * v[f].mean(1)).sum(1) > 0
    f[out] = f[out][:, ::-1]  # wind every triangle so its normal points into the ball
    _binary_ply(path, v, f)
    return 0.5 * float(np.linalg.norm(n, axis=1).sum())


def _meter(spp, seed):
    return {"type": "irradiancemeter", "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
            "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}, "pixel_format": "rgb"}}


def _medium(sigma_s, sigma_a):
    return {"type": "homogeneous", "albedo": {"type": "rgb", "value": sigma_s / (sigma_s + sigma_a)},
            "sigma_t": sigma_s + sigma_a, "phase": {"type": "isotropic"}}


def _lit_scene(shapes: dict):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "volpathmis", "max_depth": -1, "rr_depth": 100_000},
        "light": {"type": "directional", "direction": [0, 0, -1], "irradiance": {"type": "rgb", "value": 1.0}},
        **shapes})


def _meter_mean(make_scene, spp=METER_SPP, seeds=METER_SEEDS):
    """(mean, standard error) of a 1-pixel irradiance meter over independent seeds."""
    mi.set_variant("scalar_rgb")
    v = np.array([float(np.array(mi.render(make_scene(s), spp=spp))[..., 0].mean()) for s in seeds])
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v)))


def mitsuba_dark_exitance(radius_mm, sigma_s, sigma_a, folder, seeds=METER_SEEDS):
    """Mean exitance over theta >= DARK_DEG and its standard error, per unit area of the sphere."""
    mi.set_variant("scalar_rgb")
    path = folder / f"cap_{radius_mm}.ply"
    area = cap_mesh(path, radius_mm, DARK_DEG)
    ball = {"type": "sphere", "radius": radius_mm, "bsdf": {"type": "null"}, "interior": _medium(sigma_s, sigma_a)}
    m, se = _meter_mean(lambda seed: _lit_scene({"ball": ball, "cap": {
        "type": "ply", "filename": str(path), "bsdf": {"type": "null"}, "sensor": _meter(METER_SPP, seed)}}),
        seeds=seeds)
    # the meter averages over its own area; the same power over the sphere's cap
    k = area / (2 * math.pi * radius_mm**2 * (1 - math.cos(math.radians(180 - DARK_DEG))))
    return m * k, se * k


def ours_dark_exitance(tally):
    e = tally.edges
    sel = np.degrees(e[:-1]) >= DARK_DEG - 1e-9
    ring = np.diff(-np.cos(e))[sel]
    return (float((tally.exitance[sel] * ring).sum() / ring.sum()),
            float(math.sqrt(((tally.exitance_se[sel] * ring) ** 2).sum()) / ring.sum()))


@pytest.mark.parametrize("radius_mm", DARK_RADII_MM)
def test_dark_side_exitance_matches_mitsuba(radius_mm, tmp_path):
    ss, sa = MARBLE_RED
    t = simulate_sphere(radius_mm * 1e-3, ss * 1e3, sa * 1e3, g=0.0, eta=1.0, photons=DARK_PHOTONS, cache=False)
    ours, ours_se = ours_dark_exitance(t)
    theirs, theirs_se = mitsuba_dark_exitance(radius_mm, ss, sa, tmp_path)
    se = math.hypot(ours_se, theirs_se)
    z = (ours - theirs) / se
    msg = f"r {radius_mm} mm: ours {ours:.5f} +- {ours_se:.5f}, mitsuba {theirs:.5f} +- {theirs_se:.5f}, z {z:+.2f}"
    assert abs(z) < Z_MAX, msg
    assert se / theirs < DARK_REL_SE_MAX, msg
    ring = 2.0 * np.diff(-np.cos(t.edges))
    assert np.sum((t.exitance * ring)[np.degrees(t.theta) > DARK_DEG]) > 0.02 * t.exited  # a bright dark side


def mitsuba_slab(thickness_mm, sigma_s, sigma_a):
    """Mitsuba on a 1-D slab: (scattered transmittance, se), and the radiance along the normal below
    and above (mean, se over the pixels of one render) -- the ballistic beam is in none of them."""
    mi.set_variant("scalar_rgb")
    d = thickness_mm
    width = 30.0 * d + 30.0 / (sigma_s + sigma_a)  # 15+ diffusion lengths of margin: laterally infinite
    T = mi.ScalarTransform4f()
    slab = {"type": "cube", "to_world": T.scale([width, width, d / 2]), "bsdf": {"type": "null"},
            "interior": _medium(sigma_s, sigma_a)}
    meter = {"type": "rectangle", "bsdf": {"type": "null"},
             "to_world": T.translate([0, 0, -0.6 * d]) @ T.scale([0.5 * d, 0.5 * d, 1])}
    trans = _meter_mean(lambda seed: _lit_scene({"slab": slab, "meter": {**meter, "sensor": _meter(METER_SPP, seed)}}))
    normal = []
    for z in (-10.0 * d, 10.0 * d):
        cam = {"type": "orthographic", "to_world": T.look_at(origin=[0, 0, z], target=[0, 0, 0], up=[0, 1, 0])
               @ T.scale([0.5 * d, 0.5 * d, 1]),
               "film": {"type": "hdrfilm", "width": CAM_RES, "height": CAM_RES, "rfilter": {"type": "box"},
                        "pixel_format": "rgb"},
               "sampler": {"type": "independent", "sample_count": CAM_SPP, "seed": 1}}
        img = np.array(mi.render(_lit_scene({"slab": slab, "sensor": cam}), spp=CAM_SPP))[..., 0].astype(np.float64)
        normal.append((float(img.mean()), float(img.std(ddof=1) / math.sqrt(img.size))))  # pixels are independent
    return trans, normal[0], normal[1]


@pytest.mark.parametrize("slab", SLABS)
def test_thin_slab_transmittance_matches_mitsuba(slab):
    from cdrf_bake.physics.slab import simulate_slab
    from cdrf_bake.physics.slab_exact import transport_slab

    d, ss, sa = slab
    t = simulate_slab(d * 1e-3, ss * 1e3, sa * 1e3, eta=1.0, photons=SLAB_PHOTONS, bins=SLAB_BINS, cache=False)
    (tm, tm_se), below, above = mitsuba_slab(d, ss, sa)
    exact = transport_slab(d * (ss + sa), ss / (ss + sa), 1.0, bins=SLAB_BINS)
    z = (t.transmittance - tm) / math.hypot(t.transmittance_se, tm_se)
    msg = f"T ours {t.transmittance:.5f} +- {t.transmittance_se:.5f}, mitsuba {tm:.5f} +- {tm_se:.5f}, z {z:+.2f}"
    assert abs(z) < Z_MAX and math.hypot(t.transmittance_se, tm_se) / tm < SLAB_REL_SE_MAX, msg
    assert abs(tm - exact["transmittance"]) < Z_MAX * tm_se, (tm, exact["transmittance"])  # the set-up itself
    # radiance along the normal against our first exit bin (sin^2 < 1 / SLAB_BINS: 8.1 deg; the exact
    # solution puts that cone's mean 0.3 % above the normal's value, below our noise)
    for (lm, lm_se), ours, ours_se in ((below, t.radiance_transmitted[0], t.radiance_transmitted_se[0]),
                                       (above, t.radiance_reflected[0], t.radiance_reflected_se[0])):
        assert abs(ours - lm) < Z_MAX * math.hypot(ours_se, lm_se), (ours, ours_se, lm, lm_se)
    assert abs(below[0] / exact["radiance_normal_transmitted"] - 1) < Z_MAX * below[1] / below[0]
    assert abs(above[0] / exact["radiance_normal_reflected"] - 1) < Z_MAX * above[1] / above[0]

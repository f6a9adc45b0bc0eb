"""Benchmark: photons per second of the sphere simulator, and Mitsuba 3 as the peer at equal noise.

(a) Throughput of ``cdrf_bake.physics.scatter.simulate_spheres`` on the fit's marble set: radii 1, 2, 4,
    8, 16 mm, the three channels of ``materials.get("marble")`` (sigma_s' and sigma_a, g = 0,
    eta = 1.3), with 1 and 2 worker processes (the chunks of all 15 spheres share one pool).
(b) The peer, measured in the same run on one sphere at eta = 1 (Mitsuba cannot see the
    unscattered beam there, docs/design/fit-research.md "Mitsuba set-up"): Mitsuba 3
    ``scalar_rgb`` / ``volpathmis``, the front and back orthographic cameras of
    tests/test_scatter_mitsuba.py, radiance in the same 8 theta rings.  Our run's per-ring
    standard error is the target; a Mitsuba pilot gives seconds per sample and its error, and
    the samples that reach our error in every ring follow from error ~ 1/sqrt(samples); a
    render near that count (2 seeds x 1 spp) is timed and scaled the same way.  Printed: time
    ours / time Mitsuba at equal noise, and the agreement (rms z, max |z|) of our run against the
    pilot.

(c) ``--cross-checks``: instead of (a) and (b), the table of docs/fit-and-materials.md "Cross-checks
    of the simulator": every check of tests/test_slab.py and the issue-20 checks of
    tests/test_scatter_mitsuba.py at the tests' own photon and sample counts and seeds (so the
    same numbers), with the time each took.

    python bench/bench_scatter.py [--photons 200000] [--peer-photons 16000000] [--threads 1] [--cross-checks]

The machine is shared: the load average before and after each measurement is printed.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from _machine import describe, load  # noqa: E402
from cdrf_bake.model.materials import get  # noqa: E402
from cdrf_bake.physics.scatter import SphereSpec, simulate_sphere, simulate_spheres  # noqa: E402

RADII_MM = (1, 2, 4, 8, 16)


def throughput(photons: int) -> None:
    m = get("marble")
    specs = [SphereSpec(r * 1e-3, m.sigma_s_prime[c] * 1e3, m.sigma_a[c] * 1e3, 0.0, m.eta)
             for c in range(3) for r in RADII_MM]
    simulate_sphere(1e-3, 1e3, 1e2, photons=1000, cache=False)  # compile / load numba's cache outside the timing
    runs, wall = {}, {}
    for workers in (1, 2):
        print(f"[{load()}] marble, {len(specs)} spheres x {photons} photons, workers={workers} ...", flush=True)
        t0 = time.perf_counter()
        runs[workers] = simulate_spheres(specs, photons, seed=1, workers=workers, cache=False)
        wall[workers] = time.perf_counter() - t0
        print(f"  {wall[workers]:.1f} s [{load()}]", flush=True)
    for a, b in zip(runs[1], runs[2]):
        assert np.array_equal(a.exitance, b.exitance) and np.array_equal(a.radiance_back, b.radiance_back), \
            "result depends on the worker count"
    # per sphere from the 1-worker run (with 2 workers the chunks of all spheres share one pool,
    # so a run's `seconds` is only the wait since the previous run completed)
    print("\n| channel | r (mm) | sigma_s' r | collisions / photon | us / photon | M photons/s |")
    print("|---|---|---|---|---|---|")
    for i, s in enumerate(specs):
        a = runs[1][i]
        print(f"| {'RGB'[i // len(RADII_MM)]} | {s.radius_m * 1e3:g} | {s.sigma_s * s.radius_m:.2f} | {a.collisions:.1f} | "
              f"{a.seconds / photons * 1e6:.2f} | {photons / a.seconds / 1e6:.3f} |")
    n = len(specs) * photons
    coll = sum(a.collisions for a in runs[1]) * photons
    print("\n| marble set, 15 spheres | wall s | us / photon | M photons/s | ns / collision | speed-up |")
    print("|---|---|---|---|---|---|")
    for w in (1, 2):
        print(f"| workers={w} | {wall[w]:.2f} | {wall[w] / n * 1e6:.2f} | {n / wall[w] / 1e6:.3f} | "
              f"{wall[w] / coll * 1e9:.0f} | {wall[1] / wall[w]:.2f} |")
    print(f"[{load()}] identical results with 1 and 2 workers", flush=True)


def peer(material, photons: int, threads: int) -> None:
    import drjit as dr
    import mitsuba as mi

    import test_scatter_mitsuba as T

    mi.set_variant("scalar_rgb")
    if threads > 0:
        dr.set_thread_count(threads)
    r, ss, sa = material
    views = (("front", True, T.FRONT_EDGES), ("back", False, T.BACK_EDGES))
    print(f"\n[{load()}] peer: sphere r = {r} mm, sigma_s = {ss}/mm, sigma_a = {sa}/mm, g = 0, eta = 1; "
          f"mitsuba {mi.__version__} scalar_rgb volpathmis, {T.RES}^2 px, {threads or 'all'} thread(s); "
          f"ours 1 worker, cone {T.CONE_DEG} deg", flush=True)
    simulate_sphere(r * 1e-3, ss * 1e3, sa * 1e3, eta=1.0, photons=1000, cache=False)
    t0 = time.perf_counter()
    tally = simulate_sphere(r * 1e-3, ss * 1e3, sa * 1e3, g=0.0, eta=1.0, photons=photons, seed=7,
                            cone_deg=T.CONE_DEG, cache=False)
    t_ours = time.perf_counter() - t0
    ours = {v: T.ours_rings(tally, front, edges) for v, front, edges in views}

    pilot_spp, seeds = 32, tuple(11 + k * T.SEED_STEP for k in range(4))  # independent seeds (see the test)
    print("\n| view | theta (deg) | ours L | ours se | Mitsuba pilot L | pilot se | z | Mitsuba spp for ours' se |")
    print("|---|---|---|---|---|---|---|---|")
    z_all, t_pilot, need, t_view = [], 0.0, {}, {}
    for v, front, edges in views:
        mi.render(T._scene(r, ss, sa, front, 8, 1, 0), spp=1)  # warm up (scene load, threads)
        t0 = time.perf_counter()
        Lm, sm = T.mitsuba_rings(r, ss, sa, front, edges, spp=pilot_spp, seeds=seeds)
        t_view[v] = time.perf_counter() - t0
        t_pilot += t_view[v]
        Lo, so = ours[v]
        z = (Lo - Lm) / np.hypot(so, sm)
        z_all += list(z)
        spp_needed = pilot_spp * len(seeds) * (sm / so) ** 2  # total samples per pixel, per ring
        need[v] = float(spp_needed.max())
        for i in range(len(Lo)):
            print(f"| {v} | {edges[i]:.0f}-{edges[i + 1]:.0f} | {Lo[i]:.5f} | {so[i] / Lo[i] * 100:.2f} % | {Lm[i]:.5f} | "
                  f"{sm[i] / Lm[i] * 100:.2f} % | {z[i]:+.2f} | {spp_needed[i]:.2f} |")
    z_all = np.array(z_all)
    print(f"\nagreement, ours ({photons} photons) vs Mitsuba pilot ({pilot_spp} spp x {len(seeds)} seeds): "
          f"rms z = {math.sqrt(np.mean(z_all ** 2)):.2f}, max |z| = {np.abs(z_all).max():.2f} over {len(z_all)} rings")

    # Mitsuba at equal noise: (1) the pilot's time scaled by the samples every ring needs;
    # (2) a render near that sample count measured (2 seeds x 1 spp, the least that still gives
    # per-pixel variances), its time scaled by its worst ring's (se / ours' se)^2
    t_scaled = sum(t_view[v] * need[v] / (pilot_spp * len(seeds)) for v in need)
    t_meas, t_eq = 0.0, 0.0
    for v, front, edges in views:
        t0 = time.perf_counter()
        Lm, sm = T.mitsuba_rings(r, ss, sa, front, edges, spp=1, seeds=(21, 21 + T.SEED_STEP))
        dt = time.perf_counter() - t0
        q = sm / ours[v][1]
        t_meas += dt
        t_eq += dt * float(np.max(q)) ** 2
        print(f"Mitsuba {v}, 2 x 1 spp: {dt:.3f} s, se / ours' se = {np.array2string(q, precision=2)}")
    print("\n| method | s | photons or samples per pixel | time / Mitsuba's at equal noise |")
    print("|---|---|---|---|")
    print(f"| cdrf-bake simulate_sphere (1 worker) | {t_ours:.2f} | {photons} photons | {t_ours / t_eq:.1f} |")
    print(f"| Mitsuba at equal noise (2 spp render, time x worst (se / ours)^2) | {t_eq:.3f} | "
          f"{need['front']:.1f} + {need['back']:.1f} spp | 1 |")
    print(f"| Mitsuba at equal noise from the pilot's time | {t_scaled:.3f} | same | {t_scaled / t_eq:.2f} |")
    print(f"| Mitsuba 2 spp render, measured (both views) | {t_meas:.3f} | 2 + 2 spp | {t_meas / t_eq:.2f} |")
    print(f"| Mitsuba pilot (both views) | {t_pilot:.2f} | {pilot_spp * len(seeds)} + {pilot_spp * len(seeds)} spp | "
          f"{t_pilot / t_eq:.1f} |")
    print(f"[{load()}] time ours / time Mitsuba at equal noise: {t_ours / t_eq:.0f}x (from the pilot: "
          f"{t_ours / t_scaled:.0f}x)", flush=True)


def _row(what, ours, ours_se, ref, ref_se, seconds):
    """A table row: difference relative to the reference, z in the combined standard error."""
    se = math.hypot(ours_se, ref_se)
    z = f"{(ours - ref) / se:+.2f}" if se > 0 else "-"
    ref_txt = f"{ref:.5f}" + (f" ± {ref_se:.5f}" if ref_se else "")
    print(f"| {what} | {ours:.5f} ± {ours_se:.5f} | {ref_txt} | {(ours / ref - 1) * 100:+.2f} % | {z} | "
          f"{seconds:.1f} |", flush=True)


def cross_checks() -> None:
    import tempfile

    import test_scatter_mitsuba as T
    import test_slab as TS
    from cdrf_bake.physics import slab_exact as X
    from cdrf_bake.physics.scatter import dipole_reflectance, flat_reflectance
    from cdrf_bake.physics.slab import simulate_slab

    print(f"[{load()}] cross-checks (differences in %, z = difference / combined standard error)\n")
    print("| check | simulator | reference | difference | z | s |")
    print("|---|---|---|---|---|---|")
    TS.run(1.0, 0.5, 1.3, 1000)  # compile outside the timings
    for tau, eta in ((1.0, 1.3), (0.5, 2.5)):
        t0 = time.perf_counter()
        t = simulate_slab(1e-3, 0.0, tau * 1e3, eta=eta, photons=200_000, cache=False)
        r_x, t_x = X.absorbing_slab(tau, eta)
        dt = time.perf_counter() - t0
        _row(f"absorbing slab tau {tau}, eta {eta}: T (series)", t.transmittance_unscattered,
             t.transmittance_unscattered_se, t_x, 0, dt)
        _row(f"absorbing slab tau {tau}, eta {eta}: R inside (series)", t.reflectance_unscattered,
             t.reflectance_unscattered_se, r_x, 0, dt)
    for tau, albedo, eta in ((1.0, 1.0, 1.0), (1.0, 0.9, 1.3), (0.3, 0.99, 1.5)):
        t0 = time.perf_counter()
        t = TS.run(tau, albedo, eta, 200_000)
        ex = X.transport_slab(tau, albedo, eta)
        dt = time.perf_counter() - t0
        for k in ("reflectance", "transmittance"):
            _row(f"slab tau {tau}, albedo {albedo}, eta {eta}: {k} scattered (exact transport, "
                 f"error {ex['error']:.0e})", getattr(t, k), getattr(t, k + "_se"), ex[k], 0, dt)
        if albedo == 1.0:
            print(f"| ... R + T + specular | {t.total_reflectance + t.total_transmittance + t.specular:.12f} | 1 | | | |")
    for tau in (1.0, 4.0, 20.0):
        ex = X.transport_slab(tau, 1.0, 1.0)
        _, td = X.diffusion_slab(1.0, 0.0, tau, 1.0)
        tot = ex["transmittance"] + ex["transmittance_unscattered"]
        print(f"| diffusion, conservative slab eta 1, tau {tau}: T (z0 + zb) / (d + 2 zb) vs exact total T | "
              f"{td:.5f} (diffusion) | {tot:.5f} | {(td / tot - 1) * 100:+.2f} % | | |")
    t0 = time.perf_counter()
    t = TS.run(20.0, 0.9, 1.3, 100_000)
    f = flat_reflectance(0.9, 0.1, eta=1.3, photons=100_000, cache=False)
    dt = time.perf_counter() - t0
    _row("slab 20 mfp, albedo 0.9, eta 1.3: R vs the half-space (both simulated)", t.total_reflectance,
         t.total_reflectance_se, f.reflectance, f.reflectance_se, dt)
    _row("... R vs exact transport", t.total_reflectance, t.total_reflectance_se,
         X.transport_slab(20.0, 0.9, 1.3)["reflectance"], 0, 0)
    _row("... R vs the dipole (diffusion)", t.total_reflectance, t.total_reflectance_se,
         dipole_reflectance(0.9, 0.1, 1.3), 0, 0)
    for albedo, ds, photons in ((0.99, (8.0, 16.0), 60_000), (0.9, (3.0, 6.0), 100_000)):
        t0 = time.perf_counter()
        ts = [TS.run(d, albedo, 1.3, photons) for d in ds]
        dt = time.perf_counter() - t0
        for d, t in zip(ds, ts):
            _row(f"slab {d:g} mfp, albedo {albedo}, eta 1.3: T vs diffusion", t.total_transmittance,
                 t.total_transmittance_se, X.diffusion_slab(albedo, 1 - albedo, d, 1.3)[1], 0, dt / 2)
            ex = X.transport_slab(d, albedo, 1.3)
            _row("... T vs exact transport", t.total_transmittance, t.total_transmittance_se,
                 ex["transmittance"] + ex["transmittance_unscattered"], 0, 0)
        k, k_se = TS._slope(ts, ds[1] - ds[0])
        _row(f"decay constant {ds[0]:g}-{ds[1]:g} mfp, albedo {albedo}: vs sigma_tr = sqrt(3 sigma_a sigma_t')", k,
             k_se, math.sqrt(3 * (1 - albedo)), 0, 0)
        _row("... vs transport theory's exact asymptotic constant", k, k_se, X.transport_decay(albedo), 0, 0)
    thin = TS.run(1.0, 0.9, 1.3, 20_000)
    _row("slab 1 mfp, albedo 0.9: T scattered vs diffusion", thin.transmittance, thin.transmittance_se,
         X.diffusion_slab(0.9, 0.1, 1.0, 1.3)[1], 0, 0)

    ss, sa = T.MARBLE_RED
    with tempfile.TemporaryDirectory() as tmp:
        for r in (1.0, 1.5, 2.0):
            t0 = time.perf_counter()
            tally = simulate_sphere(r * 1e-3, ss * 1e3, sa * 1e3, g=0.0, eta=1.0, photons=T.DARK_PHOTONS, cache=False)
            o, o_se = T.ours_dark_exitance(tally)
            m, m_se = T.mitsuba_dark_exitance(r, ss, sa, Path(tmp))
            _row(f"Mitsuba: marble (red) sphere r {r:g} mm, eta 1, exitance theta >= 120 deg", o, o_se, m, m_se,
                 time.perf_counter() - t0)
    for d, ss_, sa_ in T.SLABS:
        t0 = time.perf_counter()
        t = simulate_slab(d * 1e-3, ss_ * 1e3, sa_ * 1e3, eta=1.0, photons=T.SLAB_PHOTONS, bins=T.SLAB_BINS,
                          cache=False)
        (tm, tm_se), below, above = T.mitsuba_slab(d, ss_, sa_)
        ex = X.transport_slab(d * (ss_ + sa_), ss_ / (ss_ + sa_), 1.0, bins=T.SLAB_BINS)
        dt = time.perf_counter() - t0
        what = f"Mitsuba: slab tau {d * (ss_ + sa_):g}, albedo {ss_ / (ss_ + sa_):.3f}, eta 1"
        _row(f"{what}: T scattered (meter)", t.transmittance, t.transmittance_se, tm, tm_se, dt)
        _row("... Mitsuba's T vs exact transport", tm, tm_se, ex["transmittance"], 0, 0)
        _row("... radiance along the normal, transmitted (ours: sin^2 < 0.02)", t.radiance_transmitted[0],
             t.radiance_transmitted_se[0], below[0], below[1], 0)
        _row("... reflected", t.radiance_reflected[0], t.radiance_reflected_se[0], above[0], above[1], 0)
        _row("... Mitsuba's normal radiance transmitted vs exact", below[0], below[1],
             ex["radiance_normal_transmitted"], 0, 0)
        _row("... reflected", above[0], above[1], ex["radiance_normal_reflected"], 0, 0)
    t0 = time.perf_counter()
    rows = T.compare()
    z = np.array([row[-1] for row in rows])
    print(f"\nsphere radiance rings (tests/test_scatter_mitsuba.py, seeds {T.SEED_STEP} apart): rms z "
          f"{math.sqrt(np.mean(z ** 2)):.2f}, max |z| {np.abs(z).max():.2f} over {len(z)} rings "
          f"({time.perf_counter() - t0:.0f} s)")
    for v, a, b, lo, so, lm, sm, zz in rows:
        print(f"  {v:5s} {a:5.0f}-{b:3.0f}  ours {lo:.5f} ± {so:.5f}  mitsuba {lm:.5f} ± {sm:.5f}  z {zz:+.2f}")
    print(f"[{load()}] done", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--photons", type=int, default=200_000, help="per marble sphere (a)")
    ap.add_argument("--peer-photons", type=int, default=16_000_000, help="ours on the peer sphere (b)")
    ap.add_argument("--peer-material", default="2,1,0.1", help="radius mm, sigma_s, sigma_a 1/mm")
    ap.add_argument("--threads", type=int, default=1, help="Mitsuba threads (0: all cores)")
    ap.add_argument("--cross-checks", action="store_true", help="only the cross-check table (c)")
    args = ap.parse_args(argv)
    print(describe())
    print(f"[{load()}] {os.cpu_count()} cores", flush=True)
    if args.cross_checks:
        cross_checks()
        return
    throughput(args.photons)
    peer(tuple(float(x) for x in args.peer_material.split(",")), args.peer_photons, args.threads)


if __name__ == "__main__":
    main()

"""The geometric shading error with and without a tangent-space normal map, on a real bake.

    .venv/bin/python scripts/normal_map_error.py [MESH] [--faces N] [--size S] [--units m]

Bakes MESH (default: the corpus bunny, ../shared/corpus/cj_stanford-bunny.obj, marble) at the
balanced preset (or --faces / --size), then measures cdrf_bake.analysis.measure's geometric part
p99 (f(theta_low) - f(theta_true) at the source's curvature, 50k surface points, random lights)
three ways: the asset's interpolated vertex normals (today), and the normal decoded from the baked
map (cdrf_bake.geometry.normalmap) in the asset's MikkTSpace frame, fetched bilinearly as float
and as 8-bit (an sRGB-free PNG); plus |n.l| differences directly.  Not wired into the pipeline
yet: docs/design/normal-map-research.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
CORPUS = ROOT.parent / "shared" / "corpus"


def sample_faces(geo: dict, n: int, seed: int):
    """The faces and barycentrics measure.sample_surface draws (the same generator calls)."""
    pos, faces = np.asarray(geo["positions"], np.float64), np.asarray(geo["faces"], np.int64)
    tri = pos[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return face, np.stack([1 - s, s * (1 - r2), s * r2], axis=1)


def measure(mesh, overrides: dict) -> dict:
    """{"faces", "size", "normals_from", "texels", "seconds_map", "rows": {name: {"geometric_p99", ...}}} of
    the bake of ``mesh`` with BakeConfig ``overrides``; rows: "today" (the interpolated vertex normals),
    "float", "8-bit", "16-bit" (the normal map decoded in the asset's frame, fetched bilinearly)."""
    from cdrf_bake.analysis.measure import SAMPLES, SEED, fetch_texture, shading_error
    from cdrf_bake.core.mesh import Mesh
    from cdrf_bake.geometry.normalmap import Frames, bake_normal_map, decode
    from cdrf_bake.pipeline.options import BakeConfig
    from cdrf_bake.pipeline.plan import resolve
    from cdrf_bake.pipeline.stages import Stages

    plan = resolve(BakeConfig().with_overrides(overrides))
    st = Stages(mesh)
    baked, geo = st.bake(plan)
    smp = st.samples(plan)
    source, label, _ = st.shading_source(plan)
    curv, _ = st.curvature(plan)
    faces = np.asarray(geo["faces"], np.int64)
    low = Mesh(np.asarray(geo["positions"], np.float64), faces, corner_uv=np.asarray(geo["uv"], np.float64)[faces])
    corner_n = np.asarray(geo["normals"], np.float64)[faces]
    t0 = time.perf_counter()
    nm = bake_normal_map(low, corner_n, source, None if source.corner_normals is not None else curv.normals,
                         plan.bake, cage=st.cage(plan))
    seconds = time.perf_counter() - t0
    face, bary = sample_faces(geo, SAMPLES, SEED)
    uv = np.einsum("nk,nkd->nd", bary, low.corner_uv[face])
    assert np.allclose(uv, smp.uv)
    frames = Frames(low.corner_uv, corner_n, nm.tangents)
    normals = {"today": smp.normals}
    for name, image in (("float", nm.image), ("8-bit", np.round(nm.image * 255) / 255),
                        ("16-bit", np.round(nm.image * 65535) / 65535)):
        normals[name] = decode(frames, face, uv[:, 0], uv[:, 1], fetch_texture(image, uv))
    rows = {}
    for name, n in normals.items():
        err = shading_error(smp._replace(normals=n), baked.image, plan.config.precision, plan.sigma0_m,
                            st.layout(plan).channel_scale, plan.channel_scale)
        dndl = np.abs(((n - smp.true_normals) * smp.light).sum(1))
        ang = np.degrees(np.arccos(np.clip((n * smp.true_normals).sum(1), -1, 1)))
        rows[name] = {**{k: err[f"geometric_{k}"] for k in ("p95", "p99", "max")},
                      "dndl_p99": float(np.percentile(dndl, 99)), "angle_p50_deg": float(np.median(ang)),
                      "angle_p99_deg": float(np.percentile(ang, 99))}
    return {"faces": len(faces), "size": plan.bake.size, "normals_from": label, "texels": nm.stats.covered_texels,
            "seconds_map": seconds, "rows": rows}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("mesh", nargs="?", default=str(CORPUS / "cj_stanford-bunny.obj"))
    ap.add_argument("--faces", type=int)
    ap.add_argument("--size", type=int)
    ap.add_argument("--units", default="m")
    ap.add_argument("--material", default="marble")
    a = ap.parse_args(argv)
    over = {"units": a.units, "material": a.material}
    if a.faces:
        over["target_faces"] = a.faces
    if a.size:
        over["texture_size"] = a.size
    r = measure(a.mesh, over)
    print(f"{Path(a.mesh).name}: {r['faces']} faces, {r['size']}^2, normals {r['normals_from']}; normal map "
          f"{r['seconds_map']:.1f} s ({r['texels']} texels)")
    for name, e in r["rows"].items():
        print(f"  {name}: geometric p99 {e['p99']:.4f} (p95 {e['p95']:.4f}, max {e['max']:.3f}); |dn.l| p99 "
              f"{e['dndl_p99']:.4f}; angle to truth p50 {e['angle_p50_deg']:.2f} p99 {e['angle_p99_deg']:.2f} deg")


if __name__ == "__main__":
    main()

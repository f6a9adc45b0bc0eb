"""``cdrf-bake curvature``: per-vertex mean and principal curvature at several scales."""

from __future__ import annotations

from cdrf_bake.cli.common import curvature_options, emit, load_repaired, run_curvature, scale_name
from cdrf_bake.core.units import DEFAULT_LOAD_UNITS, LOAD_UNITS


def add_parser(sub) -> None:
    c = sub.add_parser("curvature", help="per-vertex mean and principal curvature at several scales",
                       description="Repair the mesh and estimate H, k1 >= k2 (1/m, convex positive) per "
                       "vertex at each scale: 0 = the finest the mesh supports (3-ring quartic fit), a "
                       "length = a world-space ball of that radius (quadric fit).")
    c.add_argument("input", help="mesh file")
    c.add_argument("-o", "--output", required=True, help="output .npz (arrays) or .ply (vertex properties)")
    c.add_argument("--scales", default="0", help="comma-separated radii with units, 0 = finest (default %(default)s)")
    c.add_argument("--units", choices=LOAD_UNITS, default=DEFAULT_LOAD_UNITS, help="unit of OBJ/PLY/STL/OFF numbers (default %(default)s)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=run)


def run(args) -> int:
    from cdrf_bake.core.files import check_output
    from cdrf_bake.io.fields import FORMATS, write_fields

    opts = curvature_options(args)
    check_output(args.output, FORMATS)
    loaded, repaired = load_repaired(args)
    mesh = repaired.mesh
    res = run_curvature(args, mesh, opts)
    write_fields(args.output, mesh.vertices, mesh.faces,
                 {"mean_curvature": res.mean_curvature, "k1": res.k1, "k2": res.k2}, res.scales)
    lines = [f"wrote {args.output}: {len(mesh.vertices)} vertices, {len(res.scales)} scale(s)"]
    for st in res.stats:
        lines.append(f"  {scale_name(st.scale_m):>10}: H p5 {st.H_percentiles['5']:.4g}, p50 "
                     f"{st.H_percentiles['50']:.4g}, p95 {st.H_percentiles['95']:.4g} 1/m; "
                     f"{st.neighbours_median:.0f} neighbours, {st.seconds:.2f} s")
    emit(args, "\n".join(lines), {"output": str(args.output), "repair": repaired.report.as_dict(),
                                    "curvature": res.as_dict()})
    return 0

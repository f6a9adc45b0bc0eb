"""``cdrf-bake inspect``: what load found in a mesh file, what repair would change, curvature percentiles."""

from __future__ import annotations

from cdrf_bake.cli.common import curvature_options, emit, load_repaired, run_curvature, scale_name
from cdrf_bake.core.units import DEFAULT_LOAD_UNITS, LOAD_UNITS


def add_parser(sub) -> None:
    i = sub.add_parser("inspect", help="counts, bbox, units, topology, repair actions, curvature percentiles",
                       description="Describe a mesh file: what load found, what repair would change and, "
                       "with --scales, curvature percentiles per scale.")
    i.add_argument("input", help="mesh file (obj, ply, stl, off, gltf, glb, usd/usda/usdc/usdz)")
    i.add_argument("--units", choices=LOAD_UNITS, default=DEFAULT_LOAD_UNITS, help="unit of OBJ/PLY/STL/OFF numbers (default %(default)s)")
    i.add_argument("--scales", help="also show curvature percentiles at these scales, e.g. 0,1mm,4mm")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from cdrf_bake.geometry.repair import describe

    copts = curvature_options(args) if args.scales else None
    loaded, repaired = load_repaired(args)
    info, before, rep = loaded.info, describe(loaded.mesh), repaired.report
    payload = {"load": info.as_dict(), "as_loaded": before.as_dict(), "repair": rep.as_dict()}
    lo, hi = np.asarray(before.bbox_min), np.asarray(before.bbox_max)
    lines = [f"{args.input}",
             f"  format            {info.format}, units {info.source_units} (x{info.unit_scale:g} to metres)",
             f"  vertices / faces  {before.vertices} / {before.faces} triangles"
             + (f" ({info.polygons_triangulated} polygons triangulated)" if info.polygons_triangulated else ""),
             f"  bbox (m)          {_vec(lo)} .. {_vec(hi)}  size {_vec(hi - lo)}, diagonal {before.bbox_diagonal:.4g}",
             f"  UVs               {'yes' if before.has_uv else 'no'}",
             f"  normals           {_normals(info)}",
             f"  components        {rep.components} ({rep.closed_components} closed) after repair",
             f"  boundary edges    {rep.boundary_edges} after repair (as loaded {before.boundary_edges})",
             f"  non-manifold edges {rep.non_manifold_edges} after repair (as loaded {before.non_manifold_edges})",
             "  repair would:"]
    actions = [(rep.welded_vertices, "weld vertices"), (rep.zero_area_faces_removed, "drop zero-area faces"),
               (rep.duplicate_faces_removed, "drop duplicate faces"),
               (rep.unreferenced_vertices_removed, "drop unreferenced vertices"),
               (rep.faces_flipped_for_consistency, "flip faces for consistent winding"),
               (rep.parts_reoriented_outward, "turn closed parts outward")]
    lines += [f"    {n:>8}  {what}" for n, what in actions if n] or ["    nothing"]
    if copts is not None:
        res = run_curvature(args, repaired.mesh, copts)
        payload["curvature"] = res.as_dict()
        lines.append("  mean curvature H (1/m) percentiles    p1        p5       p50       p95       p99")
        for st in res.stats:
            pc = st.H_percentiles
            lines.append(f"    {scale_name(st.scale_m):>12}" + "".join(f"{pc[k]:>10.4g}" for k in ("1", "5", "50", "95", "99")))
    emit(args, "\n".join(lines), payload)
    return 0


def _normals(info) -> str:
    """Where the input's own normals come from (they win over the bake's crease angle), or none."""
    if info.normals_source == "smoothing_groups":
        g = info.smoothing_groups or {}
        n = g.get("groups", 0)
        return f"from its smoothing groups ({n} group{'s' * (n != 1)}, {g.get('flat_faces', 0)} flat faces)"
    return "its own, from the file" if info.normals_source == "file" else "none (the bake splits them at creases)"


def _vec(x) -> str:
    return "(" + ", ".join(f"{c:.4g}" for c in x) + ")"

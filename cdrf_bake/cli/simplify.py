"""``cdrf-bake simplify``: repair and simplify a mesh, with the achieved Hausdorff error."""

from __future__ import annotations

from cdrf_bake.cli.common import emit, load_repaired, warn
from cdrf_bake.core.units import DEFAULT_LOAD_UNITS, LOAD_UNITS


def add_parser(sub) -> None:
    m = sub.add_parser("simplify", help="repair and simplify a mesh; report the Hausdorff error",
                       description="Load, repair and simplify a mesh; the achieved symmetric Hausdorff "
                       "distance is measured by sampling both surfaces.")
    m.set_defaults(func=run)
    m.arguments(_arguments)  # the defaults are SimplifyOptions' (cdrf_bake.geometry.simplify imports numpy)


def _arguments(m) -> None:
    from cdrf_bake.geometry.simplify import (
        DEFAULT_TARGET_FACES,
        SIMPLIFIERS,
        SimplifyOptions,
    )

    so = SimplifyOptions()
    m.add_argument("input", help="mesh file")
    m.add_argument("-o", "--output", required=True, help="output mesh (.obj, .ply, .stl, .off, .glb)")
    m.add_argument("--simplifier", choices=SIMPLIFIERS, default=so.simplifier, help="(default %(default)s)")
    g = m.add_mutually_exclusive_group()
    g.add_argument("--target-faces", type=int, help=f"face budget (default {DEFAULT_TARGET_FACES})")
    g.add_argument("--ratio", type=float, help="fraction of faces kept, 0 < R <= 1")
    m.add_argument("--units", choices=LOAD_UNITS, default=DEFAULT_LOAD_UNITS, help="unit of OBJ/PLY/STL/OFF numbers (default %(default)s)")
    m.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from cdrf_bake.core.files import check_output
    from cdrf_bake.geometry.simplify import SimplifyOptions, simplify
    from cdrf_bake.io.meshfile import FORMATS, write_mesh

    opts = SimplifyOptions(simplifier=args.simplifier, target_faces=args.target_faces,
                           ratio=args.ratio).validate()
    check_output(args.output, FORMATS)
    loaded, repaired = load_repaired(args)
    res = simplify(repaired.mesh, opts)
    warn(args, res.stats.warnings)
    write_mesh(args.output, res.mesh)
    st = res.stats
    emit(args, f"wrote {args.output}: {st.simplifier} {st.faces_in} -> {st.faces_out} faces in {st.seconds:.2f} s; "
          f"Hausdorff max {st.hausdorff_max_rel:.3g}, mean {st.hausdorff_mean_rel:.3g} of the bbox diagonal "
          f"({st.hausdorff_max:.3g} m / {st.hausdorff_mean:.3g} m)",
          {"output": str(args.output), "repair": repaired.report.as_dict(), "simplify": st.as_dict()})
    return 0

"""``cdrf-bake ambient``: how close Lambert, FaceWorks' three normals and the CDRF under SH light come to
the CDRF integrated over an environment, on spheres of several radii (cdrf_bake.studies.ambient)."""

from __future__ import annotations

from cdrf_bake.cli.common import emit


def add_parser(sub) -> None:
    a = sub.add_parser("ambient", help="measure ambient-light shading (Lambert, FaceWorks, CDRF-SH) against the "
                                       "brute-force CDRF on spheres under an environment")
    a.add_argument("--env", default="courtyard",
                   help="lat-long environment: a built-in name or a .hdr/.exr file (default %(default)s)")
    a.add_argument("--material", default="marble", help="preset whose sigma0 to use (default %(default)s)")
    a.add_argument("--sigma0", help="sigma0 R,G,B lengths instead of --material's, e.g. 2.2mm,1.7mm,1.5mm")
    a.add_argument("--radii", default="1mm,2mm,4mm,8mm,16mm", help="sphere radii with units (default %(default)s)")
    a.add_argument("--domain", choices=("line", "circle"), default="line", help="CDRF blur domain (default line)")
    a.add_argument("--points", type=int, default=1024, help="points on each sphere (default %(default)s)")
    a.add_argument("--env-height", type=int, default=64,
                   help="rows the environment is reduced to for the reference (default %(default)s; cost ~ rows^2)")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=run)


def run(args) -> int:
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.core.units import parse_length, parse_lengths
    from cdrf_bake.model import materials
    from cdrf_bake.studies import ambient

    if args.points < 16 or args.points > 1_000_000:
        raise InputError(f"--points must be 16 to 1000000 (got {args.points})")
    sigma0 = parse_lengths(args.sigma0, "--sigma0") if args.sigma0 else materials.get(args.material).sigma0_m
    radii = tuple(parse_length(r, "--radii") for r in args.radii.split(","))
    if any(r <= 0 for r in radii):
        raise InputError(f"--radii must be > 0 (got {args.radii!r})")
    env = ambient.environment(args.env, args.env_height)
    rows = ambient.sphere_table(env, sigma0, radii, args.domain, args.points)
    text = [f"ambient light on spheres: environment {args.env} ({env.shape[1]} x {env.shape[0]}), "
            f"sigma0 {'/'.join(f'{s * 1e3:.3g}' for s in sigma0)} mm, {args.domain} domain, {args.points} points",
            "error per channel over the mean of the brute-force reference, worst channel; RMS:", "",
            ambient.table_markdown(rows), "", "max:", "", ambient.table_markdown(rows, what="max")]
    emit(args, "\n".join(text), {"environment": args.env, "sigma0_m": list(sigma0), "domain": args.domain,
                                 "points": args.points, "rows": rows})
    return 0

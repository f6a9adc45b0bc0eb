"""``cdrf-bake lut``: bake the CDRF lookup table as OpenEXR or 16-bit PNG (by the extension of -o), or measure
its size/storage/error trade-off."""

from __future__ import annotations

from cdrf_bake.cli.common import emit
from cdrf_bake.core.errors import InputError


def add_parser(sub) -> None:
    q = sub.add_parser("lut", help="bake the (n.l, sigma) or (n.l, curvature) lookup table as OpenEXR",
                       description="Bake the CDRF lookup table. Without --sigma0/--profile/--burley: the generic "
                       "table Y(n.l, sigma). With them: an RGB material table indexed by (n.l, |curvature|).")
    q.set_defaults(func=run)
    q.arguments(_arguments)  # the defaults are LutOptions' (cdrf_bake.model.lut imports numpy)


def _arguments(q) -> None:
    from cdrf_bake.model.lut import LutOptions

    d = LutOptions()
    q.add_argument("-o", "--output", help="output .exr (half/float, cdrf:* attributes) or .png (16-bit linear)")
    q.add_argument("--size", default=f"{d.width}x{d.height}", help="WxH texels (default %(default)s)")
    q.add_argument("--sigma-max", type=float, default=d.sigma_max, help="top of the sigma axis, radians (default %(default)s)")
    q.add_argument("--domain", choices=("line", "circle"), default=d.domain, help="blur domain (default %(default)s)")
    q.add_argument("--precision", choices=("half", "float"), default=d.precision, help="storage (default %(default)s)")
    q.add_argument("--tolerance", type=float, help="choose the smallest size whose max error is <= this")
    q.add_argument("--sigma0", help="material: sigma0 per channel with units, e.g. 2.2mm,1.8mm,1.5mm (one value: grey)")
    q.add_argument("--profile", help="material: a multi-Gaussian diffusion profile (deon-skin)")
    q.add_argument("--burley", metavar="SPEC", help="material: Burley's normalized diffusion (Unity HDRP / Unreal "
                   "profiles): d per channel with units (1.2mm,0.6mm,0.3mm), a Unity diffusion profile .asset[#NAME] "
                   "or Unreal's copied SubsurfaceProfile Settings text")
    q.add_argument("--kappa-max", type=float, help="material: largest |curvature| covered, 1/m (default 1000)")
    q.add_argument("--min-radius", help="material: smallest radius covered, e.g. 1mm (sets --kappa-max)")
    q.add_argument("--report", metavar="DIR", help="measure size x storage -> error, file size, time; write CSV and markdown")
    q.add_argument("--report-sizes", help="comma-separated square sizes for --report (default 32,...,1024)")
    q.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from cdrf_bake.io.lutfile import lut_format, write_lut
    from cdrf_bake.model import lut as L

    opts = _lut_options(args)
    profile, kappa_max = _material(args)
    if args.report:
        return _lut_report(args, opts, profile, kappa_max)
    if not args.output:
        raise InputError("lut needs -o FILE.exr or FILE.png (or --report DIR)")
    lut_format(args.output)  # refuse an unknown extension before the work
    table = L.bake_generic(opts) if profile is None else L.bake_material(profile, kappa_max, opts)
    write_lut(args.output, table)
    s = table.stats
    payload = {"output": str(args.output), "width": table.width, "height": table.height,
               "channels": list(table.channels), "v_axis": table.v_axis, "v_max": table.v_max,
               "domain": table.domain, "precision": table.precision,
               "max_error": s["max_error"], "rms_error": s["rms_error"]}
    if "tolerance" in s:
        payload["tolerance"] = s["tolerance"]
    storage = table.precision if lut_format(args.output) == "exr" else "16-bit PNG"
    payload["format"] = lut_format(args.output)
    text = (f"wrote {args.output}: {table.width}x{table.height} {'/'.join(table.channels)} {storage}, "
            f"{table.v_axis} in [0, {table.v_max:.6g}] {'rad' if table.v_axis == 'sigma' else '1/m'}, "
            f"domain {table.domain}; bilinear max error {s['max_error']:.3g}, RMS {s['rms_error']:.3g}"
            + (f" (smallest size within --tolerance {s['tolerance']:g})" if "tolerance" in s else ""))
    emit(args, text, payload)
    return 0


def _lut_options(args):
    from cdrf_bake.model.lut import LutOptions
    from cdrf_bake.core.units import parse_size

    w, h = parse_size(args.size)
    return LutOptions(width=w, height=h, sigma_max=args.sigma_max, domain=args.domain,
                      precision=args.precision, tolerance=args.tolerance).validate()


def _material(args):
    """(profile, kappa_max) for a material table, or (None, None) for the generic one."""
    from cdrf_bake.model.cdrf import DEON_SKIN, Profile
    from cdrf_bake.core.units import parse_length, parse_lengths

    given = [flag for flag, v in (("--sigma0", args.sigma0), ("--profile", args.profile), ("--burley", args.burley))
             if v is not None]
    if len(given) > 1:
        raise InputError(f"give one of --sigma0, --profile and --burley (got {' and '.join(given)})")
    if not given:
        if args.kappa_max is not None or args.min_radius is not None:
            raise InputError("--kappa-max/--min-radius index a material table: add --sigma0, --profile or --burley")
        return None, None
    profiles = {DEON_SKIN.name: DEON_SKIN}
    if args.burley is not None:
        from cdrf_bake.model.burley import parse_spec

        profile = parse_spec(args.burley)
    elif args.profile:
        if args.profile not in profiles:
            raise InputError(f"unknown --profile {args.profile!r} (known: {', '.join(profiles)})")
        profile = profiles[args.profile]
    else:
        profile = Profile.single(parse_lengths(args.sigma0, "--sigma0"))
    if args.kappa_max is not None and args.min_radius is not None:
        raise InputError("give --kappa-max or --min-radius, not both")
    if args.min_radius is not None:
        r = parse_length(args.min_radius, "--min-radius")
        if r <= 0:
            raise InputError("--min-radius must be > 0")
        kappa_max = 1.0 / r
    else:
        from cdrf_bake.model.lut import DEFAULT_KAPPA_MAX
        kappa_max = DEFAULT_KAPPA_MAX if args.kappa_max is None else args.kappa_max
    return profile, kappa_max



def _lut_report(args, opts, profile, kappa_max) -> int:
    from pathlib import Path

    from cdrf_bake.studies import lut_report
    from cdrf_bake.core.errors import WriteError
    from cdrf_bake.core.files import write_text

    out = Path(args.report)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WriteError(f"cannot create report folder {out}: {e.strerror or e}") from None
    try:
        sizes = lut_report.REPORT_SIZES if not args.report_sizes else tuple(int(x) for x in args.report_sizes.split(","))
    except ValueError:
        raise InputError(f"--report-sizes: expected comma-separated integers such as 64,128 (got {args.report_sizes!r})") from None
    rows = lut_report.report(opts, profile, kappa_max, sizes)
    what = "generic" if profile is None else profile.name
    title = f"CDRF LUT speed/accuracy ({what}, domain {opts.domain})"
    md = lut_report.report_markdown(rows, title)
    write_text(out / "lut_report.md", md)
    write_text(out / "lut_report.csv", lut_report.report_csv(rows))
    emit(args, md.rstrip() + f"\n\nwrote {out / 'lut_report.md'} and {out / 'lut_report.csv'}",
          {"rows": rows, "markdown": str(out / "lut_report.md"), "csv": str(out / "lut_report.csv")})
    return 0

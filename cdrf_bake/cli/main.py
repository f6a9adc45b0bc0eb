"""The ``cdrf-bake`` command line: a thin shell over the stages.

Every error a user can cause ends as one line on stderr and an exit code from
``cdrf_bake.core.errors`` (2 input, 3 missing dependency, 4 write error, 64 usage);
no traceback unless CDRF_BAKE_DEBUG=1.  Heavy modules are imported inside the
command functions so ``cdrf-bake --help`` starts instantly.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

from cdrf_bake import __version__
from cdrf_bake.cli import bake, tradeoff
from cdrf_bake.cli.common import STAGE_FILE_ENV as _STAGE_FILE_ENV
from cdrf_bake.cli.common import warn as _warn
from cdrf_bake.core.errors import CdrfError, InputError

EXIT_USAGE = 64
EXIT_INTERNAL = 70


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit code 64."""

    def error(self, message: str) -> None:  # noqa: D102
        sys.stderr.write(f"{self.prog}: error[E001]: {message} (see {self.prog} --help)\n")
        sys.exit(EXIT_USAGE)


def _emit(args, text: str, payload: dict) -> None:
    """Human text, or one JSON object with --json."""
    if getattr(args, "json", False):
        print(json.dumps(payload, sort_keys=True))
    elif text:
        print(text)


# --- lut ---------------------------------------------------------------------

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

    if args.sigma0 and args.profile:
        raise InputError("give --sigma0 or --profile, not both")
    if not (args.sigma0 or args.profile):
        if args.kappa_max is not None or args.min_radius is not None:
            raise InputError("--kappa-max/--min-radius index a material table: add --sigma0 or --profile")
        return None, None
    profiles = {DEON_SKIN.name: DEON_SKIN}
    if args.profile:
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


def cmd_lut(args) -> int:
    from cdrf_bake.io.lutfile import write_lut
    from cdrf_bake.model import lut as L

    opts = _lut_options(args)
    profile, kappa_max = _material(args)
    if args.report:
        return _lut_report(args, opts, profile, kappa_max)
    if not args.output:
        raise InputError("lut needs -o FILE.exr (or --report DIR)")
    table = L.bake_generic(opts) if profile is None else L.bake_material(profile, kappa_max, opts)
    write_lut(args.output, table)
    s = table.stats
    payload = {"output": str(args.output), "width": table.width, "height": table.height,
               "channels": list(table.channels), "v_axis": table.v_axis, "v_max": table.v_max,
               "domain": table.domain, "precision": table.precision,
               "max_error": s["max_error"], "rms_error": s["rms_error"]}
    if "tolerance" in s:
        payload["tolerance"] = s["tolerance"]
    text = (f"wrote {args.output}: {table.width}x{table.height} {'/'.join(table.channels)} {table.precision}, "
            f"{table.v_axis} in [0, {table.v_max:.6g}] {'rad' if table.v_axis == 'sigma' else '1/m'}, "
            f"domain {table.domain}; bilinear max error {s['max_error']:.3g}, RMS {s['rms_error']:.3g}"
            + (f" (smallest size within --tolerance {s['tolerance']:g})" if "tolerance" in s else ""))
    _emit(args, text, payload)
    return 0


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
    _emit(args, md.rstrip() + f"\n\nwrote {out / 'lut_report.md'} and {out / 'lut_report.csv'}",
          {"rows": rows, "markdown": str(out / "lut_report.md"), "csv": str(out / "lut_report.csv")})
    return 0


# --- shader ------------------------------------------------------------------

def cmd_shader(args) -> int:
    from cdrf_bake.model.shaders import ShaderOptions, generate
    from cdrf_bake.core.files import write_text
    from cdrf_bake.io.lutfile import read_lut

    luts = tuple(read_lut(p) for p in (args.lut or []))
    text = generate(ShaderOptions(lang=args.lang, uniforms=args.uniforms), luts)
    if args.output == "-":
        sys.stdout.write(text)
        return 0
    write_text(args.output, text)
    _emit(args, f"wrote {args.output} ({args.lang}, {len(text.splitlines())} lines)",
          {"output": str(args.output), "lang": args.lang, "luts": [str(p) for p in (args.lut or [])]})
    return 0



# --- mesh front half: inspect, simplify, curvature ---------------------------

def _load_repaired(args):
    """(load result, repair result) of args.input with --units."""
    from cdrf_bake.io.meshes import LoadOptions
    from cdrf_bake.geometry.repair import load_and_repair

    loaded, repaired = load_and_repair(args.input, LoadOptions(units=args.units).validate())
    _warn(args, loaded.info.warnings)
    return loaded, repaired


def _curvature_options(args):
    from cdrf_bake.geometry.curvature import CurvatureOptions

    from cdrf_bake.core.units import parse_scales

    return CurvatureOptions(scales=parse_scales(args.scales)).validate()


def _curvature(args, mesh, opts):
    from cdrf_bake.geometry.curvature import curvature
    from cdrf_bake.core.progress import Progress

    with Progress("curvature", len(opts.scales)) as bar:
        res = curvature(mesh.vertices, mesh.faces, opts, bar.step)
    _warn(args, res.warnings)
    return res


def _scale_name(s: float) -> str:
    return "finest" if s == 0 else f"{s * 1e3:g} mm"


def cmd_inspect(args) -> int:
    import numpy as np

    from cdrf_bake.geometry.repair import describe

    copts = _curvature_options(args) if args.scales else None
    loaded, repaired = _load_repaired(args)
    info, before, rep = loaded.info, describe(loaded.mesh), repaired.report
    payload = {"load": info.as_dict(), "as_loaded": before.as_dict(), "repair": rep.as_dict()}
    lo, hi = np.asarray(before.bbox_min), np.asarray(before.bbox_max)
    lines = [f"{args.input}",
             f"  format            {info.format}, units {info.source_units} (x{info.unit_scale:g} to metres)",
             f"  vertices / faces  {before.vertices} / {before.faces} triangles"
             + (f" ({info.polygons_triangulated} polygons triangulated)" if info.polygons_triangulated else ""),
             f"  bbox (m)          {_vec(lo)} .. {_vec(hi)}  size {_vec(hi - lo)}, diagonal {before.bbox_diagonal:.4g}",
             f"  UVs               {'yes' if before.has_uv else 'no'}",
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
        res = _curvature(args, repaired.mesh, copts)
        payload["curvature"] = res.as_dict()
        lines.append("  mean curvature H (1/m) percentiles    p1        p5       p50       p95       p99")
        for st in res.stats:
            pc = st.H_percentiles
            lines.append(f"    {_scale_name(st.scale_m):>12}" + "".join(f"{pc[k]:>10.4g}" for k in ("1", "5", "50", "95", "99")))
    _emit(args, "\n".join(lines), payload)
    return 0


def _vec(x) -> str:
    return "(" + ", ".join(f"{c:.4g}" for c in x) + ")"


def cmd_simplify(args) -> int:
    from cdrf_bake.io.meshfile import FORMATS, write_mesh
    from cdrf_bake.core.files import check_output
    from cdrf_bake.geometry.simplify import SimplifyOptions, simplify

    opts = SimplifyOptions(simplifier=args.simplifier, target_faces=args.target_faces,
                           ratio=args.ratio).validate()
    check_output(args.output, FORMATS)
    loaded, repaired = _load_repaired(args)
    res = simplify(repaired.mesh, opts)
    _warn(args, res.stats.warnings)
    write_mesh(args.output, res.mesh)
    st = res.stats
    _emit(args, f"wrote {args.output}: {st.simplifier} {st.faces_in} -> {st.faces_out} faces in {st.seconds:.2f} s; "
          f"Hausdorff max {st.hausdorff_max_rel:.3g}, mean {st.hausdorff_mean_rel:.3g} of the bbox diagonal "
          f"({st.hausdorff_max:.3g} m / {st.hausdorff_mean:.3g} m)",
          {"output": str(args.output), "repair": repaired.report.as_dict(), "simplify": st.as_dict()})
    return 0


def cmd_curvature(args) -> int:
    from cdrf_bake.io.fields import FORMATS, write_fields
    from cdrf_bake.core.files import check_output

    opts = _curvature_options(args)
    check_output(args.output, FORMATS)
    loaded, repaired = _load_repaired(args)
    mesh = repaired.mesh
    res = _curvature(args, mesh, opts)
    write_fields(args.output, mesh.vertices, mesh.faces,
                 {"mean_curvature": res.mean_curvature, "k1": res.k1, "k2": res.k2}, res.scales)
    lines = [f"wrote {args.output}: {len(mesh.vertices)} vertices, {len(res.scales)} scale(s)"]
    for st in res.stats:
        lines.append(f"  {_scale_name(st.scale_m):>10}: H p5 {st.H_percentiles['5']:.4g}, p50 "
                     f"{st.H_percentiles['50']:.4g}, p95 {st.H_percentiles['95']:.4g} 1/m; "
                     f"{st.neighbours_median:.0f} neighbours, {st.seconds:.2f} s")
    _emit(args, "\n".join(lines), {"output": str(args.output), "repair": repaired.report.as_dict(),
                                    "curvature": res.as_dict()})
    return 0


# --- preview ---------------------------------------------------------------------

def cmd_preview(args) -> int:
    from cdrf_bake.io.exr import write_exr
    from cdrf_bake.core.files import check_output
    from cdrf_bake.render.preview import PreviewOptions, render_asset, tonemap, write_png
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.core.units import parse_size, parse_vector

    d = PreviewOptions()
    opts = PreviewOptions(light_dir=parse_vector(args.light_dir, "--light-dir") if args.light_dir else d.light_dir,
                          view_dir=parse_vector(args.view_dir, "--view-dir") if args.view_dir else d.view_dir,
                          ortho=args.ortho, size=parse_size(args.size, "--size") if args.size else d.size,
                          layout=args.layout or d.layout,
                          exposure=d.exposure if args.exposure is None else args.exposure).validate()
    check_output(args.output, (".png",))
    if args.linear:
        check_output(args.linear, (".exr",))
    asset, image, lut = load_asset(args.input)
    r = render_asset(asset, image, lut, opts)
    write_png(args.output, tonemap(r.image, opts.exposure))
    if args.linear:
        write_exr(args.linear, {"R": r.image[..., 0], "G": r.image[..., 1], "B": r.image[..., 2],
                                "A": r.mask.astype("float32")}, {"cdrf:content": "linear radiance, no tonemap"},
                  precision="float")
    _emit(args, f"wrote {args.output} ({opts.size[0]}x{opts.size[1]}, {opts.layout})"
          + (f" and {args.linear}" if args.linear else ""),
          {"output": str(args.output), "linear": args.linear, "size": list(opts.size), "layout": opts.layout,
           "covered_pixels": int(r.mask.sum())})
    return 0


# --- fit / materials -----------------------------------------------------------

def _fit_material(args):
    """The material to simulate: a preset, optionally with coefficients overridden."""
    import dataclasses

    from cdrf_bake.model import materials
    from cdrf_bake.core.units import parse_coefficients

    mat = materials.get(args.material) if args.material else None
    if mat is None and not (args.sigma_s and args.sigma_a):
        raise InputError("--simulate needs --material NAME or both --sigma-s and --sigma-a")
    mat = mat or materials.Material("custom", (0.0,) * 3, (0.0,) * 3, source="command line")
    change = {}
    if args.sigma_s:
        change["sigma_s_prime"] = tuple(v * 1e-3 for v in parse_coefficients(args.sigma_s, "--sigma-s"))
    if args.sigma_a:
        change["sigma_a"] = tuple(v * 1e-3 for v in parse_coefficients(args.sigma_a, "--sigma-a"))
    if args.eta is not None:
        change["eta"] = args.eta
    if args.g is not None:
        change["g"] = args.g
    return dataclasses.replace(mat, **change) if change else mat


def cmd_fit(args) -> int:
    from cdrf_bake.physics import fit as F
    from cdrf_bake.core.errors import warning
    from cdrf_bake.core.files import check_output, write_text
    from cdrf_bake.core.progress import Progress
    from cdrf_bake.core.units import parse_lengths

    if bool(args.reference) == bool(args.simulate):
        raise InputError("give --reference DATA.csv or --simulate (with --material NAME or coefficients)")
    if args.reference and (args.material or args.sigma_s or args.sigma_a or args.radii):
        raise InputError("--material/--sigma-s/--sigma-a/--radii describe a simulation; not with --reference")
    if args.flat and not args.reference:
        raise InputError("--flat gives a --reference file's flat reflectance; a simulation computes its own")
    if args.photons < 1000 or (args.flat_photons is not None and args.flat_photons < 1000):
        raise InputError(f"--photons and --flat-photons must be >= 1000 (got {args.photons}, {args.flat_photons})")
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be >= 1 (got {args.workers})")
    if args.output:
        check_output(args.output, (".json",))
    if args.plot:
        check_output(args.plot, (".png",))
    if args.save_reference:
        if not args.simulate:
            raise InputError("--save-reference writes the simulated data; it needs --simulate")
        check_output(args.save_reference, (".csv",))
    info: dict = {"tool": "cdrf-bake", "version": __version__}
    if args.reference:
        from cdrf_bake.core.units import parse_vector

        flat = None
        if args.flat:
            flat = parse_vector(args.flat, "--flat", 3) if "," in args.flat else (float(args.flat),) * 3
        ref = F.read_reference(args.reference, flat)
        name = os.path.basename(args.reference)
    else:
        mat = _fit_material(args)
        radii = parse_lengths(args.radii, "--radii", count=len(args.radii.split(","))) if args.radii else None
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        workers = args.workers or cpus
        n_runs = 3 * (len(radii) if radii else len(F.RADII_FACTORS)) + 3  # spheres, then the flat Rd
        with Progress(f"simulate {mat.name}", n_runs) as bar:
            ref = F.simulate_reference(mat, radii, args.photons, args.seed, flat_photons=args.flat_photons,
                                       workers=workers, cache=not args.no_cache, progress=bar)
        name = mat.name
        info["material"] = {"name": mat.name, "sigma_s_prime_per_mm": list(mat.sigma_s_prime),
                            "sigma_a_per_mm": list(mat.sigma_a), "eta": mat.eta, "g": mat.g, "source": mat.source}
        info["warnings_input"] = [warning("W180", f"r = {r * 1e3:.3g} mm is under 2 transport lengths in "
                                          f"{F.CHANNELS[c]} (1/sigma_t' = {1e3 / (s + a):.3g} mm): light passes "
                                          "straight through; the fit is not meaningful there")
                                  for r in ref.radii_m for c, (s, a) in enumerate(zip(mat.sigma_s_prime_m, mat.sigma_a_m))
                                  if r * (s + a) < 2.0]
    if args.save_reference:
        write_text(args.save_reference, F.reference_csv(ref))
    res = F.fit(ref, args.normalize, args.domain)
    warnings = info.pop("warnings_input", []) + res.warnings
    payload = info | res.as_dict() | {"warnings": warnings, "name": name}
    if args.output:
        write_text(args.output, json.dumps(payload, indent=1, sort_keys=True) + "\n")
    if args.plot:
        from cdrf_bake.studies.plots import plot_fit

        plot_fit(res, args.plot, title=name)
    _warn(args, warnings)
    _emit(args, _fit_text(name, ref, res, args), payload)
    return 0


def _fit_text(name, ref, res, args) -> str:
    import math

    mm = lambda v: f"{v * 1e3:.3g}"  # noqa: E731
    radii = ", ".join(mm(r) for r in ref.radii_m)
    src = (f"simulated, {ref.extra['photons']} photons per sphere{' (cached)' if ref.extra.get('cached') else ''}"
           if ref.extra else f"reference {ref.source}")
    lines = [f"fit {name} ({src}; radii {radii} mm; normalize {res.normalize}: residuals in units of the flat "
             f"reflectance Rd {'/'.join(f'{v:.3g}' for v in ref.flat)})",
             f"{'channel':<8} {'sigma0 (mm)':>11} {'RMS':>7}   RMS per radius",]
    for c in range(3):
        m = res.fits[c]["cdrf"]
        lines.append(f"{'RGB'[c]:<8} {mm(m.params[0]):>11} {m.rms:>7.4f}   " + " ".join(f"{v:.4f}" for v in m.rms_per_radius))
    lines.append("models (RMS R/G/B; dark = model/data of the light beyond 120 deg, per radius, R):")
    labels = {"cdrf": "CDRF, one Gaussian", "circle": "circle domain", "lambert": "Lambert (no blur)",
              "two_gaussian": "two Gaussians"}
    for kind, label in labels.items():
        ms = [f[kind] for f in res.fits]
        if kind == "two_gaussian":
            par = "; ".join(f"{mm(m.params[0])} mm x {m.params[2]:.2f} + {mm(m.params[1])} mm" for m in ms)
        elif kind == "lambert":
            par = ""
        else:
            par = "sigma0 " + "/".join(mm(m.params[0]) for m in ms) + " mm"
        dark = " ".join(f"{v:.2f}" if math.isfinite(v) else "-" for v in ms[0].dark_ratio)
        lines.append(f"  {label:<20} {'/'.join(f'{m.rms:.4f}' for m in ms)}  dark {dark}  {par}")
    fr = res.free
    lines.append(f"  {'free scale (diag.)':<20} {'/'.join(f'{m.rms:.4f}' for m in fr)}  sigma0 "
                 + "/".join(mm(m.params[0]) for m in fr) + " mm, brightness / Rd "
                 + f"{min(min(m.scale) for m in fr):.2f}..{max(max(m.scale) for m in fr):.2f}")
    lines += [f"wrote {p}" for p in (args.output, args.plot, args.save_reference) if p]
    return "\n".join(lines)


def cmd_materials(args) -> int:
    from cdrf_bake.model import materials

    rows, payload = [], []
    for m in materials.MATERIALS.values():
        f = m.fitted or {}
        rms = f.get("rms")
        quality = "not fitted" if rms is None else _quality(max(rms))
        payload.append({"name": m.name, "sigma_s_prime_per_mm": list(m.sigma_s_prime), "sigma_a_per_mm": list(m.sigma_a),
                        "eta": m.eta, "g": m.g, "source": m.source, "sigma0_m": f.get("sigma0_m"), "rms": rms,
                        "quality": quality, "fit": f})
        if rms is None:
            rows.append(f"{m.name:<10} {'-':>18}")
            continue
        two = f.get("two_gaussian_rms")
        rows.append(f"{m.name:<10} {'/'.join(f'{s * 1e3:.3g}' for s in f['sigma0_m']):>18} "
                    f"{'/'.join(f'{v:.3f}' for v in rms):>18} "
                    f"{'/'.join(f'{v:.3f}' for v in two) if two else '-':>18} "
                    f"{'/'.join(f'{v:.2f}' for v in f['flat_reflectance']):>15}  {quality:<5} "
                    f"{'/'.join(f'{r * 1e3:.3g}' for r in (f['radii_m'][0], f['radii_m'][-1]))} mm"
                    + ("  (assumed coefficients)" if m.source.startswith("assumed") else ""))
    head = (f"{'material':<10} {'sigma0 R/G/B mm':>18} {'fit RMS R/G/B':>18} {'two-Gauss. RMS':>18} "
            f"{'flat Rd':>15}  quality radii")
    notes = ["RMS in units of the flat reflectance over every radius (cdrf-bake fit --material NAME --simulate, "
             "flat normalization);",
             "quality: good <= 0.05, fair <= 0.1, poor > 0.1 (one Gaussian does not describe that material: use "
             "--sigma0 by eye or a profile).",
             "Coefficients: Jensen et al. 2001 table 1 (g = 0, reduced form); jade: " + materials.get("jade").source]
    _emit(args, "\n".join([head, *rows, *notes]), {"materials": payload})
    return 0


def _quality(worst_rms: float) -> str:
    return "good" if worst_rms <= 0.05 else "fair" if worst_rms <= 0.1 else "poor"


# --- parser ------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    from cdrf_bake.model.lut import LutOptions

    d = LutOptions()
    p = _Parser(prog="cdrf-bake", description="Curvature-dependent reflectance (Kubo et al. 2010) asset pipeline.")
    p.add_argument("--version", action="version", version=f"cdrf-bake {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    q = sub.add_parser("lut", help="bake the (n.l, sigma) or (n.l, curvature) lookup table as OpenEXR",
                       description="Bake the CDRF lookup table. Without --sigma0/--profile: the generic "
                       "table Y(n.l, sigma). With them: an RGB material table indexed by (n.l, |curvature|).")
    q.add_argument("-o", "--output", help="output .exr")
    q.add_argument("--size", default=f"{d.width}x{d.height}", help="WxH texels (default %(default)s)")
    q.add_argument("--sigma-max", type=float, default=d.sigma_max, help="top of the sigma axis, radians (default %(default)s)")
    q.add_argument("--domain", choices=("line", "circle"), default=d.domain, help="blur domain (default %(default)s)")
    q.add_argument("--precision", choices=("half", "float"), default=d.precision, help="storage (default %(default)s)")
    q.add_argument("--tolerance", type=float, help="choose the smallest size whose max error is <= this")
    q.add_argument("--sigma0", help="material: sigma0 per channel with units, e.g. 2.2mm,1.8mm,1.5mm (one value: grey)")
    q.add_argument("--profile", help="material: a multi-Gaussian diffusion profile (deon-skin)")
    q.add_argument("--kappa-max", type=float, help="material: largest |curvature| covered, 1/m (default 1000)")
    q.add_argument("--min-radius", help="material: smallest radius covered, e.g. 1mm (sets --kappa-max)")
    q.add_argument("--report", metavar="DIR", help="measure size x storage -> error, file size, time; write CSV and markdown")
    q.add_argument("--report-sizes", help="comma-separated square sizes for --report (default 32,...,1024)")
    q.add_argument("--json", action="store_true", help="print one JSON object")
    q.set_defaults(func=cmd_lut)

    s = sub.add_parser("shader", help="write the portable GLSL/HLSL CDRF snippet",
                       description="Write the CDRF shader snippet (no #version line; include it).")
    s.add_argument("--lang", choices=("glsl", "hlsl"), default="glsl", help="(default %(default)s)")
    s.add_argument("--lut", action="append", metavar="LUT.exr",
                   help="bake this LUT's ranges in as constants (a generic and/or a material table)")
    s.add_argument("--uniforms", action="store_true", help="ranges as uniforms (GLSL) or a cbuffer (HLSL)")
    s.add_argument("-o", "--output", required=True, help="output file, or - for stdout")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_shader)

    units = ("m", "cm", "mm", "in")
    i = sub.add_parser("inspect", help="counts, bbox, units, topology, repair actions, curvature percentiles",
                       description="Describe a mesh file: what load found, what repair would change and, "
                       "with --scales, curvature percentiles per scale.")
    i.add_argument("input", help="mesh file (obj, ply, stl, off, gltf, glb, usd/usda/usdc/usdz)")
    i.add_argument("--units", choices=units, default="m", help="unit of OBJ/PLY/STL/OFF numbers (default %(default)s)")
    i.add_argument("--scales", help="also show curvature percentiles at these scales, e.g. 0,1mm,4mm")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=cmd_inspect)

    from cdrf_bake.geometry.simplify import SIMPLIFIERS, SimplifyOptions

    so = SimplifyOptions()
    m = sub.add_parser("simplify", help="repair and simplify a mesh; report the Hausdorff error",
                       description="Load, repair and simplify a mesh; the achieved symmetric Hausdorff "
                       "distance is measured by sampling both surfaces.")
    m.add_argument("input", help="mesh file")
    m.add_argument("-o", "--output", required=True, help="output mesh (.obj, .ply, .stl, .off, .glb)")
    m.add_argument("--simplifier", choices=SIMPLIFIERS, default=so.simplifier, help="(default %(default)s)")
    g = m.add_mutually_exclusive_group()
    g.add_argument("--target-faces", type=int, help="face budget (default 20000)")
    g.add_argument("--ratio", type=float, help="fraction of faces kept, 0 < R <= 1")
    m.add_argument("--units", choices=units, default="m", help="unit of OBJ/PLY/STL/OFF numbers (default %(default)s)")
    m.add_argument("--json", action="store_true", help="print one JSON object")
    m.set_defaults(func=cmd_simplify)

    c = sub.add_parser("curvature", help="per-vertex mean and principal curvature at several scales",
                       description="Repair the mesh and estimate H, k1 >= k2 (1/m, convex positive) per "
                       "vertex at each scale: 0 = the finest the mesh supports (3-ring quartic fit), a "
                       "length = a world-space ball of that radius (quadric fit).")
    c.add_argument("input", help="mesh file")
    c.add_argument("-o", "--output", required=True, help="output .npz (arrays) or .ply (vertex properties)")
    c.add_argument("--scales", default="0", help="comma-separated radii with units, 0 = finest (default %(default)s)")
    c.add_argument("--units", choices=units, default="m", help="unit of OBJ/PLY/STL/OFF numbers (default %(default)s)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=cmd_curvature)

    bake.add_parser(sub)
    tradeoff.add_parser(sub)

    v = sub.add_parser("preview", help="render a baked asset (Lambert beside CDRF) to PNG",
                       description="Headless moderngl render of a baked asset (OUTDIR or its .glb) with the "
                       "emitted GLSL snippet, its LUT and curvature texture.")
    v.add_argument("input", metavar="ASSET", help="bake output folder or its .glb/.gltf")
    v.add_argument("-o", "--output", required=True, help="output .png (tonemapped)")
    v.add_argument("--light-dir", help="X,Y,Z from the surface towards the light")
    v.add_argument("--view-dir", help="X,Y,Z the direction the camera looks")
    v.add_argument("--ortho", action="store_true", help="orthographic camera (default perspective)")
    v.add_argument("--size", help="WxH of the whole image")
    v.add_argument("--layout", choices=("figure1", "cdrf"), help="figure1: Lambert beside CDRF (default)")
    v.add_argument("--exposure", type=float, help="multiplier before tonemapping (default 1)")
    v.add_argument("--linear", metavar="FILE.exr", help="also write linear radiance (RGB + A mask, float)")
    v.add_argument("--json", action="store_true", help="print one JSON object")
    v.set_defaults(func=cmd_preview)

    f = sub.add_parser("fit", help="fit sigma0 per channel to simulated or measured spheres",
                       description="Least-RMS sigma0 per channel over every radius: against the Monte Carlo "
                       "simulator (--simulate, a preset or your coefficients) or your data (--reference CSV with "
                       "radius_m, theta_rad, r, g, b[, std_r, std_g, std_b]). Also reports Lambert, the circle "
                       "domain, a two-Gaussian profile and a free-scale fit. Normalization flat (default): the "
                       "data divided by the flat-surface reflectance, the shader's own error.")
    f.add_argument("--reference", metavar="DATA.csv", help="measured or rendered exitance per radius and theta")
    f.add_argument("--flat", help="with --reference: flat-surface reflectance R,G,B the data are divided by "
                   "(default: data already divided)")
    f.add_argument("--simulate", action="store_true", help="simulate the spheres (Monte Carlo)")
    f.add_argument("--material", help="preset to simulate (see cdrf-bake materials)")
    f.add_argument("--sigma-s", help="scattering R,G,B in 1/mm (reduced sigma_s' when g = 0), e.g. 2.19,2.62,3.0")
    f.add_argument("--sigma-a", help="absorption R,G,B in 1/mm")
    f.add_argument("--eta", type=float, help="relative index of refraction (default the preset's, 1.3)")
    f.add_argument("--g", type=float, help="Henyey-Greenstein asymmetry (default 0: the reduced form)")
    f.add_argument("--radii", help="sphere radii with units, e.g. 1mm,2mm,4mm,8mm,16mm "
                   "(default: those x max(1 mm, 2 transport lengths))")
    f.add_argument("--photons", type=int, default=1_000_000, help="photons per sphere and channel (default %(default)s)")
    f.add_argument("--flat-photons", type=int, help="photons for the flat-surface reflectance Rd "
                   "(default photons/4, at least 100000)")
    f.add_argument("--seed", type=int, default=1, help="random seed (default %(default)s)")
    f.add_argument("--workers", type=int, help="processes (default: the CPUs available); results do not depend on it")
    f.add_argument("--no-cache", action="store_true", help="do not read or write the simulation cache")
    f.add_argument("--normalize", choices=("flat", "free", "theta0"), default="flat",
                   help="flat: divide by the flat reflectance (default); free: a scale per radius; theta0: match at 0")
    f.add_argument("--domain", choices=("line", "circle"), default="line", help="CDRF blur domain (default line)")
    f.add_argument("-o", "--output", metavar="FIT.json", help="write the fit as JSON (sigma0_m in metres)")
    f.add_argument("--plot", metavar="FIG.png", help="plot data against the fitted curves, linear and log")
    f.add_argument("--save-reference", metavar="DATA.csv", help="also write the simulated exitance (and its "
                   "standard error) as a --reference CSV")
    f.add_argument("--json", action="store_true", help="print the JSON instead of the table")
    f.set_defaults(func=cmd_fit)

    a = sub.add_parser("materials", help="list the material presets with their fitted sigma0 and fit error")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=cmd_materials)

    from cdrf_bake.pipeline.batch import add_parser as batch_parser

    batch_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_USAGE
    from cdrf_bake.core.progress import Progress

    enabled = Progress.enabled
    if getattr(args, "json", False):
        Progress.enabled = False
    try:
        return args.func(args)
    except CdrfError as e:
        sys.stderr.write(f"cdrf-bake: error[{e.code}]: {e}\n")
        return e.exit_code
    except KeyboardInterrupt:
        sys.stderr.write("cdrf-bake: interrupted\n")
        return 130
    except Exception as e:  # a bug: still one line, unless debugging
        if os.environ.get("CDRF_BAKE_DEBUG", "") not in ("", "0"):
            raise
        sys.stderr.write(f"cdrf-bake: error[E900]: internal error: {type(e).__name__}: {e} "
                         "(set CDRF_BAKE_DEBUG=1 for details)\n")
        return EXIT_INTERNAL
    finally:
        Progress.enabled = enabled  # main may be called again in one process (tests, batch.main)


_SUPERVISED_ENV = "CDRF_BAKE_SUPERVISED"
SUPERVISED = ("bake",)  # commands whose in-process native code (embree, OpenEXR, usd-core, moderngl) can crash


def entry() -> int:
    """The ``cdrf-bake`` program: ``main``, with a ``bake`` run in a supervised child process.

    A native library that crashes in-process (a signal in embree, libigl, OpenEXR, usd-core or
    moderngl; xatlas and pymeshlab already run in isolated workers, cdrf_bake.core.isolate) would end
    the program with no message.  The supervisor, which imports nothing heavy, reports it as one
    line naming the stage that was running (E501, exit 6); the child's outputs are staged beside
    OUTDIR and never swapped in, so OUTDIR is as it was.  The child dies with its supervisor
    (PR_SET_PDEATHSIG), so killing ``cdrf-bake`` stops the bake.  CDRF_BAKE_ISOLATE=0 runs in-process.
    """
    argv = sys.argv[1:]
    command = next((a for a in argv if not a.startswith("-")), None)
    if os.environ.get(_SUPERVISED_ENV):
        _die_with_parent()
        return main(argv)
    if command not in SUPERVISED:
        return main(argv)
    from cdrf_bake.core.isolate import ISOLATE_ENV, env_flag

    if not env_flag(ISOLATE_ENV, True):
        return main(argv)
    return _supervise(argv)


def _supervise(argv: list[str]) -> int:
    import signal
    import subprocess
    import tempfile

    fd, stage_file = tempfile.mkstemp(prefix="cdrf-bake-stage-")
    os.close(fd)
    env = {**os.environ, _SUPERVISED_ENV: str(os.getpid()), _STAGE_FILE_ENV: stage_file}
    try:
        proc = subprocess.Popen([sys.executable, "-m", "cdrf_bake", *argv], env=env)
        forward = lambda signum, frame: proc.send_signal(signum)  # noqa: E731
        signal.signal(signal.SIGTERM, forward)
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C reaches the child itself
        code = proc.wait()
        stage = ""
        with contextlib.suppress(OSError):
            stage = Path(stage_file).read_text().strip()
    finally:
        os.unlink(stage_file)
    if code >= 0:
        return code
    _clean_after(argv)
    try:
        name = signal.Signals(-code).name
    except ValueError:
        name = f"signal {-code}"
    if -code in (signal.SIGTERM, signal.SIGKILL, signal.SIGINT):
        why = " (out of memory? the kernel kills with SIGKILL)" if -code == signal.SIGKILL else ""
        sys.stderr.write(f"cdrf-bake: error[E501]: {argv[0] if argv else 'bake'} was stopped by {name}{why} in stage "
                         f"{stage or 'start-up'}; OUTDIR is as it was\n")
    else:
        sys.stderr.write(f"cdrf-bake: error[E501]: stage {stage or 'start-up'}: the bake process died by {name} "
                         "in native code (embree, libigl, OpenEXR, usd-core or moderngl); OUTDIR is as it was. "
                         "Please report it with the input\n")
    return 6


def _clean_after(argv: list[str]) -> None:
    """Remove the staging folder a bake that died by a signal left beside its OUTDIR (if no other
    run holds OUTDIR's lock; else that run's own start-up cleans it)."""
    from cdrf_bake.pipeline import outdir as od
    from cdrf_bake.pipeline.run import check_outdir

    with contextlib.suppress(SystemExit, CdrfError, OSError):
        args = build_parser().parse_args(argv)
        out = check_outdir(Path(args.output))
        with od.locked(out, timeout=0):
            od.clean_leftovers(out)


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when its supervisor dies."""
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
        if str(os.getppid()) != os.environ.get(_SUPERVISED_ENV):  # the supervisor died before prctl
            os._exit(6)


if __name__ == "__main__":
    sys.exit(entry())

"""``cdrf-bake fit``: fit sigma0 per channel to simulated (Monte Carlo) or measured spheres."""

from __future__ import annotations

import json
import os

from cdrf_bake import __version__
from cdrf_bake.cli.common import emit, warn
from cdrf_bake.core.errors import InputError


def add_parser(sub) -> None:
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
    f.add_argument("--models", metavar="LIST",
                   help="comma-separated models to fit (default: all): cdrf, circle, lambert, two_gaussian, "
                   "cdrf+albedo, two+albedo, cdrf+albedo+transmission, two+albedo+transmission (the last four, "
                   "the profile models, take most of the time and need --normalize flat); cdrf is always fitted "
                   "(it is the shipped sigma0); best is chosen among the fitted")
    f.add_argument("-o", "--output", metavar="FIT.json", help="write the fit as JSON (sigma0_m in metres)")
    f.add_argument("--plot", metavar="FIG.png", help="plot data against the fitted curves, linear and log")
    f.add_argument("--save-reference", metavar="DATA.csv", help="also write the simulated exitance (and its "
                   "standard error) as a --reference CSV")
    f.add_argument("--json", action="store_true", help="print the JSON instead of the table")
    f.set_defaults(func=run)


def run(args) -> int:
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
    from cdrf_bake.physics.fit_profile import select_models

    models, kinds = select_models(args.models)
    if kinds and args.models is not None and args.normalize != "flat":
        raise InputError(f"--models {', '.join(kinds)}: the profile models fit the brightness themselves and "
                         f"need --normalize flat (got {args.normalize})")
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
        from cdrf_bake.core.threads import cpus, threads

        workers = args.workers or threads(cpus())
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
    res = F.fit(ref, args.normalize, args.domain, models)
    if args.normalize == "flat":
        from cdrf_bake.physics.fit_profile import add_profiles

        if kinds:
            with Progress("fit profile models", 1) as bar:
                bar.note("the albedo factor, two Gaussians and the transmission, per channel")
                add_profiles(res, name, kinds)
                bar.step("done")
        else:  # only the Gaussians' profiles and the best of them: no fitting
            add_profiles(res, name, kinds)
    warnings = info.pop("warnings_input", []) + res.warnings
    payload = info | res.as_dict() | {"warnings": warnings, "name": name}
    if args.output:
        write_text(args.output, json.dumps(payload, indent=1, sort_keys=True) + "\n")
    if args.plot:
        from cdrf_bake.studies.plots import plot_fit

        plot_fit(res, args.plot, title=name)
    warn(args, warnings)
    emit(args, _fit_text(name, ref, res, args), payload)
    return 0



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
              "two_gaussian": "two Gaussians", "cdrf+albedo": "one G. x albedo", "two+albedo": "two G. x albedo",
              "cdrf+albedo+transmission": "one G. x alb. + trans.", "two+albedo+transmission": "two G. x alb. + trans."}
    for kind, label in labels.items():
        if kind not in res.fits[0]:
            continue
        ms = [f[kind] for f in res.fits]
        if kind in res.profiles and kind not in ("cdrf", "two_gaussian"):
            par = _profile_text(ms)
        elif kind == "two_gaussian":
            par = "; ".join(f"{mm(m.params[0])} mm x {m.params[2]:.2f} + {mm(m.params[1])} mm" for m in ms)
        elif kind == "lambert":
            par = ""
        else:
            par = "sigma0 " + "/".join(mm(m.params[0]) for m in ms) + " mm"
        dark = " ".join(f"{v:.2f}" if math.isfinite(v) else "-" for v in ms[0].dark_ratio)
        mark = "*" if kind == res.best else " "
        lines.append(f"{mark} {label:<20} {'/'.join(f'{m.rms:.4f}' for m in ms)}  dark {dark}  {par}")
    fr = res.free
    lines.append(f"  {'free scale (diag.)':<20} {'/'.join(f'{m.rms:.4f}' for m in fr)}  sigma0 "
                 + "/".join(mm(m.params[0]) for m in fr) + " mm, brightness / Rd "
                 + f"{min(min(m.scale) for m in fr):.2f}..{max(max(m.scale) for m in fr):.2f}")
    if res.best:
        among = f" among the models fitted ({', '.join(res.fits[0])})" if args.models is not None else ""
        lines.append(f"best model (*): {res.best}{among}, in the cheapest shader tier (generic table; material "
                     "table; + transmission) with a model of RMS <= 0.05 per channel, the lit side no worse than one "
                     "Gaussian's and the dark side within 0.8-1.25 wherever it holds 1 % of the peak, the most accurate; "
                     "noise floor RMS " + "/".join(f"{v:.4f}" for v in res.noise) + "; bake it with --profile FIT.json")
    lines += [f"wrote {p}" for p in (args.output, args.plot, args.save_reference) if p]
    return "\n".join(lines)


def _profile_text(ms) -> str:
    """A profile model's terms, per channel: widths (mm) x weights, the albedo range, the transmission."""
    out = []
    for m in ms:
        t = m.extra
        g = " + ".join(f"{s * 1e3:.3g}x{w:.2f}" for s, w in zip(t["sigmas_m"], t["weights"]))
        a = f" a {min(t['albedo']):.2f}..{max(t['albedo']):.2f}"
        tr = t.get("transmission")
        out.append(g + a + (f" T {tr['tau']:.3g} e^-d/{tr['ell_m'] * 1e3:.3g}mm ^{tr['power']:.2f}" if tr else ""))
    return "; ".join(out)

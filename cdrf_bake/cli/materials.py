"""``cdrf-bake materials``: the material presets with their fitted sigma0 and fit error."""

from __future__ import annotations

from cdrf_bake.cli.common import emit


def add_parser(sub) -> None:
    a = sub.add_parser("materials", help="list the material presets with their fitted sigma0 and fit error")
    a.add_argument("name", nargs="?", help="one preset: every model its fit has, what each costs the shader "
                   "(fetches, scalar ALU) and buys (RMS, lit side, dark side)")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=run)


def run(args) -> int:
    from cdrf_bake.model import materials

    if args.name:
        return _models(args, materials.get(args.name))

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
        best = f.get("best")
        best_rms = (f.get("models_rms") or {}).get(best)
        payload[-1] |= {"best_model": best, "best_rms": best_rms,
                        "best_quality": _quality(max(best_rms)) if best_rms else None}
        rows.append(f"{m.name:<10} {'/'.join(f'{s * 1e3:.3g}' for s in f['sigma0_m']):>18} "
                    f"{'/'.join(f'{v:.3f}' for v in rms):>18} {quality:<5} "
                    f"{best or '-':<25} {'/'.join(f'{v:.3f}' for v in best_rms) if best_rms else '-':>18} "
                    f"{_quality(max(best_rms)) if best_rms else '-':<5} "
                    f"{'/'.join(f'{v:.2f}' for v in f['flat_reflectance']):>15}  "
                    f"{'/'.join(f'{r * 1e3:.3g}' for r in (f['radii_m'][0], f['radii_m'][-1]))} mm"
                    + ("  (assumed coefficients)" if m.source.startswith("assumed") else ""))
    head = (f"{'material':<10} {'sigma0 R/G/B mm':>18} {'one-Gauss. RMS':>18} {'qual.':<5} {'best model':<25} "
            f"{'its RMS R/G/B':>18} {'qual.':<5} {'flat Rd':>15}  radii")
    notes = ["RMS in units of the flat reflectance over every radius (cdrf-bake fit --material NAME --simulate, "
             "flat normalization), of the seed's one Gaussian and of the best model the fit found (in the cheapest",
             "shader tier with a model of RMS <= 0.05 per channel, the lit side no worse and the dark side within "
             "0.8-1.25, the most accurate; bake it with --profile NAME; cdrf-bake fit --material NAME shows every "
             "model);",
             "quality: good <= 0.05, fair <= 0.1, poor > 0.1.",
             "Coefficients: Jensen et al. 2001 table 1 (g = 0, reduced form); jade: " + materials.get("jade").source]
    emit(args, "\n".join([head, *rows, *notes]), {"materials": payload})
    return 0


def _quality(worst_rms: float) -> str:
    return "good" if worst_rms <= 0.05 else "fair" if worst_rms <= 0.1 else "poor"


def _models(args, material) -> int:
    from cdrf_bake.studies.model_costs import rows

    table = rows(material)
    if not table:
        from cdrf_bake.core.errors import InputError

        raise InputError(f"material {material.name} has no fitted models (run scripts/fit_presets.py)")
    lines = [f"{material.name}: every model its fit has (cdrf-bake fit --material {material.name} --simulate); "
             "* = the best, bake it with --profile " + material.name,
             f"  {'model':<26} {'shader tier':<30} {'fetches':>7} {'ALU':>5} {'texels':>7} "
             f"{'RMS R/G/B':>18} {'lit RMS R/G/B':>18}  dark held"]
    for r in table:
        sh = r["shader"]
        dark = "-" if r["dark_held"] is None else f"{r['dark_held'][0]:.2f}..{r['dark_held'][1]:.2f}"
        lines.append(f"{'*' if r['best'] else ' '} {r['model']:<26} {r['tier']:<30} "
                     f"{sh['fetches'] if sh else '-':>7} {sh['alu_scalar'] if sh else '-':>5} {r['table_texels']:>7} "
                     f"{'/'.join(f'{v:.3f}' for v in r['rms']):>18} {'/'.join(f'{v:.3f}' for v in r['rms_lit']):>18}  "
                     f"{dark}")
    lines.append("fetches and scalar ALU: the direct light from one curvature texel, SPIR-V after spirv-opt -O "
                 "(cdrf_bake.render.shader_cost; the transmission's includes its thickness fetch); texels: the "
                 "default 512x128 table (the generic one is shared by every material); RMS in units of the flat "
                 "reflectance; dark held: model/data of the dark side's light over the radii where it holds 1 % "
                 "of the peak")
    emit(args, "\n".join(lines), {"material": material.name, "models": table})
    return 0

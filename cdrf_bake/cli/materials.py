"""``cdrf-bake materials``: the material presets with their fitted sigma0 and fit error."""

from __future__ import annotations

from cdrf_bake.cli.common import emit


def add_parser(sub) -> None:
    a = sub.add_parser("materials", help="list the material presets with their fitted sigma0 and fit error")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.set_defaults(func=run)


def run(args) -> int:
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
    emit(args, "\n".join([head, *rows, *notes]), {"materials": payload})
    return 0


def _quality(worst_rms: float) -> str:
    return "good" if worst_rms <= 0.05 else "fair" if worst_rms <= 0.1 else "poor"

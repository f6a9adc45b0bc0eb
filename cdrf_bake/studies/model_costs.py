"""What each term of a material model costs the shader and buys on the simulated spheres, per preset.

Costs (cdrf_bake.render.shader_cost, SPIR-V after spirv-opt -O): the direct light of a bake from one texel of
the curvature PNG -- the one Gaussian's generic table (``cdrf_shade_png``), a material model's table
(``cdrf_shade_profile_png``), the table and the transmission with its thickness fetch -- and the table's
texels (the generic table is shared by every material; a material table is the material's own, RGB).
Buys: the fit's figures stored in presets.json by scripts/fit_presets.py (RMS and lit-side RMS per channel
in units of the flat reflectance, the dark side's model / data at the radii where it holds 1 % of the peak).
"""

from __future__ import annotations

from cdrf_bake.model.lut import LutOptions
from cdrf_bake.physics.fit_profile import TIERS

#: the shader path of each tier (shader_cost.CALLS)
TIER_CALLS = ("cdrf_shade_png", "cdrf_shade_profile_png", "profile+transmission")
TIER_NAMES = ("generic table (shared)", "material table", "material table + transmission")


def costs() -> dict[str, dict] | None:
    """Per tier call: fetches, scalar ALU, exp/pow; None when the SPIR-V tools are absent."""
    from cdrf_bake.core.errors import DependencyError
    from cdrf_bake.render import shader_cost

    try:
        table = shader_cost.cost_table(TIER_CALLS)
    except DependencyError:
        return None
    return {k: {"fetches": c.ops.get("ImageSampleExplicitLod", 0), "alu_scalar": c.alu_scalar,
                "exp": c.ops.get("exp", 0), "pow": c.ops.get("pow", 0)} for k, c in table.items()}


def rows(material) -> list[dict]:
    """One row per model the preset's fit has: tier, its cost, its figures."""
    f = material.fitted or {}
    rms, lit, dark = f.get("models_rms", {}), f.get("models_rms_lit", {}), f.get("models_dark", {})
    counts = f.get("dark_counts") or [[False] * len(f.get("radii_m", ()))] * 3
    shader = costs()
    d = LutOptions()
    out = []
    for tier, kinds in enumerate(TIERS):
        for kind in kinds:
            if kind not in rms:
                continue
            held = [v for c in range(3) for v, n in zip(dark[kind][c], counts[c]) if n and v is not None]
            out.append({
                "model": kind, "tier": TIER_NAMES[tier], "best": kind == f.get("best"),
                "table_texels": d.width * d.height * (1 if tier == 0 else 3),
                "shader": shader[TIER_CALLS[tier]] if shader else None,
                "rms": rms[kind], "rms_lit": lit[kind],
                "dark_held": [min(held), max(held)] if held else None,
            })
    return out

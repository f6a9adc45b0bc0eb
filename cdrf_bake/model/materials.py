"""Material presets: measured scattering coefficients and the sigma0 fitted to them.

Coefficients are Jensen, Marschner, Levoy and Hanrahan 2001, "A Practical Model for Subsurface
Light Transport", table 1: reduced scattering sigma_s' and absorption sigma_a per RGB channel in
1/mm, relative index of refraction 1.3.  ``jade`` is not a measurement (no published
coefficients exist): its index is nephrite's, its coefficients are assumed; see its ``source``.

sigma0 (the CDRF blur length, metres) of each preset is **fitted**: ``cdrf-bake fit --material
NAME --simulate`` (simulated spheres, flat normalization, radii scaled to the material; see
fit.py) wrote ``presets.json`` beside this module, through ``scripts/fit_presets.py``.  The RMS
of that fit, in units of the flat reflectance, says how well one Gaussian describes the
material: absorption-dominated channels (ketchup, chicken, skin1 blue) fit poorly and
``cdrf-bake materials`` says so.  ``--sigma0`` overrides the preset.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from cdrf_bake.core.errors import InputError

PRESETS_FILE = Path(__file__).with_name("presets.json")


@dataclass(frozen=True)
class Material:
    """name; sigma_s_prime, sigma_a: (3,) 1/mm; eta; g (0: the reduced form); source."""

    name: str
    sigma_s_prime: tuple[float, float, float]
    sigma_a: tuple[float, float, float]
    eta: float = 1.3
    source: str = "Jensen et al. 2001, table 1"
    g: float = 0.0

    @property
    def sigma_s_prime_m(self) -> tuple[float, float, float]:
        """sigma_s' per channel, 1/m."""
        return tuple(1e3 * s for s in self.sigma_s_prime)

    @property
    def sigma_a_m(self) -> tuple[float, float, float]:
        """sigma_a per channel, 1/m."""
        return tuple(1e3 * a for a in self.sigma_a)

    @property
    def fitted(self) -> dict | None:
        """The stored fit of this preset (sigma0_m, rms, ... from ``cdrf-bake fit``), or None."""
        return _presets().get(self.name)

    @property
    def sigma0_m(self) -> tuple[float, float, float]:
        """Fitted sigma0 per channel, metres."""
        f = self.fitted
        if f is None:
            raise InputError(f"material {self.name} has no fitted sigma0 (run scripts/fit_presets.py)")
        return tuple(float(s) for s in f["sigma0_m"])

    @property
    def flat_reflectance(self) -> tuple[float, float, float] | None:
        """Linear RGB reflectance of a flat slab of the material (the fit's normalization), or None
        when the preset is not fitted."""
        f = self.fitted
        if f is None or "flat_reflectance" not in f:
            return None
        return tuple(float(r) for r in f["flat_reflectance"])

    @property
    def best_model(self) -> str | None:
        """The model the preset's fit recommends (cdrf_bake.physics.fit_profile.choose), or None."""
        f = self.fitted
        return f.get("best") if f else None

    def profile(self, kind: str | None = None):
        """The preset's fitted material model ``kind`` (default: its best) as a cdrf.Profile."""
        from cdrf_bake.model.cdrf import Profile

        profiles = (self.fitted or {}).get("profiles") or {}
        kind = kind or self.best_model
        if kind not in profiles:
            known = ", ".join(profiles) or "none: run scripts/fit_presets.py"
            raise InputError(f"material {self.name} has no fitted model {kind!r} (fitted: {known})")
        return Profile.from_dict(profiles[kind], f"material {self.name} model {kind}")

    @property
    def sigma0_source(self) -> str:
        f = self.fitted
        return (f"fitted: cdrf-bake fit --material {self.name} --simulate ({f['photons']} photons per sphere, "
                f"normalize {f['normalize']})") if f else "not fitted"


@lru_cache(maxsize=1)
def _presets() -> dict:
    try:
        return json.loads(PRESETS_FILE.read_text())["materials"]
    except (OSError, ValueError, KeyError):
        return {}


_TABLE = [
    Material("apple", (2.29, 2.39, 1.97), (0.0030, 0.0034, 0.046)),
    Material("chicken1", (0.15, 0.21, 0.38), (0.015, 0.077, 0.19)),
    Material("chicken2", (0.19, 0.25, 0.32), (0.018, 0.088, 0.20)),
    Material("cream", (7.38, 5.47, 3.15), (0.0002, 0.0028, 0.0163)),
    Material("ketchup", (0.18, 0.07, 0.03), (0.061, 0.97, 1.45)),
    Material("marble", (2.19, 2.62, 3.00), (0.0021, 0.0041, 0.0071)),
    Material("potato", (0.68, 0.70, 0.55), (0.0024, 0.0090, 0.12)),
    Material("skimmilk", (0.70, 1.22, 1.90), (0.0014, 0.0025, 0.0142)),
    Material("skin1", (0.74, 0.88, 1.01), (0.032, 0.17, 0.48)),
    Material("skin2", (1.09, 1.59, 1.79), (0.013, 0.070, 0.145)),
    Material("wholemilk", (2.55, 3.21, 3.77), (0.0011, 0.0024, 0.014)),
    # No published sigma_s' / sigma_a for jade exist (searched: measurement and rendering
    # papers); eta 1.61 is nephrite's measured index (1.606-1.632, gemmological tables).  The
    # coefficients are chosen to give a green flat colour and marble-like translucency.
    Material("jade", (1.6, 2.0, 1.6), (0.012, 0.002, 0.008), eta=1.61,
             source="assumed: eta of nephrite (1.61, gemmological tables); sigma_s', sigma_a chosen "
                    "for a green, marble-like translucency -- not a measurement"),
]
MATERIALS = {m.name: m for m in _TABLE}
DEFAULT_MATERIAL = "marble"  # the seed paper's main example


FALLBACK_COLOR = (0.8, 0.8, 0.8)  # linear grey of a material with no preset (--sigma0 alone)


def fallback_color(name: str) -> tuple[float, float, float]:
    """Linear RGB a viewer without CDRF shows for material ``name``: the preset's flat-slab
    reflectance, FALLBACK_COLOR for a name that is no fitted preset ("custom")."""
    m = MATERIALS.get(name)
    color = m.flat_reflectance if m is not None else None
    return color if color is not None else FALLBACK_COLOR


def get(name: str) -> Material:
    """The preset called ``name``; InputError listing the known names otherwise."""
    try:
        return MATERIALS[name]
    except KeyError:
        raise InputError(f"unknown material {name!r} (known: {', '.join(MATERIALS)})") from None

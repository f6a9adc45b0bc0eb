"""Material presets: measured scattering coefficients and the sigma0 the bake uses.

Coefficients are Jensen, Marschner, Levoy and Hanrahan 2001, "A Practical Model
for Subsurface Light Transport", table 1: reduced scattering sigma_s' and
absorption sigma_a per RGB channel in 1/mm, relative index of refraction 1.3.

sigma0 (the CDRF blur length, metres) is **provisional** here: the diffusion
length 1 / sigma_tr of the dipole model, sigma_tr = sqrt(3 sigma_a (sigma_a +
sigma_s')), per channel.  It has the right trend (long for milk and marble,
short for the blue channel of skin) but is not fitted, and it is too long:
the research prototype's least-RMS fit against Monte Carlo spheres gave marble
2.2 / 1.8 / 1.5 mm, 2.6-3.9x shorter (docs/design/fit-research.md).  The fit
command (issue 5) replaces these values.  ``--sigma0`` overrides them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import InputError


@dataclass(frozen=True)
class Material:
    """name; sigma_s_prime, sigma_a: (3,) 1/mm; eta; source of the numbers."""

    name: str
    sigma_s_prime: tuple[float, float, float]
    sigma_a: tuple[float, float, float]
    eta: float = 1.3
    source: str = "Jensen et al. 2001, table 1"

    @property
    def sigma0_m(self) -> tuple[float, float, float]:
        """Provisional sigma0 per channel, metres: the diffusion length 1 / sigma_tr."""
        out = []
        for s, a in zip(self.sigma_s_prime, self.sigma_a):
            sigma_tr = math.sqrt(3.0 * a * (a + s))  # 1/mm
            out.append(1e-3 / sigma_tr)
        return tuple(out)

    @property
    def sigma0_source(self) -> str:
        return "provisional: dipole diffusion length 1/sigma_tr (not fitted)"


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
]
MATERIALS = {m.name: m for m in _TABLE}
DEFAULT_MATERIAL = "marble"  # the seed paper's main example


def get(name: str) -> Material:
    """The preset called ``name``; InputError listing the known names otherwise."""
    try:
        return MATERIALS[name]
    except KeyError:
        raise InputError(f"unknown material {name!r} (known: {', '.join(MATERIALS)})") from None

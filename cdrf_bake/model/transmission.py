"""Light through the body: the transmission term a thickness map drives.

The CDRF blurs the lit side's cosine over the surface; light that crosses the object and leaves on the
side facing away from the light is what a thin part (an ear, a nostril, a finger, a small sphere) shows on
its dark side, and no local blur of the cosine carries it (a Gaussian falls as exp(-theta^2) past the
terminator, the simulated spheres' dark side falls exponentially).  Per channel::

    T_c(d, n.l) = tau_c * exp(-d / ell_c) * max(-n.l, 0) ** p_c

d is the local thickness (cdrf_bake.geometry.thickness: the distance to the opposite surface along -n, 2r on
a sphere of radius r), n.l the cosine of the angle to the light (the light arrives through the opposite
surface, whose normal is about -n, so its irradiance follows -n.l).  tau (a fraction of the flat albedo,
like f), ell (metres) and p are fitted with the material table to the dark side of simulated spheres
(cdrf_bake.physics.fit_profile); the shaded radiance is ``albedo * E * (f_table + T)``.

The power is kept in [P_MIN, P_MAX] so the shader's pow never sees 0 ** 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cdrf_bake.core.errors import InputError

P_MIN, P_MAX = 0.25, 8.0


@dataclass(frozen=True)
class Transmission:
    """tau: (3,) amplitude in units of the flat albedo; ell_m: (3,) decay length, metres; power: (3,)."""

    tau: tuple[float, float, float]
    ell_m: tuple[float, float, float]
    power: tuple[float, float, float]

    def __post_init__(self) -> None:
        t, e, p = (np.asarray(v, dtype=float) for v in (self.tau, self.ell_m, self.power))
        if not (t.shape == e.shape == p.shape == (3,)) or not np.all(np.isfinite(np.r_[t, e, p])) \
                or np.any(t < 0) or np.any(e <= 0) or np.any(p < P_MIN) or np.any(p > P_MAX):
            raise InputError(f"transmission: need 3 amplitudes >= 0, 3 lengths > 0 and 3 powers in "
                             f"[{P_MIN:g}, {P_MAX:g}] (got {self.tau}, {self.ell_m}, {self.power})")

    def evaluate(self, thickness_m, n_dot_l) -> np.ndarray:
        """(..., 3) T at thickness (metres, >= 0) and n.l, broadcasting."""
        d = np.maximum(np.asarray(thickness_m, dtype=float), 0.0)[..., None]
        back = np.maximum(-np.asarray(n_dot_l, dtype=float), 0.0)[..., None]
        tau, ell, p = (np.asarray(v, dtype=float) for v in (self.tau, self.ell_m, self.power))
        return tau * np.exp(-d / ell) * back**p

    def to_dict(self) -> dict:
        return {"tau": list(self.tau), "ell_m": list(self.ell_m), "power": list(self.power),
                "formula": "tau * exp(-thickness / ell_m) * max(-n_dot_l, 0) ** power, per channel, "
                           "in units of the flat albedo"}

    @classmethod
    def from_dict(cls, d: dict, where: str = "transmission") -> "Transmission":
        try:
            return cls(*(tuple(float(x) for x in d[k]) for k in ("tau", "ell_m", "power")))
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"{where}: not a transmission term (need tau, ell_m, power; {e})") from None

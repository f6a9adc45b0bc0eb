"""The fit's figure, like the seed's Figure 2: reference data against the fitted curves.

One column per radius; the top row linear, the bottom row logarithmic (where the dark side's
exponential tail, and the single Gaussian's failure to follow it, is visible).  Values are in
units of the flat-surface reflectance, theta in degrees.  matplotlib (Agg) is imported here only;
the PNG carries no time stamp or version, so the same fit gives the same bytes.
"""

from __future__ import annotations

import numpy as np

from ..errors import DependencyError
from ..files import atomic_path

_COLOURS = ("#c0392b", "#27ae60", "#2c6fbb")


def plot_fit(result, path, title: str = "") -> None:
    """Write ``result`` (a fit.FitResult) as a PNG to ``path`` (atomically)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise DependencyError("the fit plot needs matplotlib: pip install matplotlib") from None
    from ..fit import _model_fn, _samples

    ref = result.reference
    nr = len(ref.radii_m)
    fig, axes = plt.subplots(2, nr, figsize=(3.0 * nr, 5.6), squeeze=False, sharex=True)
    dense = np.linspace(0.0, np.pi, 361)
    for i, r in enumerate(ref.radii_m):
        deg = np.degrees(ref.theta[i])
        for row, log in enumerate((False, True)):
            ax = axes[row, i]
            for c in range(3):
                rd = ref.flat[c]
                data = ref.values[i][:, c] / rd
                ax.plot(deg, np.maximum(data, 1e-6) if log else data, ".", ms=2.5, color=_COLOURS[c])
                for kind, style in (("cdrf", "-"), ("two_gaussian", "--")):
                    m = result.fits[c].get(kind)
                    if m is None:
                        continue
                    scale = m.scale[i]
                    y = scale * _model_fn(kind, result.domain)(dense, r, m.params)
                    ax.plot(np.degrees(dense), np.maximum(y, 1e-6) if log else y, style, lw=1.0, color=_COLOURS[c])
            ax.plot(np.degrees(dense), np.maximum(np.cos(dense), 1e-6 if log else 0.0), ":", lw=0.8, color="0.3")
            if log:
                ax.set_yscale("log")
                ax.set_ylim(1e-4, 2.0)
                ax.set_xlabel("theta (deg)")
            else:
                ax.set_ylim(-0.02, max(1.1, float(np.max([v.max() / f for v, f in zip(ref.values[i].T, ref.flat)]))))
                ax.set_title(f"r = {r * 1e3:.3g} mm", fontsize=9)
            ax.set_xlim(0, 180)
            ax.set_xticks([0, 45, 90, 135, 180])
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.25, lw=0.5)
    axes[0, 0].set_ylabel("exitance / flat reflectance", fontsize=8)
    axes[1, 0].set_ylabel("(log)", fontsize=8)
    s0 = ", ".join(f"{s * 1e3:.3g}" for s in result.sigma0_m)
    fig.suptitle(f"{title + ': ' if title else ''}sigma0 R,G,B = {s0} mm ({result.normalize} normalization); "
                 "dots data, solid CDRF, dashed two-Gaussian, dotted Lambert", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata={"Software": None})
    plt.close(fig)

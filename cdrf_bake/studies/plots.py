"""Figures: the fit's (like the seed's Figure 2) and the trade-off report's Pareto plot.

The fit's: reference data against the fitted curves.

One column per radius; the top row linear, the bottom row logarithmic (where the dark side's
exponential tail, and the single Gaussian's failure to follow it, is visible).  Values are in
units of the flat-surface reflectance, theta in degrees.  matplotlib (Agg) is imported here only;
the PNG carries no time stamp or version, so the same fit gives the same bytes.
"""

from __future__ import annotations

import math

import numpy as np

from cdrf_bake.core.errors import DependencyError
from cdrf_bake.core.files import atomic_path

_COLOURS = ("#c0392b", "#27ae60", "#2c6fbb")


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise DependencyError("the plots need matplotlib: pip install matplotlib") from None
    return plt


def _save(fig, path) -> None:
    import matplotlib.pyplot as plt

    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata={"Software": None})
    plt.close(fig)


def plot_fit(result, path, title: str = "") -> None:
    """Write ``result`` (a fit.FitResult) as a PNG to ``path`` (atomically): one column per radius; the data
    against the one Gaussian and the two-Gaussian shape (linear, then log), then, when the fit has profile
    models (cdrf_bake.physics.fit_profile), one log row per profile model."""
    plt = _pyplot()
    ref = result.reference
    nr = len(ref.radii_m)
    extra = [k for k in result.profiles if k not in ("cdrf", "two_gaussian")]
    rows = [("cdrf", "two_gaussian", False), ("cdrf", "two_gaussian", True)] + [(k, None, True) for k in extra]
    fig, axes = plt.subplots(len(rows), nr, figsize=(3.0 * nr, 2.8 * len(rows)), squeeze=False, sharex=True)
    dense = np.linspace(0.0, np.pi, 361)
    for i, r in enumerate(ref.radii_m):
        curves = {k: _curves(result, k, dense, i) for k in ("cdrf", "two_gaussian", *extra)}
        for row, (solid, dashed, log) in enumerate(rows):
            ax = axes[row, i]
            for c in range(3):
                data = ref.values[i][:, c] / ref.flat[c]
                ax.plot(np.degrees(ref.theta[i]), np.maximum(data, 1e-6) if log else data, ".", ms=2.5,
                        color=_COLOURS[c])
                for kind, style in ((solid, "-"), (dashed, "--")):
                    y = curves.get(kind)
                    if y is not None:
                        ax.plot(np.degrees(dense), np.maximum(y[:, c], 1e-6) if log else y[:, c], style, lw=1.0,
                                color=_COLOURS[c])
            ax.plot(np.degrees(dense), np.maximum(np.cos(dense), 1e-6 if log else 0.0), ":", lw=0.8, color="0.3")
            if log:
                ax.set_yscale("log")
                ax.set_ylim(1e-4, 2.0)
            else:
                ax.set_ylim(-0.02, max(1.1, float(np.max([v.max() / f for v, f in zip(ref.values[i].T, ref.flat)]))))
            if row == 0:
                ax.set_title(f"r = {r * 1e3:.3g} mm", fontsize=9)
            if i == 0:
                ax.set_ylabel(solid if dashed is None else "M / Rd" + (" (log)" if log else ""), fontsize=8)
            ax.set_xlim(0, 180)
            ax.set_xticks([0, 45, 90, 135, 180])
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.25, lw=0.5)
    for ax in axes[-1]:
        ax.set_xlabel("theta (deg)")
    s0 = ", ".join(f"{s * 1e3:.3g}" for s in result.sigma0_m)
    best = f"; best model {result.best}" if result.best else ""
    fig.suptitle(f"{title + ': ' if title else ''}sigma0 R,G,B = {s0} mm ({result.normalize} normalization{best}); "
                 "dots data, solid CDRF (rows 1-2) or the row's model, dashed two-Gaussian, dotted Lambert", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.05 * 2 / len(rows)))
    _save(fig, path)


def _curves(result, kind: str, theta: np.ndarray, i: int) -> np.ndarray | None:
    """(N, 3) model ``kind`` at radius i in units of Rd, or None when the fit lacks it."""
    r = result.reference.radii_m[i]
    if kind in result.profiles:
        from cdrf_bake.physics.fit_profile import on_sphere

        return on_sphere(result.profiles[kind], theta, r, result.domain)
    if kind not in result.fits[0]:
        return None
    from cdrf_bake.physics.fit import _model_fn

    fn = _model_fn(kind, result.domain)
    return np.stack([m.scale[i] * fn(theta, r, m.params) for m in (f[kind] for f in result.fits)], axis=1)


_MARKERS = "osD^v<>phX*P"
PARETO_PANELS = (("surface_cdrf_p99", "CDRF error p99 (surface, curvature + LUT)"),
                 ("render_total_rms", "render error RMS (all parts, vs reference)"))


def plot_pareto(rows: list[dict], path, title: str = "") -> None:
    """Wall seconds against error per setting (log-log), one marker per knob, the Pareto front drawn.

    rows: cdrf_bake.studies.tradeoff rows.  Two panels: the CDRF error the bake's texture/LUT knobs move
    (surface p99), and the render error of everything including the mesh.  Zero errors (the
    reference) are drawn at the panel's floor.
    """

    plt = _pyplot()
    knobs = list(dict.fromkeys(r["knob"] for r in rows))
    fig, axes = plt.subplots(1, len(PARETO_PANELS), figsize=(11, 4.6))
    for ax, (metric, label) in zip(axes, PARETO_PANELS):
        vals = [r[metric] for r in rows if r[metric] is not None and np.isfinite(r[metric]) and r[metric] > 0]
        floor = min(vals) / 3 if vals else 1e-6
        pos = {r["setting"]: (r["wall_s"], max(r[metric], floor)) for r in rows
               if r[metric] is not None and np.isfinite(r[metric])}
        for k, knob in enumerate(knobs):
            pts = [(pos[r["setting"]], r["setting"]) for r in rows if r["knob"] == knob and r["setting"] in pos]
            if pts:
                ax.plot([p[0][0] for p in pts], [p[0][1] for p in pts], _MARKERS[k % len(_MARKERS)], ms=6,
                        label=knob, alpha=0.85)
            for (x, y), name in pts:
                ax.annotate(name, (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
        front = [pos[n] for n in pareto_front(rows, metric) if n in pos]
        if front:
            ax.step([p[0] for p in front], [p[1] for p in front], where="post", color="0.3", lw=1, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall seconds (sum of stages)")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.25, lw=0.5, which="both")
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{title + ': ' if title else ''}time against error; dashed: Pareto front", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    _save(fig, path)


def pareto_front(rows: list[dict], metric: str) -> list[str]:
    """Settings no other setting beats on both wall time and ``metric`` (ascending time)."""
    pts = sorted(((r["wall_s"], r[metric], r["setting"]) for r in rows
                  if r[metric] is not None and not math.isnan(r[metric])))
    front, best = [], math.inf
    for t, e, name in pts:
        if e < best:
            front.append(name)
            best = e
    return front

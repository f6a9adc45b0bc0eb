"""Ambient light of a material model: the CDRF ambient of each of its Gaussians, weighted, times its albedo factor.

A material model's response to one light is ``f(theta, kappa) = a(|kappa|) sum_k w_k f_cdrf(theta, sigma_k
|kappa|)`` per channel (cdrf_bake.model.cdrf.Profile: d'Eon's six Gaussians, the fit's one or two Gaussians
with their albedo factor).  Light from an environment is the integral of that kernel against the radiance,
which is linear in the kernel, so the model's ambient is exactly

    E_model(n, kappa) = a(|kappa|) * sum_k w_k E_cdrf(n, sigma_k |kappa|)

for any way of computing E_cdrf: the SH bands A_l(sigma) (cdrf_bake.model.ambient, the snippet's
cdrf_ambient_sh*), the prefiltered environment chain (cdrf_ambient_env), or brute force over the map's pixels
(cdrf_bake.model.ambient_reference).  The snippet of a material-model bake carries the model as constants
and ``cdrf_ambient_sh_profile`` / ``cdrf_ambient_env_profile`` (shaders/cdrf_ambient_profile.in): K calls of
the one-Gaussian function.

Burley's normalized diffusion is a continuum of widths; its ambient takes the six-Gaussian form of its marginal
(cdrf_bake.model.burley.GAUSSIANS_PER_D: f within 2.4e-4 for |kappa| d <= 3), while its table stays exact.  A
model with neither form: :func:`mixture` returns None and its ambient is shaded with its ``sigma0_m`` widths, the
one-Gaussian ambient of the same width (what every bake did before this module).
"""

from __future__ import annotations

import numpy as np

from cdrf_bake.model.analytic import literal


def mixture(model):
    """(sigmas (K, 3) metres, weights (K, 3), albedo_kappa (n,) 1/m, albedo (n, 3)) of a Gaussian-sum model:
    slot k holds each channel's k-th Gaussian of non-zero weight (K the most any channel has; a channel with
    fewer gets width 0 and weight 0 in the rest), so a fit's two Gaussians per channel take two slots however
    many widths the channels have between them; the albedo factor 1 (one knot at 0) without one.  None for a
    model that is not a sum of Gaussians."""
    if hasattr(model, "gaussians"):  # Burley: its marginal's six-Gaussian form (model.burley.GAUSSIANS_PER_D)
        sig, w = model.gaussians()
        return sig, w, np.zeros(1), np.ones((1, 3))
    if not hasattr(model, "sigmas_m") or not hasattr(model, "weights"):
        return None
    w_all = np.asarray(model.weights, dtype=float)          # (3, K_all)
    s_all = np.asarray(model.sigmas_m, dtype=float)
    per = [np.flatnonzero(w_all[c]) for c in range(3)]
    k = max(1, max(len(i) for i in per))
    sig, w = np.zeros((k, 3)), np.zeros((k, 3))
    for c, idx in enumerate(per):
        sig[:len(idx), c], w[:len(idx), c] = s_all[idx], w_all[c, idx]
    if model.albedo_kappa:
        k, a = np.asarray(model.albedo_kappa, dtype=float), np.asarray(model.albedo, dtype=float).T
    else:
        k, a = np.zeros(1), np.ones((1, 3))
    return sig, w, k, a


def ambient(model, kappa, one_gaussian) -> np.ndarray:
    """(..., 3) the model's ambient from ``one_gaussian(sigma (..., 3) radians) -> (..., 3)``, the one-Gaussian
    ambient at the same points (e.g. ``lambda s: ambient.shade_sh(sh, normals, s)``); kappa (..., 3) 1/m, per
    channel.  Falls back to the model's sigma0_m widths for a model that is not a sum of Gaussians."""
    kappa = np.abs(np.asarray(kappa, dtype=float))
    mix = mixture(model)
    if mix is None:
        return one_gaussian(np.asarray(model.sigma0_m, dtype=float) * kappa)
    sig, w, _, _ = mix
    out = 0.0
    for k in range(len(sig)):
        out = out + w[k] * one_gaussian(sig[k] * kappa)
    a = np.stack([np.interp(kappa[..., c], mix[2], mix[3][:, c]) for c in range(3)], axis=-1)
    return out * a


def const_block(model, lang: str) -> str | None:
    """The snippet's CDRF_PROFILE_* / CDRF_ALBEDO_* constants of the model in ``lang``, or None (not a sum of
    Gaussians: the snippet then has no profile ambient)."""
    mix = mixture(model)
    if mix is None:
        return None
    sig, w, k, a = mix
    vec = "vec3" if lang == "glsl" else "float3"
    const = "const" if lang == "glsl" else "static const"

    def array(name: str, typ: str, items: list[str]) -> str:
        body = f"{typ}[{len(items)}]({', '.join(items)})" if lang == "glsl" else "{" + ", ".join(items) + "}"
        return f"{const} {typ} {name}[{len(items)}] = {body};"

    def v3(row) -> str:
        return f"{vec}({', '.join(literal(float(x)) for x in row)})"
    return "\n".join([
        f"{const} int CDRF_PROFILE_K = {len(sig)};",
        array("CDRF_PROFILE_SIGMAS_M", vec, [v3(r) for r in sig]),
        array("CDRF_PROFILE_WEIGHTS", vec, [v3(r) for r in w]),
        f"{const} int CDRF_ALBEDO_N = {len(k)};",
        array("CDRF_ALBEDO_KAPPA", "float", [literal(float(x)) for x in k]),
        array("CDRF_ALBEDO", vec, [v3(r) for r in a]),
    ])

"""How close each way of shading ambient light comes to the CDRF integrated over the environment.

The reference is brute force (cdrf_bake.model.ambient_reference): the CDRF's kernel at each point's
own sigma (``sigma0 * |curvature|`` per channel) summed over every pixel of the environment map.
Against it, at the same normals:

``lambert``       what pre-integrated skin shading does for ambient light: the L2 SH irradiance at
                  the normal, no blur (sigma = 0), the engines' usual diffuse probe;
``lambert_exact`` the exact irradiance (brute force at sigma = 0): the best any Lambert ambient can do;
``faceworks``     NVIDIA FaceWorks' three-normal heuristic (GFSDK_FaceWorks_CalculateNormalsForAmbientLight
                  and ..._EvaluateSSSAmbientLight): red from the L2 irradiance at the blurred normal,
                  green at normalize(lerp(shading, blurred, 0.3)), blue at the shading normal.  On a
                  smooth surface without a normal map the three normals coincide and it is ``lambert``;
``cdrf_shN``      the CDRF under SH light with bands 0..N (N = 1, 2, 3): sum A_l(sigma) L_lm Y_lm(n) as
                  the snippet's cdrf_ambient_sh1 / _sh / _sh3 compute it (cdrf_bake.model.ambient_fit, in
                  float64: the fitted A_l, within 2.1e-5 of a uniform sky of the exact ones);
``cdrf_env``      the CDRF-prefiltered environment chain (cdrf_bake.model.ambient_env: 31 blurred levels
                  of the same map, 64 x 128 each) looked up as the snippet's cdrf_ambient_env does.

Errors are per channel, relative to that channel's mean reference value over the points (so 0.01 is
1 % of the average ambient): RMS and max over the points; a table row keeps the worst channel.
Points on a sphere are a Fibonacci lattice (uniform in solid angle).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from cdrf_bake.model import ambient, ambient_fit, ambient_reference, sh

METHODS = ("lambert", "lambert_exact", "faceworks", "cdrf_sh1", "cdrf_sh2", "cdrf_sh3", "cdrf_env")
RADII_M = (0.001, 0.002, 0.004, 0.008, 0.016)
SPHERE_POINTS = 1024


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors, uniform in solid angle."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (3 - np.sqrt(5)) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def faceworks(coeffs, shade_normals, blurred_normals) -> np.ndarray:
    """FaceWorks' SSS ambient from an L2 irradiance probe: (N, 3) RGB (see the module docstring)."""
    lam = ambient.clamped_cosine(2)
    mid = shade_normals + 0.3 * (blurred_normals - shade_normals)
    mid = mid / np.linalg.norm(mid, axis=1, keepdims=True)
    at = [sh.evaluate(coeffs, n, lam)[:, c] for c, n in enumerate((blurred_normals, mid, shade_normals))]
    return np.stack(at, axis=1)


def shade(method: str, env, coeffs3, normals, sigma, domain: str = "line", blurred=None) -> np.ndarray:
    """``method``'s ambient at ``normals`` (N, 3) with per-channel ``sigma`` (N, C): (N, C).

    coeffs3: the environment's radiance coefficients to band 3 (sh.project_equirect(env, 3)).
    """
    if method == "lambert":
        return sh.evaluate(coeffs3[: sh.count(2)], normals, ambient.clamped_cosine(2))
    if method == "lambert_exact":
        return ambient_reference.convolve(env, normals, 0.0, domain)
    if method == "faceworks":
        return faceworks(coeffs3[: sh.count(2)], normals, normals if blurred is None else blurred)
    if method.startswith("cdrf_sh"):
        bands = int(method[len("cdrf_sh"):])
        return ambient_fit.ambient_sh(coeffs3[: sh.count(bands)], normals, sigma, domain)
    if method == "cdrf_env":
        from cdrf_bake.model import ambient_env

        return ambient_env.sample(_chain(env, domain), normals, sigma)
    raise ValueError(f"unknown ambient method {method!r}")


_CHAINS: dict = {}


def _chain(env, domain: str):
    """The environment chain of ``env`` (the last one built is kept: a table's rows share it)."""
    from cdrf_bake.model import ambient_env

    key = (np.asarray(env).tobytes(), np.asarray(env).shape, domain)
    if key not in _CHAINS:
        _CHAINS.clear()
        _CHAINS[key] = ambient_env.build_chain(env, ambient_env.EnvChainOptions(domain=domain))
    return _CHAINS[key]


def errors(got, want) -> dict:
    """RMS and max of |got - want| per channel over the mean of ``want``; the worst channel of each."""
    scale = np.maximum(np.abs(want).mean(axis=0), 1e-300)
    d = np.abs(got - want) / scale
    return {"rms": float(np.sqrt((d ** 2).mean(axis=0)).max()), "max": float(d.max())}


def sphere_table(env, sigma0_m, radii_m=RADII_M, domain: str = "line", points: int = SPHERE_POINTS,
                 methods=METHODS) -> list[dict]:
    """One row per sphere radius: sigma per channel and each method's error (:func:`errors`).

    env: (H, W, 3) lat-long radiance (use a map of 64 x 128 or so: the reference's cost is linear in
    its pixels); sigma0_m: (3,) metres.
    """
    img = np.asarray(env, dtype=np.float64)
    normals = fibonacci_sphere(points)
    coeffs3 = sh.project_equirect(img, 3)
    rows = []
    for r in radii_m:
        sigma = np.asarray(sigma0_m, dtype=np.float64) / r
        want = ambient_reference.convolve(img, normals, sigma, domain)
        row = {"radius_m": r, "sigma": [round(float(s), 4) for s in sigma]}
        for m in methods:
            got = shade(m, img, coeffs3, normals, np.broadcast_to(sigma, (points, 3)), domain)
            row[m] = errors(got, want)
        rows.append(row)
    return rows


def table_markdown(rows, methods=METHODS, what: str = "rms") -> str:
    """The rows as a Markdown table of ``what`` ("rms" or "max") in per cent."""
    head = "| radius | sigma (R, G, B) | " + " | ".join(methods) + " |"
    out = [head, "|" + "---|" * (len(methods) + 2)]
    for row in rows:
        cells = [f"{100 * row[m][what]:.2f} %" for m in methods]
        out.append(f"| {row['radius_m'] * 1e3:g} mm | {', '.join(f'{s:.2f}' for s in row['sigma'])} | "
                   + " | ".join(cells) + " |")
    return "\n".join(out)


def surface_table(env, true_normals, true_sigma, shade_normals=None, blurred_normals=None, domain: str = "line",
                  methods=METHODS, model=None, kappa=None) -> dict:
    """Each method's error (:func:`errors`) at points of a real surface: {method: {"rms", "max"}}.

    true_normals (N, 3) and true_sigma (N, 3): the source surface's normal and sigma0 * |curvature| per
    channel (the reference's); shade_normals / blurred_normals: what the asset shades with (default the
    true normals: the lighting model's own error, without the low poly's or the texture's).  model, kappa
    (N, 3) 1/m: a material model that is a sum of Gaussians (cdrf_bake.model.ambient_profile.mixture) is the
    truth instead, and the CDRF methods shade through it (each Gaussian's ambient, weighted, times the
    albedo factor: the snippet's cdrf_ambient_sh_profile / cdrf_ambient_env_profile).
    """
    from cdrf_bake.model import ambient_profile

    img = np.asarray(env, dtype=np.float64)
    coeffs3 = sh.project_equirect(img, 3)
    mixed = model is not None and ambient_profile.mixture(model) is not None

    def through(one):  # one(sigma (N, 3)) -> (N, 3): the one-Gaussian ambient; the model's where it is the truth
        return ambient_profile.ambient(model, kappa, one) if mixed else one(true_sigma)
    want = through(lambda s: ambient_reference.convolve_per_point(img, true_normals, s, domain))
    at = true_normals if shade_normals is None else shade_normals
    out = {}
    for m in methods:
        if m.startswith("cdrf"):
            got = through(lambda s: shade(m, img, coeffs3, at, s, domain, blurred=blurred_normals))
        else:
            got = shade(m, img, coeffs3, at, true_sigma, domain, blurred=blurred_normals)
        out[m] = errors(got, want)
    return out


def environment(spec: str = "courtyard", height: int = 64) -> np.ndarray:
    """The lat-long map ``spec`` (a built-in name or a .hdr/.exr file, cdrf_bake.io.envmap), reduced to
    ``height`` rows by solid-angle weighted blocks (the reference's cost is linear in its pixels):
    (height, 2 height, 3) float64."""
    from cdrf_bake.core.errors import InputError
    from cdrf_bake.io.envmap import load_env

    img = load_env(spec).image
    rows = img.shape[0]
    if height < 4 or rows % height:
        raise InputError(f"--env-height {height}: give a divisor of the map's {rows} rows, at least 4")
    return ambient_reference.downsample(img, rows // height)


_SHADER_OF = {"lambert": "lambert_sh", "faceworks": "lambert_sh", "cdrf_sh1": "cdrf_ambient_sh1",
              "cdrf_sh2": "cdrf_ambient_sh", "cdrf_sh3": "cdrf_ambient_sh3", "cdrf_env": "cdrf_ambient_env"}


@lru_cache(maxsize=None)
def instructions(method: str, domain: str = "line") -> int:
    """Scalar ALU instructions of ``method``'s shader function (cdrf_bake.render.shader_cost ``alu_scalar``:
    SPIR-V arithmetic after inlining and optimisation, a vec3 operation counted 3 times, the slots it
    takes on a scalar GPU); FaceWorks evaluates the L2 irradiance at its three normals."""
    from cdrf_bake.render.shader_cost import instruction_count

    own = instruction_count(_SHADER_OF[method], domain).alu_scalar
    return 3 * own if method == "faceworks" else own

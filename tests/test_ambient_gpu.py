"""The snippet's CDRF under SH light on a real GL driver (Mesa llvmpipe through EGL) against the exact model.

Every covered pixel of a sphere (front and back: every normal) under a known SH environment, with
sigma varying per channel and per pixel (0, tiny, about 1, 30, huge), is held to
cdrf_bake.model.ambient.shade_sh (exact in its bands, zonal held to mpmath by tests/test_ambient.py)
within the stated fit error plus a float32 allowance; cdrf_sh_bands over a grid of sigma is held to
ambient.zonal.  HLSL goes through glslangValidator + spirv-cross and is held to the same bounds.

Float32 allowance: the shader sums sum_l A_l b_l with b_l = sum_m L_lm Y_lm(n), about 40 rounded
operations on the longest (L3) chain, each off by at most half an ulp of its partial magnitude, and
A_l itself (a Horner rational, exp and a division with the GLSL's 2.5-3 ulp) a few ulps:
F32 * eps * sum_lm |A_l L_lm Y_lm(n)| with F32 = 32 covers it (llvmpipe: at most 8.8 eps measured,
on the L1 sphere where the fit's own error is smallest).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from cdrf_bake.model import ambient, ambient_fit, sh
from cdrf_bake.model.lut import LutOptions, bake_generic
from cdrf_bake.model.shaders import ShaderOptions, generate
from cdrf_bake.render import reference_sh

pytest.importorskip("moderngl")

SIZE = 72  # pixels per side: 3700 covered pixels per view
F32 = 32
EPS = float(np.finfo(np.float32).eps)
# the sigmas each pixel and channel draws from: 0, tiny, the fits' worst points, about 1, 30, beyond the cap
PALETTE = np.array([0.0, 1e-6, 1e-3, 0.0325, 0.292, 0.5, 0.9425, 1.0, 1.224, 1.7, 4.3, 6.8, 24.57, 30.0,
                    1e3, 1e5])

HAVE_HLSL_TOOLS = shutil.which("glslangValidator") is not None and shutil.which("spirv-cross") is not None
LANGS = ["glsl", pytest.param("hlsl", marks=pytest.mark.skipif(
    not HAVE_HLSL_TOOLS, reason="glslangValidator/spirv-cross not installed"))]
FUNCS = {"sh1": 4, "sh2": 9, "sh3": 16}


@pytest.fixture(scope="module")
def snippets():
    circle = bake_generic(LutOptions(width=16, height=16, domain="circle"), measure=False)
    return {(lang, domain): generate(ShaderOptions(lang), () if domain == "line" else (circle,))
            for lang in ("glsl", "hlsl") for domain in ("line", "circle")}


def _sky(l_max: int = 3) -> np.ndarray:
    """SH projection (sh.project_equirect, 256 x 512) of a simple analytic sky: a blue gradient over a
    dim ground and a warm sun lobe max(w . d, 0)^8, radiance RGB."""
    dirs, _ = sh.equirect_directions(256, 512)
    up = dirs[..., 1:2]
    sun = np.array([0.5, 0.6, -0.62])
    sun /= np.linalg.norm(sun)
    img = np.where(up > 0, np.array([0.3, 0.5, 1.0]) * (0.4 + 0.6 * up), np.array([0.15, 0.12, 0.1]))
    img = img + 6.0 * np.array([1.0, 0.9, 0.7]) * np.clip(dirs @ sun, 0, None)[..., None] ** 8
    return sh.project_equirect(img, l_max)


def _environments():
    rng = np.random.default_rng(21)
    return {"random": rng.normal(size=(16, 3)), "sky": _sky()}


ENVS = _environments()


def _sigma_map(seed: int) -> np.ndarray:
    """(SIZE, SIZE, 3): each pixel and channel a PALETTE value, so neighbours and channels differ."""
    rng = np.random.default_rng(seed)
    return PALETTE[rng.integers(0, len(PALETTE), size=(SIZE, SIZE, 3))].astype(np.float32)


def _allowance(coeffs, normals, sigma, domain):
    """Per pixel and channel: the stated fit error plus F32 ulps of the sum's magnitude."""
    l_max = int(np.sqrt(coeffs.shape[0])) - 1
    values, inverse = np.unique(sigma, return_inverse=True)
    a = np.abs(ambient.zonal(l_max, values, domain))[inverse.reshape(sigma.shape)]    # (P, C, L)
    y, band = np.abs(sh.basis(normals, l_max)), sh.band_of(l_max)
    mag = np.stack([y[:, band == l] @ np.abs(coeffs[band == l]) for l in range(l_max + 1)], axis=-1)
    return ambient_fit.error_bound(coeffs, normals, sigma, domain) + F32 * EPS * np.sum(a * mag, axis=-1)


@pytest.mark.parametrize("lang", LANGS)
@pytest.mark.parametrize("domain", ["line", "circle"])
@pytest.mark.parametrize("func", list(FUNCS))
@pytest.mark.parametrize("env", list(ENVS))
def test_sphere_under_sh_matches_shade_sh(lang, domain, func, env, snippets):
    coeffs = ENVS[env][: FUNCS[func]]
    sigma_map = _sigma_map(10 * list(FUNCS).index(func) + list(ENVS).index(env))
    worst = 0.0
    for view in (1.0, -1.0):
        r = reference_sh.render_sh(snippets[lang, domain], func, coeffs, sigma_map, view, lang)
        cpu_mask = ~np.isnan(reference_sh.sphere_normals((SIZE, SIZE), view)[..., 0])
        assert np.count_nonzero(r.mask ^ cpu_mask) <= 8  # only silhouette pixels may round differently
        assert np.all(r.image[~r.mask] == 0)
        n, s = r.normals[r.mask], sigma_map[r.mask].astype(np.float64)
        exact = ambient.shade_sh(coeffs, n, s, domain)
        err = np.abs(r.image[..., :3][r.mask] - exact)
        allowed = _allowance(coeffs, n, s, domain)
        assert np.all(err <= allowed), (err.max(), (err / allowed).max())
        worst = max(worst, float(err.max()))
    # the light matters: E spans a real range (not a blank render passing trivially)
    assert np.ptp(exact) > 0.5


@pytest.mark.parametrize("lang", LANGS)
@pytest.mark.parametrize("domain", ["line", "circle"])
def test_bands_on_the_gpu_match_zonal(lang, domain, snippets):
    w, h = 64, 8
    grid = np.concatenate([[0.0, 1e-30, 1e-6, 1e-3], np.linspace(0.01, 8, w * h - 16), [10, 24.57, 30, 50, 100, 1e3,
                                                                                         9999, 1e4, 1e5, 1e8, 3e38, np.inf]])
    sigma_map = np.repeat(grid.reshape(h, w, 1), 3, axis=-1).astype(np.float32)
    r = reference_sh.render_sh(snippets[lang, domain], "bands", np.zeros((1, 3)), sigma_map, lang=lang)
    got = r.image.reshape(-1, 4)
    finite = np.isfinite(grid) & (grid < 1e30)
    exact = ambient.zonal(3, grid[finite].astype(np.float32).astype(np.float64), domain)
    stated = np.array(ambient_fit.MAX_ERROR[domain])
    assert np.all(np.abs(got[finite] - exact) <= stated + F32 * EPS * 4.0)
    # the CPU mirror in float32 is the shader up to the GPU's own exp / division rounding
    mirror = ambient_fit.bands(grid.astype(np.float32), domain, np.float32)
    assert np.abs(got - mirror).max() <= 8 * EPS * 4.0
    # sigma = 0: Ramamoorthi and Hanrahan's pi, 2 pi / 3, pi / 4, 0 to the float32 ulp; huge sigma finite
    assert np.array_equal(got[0], ambient.clamped_cosine(3).astype(np.float32))
    assert np.all(np.isfinite(got)) and np.abs(got).max() <= 4.0
    tail = got[-1]
    assert np.allclose(tail, [0, 0, 0, 0] if domain == "line" else [4, 0, 0, 0], atol=1e-30)


# --- the array parameters compile in every language the snippet promises ------------------

_GLSL_MAIN = """
uniform vec3 shu[16];
uniform vec3 nn;
uniform vec3 sg;
uniform float s1;
out vec4 frag;
void main() {
    vec3 a[4] = vec3[4](shu[0], shu[1], shu[2], shu[3]);
    vec3 b[9] = vec3[9](shu[0], shu[1], shu[2], shu[3], shu[4], shu[5], shu[6], shu[7], shu[8]);
    frag = vec4(cdrf_ambient_sh1(a, nn, sg) + cdrf_ambient_sh(b, nn, sg) + cdrf_ambient_sh3(shu, nn, sg), 1.0)
         + cdrf_sh_bands(s1);
}
"""
_HLSL_MAIN = """
cbuffer Probe { float3 shu[16]; float3 nn; float3 sg; float s1; };
float4 main(float4 p : SV_Position) : SV_Target
{
    float3 a[4] = { shu[0], shu[1], shu[2], shu[3] };
    float3 b[9] = { shu[0], shu[1], shu[2], shu[3], shu[4], shu[5], shu[6], shu[7], shu[8] };
    return float4(cdrf_ambient_sh1(a, nn, sg) + cdrf_ambient_sh(b, nn, sg) + cdrf_ambient_sh3(shu, nn, sg), 1.0)
         + cdrf_sh_bands(s1);
}
"""


@pytest.mark.skipif(shutil.which("glslangValidator") is None, reason="glslangValidator not installed")
@pytest.mark.parametrize("domain", ["line", "circle"])
def test_sh_functions_compile_in_glsl_330_es_300_and_hlsl(tmp_path, domain, snippets):
    import subprocess

    cases = [("a.frag", "#version 330\n" + snippets["glsl", domain] + _GLSL_MAIN, ["-S", "frag"]),
             ("b.frag", "#version 300 es\nprecision highp float;\n" + snippets["glsl", domain] + _GLSL_MAIN,
              ["-S", "frag"]),
             ("c.hlsl", snippets["hlsl", domain] + _HLSL_MAIN, ["-D", "-V", "-e", "main", "-S", "frag", "-o", "c.spv"])]
    for name, source, flags in cases:
        (tmp_path / name).write_text(source)
        proc = subprocess.run(["glslangValidator", *flags, name], capture_output=True, text=True, cwd=tmp_path)
        assert proc.returncode == 0, name + proc.stdout + proc.stderr

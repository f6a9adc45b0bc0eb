"""cdrf_bake.model.ambient_env: the CDRF environment chain, its layout, its lookup and its shader.

Oracles: ambient_reference.convolve (the brute-force integral over every pixel) at the levels'
own texel directions and at random normals; ambient.zonal's A_0(sigma) under a constant sky (E is
A_0 times the radiance there); the numpy mirror of the shader's lookup (ambient_env.sample) against
a GPU render of the generated GLSL and HLSL, pixel by pixel.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from cdrf_bake.core.errors import InputError
from cdrf_bake.model import ambient_env as env
from cdrf_bake.model import ambient_reference, sh
from cdrf_bake.model.ambient import zonal

SUN = np.array([0.3, 0.5, 0.81]) / np.linalg.norm([0.3, 0.5, 0.81])


def sky(height: int) -> np.ndarray:
    """A small analytic environment (H, 2H, 3): a sky gradient brighter overhead, a darker ground,
    and a bright disk of 12 degrees' radius (the sun) of a different colour."""
    dirs, _ = sh.equirect_directions(height, 2 * height)
    y = dirs[..., 1:2]
    base = np.where(y > 0, 0.3 + 0.7 * y, 0.1 + 0.05 * y) * np.array([0.6, 0.8, 1.0])
    disk = (dirs @ SUN > np.cos(np.radians(12)))[..., None] * np.array([40.0, 30.0, 12.0])
    return base + disk


def unit(n: int, seed: int) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def small():
    """A chain of 3 levels of 4 x 8 texels from a 16 x 32 sky (fast: 3 kernel tables)."""
    return env.build_chain(sky(16), env.EnvChainOptions(levels=3, height=4, sigma_max=2.0))


@pytest.fixture(scope="module")
def chain():
    """The default chain (the snippet's layout) of a 64 x 128 sky."""
    return env.build_chain(sky(64))


# --- levels and layout -------------------------------------------------------

def test_level_sigmas_and_their_inverse():
    s = env.level_sigmas()
    assert s.shape == (env.LEVELS,) and s[0] == 0.0 and s[-1] == env.SIGMA_MAX and np.all(np.diff(s) > 0)
    assert np.allclose(env.level_of(s), np.arange(env.LEVELS), atol=1e-12, rtol=0)
    # uniform in log(1 + sigma / KNEE): the first step is KNEE (251^(1/30) - 1) = 0.041 rad
    assert s[1] == pytest.approx(env.KNEE * ((1 + env.SIGMA_MAX / env.KNEE) ** (1 / 30) - 1), rel=1e-12)
    assert 0.04 < s[1] < 0.042 and env.level_of(1e3) == env.LEVELS - 1 and env.level_of(0.0) == 0.0


def test_layout_levels_are_the_brute_force_at_their_texels(small):
    o = small.options
    assert small.texture.shape == (3 * (4 + 2), 8 + 2, 3) and small.texture.dtype == np.float32
    assert env.layout(3, 4) == (18, 10)
    dirs = sh.equirect_directions(4, 8)[0].reshape(-1, 3)
    for i, s in enumerate(small.sigmas):
        want = ambient_reference.convolve(sky(16), dirs, s, o.domain).reshape(4, 8, 3)
        assert np.allclose(small.level(i), want, rtol=1e-6, atol=0), i
        block = small.texture[i * 6: (i + 1) * 6]
        assert np.array_equal(block[0, 1:-1], block[1, 1:-1]) and np.array_equal(block[5, 1:-1], block[4, 1:-1])
        assert np.array_equal(block[:, 0], block[:, 8]) and np.array_equal(block[:, 9], block[:, 1])
    # the levels differ (sigma 0 has no light below the terminator; blurred levels do)
    assert not np.allclose(small.level(0), small.level(2), rtol=0.01)


def test_texel_centres_map_to_texel_centres(small):
    h, w = 4, 8
    dirs = sh.equirect_directions(h, w)[0]
    rows, cols = env.layout(3, h)
    for level in range(3):
        u, v = env.texcoord(dirs, level, 3, h)
        want_u = (np.arange(w) + 1.5) / cols
        want_v = (level * (h + 2) + np.arange(h) + 1.5) / rows
        assert np.allclose(u, want_u[None, :], atol=1e-12) and np.allclose(v, want_v[:, None], atol=1e-12)
    # at a level's own sigma and texel directions the lookup returns the texel
    got = env.sample(small, dirs.reshape(-1, 3), small.sigmas[1])
    assert np.allclose(got, small.level(1).reshape(-1, 3), rtol=1e-6, atol=0)


def test_bilinear_never_reads_another_level():
    """Levels filled with their own index: every direction, poles and seam included, at every
    sigma reads exactly the blend of its two levels' indices, never a third."""
    levels, h = 5, 4
    texture = np.zeros(env.layout(levels, h) + (3,), np.float32)
    for i in range(levels):
        texture[i * (h + 2): (i + 1) * (h + 2)] = i
    opts = env.EnvChainOptions(levels=levels, height=h, sigma_max=2.0, domain="circle")
    fake = env.EnvChain(texture, env.level_sigmas(levels, 2.0), opts, (8, 16))
    n = np.concatenate([unit(2000, 3), [[0, 1, 0], [0, -1, 0], [-1, 0, 0], [-1, 0, 1e-9], [-1, 0, -1e-9]]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    sigma = np.linspace(0, 2.5, len(n))
    got = env.sample(fake, n, sigma[:, None])
    assert np.allclose(got, env.level_of(sigma, levels, 2.0)[:, None], atol=1e-9)


def test_constant_sky_gives_a0():
    """Under L = 1 everywhere E(n) = A_0(sigma) (the kernel's integral) at every normal."""
    c = env.build_chain(np.ones((16, 32)), env.EnvChainOptions(levels=4, height=4, sigma_max=3.0, domain="circle"))
    n = unit(64, 5)
    for s in c.sigmas:
        # the map's quadrature (one point per pixel of 11 x 11 degrees): 3e-3 of A_0
        assert np.allclose(env.sample(c, n, s)[:, 0], zonal(0, s, "circle")[0], rtol=3e-3, atol=0), s
    between = env.sample(c, n, 0.5 * (c.sigmas[1] + c.sigmas[2]))[:, 0]   # a blend of the two levels
    assert np.all((between - zonal(0, c.sigmas[2], "circle")[0]) * (between - zonal(0, c.sigmas[1], "circle")[0]) < 0)


def test_the_tail_beyond_sigma_max(small):
    n = unit(16, 9)
    top = env.sample(small, n, 2.0)
    assert np.allclose(env.sample(small, n, 8.0), top / 4, rtol=1e-12)      # line: E sigma converged
    circle = env.EnvChain(small.texture, small.sigmas, env.EnvChainOptions(3, 4, 2.0, "circle"), (16, 32))
    assert np.array_equal(env.sample(circle, n, 8.0), env.sample(circle, n, 2.0))


def test_line_tail_matches_the_brute_force():
    """f sigma -> 2 / sqrt(2 pi) as sigma -> inf in the line domain, so the scaled last level holds."""
    img = sky(16)
    n = unit(32, 2)
    last = ambient_reference.convolve(img, n, env.SIGMA_MAX)
    for s in (100.0, 1000.0):
        ref = ambient_reference.convolve(img, n, s)
        assert np.abs(last * env.SIGMA_MAX / s - ref).max() <= 2e-3 * ref.mean(), s


def test_convolve_level_equals_convolve():
    """The FFT along longitude is the same sum as the brute force, whether or not the level's width
    divides the map's (one sub-pixel offset, or several)."""
    for rows, h, s in ((16, 4, 0.0), (16, 8, 0.7), (16, 16, 20.0), (16, 5, 0.3), (15, 4, 0.2), (15, 3, 1.1)):
        img = sky(rows)              # 10 columns of 32, 8 of 30, 6 of 30: 5, 4 and 1 offsets
        dirs = sh.equirect_directions(h, 2 * h)[0].reshape(-1, 3)
        want = ambient_reference.convolve(img, dirs, s).reshape(h, 2 * h, 3)
        assert np.abs(env.convolve_level(img, h, s) - want).max() <= 1e-12 * want.mean(), (h, s)


def test_source_is_downsampled_only_by_powers_of_two():
    assert env.source_factor(512, 128) == 4 and env.source_factor(128, 128) == 1
    assert env.source_factor(96, 32) == 4 and env.source_factor(90, 32) == 2  # 45 rows: 2 no longer divides


# --- bad input ------------------------------------------------------------------

@pytest.mark.parametrize("image, message", [
    (np.ones((16, 16, 3)), "twice as wide"),
    (np.ones((16, 32, 4)), "1 or 3 channels"),
    (np.ones(32), "must be \\(H, 2H\\)"),
    (np.where(np.arange(32)[None, :, None] == 3, np.nan, np.ones((16, 32, 3))), "16 pixels with NaN"),
    (np.where(np.arange(32)[None, :, None] == 3, -0.5, np.ones((16, 32, 3))), "negative radiance.*clamp"),
    (np.full((16, 32, 3), np.inf), "NaN or infinite"),
])
def test_bad_maps_are_one_input_error(image, message):
    with pytest.raises(InputError, match=message) as e:
        env.build_chain(image)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("opts", [env.EnvChainOptions(domain="sphere"), env.EnvChainOptions(levels=1),
                                  env.EnvChainOptions(height=1), env.EnvChainOptions(sigma_max=0.0),
                                  env.EnvChainOptions(sigma_max=float("nan"))])
def test_bad_options_are_input_errors(opts):
    with pytest.raises(InputError):
        env.build_chain(np.ones((8, 16)), opts)


# --- the generated snippet on the GPU, GLSL and HLSL ------------------------------

HAVE_HLSL_TOOLS = shutil.which("glslangValidator") is not None and shutil.which("spirv-cross") is not None
LANGS = ["glsl", pytest.param("hlsl", marks=pytest.mark.skipif(
    not HAVE_HLSL_TOOLS, reason="glslangValidator/spirv-cross not installed"))]
GPU_SIZE = (64, 48)     # W x H pixels: four sphere views of 32 x 24, each pixel its own sigma
ACOS_ERROR = 2e-4      # radians (see the test)

_GLSL = """#version 330
uniform sampler2D env;
uniform sampler2D normals;
uniform sampler2D sigmas;
layout(location = 0) out vec4 frag;
{snippet}
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    frag = vec4(cdrf_ambient_env(env, texelFetch(normals, p, 0).xyz, texelFetch(sigmas, p, 0).xyz), 1.0);
}
"""
_HLSL = """Texture2D env : register(t0);
SamplerState env_sampler : register(s0);
Texture2D normals : register(t1);
Texture2D sigmas : register(t2);
{snippet}
float4 main(float4 pos : SV_Position) : SV_Target
{
    int3 p = int3(pos.xy, 0);
    return float4(cdrf_ambient_env(env, env_sampler, normals.Load(p).xyz, sigmas.Load(p).xyz), 1.0);
}
"""


def sphere_inputs() -> tuple[np.ndarray, np.ndarray]:
    """(normals, sigmas), each (H, W, 4) float32: four orthographic views of a unit sphere (from +Z,
    from -X -- the seam runs down its middle --, from +Y and from -Y -- the poles at their centres)
    with the analytic normal per pixel, the pixels off the spheres random unit normals (and the poles
    and the seam exactly); sigma per channel and pixel from 0, tiny, about 1, to past SIGMA_MAX."""
    w, h = GPU_SIZE
    vw, vh = w // 2, h // 2
    x = ((np.arange(vw) + 0.5) / vw * 2 - 1) * 1.05
    y = ((np.arange(vh) + 0.5) / vh * 2 - 1) * 1.05
    x, y = np.broadcast_arrays(x[None, :], y[:, None])
    rho2 = x * x + y * y
    local = np.stack([x, y, np.sqrt(np.clip(1 - rho2, 0, None))], axis=-1)      # seen from +Z
    frames = [np.eye(3), np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]]),          # from -X: z -> -x
              np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]]), np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])]
    n = np.zeros((h, w, 3))
    for k, m in enumerate(frames):
        r, c = divmod(k, 2)
        n[r * vh: (r + 1) * vh, c * vw: (c + 1) * vw] = local @ m.T
    off = np.tile(rho2 > 1, (2, 2))
    extra = unit(int(off.sum()), 11)
    extra[:6] = [[0, 1, 0], [0, -1, 0], [-1, 0, 0], [1, 0, 0], [-1, 0, 1e-7], [-1, 0, -1e-7]]
    n[off] = extra
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rng = np.random.default_rng(12)
    choices = np.array([0.0, 1e-6, 1e-3, 0.02, 0.039, 0.2, 0.5, 1.0, 1.3, 3.0, 10.0, 49.9, 50.0, 60.0, 400.0])
    sigma = np.where(rng.random((h, w, 3)) < 0.5, rng.choice(choices, (h, w, 3)), 55.0 * rng.random((h, w, 3)) ** 3)
    pad = np.zeros((h, w, 1))
    return (np.concatenate([n, pad], -1).astype(np.float32), np.concatenate([sigma, pad], -1).astype(np.float32))


def render_env(snippet: str, lang: str, texture: np.ndarray, normals: np.ndarray, sigmas: np.ndarray,
               dtype: str = "f4", repeat: bool = False) -> np.ndarray:
    """cdrf_ambient_env at every pixel, the chain as an RGB LINEAR texture (dtype "f4" or "f2"),
    clamp-to-edge or repeating: (H, W, 3)."""
    import moderngl

    from cdrf_bake.core.files import shader_source
    from cdrf_bake.core.gl import gl_context
    from cdrf_bake.render import reference
    from cdrf_bake.render.gl_helpers import linear_clamp, program, read_rgba32f

    ctx = gl_context()
    if lang == "glsl":
        source, units = _GLSL.replace("{snippet}", snippet), {"env": 0, "normals": 1, "sigmas": 2}
    else:
        source = reference.hlsl_to_glsl(_HLSL.replace("{snippet}", snippet))
        units = {name: next(u for key, u in (("env", 0), ("normals", 1), ("sigmas", 2)) if key in name)
                 for name in reference.combined_samplers(source)}
    prog = program(ctx, shader_source("fullscreen.vert"), source)
    h, w = normals.shape[:2]
    rows, cols = texture.shape[:2]
    data = np.ascontiguousarray(texture, np.float32 if dtype == "f4" else np.float16)
    res = [linear_clamp(ctx.texture((cols, rows), 3, data.tobytes(), dtype=dtype, alignment=1))]
    res[0].repeat_x = res[0].repeat_y = repeat
    res += [ctx.texture((w, h), 4, np.ascontiguousarray(a).tobytes(), dtype="f4", alignment=1)
            for a in (normals, sigmas)]
    try:
        for unit_, tex in enumerate(res):
            tex.use(unit_)
        for name, u in units.items():
            if name in prog:
                prog[name].value = u
        color = ctx.renderbuffer((w, h), 4, dtype="f4")
        fbo = ctx.framebuffer(color_attachments=[color])
        vao = ctx.vertex_array(prog, [])
        res += [color, fbo, vao]
        fbo.use()
        ctx.viewport = (0, 0, w, h)
        vao.render(moderngl.TRIANGLES, vertices=3)
        return read_rgba32f(fbo, (w, h))[..., :3]
    finally:
        for r in reversed(res):
            r.release()
        prog.release()


def gpu_tolerance(texture: np.ndarray) -> np.ndarray:
    """Per channel: ACOS_ERROR in each angle moves a fetch by ACOS_ERROR h / pi texels per axis, times
    the largest step between neighbouring texels within a level; plus float32 rounding."""
    h = env.LEVEL_HEIGHT
    steps = np.stack([np.abs(np.diff(texture[i * (h + 2): (i + 1) * (h + 2)], axis=a)).max(axis=(0, 1))
                      for i in range(env.LEVELS) for a in (0, 1)]).max(axis=0)
    return 2 * ACOS_ERROR * h / np.pi * steps + 1e-5 * texture.reshape(-1, 3).mean(axis=0)


@pytest.fixture(scope="module")
def snippets():
    from cdrf_bake.model.shaders import ShaderOptions, generate

    return {lang: generate(ShaderOptions(lang)) for lang in ("glsl", "hlsl")}


@pytest.mark.parametrize("lang", LANGS)
def test_gpu_lookup_matches_the_cpu_mirror(lang, chain, snippets):
    normals, sigmas = sphere_inputs()
    got = render_env(snippets[lang], lang, chain.texture, normals, sigmas)
    want = env.sample(chain, normals[..., :3].reshape(-1, 3).astype(np.float64),
                      sigmas[..., :3].reshape(-1, 3).astype(np.float64)).reshape(got.shape)
    # float32 texture and arithmetic, and the driver's acos: GLSL and HLSL leave its precision to the
    # implementation; llvmpipe's errs by 1.6e-4 rad (measured), ACOS_ERROR allows 2e-4 in each angle,
    # which moves the fetch by ACOS_ERROR h / pi = 0.004 texel per axis: at most that times the largest
    # step between neighbouring texels of a level.  A fetch half a texel off, or from another level,
    # errs by a hundred times more where the environment varies.
    h = env.LEVEL_HEIGHT
    tol = gpu_tolerance(chain.texture)
    err = np.abs(got - want)
    assert np.all(err.max(axis=(0, 1)) <= tol), (err.max(axis=(0, 1)), tol)
    assert np.isfinite(got).all() and got.min() >= 0
    # the half-texel test: the same lookup shifted by half a texel along u fails the bound
    shifted = env.sample(chain, _rotate_y(normals[..., :3].reshape(-1, 3).astype(np.float64), np.pi / (2 * h)),
                         sigmas[..., :3].reshape(-1, 3).astype(np.float64)).reshape(got.shape)
    assert np.any(np.abs(shifted - want).max(axis=(0, 1)) > 10 * tol)


def test_gpu_half_texture_and_repeat_sampler(chain, snippets):
    """The chain as engines store it (half floats) and with a repeating sampler: the same lookup as
    the mirror of the half values, to the same bound (the guards make the wrap mode irrelevant)."""
    normals, sigmas = sphere_inputs()
    half = chain.texture.astype(np.float16).astype(np.float32)
    got = render_env(snippets["glsl"], "glsl", chain.texture, normals, sigmas, dtype="f2", repeat=True)
    mirror = env.EnvChain(half, chain.sigmas, chain.options, chain.source_shape)
    want = env.sample(mirror, normals[..., :3].reshape(-1, 3).astype(np.float64),
                      sigmas[..., :3].reshape(-1, 3).astype(np.float64)).reshape(got.shape)
    tol = gpu_tolerance(half)
    assert np.all(np.abs(got - want).max(axis=(0, 1)) <= tol)
    full = env.sample(chain, normals[..., :3].reshape(-1, 3).astype(np.float64),
                      sigmas[..., :3].reshape(-1, 3).astype(np.float64)).reshape(got.shape)
    assert np.abs(want - full).max() <= 2.0 ** -11 * np.abs(full).max()   # half's rounding, far below the stated error


def _rotate_y(n: np.ndarray, angle: float) -> np.ndarray:
    """Rotate directions about +Y (a shift in longitude)."""
    c, s = np.cos(angle), np.sin(angle)
    return n @ np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]]).T


def test_cpu_mirror_within_the_stated_error(chain):
    """The lookup against the brute force over the sky's every pixel, at random normals and sigma
    in [0, SIGMA_MAX] (the sigma = 0 and tiny cases among them): within the stated bounds."""
    img = sky(64)
    n = unit(96, 4)
    errs = []
    for s in (0.0, 0.004, 0.03, 0.12, 0.41, 1.0, 1.7, 4.2, 13.0, 50.0):
        ref = ambient_reference.convolve(img, n, s)
        errs.append(np.abs(env.sample(chain, n, s) - ref) / ref.mean(axis=0))
    e = np.stack(errs)
    assert e.max() <= env.STATED_ERROR["max"] and np.sqrt((e ** 2).mean()) <= env.STATED_ERROR["rms"], \
        (e.max(), np.sqrt((e ** 2).mean()))
    assert e.max() > 1e-4  # a real interpolation, not the reference itself


def test_snippet_signatures_and_tail_per_domain(snippets):
    from cdrf_bake.model import lut
    from cdrf_bake.model.shaders import ShaderOptions, generate

    assert "vec3 cdrf_ambient_env(sampler2D env, vec3 n, vec3 sigma)" in snippets["glsl"]
    assert "float3 cdrf_ambient_env(Texture2D env, SamplerState env_sampler, float3 n, float3 sigma)" in snippets["hlsl"]
    assert f"{env.LEVELS} levels of {2 * env.LEVEL_HEIGHT} x {env.LEVEL_HEIGHT}" in snippets["glsl"]
    circle = generate(ShaderOptions("glsl"), (lut.bake_generic(lut.LutOptions(16, 16, domain="circle"), measure=False),))
    body = circle[circle.index("vec3 cdrf_ambient_env"):]
    assert "return e * 1.0;" in body and "50.0 / max(sigma" in snippets["glsl"]


# --- the file ------------------------------------------------------------------------

@pytest.mark.parametrize("precision, rtol", [("float", 0.0), ("half", 2.0 ** -11)])
def test_chain_file_round_trip(tmp_path, small, precision, rtol):
    from cdrf_bake.io.envchain import read_chain, write_chain

    path = tmp_path / "env.exr"
    write_chain(path, small, precision)
    back = read_chain(path)
    assert back.options == env.EnvChainOptions(3, 4, 2.0, "line", back.options.source_height)
    assert np.allclose(back.sigmas, small.sigmas, rtol=1e-7, atol=0)      # float32 attributes
    assert np.allclose(back.texture, small.texture, rtol=rtol, atol=0)
    assert back.source_shape == (16, 32)


def test_chain_file_refuses_what_it_cannot_hold(tmp_path, small):
    from cdrf_bake.io.envchain import read_chain, write_chain
    from cdrf_bake.io.exr import write_exr

    hot = env.EnvChain(small.texture * 1e5, small.sigmas, small.options, (16, 32))
    with pytest.raises(InputError, match="past half precision"):
        write_chain(tmp_path / "hot.exr", hot)
    assert not (tmp_path / "hot.exr").exists()
    write_chain(tmp_path / "hot.exr", hot, "float")
    assert read_chain(tmp_path / "hot.exr").texture.max() == pytest.approx(hot.texture.max(), rel=1e-7)
    write_exr(tmp_path / "other.exr", {"R": np.zeros((2, 2))}, {"cdrf:kind": "lut"})
    with pytest.raises(InputError, match="not a cdrf-bake environment chain"):
        read_chain(tmp_path / "other.exr")


def test_bake_chain_file_is_build_then_write(tmp_path, small):
    from cdrf_bake.io.envchain import bake_chain_file, read_chain

    chain = bake_chain_file(sky(16), tmp_path / "sky.exr", small.options, "float")
    assert np.array_equal(chain.texture, small.texture)
    assert np.array_equal(read_chain(tmp_path / "sky.exr").texture, small.texture)
    with pytest.raises(InputError, match="twice as wide"):
        bake_chain_file(np.ones((4, 4)), tmp_path / "bad.exr")
    assert not (tmp_path / "bad.exr").exists()


def test_same_map_same_bytes(tmp_path):
    from cdrf_bake.io.envchain import bake_chain_file

    opts = env.EnvChainOptions(levels=3, height=4, sigma_max=2.0)
    for name in ("a.exr", "b.exr"):
        bake_chain_file(sky(16), tmp_path / name, opts)
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()

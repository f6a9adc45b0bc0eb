#version 330
// SH reference (cdrf_bake.render.reference_sh.render_sh): a unit sphere seen orthographically along
// -z (view = 1.0: its front, normals z >= 0) or +z (view = -1.0: its back, normals z <= 0), the image
// spanning [-margin, margin] on both axes (x right, y up, row 0 at the bottom), under the SH
// environment SH[16] (RGB radiance coefficients, cdrf_bake.model.sh order and signs).  Pixel (x, y)
// reads its own per-channel sigma with texelFetch from `sigma_map` (RGBA32F, radians in rgb) and
// writes the function's E in rgb and the coverage in a; SH_BANDS writes cdrf_sh_bands(sigma.r) at
// every pixel instead.  Python fills the brace tokens: the function (SH_SH1, SH_SH2, SH_SH3 or
// SH_BANDS), the 16 coefficients as vec3 literals, the snippet, and W, H, margin, view as float literals.
#define SH_{func}
uniform sampler2D sigma_map;
layout(location = 0) out vec4 frag;
const vec3 SH[16] = vec3[16]({coeffs});
{snippet}
void main() {
    vec3 sigma = texelFetch(sigma_map, ivec2(gl_FragCoord.xy), 0).rgb;
#if defined(SH_BANDS)
    frag = cdrf_sh_bands(sigma.r);
#else
    vec2 p = (gl_FragCoord.xy / vec2({w}, {h}) * 2.0 - 1.0) * {margin};
    float rho2 = dot(p, p);
    if (rho2 > 1.0) { frag = vec4(0.0); return; }
    vec3 n = vec3(p.x, p.y, {view} * sqrt(1.0 - rho2));
#if defined(SH_SH1)
    vec3 c[4] = vec3[4](SH[0], SH[1], SH[2], SH[3]);
    frag = vec4(cdrf_ambient_sh1(c, n, sigma), 1.0);
#elif defined(SH_SH2)
    vec3 c[9] = vec3[9](SH[0], SH[1], SH[2], SH[3], SH[4], SH[5], SH[6], SH[7], SH[8]);
    frag = vec4(cdrf_ambient_sh(c, n, sigma), 1.0);
#elif defined(SH_SH3)
    frag = vec4(cdrf_ambient_sh3(SH, n, sigma), 1.0);
#else
#error unknown SH function
#endif
#endif
}

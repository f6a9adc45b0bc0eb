#version 330
// Glue test (cdrf_bake.render.reference.render_glue), GLSL: pixel (x, y) reads its inputs with
// texelFetch (no filtering): `texel` (the curvature PNG's texel, a 16-bit normalised texture) and
// `params` (RGBA32F: channel_scale in rgb, n_dot_l in a), evaluates one glue function of the snippet
// and writes its vec3.  Python fills the brace tokens: the function (GLUE_PNG, GLUE_CHANNEL,
// GLUE_SIGMA, GLUE_SHADE or GLUE_PROFILE:
// cdrf_shade_profile_png on a material table), the snippet, and png_scale, png_offset, sigma0_m (token sigma_zero) as vec3 literals.
#define GLUE_{func}
uniform sampler2D texel;
uniform sampler2D params;
#if defined(GLUE_SHADE) || defined(GLUE_PROFILE)
uniform sampler2D lut;
#endif
layout(location = 0) out vec4 frag;
{snippet}
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 t = texelFetch(texel, p, 0);
    vec4 q = texelFetch(params, p, 0);
    vec3 png_scale = vec3({png_scale});
    vec3 png_offset = vec3({png_offset});
    vec3 sigma0_m = vec3({sigma_zero});
#if defined(GLUE_PNG)
    frag = vec4(cdrf_png_curvature(t, png_scale, png_offset), 1.0);
#elif defined(GLUE_CHANNEL)
    frag = vec4(cdrf_channel_curvature(t.rgb, q.rgb), 1.0);
#elif defined(GLUE_SIGMA)
    frag = vec4(cdrf_sigma(sigma0_m, t.rgb), 1.0);
#elif defined(GLUE_SHADE)
    frag = vec4(cdrf_shade_png(lut, q.a, t, sigma0_m, q.rgb, png_scale, png_offset), 1.0);
#elif defined(GLUE_PROFILE)
    frag = vec4(cdrf_shade_profile_png(lut, q.a, t, q.rgb, png_scale, png_offset), 1.0);
#else
#error unknown glue function
#endif
}

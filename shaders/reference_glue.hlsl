// Glue test (cdrf_bake.render.reference.render_glue), HLSL: the test of reference_glue.frag as a
// complete pixel shader (entry main), cross-compiled to GLSL 330 through SPIR-V; Load is texelFetch.
// Python fills the brace tokens: the function (GLUE_PNG, GLUE_CHANNEL, GLUE_SIGMA, GLUE_SHADE or GLUE_PROFILE:
// cdrf_shade_profile_png on a material table),
// the snippet, and png_scale, png_offset, sigma0_m (token sigma_zero) as float3 literals.
#define GLUE_{func}
Texture2D texel : register(t1);
Texture2D params : register(t2);
#if defined(GLUE_SHADE) || defined(GLUE_PROFILE)
Texture2D lut : register(t0);
SamplerState lut_sampler : register(s0);
#endif
{snippet}
float4 main(float4 pos : SV_Position) : SV_Target
{
    int3 p = int3(pos.xy, 0);
    float4 t = texel.Load(p);
    float4 q = params.Load(p);
    float3 png_scale = float3({png_scale});
    float3 png_offset = float3({png_offset});
    float3 sigma0_m = float3({sigma_zero});
#if defined(GLUE_PNG)
    return float4(cdrf_png_curvature(t, png_scale, png_offset), 1.0);
#elif defined(GLUE_CHANNEL)
    return float4(cdrf_channel_curvature(t.rgb, q.rgb), 1.0);
#elif defined(GLUE_SIGMA)
    return float4(cdrf_sigma(sigma0_m, t.rgb), 1.0);
#elif defined(GLUE_SHADE)
    return float4(cdrf_shade_png(lut, lut_sampler, q.a, t, sigma0_m, q.rgb, png_scale, png_offset), 1.0);
#elif defined(GLUE_PROFILE)
    return float4(cdrf_shade_profile_png(lut, lut_sampler, q.a, t, q.rgb, png_scale, png_offset), 1.0);
#else
#error unknown glue function
#endif
}

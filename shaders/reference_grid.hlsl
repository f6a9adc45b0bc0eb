// Reference grid (cdrf_bake.render.reference.render_grid), HLSL: the GLSL grid of
// reference_grid.frag as a complete pixel shader (entry main), cross-compiled to GLSL 330
// through SPIR-V.  SV_Position arrives with GL's lower-left origin there, so the rows match.
// Python fills the brace tokens: the function (GRID_EVAL, GRID_ANALYTIC, GRID_PROFILE or
// GRID_TRANSMISSION: v is the thickness in metres, the snippet's CDRF_TRANSMISSION_* its parameters),
// the generated snippet, and W, H, v_max as float literals.
#define GRID_{func}
#if !defined(GRID_ANALYTIC) && !defined(GRID_TRANSMISSION)
Texture2D lut : register(t0);
SamplerState lut_sampler : register(s0);
#endif
{snippet}
float4 main(float4 pos : SV_Position) : SV_Target
{
    float n_dot_l = -1.0 + 2.0 * pos.x / {w};
    float v = {v_max} * pos.y / {h};
#if defined(GRID_EVAL)
    return float4(cdrf_eval(lut, lut_sampler, n_dot_l, v), 0.0, 0.0, 1.0);
#elif defined(GRID_ANALYTIC)
    return float4(cdrf_analytic(n_dot_l, v), 0.0, 0.0, 1.0);
#elif defined(GRID_PROFILE)
    return float4(cdrf_eval_profile(lut, lut_sampler, n_dot_l, v), 1.0);
#elif defined(GRID_TRANSMISSION)
    return float4(cdrf_transmission(v, n_dot_l, CDRF_TRANSMISSION_TAU, CDRF_TRANSMISSION_ELL_M, CDRF_TRANSMISSION_POWER), 1.0);
#else
#error unknown grid function
#endif
}

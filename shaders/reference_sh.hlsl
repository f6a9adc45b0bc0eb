// SH reference (cdrf_bake.render.reference_sh.render_sh), HLSL: the GLSL test of reference_sh.frag as a
// complete pixel shader (entry main), cross-compiled to GLSL 330 through SPIR-V; Load is texelFetch, and
// SV_Position arrives with GL's lower-left origin there, so the rows match.
// Python fills the brace tokens: the function (SH_SH1, SH_SH2, SH_SH3 or SH_BANDS), the 16 coefficients
// as float3 literals, the snippet, and W, H, margin, view as float literals.
#define SH_{func}
Texture2D sigma_map : register(t0);
static const float3 SH[16] = { {coeffs} };
{snippet}
float4 main(float4 pos : SV_Position) : SV_Target
{
    float3 sigma = sigma_map.Load(int3(pos.xy, 0)).rgb;
#if defined(SH_BANDS)
    return cdrf_sh_bands(sigma.r);
#else
    float2 p = (pos.xy / float2({w}, {h}) * 2.0 - 1.0) * {margin};
    float rho2 = dot(p, p);
    if (rho2 > 1.0) return float4(0.0, 0.0, 0.0, 0.0);
    float3 n = float3(p.x, p.y, {view} * sqrt(1.0 - rho2));
#if defined(SH_SH1)
    float3 c[4] = { SH[0], SH[1], SH[2], SH[3] };
    return float4(cdrf_ambient_sh1(c, n, sigma), 1.0);
#elif defined(SH_SH2)
    float3 c[9] = { SH[0], SH[1], SH[2], SH[3], SH[4], SH[5], SH[6], SH[7], SH[8] };
    return float4(cdrf_ambient_sh(c, n, sigma), 1.0);
#elif defined(SH_SH3)
    return float4(cdrf_ambient_sh3(SH, n, sigma), 1.0);
#else
#error unknown SH function
#endif
#endif
}

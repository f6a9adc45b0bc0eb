#version 330
// Asset preview (cdrf_bake.render.preview): five RGBA32F targets per fragment, CDRF and
// Lambert radiance (linear, unit light, no tonemap) and what they were shaded with.
// Python fills the brace tokens: the variant (ASSET_LUT: cdrf_eval_rgb on the generic table;
// ASSET_PROFILE: cdrf_eval_profile_rgb on a material model's table at each channel's |curvature|;
// ASSET_ANALYTIC: cdrf_analytic per channel, so GL drops the unused lut sampler) and the
// generated snippet; NORMAL_MAP: n from the tangent-space normal map in the frame (T, B, N) of the
// interpolated attributes, each normalised (cdrf_bake.geometry.normalmap.decode), NORMAL_VERTEX: n
// the interpolated vertex normal.  ENV_SH1/SH2/SH3: the environment light, the snippet's
// cdrf_ambient_sh1/cdrf_ambient_sh/cdrf_ambient_sh3 on the L1/L2/L3 radiance SH env_sh (world frame),
// at sigma for CDRF and at 0 for Lambert, over pi (albedo 1), added to light_scale times the
// directional light; ENV_NONE: the directional light alone (light_scale 1).  ENV_PROFILE (a material model
// that is a sum of Gaussians, cdrf_bake.model.ambient_profile): the environment through the model -- its
// Gaussians' ambient at their widths, weighted, times its albedo factor -- instead of at sigma.
#define ASSET_{variant}
#define NORMAL_{normal}
#define ENV_{env}
{env_profile}
#if defined(ENV_SH1)
#define ENV_K 4
#define ENV_SHADE cdrf_ambient_sh1
#elif defined(ENV_SH2)
#define ENV_K 9
#define ENV_SHADE cdrf_ambient_sh
#elif defined(ENV_SH3)
#define ENV_K 16
#define ENV_SHADE cdrf_ambient_sh3
#elif !defined(ENV_NONE)
#error unknown environment variant
#endif
uniform sampler2D lut;
uniform sampler2D normal_map;  // rgb = 0.5 c + 0.5, tangent-space, +Y = bitangent; t = v
uniform sampler2D curvature;   // rgb: curvature (1/m) of the scale each shading channel uses; t = v
uniform vec3 light_dir;        // unit, towards the light
uniform vec3 sigma0;           // metres, per channel
uniform float light_scale;     // 1: the directional light shines, 0: it does not (--env without --light-dir)
#if defined(ENV_K)
uniform vec3 env_sh[ENV_K];    // radiance SH L_lm of the environment, RGB, world frame, times --env-intensity
#endif
#if defined(ASSET_PROFILE_TRANSMISSION)
// ASSET_PROFILE_TRANSMISSION (cdrf_bake.render.preview_thickness): ASSET_PROFILE's table plus the snippet's
// cdrf_transmission (emitted for a model with the term, with its CDRF_TRANSMISSION_* values) at this texel
uniform sampler2D thickness;   // r: local thickness (m), the transmission term's d; t = v
#endif
in vec3 v_pos;
in vec3 v_normal;
in vec2 v_uv;
in vec3 v_tangent;
in vec3 v_bitangent;
layout(location = 0) out vec4 out_cdrf;      // rgb f, a coverage
layout(location = 1) out vec4 out_lambert;   // rgb max(n.l, 0), a coverage
layout(location = 2) out vec4 out_normal;    // xyz n, w n.l
layout(location = 3) out vec4 out_position;  // xyz v_pos
layout(location = 4) out vec4 out_sigma;     // xyz sigma
{snippet}
void main() {
    float len = length(v_normal);
    vec3 n;
    if (len > 1e-20) {
        n = v_normal / len;
        if (!gl_FrontFacing) n = -n;   // open meshes shade from both sides
    } else {
        n = normalize(cross(dFdx(v_pos), dFdy(v_pos)));   // faces the viewer by construction
    }
#if defined(NORMAL_MAP)
    if (len > 1e-20) {
        vec3 c = texture(normal_map, v_uv).rgb * 2.0 - 1.0;
        n = normalize(c.x * normalize(v_tangent) + c.y * normalize(v_bitangent) + c.z * (v_normal / len));
        if (!gl_FrontFacing) n = -n;
    }
#endif
    float n_dot_l = dot(n, light_dir);
    vec3 kappa = texture(curvature, v_uv).rgb;
    vec3 sigma = sigma0 * abs(kappa);
#if defined(ASSET_LUT)
    out_cdrf = vec4(light_scale * cdrf_eval_rgb(lut, n_dot_l, sigma), 1.0);
#elif defined(ASSET_PROFILE)
    out_cdrf = vec4(light_scale * cdrf_eval_profile_rgb(lut, n_dot_l, kappa), 1.0);
#elif defined(ASSET_PROFILE_TRANSMISSION)
    // the model's T (cdrf_bake.model.transmission) at the baked values, added to the table: f_table + T
    out_cdrf = vec4(light_scale * (cdrf_eval_profile_rgb(lut, n_dot_l, kappa)
                                   + cdrf_transmission(texture(thickness, v_uv).r, n_dot_l, CDRF_TRANSMISSION_TAU,
                                                       CDRF_TRANSMISSION_ELL_M, CDRF_TRANSMISSION_POWER)), 1.0);
#elif defined(ASSET_ANALYTIC)
    out_cdrf = vec4(light_scale * vec3(cdrf_analytic(n_dot_l, sigma.r), cdrf_analytic(n_dot_l, sigma.g),
                                       cdrf_analytic(n_dot_l, sigma.b)), 1.0);
#else
#error unknown asset shader
#endif
    out_lambert = vec4(vec3(light_scale * max(n_dot_l, 0.0)), 1.0);
#if defined(ENV_K)
    const float INV_PI = 0.318309886183790672;
#if defined(ENV_PROFILE) && defined(ENV_SH2)
    out_cdrf.rgb += cdrf_ambient_sh_profile(env_sh, n, kappa) * INV_PI;
#elif defined(ENV_PROFILE)
    // a material model that is a sum of Gaussians: cdrf_ambient_sh_profile's sum at the other SH orders
    vec3 e = vec3(0.0);
    for (int i = 0; i < CDRF_PROFILE_K; ++i)
        e += CDRF_PROFILE_WEIGHTS[i] * ENV_SHADE(env_sh, n, CDRF_PROFILE_SIGMAS_M[i] * abs(kappa));
    out_cdrf.rgb += e * cdrf_profile_albedo(kappa) * INV_PI;
#else
    out_cdrf.rgb += ENV_SHADE(env_sh, n, sigma) * INV_PI;
#endif
    out_lambert.rgb += ENV_SHADE(env_sh, n, vec3(0.0)) * INV_PI;
#endif
    out_normal = vec4(n, n_dot_l);
    out_position = vec4(v_pos, 1.0);
    out_sigma = vec4(sigma, 1.0);
}

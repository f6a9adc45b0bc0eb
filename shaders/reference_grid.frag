#version 330
// Reference grid (cdrf_bake.render.reference.render_grid), GLSL: pixel (x, y) of a W x H
// grid evaluates one snippet function at n_dot_l = -1 + 2 x / W and v = v_max y / H, where
// gl_FragCoord = (x + 0.5, y + 0.5) is the pixel centre and row 0 is the framebuffer's bottom.
// Python fills the brace tokens: the function (GRID_EVAL, GRID_ANALYTIC, GRID_PROFILE or
// GRID_TRANSMISSION: v is the thickness in metres, the snippet's CDRF_TRANSMISSION_* its parameters),
// the generated snippet, and W, H, v_max as float literals.
#define GRID_{func}
#if !defined(GRID_ANALYTIC) && !defined(GRID_TRANSMISSION)
uniform sampler2D lut;
#endif
layout(location = 0) out vec4 frag;
{snippet}
void main() {
    float n_dot_l = -1.0 + 2.0 * gl_FragCoord.x / {w};
    float v = {v_max} * gl_FragCoord.y / {h};
#if defined(GRID_EVAL)
    frag = vec4(cdrf_eval(lut, n_dot_l, v), 0.0, 0.0, 1.0);
#elif defined(GRID_ANALYTIC)
    frag = vec4(cdrf_analytic(n_dot_l, v), 0.0, 0.0, 1.0);
#elif defined(GRID_PROFILE)
    frag = vec4(cdrf_eval_profile(lut, n_dot_l, v), 1.0);
#elif defined(GRID_TRANSMISSION)
    frag = vec4(cdrf_transmission(v, n_dot_l, CDRF_TRANSMISSION_TAU, CDRF_TRANSMISSION_ELL_M, CDRF_TRANSMISSION_POWER), 1.0);
#else
#error unknown grid function
#endif
}

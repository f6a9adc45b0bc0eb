#version 330
// Reference sphere (cdrf_bake.render.reference.render_sphere): orthographic camera looking
// down -z at a sphere of radius r centred at the origin, the image spanning [-margin r, margin r]
// on both axes (x right, y up, row 0 at the bottom).  Writes linear f (no tonemap) in r and
// the coverage in g.  Python fills the brace tokens: the function (SPHERE_EVAL, SPHERE_ANALYTIC
// or SPHERE_LAMBERT), the generated snippet, and the margin as a float literal.
#define SPHERE_{func}
uniform sampler2D lut;
uniform vec2 size;         // framebuffer size, pixels
uniform float radius;      // sphere radius, m
uniform float sigma0;      // material length, m
uniform vec3 light_dir;    // unit vector towards the light
layout(location = 0) out vec4 frag;
{snippet}
void main() {
    vec2 p = (gl_FragCoord.xy / size * 2.0 - 1.0) * ({margin} * radius);
    vec3 o = vec3(p, 2.0 * radius);          // ray origin, camera plane in front of the sphere
    vec3 d = vec3(0.0, 0.0, -1.0);
    float b = dot(o, d);
    vec3 perp = o - b * d;                   // stable discriminant (Ray Tracing Gems ch. 7)
    float disc = radius * radius - dot(perp, perp);
    if (disc < 0.0) { frag = vec4(0.0); return; }
    vec3 n = (o + (-b - sqrt(disc)) * d) / radius;
    float n_dot_l = dot(n, light_dir);
    float sigma = sigma0 / radius;
#if defined(SPHERE_EVAL)
    frag = vec4(cdrf_eval(lut, n_dot_l, sigma), 1.0, 0.0, 1.0);
#elif defined(SPHERE_ANALYTIC)
    frag = vec4(cdrf_analytic(n_dot_l, sigma), 1.0, 0.0, 1.0);
#elif defined(SPHERE_LAMBERT)
    frag = vec4(max(n_dot_l, 0.0), 1.0, 0.0, 1.0);
#else
#error unknown sphere function
#endif
}

#version 330
// Asset preview (cdrf_bake.render.preview): positions relative to the camera's framing
// centre (keeps float32 exact far from the origin), mvp = projection @ view of that shift.
uniform mat4 mvp;
in vec3 in_position;   // world position minus the bounding-sphere centre, metres
in vec3 in_normal;
in vec2 in_uv;         // bottom-left origin
out vec3 v_pos;
out vec3 v_normal;
out vec2 v_uv;
void main() {
    v_pos = in_position;
    v_normal = in_normal;
    v_uv = in_uv;
    gl_Position = mvp * vec4(in_position, 1.0);
}

#version 330
// Asset preview (cdrf_bake.render.preview): positions relative to the camera's framing
// centre (keeps float32 exact far from the origin), mvp = projection @ view of that shift.
uniform mat4 mvp;
in vec3 in_position;   // world position minus the bounding-sphere centre, metres
in vec3 in_normal;
in vec2 in_uv;         // bottom-left origin
in vec4 in_tangent;    // MikkTSpace tangent and sign w (glTF TANGENT); (1, 0, 0, 1) without a normal map
out vec3 v_pos;
out vec3 v_normal;
out vec2 v_uv;
out vec3 v_tangent;
out vec3 v_bitangent;
void main() {
    v_pos = in_position;
    v_normal = in_normal;
    v_uv = in_uv;
    v_tangent = in_tangent.xyz;
    v_bitangent = in_tangent.w * cross(in_normal, in_tangent.xyz);   // per vertex, as the glTF sample viewer
    // builds it (cdrf_bake.geometry.normalmap.Frames)
    gl_Position = mvp * vec4(in_position, 1.0);
}

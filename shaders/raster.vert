#version 330
// The bake's GL rasterizer (cdrf_bake/geometry/raster.py): one unindexed triangle per low-poly
// face, placed by its corner UVs (bottom-left origin) on the sample grid.
in vec2 in_uv;
void main() {
    // row 0 of the framebuffer (the first read back) is v = 1, the top of the UV square
    gl_Position = vec4(in_uv.x * 2.0 - 1.0, 1.0 - in_uv.y * 2.0, 0.0, 1.0);
}

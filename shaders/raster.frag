#version 330
// The bake's GL rasterizer (cdrf_bake/geometry/raster.py): the face id (R32I, the later
// primitive wins) and a fragment count (R32F, blended additively: > 1 is a UV overlap).
layout(location = 0) out int face;
layout(location = 1) out float hits;
void main() {
    face = gl_PrimitiveID;
    hits = 1.0;
}

"""Writers for the files cdrf-bake produces: EXR, shaders (glTF and USD later)."""

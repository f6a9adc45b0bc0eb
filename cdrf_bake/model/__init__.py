"""The CDRF math, one source of truth for the LUT, the shaders and the tests: the reflectance
f(theta, sigma) in closed form (cdrf), its texture-free approximation (analytic), the lookup table
(lut), the GLSL/HLSL snippet generator (shaders) and the material presets (materials).
"""

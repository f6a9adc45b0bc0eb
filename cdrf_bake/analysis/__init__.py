"""Errors of a bake: the shading error measured on the bake's own surface (measure) and the split of
a render error into geometric, curvature and LUT parts (compare).
"""

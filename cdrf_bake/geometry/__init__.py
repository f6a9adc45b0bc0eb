"""Geometry on meshes in metres: repair, simplify (with a measured Hausdorff error), multiscale
curvature, xatlas unwrap and the texture bake (rasterize, high -> low transfer, padding).
"""

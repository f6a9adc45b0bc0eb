"""File formats, read and write side by side: mesh readers (meshes: load; mesh_trimesh,
mesh_gltf, mesh_usd per format, mesh_raw shared) and writers (meshfile), glTF
(gltf: writer and reader), USD (usd), OpenEXR (exr), curvature textures (textures), the LUT file (lutfile),
per-vertex fields (fields), the baked asset contract (asset) and the real validators (validate).
"""

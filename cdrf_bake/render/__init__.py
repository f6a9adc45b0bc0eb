"""Rendering on a real GL driver (moderngl, headless EGL; the context is cdrf_bake.core.gl):
the shader test harness that checks the generated snippets against the Python math (reference),
the product's asset preview of ``cdrf-bake preview`` (preview), and the GL plumbing both share
(gl_helpers).  The GLSL and HLSL sources are files in ``shaders/``.
"""

"""Rendering on a real GL driver (moderngl, headless EGL): the reference renders that check the
generated snippets against the Python math (reference) and the asset preview (preview).
"""

"""The process's one headless OpenGL 3.3 context (moderngl over EGL; Mesa llvmpipe works), shared by
the texture bake (cdrf_bake.geometry.bake) and the renderers (cdrf_bake.render)."""

from __future__ import annotations

from cdrf_bake.core.errors import DependencyError

_CTX = None


def gl_context():
    """The process's standalone EGL context (created once)."""
    global _CTX
    if _CTX is None:
        try:
            import moderngl
        except ImportError as e:
            raise DependencyError(f"the GPU preview needs moderngl (pip install moderngl): {e}") from None
        try:
            _CTX = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as e:  # moderngl/glcontext raise plain Exceptions
            raise DependencyError(f"no headless OpenGL 3.3 context through EGL (install libegl1/Mesa): {e}") from None
    return _CTX

"""cdrf-bake: curvature-dependent reflectance (Kubo et al. 2010) asset pipeline."""

__version__ = "0.1.0"

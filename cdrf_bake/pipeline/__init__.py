"""The bake as a build step: the option table (options), its resolution into a frozen plan (plan),
the stages, their memo and cache keys (stages), the run and OUTDIR's files (run), the manifest and its
summary (manifest), the quality presets, error budget and LUT clamp (budget), the atomic OUTDIR
(outdir), the content-hash stage cache (cache) and many assets at once (batch).
"""

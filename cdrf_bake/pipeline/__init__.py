"""The bake as a build step: options and their resolution into a plan, the stages and their memo,
the run and manifest (run), the error budget (budget), the atomic OUTDIR (outdir), the content-hash
stage cache (cache) and many assets at once (batch).
"""

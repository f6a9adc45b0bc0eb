"""Hue noise from the curvature scales (issue 18): on a corpus scan baked with marble, whose
R, G, B read curvatures at three scales (2.17, 1.75, 1.47 mm), the colour in the preview must be
the material's, not the estimator's.

The measure isolates the channels' curvature differences from the material's own colour
(marble's sigma0 differ on purpose and tint the shading smoothly): the asset's CDRF panel is drawn
twice with the default preview's camera and light, once as baked and once with every channel
reading the G channel's scale (same mesh, texture, LUT and sigma0), and per covered pixel
E = chroma(as baked) - chroma(one curvature), chroma = max(R, G, B) - min(R, G, B) of the linear
radiance.  The one-curvature draw stands in for a one-scale bake (``--scales 1.75mm``): on the
issue's dragon (``--units cm``, default settings) both give 1 754 / 1 752 pixels with E > 0.05 on
the old estimator, 14 / 27 now.

The issue's dragon at default settings (512^2 panel, 73 782 pixels), before (1dec7c2: each scale
fell back to the finest on its own vertex set) -> now: E p99.9 0.170 -> 0.012, E > 0.1 on 353 -> 4
pixels, G > R + 0.1 on 240 -> 2 pixels (linear; 972 -> 17 in the tonemapped PNG, where the issue
counted 1 062).  The dragon's 50k-vertex curvature alone takes ~5 s, so the test bakes the smaller
head scan, where the old speckle shows around the eyes, ears and mouth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from corpus import CORPUS
from helpers import run

HEAD = CORPUS / "LeePerrySmith" / "LeePerrySmith.obj"  # 9.2k vertices; at --units cm a bust 8.6 cm wide,
# median edge 0.65 mm against balls of 1.5-2.2 mm: the coarse-mesh blend is active on much of it


def _chroma(x: np.ndarray) -> np.ndarray:
    return x.max(axis=-1) - x.min(axis=-1)


@pytest.mark.skipif(not HEAD.is_file(), reason=f"corpus file {HEAD} is absent")
def test_marble_head_gets_no_hue_from_curvature_differences_between_channels(tmp_path):
    """Bound: E <= 0.06 at the 99.9th percentile; E > 0.1, and the issue's G > R + 0.1, each on at
    most 0.05 % of the covered pixels (26 of 52 783).  Measured at these settings (draft: 5k faces,
    512^2 texture; 512^2 panel): now E p99.9 0.032, 6 pixels over 0.1, 3 with G > R + 0.1; before
    the implicit ball fit and the shared blend (1dec7c2) E p99.9 0.205, 250 pixels over 0.1
    (0.47 %), 197 with G > R + 0.1.  The material's own colour (one curvature) reaches chroma 0.12
    at p99.9 here."""
    from cdrf_bake.io.gltf_read import load_asset
    from cdrf_bake.render.preview import PreviewOptions, render_asset

    out = tmp_path / "out"
    p = run("bake", HEAD, "-o", out, "--units", "cm", "--quality", "draft", "--formats", "glb",
            "--outputs", "assets,textures,lut", "--no-cache")
    assert p.returncode == 0, p.stderr
    asset, image, lut = load_asset(out)
    assert tuple(asset.channel_scale) == (0, 1, 2) and image.shape[2] == 3  # three scales, one per channel
    opts = PreviewOptions(size=(512, 512), layout="cdrf")  # the default preview's CDRF panel
    baked = render_asset(asset, image, lut, opts)
    one = render_asset(replace(asset, channel_scale=(1, 1, 1)), image, lut, opts)
    assert (baked.mask == one.mask).all()
    m = baked.mask
    e = (_chroma(baked.image) - _chroma(one.image))[m]
    material = np.percentile(_chroma(one.image)[m], 99.9)
    g_over_r = int((baked.image[..., 1] > baked.image[..., 0] + 0.1)[m].sum())
    summary = (f"E p99.9 {np.percentile(e, 99.9):.4f}, {(e > 0.1).sum()} of {m.sum()} pixels over 0.1, "
               f"{g_over_r} with G > R + 0.1; the material's own chroma p99.9 {material:.3f}")
    assert material > 0.08, summary  # marble does tint the panel: E is not small for want of colour
    assert np.percentile(e, 99.9) <= 0.06, summary
    assert (e > 0.1).sum() <= 5e-4 * m.sum(), summary
    assert g_over_r <= 5e-4 * m.sum(), summary

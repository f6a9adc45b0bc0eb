"""The bake's chart borders (phases 4 and 5 of :func:`cdrf_bake.geometry.bake.bake`): the ring of
uncovered texels around every chart, and the padding copy that fills the rest.

* **Ring**: every uncovered texel touching a chart (8-neighbourhood) is looked up with the face
  of its neighbouring chart texel, that face's plane extended to the texel centre, so a bilinear
  fetch at a chart border never mixes in a copied value (border error p95 0.039 % vs 0.46 % for
  nearest copy alone at 1024², better than 4×4 supersampling at 1/16 the cost;
  docs/design/bake-research.md).  :func:`ring` picks the texels and their faces; the lookup is
  :func:`cdrf_bake.geometry.transfer.hits`.
* **Pad**: :func:`pad` copies the nearest known texel (chessboard distance transform,
  :func:`pad_map`, once per atlas) into every other texel (``padding=None``: mip-safe at every
  level) or into those within ``padding`` texels of a chart (chessboard, so the whole N-px square around a chart is filled); the rest stays 0.

Images are (H, W, S) float32 with row 0 at the top of the UV square; masks are (H, W) bool.
"""

from __future__ import annotations

import numpy as np

# 8-neighbours in the order a ring texel looks for its chart: edge neighbours first
_NEIGHBOURS = ((0, -1), (0, 1), (-1, 0), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1))


def ring(covered: np.ndarray, rep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Uncovered texels with a covered 8-neighbour: (flat index, the face to extrapolate)."""
    h, w = covered.shape
    wp = w + 2
    padded = np.full((h + 2) * wp, -1, np.int64)
    padded.reshape(h + 2, wp)[1:-1, 1:-1] = np.where(covered, rep, -1)
    grown = np.zeros((h + 2, wp), bool)
    for di, dj in _NEIGHBOURS:
        grown[1 + di:1 + di + h, 1 + dj:1 + dj + w] |= covered
    cand = np.flatnonzero((grown[1:-1, 1:-1] & ~covered).ravel())
    at = (cand // w + 1) * wp + cand % w + 1      # the same texels in the padded array
    face = np.full(len(cand), -1, np.int64)
    for di, dj in _NEIGHBOURS:
        nb = padded[at + di * wp + dj]
        take = (face < 0) & (nb >= 0)
        face[take] = nb[take]
    return cand, face


def pad_map(known: np.ndarray, covered: np.ndarray, padding: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Which texels the padding fills and from where: (dst, src) flat int32 texel indices, src the
    nearest known texel (chessboard) of each unknown texel within chessboard distance ``padding`` of a
    covered one (None: every unknown texel).  Depends on the masks only: computed once per atlas and
    applied to every texture baked on it (:func:`pad`)."""
    from scipy import ndimage

    if padding is None:
        fill = ~known
    else:
        reach = ndimage.maximum_filter(covered.view(np.uint8), size=2 * padding + 1, mode="constant") > 0
        fill = reach & ~known
    if not fill.any() or not known.any():
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    _, (ni, nj) = ndimage.distance_transform_cdt(~known, metric="chessboard", return_indices=True)
    dst = np.flatnonzero(fill.ravel())
    src = np.take(ni.ravel(), dst) * known.shape[1] + np.take(nj.ravel(), dst)
    return dst.astype(np.int32), src.astype(np.int32)


def pad(image: np.ndarray, dst: np.ndarray, src: np.ndarray) -> tuple[np.ndarray, int]:
    """Copy texels ``src`` into texels ``dst`` of the (H, W, S) image, in place (:func:`pad_map`).
    Returns (image, texels filled)."""
    from cdrf_bake.geometry.texel_kernels import copy_rows

    flat = image.reshape(-1, image.shape[-1])
    copy_rows(flat, dst, src)  # flat[dst] = flat[src]; sources are known texels, never filled: any order copies the same
    return image, len(dst)

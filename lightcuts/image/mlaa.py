"""Morphological antialiasing (Reshetov 2009, HPG "Morphological antialiasing") as a
post-process on any image (Reshetov 2009, "Morphological antialiasing").

The four steps of the digest, on whole arrays (NumPy only, no Mitsuba; runs are found by
prefix scans, so the cost does not depend on run lengths):

1. **Edges** (:func:`detect_edges`). Every channel is mapped through the odd Reinhard curve
   ``t(x) = x / (1 + |x|)`` and an edge is marked between two 4-neighbours where some
   channel's ``|t(a) - t(b)|`` exceeds ``threshold``. Why this quantity: the image may be
   linear HDR radiance, where a fixed difference means nothing (0.1 is a strong edge in a
   shadow and noise on a lamp); ``t`` is ≈ x below 1 (the display value of an LDR image) and
   compresses bright values like a tone mapper, so ``threshold`` is a display-space contrast
   in dark and bright regions alike. ``log`` compresses too but needs an arbitrary epsilon at
   black and turns tiny differences between near-black pixels (noise in a shadow) into edges.
   The maximum over channels rather than luminance, so that edges between colours of equal
   luminance are found. (Normalising the exposure first, by Reinhard's log-average key, was
   measured on the five shipped scenes at 64²: 8% lower edge error on ``envmap.xml``, within
   1% on the others; not worth making one frame's edges depend on the whole frame.)
2. **Runs and patterns** (``_pass_weights``). Along every row boundary, a run is a maximal
   sequence of marked edges. Each end is classified by the orthogonal edge at that end: a
   step into the row before the boundary (line offset +½ there), into the row after (-½), or
   none (0). Two steps give a Z shape (opposite sides) or a U shape (same side), one an L.
3. **Reconstruction**. The silhouette is a line from the middle of each end's step to the
   middle of the run, where it meets the boundary: a Z or U is two such half-lines, an L has
   only the half at its step (as in Jimenez et al.'s MLAA/SMAA area tables; Reshetov's L runs
   to the far end of the run, which blends a whole long edge from one corner pixel). The
   area between that line and the boundary inside each pixel of the run is the pixel's
   blend weight with its neighbour across the boundary (the pixel the line enters).
4. **Blend**. Vertical edges are the same problem transposed. All weights come from the
   original image and are applied together, ``new = (1 - Σw)·own + Σ w·neighbour`` in linear
   values (area coverage averages radiance, not display values), so the result does not
   depend on the order of the two passes.

Rules and choices the paper leaves open (measured with ``tests/test_mlaa.py``'s half-planes and
``benchmarks/mlaa.py``):

* **Steps are one pixel tall**: an orthogonal edge at a run's end counts only if the edges
  just beyond it along its own direction are unmarked. A longer orthogonal edge is the side
  of a shape (the corner of a pixel-aligned rectangle such as a lamp seen head-on), not a step
  of a slanted line, and rounding it off is wrong; this also makes an end with orthogonal
  edges on both sides (a T or + junction) count as no step.
* **Runs of length 1 are not blended**: an isolated pixel (a star, a specular glint) has
  four such runs, U shapes that would replace it by the mean of its neighbours. For straight
  lines it hardly matters (the other pass reconstructs the line from its long runs): blending
  them gave 4–6% lower error at 8°–15° and 20–27% higher at 30°–37°. A 45° staircase, all
  runs of length 1, is left as it is; from pixels alone it cannot be told from a checkered
  texture.
* **U shapes are blended** (Reshetov): right for curves, whose extremes they are (a disc of
  radius 3 px: error vs exact coverage 1.24× lower with them, 0.97× without), wrong for a
  feature one pixel thin with sharp ends, whose ends get rounded off: the small lamps of
  ``many_lights.xml`` at 256² raise the linear edge error by 40% (``benchmarks/mlaa.py``;
  FLIP still improves).
* **Image borders**: the image counts as extended by replicating its border pixels, so no
  edge crosses the border and a run reaching it ends there without a step (an L from its
  other end, or nothing). No pixel outside is read.
* **Runs without steps** (edges along the pixel grid) are not blended: the reconstruction is
  the boundary itself.
* **max_search**: a pixel sees at most ``max_search`` pixels along its run each way; an end
  beyond that is cut there and counts as no step. It bounds how far one pixel's weight
  depends on the image (as the searches of GPU versions do); on a line flatter than about
  1/(2·max_search) the blending fades out in the middle of each run.
* A pixel whose weights add up to more than 1 (thin features with edges on several sides)
  has them scaled to sum to 1, so that the result stays a convex combination of neighbours.
"""
from __future__ import annotations

import numbers

import numpy as np

#: edge contrast on x/(1+|x|)-mapped values (see the module doc)
DEFAULT_THRESHOLD = 0.1


def _validate_image(image) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim not in (2, 3):
        raise ValueError(f"image: expected a (H, W) or (H, W, C) array, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"image: expected a floating-point array, got dtype {arr.dtype} "
                         "(convert first, e.g. image.astype(np.float32) / 255)")
    bad = ~np.isfinite(arr)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"image: {int(np.isnan(arr).sum())} NaN and "
                         f"{int(np.isinf(arr).sum())} infinite values (first at index "
                         f"{where}); MLAA needs finite values")
    return arr


def _validate_threshold(threshold) -> float:
    if isinstance(threshold, bool) or not isinstance(threshold, numbers.Real) \
            or not np.isfinite(threshold) or threshold <= 0:
        raise ValueError(f"threshold: expected a finite number > 0 (a contrast of "
                         f"x/(1+|x|)-mapped values, e.g. 0.1), got {threshold!r}")
    return float(threshold)


def _validate_max_search(max_search) -> int:
    if isinstance(max_search, bool) or not isinstance(max_search, numbers.Integral) \
            or max_search < 1:
        raise ValueError(f"max_search: expected an integer >= 1 (pixels), got {max_search!r}")
    return int(max_search)


def _perceptual(image: np.ndarray) -> np.ndarray:
    work = image.astype(np.result_type(image.dtype, np.float32), copy=False)
    return work / (1 + np.abs(work))


def detect_edges(image, threshold: float = DEFAULT_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """Discontinuities between 4-neighbours (step 1 of the module doc).

    Returns ``(horizontal, vertical)`` boolean masks: ``horizontal[y, x]`` (shape (H-1, W))
    marks the horizontal edge segment between pixels (y, x) and (y+1, x); ``vertical[y, x]``
    (shape (H, W-1)) the vertical segment between (y, x) and (y, x+1). An edge is marked where
    some channel of ``x / (1 + |x|)`` differs by more than ``threshold``.
    """
    arr = _validate_image(image)
    threshold = _validate_threshold(threshold)
    mapped = _perceptual(arr)
    if mapped.ndim == 2:
        mapped = mapped[..., None]
    horizontal = (np.abs(mapped[1:] - mapped[:-1]) > threshold).any(axis=-1)
    vertical = (np.abs(mapped[:, 1:] - mapped[:, :-1]) > threshold).any(axis=-1)
    return horizontal, vertical


def _run_bounds(edges: np.ndarray, max_search: int):
    """Per position of ``edges`` (R, N): the first index of its run and one past its last, as
    seen within ``max_search`` pixels, and whether each true end is within that reach."""
    n = edges.shape[1]
    col = np.arange(n)
    start = np.maximum.accumulate(np.where(edges, 0, col + 1), axis=1)
    stop = np.minimum.accumulate(np.where(edges, n, col)[:, ::-1], axis=1)[:, ::-1]
    first = np.maximum(start, col - max_search)
    last = np.minimum(stop, col + max_search + 1)
    return first, last, first == start, last == stop


def _steps(cross: np.ndarray) -> np.ndarray:
    """The orthogonal edges that are one-pixel steps: marked, with the edges just before and
    after them along their own direction unmarked (crossing rule of the module doc)."""
    longer = np.zeros_like(cross)
    longer[1:] |= cross[:-1]
    longer[:-1] |= cross[1:]
    return cross & ~longer


def _end_offsets(steps: np.ndarray, at: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Offset of the reconstructed line at pixel boundary ``at`` of each run end: +½ for a
    step in the row before the boundary, -½ in the row after, 0 for none. ``steps`` is
    padded with a column of no-edges at both borders (border rule)."""
    before = np.take_along_axis(steps[:-1], at, axis=1)
    after = np.take_along_axis(steps[1:], at, axis=1)
    return 0.5 * (before.astype(np.int8) - after) * seen


def _segment_area(x0, x1, at0, h0, at1, h1):
    """Signed area under the line through (at0, h0), (at1, h1), over [x0, x1] (0 where the
    interval is empty); the line never changes sign inside, so this is its area with sign."""
    length = np.maximum(x1 - x0, 0.0)
    span = np.where(at1 > at0, at1 - at0, 1.0)
    mid = 0.5 * (x0 + x1)
    return length * (h0 + (h1 - h0) * (mid - at0) / span)


def _pass_weights(edges: np.ndarray, cross: np.ndarray, max_search: int):
    """Blend weights from the runs of ``edges`` along axis 1 (steps 2 and 3).

    ``edges`` (R, N): edge between pixels (r, c) and (r+1, c); ``cross`` (R+1, N-1): edge
    between (r, c) and (r, c+1). Returns ``(to_next, to_prev)``, both (R, N): the share of
    pixel (r, c) taken from (r+1, c), and of pixel (r+1, c) taken from (r, c).
    """
    first, last, seen_first, seen_last = _run_bounds(edges, max_search)
    padded = np.pad(_steps(cross), ((0, 0), (1, 1)))
    off_first = _end_offsets(padded, first, seen_first)
    off_last = _end_offsets(padded, last, seen_last)
    # Local coordinates: the run spans [0, n], the pixel [x0, x0 + 1]; the line is the segment
    # (0, off_first)-(m, 0) left of the middle m and (m, 0)-(n, off_last) right of it.
    n = (last - first).astype(np.float64)
    x0 = (np.arange(edges.shape[1]) - first).astype(np.float64)
    m = 0.5 * n
    left = _segment_area(x0, np.minimum(x0 + 1, m), 0.0, off_first, m, 0.0)
    right = _segment_area(np.maximum(x0, m), x0 + 1, m, 0.0, n, off_last)
    blended = edges & (n > 1)  # runs of length 1 are not blended (module doc)
    to_next = np.where(blended, np.maximum(left, 0) + np.maximum(right, 0), 0.0)
    to_prev = np.where(blended, np.maximum(-left, 0) + np.maximum(-right, 0), 0.0)
    return to_next, to_prev


def blend_weights(horizontal: np.ndarray, vertical: np.ndarray, max_search: int = 32):
    """The four per-pixel blend weights (H, W, 4) for the neighbours below, above, right and
    left, from edge masks as returned by :func:`detect_edges`."""
    h, w = horizontal.shape[0] + 1, vertical.shape[1] + 1
    # Beyond the image size a larger reach changes nothing; the cap keeps indices in range.
    max_search = min(_validate_max_search(max_search), max(h, w))
    weights = np.zeros((h, w, 4))
    below, above = _pass_weights(horizontal, vertical, max_search)
    right, left = (a.T for a in _pass_weights(vertical.T, horizontal.T, max_search))
    weights[:-1, :, 0] = below
    weights[1:, :, 1] = above
    weights[:, :-1, 2] = right
    weights[:, 1:, 3] = left
    total = weights.sum(axis=-1, keepdims=True)
    return weights / np.maximum(total, 1.0)


def mlaa(image: np.ndarray, threshold: float = DEFAULT_THRESHOLD, max_search: int = 32) -> np.ndarray:
    """Morphological antialiasing of ``image`` (see the module doc for the method and rules).

    image: (H, W) or (H, W, C) floating-point array, linear HDR radiance allowed.
    threshold: edge contrast on ``x / (1 + |x|)``-mapped channel values (> 0, finite).
    max_search: how far, in pixels, each pixel sees along its edge run (>= 1).
    Returns a new array of the same shape and dtype; pixels next to no edge are unchanged
    bit for bit.
    """
    arr = _validate_image(image)
    threshold = _validate_threshold(threshold)
    max_search = _validate_max_search(max_search)
    if arr.size == 0:
        return arr.copy()
    weights = blend_weights(*detect_edges(arr, threshold), max_search)
    work = arr.astype(np.result_type(arr.dtype, np.float32), copy=False)
    pix = work if work.ndim == 3 else work[..., None]
    # Replicated borders: the weight of an outside neighbour is 0, so its value is irrelevant.
    pad = np.pad(pix, ((1, 1), (1, 1), (0, 0)), mode="edge")
    neighbours = (pad[2:, 1:-1], pad[:-2, 1:-1], pad[1:-1, 2:], pad[1:-1, :-2])
    w = weights.astype(work.dtype)
    out = pix * (1 - w.sum(axis=-1, keepdims=True))
    for k, nb in enumerate(neighbours):
        out += w[..., k:k + 1] * nb
    out = np.where(w.any(axis=-1, keepdims=True), out, pix)  # bit for bit, signed zeros too
    return out.reshape(arr.shape).astype(arr.dtype, copy=False)

"""Each block match of the pose refinement aligned on the frames' full-resolution detail.

The block search (`pose_refine.match_cells`) places a match to about a tenth of a block, and its parabola leans
toward where the navigation put it: on a textured floor at 512 x 384 with 4-pixel blocks the matches' median
error is 0.5-1.1 px, and the relative pose fitted to them 0.05-0.72 degrees off where the navigation was
0.06-0.28 degrees off; aligned here, 0.012-0.064 degrees (docs/ranging.md, "Relative pose from the images").
Each match's window of full-resolution pixels around the source cell is aligned in the reference by
Gauss-Newton on its 2-D position with a gain (Lucas and Kanade, 1981, in Baker and Matthews' inverse-
compositional form, 2004; the gain as DSO's affine brightness, Engel et al., 2018, with the offset taken out by
the windows' means): the window's shape in the reference is the block window's prediction (an affine map fitted
to it), so only the position is solved for, and the block match only starts it.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from reefmap.ranging.motion.bilinear import bilinear

__all__ = ["ALIGN_STEPS", "align_matches", "detail_image", "window_offsets", "window_shapes"]

ALIGN_STEPS = 10
"""Gauss-Newton steps of one alignment at most (it stops once a step moves less than a hundredth of a pixel)."""


def detail_image(image: NDArray, sd_px: float) -> NDArray[np.float32]:
    """(H, W) float32 grey value (mean of R, G, B in [0, 1]) of an (H, W, 3) uint8 image less its Gaussian blur
    of `sd_px` pixels (SciPy's `gaussian_filter` with `truncate=3`, `mode="nearest"`, compiled here: every frame
    pays it, 2 ms on a 512 x 384 frame where SciPy's takes 7): what the alignment matches
    (`PoseRefineConfig.align_detail_sd_px`).

    Raises:
        ValueError: not an (H, W, 3) uint8 image, or a `sd_px` that is not > 0.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8, got shape {img.shape} dtype {img.dtype}")
    if not (math.isfinite(sd_px) and sd_px > 0):
        raise ValueError(f"detail_image: sd_px must be > 0, got {sd_px}")
    grey = img[..., 0].astype(np.float32)
    grey += img[..., 1]
    grey += img[..., 2]
    grey *= np.float32(1.0 / (3.0 * 255.0))
    radius = int(3.0 * sd_px + 0.5)
    steps = np.arange(-radius, radius + 1, dtype=np.float64)
    taps = np.exp(-0.5 * (steps / sd_px) ** 2)
    taps = (taps / taps.sum()).astype(np.float32)
    # both passes along columns, whose inner loop runs over contiguous pixels (vector code): the rows' through
    # the transpose
    across = _blur_columns(np.ascontiguousarray(grey.T), taps)
    blurred = _blur_columns(np.ascontiguousarray(across.T), taps)
    return grey - blurred


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _blur_columns(image, taps):  # pragma: no cover - compiled
    """Each column convolved with the symmetric `taps`, the edge pixels repeated beyond the border."""
    h, w = image.shape
    radius = len(taps) // 2
    out = np.empty_like(image)
    for r in numba.prange(h):
        for c in range(w):
            out[r, c] = 0.0
        for t in range(len(taps)):
            source = min(max(r + t - radius, 0), h - 1)
            for c in range(w):
                out[r, c] += taps[t] * image[source, c]
    return out


def window_offsets(half: int) -> NDArray[np.float64]:
    """((2 half + 1)^2, 2) the (column, row) offsets of a square window's cells from its centre, row-major."""
    steps = np.arange(-half, half + 1, dtype=np.float64)
    return np.stack(np.meshgrid(steps, steps, indexing="xy"), axis=-1).reshape(-1, 2)


def window_shapes(predicted_blocks: NDArray, half: int) -> NDArray[np.float64]:
    """(N, 2, 2) the affine map from a source window's offsets to the reference's, fitted (least squares) to the
    prediction of each cell's `2 half + 1` square block window.

    Args:
        predicted_blocks: (N, (2 half + 1)^2, 2) where each block of the window lands in the reference (row-major
            window order, column then row), blocks.
        half: the block window's half side.

    Raises:
        ValueError: a prediction of another shape.
    """
    p = np.asarray(predicted_blocks, dtype=np.float64)
    side = 2 * half + 1
    if p.ndim != 3 or p.shape[1:] != (side * side, 2):
        raise ValueError(f"window_shapes: expected (N, {side * side}, 2) predictions, got {p.shape}")
    offsets = window_offsets(half)
    # the window's offsets are symmetric, so their normal matrix is the identity times this
    spread = float(np.sum(offsets[:, 0] ** 2))
    moved = p - p[:, side * side // 2][:, None, :]
    return np.einsum("nki,kj->nij", moved, offsets) / spread


def align_matches(
    reference: NDArray,
    source: NDArray,
    source_uv: NDArray,
    start_uv: NDArray,
    shapes: NDArray,
    half_px: int,
    min_score: float,
    max_move_px: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """((M, 2) the source pixels aligned, (M, 2) their aligned positions in the reference), full-image (column,
    row); NaN where an alignment failed. The source window is centred on the pixel nearest each cell's centre
    (its values as they are: an interpolated source window is blurred differently from the reference's, and the
    difference leans the alignment), and its block match moved by the shape to that pixel.

    Args:
        reference, source: (H, W) full-resolution detail images (`detail_image`) of the two frames.
        source_uv: (M, 2) the source cells' centres, pixels.
        start_uv: (M, 2) their block matches in the reference, pixels.
        shapes: (M, 2, 2) each window's affine shape in the reference (`window_shapes`).
        half_px: the aligned window's half side, pixels.
        min_score: least NCC of an aligned window.
        max_move_px: the farthest an alignment may move from its block match, pixels.

    A match fails where its window leaves either image, its Hessian is singular (a blank or one-directional
    window), it moves farther than `max_move_px` or its final NCC is below `min_score`.

    Raises:
        ValueError: images of different shapes, positions and shapes that do not agree, or a non-finite one.
    """
    ref = np.ascontiguousarray(reference, dtype=np.float32)
    src = np.ascontiguousarray(source, dtype=np.float32)
    if ref.ndim != 2 or ref.shape != src.shape:
        raise ValueError(f"align_matches: need two images of one shape, got {ref.shape} and {src.shape}")
    suv = np.ascontiguousarray(source_uv, dtype=np.float64).reshape(-1, 2)
    start = np.ascontiguousarray(start_uv, dtype=np.float64).reshape(-1, 2)
    a = np.ascontiguousarray(shapes, dtype=np.float64).reshape(-1, 2, 2)
    if not (len(suv) == len(start) == len(a)):
        raise ValueError(f"align_matches: {len(suv)} cells, {len(start)} matches and {len(a)} shapes")
    if not (np.isfinite(suv).all() and np.isfinite(start).all() and np.isfinite(a).all()):
        raise ValueError("align_matches: cells, matches and shapes must be finite")
    pixel = np.rint(suv)
    start = start + np.einsum("nij,nj->ni", a, pixel - suv)
    return pixel, _align(
        ref,
        src,
        pixel,
        start,
        a,
        int(half_px),
        float(min_score),
        float(max_move_px),
    )


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _align(ref, src, source_px, start, shapes, half, min_score, max_move):  # pragma: no cover - compiled
    """Inverse-compositional Gauss-Newton (Baker and Matthews, 2004) on each window's position: the
    linearisation is the source window's own gradients carried into the reference by the window's shape (the
    reference window matches the source's there), so the Hessian is fixed and each step samples the reference
    once per pixel."""
    h, w = ref.shape
    m = source_px.shape[0]
    n = (2 * half + 1) ** 2
    out = np.full((m, 2), np.nan)
    for i in numba.prange(m):
        c, r = int(source_px[i, 0]), int(source_px[i, 1])
        if c - half - 1 < 0 or r - half - 1 < 0 or c + half + 1 > w - 1 or r + half + 1 > h - 1:
            continue
        a00, a01, a10, a11 = shapes[i, 0, 0], shapes[i, 0, 1], shapes[i, 1, 0], shapes[i, 1, 1]
        det_a = a00 * a11 - a01 * a10
        if not abs(det_a) > 1e-6:
            continue
        patch = np.empty(n)
        ju = np.empty(n)
        jv = np.empty(n)
        du = np.empty(n)
        dv = np.empty(n)
        k = 0
        for y in range(-half, half + 1):
            for x in range(-half, half + 1):
                patch[k] = src[r + y, c + x]
                gx = 0.5 * (src[r + y, c + x + 1] - src[r + y, c + x - 1])
                gy = 0.5 * (src[r + y + 1, c + x] - src[r + y - 1, c + x])
                # the reference's gradient where it matches: the inverse transpose of the shape on the source's
                ju[k] = (a11 * gx - a10 * gy) / det_a
                jv[k] = (-a01 * gx + a00 * gy) / det_a
                du[k] = a00 * x + a01 * y
                dv[k] = a10 * x + a11 * y
                k += 1
        patch -= patch.mean()
        ju -= ju.mean()
        jv -= jv.mean()
        norm_p = math.sqrt(np.sum(patch * patch))
        huu = np.sum(ju * ju)
        huv = np.sum(ju * jv)
        hvv = np.sum(jv * jv)
        det = huu * hvv - huv * huv
        if norm_p < 1e-12 or not det > 1e-6 * (huu + hvv) ** 2:
            continue
        lo_u, hi_u, lo_v, hi_v = du.min(), du.max(), dv.min(), dv.max()
        pu, pv = start[i, 0], start[i, 1]
        values = np.empty(n)
        ok = True
        score = -1.0
        for taken in range(ALIGN_STEPS + 1):
            if pu + lo_u < 0 or pv + lo_v < 0 or pu + hi_u > w - 1 or pv + hi_v > h - 1:
                ok = False
                break
            for k in range(n):
                values[k] = bilinear(ref, pu + du[k], pv + dv[k])
            values -= values.mean()
            norm_r = math.sqrt(np.sum(values * values))
            if norm_r < 1e-12:
                ok = False
                break
            score = np.sum(patch * values) / (norm_p * norm_r)
            if taken == ALIGN_STEPS:
                break  # out of steps: the position returned is the one just scored
            # the gain that best maps the reference window onto the source's, then one step of its position
            gain = np.sum(patch * values) / (norm_r * norm_r)
            ru = 0.0
            rv = 0.0
            for k in range(n):
                residual = gain * values[k] - patch[k]
                ru += ju[k] * residual
                rv += jv[k] * residual
            step_u = min(max(-(hvv * ru - huv * rv) / det, -1.0), 1.0)
            step_v = min(max(-(huu * rv - huv * ru) / det, -1.0), 1.0)
            if abs(step_u) < 0.01 and abs(step_v) < 0.01:
                break
            pu += step_u
            pv += step_v
        if not ok or score < min_score:
            continue
        if (pu - start[i, 0]) ** 2 + (pv - start[i, 1]) ** 2 > max_move * max_move:
            continue
        out[i, 0] = pu
        out[i, 1] = pv
    return out

"""Range from the camera's own motion: a plane sweep of one frame against earlier frames of the stream.

A single image gives a range network only appearance and layout, and every network trained for reefmap draws
its class edges as nearly straight bands over a swell (docs/experiments.md). The
image stream holds a cue none of them uses: the vehicle moves between frames, and with the relative pose of two
frames known a floor point's range fixes where it reappears in the other frame (motion parallax, the geometry
of two-view stereo with the baseline the motion gives; Collins' plane sweep, CVPR 1996, here with fronto-
parallel spheres: one hypothesis = one range along every reference ray).

For each reference pixel (on a grid `downsample` times coarser than the image) and each range hypothesis r
(spaced evenly in inverse range between `min_range_m` and `max_range_m`): the point r * ray is carried into each
source frame with `source_from_reference`, projected with the calibrated camera (distortion included), and the
source's grey image sampled there (bilinear). The match score is the normalised cross-correlation (NCC) of the
`window_px` window around the pixel in the reference and the warped source, which ignores a gain and offset of
brightness between the frames (the vehicle's lamps move with it); it is averaged over the sources, -1 where a
source does not see the point. A pixel's range is the best hypothesis, refined by a parabola through its score
and its two neighbours' (in inverse range); it is kept only where the best score reaches `min_score`, the best
is not the first or last hypothesis (the range may lie outside the sweep) and the reference window has texture
(`min_texture`, the variance of its grey values): on a blank patch every hypothesis matches.

The motion sensor (`reefmap.pipeline.motion_sensor`, the default mode of the pipeline) turns these ranges into
height measurements; `reefmap evaluate motion-stereo` scores them against a sequence's true ranges, with the true
and the estimated poses (docs/ranging.md, "Range from motion").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import map_coordinates, uniform_filter

from reefmap.config import require_count
from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.sweep_kernel import cell_scores

__all__ = [
    "MotionStereoConfig",
    "SweepResult",
    "block_rays",
    "grey_blocks",
    "plane_sweep",
    "range_errors_by_band",
    "sweep_blocks",
    "sweep_scores",
    "sweep_scores_reference",
    "window_ncc",
]


@dataclass(frozen=True)
class MotionStereoConfig:
    """Plane-sweep settings."""

    lags_frames: tuple[int, ...] = (3, 6)
    """Source frames, in frames before the reference (at 5 Hz and 0.4 m/s: 0.24 and 0.48 m of motion).
    Longer lags give more parallax but more change of light between the frames."""
    downsample: int = 2
    """Reference grid and images at 1 / downsample of the image size (block means of the grey image)."""
    min_range_m: float = 0.5
    """Nearest range hypothesis, metres."""
    max_range_m: float = 7.0
    """Farthest range hypothesis, metres."""
    hypotheses: int = 64
    """Number of range hypotheses (evenly spaced in inverse range)."""
    window_px: int = 5
    """Side of the NCC window, in grid cells (odd). A wider window matches more surely but carries a crest's
    range onto the floor behind it (on sim2 a 7-cell window put the map up to 0.13 m high behind a crest)."""
    min_score: float = 0.9
    """Least mean NCC of a kept range."""
    min_texture: float = 1e-5
    """Least variance of the reference window's grey values (images in [0, 1]) of a kept range."""

    def __post_init__(self) -> None:
        if not self.lags_frames or any(int(lag) != lag or lag < 1 for lag in self.lags_frames):
            raise ValueError(f"lags_frames: need one or more positive whole numbers, got {self.lags_frames}")
        if len(set(self.lags_frames)) != len(self.lags_frames):
            raise ValueError(f"lags_frames: repeated lag in {self.lags_frames}")
        require_count("downsample", self.downsample, 1)
        require_count("hypotheses", self.hypotheses, 3)
        require_count("window_px", self.window_px, 3)
        if not (0 < self.min_range_m < self.max_range_m < np.inf):
            raise ValueError(
                f"min_range_m, max_range_m: need 0 < min < max < inf, got {self.min_range_m}, {self.max_range_m}"
            )
        if self.window_px % 2 == 0:
            raise ValueError(f"window_px: must be odd and >= 3, got {self.window_px}")
        if not (-1.0 <= self.min_score <= 1.0):
            raise ValueError(f"min_score: must lie in [-1, 1], got {self.min_score}")
        if not (np.isfinite(self.min_texture) and self.min_texture >= 0):
            raise ValueError(f"min_texture: must be finite and >= 0, got {self.min_texture}")

    @property
    def hypotheses_m(self) -> NDArray[np.float64]:
        """(hypotheses,) ranges, metres, nearest first, evenly spaced in inverse range."""
        return 1.0 / np.linspace(1.0 / self.min_range_m, 1.0 / self.max_range_m, self.hypotheses)


@dataclass(frozen=True)
class SweepResult:
    """The plane sweep of one reference frame, on the grid of `downsample`-pixel blocks.

    Attributes:
        range_m: (h, w) float64 range along the block centre's ray, metres; NaN where not kept.
        score: (h, w) float64 best mean NCC over the hypotheses.
        pixels_uv: (h, w, 2) float64 full-image (column, row) of each block centre.
    """

    range_m: NDArray[np.float64]
    score: NDArray[np.float64]
    pixels_uv: NDArray[np.float64]


def grey_blocks(image: NDArray, downsample: int) -> NDArray[np.float64]:
    """(H / s, W / s) float64 block means of an (H, W, 3) uint8 image's grey value (mean of R, G, B) in [0, 1].

    Raises:
        ValueError: not an (H, W, 3) uint8 image, or a size not divisible by `downsample`.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8, got shape {img.shape} dtype {img.dtype}")
    h, w, _ = img.shape
    s = int(downsample)
    if h % s or w % s:
        raise ValueError(f"image: size {w}x{h} is not divisible by downsample {s}")
    # integer sums (exact), one division: a third of the float path's time on a 512x384 frame
    sums = img.reshape(h // s, s, w // s, s, 3).sum(axis=(1, 3, 4), dtype=np.int64)
    return sums / (3.0 * 255.0 * s * s)


def window_ncc(reference: NDArray, source: NDArray, window_px: int) -> tuple[NDArray, NDArray]:
    """Normalised cross-correlation of every `window_px` x `window_px` window of two equal-size grey images.

    Returns:
        (ncc, reference_variance), each (h, w) float64; ncc in [-1, 1] (0 where either window is blank).

    Raises:
        ValueError: images of different shapes or not 2-D.
    """
    ref = np.asarray(reference, dtype=np.float64)
    src = np.asarray(source, dtype=np.float64)
    if ref.ndim != 2 or ref.shape != src.shape:
        raise ValueError(f"window_ncc: need two 2-D images of one shape, got {ref.shape} and {src.shape}")
    mean_r = uniform_filter(ref, window_px, mode="nearest")
    mean_s = uniform_filter(src, window_px, mode="nearest")
    var_r = np.maximum(uniform_filter(ref * ref, window_px, mode="nearest") - mean_r**2, 0.0)
    var_s = np.maximum(uniform_filter(src * src, window_px, mode="nearest") - mean_s**2, 0.0)
    cov = uniform_filter(ref * src, window_px, mode="nearest") - mean_r * mean_s
    denom = np.sqrt(var_r * var_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        ncc = np.where(denom > 1e-12, cov / denom, 0.0)
    return np.clip(ncc, -1.0, 1.0), var_r


def sweep_scores_reference(
    reference: NDArray,
    sources: Sequence[NDArray],
    source_from_reference: Sequence[Transform],
    rays: NDArray,
    hypotheses_m: NDArray,
    camera: PinholeCamera,
    downsample: int,
    window_px: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The sweep's scores on every block, written plainly (the reference for the compiled kernel
    `reefmap.ranging.motion.sweep_kernel.cell_scores`).

    Args:
        reference: (h, w) grey blocks of the reference frame.
        sources: (h, w) grey blocks of each source frame.
        source_from_reference: one transform per source.
        rays: (h, w, 3) unit rays of the block centres, reference sensor frame.
        hypotheses_m: (K,) ranges.
        camera: the full-size camera (projection with distortion).
        downsample: block size in pixels.
        window_px: NCC window side, in blocks.

    Returns:
        (scores (S, K, h, w): each source's NCC, -1 where it does not see the point;
        reference_variance (h, w): the reference windows' grey variance).
    """
    h, w = reference.shape
    s = downsample
    flat_rays = rays.reshape(-1, 3)
    scores = np.empty((len(sources), len(hypotheses_m), h, w))
    variance_ref = np.zeros((h, w))
    for n, (src, transform) in enumerate(zip(sources, source_from_reference, strict=True)):
        for k, range_m in enumerate(hypotheses_m):
            uv = camera.project(transform.apply(flat_rays * range_m))
            # full-image pixel -> block grid coordinate
            gu = (uv[:, 0] - (s - 1) / 2.0) / s
            gv = (uv[:, 1] - (s - 1) / 2.0) / s
            seen = np.isfinite(gu) & np.isfinite(gv) & (gu >= 0) & (gu <= w - 1) & (gv >= 0) & (gv <= h - 1)
            warped = map_coordinates(
                src, [np.where(seen, gv, 0.0), np.where(seen, gu, 0.0)], order=1, mode="nearest"
            ).reshape(h, w)
            ncc, variance_ref = window_ncc(reference, warped, window_px)
            scores[n, k] = np.where(seen.reshape(h, w), ncc, -1.0)
    return scores, variance_ref


def sweep_scores(
    reference_grey: NDArray,
    source_greys: Sequence[NDArray],
    source_from_reference: Sequence[Transform],
    rays: NDArray,
    hypotheses_m: NDArray,
    camera: PinholeCamera,
    config: MotionStereoConfig,
    *,
    stride: int = 1,
    reference_kernel: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Every cell's whole score curve against each source on its own (the range posterior's evidence).

    Args:
        reference_grey: (h, w) grey blocks of the reference frame.
        source_greys: (h, w) grey blocks of each source frame.
        source_from_reference: one transform per source.
        rays: (h, w, 3) unit rays of the block centres (`block_rays`).
        hypotheses_m: (K,) ranges.
        camera: the full-size camera.
        config: `downsample` and `window_px`.
        stride: the cells scored are every stride-th block in both directions from block (0, 0); each cell's
            window still reads every block around it.
        reference_kernel: score with `sweep_scores_reference` instead of the compiled kernel; for tests.

    Returns:
        (scores (S, K, hc, wc): NCC of each source at each cell, -1 where it does not see the point;
        (hc, wc) the reference windows' grey variance), with hc, wc = ceil(h / stride), ceil(w / stride).

    Raises:
        ValueError: no sources, a count mismatch, blocks not of the rays' grid, a grid under 2 x 2 blocks,
            or a stride under 1.
    """
    if not source_greys or len(source_greys) != len(source_from_reference):
        raise ValueError(
            f"sweep_scores: need one transform per source, got {len(source_greys)} and {len(source_from_reference)}"
        )
    h, w = np.shape(rays)[:2]
    if h < 2 or w < 2:
        raise ValueError(f"rays: need a block grid of at least 2 x 2, got {w}x{h}")
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride: must be a whole number >= 1, got {stride}")
    for name, grey in [("reference_grey", reference_grey)] + [
        (f"source_greys[{i}]", g) for i, g in enumerate(source_greys)
    ]:
        if np.shape(grey) != (h, w):
            raise ValueError(f"{name}: expected shape {(h, w)} (the block grid), got {np.shape(grey)}")
    if reference_kernel:
        scores, variance = sweep_scores_reference(
            np.asarray(reference_grey, dtype=np.float64),
            [np.asarray(g, dtype=np.float64) for g in source_greys],
            source_from_reference,
            rays,
            hypotheses_m,
            camera,
            config.downsample,
            config.window_px,
        )
        return scores[:, :, ::stride, ::stride], variance[::stride, ::stride]
    flat = np.asarray(rays, dtype=np.float64).reshape(-1, 3)
    # a point r * ray lands at r * (R ray) + t in a source: R ray is computed once per source
    rotated = np.stack([(t.rotation @ flat.T).reshape(3, h, w) for t in source_from_reference])
    translations = np.stack([t.translation_m for t in source_from_reference])
    s = float(config.downsample)
    offset = (s - 1.0) / 2.0
    intrinsics = np.array(
        [camera.fx_px / s, camera.fy_px / s, (camera.cx_px - offset) / s, (camera.cy_px - offset) / s]
    )
    return cell_scores(
        np.asarray(reference_grey, dtype=np.float64),
        np.stack(source_greys),
        rotated,
        translations,
        hypotheses_m,
        intrinsics,
        np.asarray(camera.distortion, dtype=np.float64),
        config.window_px // 2,
        int(stride),
    )


def block_rays(camera: PinholeCamera, downsample: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The block grid of a camera: ((h, w, 2) full-image (column, row) of each block centre, (h, w, 3) unit
    rays through them in the sensor frame). Pixel centres are at integers, so block (0, 0) of 2 x 2 pixels is
    centred at (0.5, 0.5).

    Raises:
        ValueError: a camera size not divisible by `downsample`.
    """
    s = int(downsample)
    if camera.height_px % s or camera.width_px % s:
        raise ValueError(f"camera: size {camera.width_px}x{camera.height_px} is not divisible by downsample {s}")
    h, w = camera.height_px // s, camera.width_px // s
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pixels_uv = np.stack([u * s + (s - 1) / 2.0, v * s + (s - 1) / 2.0], axis=-1)
    return pixels_uv, camera.rays(pixels_uv.reshape(-1, 2)).reshape(h, w, 3)


def plane_sweep(
    reference_image: NDArray,
    source_images: Sequence[NDArray],
    source_from_reference: Sequence[Transform],
    camera: PinholeCamera,
    config: MotionStereoConfig | None = None,
    *,
    active: NDArray[np.bool_] | None = None,
    reference_kernel: bool = False,
) -> SweepResult:
    """Range of each reference block from its match in the source frames (module docstring).

    Args:
        reference_image: (H, W, 3) uint8, the frame whose ranges are wanted.
        source_images: (H, W, 3) uint8 earlier (or later) frames of the same camera.
        source_from_reference: for each source, the transform taking points from the reference camera's sensor
            frame into the source camera's sensor frame (`(map_from_sensor_source).inverse() @
            map_from_sensor_reference`).
        camera: the calibrated camera, H x W.
        config: sweep settings (default `MotionStereoConfig()`; its lags are not used here).
        active: (H / downsample, W / downsample) bool, the blocks to range (default: all); the others get no
            range and a score of -1 (the gated motion sensor skips blocks its classes would veto).
        reference_kernel: score with `sweep_scores_reference` (NumPy and SciPy, slow) instead of the compiled
            kernel; for tests.

    Returns:
        `SweepResult` on the (H / downsample, W / downsample) grid.

    Raises:
        ValueError: no sources, a count mismatch, images not (H, W, 3) uint8 of the camera's size, a
            transform that is not a `Transform`, or an `active` mask of the wrong shape.
    """
    cfg = config or MotionStereoConfig()
    size = (camera.height_px, camera.width_px, 3)
    for name, image in [("reference_image", reference_image)] + [
        (f"source_images[{i}]", im) for i, im in enumerate(source_images)
    ]:
        if np.shape(image) != size:
            raise ValueError(f"{name}: expected shape {size} (the camera's size), got {np.shape(image)}")
    return sweep_blocks(
        grey_blocks(reference_image, cfg.downsample),
        [grey_blocks(im, cfg.downsample) for im in source_images],
        source_from_reference,
        camera,
        cfg,
        active=active,
        reference_kernel=reference_kernel,
    )


def sweep_blocks(
    reference_grey: NDArray,
    source_greys: Sequence[NDArray],
    source_from_reference: Sequence[Transform],
    camera: PinholeCamera,
    config: MotionStereoConfig | None = None,
    *,
    active: NDArray[np.bool_] | None = None,
    grid: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    reference_kernel: bool = False,
) -> SweepResult:
    """`plane_sweep` on grey blocks already made (`grey_blocks`), for a stream that keeps them.

    Args:
        reference_grey, source_greys: (H / downsample, W / downsample) grey blocks in [0, 1].
        source_from_reference, camera, config, active, reference_kernel: as `plane_sweep`.
        grid: `block_rays(camera, downsample)`, when kept by the caller (computed here otherwise).

    Raises:
        ValueError: no sources, a count mismatch, blocks not of the grid's shape, a transform that is not a
            `Transform`, or an `active` mask of the wrong shape.
    """
    cfg = config or MotionStereoConfig()
    if not source_greys:
        raise ValueError("plane_sweep: no source images")
    if len(source_greys) != len(source_from_reference):
        raise ValueError(f"plane_sweep: {len(source_greys)} source images but {len(source_from_reference)} transforms")
    for i, transform in enumerate(source_from_reference):
        if not isinstance(transform, Transform):
            raise ValueError(f"source_from_reference[{i}]: expected a Transform, got {type(transform).__name__}")
    pixels_uv, rays = grid if grid is not None else block_rays(camera, cfg.downsample)
    h, w = rays.shape[:2]
    for name, grey in [("reference_grey", reference_grey)] + [
        (f"source_greys[{i}]", g) for i, g in enumerate(source_greys)
    ]:
        if np.shape(grey) != (h, w):
            raise ValueError(f"{name}: expected shape {(h, w)} (the block grid), got {np.shape(grey)}")
    mask = np.ones((h, w), dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if mask.shape != (h, w):
        raise ValueError(f"active: expected shape {(h, w)} (the block grid), got {mask.shape}")
    hypotheses = cfg.hypotheses_m
    if not mask.any():
        scores, variance_ref = np.full((len(hypotheses), h, w), -1.0), np.zeros((h, w))
    else:
        per_source, variance_ref = sweep_scores(
            reference_grey,
            source_greys,
            source_from_reference,
            rays,
            hypotheses,
            camera,
            cfg,
            reference_kernel=reference_kernel,
        )
        scores = np.where(mask, per_source.mean(axis=0), -1.0)
    inverse = 1.0 / hypotheses
    best, best_score, inverse_best = _best_hypotheses(scores, inverse)
    inner = (best > 0) & (best < len(hypotheses) - 1)
    keep = inner & (best_score >= cfg.min_score) & (variance_ref >= cfg.min_texture)
    range_m = np.where(keep, 1.0 / inverse_best, np.nan)
    return SweepResult(range_m=range_m, score=best_score, pixels_uv=pixels_uv)


@numba.njit(cache=True, error_model="numpy")
def _best_hypotheses(scores, inverse):  # pragma: no cover - compiled
    """Per block: the best hypothesis (first maximum, as np.argmax), its score, and its inverse range refined
    by a parabola through it and its two neighbours (on the inverse-range axis, where the hypotheses are evenly
    spaced; the offset is clipped to half a step, and 0 where the parabola does not open downward)."""
    k_count, h, w = scores.shape
    best = np.empty((h, w), dtype=np.int64)
    best_score = np.empty((h, w))
    refined = np.empty((h, w))
    step = inverse[1] - inverse[0]
    for r in range(h):
        for c in range(w):
            b = 0
            top = scores[0, r, c]
            for k in range(1, k_count):
                if scores[k, r, c] > top:
                    top = scores[k, r, c]
                    b = k
            best[r, c] = b
            best_score[r, c] = top
            m = min(max(b, 1), k_count - 2)
            left, mid, right = scores[m - 1, r, c], scores[m, r, c], scores[m + 1, r, c]
            curvature = left - 2.0 * mid + right
            offset = 0.5 * (left - right) / curvature if curvature < 0 else 0.0
            refined[r, c] = inverse[m] + min(max(offset, -0.5), 0.5) * step
    return best, best_score, refined


def range_errors_by_band(
    range_m: NDArray, true_range_m: NDArray, bands_m: Sequence[float] = (0.45, 2.0, 3.0, 4.0, 6.0)
) -> dict[str, dict]:
    """Errors of estimated ranges against true ones, per band of true range.

    Args:
        range_m: (...) estimated ranges, metres, NaN where there is no estimate.
        true_range_m: (...) true ranges of the same pixels, metres (non-finite: no truth, not counted).
        bands_m: increasing band edges; band i is [bands_m[i], bands_m[i + 1]).

    Returns:
        {"a-b": {"pixels", "kept_share", "median_abs_error_m", "within_0p1m_share", "bias_m"}} per band,
        None for the error figures of a band without kept pixels.

    Raises:
        ValueError: shapes differ, or the band edges are not increasing.
    """
    est = np.asarray(range_m, dtype=np.float64)
    truth = np.asarray(true_range_m, dtype=np.float64)
    if est.shape != truth.shape:
        raise ValueError(f"range_errors_by_band: shapes differ: {est.shape} and {truth.shape}")
    edges = np.asarray(bands_m, dtype=np.float64)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"range_errors_by_band: band edges must increase, got {list(bands_m)}")
    out: dict[str, dict] = {}
    for lo, hi in pairwise(edges):
        in_band = np.isfinite(truth) & (truth >= lo) & (truth < hi)
        kept = in_band & np.isfinite(est)
        err = est[kept] - truth[kept]
        n = int(in_band.sum())
        out[f"{lo:g}-{hi:g}"] = {
            "pixels": n,
            "kept_share": round(float(kept.sum()) / n, 4) if n else None,
            "median_abs_error_m": round(float(np.median(np.abs(err))), 4) if len(err) else None,
            "within_0p1m_share": round(float(np.mean(np.abs(err) < 0.1)), 4) if len(err) else None,
            "bias_m": round(float(np.mean(err)), 4) if len(err) else None,
        }
    return out

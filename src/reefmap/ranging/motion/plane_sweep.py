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

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform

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
        if self.downsample < 1:
            raise ValueError(f"downsample: must be >= 1, got {self.downsample}")
        if not (0 < self.min_range_m < self.max_range_m < np.inf):
            raise ValueError(
                f"min_range_m, max_range_m: need 0 < min < max < inf, got {self.min_range_m}, {self.max_range_m}"
            )
        if self.hypotheses < 3:
            raise ValueError(f"hypotheses: need at least 3, got {self.hypotheses}")
        if self.window_px < 3 or self.window_px % 2 == 0:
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
    active: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The sweep's scores, written plainly (the reference for the compiled kernel `plane_sweep` uses).

    Args:
        reference: (h, w) grey blocks of the reference frame.
        sources: (h, w) grey blocks of each source frame.
        source_from_reference: one transform per source.
        rays: (h, w, 3) unit rays of the block centres, reference sensor frame.
        hypotheses_m: (K,) ranges.
        camera: the full-size camera (projection with distortion).
        downsample: block size in pixels.
        window_px: NCC window side, in blocks.
        active: (h, w) bool, the blocks to score (-1 elsewhere).

    Returns:
        (scores (K, h, w): mean NCC over the sources, -1 from a source that does not see the point;
        reference_variance (h, w): the reference windows' grey variance).
    """
    h, w = reference.shape
    s = downsample
    flat_rays = rays.reshape(-1, 3)
    scores = np.empty((len(hypotheses_m), h, w))
    variance_ref = np.zeros((h, w))
    for k, range_m in enumerate(hypotheses_m):
        total = np.zeros((h, w))
        for src, transform in zip(sources, source_from_reference, strict=True):
            uv = camera.project(transform.apply(flat_rays * range_m))
            # full-image pixel -> block grid coordinate
            gu = (uv[:, 0] - (s - 1) / 2.0) / s
            gv = (uv[:, 1] - (s - 1) / 2.0) / s
            seen = np.isfinite(gu) & np.isfinite(gv) & (gu >= 0) & (gu <= w - 1) & (gv >= 0) & (gv <= h - 1)
            warped = map_coordinates(
                src, [np.where(seen, gv, 0.0), np.where(seen, gu, 0.0)], order=1, mode="nearest"
            ).reshape(h, w)
            ncc, variance_ref = window_ncc(reference, warped, window_px)
            total += np.where(seen.reshape(h, w), ncc, -1.0)
        scores[k] = np.where(active, total / len(sources), -1.0)
    return scores, variance_ref


def _sweep_scores_fast(
    reference: NDArray,
    sources: Sequence[NDArray],
    source_from_reference: Sequence[Transform],
    rays: NDArray,
    hypotheses_m: NDArray,
    camera: PinholeCamera,
    downsample: int,
    window_px: int,
    active: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`sweep_scores_reference`, compiled (same arguments and results, to rounding)."""
    flat = rays.reshape(-1, 3)
    # A point r * ray lands at r * (R ray) + t in a source: R ray is computed once per source.
    rotated = np.stack([(flat @ t.rotation.T).reshape(rays.shape) for t in source_from_reference])
    translations = np.stack([t.translation_m for t in source_from_reference]).astype(np.float64)
    intrinsics = np.array([camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px], dtype=np.float64)
    ref = np.ascontiguousarray(reference, dtype=np.float64)
    half = window_px // 2
    rows = np.flatnonzero(active.any(axis=1))
    if len(rows) == 0:
        return np.full((len(hypotheses_m), *active.shape), -1.0), np.zeros(active.shape)
    r_lo, r_hi = int(rows[0]), int(rows[-1])
    # an active block's window reads the warped source within `half` blocks of it
    needed = _box_mean(active.astype(np.float64), half) > 0
    mean_r = _box_mean(ref, half)
    var_r = np.maximum(_box_mean(ref * ref, half) - mean_r * mean_r, 0.0)
    scores = _sweep_kernel(
        ref,
        mean_r,
        var_r,
        np.ascontiguousarray(np.stack(sources), dtype=np.float64),
        np.ascontiguousarray(rotated, dtype=np.float64),
        translations,
        np.ascontiguousarray(hypotheses_m, dtype=np.float64),
        intrinsics,
        np.asarray(camera.distortion, dtype=np.float64),
        float(downsample),
        half,
        np.ascontiguousarray(active, dtype=np.bool_),
        np.ascontiguousarray(needed, dtype=np.bool_),
        r_lo,
        r_hi,
    )
    return scores, var_r


@numba.njit(cache=True, error_model="numpy")
def _box_mean(image: NDArray, half: int) -> NDArray:  # pragma: no cover - compiled
    """Mean over (2 half + 1)^2 windows with edge replication (scipy's uniform_filter, mode "nearest")."""
    out = np.empty(image.shape)
    _box_mean_rows(image, half, 0, image.shape[0] - 1, out)
    return out


@numba.njit(cache=True, error_model="numpy")
def _warp(src, rotated, translation, range_m, intrinsics, distortion, s, needed, warped, seen):  # pragma: no cover
    """Sample `src` where each needed block's point at `range_m` lands (bilinear, as map_coordinates' order 1);
    unseen points sample the grid's origin, as the reference does; blocks not needed get 0."""
    h, w = warped.shape
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    k1, k2, p1, p2, k3 = distortion[0], distortion[1], distortion[2], distortion[3], distortion[4]
    offset = (s - 1.0) / 2.0
    for r in range(h):
        for c in range(w):
            if not needed[r, c]:
                warped[r, c] = 0.0
                seen[r, c] = False
                continue
            px = range_m * rotated[r, c, 0] + translation[0]
            py = range_m * rotated[r, c, 1] + translation[1]
            pz = range_m * rotated[r, c, 2] + translation[2]
            gu = 0.0
            gv = 0.0
            ok = pz > 0
            if ok:
                xn = px / pz
                yn = py / pz
                r2 = xn * xn + yn * yn
                radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
                yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
                gu = (fx * xd + cx - offset) / s
                gv = (fy * yd + cy - offset) / s
                ok = gu >= 0 and gu <= w - 1 and gv >= 0 and gv <= h - 1
            if not ok:
                gu = 0.0
                gv = 0.0
            seen[r, c] = ok
            u0 = min(int(np.floor(gu)), w - 1)
            v0 = min(int(np.floor(gv)), h - 1)
            u1 = min(u0 + 1, w - 1)
            v1 = min(v0 + 1, h - 1)
            fu = gu - u0
            fv = gv - v0
            warped[r, c] = (1.0 - fv) * ((1.0 - fu) * src[v0, u0] + fu * src[v0, u1]) + fv * (
                (1.0 - fu) * src[v1, u0] + fu * src[v1, u1]
            )


@numba.njit(cache=True, error_model="numpy")
def _score_hypothesis(
    out,
    reference,
    mean_r,
    var_r,
    sources,
    rotated,
    translations,
    range_m,
    intrinsics,
    distortion,
    s,
    half,
    active,
    needed,
    r_lo,
    r_hi,
):  # pragma: no cover - compiled
    """Mean NCC over the sources of every active block's point at `range_m`, into `out` (h, w); -1 elsewhere.
    Only rows r_lo .. r_hi hold active blocks, so only they (and `half` rows around) are computed."""
    h, w = reference.shape
    warped = np.empty((h, w))
    seen = np.empty((h, w), dtype=np.bool_)
    product = np.empty((h, w))
    squared = np.empty((h, w))
    mean_s = np.empty((h, w))
    mean_ss = np.empty((h, w))
    mean_rs = np.empty((h, w))
    for r in range(h):
        for c in range(w):
            out[r, c] = 0.0
    n_sources = sources.shape[0]
    lo, hi = max(r_lo - half, 0), min(r_hi + half, h - 1)
    for n in range(n_sources):
        _warp(sources[n], rotated[n], translations[n], range_m, intrinsics, distortion, s, needed, warped, seen)
        for r in range(lo, hi + 1):
            for c in range(w):
                product[r, c] = reference[r, c] * warped[r, c]
                squared[r, c] = warped[r, c] * warped[r, c]
        _box_mean_rows(warped, half, r_lo, r_hi, mean_s)
        _box_mean_rows(squared, half, r_lo, r_hi, mean_ss)
        _box_mean_rows(product, half, r_lo, r_hi, mean_rs)
        for r in range(r_lo, r_hi + 1):
            for c in range(w):
                if not seen[r, c]:
                    out[r, c] -= 1.0
                    continue
                var_s = max(mean_ss[r, c] - mean_s[r, c] * mean_s[r, c], 0.0)
                denom = np.sqrt(var_r[r, c] * var_s)
                ncc = (mean_rs[r, c] - mean_r[r, c] * mean_s[r, c]) / denom if denom > 1e-12 else 0.0
                out[r, c] += min(max(ncc, -1.0), 1.0)
    for r in range(h):
        for c in range(w):
            out[r, c] = out[r, c] / n_sources if active[r, c] and r_lo <= r <= r_hi else -1.0


@numba.njit(cache=True, error_model="numpy")
def _box_mean_rows(image, half, r_lo, r_hi, out):  # pragma: no cover - compiled
    """`_box_mean` of `image` on rows r_lo .. r_hi only, into those rows of `out` (the rest untouched)."""
    h, w = image.shape
    size = 2 * half + 1
    lo, hi = max(r_lo - half, 0), min(r_hi + half, h - 1)
    rows = np.empty((h, w))
    for r in range(lo, hi + 1):
        acc = 0.0
        for d in range(-half, half + 1):
            acc += image[r, min(max(d, 0), w - 1)]
        rows[r, 0] = acc
        for c in range(1, w):
            acc += image[r, min(c + half, w - 1)] - image[r, max(c - half - 1, 0)]
            rows[r, c] = acc
    scale = 1.0 / (size * size)
    for c in range(w):
        acc = 0.0
        for d in range(r_lo - half, r_lo + half + 1):
            acc += rows[min(max(d, 0), h - 1), c]
        out[r_lo, c] = acc * scale
        for r in range(r_lo + 1, r_hi + 1):
            acc += rows[min(r + half, h - 1), c] - rows[max(r - half - 1, 0), c]
            out[r, c] = acc * scale


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _sweep_kernel(
    reference,
    mean_r,
    var_r,
    sources,
    rotated,
    translations,
    hypotheses,
    intrinsics,
    distortion,
    s,
    half,
    active,
    needed,
    r_lo,
    r_hi,
):  # pragma: no cover - compiled
    h, w = reference.shape
    scores = np.empty((len(hypotheses), h, w))
    # One hypothesis per parallel iteration, its body one serial call (small parallel IR: fast compile).
    for i in numba.prange(len(hypotheses)):
        k = np.int64(i)
        _score_hypothesis(
            scores[k],
            reference,
            mean_r,
            var_r,
            sources,
            rotated,
            translations,
            hypotheses[k],
            intrinsics,
            distortion,
            s,
            half,
            active,
            needed,
            r_lo,
            r_hi,
        )
    return scores


def sweep_scores(
    reference_grey: NDArray,
    source_greys: Sequence[NDArray],
    source_from_reference: Sequence[Transform],
    rays: NDArray,
    hypotheses_m: NDArray,
    camera: PinholeCamera,
    config: MotionStereoConfig,
    *,
    active: NDArray[np.bool_] | None = None,
    reference_kernel: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Every block's whole score curve against each source on its own (the range posterior's evidence).

    Args:
        reference_grey: (h, w) grey blocks of the reference frame.
        source_greys: (h, w) grey blocks of each source frame.
        source_from_reference: one transform per source.
        rays: (h, w, 3) unit rays of the block centres (`block_rays`).
        hypotheses_m: (K,) ranges.
        camera: the full-size camera.
        config: `downsample` and `window_px`.
        active: (h, w) bool, the blocks to score (default all; the others get -1 and cost less).
        reference_kernel: score with `sweep_scores_reference` instead of the compiled kernel; for tests.

    Returns:
        (scores (S, K, h, w): NCC of each source, -1 where it does not see the point or the block is not
        active; (h, w) the reference windows' grey variance).

    Raises:
        ValueError: no sources, a count mismatch, or blocks not of the rays' grid.
    """
    if not source_greys or len(source_greys) != len(source_from_reference):
        raise ValueError(
            f"sweep_scores: need one transform per source, got {len(source_greys)} and {len(source_from_reference)}"
        )
    h, w = np.shape(rays)[:2]
    for name, grey in [("reference_grey", reference_grey)] + [
        (f"source_greys[{i}]", g) for i, g in enumerate(source_greys)
    ]:
        if np.shape(grey) != (h, w):
            raise ValueError(f"{name}: expected shape {(h, w)} (the block grid), got {np.shape(grey)}")
    score = sweep_scores_reference if reference_kernel else _sweep_scores_fast
    every = np.ones((h, w), dtype=bool) if active is None else np.asarray(active, dtype=bool)
    if every.shape != (h, w):
        raise ValueError(f"active: expected shape {(h, w)} (the block grid), got {every.shape}")
    curves = []
    variance = np.zeros((h, w))
    for grey, transform in zip(source_greys, source_from_reference, strict=True):
        curve, variance = score(
            reference_grey, [grey], [transform], rays, hypotheses_m, camera, config.downsample, config.window_px, every
        )
        curves.append(curve)
    return np.stack(curves), variance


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
            range and a score of -1, and cost nothing (the motion sensor skips blocks its classes would veto).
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
    sweep_scores = sweep_scores_reference if reference_kernel else _sweep_scores_fast
    scores, variance_ref = sweep_scores(
        reference_grey,
        source_greys,
        source_from_reference,
        rays,
        hypotheses,
        camera,
        cfg.downsample,
        cfg.window_px,
        mask,
    )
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

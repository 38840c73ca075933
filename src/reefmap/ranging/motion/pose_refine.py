"""Relative pose from the images: the navigation's relative pose of two frames corrected by the epipolar
geometry of matched cells.

The plane sweep needs the relative pose of the frames it compares to about a pixel; the navigation's estimate
over 0.6-1.2 s is off by a centimetre and a few tenths of a degree (docs/ranging.md, "Relative pose from the
images"), enough for a wrong range to match better than the true one. Here each source frame's cells whose
range its own posterior decided (a peak) are looked for in the reference frame:
1. the points of the cell's `window_px` window of grey blocks, on the plane of the ranged cells around it
   (`window_plane`) or at the cell's range, are carried into the reference with the navigation's pose and
   projected; the window is matched by NCC at every whole-block offset within
   `search_blocks` of that (a 2-D search: the true match lies off the predicted one by the pose's error and
   along the epipolar line by the range's), and the best offset refined by a parabola in each direction;
2. a match counts where its score reaches `min_score`, the best offset is inside the search window and the
   cell's window has texture; given the frames' full-resolution detail, each match is then aligned on it
   (`match_align`: the parabola leans toward the navigation's prediction) and kept where that succeeds;
3. the pose T = Exp(delta) T_nav (delta = translation v and rotation vector w, applied on the left in the
   reference's frame) minimises the Huber-weighted squared epipolar residuals (the angle between each match's
   ray and the plane through the reference centre, the source centre and the cell's ray: the ranges do not
   enter, so an error of the ranges cannot feed back into the pose) plus the navigation's prior
   (`PoseRefineConfig.prior_covariance`); the matches that fit leaves beyond `REJECT_Z` residual deviations
   are dropped and the pose fitted again from the navigation's without them. Two frames' images fix the
   rotation and the direction of the translation, not its length: that stays the navigation's, within
   `scale_sd`, until the posterior sensor fuses it with the length the matches take on the live map
   (`map_length`; the matches' rays are returned for it).
The navigation's pose is kept, with the reason, where too few cells match (`few_matches`), the epipolar cost
did not fall (`no_improvement`) or the fit moved farther from the navigation's pose than its prior allows
(`off_prior`). The result's covariance is the inverse of the Huber cost's Hessian (with the
prior's) at the final pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter

from reefmap.config import require_count
from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.columns import cross_columns, dot_columns
from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.map_length import MapLengthConfig
from reefmap.ranging.motion.match_align import align_matches, window_offsets, window_shapes
from reefmap.ranging.motion.window_plane import window_ranges

__all__ = [
    "FALLBACK_REASONS",
    "PoseRefineConfig",
    "PoseRefinement",
    "SourceWindows",
    "detail_blocks",
    "epipolar_residuals",
    "match_cells",
    "refine_relative_pose",
    "source_windows",
]

FALLBACK_REASONS = ("few_matches", "no_improvement", "off_prior")
"""Why a refinement kept the navigation's pose."""

HUBER_K = 1.345
"""The Huber threshold of the epipolar fit, in residual standard deviations."""

REJECT_Z = 3.0
"""Matches the epipolar fit leaves beyond this many residual standard deviations are dropped and the pose fitted
again without them."""


@dataclass(frozen=True)
class PoseRefineConfig:
    """Relative pose refinement (YAML section `motion.posterior.refine`)."""

    enabled: bool = True
    """Refine each source's relative pose from the images before the sweep (off: the navigation's)."""
    search_blocks: int = 4
    """Half the side of the 2-D search around each predicted match, in grey blocks."""
    min_score: float = 0.8
    """Least NCC of a match."""
    max_cells: int = 400
    """Most cells matched (the most textured of the ranged ones)."""
    min_matches: int = 30
    """Fewest matches for a refinement; fewer: the navigation's pose is kept."""
    rotation_sd_deg: float = 0.1
    """Prior standard deviation of the navigation's relative rotation, per axis and per square root of the
    frames between the two, degrees (the simulator's navigation: 0.097° one frame apart, 0.22° six)."""
    translation_sd_m: float = 0.006
    """Prior standard deviation of the navigation's relative translation across its direction, per axis and per
    square root of the frames between the two, metres."""
    scale_sd: float = 0.03
    """Prior standard deviation of the relative translation's length, as a share of it (the images do not
    observe it)."""
    residual_sd_px: float = 0.45
    """Standard deviation of a match's epipolar residual, pixels; beyond 1.345 of it a match's weight falls as
    1 / |residual| (Huber). On sim2 the refined poses' errors three frames apart have a mean squared Mahalanobis
    distance of 6.1 under the covariance this gives (6 is honest; 11.3 at 0.3 px), at the same accuracy."""
    iterations: int = 5
    """Gauss-Newton iterations."""
    detail_sd_blocks: float = 1.0
    """The matches are made on the grey blocks less their Gaussian blur of this standard deviation, blocks (0: on
    the grey blocks): a light pattern that moves over the floor (the caustics of sunlit water) pulls matches of the
    plain blocks across the epipolar lines (docs/ranging.md, "Relative pose from the images")."""
    align_half_px: int = 5
    """Half the side of the full-resolution window each block match is aligned with, pixels (0: the block
    matches are fitted as they are)."""
    align_detail_sd_px: float = 2.0
    """The alignment is made on the full-resolution grey image less its Gaussian blur of this standard deviation,
    pixels (`match_align.detail_image`)."""
    max_prior_chi2: float = 22.46
    """Largest step from the navigation's pose, as its squared Mahalanobis distance under the prior; a farther
    one keeps the navigation's (`off_prior`). 22.46 is the 6-degree chi-square's 0.999 quantile: the
    navigation's own errors lie inside it, and matches that follow something other than the floor (light, water)
    fit a motion beyond it."""
    plane_max_misfit: float = 0.1
    """Each window's blocks are placed on the plane of the source's ranged cells around it
    (`reefmap.ranging.motion.window_plane`) where those cells' rms misfit to it is at most this share of the
    cell's inverse depth (a tenth passes the posterior's own spread of ranges and stops at a face's edge);
    elsewhere, and everywhere at 0, every block lies at the cell's range. On the analytic floor of the tests the
    aligned matches are then 0.04 px off instead of 0.15."""
    align_min_score: float = 0.65
    """Least NCC of an aligned window (the pixels' own noise, which the blocks average, keeps it below the
    blocks' scores: at 0.8 sim2 loses two in five matches and a sixth of its refinements)."""
    map_length: MapLengthConfig = field(default_factory=MapLengthConfig)
    """The refined step's length fused with the length its matches take on the live map's heights
    (`reefmap.ranging.motion.map_length`)."""

    def __post_init__(self) -> None:
        if not isinstance(self.map_length, MapLengthConfig):
            raise ValueError(f"motion.posterior.refine.map_length: expected a MapLengthConfig, got {self.map_length!r}")
        counts = (("search_blocks", 1), ("max_cells", 1), ("min_matches", 1), ("iterations", 1), ("align_half_px", 0))
        for name, least in counts:
            require_count(f"motion.posterior.refine.{name}", getattr(self, name), least)
        if not (math.isfinite(self.align_detail_sd_px) and self.align_detail_sd_px > 0):
            raise ValueError(f"motion.posterior.refine.align_detail_sd_px: must be > 0, got {self.align_detail_sd_px}")
        for name in ("min_score", "align_min_score"):
            value = getattr(self, name)
            if not (math.isfinite(value) and -1 <= value <= 1):
                raise ValueError(f"motion.posterior.refine.{name}: must lie in [-1, 1], got {value}")
        if not (math.isfinite(self.plane_max_misfit) and self.plane_max_misfit >= 0):
            raise ValueError(f"motion.posterior.refine.plane_max_misfit: must be >= 0, got {self.plane_max_misfit}")
        if not (math.isfinite(self.detail_sd_blocks) and self.detail_sd_blocks >= 0):
            raise ValueError(f"motion.posterior.refine.detail_sd_blocks: must be >= 0, got {self.detail_sd_blocks}")
        for name in ("rotation_sd_deg", "translation_sd_m", "scale_sd", "residual_sd_px", "max_prior_chi2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"motion.posterior.refine.{name}: must be > 0, got {value}")

    def prior_covariance(self, translation_m: NDArray, frames_apart: int) -> NDArray[np.float64]:
        """(6, 6) prior covariance of delta = (translation m, rotation rad) about a navigation relative pose of
        `translation_m`, `frames_apart` frames apart."""
        t = np.asarray(translation_m, dtype=np.float64)
        length = float(np.linalg.norm(t))
        spread = math.sqrt(max(frames_apart, 1))
        across = (self.translation_sd_m * spread) ** 2
        cov = np.zeros((6, 6))
        cov[:3, :3] = np.eye(3) * across
        if length > 0:
            u = t / length
            cov[:3, :3] += ((self.scale_sd * length) ** 2 - across) * np.outer(u, u)
        cov[3:, 3:] = np.eye(3) * math.radians(self.rotation_sd_deg * spread) ** 2
        return cov


@dataclass(frozen=True)
class PoseRefinement:
    """One refinement.

    Attributes:
        reference_from_source: the refined transform (the navigation's where `status` is a fallback reason).
        covariance: (6, 6) covariance of delta = (translation m, rotation rad) about it.
        status: "refined" or one of `FALLBACK_REASONS`.
        matches: cells matched.
        rays_source, rays_reference: (M, 3) unit rays of the matches the pose was fitted to, in the source and
            reference sensor frames (the rejected ones left out; (0, 3) where too few matched).
        rejected: matches the fit dropped as beyond `REJECT_Z` residual deviations.
    """

    reference_from_source: Transform
    covariance: NDArray[np.float64]
    status: str
    matches: int
    rays_source: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    rays_reference: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    rejected: int = 0


def detail_blocks(grey: NDArray, sd_blocks: float) -> NDArray[np.float64]:
    """(h, w) the grey blocks less their Gaussian blur of `sd_blocks` (the image the matches are made on,
    `PoseRefineConfig.detail_sd_blocks`); the blocks themselves for 0.

    Raises:
        ValueError: not a 2-D image, or a negative or non-finite `sd_blocks`.
    """
    g = np.asarray(grey, dtype=np.float64)
    if g.ndim != 2:
        raise ValueError(f"detail_blocks: expected (h, w) grey blocks, got {g.shape}")
    if not (math.isfinite(sd_blocks) and sd_blocks >= 0):
        raise ValueError(f"detail_blocks: sd_blocks must be >= 0, got {sd_blocks}")
    if sd_blocks == 0:
        return g
    return g - gaussian_filter(g, sd_blocks, mode="nearest", truncate=3.0)


def refine_relative_pose(
    reference_grey: NDArray,
    source_grey: NDArray,
    source_cells_uv: NDArray,
    source_range_m: NDArray,
    reference_from_source: Transform,
    frames_apart: int,
    camera: PinholeCamera,
    downsample: int,
    window_px: int,
    config: PoseRefineConfig,
    block_rays_grid: NDArray | None = None,
    full_detail: tuple[NDArray, NDArray] | None = None,
    windows: SourceWindows | None = None,
) -> PoseRefinement:
    """Refine the navigation's `reference_from_source` from the two frames' grey blocks (module docstring).

    Args:
        reference_grey, source_grey: (h, w) grey blocks of the two frames, or their `detail_blocks` (what the
            pipeline passes).
        source_cells_uv: (N, 2) full-image (column, row) of the source's ranged cells.
        source_range_m: (N,) their ranges along the pixel rays, metres (they place the search, nothing else).
        reference_from_source: the navigation's relative pose (source sensor frame -> reference sensor frame).
        frames_apart: frames between the two (scales the prior).
        camera: the full-size camera.
        downsample: pixels per grey block.
        window_px: NCC window side, blocks (odd).
        config: refinement settings.
        block_rays_grid: (h, w, 3) unit rays of the block centres (`block_rays(camera, downsample)[1]`), when
            the caller keeps them (computed from the camera otherwise).
        full_detail: (reference, source) full-resolution detail images (`match_align.detail_image`, (H, W)) to
            align the matches on (with `config.align_half_px` > 0); None: the block matches as they are.
        windows: the source's `source_windows` of these cells and ranges, when the caller keeps them (a frame that
            is the source of several references); prepared here otherwise.

    Returns:
        `PoseRefinement`.

    Raises:
        ValueError: grey images of different shapes, or cells and ranges that do not agree.
    """
    prior = config.prior_covariance(reference_from_source.translation_m, frames_apart)
    source_uv, reference_uv = match_cells(
        reference_grey,
        source_grey,
        source_cells_uv,
        source_range_m,
        reference_from_source,
        camera,
        downsample,
        window_px,
        config,
        block_rays_grid,
        full_detail,
        windows,
    )
    if len(source_uv) < config.min_matches:
        return PoseRefinement(reference_from_source, prior, "few_matches", len(source_uv))
    rays_source = camera.rays(source_uv)
    rays_reference = camera.rays(reference_uv)
    fit = _fit(rays_source, rays_reference, reference_from_source, prior, camera, config)
    rays = {"rays_source": rays_source, "rays_reference": rays_reference}
    if fit is None:
        return PoseRefinement(reference_from_source, prior, "no_improvement", len(source_uv), **rays)
    refined, covariance, delta, kept = fit
    if float(delta @ np.linalg.solve(prior, delta)) > config.max_prior_chi2:
        return PoseRefinement(reference_from_source, prior, "off_prior", len(source_uv), **rays)
    return PoseRefinement(
        refined, covariance, "refined", len(source_uv), rays_source[kept], rays_reference[kept], int(np.sum(~kept))
    )


@dataclass(frozen=True)
class SourceWindows:
    """A source frame's cells ready to be looked for (steps 1-2 of the module docstring up to the reference
    frame): what depends on the source alone, so that a frame that is the source of several references
    prepares it once (`source_windows`).

    Attributes:
        uv: (N, 2) full-image (column, row) of the chosen cells, the most textured first.
        cells: (N, 2) their integer block (column, row).
        points_source: (N (2 half + 1)^2, 3) each window block's point in the source frame, metres, the
            windows' blocks in row-major order.
    """

    uv: NDArray[np.float64]
    cells: NDArray[np.int64]
    points_source: NDArray[np.float64]


def source_windows(
    source_grey: NDArray,
    source_cells_uv: NDArray,
    source_range_m: NDArray,
    camera: PinholeCamera,
    downsample: int,
    window_px: int,
    config: PoseRefineConfig,
    block_rays_grid: NDArray | None = None,
) -> SourceWindows:
    """The source's ranged cells, the `max_cells` most textured with their windows' points (`SourceWindows`);
    arguments as `refine_relative_pose`.

    Raises:
        ValueError: a grey image that is not 2-D, or cells and ranges that do not agree.
    """
    src = np.ascontiguousarray(source_grey, dtype=np.float64)
    if src.ndim != 2:
        raise ValueError(f"source_windows: need a 2-D grey image, got {src.shape}")
    uv = np.asarray(source_cells_uv, dtype=np.float64).reshape(-1, 2)
    rng = np.asarray(source_range_m, dtype=np.float64).reshape(-1)
    if len(uv) != len(rng):
        raise ValueError(f"source_windows: {len(uv)} cells but {len(rng)} ranges")
    s = float(downsample)
    keep = np.isfinite(rng) & (rng > 0) & np.all(np.isfinite(uv), axis=1)
    uv, rng = uv[keep], rng[keep]
    grid = (uv - (s - 1.0) / 2.0) / s
    ranged = np.rint(grid).astype(np.int64), uv, rng
    half = window_px // 2
    uv, rng, cells = _most_textured(src, uv, rng, ranged[0], half, config.max_cells)
    points = _window_points(camera, downsample, uv, rng, cells, ranged, half, block_rays_grid, config)
    return SourceWindows(uv, cells, points)


def match_cells(
    reference_grey: NDArray,
    source_grey: NDArray,
    source_cells_uv: NDArray,
    source_range_m: NDArray,
    reference_from_source: Transform,
    camera: PinholeCamera,
    downsample: int,
    window_px: int,
    config: PoseRefineConfig,
    block_rays_grid: NDArray | None = None,
    full_detail: tuple[NDArray, NDArray] | None = None,
    windows: SourceWindows | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """((M, 2) source pixels, (M, 2) their matches in the reference), full-image (column, row); steps 1-2 of the
    module docstring. `block_rays_grid`, `full_detail` and `windows` as `refine_relative_pose`.

    Raises:
        ValueError: grey images of different shapes, cells and ranges that do not agree, or windows prepared for
            another window size.
    """
    ref = np.ascontiguousarray(reference_grey, dtype=np.float64)
    src = np.ascontiguousarray(source_grey, dtype=np.float64)
    if ref.ndim != 2 or ref.shape != src.shape:
        raise ValueError(f"match_cells: need two grey images of one shape, got {ref.shape} and {src.shape}")
    if windows is None:
        windows = source_windows(
            src, source_cells_uv, source_range_m, camera, downsample, window_px, config, block_rays_grid
        )
    uv, cells = windows.uv, windows.cells
    s = float(downsample)
    offset = (s - 1.0) / 2.0
    half = window_px // 2
    window = (2 * half + 1) ** 2
    if windows.points_source.shape != (len(uv) * window, 3) or cells.shape != (len(uv), 2):
        raise ValueError(f"match_cells: the source's windows were prepared for another window than {window_px} blocks")
    projected = camera.project(reference_from_source.apply(windows.points_source))
    predicted = ((projected - offset) / s).reshape(len(uv), window, 2)
    found = _search(
        src,
        ref,
        cells,
        np.where(np.isfinite(predicted), predicted, -1e9),
        half,
        config.search_blocks,
        config.min_score,
    )
    ok = np.isfinite(found[:, 0])
    uv, matched = uv[ok], found[ok] * s + offset
    if full_detail is None or config.align_half_px == 0 or not len(uv):
        return uv, matched
    reference_full, source_full = full_detail
    pixel, aligned = align_matches(
        reference_full,
        source_full,
        uv,
        matched,
        window_shapes(predicted[ok], half),
        config.align_half_px,
        config.align_min_score,
        s,
    )
    kept = np.isfinite(aligned[:, 0])
    return pixel[kept], aligned[kept]


def _window_points(camera, downsample, uv, rng, cells, ranged, half, grid, config):
    """(N (2 half + 1)^2, 3) each window block's point in the source frame, on the plane of the source's ranged
    cells around it (`window_plane`; `ranged`: their block indices, full-image pixels and ranges), the window's
    blocks in row-major order."""
    offsets = window_offsets(half)
    window_uv = (uv[:, None, :] + float(downsample) * offsets[None]).reshape(-1, 2)
    rays = _block_rays(camera, downsample, window_uv, grid).reshape(len(uv), len(offsets), 3)
    if config.plane_max_misfit > 0:
        index, pixels, range_m = ranged
        around = index, _block_rays(camera, downsample, pixels, grid), range_m
        # the window's centre block is the cell itself
        cell_rays = rays[:, len(offsets) // 2]
        ranges = window_ranges(cells, cell_rays, rng, *around, rays, half, config.plane_max_misfit)
    else:
        ranges = np.repeat(rng[:, None], len(offsets), axis=1)
    return (rays * ranges[..., None]).reshape(-1, 3)


def _block_rays(camera, downsample, uv, grid):
    """Unit rays of block centres `uv` (full-image pixels), looked up in `grid` when given."""
    if grid is None:
        return camera.rays(uv)
    s = float(downsample)
    col = np.rint((uv[:, 0] - (s - 1.0) / 2.0) / s).astype(np.int64)
    row = np.rint((uv[:, 1] - (s - 1.0) / 2.0) / s).astype(np.int64)
    return np.asarray(grid)[row, col]


def _most_textured(image, uv, rng, cells, half, count):
    """The cells inside the image by a window whose window has the largest grey variance, at most `count`."""
    h, w = image.shape
    inside = (cells[:, 0] >= half) & (cells[:, 0] < w - half) & (cells[:, 1] >= half) & (cells[:, 1] < h - half)
    uv, rng, cells = uv[inside], rng[inside], cells[inside]
    variance = _window_variance(image, cells, half)
    order = np.argsort(variance)[::-1][:count]
    order = order[variance[order] > 1e-5]
    return uv[order], rng[order], cells[order]


@numba.njit(cache=True, error_model="numpy")
def _window_variance(image, cells, half):  # pragma: no cover - compiled
    out = np.empty(cells.shape[0])
    n = (2 * half + 1) ** 2
    for i in range(cells.shape[0]):
        c, r = cells[i, 0], cells[i, 1]
        total = 0.0
        square = 0.0
        for dv in range(-half, half + 1):
            for du in range(-half, half + 1):
                v = image[r + dv, c + du]
                total += v
                square += v * v
        mean = total / n
        out[i] = square / n - mean * mean
    return out


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _search(src, ref, cells, predicted, half, radius, min_score):  # pragma: no cover - compiled
    """(N, 2) grid position (column, row) in `ref` of each source cell's best match, NaN where none counts.

    predicted: (N, (2 half + 1)^2, 2) where each block of the cell's window is predicted in `ref` (row-major
    window order); the search shifts all of them together by whole blocks, then refines the best shift. A whole
    shift keeps each block's bilinear weights, so each block is sampled over all the shifts at once, and the
    NCC of a shift comes from the sums of the samples, their squares and their products with the zero-mean
    source window (tests/ranging/motion/test_pose_refine.py holds it to the plain per-shift NCC)."""
    h, w = ref.shape
    n_cells = cells.shape[0]
    n = (2 * half + 1) ** 2
    centre = n // 2
    side = 2 * radius + 1
    out = np.full((n_cells, 2), np.nan)
    for i in numba.prange(n_cells):
        c, r = cells[i, 0], cells[i, 1]
        patch = np.empty(n)
        k = 0
        for dv in range(-half, half + 1):
            for du in range(-half, half + 1):
                patch[k] = src[r + dv, c + du]
                k += 1
        patch -= patch.mean()
        norm_p = math.sqrt(np.sum(patch * patch))
        # the shifts (a, b) - radius whose whole window lies inside the reference
        a_lo = max(0, int(math.ceil(-predicted[i, :, 1].min())) + radius)
        a_hi = min(side - 1, int(math.floor(h - 1 - predicted[i, :, 1].max())) + radius)
        b_lo = max(0, int(math.ceil(-predicted[i, :, 0].min())) + radius)
        b_hi = min(side - 1, int(math.floor(w - 1 - predicted[i, :, 0].max())) + radius)
        if a_lo > a_hi or b_lo > b_hi:
            continue
        dot = np.zeros((side, side))
        total = np.zeros((side, side))
        square = np.zeros((side, side))
        for k in range(n):
            _accumulate(
                ref,
                predicted[i, k, 0],
                predicted[i, k, 1],
                patch[k],
                radius,
                a_lo,
                a_hi,
                b_lo,
                b_hi,
                dot,
                total,
                square,
            )
        scores = np.full((side, side), -1.0)
        for a in range(a_lo, a_hi + 1):
            for b in range(b_lo, b_hi + 1):
                denom = norm_p * math.sqrt(max(square[a, b] - total[a, b] * total[a, b] / n, 0.0))
                if denom > 1e-12:
                    scores[a, b] = dot[a, b] / denom
        best = np.argmax(scores)
        a, b = best // side, best % side
        if scores[a, b] < min_score or a == 0 or b == 0 or a == side - 1 or b == side - 1:
            continue
        du = _parabola(scores[a, b - 1], scores[a, b], scores[a, b + 1])
        dv = _parabola(scores[a - 1, b], scores[a, b], scores[a + 1, b])
        out[i, 0] = predicted[i, centre, 0] + (b - radius) + du
        out[i, 1] = predicted[i, centre, 1] + (a - radius) + dv
    return out


@numba.njit(cache=True, error_model="numpy")
def _accumulate(ref, pu, pv, weight, radius, a_lo, a_hi, b_lo, b_hi, dot, total, square):  # pragma: no cover
    """Add one window block's bilinear samples of `ref` at (pu, pv) shifted by every (a, b) - radius to the
    shifts' sums: `weight` times the sample, the sample, its square (as `bilinear`, rows and columns up to the
    far edge)."""
    h, w = ref.shape
    floor_u = int(math.floor(pu))
    floor_v = int(math.floor(pv))
    for a in range(a_lo, a_hi + 1):
        v0 = min(floor_v + a - radius, h - 2)
        fv = pv + (a - radius) - v0
        row0, row1 = ref[v0], ref[v0 + 1]
        dot_a, total_a, square_a = dot[a], total[a], square[a]
        for b in range(b_lo, b_hi + 1):
            u0 = min(floor_u + b - radius, w - 2)
            fu = pu + (b - radius) - u0
            top = row0[u0] + fu * (row0[u0 + 1] - row0[u0])
            bottom = row1[u0] + fu * (row1[u0 + 1] - row1[u0])
            value = top + fv * (bottom - top)
            dot_a[b] += weight * value
            total_a[b] += value
            square_a[b] += value * value


@numba.njit(cache=True, error_model="numpy")
def _parabola(left, mid, right):  # pragma: no cover - compiled
    curvature = left - 2.0 * mid + right
    return min(max(0.5 * (left - right) / curvature, -0.5), 0.5) if curvature < 0 else 0.0


def epipolar_residuals(
    rays_source: NDArray, rays_reference: NDArray, rotation: NDArray, translation_m: NDArray
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each match's epipolar residual and its Jacobian.

    The residual is the angle, radians, between the reference ray and the epipolar plane of its source ray (the
    plane through both camera centres and the source ray, normal n = t x R f_source; 0 for a pose that fits,
    whatever the ranges). A step delta = (v, w) on the left (R <- Exp(w) R, t <- Exp(w) t + v) moves n by
    w x n + v x (R f_source) to first order.

    Args:
        rays_source, rays_reference: (M, 3) unit rays of the matches in each frame.
        rotation, translation_m: reference_from_source.

    Returns:
        ((M,) residuals, (M, 6) their derivatives by (v, w)).
    """
    turned = np.asarray(rotation, dtype=np.float64) @ np.asarray(rays_source, dtype=np.float64).T
    g = np.asarray(rays_reference, dtype=np.float64).T
    normal = cross_columns(np.asarray(translation_m, dtype=np.float64).reshape(3, 1), turned)
    length = np.maximum(np.sqrt(dot_columns(normal, normal)), 1e-12)
    residual = dot_columns(g, normal) / length
    slope = (g - residual * normal / length) / length
    jacobian = np.concatenate([cross_columns(turned, slope), cross_columns(normal, slope)]).T
    return residual, jacobian


def _fit(rays_source, rays_reference, nav: Transform, prior, camera, config):
    """Gauss-Newton on delta with the prior (compiled, `_gauss_newton`), then again without the matches the first
    fit leaves beyond `REJECT_Z` residual deviations; (refined transform, covariance, delta, (M,) bool the matches
    kept), or None if the cost did not fall."""
    information_prior = np.linalg.inv(prior)
    sigma = config.residual_sd_px / camera.fx_px
    f = np.ascontiguousarray(rays_source, dtype=np.float64)
    g = np.ascontiguousarray(rays_reference, dtype=np.float64)

    def fit(kept):
        return _gauss_newton(
            np.ascontiguousarray(f[kept]),
            np.ascontiguousarray(g[kept]),
            np.ascontiguousarray(nav.rotation),
            np.ascontiguousarray(nav.translation_m),
            information_prior,
            sigma,
            HUBER_K,
            config.iterations,
        )

    kept = np.ones(len(f), dtype=bool)
    rotation, translation, delta, start, final, residual, jacobian = fit(kept)
    # Huber bounds a false match's pull but does not end it: a few matches on the wrong period of a texture
    # (blocks off) lean the fit along the directions the matches leave weak
    inlier = np.abs(residual) <= REJECT_Z * sigma
    if not inlier.all() and inlier.sum() >= config.min_matches:
        kept = inlier
        rotation, translation, delta, start, final, residual, jacobian = fit(kept)
    if not final < start:
        return None
    covariance = _robust_covariance(residual / sigma, jacobian / sigma, information_prior, HUBER_K)
    return Transform(rotation, translation), covariance, delta, kept


@numba.njit(cache=True, error_model="numpy")
def _gauss_newton(f, g, rotation, translation, information_prior, sigma, k, iterations):  # pragma: no cover
    """The epipolar fit's iterations: Huber-reweighted Gauss-Newton on delta = (v, w) applied on the left, from
    the navigation's pose, with the prior's information; `epipolar_residuals` per match. Returns (rotation,
    translation, delta, the robust cost at the start, at the end with the prior's term, the final residuals and
    their Jacobian)."""
    rotation = rotation.copy()
    translation = translation.copy()
    delta = np.zeros(6)
    residual, jacobian = _residuals(f, g, rotation, translation)
    start = _huber_cost(residual / sigma, k)
    for _ in range(iterations):
        hessian = information_prior.copy()
        gradient = information_prior @ delta
        for i in range(residual.shape[0]):
            z = residual[i] / sigma
            weight = 1.0 if abs(z) <= k else k / max(abs(z), 1e-300)
            for a in range(6):
                ja = jacobian[i, a] / sigma
                gradient[a] += ja * weight * z
                for b in range(6):
                    hessian[a, b] += ja * weight * jacobian[i, b] / sigma
        step = -np.linalg.solve(hessian, gradient)
        turn = _axis_angle(step[3:])
        rotation = turn @ rotation
        translation = turn @ translation + step[:3]
        delta += step
        residual, jacobian = _residuals(f, g, rotation, translation)
        if np.max(np.abs(step)) < 1e-9:
            break
    final = _huber_cost(residual / sigma, k) + 0.5 * (delta @ (information_prior @ delta))
    return rotation, translation, delta, start, final, residual, jacobian


@numba.njit(cache=True, error_model="numpy")
def _residuals(f, g, rotation, translation):  # pragma: no cover - compiled
    """`epipolar_residuals`, compiled: ((M,) residuals, (M, 6) Jacobian)."""
    m = f.shape[0]
    residual = np.empty(m)
    jacobian = np.empty((m, 6))
    tx, ty, tz = translation[0], translation[1], translation[2]
    for i in range(m):
        # scalars throughout: small arrays per match would be allocated in the loop
        rx = rotation[0, 0] * f[i, 0] + rotation[0, 1] * f[i, 1] + rotation[0, 2] * f[i, 2]
        ry = rotation[1, 0] * f[i, 0] + rotation[1, 1] * f[i, 1] + rotation[1, 2] * f[i, 2]
        rz = rotation[2, 0] * f[i, 0] + rotation[2, 1] * f[i, 1] + rotation[2, 2] * f[i, 2]
        nx, ny, nz = ty * rz - tz * ry, tz * rx - tx * rz, tx * ry - ty * rx
        length = max(math.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
        r = (g[i, 0] * nx + g[i, 1] * ny + g[i, 2] * nz) / length
        residual[i] = r
        sx = (g[i, 0] - r * nx / length) / length
        sy = (g[i, 1] - r * ny / length) / length
        sz = (g[i, 2] - r * nz / length) / length
        jacobian[i, 0], jacobian[i, 1], jacobian[i, 2] = ry * sz - rz * sy, rz * sx - rx * sz, rx * sy - ry * sx
        jacobian[i, 3], jacobian[i, 4], jacobian[i, 5] = ny * sz - nz * sy, nz * sx - nx * sz, nx * sy - ny * sx
    return residual, jacobian


@numba.njit(cache=True, error_model="numpy")
def _huber_cost(z, k):  # pragma: no cover - compiled
    total = 0.0
    for value in z:
        a = abs(value)
        total += 0.5 * value * value if a <= k else k * a - 0.5 * k * k
    return total


@numba.njit(cache=True, error_model="numpy")
def _axis_angle(w):  # pragma: no cover - compiled
    """`matrix_from_axis_angle` of one rotation vector (the same series near zero)."""
    angle = math.sqrt(w @ w)
    skew = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-8:
        a = 1.0 - angle**2 / 6.0
        b = 0.5 - angle**2 / 24.0
    else:
        a = math.sin(angle) / angle
        b = (1.0 - math.cos(angle)) / angle**2
    return np.eye(3) + a * skew + b * (skew @ skew)


def _robust_covariance(z: NDArray, jac: NDArray, information_prior: NDArray, k: float) -> NDArray[np.float64]:
    """The inverse of the Huber cost's own Hessian at the final pose: a match past the threshold lies on the
    loss's straight part and adds no curvature. The reweighted Gauss-Newton Hessian counts it with weight
    k / |z| instead, information it does not give (on Gaussian matches that covariance covered the error in
    95.1 % of 3,000 trials at the 95 % chi-square level with a mean Mahalanobis distance of 6.35 for 6, this one
    in 97.2 % with 5.62)."""
    inlier = (np.abs(z) <= k).astype(np.float64)
    return np.linalg.inv((jac * inlier[:, None]).T @ jac + information_prior)

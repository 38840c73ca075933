"""The step's length from the live map: the refined relative pose's translation scaled until its matches,
triangulated, lie on the map's heights, and fused with the navigation's length.

Two frames' images fix the rotation and the direction of the step between them, not its length
(`pose_refine`); the navigation's length is off by a few per cent from one frame to the next (docs/ranging.md,
"Relative pose from the images"). The map the vehicle has built so far holds the heights of the floor the
matches lie on, measured by earlier frames with other lengths. Each match (source ray f, reference ray g, both
unit, in their sensor frames) triangulated for a unit step gives its range rho along g; at length L its point
in the map frame is p(L) = c + L rho R g (c, R: the reference camera's pose), and its height residual is
z(L) - h(x(L), y(L)) against the map's height h there, in the standard deviation of the map's cell and
`height_floor_m`. The length minimising the Huber cost of those residuals, searched on a grid of scales within
`max_change` of the refined length and refined by a parabola, is the map's length. It is fused with the
refined pose by a Kalman update of the length alone (the images said nothing about it), with the map's length
as a measurement of standard deviation `length_sd` of it: its cells share the map's placement relative to the
frame and the lengths the map was made with, so it does not sharpen with their number, and a frame that leaned
on the map more than on the navigation would follow the map's own errors (docs/ranging.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from reefmap.config import require_count
from reefmap.geometry.rotations import matrix_from_axis_angle
from reefmap.geometry.transform import Transform

__all__ = [
    "MAP_LENGTH_OUTCOMES",
    "HeightLookup",
    "MapLength",
    "MapLengthConfig",
    "fuse_length",
    "length_from_map",
    "unit_step_ranges",
]

MAP_LENGTH_OUTCOMES = ("fused", "few_cells", "no_minimum", "gated", "navigation_certain")
"""What became of a refined pose's length: fused with the map's, or why the refined length was kept
("navigation_certain": the navigation reports no error of it, as a true pose or a log's constant covariance)."""

HUBER_K = 1.5
"""The Huber threshold of the height residuals, in their standard deviations."""

COARSE_STRIDE = 5
"""The search scores every this many scales first, then every scale around the best of those."""

HeightLookup = Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64]]]
"""(N, 2) map-frame (x, y), metres -> ((N,) the map's heights there, m; (N,) their variances, m^2), NaN where
the map has no cell."""


@dataclass(frozen=True)
class MapLengthConfig:
    """The step's length from the live map (YAML section `motion.posterior.refine.map_length`)."""

    enabled: bool = True
    """Fuse each refined pose's length with the length its matches take on the map's heights."""
    length_sd: float = 0.025
    """Standard deviation of the map's length as a measurement, a share of it. On sim2 it is 1.6 % off the truth
    (rms, three and six frames apart) and the navigation's 2.0-2.7 %; weighed as 2.5 % against the navigation's
    3 % (`scale_sd`) the sweeps are sharpest, weighed as its own error they follow the map (docs/ranging.md).
    The navigation's variance is the smaller of the refinement's prior and its own covariance's growth."""
    max_height_sd_m: float = 0.06
    """Map cells whose height standard deviation exceeds this are left out, metres."""
    height_floor_m: float = 0.01
    """Added in quadrature to each cell's height standard deviation (the cell's own extent), metres."""
    min_cells: int = 15
    """Fewest matches on map cells for a length (`few_cells` otherwise)."""
    max_change: float = 0.15
    """Farthest the map's length may lie from the refined one, a share of it; a best fit at that edge is no fit
    (`no_minimum`)."""
    steps: int = 61
    """Scales searched across +- `max_change` (odd, so that the refined length is one of them)."""
    max_innovation_chi2: float = 9.0
    """Largest squared difference of the two lengths in their combined standard deviations; a larger one keeps
    the refined length (`gated`: the matches or the map follow something other than the floor)."""

    def __post_init__(self) -> None:
        for name, least in (("min_cells", 1), ("steps", 3)):
            require_count(f"motion.posterior.refine.map_length.{name}", getattr(self, name), least)
        if self.steps % 2 == 0:
            raise ValueError(f"motion.posterior.refine.map_length.steps: must be odd, got {self.steps}")
        for name in ("length_sd", "max_height_sd_m", "max_innovation_chi2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"motion.posterior.refine.map_length.{name}: must be > 0, got {value}")
        where = "motion.posterior.refine.map_length"
        if not (math.isfinite(self.height_floor_m) and self.height_floor_m >= 0):
            raise ValueError(f"{where}.height_floor_m: must be >= 0, got {self.height_floor_m}")
        if not (math.isfinite(self.max_change) and 0 < self.max_change < 1):
            raise ValueError(f"{where}.max_change: must lie in (0, 1), got {self.max_change}")


@dataclass(frozen=True)
class MapLength:
    """The length a refined step takes on the map.

    Attributes:
        length_m: the length, metres (None where there is none: see `status`).
        cells: matches that lay on map cells at that length (at the refined length where there is none).
        status: "fitted", "few_cells" or "no_minimum".
    """

    length_m: float | None
    cells: int
    status: str


def unit_step_ranges(
    rays_source: NDArray, rays_reference: NDArray, reference_from_source: Transform
) -> NDArray[np.float64]:
    """(M,) each match's range along its reference ray for a step of unit length in the direction of
    `reference_from_source`'s translation (the least-squares meeting point of the two rays); NaN where the rays
    are parallel or meet behind the reference camera.

    Args:
        rays_source, rays_reference: (M, 3) unit rays of the matches in the source and reference sensor frames.
        reference_from_source: the relative pose (its translation's length is not used).

    Raises:
        ValueError: rays of other shapes, or a translation of zero length.
    """
    f = np.asarray(rays_source, dtype=np.float64)
    g = np.asarray(rays_reference, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape != g.shape:
        raise ValueError(f"unit_step_ranges: need two (M, 3) ray arrays, got {f.shape} and {g.shape}")
    t = reference_from_source.translation_m
    length = float(np.linalg.norm(t))
    if not length > 0:
        raise ValueError("unit_step_ranges: the relative pose has no translation")
    direction = t / length
    f = f @ reference_from_source.rotation.T
    # rho_s f - rho g = -direction in least squares: a point at rho_s on the source ray, carried into the
    # reference, meets the point at rho on the reference ray
    a = np.sum(f * f, axis=1)
    b = -np.sum(f * g, axis=1)
    c = np.sum(g * g, axis=1)
    det = a * c - b * b
    rho = (a * (g @ direction) + b * (f @ direction)) / np.where(det > 1e-12, det, np.nan)
    return np.where(rho > 0, rho, np.nan)


def length_from_map(
    rays_source: NDArray,
    rays_reference: NDArray,
    reference_from_source: Transform,
    map_from_reference: Transform,
    heights: HeightLookup,
    config: MapLengthConfig,
) -> MapLength:
    """The length of the step at which the matches, triangulated, lie on the map's heights (module docstring).

    Args:
        rays_source, rays_reference: (M, 3) unit rays of the matches in the source and reference sensor frames.
        reference_from_source: the refined relative pose (its length is where the search is centred).
        map_from_reference: the reference camera's pose in the map's frame.
        heights: the map's heights and their variances at map-frame positions.
        config: search settings.

    Returns:
        `MapLength`.

    Raises:
        ValueError: as `unit_step_ranges`, or a lookup that returns arrays of another length.
    """
    rho = unit_step_ranges(rays_source, rays_reference, reference_from_source)
    length = float(np.linalg.norm(reference_from_source.translation_m))
    offsets = (np.asarray(rays_reference, dtype=np.float64) * rho[:, None]) @ map_from_reference.rotation.T
    offsets = offsets[np.isfinite(rho)]
    scales = 1.0 + np.linspace(-config.max_change, config.max_change, config.steps)
    costs, cells = np.full(len(scales), np.inf), np.zeros(len(scales), dtype=np.int64)
    # coarse to fine: every COARSE_STRIDE-th scale, then every scale around the best of those (the cost is an
    # average over many matches, smooth across a few per cent)
    coarse = np.arange(0, len(scales), COARSE_STRIDE)
    costs[coarse], cells[coarse] = _costs(offsets, length * scales[coarse], map_from_reference, heights, config)
    near = int(coarse[np.argmin(costs[coarse])])
    fine = np.arange(max(near - COARSE_STRIDE, 0), min(near + COARSE_STRIDE, len(scales) - 1) + 1)
    fine = fine[~np.isin(fine, coarse)]
    costs[fine], cells[fine] = _costs(offsets, length * scales[fine], map_from_reference, heights, config)
    best = int(np.argmin(costs))
    if not np.isfinite(costs[best]):
        return MapLength(None, int(cells[len(scales) // 2]), "few_cells")
    if best in (0, len(scales) - 1) or not (np.isfinite(costs[best - 1]) and np.isfinite(costs[best + 1])):
        return MapLength(None, int(cells[best]), "no_minimum")
    left, mid, right = costs[best - 1], costs[best], costs[best + 1]
    curvature = left - 2.0 * mid + right
    shift = 0.5 * (left - right) / curvature if curvature > 0 else 0.0
    scale = scales[best] + shift * (scales[1] - scales[0])
    return MapLength(length * float(scale), int(cells[best]), "fitted")


def _costs(
    offsets: NDArray, lengths_m: NDArray, map_from_reference: Transform, heights: HeightLookup, config: MapLengthConfig
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """(S,) the mean Huber cost of the matches' height residuals at each of S lengths (inf with fewer than
    `min_cells` on usable map cells) and (S,) how many were, all lengths in one lookup."""
    points = map_from_reference.translation_m + lengths_m[:, None, None] * offsets[None]
    flat = points.reshape(-1, 3)
    h, var = heights(flat[:, :2])
    if h.shape != (len(flat),) or var.shape != (len(flat),):
        raise ValueError(f"length_from_map: the height lookup returned {h.shape} and {var.shape} for {len(flat)}")
    h, var = h.reshape(points.shape[:2]), var.reshape(points.shape[:2])
    good = np.isfinite(h) & np.isfinite(var) & (var <= config.max_height_sd_m**2)
    cells = good.sum(axis=1)
    with np.errstate(invalid="ignore"):
        a = np.abs(np.where(good, (points[..., 2] - h) / np.sqrt(var + config.height_floor_m**2), 0.0))
    loss = np.where(a <= HUBER_K, 0.5 * a * a, HUBER_K * a - 0.5 * HUBER_K**2)
    costs = np.where(cells >= config.min_cells, np.sum(loss * good, axis=1) / np.maximum(cells, 1), np.inf)
    return costs, cells


def fuse_length(
    reference_from_source: Transform,
    covariance: NDArray,
    length_m: float,
    config: MapLengthConfig,
    navigation_var_m2: float | None = None,
) -> tuple[Transform, NDArray[np.float64], bool]:
    """The refined pose updated by the map's length (a Kalman update of the translation's length, its standard
    deviation `length_sd` of it), with its covariance; the pose as it is where the two lengths differ by more
    than `max_innovation_chi2` allows (then False).

    The refined length's variance is the covariance's along the step (the refinement's prior there: the images
    do not observe it), or `navigation_var_m2` where the navigation says it is smaller (a precise navigation
    leans on the map less). The update is then the Kalman update with that variance along the step; the
    covariance's reduction is scaled from its own, so it never claims more than it learnt.

    Args:
        reference_from_source: the refined relative pose.
        covariance: (6, 6) covariance of its error delta = (translation m, rotation rad), applied on the left.
        length_m: the map's length, metres.
        config: its standard deviation and the gate.
        navigation_var_m2: the navigation's own variance of the step's length, m^2 (None: the covariance's).

    Raises:
        ValueError: a covariance of another shape or without variance along the step, a translation of zero
            length, a length that is not > 0 or a negative navigation variance.
    """
    p = np.asarray(covariance, dtype=np.float64)
    if p.shape != (6, 6):
        raise ValueError(f"fuse_length: covariance must be (6, 6), got {p.shape}")
    if not (math.isfinite(length_m) and length_m > 0):
        raise ValueError(f"fuse_length: length_m must be > 0, got {length_m}")
    if navigation_var_m2 is not None and not (math.isfinite(navigation_var_m2) and navigation_var_m2 >= 0):
        raise ValueError(f"fuse_length: navigation_var_m2 must be >= 0, got {navigation_var_m2}")
    t = reference_from_source.translation_m
    length = float(np.linalg.norm(t))
    if not length > 0:
        raise ValueError("fuse_length: the relative pose has no translation")
    # the length moves with the translation along itself; a rotation on the left keeps it
    h = np.concatenate([t / length, np.zeros(3)])
    along = p @ h
    variance = float(h @ along)
    if not variance > 0:
        raise ValueError("fuse_length: the covariance has no variance along the step")
    prior = variance if navigation_var_m2 is None else min(variance, navigation_var_m2)
    innovation = length_m - length
    spread = prior + (config.length_sd * length_m) ** 2
    if innovation**2 > config.max_innovation_chi2 * spread:
        return reference_from_source, p, False
    weight = prior / spread
    delta = along / variance * (weight * innovation)
    turn = matrix_from_axis_angle(delta[3:])
    updated = Transform(turn @ reference_from_source.rotation, turn @ t + delta[:3])
    fused = p - weight * np.outer(along, along) / variance
    return updated, 0.5 * (fused + fused.T), True

"""Configuration of the elevation map (docs/architecture.md §6)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from reefmap.config import require_count

__all__ = ["MapConfig"]


@dataclass(frozen=True)
class MapConfig:
    """Parameters of the probabilistic elevation map. Defaults follow ETH's elevation_mapping except where
    coarse monocular ranges need otherwise (the variance limits; see `max_variance_m2`).
    """

    length_m: tuple[float, float] = (5.0, 5.0)
    """Window size (x, y) in metres; rounded to whole cells."""

    resolution_m: float = 0.02
    """Cell edge length in metres."""

    min_variance_m2: float = 9e-6
    """Lower clamp of cell and measurement height variances, m^2 (elevation_mapping: 9e-6, i.e. 3 mm).
    Also keeps zero-variance measurements from producing 0/0 in the Kalman update."""

    max_variance_m2: float = 4.0
    """Cells whose height variance exceeds this become unknown, m^2. elevation_mapping uses 1e-2 for
    lidar/depth cameras; coarse range classes give height variances up to ~2.25 m^2 (free/near split
    along a vertical ray), which must still be accepted, so the limit is 4 m^2 (sigma = 2 m): a cell whose
    2-sigma band is +-4 m says nothing useful within a 5 m window and is better marked unknown."""

    mahalanobis_threshold: float = 2.5
    """Gate |z - h| / sigma_h beyond which a measurement is not fused with the cell (elevation_mapping)."""

    multi_height_noise_m2: float = 9e-7
    """Variance added to a cell when an outlier from a later scan disagrees with it, m^2 (elevation_mapping)."""

    min_horizontal_variance_m2: float | None = None
    """Horizontal variance given to a freshly updated cell, m^2; None means (resolution_m / 2)^2."""

    fusion_min_weight: float = 2.0 * 1.1920929e-07
    """Floor of a neighbour's probability-mass weight in fusion (elevation_mapping: 2 float epsilon)."""

    fusion_ellipse_factor: float = 2.486
    """Std multiplier of the fusion ellipse: sqrt(chi2_2(0.9545)) = 2.486 for the 2-sigma 2-D region."""

    fusion_lower_quantile: float = 0.01
    """Quantile of (h_i - 2 sigma_i) over the ellipse taken as the lower bound."""

    fusion_upper_quantile: float = 0.99
    """Quantile of (h_i + 2 sigma_i) over the ellipse taken as the upper bound."""

    fusion_bound_sigmas: float = 2.0
    """Per-cell half-width of the bound distribution in standard deviations (h_i -+ k sigma_i)."""

    min_support_scans: int = 1
    """Scans (frames) that must have measured a cell's height before the fused map shows it; a cell with less
    support also yields to a later measurement that disagrees with it (it is replaced, rather than keeping its
    height against the newcomer as elevation_mapping does). 1: every measured cell shows and a first height
    is kept, as elevation_mapping. A false range match is mostly one frame's, so 2 keeps it out of the map and
    lets the next frames' heights take its cell."""

    support_radius_cells: int = 0
    """With `min_support_scans` > 1, a cell with less support still shows when a cell within this many cells
    (a square) that another scan wrote agrees with it within `mahalanobis_threshold` standard deviations
    (`reefmap.mapping.support`): two frames rarely put points on the same 2 cm cell. 0: own support only."""

    visibility_cleanup: bool = True
    """Clear cells that a measurement's ray passed below: the ray of a pixel runs through open water up to its
    hit, so a cell whose lower confidence limit lies above the ray holds a wrong height (typically a point
    placed behind a crest by an occlusion edge). As elevation_mapping's visibility cleanup; needs the sensor
    origin with the measurements (the pipeline gives it)."""

    max_speed_m_s: float = 5.0
    """Fastest the vehicle moves, m/s: a pose farther from the previous frame's than this speed allows (plus
    `max_jump_slack_m`) is a bad frame, skipped, and the map keeps the window it had. A BlueROV2 makes about
    1.5 m/s, a survey AUV 2-3 m/s."""

    max_jump_slack_m: float = 0.5
    """Distance a pose may jump between two frames beyond `max_speed_m_s`, metres (pose-estimate noise)."""

    visibility_margin_m: float = 0.02
    """A cell is cleared only when its lower limit (h - 2 sigma) is this far above the ray, metres."""

    dive_map: bool = True
    """Keep the cells that leave the robot-centric window in the dive map (`reefmap.mapping.dive_map`), so that
    the whole dive can be written; off: they are dropped, as elevation_mapping does."""

    dive_tile_cells: int = 128
    """Edge of the dive map's square tiles, cells (128 at 2 cm: 2.56 m, 1 MiB a tile)."""

    dive_tiles_in_memory: int = 128
    """Tiles the dive map holds in memory; the least recently used beyond these go to a spill folder on disk."""

    def __post_init__(self) -> None:
        for name in ("dive_tile_cells", "dive_tiles_in_memory", "min_support_scans"):
            require_count(name, getattr(self, name), 1)
        require_count("support_radius_cells", self.support_radius_cells, 0)
        for name in ("max_speed_m_s", "max_jump_slack_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {value}")
        if not (math.isfinite(self.visibility_margin_m) and self.visibility_margin_m >= 0):
            raise ValueError(f"visibility_margin_m: must be >= 0, got {self.visibility_margin_m}")
        if len(self.length_m) != 2 or not all(math.isfinite(v) and v > 0 for v in self.length_m):
            raise ValueError(f"length_m: expected two positive lengths, got {self.length_m}")
        positive = {
            "resolution_m": self.resolution_m,
            "min_variance_m2": self.min_variance_m2,
            "max_variance_m2": self.max_variance_m2,
            "mahalanobis_threshold": self.mahalanobis_threshold,
            "fusion_ellipse_factor": self.fusion_ellipse_factor,
            "fusion_min_weight": self.fusion_min_weight,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {value}")
        if self.max_variance_m2 <= self.min_variance_m2:
            raise ValueError(
                f"max_variance_m2 ({self.max_variance_m2}) must exceed min_variance_m2 ({self.min_variance_m2})"
            )
        if not (math.isfinite(self.multi_height_noise_m2) and self.multi_height_noise_m2 >= 0):
            raise ValueError(f"multi_height_noise_m2: must be >= 0, got {self.multi_height_noise_m2}")
        if self.min_horizontal_variance_m2 is not None and not (
            math.isfinite(self.min_horizontal_variance_m2) and self.min_horizontal_variance_m2 > 0
        ):
            raise ValueError(f"min_horizontal_variance_m2: must be > 0, got {self.min_horizontal_variance_m2}")
        if not 0.0 <= self.fusion_lower_quantile <= self.fusion_upper_quantile <= 1.0:
            raise ValueError("fusion quantiles: need 0 <= fusion_lower_quantile <= fusion_upper_quantile <= 1")
        if not (math.isfinite(self.fusion_bound_sigmas) and self.fusion_bound_sigmas >= 0):
            raise ValueError(f"fusion_bound_sigmas: must be >= 0, got {self.fusion_bound_sigmas}")
        if min(self.length_m) < self.resolution_m:
            raise ValueError(f"length_m {self.length_m} is smaller than one cell of {self.resolution_m} m")

    @property
    def resolved_min_horizontal_variance_m2(self) -> float:
        """The horizontal variance of a freshly updated cell, m^2."""
        if self.min_horizontal_variance_m2 is not None:
            return self.min_horizontal_variance_m2
        return (self.resolution_m / 2.0) ** 2

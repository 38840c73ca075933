"""Vehicle paths (transect, lawnmower, terrain-following) and drifting pose estimates with a consistent
6x6 covariance, as visual odometry fused with an IMU drifts.

Estimated pose = true pose with errors: x, y, z and yaw random walks (variance growing by q dt per step),
roll and pitch a first-order Gauss-Markov error of fixed variance (an IMU's gravity reference keeps them
bounded). The reported covariance is exactly the error's covariance, so the normalised estimation error
squared (NEES) averages to 6 over many runs (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.rotations import matrix_from_ypr, ypr_from_matrix
from reefmap.geometry.transform import PoseWithCovariance, Transform

__all__ = ["DriftConfig", "TimedPose", "drift_estimates", "lawnmower", "nees", "terrain_following", "transect"]


@dataclass(frozen=True)
class TimedPose:
    """A true vehicle pose `map_from_base` at `stamp_ns`."""

    stamp_ns: int
    map_from_base: Transform


@dataclass(frozen=True)
class DriftConfig:
    """Error growth of the estimated pose."""

    xy_std_m_per_sqrt_s: float = 0.01
    """Random-walk std of x and y, m / sqrt(s)."""
    z_std_m_per_sqrt_s: float = 0.003
    """Random-walk std of z (a pressure sensor keeps depth tight), m / sqrt(s)."""
    yaw_std_rad_per_sqrt_s: float = 0.002
    """Random-walk std of yaw, rad / sqrt(s)."""
    roll_pitch_std_rad: float = 0.004
    """Stationary std of the roll and pitch errors, rad."""
    roll_pitch_correlation_s: float = 5.0
    """Correlation time of the roll and pitch errors, s."""
    initial_std_m: float = 0.001
    """Std of the initial x, y, z error, m."""
    initial_yaw_std_rad: float = 0.001
    """Std of the initial yaw error, rad."""

    def __post_init__(self) -> None:
        for name in (
            "xy_std_m_per_sqrt_s",
            "z_std_m_per_sqrt_s",
            "yaw_std_rad_per_sqrt_s",
            "roll_pitch_std_rad",
            "initial_std_m",
            "initial_yaw_std_rad",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value}")
        if not self.roll_pitch_correlation_s > 0:
            raise ValueError(f"roll_pitch_correlation_s: must be > 0, got {self.roll_pitch_correlation_s}")


def _timed(positions: NDArray, yaws: NDArray, frame_rate_hz: float, pitch_rad: float = 0.0) -> list[TimedPose]:
    if not frame_rate_hz > 0:
        raise ValueError(f"frame_rate_hz: must be > 0, got {frame_rate_hz}")
    period_ns = round(1e9 / frame_rate_hz)
    return [
        TimedPose(k * period_ns, Transform(matrix_from_ypr(yaw, pitch_rad, 0.0), p))
        for k, (p, yaw) in enumerate(zip(positions, yaws, strict=True))
    ]


def transect(
    start_m: tuple[float, float, float], end_m: tuple[float, float, float], speed_m_s: float, frame_rate_hz: float
) -> list[TimedPose]:
    """A straight line at constant speed, heading along it.

    Raises:
        ValueError: non-positive speed or rate, or start == end.
    """
    start, end = np.asarray(start_m, float), np.asarray(end_m, float)
    length = float(np.linalg.norm(end - start))
    if not (speed_m_s > 0 and length > 0):
        raise ValueError("transect: need speed_m_s > 0 and distinct start and end")
    count = int(math.floor(length / speed_m_s * frame_rate_hz)) + 1
    s = np.minimum(np.arange(count) * speed_m_s / frame_rate_hz / length, 1.0)
    positions = start + s[:, None] * (end - start)
    yaw = math.atan2(end[1] - start[1], end[0] - start[0])
    return _timed(positions, np.full(count, yaw), frame_rate_hz)


def lawnmower(
    origin_m: tuple[float, float, float],
    length_m: float,
    lanes: int,
    spacing_m: float,
    speed_m_s: float,
    frame_rate_hz: float,
) -> list[TimedPose]:
    """Back-and-forth lanes along +x / -x, stepping `spacing_m` toward +y at each end (turns included).

    Raises:
        ValueError: non-positive sizes, speed or rate.
    """
    if not (length_m > 0 and lanes >= 1 and spacing_m > 0 and speed_m_s > 0):
        raise ValueError("lawnmower: need positive length, lanes, spacing and speed")
    x0, y0, z0 = origin_m
    corners = []
    for lane in range(lanes):
        xs = (x0, x0 + length_m) if lane % 2 == 0 else (x0 + length_m, x0)
        y = y0 + lane * spacing_m
        corners += [(xs[0], y, z0), (xs[1], y, z0)]
    corners = np.asarray(corners)
    seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    total = seg.sum()
    count = int(math.floor(total / speed_m_s * frame_rate_hz)) + 1
    dist = np.minimum(np.arange(count) * speed_m_s / frame_rate_hz, total)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    idx = np.clip(np.searchsorted(cum, dist, side="right") - 1, 0, len(seg) - 1)
    frac = (dist - cum[idx]) / np.where(seg[idx] > 0, seg[idx], 1.0)
    positions = corners[idx] + frac[:, None] * (corners[idx + 1] - corners[idx])
    direction = corners[idx + 1] - corners[idx]
    yaws = np.arctan2(direction[:, 1], direction[:, 0])
    return _timed(positions, yaws, frame_rate_hz)


def terrain_following(
    path: list[TimedPose], height_at, clearance_m: float, look_ahead_m: float = 1.0
) -> list[TimedPose]:
    """The path with each pose raised or lowered to `clearance_m` above the highest terrain within
    `look_ahead_m` ahead (what a reactive altitude controller holds).

    Args:
        path: poses giving x, y and heading.
        height_at: callable (x, y) -> terrain height (e.g. `Terrain.height_m`).
        clearance_m: altitude above the terrain, metres.
        look_ahead_m: distance ahead over which the highest point is taken.

    Raises:
        ValueError: non-positive clearance.
    """
    if not clearance_m > 0:
        raise ValueError(f"clearance_m: must be > 0, got {clearance_m}")
    out = []
    for pose in path:
        p = pose.map_from_base.translation_m
        yaw = float(ypr_from_matrix(pose.map_from_base.rotation)[0])
        s = np.linspace(0.0, look_ahead_m, 11)
        ground = float(np.max(height_at(p[0] + s * math.cos(yaw), p[1] + s * math.sin(yaw))))
        out.append(TimedPose(pose.stamp_ns, Transform(pose.map_from_base.rotation, [p[0], p[1], ground + clearance_m])))
    return out


def drift_estimates(path: list[TimedPose], cfg: DriftConfig, rng: np.random.Generator) -> list[PoseWithCovariance]:
    """Estimated poses along a true path, with their covariance (x, y, z, roll, pitch, yaw).

    Raises:
        ValueError: if the stamps are not strictly increasing.
    """
    stamps = np.array([p.stamp_ns for p in path], dtype=np.int64)
    if len(stamps) > 1 and np.any(np.diff(stamps) <= 0):
        raise ValueError("drift_estimates: stamps must be strictly increasing")
    walk_rate = (
        np.array([cfg.xy_std_m_per_sqrt_s, cfg.xy_std_m_per_sqrt_s, cfg.z_std_m_per_sqrt_s, cfg.yaw_std_rad_per_sqrt_s])
        ** 2
    )
    walk_var = np.array([cfg.initial_std_m, cfg.initial_std_m, cfg.initial_std_m, cfg.initial_yaw_std_rad]) ** 2
    walk_err = rng.normal(0.0, np.sqrt(walk_var))
    rp_var = cfg.roll_pitch_std_rad**2
    rp_err = rng.normal(0.0, cfg.roll_pitch_std_rad, 2)
    out = []
    for k, pose in enumerate(path):
        if k > 0:
            dt = (stamps[k] - stamps[k - 1]) * 1e-9
            walk_err = walk_err + rng.normal(0.0, np.sqrt(walk_rate * dt))
            walk_var = walk_var + walk_rate * dt
            phi = math.exp(-dt / cfg.roll_pitch_correlation_s)
            rp_err = phi * rp_err + rng.normal(0.0, math.sqrt(rp_var * (1 - phi * phi)), 2)
        yaw, pitch, roll = ypr_from_matrix(pose.map_from_base.rotation)
        rotation = matrix_from_ypr(yaw + walk_err[3], pitch + rp_err[1], roll + rp_err[0])
        translation = pose.map_from_base.translation_m + walk_err[:3]
        cov = np.diag([walk_var[0], walk_var[1], walk_var[2], rp_var, rp_var, walk_var[3]])
        out.append(PoseWithCovariance(Transform(rotation, translation), cov))
    return out


def nees(true: Transform, estimate: PoseWithCovariance) -> float:
    """Normalised estimation error squared e^T P^-1 e of an estimate, e in (x, y, z, roll, pitch, yaw).

    Raises:
        numpy.linalg.LinAlgError: if the covariance is singular.
    """
    dyaw, dpitch, droll = ypr_from_matrix(estimate.transform.rotation) - ypr_from_matrix(true.rotation)
    angles = (np.array([droll, dpitch, dyaw]) + np.pi) % (2 * np.pi) - np.pi
    error = np.concatenate([estimate.transform.translation_m - true.translation_m, angles])
    return float(error @ np.linalg.solve(estimate.covariance, error))

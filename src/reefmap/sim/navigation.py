"""Navigation as vehicles have it: the estimated pose dead-reckoned from a DVL and an attitude sensor.

A DVL measures the vehicle's velocity over the seabed in the vehicle frame, with a scale error fixed over a
dive (its "accuracy, % of distance"), white noise on each measurement and a slowly wandering bias; the heading
comes from a gyro-stabilised compass (AHRS) whose error starts at `initial_heading_sd_deg`, drifts at a rate
fixed over the dive (a gyro bias, "deg/min") and jitters; roll and pitch, levelled by gravity, wander about the
truth; a pressure sensor gives the depth with a small correlated error and no drift. The position is the sum of
the measured velocities rotated by the estimated attitude, the depth the pressure sensor's.

The presets (`NAV_PRESETS`, `reefmap simulate scenario --nav`, `reefmap experiment --nav`) span the figures
datasheets and field reports give (docs/dataset.md, "Navigation"): DVL accuracy 0.3 / 0.5 / 1 % of distance,
heading drift 0.1 / 0.3 / 1 deg/min, attitude jitter 0.02 / 0.05 / 0.15 deg, depth 2 / 5 / 15 mm.

Each estimate carries the (x, y, z, roll, pitch, yaw) covariance of the errors the model accumulates to that
frame, to first order, with the correlation of the heading's error and the position's across the track
(`dead_reckoning_estimates`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.rotations import matrix_from_ypr, ypr_from_matrix
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.sim.trajectory import TimedPose

__all__ = ["NAV_PRESETS", "DeadReckoningConfig", "dead_reckoning_estimates", "nav_preset"]


@dataclass(frozen=True)
class DeadReckoningConfig:
    """Errors of DVL + AHRS + pressure-sensor dead reckoning (YAML section `nav` of the simulator's config)."""

    velocity_scale_sd: float = 0.005
    """Standard deviation of the DVL's scale error, fixed over a dive, as a share of the distance travelled."""
    velocity_noise_m_s: float = 0.01
    """Standard deviation of the white noise on each frame's DVL velocity, m/s (per axis)."""
    velocity_bias_walk_m_s_per_sqrt_s: float = 0.0005
    """Random walk of the DVL's velocity bias, m/s per sqrt(s) (per axis)."""
    heading_drift_sd_deg_min: float = 0.3
    """Standard deviation of the heading's drift rate, fixed over a dive (a gyro bias), degrees per minute."""
    initial_heading_sd_deg: float = 0.5
    """Standard deviation of the heading error at the start, degrees."""
    attitude_jitter_sd_deg: float = 0.05
    """Stationary standard deviation of the attitude's jitter about each axis, degrees."""
    attitude_jitter_correlation_s: float = 1.0
    """Correlation time of the jitter, seconds."""
    roll_pitch_sd_deg: float = 0.1
    """Stationary standard deviation of the roll and pitch errors (levelled by gravity), degrees."""
    roll_pitch_correlation_s: float = 30.0
    """Correlation time of the roll and pitch errors, seconds."""
    depth_sd_m: float = 0.005
    """Stationary standard deviation of the pressure sensor's depth error, metres."""
    depth_correlation_s: float = 2.0
    """Correlation time of the depth error, seconds."""
    initial_sd_m: float = 0.001
    """Standard deviation of the initial horizontal position error, metres."""

    def __post_init__(self) -> None:
        for name in (
            "velocity_scale_sd",
            "velocity_noise_m_s",
            "velocity_bias_walk_m_s_per_sqrt_s",
            "heading_drift_sd_deg_min",
            "initial_heading_sd_deg",
            "attitude_jitter_sd_deg",
            "roll_pitch_sd_deg",
            "depth_sd_m",
            "initial_sd_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"nav.{name}: must be a finite number >= 0, got {value}")
        for name in ("attitude_jitter_correlation_s", "roll_pitch_correlation_s", "depth_correlation_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"nav.{name}: must be > 0, got {value}")


NAV_PRESETS: dict[str, DeadReckoningConfig] = {
    "good": DeadReckoningConfig(
        velocity_scale_sd=0.003,
        velocity_noise_m_s=0.003,
        velocity_bias_walk_m_s_per_sqrt_s=0.0002,
        heading_drift_sd_deg_min=0.1,
        initial_heading_sd_deg=0.2,
        attitude_jitter_sd_deg=0.02,
        roll_pitch_sd_deg=0.05,
        depth_sd_m=0.002,
    ),
    "typical": DeadReckoningConfig(),
    "poor": DeadReckoningConfig(
        velocity_scale_sd=0.01,
        velocity_noise_m_s=0.03,
        velocity_bias_walk_m_s_per_sqrt_s=0.002,
        heading_drift_sd_deg_min=1.0,
        initial_heading_sd_deg=2.0,
        attitude_jitter_sd_deg=0.15,
        roll_pitch_sd_deg=0.3,
        depth_sd_m=0.015,
    ),
}
"""Dead-reckoning presets by name: a fibre-optic-gyro INS with a good DVL, a MEMS AHRS with a DVL as small
vehicles carry them, and a compass near thrusters with a low-cost DVL."""


def nav_preset(name: str) -> DeadReckoningConfig:
    """The preset called `name`.

    Raises:
        ValueError: an unknown name (the message lists the presets).
    """
    if name not in NAV_PRESETS:
        raise ValueError(f"--nav: unknown preset {name!r}; one of {', '.join(NAV_PRESETS)}")
    return NAV_PRESETS[name]


def _markov(previous: NDArray, sd: float, dt_s: float, correlation_s: float, rng: np.random.Generator) -> NDArray:
    """One step of a first-order Gauss-Markov process of stationary standard deviation `sd`."""
    phi = math.exp(-dt_s / correlation_s)
    return phi * previous + rng.normal(0.0, sd * math.sqrt(1.0 - phi * phi), np.shape(previous))


def dead_reckoning_estimates(
    path: list[TimedPose], cfg: DeadReckoningConfig, rng: np.random.Generator
) -> list[PoseWithCovariance]:
    """Estimated poses along a true path as DVL + AHRS dead reckoning gives them, with their covariance.

    The DVL's velocity of each step is the true one between the two poses, in the vehicle frame, times
    (1 + scale error) plus bias and noise; the estimated position adds it rotated by the estimated attitude.

    Args:
        path: true poses, stamps strictly increasing.
        cfg: the error model.
        rng: the random source (one run's errors).

    Returns:
        One estimate per pose; covariance (6, 6) over (x, y, z, roll, pitch, yaw), m^2 and rad^2.

    Raises:
        ValueError: if the stamps are not strictly increasing.
    """
    stamps = np.array([p.stamp_ns for p in path], dtype=np.int64)
    if len(stamps) > 1 and np.any(np.diff(stamps) <= 0):
        raise ValueError("dead_reckoning_estimates: stamps must be strictly increasing")
    deg = math.radians
    scale = rng.normal(0.0, cfg.velocity_scale_sd)
    drift_rate = rng.normal(0.0, deg(cfg.heading_drift_sd_deg_min) / 60.0)
    heading0 = rng.normal(0.0, deg(cfg.initial_heading_sd_deg))
    jitter = rng.normal(0.0, deg(cfg.attitude_jitter_sd_deg), 3)
    roll_pitch = rng.normal(0.0, deg(cfg.roll_pitch_sd_deg), 2)
    depth_error = rng.normal(0.0, cfg.depth_sd_m)
    bias = np.zeros(3)
    position = path[0].map_from_base.translation_m + np.append(rng.normal(0.0, cfg.initial_sd_m, 2), 0.0)
    variance = _Variance(cfg)
    out = []
    for k, pose in enumerate(path):
        true = pose.map_from_base
        if k > 0:
            dt = (stamps[k] - stamps[k - 1]) * 1e-9
            jitter = _markov(jitter, deg(cfg.attitude_jitter_sd_deg), dt, cfg.attitude_jitter_correlation_s, rng)
            roll_pitch = _markov(roll_pitch, deg(cfg.roll_pitch_sd_deg), dt, cfg.roll_pitch_correlation_s, rng)
            depth_error = _markov(depth_error, cfg.depth_sd_m, dt, cfg.depth_correlation_s, rng)
            bias = bias + rng.normal(0.0, cfg.velocity_bias_walk_m_s_per_sqrt_s * math.sqrt(dt), 3)
            previous = path[k - 1].map_from_base
            velocity_base = previous.rotation.T @ (true.translation_m - previous.translation_m) / dt
            measured = velocity_base * (1.0 + scale) + bias + rng.normal(0.0, cfg.velocity_noise_m_s, 3)
            position = position + out[-1].transform.rotation @ measured * dt
            variance.step(dt, (true.translation_m - previous.translation_m)[:2])
        t_s = (stamps[k] - stamps[0]) * 1e-9
        yaw, pitch, roll = ypr_from_matrix(true.rotation)
        level_error = roll_pitch + jitter[:2]  # roll, pitch
        heading_error = heading0 + drift_rate * t_s + jitter[2]
        rotation = matrix_from_ypr(yaw + heading_error, pitch + level_error[1], roll + level_error[0])
        translation = np.array([position[0], position[1], true.translation_m[2] + depth_error])
        out.append(PoseWithCovariance(Transform(rotation, translation), variance.covariance(t_s)))
    return out


class _Variance:
    """The covariance the model's errors accumulate along a path, to first order. The scale error and the
    initial heading error move the position by a multiple of the net displacement D (along it and across it),
    the drift rate by a multiple of the time-weighted displacement M = sum(t_i dp_i) across it: those terms are
    exact outer products. Noise, bias and the heading's jitter are random walks, counted the same along both
    axes."""

    def __init__(self, cfg: DeadReckoningConfig) -> None:
        self.cfg = cfg
        self.displacement_m = np.zeros(2)
        self.moment_m_s = np.zeros(2)
        self.walk_m2 = cfg.initial_sd_m**2
        self.time_s = 0.0

    def step(self, dt_s: float, step_m: NDArray) -> None:
        """Account for one step of `dt_s` seconds and (2,) horizontal displacement `step_m`."""
        cfg = self.cfg
        # the step is rotated by the heading estimated at its start
        self.moment_m_s = self.moment_m_s + self.time_s * step_m
        self.time_s += dt_s
        self.displacement_m = self.displacement_m + step_m
        speed = float(np.linalg.norm(step_m)) / dt_s
        jitter = math.radians(cfg.attitude_jitter_sd_deg)
        # white velocity noise, and the correlated jitter turning the velocity: random walks of the position
        self.walk_m2 += (cfg.velocity_noise_m_s * dt_s) ** 2
        self.walk_m2 += (speed * jitter) ** 2 * 2.0 * cfg.attitude_jitter_correlation_s * dt_s

    def covariance(self, t_s: float) -> NDArray[np.float64]:
        """(6, 6) over (x, y, z, roll, pitch, yaw) at `t_s` seconds into the path."""
        cfg = self.cfg
        deg = math.radians
        drift_sd = deg(cfg.heading_drift_sd_deg_min) / 60.0
        d, m = self.displacement_m, self.moment_m_s
        across_d, across_m = np.array([-d[1], d[0]]), np.array([-m[1], m[0]])
        # a random-walk velocity bias integrated over time: variance t^3 / 3 of its rate
        bias_m2 = cfg.velocity_bias_walk_m_s_per_sqrt_s**2 * self.time_s**3 / 3.0
        cov = np.zeros((6, 6))
        cov[:2, :2] = (
            cfg.velocity_scale_sd**2 * np.outer(d, d)
            + deg(cfg.initial_heading_sd_deg) ** 2 * np.outer(across_d, across_d)
            + drift_sd**2 * np.outer(across_m, across_m)
            + (self.walk_m2 + bias_m2) * np.eye(2)
        )
        # the heading's errors and the position's across the track are one error: their covariance
        cov[:2, 5] = cov[5, :2] = deg(cfg.initial_heading_sd_deg) ** 2 * across_d + drift_sd**2 * t_s * across_m
        attitude = deg(cfg.attitude_jitter_sd_deg) ** 2
        cov[2, 2] = cfg.depth_sd_m**2
        cov[3, 3] = cov[4, 4] = deg(cfg.roll_pitch_sd_deg) ** 2 + attitude
        cov[5, 5] = deg(cfg.initial_heading_sd_deg) ** 2 + (drift_sd * t_s) ** 2 + attitude
        return cov

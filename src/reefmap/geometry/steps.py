"""The navigation's frame-to-frame steps with their jitter filtered out: a constant-velocity Kalman filter.

Dead reckoning and odometry place each frame with an error that is mostly the sum of the errors of the steps
before it, and each step's error is nearly independent of the last: white velocity noise, integrated. Over a
few frames that noise is a large part of a short step (the simulator's default drift: 4.2 mm on a 0.08 m step,
5 %), while a vehicle holding its course changes its velocity slowly. The plane sweep needs the steps between a
frame and the frames a few steps back, not the absolute positions, so `StepFilter` estimates the vehicle's
velocity in its own base frame from the navigation's steps (each a measurement with the navigation's own
covariance growth between the two frames as its noise) under a random walk of that velocity, and integrates the
estimate into a track: positions in a frame that follows the map's up to a slowly moving offset, whose
differences over a few frames are the steps the sweeps use. Rotations stay the navigation's.

A step's noise is the navigation's position-covariance growth between the two frames, the error that dead
reckoning accumulates; along a direction in which the covariance does not grow while it does in others (a
pressure sensor's depth beside a DVL's x and y) the navigation measures the position absolutely, and the step's
noise there is the two positions' own variances summed.

The velocity is filtered in the base frame (surge, sway, heave) because a vehicle on a turn keeps its speed
along its own axes, not the map's; each axis has its own random walk (a commanded climb changes the heave
quickly, the surge rarely). A step that the filter cannot explain (an innovation beyond `gate_chi2`: a
position fix, a thrust change), a gap longer than `max_gap_s`, or a navigation covariance that shrank (a fix)
restarts the velocity from that step; `StepFilter.restarts` counts them by reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.transform import PoseWithCovariance, Transform

__all__ = ["RESTART_REASONS", "StepFilter", "StepFilterConfig", "TrackedPose", "step_covariance"]

RESTART_REASONS: tuple[str, ...] = ("gap", "jump", "fix")

# the covariance shrank (a fix) when an eigenvalue of its change is below minus this share of its largest entry
# (rounding in a log's text leaves far less)
_SHRINK_TOLERANCE = 1e-6
# a direction whose covariance growth is below this share of the largest growth is one the navigation measures
# absolutely (depth from pressure beside dead-reckoned x and y)
_FLAT_GROWTH = 1e-6


@dataclass(frozen=True)
class StepFilterConfig:
    """How the navigation's steps are filtered before the sweeps use them (YAML section `motion.steps`)."""

    enabled: bool = True
    """Filter the steps (False: the sweeps use the navigation's own steps and its covariance growth)."""
    velocity_walk_m_s: tuple[float, float, float] = (0.002, 0.002, 0.05)
    """How fast the vehicle's velocity wanders along its surge, sway and heave axes: the standard deviation of
    its change over one second, m/s (a random walk: over t seconds, this times sqrt(t)). The defaults hold a
    survey speed to about 1 cm/s over 25 s and let a climb or a descent start within a frame or two."""
    gate_chi2: float = 16.27
    """Largest squared Mahalanobis distance of a step from the filter's prediction (3 degrees of freedom; the
    default is chi-square's 0.999 quantile); a step beyond it restarts the velocity ("jump")."""
    max_gap_s: float = 1.0
    """A longer time between two frames restarts the velocity ("gap"), seconds."""

    def __post_init__(self) -> None:
        walk = self.velocity_walk_m_s
        if len(walk) != 3 or not all(isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in walk):
            raise ValueError(f"motion.steps.velocity_walk_m_s: expected three finite values > 0, got {walk!r}")
        for name in ("gate_chi2", "max_gap_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"motion.steps.{name}: must be finite and > 0, got {value}")


@dataclass(frozen=True)
class TrackedPose:
    """A frame's pose for the sweeps: the navigation's rotation at a position of the filtered track.

    Attributes:
        stamp_ns: the frame's time.
        track_from_base: the vehicle in the track frame (differences of its positions over a few frames are the
            filtered steps; rotation the navigation's).
        position_cov: (3, 3) the navigation's position covariance, m^2, map frame.
        velocity_cov: (3, 3) covariance of the filtered velocity, (m/s)^2, map frame; None where the steps are
            the navigation's own.
    """

    stamp_ns: int
    track_from_base: Transform
    position_cov: NDArray[np.float64]
    velocity_cov: NDArray[np.float64] | None = None

    @staticmethod
    def of_navigation(stamp_ns: int, map_from_base: PoseWithCovariance) -> TrackedPose:
        """The navigation's own pose as the track (no filter)."""
        return TrackedPose(
            int(stamp_ns), map_from_base.transform, np.asarray(map_from_base.covariance, dtype=np.float64)[:3, :3]
        )


def step_covariance(reference: TrackedPose, source: TrackedPose) -> NDArray[np.float64]:
    """(3, 3) covariance of the error of the step from `source` to `reference`, m^2, map frame.

    With the filter: the reference's velocity covariance times the squared time between them (over a few frames
    the filtered velocity's error hardly changes, so the steps' errors add up in full). Without: the
    navigation's position covariance growth between the two frames (errors that accumulate, as dead reckoning's
    do; zero for a navigation that reports none).

    Raises:
        Nothing.
    """
    if reference.velocity_cov is None:
        return reference.position_cov - source.position_cov
    dt_s = (reference.stamp_ns - source.stamp_ns) * 1e-9
    return dt_s * dt_s * reference.velocity_cov


class StepFilter:
    """The filtered track of a stream of navigation poses (module docstring).

    `propose` gives a frame's `TrackedPose` without changing the filter; `accept` then takes that frame in (a
    frame the map refuses leaves no trace, as with the sensors' `measure` and `push`).

    Args:
        config: the filter's settings (`enabled` False: every frame's track is the navigation's pose).
    """

    def __init__(self, config: StepFilterConfig | None = None) -> None:
        self.config = config or StepFilterConfig()
        self._walk_var = np.square(np.asarray(self.config.velocity_walk_m_s, dtype=np.float64))
        # (stamp_ns, map_from_base, position covariance, track position, velocity (base frame) and its covariance)
        self._last: tuple | None = None
        self._pending: tuple | None = None
        self.restarts: dict[str, int] = dict.fromkeys(RESTART_REASONS, 0)
        """Accepted frames whose step restarted the velocity, by reason (module docstring)."""

    def propose(self, stamp_ns: int, map_from_base: PoseWithCovariance) -> TrackedPose:
        """The frame's pose on the track, were it accepted next.

        Args:
            stamp_ns: the frame's time, after the last accepted frame's.
            map_from_base: the navigation's pose with its covariance.

        Returns:
            `TrackedPose`.

        Raises:
            ValueError: a stamp not after the last accepted frame's.
        """
        if not self.config.enabled:
            return TrackedPose.of_navigation(stamp_ns, map_from_base)
        position_cov = np.asarray(map_from_base.covariance, dtype=np.float64)[:3, :3]
        last = self._last
        if last is None:  # the first frame starts the track at the navigation's position
            track = map_from_base.transform.translation_m
            self._pending = (int(stamp_ns), map_from_base.transform, position_cov, track, None, None, None)
            return TrackedPose(int(stamp_ns), map_from_base.transform, position_cov)
        stamp0, pose0, cov0, track0, velocity, velocity_cov = last
        dt_s = (int(stamp_ns) - stamp0) * 1e-9
        if not dt_s > 0:
            raise ValueError(f"stamp_ns: {stamp_ns} is not after the last accepted frame's ({stamp0})")
        rotation0 = pose0.rotation
        measured = rotation0.T @ (map_from_base.transform.translation_m - pose0.translation_m) / dt_s
        growth = position_cov - cov0
        growth = 0.5 * (growth + growth.T)
        growth_values, growth_vectors = np.linalg.eigh(growth)
        reason = self._restart_reason(dt_s, growth_values, cov0)
        # a navigation that reports no growth claims its step exact: the filter takes it as is, ungated
        certain = not float(growth_values[-1]) > 0
        step_cov = growth if certain else _step_noise(growth, growth_values, growth_vectors, cov0, position_cov)
        measured_cov = rotation0.T @ step_cov @ rotation0 / (dt_s * dt_s)
        predicted_cov = None if velocity_cov is None else velocity_cov + np.diag(self._walk_var * dt_s)
        if reason is None and predicted_cov is not None:
            innovation = measured - velocity
            innovation_cov = predicted_cov + measured_cov
            distance = float(innovation @ np.linalg.solve(innovation_cov, innovation))
            if distance > self.config.gate_chi2 and not certain:
                reason = "jump"
            else:
                gain = np.linalg.solve(innovation_cov, predicted_cov).T
                velocity = velocity + gain @ innovation
                velocity_cov = (np.eye(3) - gain) @ predicted_cov
                velocity_cov = 0.5 * (velocity_cov + velocity_cov.T)
        if reason is not None or predicted_cov is None:
            # the step alone: the velocity it measures, with its noise and one step of the walk (none for a step
            # the navigation claims exact, which the filter keeps as it is)
            walk = np.zeros(3) if certain else self._walk_var * dt_s
            velocity, velocity_cov = measured, _psd(measured_cov) + np.diag(walk)
        track = track0 + rotation0 @ velocity * dt_s
        # after a restart the next step starts the velocity afresh (a jump's velocity is not the vehicle's)
        state = (velocity, velocity_cov) if reason is None else (None, None)
        self._pending = (int(stamp_ns), map_from_base.transform, position_cov, track, *state, reason)
        return TrackedPose(
            int(stamp_ns),
            Transform(map_from_base.transform.rotation, track),
            position_cov,
            rotation0 @ velocity_cov @ rotation0.T,
        )

    def accept(self, tracked: TrackedPose) -> None:
        """Take in the frame last given to `propose`.

        Raises:
            ValueError: `tracked` is not the pose `propose` last returned.
        """
        if not self.config.enabled:
            return
        pending = self._pending
        if pending is None or pending[0] != tracked.stamp_ns:
            raise ValueError("StepFilter.accept: the frame must be the one last given to propose")
        stamp, pose, cov, track, velocity, velocity_cov, reason = pending
        if reason is not None:
            self.restarts[reason] += 1
        self._last = (stamp, pose, cov, track, velocity, velocity_cov)
        self._pending = None

    def _restart_reason(self, dt_s: float, growth_values: NDArray, last_cov: NDArray) -> str | None:
        """Why the step restarts the velocity, or None; `growth_values` are the covariance growth's eigenvalues."""
        if dt_s > self.config.max_gap_s:
            return "gap"
        scale = max(float(np.max(np.abs(last_cov))), 1e-12)
        if float(growth_values[0]) < -_SHRINK_TOLERANCE * scale:
            return "fix"
        return None


def _step_noise(
    growth: NDArray, values: NDArray, vectors: NDArray, last_cov: NDArray, cov: NDArray
) -> NDArray[np.float64]:
    """(3, 3) covariance of a navigation step's error, map frame: the position covariance's growth (its
    eigenvalues `values`, ascending, and `vectors`), and along the directions in which it does not grow while it
    does in others (an axis measured absolutely, as a pressure sensor's depth beside a DVL's dead-reckoned x and
    y) the two positions' own variances summed: their errors are not the accumulating kind the growth counts, and
    are taken as independent."""
    flat = vectors[:, values <= _FLAT_GROWTH * float(values[-1])]
    if flat.shape[1] == 0:
        return growth
    projector = flat @ flat.T
    return (vectors * np.clip(values, 0, None)) @ vectors.T + projector @ (last_cov + cov) @ projector


def _psd(cov: NDArray) -> NDArray[np.float64]:
    """The nearest positive semi-definite matrix (negative eigenvalues set to 0)."""
    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    return (vectors * np.clip(values, 0, None)) @ vectors.T

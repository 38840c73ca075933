"""The length of a relative pose's translation from the source's own ranges.

The epipolar fit (`reefmap.ranging.motion.pose_refine`) fixes the rotation and the direction of the step
between two frames, not its length. The source frame's ranged cells do: a match of a source cell in the
reference is the same surface point seen along two rays, and with the rotation and the direction fixed the
source's range of that point is the step's length times `unit_step_ranges`, the range a step of length 1 would
give. Each match whose source range r_i is known says ln L = ln r_i - ln rho_i, with the variance of the
match's angle along its epipolar line (`residual_sd_px`) and of the source's range.

The matches share one error: the source's ranges were themselves made with the source's relative poses, whose
length error scales them all alike (`scale_var`, a relative variance). That error is independent of the
navigation's error on this step (a dead-reckoning error accumulates in increments that do not overlap), so
fusing the two (`fuse_step_length`, a Kalman update of the pose error along the step) averages the
navigation's step lengths over the frames behind the source instead of taking this step's alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.columns import cross_columns, dot_columns
from reefmap.geometry.rotations import matrix_from_axis_angle
from reefmap.geometry.transform import Transform

__all__ = [
    "StepLength",
    "fuse_step_length",
    "length_agrees",
    "step_length_from_ranges",
    "unit_step_ranges",
    "unit_step_ranges_reference",
]

_MIN_PARALLAX_RAD = 1e-3
"""Rays closer to parallel than this give no usable range (a point near the epipole)."""
_ANGLE_STEP_RAD = 1e-5
"""Finite-difference step of the reference ray along its epipolar line."""
_HUBER_K = 1.345


@dataclass(frozen=True)
class StepLength:
    """The source's ranges' verdict on the step's length.

    Attributes:
        log_ratio: ln(length the ranges give / the pose's length).
        var: its variance (the matches' scatter and the source's scale error `scale_var`).
        matches: matches that entered.
    """

    log_ratio: float
    var: float
    matches: int


def unit_step_ranges(
    rays_source: NDArray, rays_reference: NDArray, reference_from_source: Transform
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each match's source range for a step of unit length in the pose's direction, and the derivative of its
    logarithm by the reference ray's angle along the epipolar line (a compiled kernel;
    `unit_step_ranges_reference` is the same in NumPy).

    In the reference frame the source centre is c = u (the unit direction of the translation) and the source ray
    d = R f; the point is c + rho d = mu g, so rho = ((g x c) . (d x g)) / |d x g|^2. The derivative is a finite
    difference of 1e-5 rad with the reference ray turned within the epipolar plane (normal u x d).

    Args:
        rays_source, rays_reference: (M, 3) unit rays of the matches in each frame.
        reference_from_source: the relative pose (its translation's length is ignored).

    Returns:
        ((M,) rho, (M,) d ln(rho) / d angle, per radian); NaN where the rays are within 1 mrad of parallel or
        the point lies behind either camera.

    Raises:
        ValueError: rays that do not agree in shape, or a pose without translation.
    """
    f, g, t, length = _checked(rays_source, rays_reference, reference_from_source)
    d = np.ascontiguousarray(f @ np.asarray(reference_from_source.rotation, dtype=np.float64).T)
    return _unit_step_kernel(d, np.ascontiguousarray(g), t / length)


def _checked(rays_source, rays_reference, reference_from_source):
    f = np.asarray(rays_source, dtype=np.float64).reshape(-1, 3)
    g = np.asarray(rays_reference, dtype=np.float64).reshape(-1, 3)
    if f.shape != g.shape:
        raise ValueError(f"unit_step_ranges: {len(f)} source rays but {len(g)} reference rays")
    t = np.asarray(reference_from_source.translation_m, dtype=np.float64)
    length = float(np.linalg.norm(t))
    if not length > 0:
        raise ValueError("unit_step_ranges: the relative pose has no translation")
    return f, g, t, length


@numba.njit(cache=True, error_model="numpy")
def _unit_step_kernel(d, g, u):  # pragma: no cover - compiled
    m = d.shape[0]
    rho = np.full(m, np.nan)
    slope = np.full(m, np.nan)
    min_dd = math.sin(_MIN_PARALLAX_RAD) ** 2
    ux, uy, uz = u[0], u[1], u[2]
    for i in range(m):
        dx, dy, dz = d[i, 0], d[i, 1], d[i, 2]
        gx, gy, gz = g[i, 0], g[i, 1], g[i, 2]
        r0 = _rho_one(ux, uy, uz, dx, dy, dz, gx, gy, gz, min_dd)
        if not math.isfinite(r0):
            continue
        # n = u x d, the epipolar plane's normal; a = n x g turns g within the plane
        nx, ny, nz = uy * dz - uz * dy, uz * dx - ux * dz, ux * dy - uy * dx
        ax, ay, az = ny * gz - nz * gy, nz * gx - nx * gz, nx * gy - ny * gx
        scale = _ANGLE_STEP_RAD / max(math.sqrt(ax * ax + ay * ay + az * az), 1e-300)
        tx, ty, tz = gx + scale * ax, gy + scale * ay, gz + scale * az
        norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        r1 = _rho_one(ux, uy, uz, dx, dy, dz, tx / norm, ty / norm, tz / norm, min_dd)
        rho[i] = r0
        if r1 > 0:
            slope[i] = (math.log(r1) - math.log(r0)) / _ANGLE_STEP_RAD
    return rho, slope


@numba.njit(cache=True, error_model="numpy")
def _rho_one(ux, uy, uz, dx, dy, dz, gx, gy, gz, min_dd):  # pragma: no cover - compiled
    # c = d x g, rho = ((g x u) . c) / |c|^2, mu = ((d x u) . c) / |c|^2
    cx, cy, cz = dy * gz - dz * gy, dz * gx - dx * gz, dx * gy - dy * gx
    cc = cx * cx + cy * cy + cz * cz
    if cc <= min_dd:
        return np.nan
    rho = ((gy * uz - gz * uy) * cx + (gz * ux - gx * uz) * cy + (gx * uy - gy * ux) * cz) / cc
    mu = ((dy * uz - dz * uy) * cx + (dz * ux - dx * uz) * cy + (dx * uy - dy * ux) * cz) / cc
    return rho if rho > 0 and mu > 0 else np.nan


def unit_step_ranges_reference(
    rays_source: NDArray, rays_reference: NDArray, reference_from_source: Transform
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`unit_step_ranges` in plain NumPy, the compiled kernel's reference: the same arguments, results and
    errors."""
    f, g, t, length = _checked(rays_source, rays_reference, reference_from_source)
    u = (t / length).reshape(3, 1)
    d = np.asarray(reference_from_source.rotation) @ f.T
    g = g.T
    rho = _rho(u, d, g)
    # the reference ray turned within the epipolar plane (normal u x d), across itself
    along = cross_columns(cross_columns(u, d), g)
    along /= np.maximum(np.sqrt(dot_columns(along, along)), 1e-300)
    turned = g + _ANGLE_STEP_RAD * along
    turned /= np.sqrt(dot_columns(turned, turned))
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (np.log(_rho(u, d, turned)) - np.log(rho)) / _ANGLE_STEP_RAD
    return rho, np.where(np.isfinite(rho), slope, np.nan)


def _rho(u: NDArray, d: NDArray, g: NDArray) -> NDArray[np.float64]:
    dxg = cross_columns(d, g)
    dd = dot_columns(dxg, dxg)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = dot_columns(cross_columns(g, u), dxg) / dd
        mu = dot_columns(cross_columns(d, u), dxg) / dd
    ok = (dd > math.sin(_MIN_PARALLAX_RAD) ** 2) & (rho > 0) & (mu > 0)
    return np.where(ok, rho, np.nan)


def step_length_from_ranges(
    rays_source: NDArray,
    rays_reference: NDArray,
    source_range_m: NDArray,
    source_range_var_m2: NDArray,
    scale_var: float,
    reference_from_source: Transform,
    angle_sd_rad: float,
    min_matches: int,
) -> StepLength | None:
    """The step's length the source's ranges give (module docstring), or None where fewer than `min_matches`
    matches have a finite range, variance and parallax.

    Args:
        rays_source, rays_reference: (M, 3) unit rays of the matches.
        source_range_m, source_range_var_m2: (M,) the source's ranges of the matched cells and their variances.
        scale_var: relative variance of the source's range scale (its own relative poses' length error).
        reference_from_source: the refined relative pose.
        angle_sd_rad: standard deviation of a match's angle along its epipolar line, radians.
        min_matches: fewest usable matches.

    Returns:
        `StepLength`: a robust (Huber) weighted mean of ln(r_i / rho_i) - ln L, its variance the larger of
        the weights' and the scatter's plus `scale_var`.

    Raises:
        ValueError: arrays that do not agree, or a negative or non-finite `scale_var` or `angle_sd_rad`.
    """
    r = np.asarray(source_range_m, dtype=np.float64).reshape(-1)
    var_r = np.asarray(source_range_var_m2, dtype=np.float64).reshape(-1)
    if not (len(r) == len(var_r) == len(np.reshape(rays_source, (-1, 3)))):
        raise ValueError("step_length_from_ranges: rays, ranges and variances must agree in length")
    for name, value in (("scale_var", scale_var), ("angle_sd_rad", angle_sd_rad)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"step_length_from_ranges: {name} must be a finite number >= 0, got {value}")
    rho, slope = unit_step_ranges(rays_source, rays_reference, reference_from_source)
    with np.errstate(invalid="ignore", divide="ignore"):
        y = np.log(r) - np.log(rho) - math.log(float(np.linalg.norm(reference_from_source.translation_m)))
        var = (slope * angle_sd_rad) ** 2 + var_r / r**2
    ok = np.isfinite(y) & np.isfinite(var) & (var > 0) & (r > 0)
    if int(ok.sum()) < min_matches:
        return None
    y, weight = y[ok], 1.0 / var[ok]
    centre = _weighted_median(y, weight)
    for _ in range(3):
        z = (y - centre) * np.sqrt(weight)
        huber = np.where(np.abs(z) <= _HUBER_K, 1.0, _HUBER_K / np.maximum(np.abs(z), 1e-300))
        centre = float(np.sum(huber * weight * y) / np.sum(huber * weight))
    z = (y - centre) * np.sqrt(weight)
    inlier = np.abs(z) <= 3.0 * _HUBER_K
    # matches on one surface are not independent to the last digit: the scatter, where it exceeds the weights'
    # promise, sets the variance of the mean
    scatter = float(np.mean(z[inlier] ** 2)) if inlier.any() else 1.0
    mean_var = max(scatter, 1.0) / float(np.sum(weight[inlier])) if inlier.any() else math.inf
    return StepLength(centre, mean_var + scale_var, int(ok.sum()))


def _weighted_median(values: NDArray, weights: NDArray) -> float:
    order = np.argsort(values)
    cumulative = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cumulative, 0.5 * cumulative[-1])])


def length_agrees(reference_from_source: Transform, covariance: NDArray, step: StepLength, gate_sd: float) -> bool:
    """Whether the ranges' length lies within `gate_sd` standard deviations of the pose's, the deviation's variance
    the pose's length variance plus the measurement's (the innovation test of a Kalman update). A length far off
    the navigation's is of ranges that are not the step's: cells past the sweep's reach whose short peaks alone
    were kept, a source whose ranges drifted; fusing it would pass its error on to every later step.

    Raises:
        ValueError: as `fuse_step_length`.
    """
    _, _, innovation, innovation_var = _innovation(reference_from_source, covariance, step)
    return innovation**2 <= gate_sd**2 * innovation_var


def _innovation(reference_from_source: Transform, covariance: NDArray, step: StepLength):
    """(P, h, z, S): the covariance, the measurement's derivative, the innovation in metres and its variance."""
    cov = np.asarray(covariance, dtype=np.float64)
    if cov.shape != (6, 6):
        raise ValueError(f"fuse_step_length: expected a (6, 6) covariance, got {cov.shape}")
    t = np.asarray(reference_from_source.translation_m, dtype=np.float64)
    length = float(np.linalg.norm(t))
    if not length > 0:
        raise ValueError("fuse_step_length: the relative pose has no translation")
    if not (math.isfinite(step.var) and step.var > 0):
        raise ValueError(f"fuse_step_length: the length's variance must be > 0, got {step.var}")
    # the measurement in metres, so that a certain one moves the length exactly onto it
    measured = length * math.exp(step.log_ratio)
    h = np.concatenate([t / length, np.zeros(3)])
    return cov, h, measured - length, float(h @ cov @ h) + step.var * measured**2


def fuse_step_length(
    reference_from_source: Transform, covariance: NDArray, step: StepLength
) -> tuple[Transform, NDArray[np.float64]]:
    """The relative pose and its (6, 6) covariance of delta = (v, w) after the measurement of its length.

    A Kalman update with the measured length L exp(log_ratio), of variance var times its square (its derivative
    by delta: u on v, 0 on w, u the step's direction): the pose moves by delta = K z (applied on the left, as the
    refinement's steps), the covariance becomes P - K S K^T.

    Raises:
        ValueError: a covariance that is not (6, 6), a pose without translation, or a non-positive variance.
    """
    cov, h, innovation, innovation_var = _innovation(reference_from_source, covariance, step)
    gain = cov @ h / innovation_var
    delta = gain * innovation
    turn = matrix_from_axis_angle(delta[3:])
    moved = Transform(turn @ reference_from_source.rotation, turn @ reference_from_source.translation_m + delta[:3])
    updated = cov - np.outer(gain, gain) * innovation_var
    return moved, 0.5 * (updated + updated.T)

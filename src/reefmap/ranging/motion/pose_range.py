"""How far a relative pose's error moves the ranges triangulated with it.

The sweep ranges a reference ray f where it meets the source's ray g through the source centre c (both in the
reference frame): r f = c + s g, so r = ((c x g) . (f x g)) / |f x g|^2 (the least-squares intersection, exact
for rays that meet). A pose error delta = (v, w) applied on the left of reference_from_source, as
`reefmap.ranging.motion.pose_refine` gives its covariance, moves the source to c' = Exp(w) c + v and turns its
ray to g' = Exp(w) g while the source's image, and so its ray in its own frame, stays. To first order the range
moves by J delta, and a pose covariance S gives the range variance J S J^T.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.columns import cross_columns, dot_columns
from reefmap.geometry.transform import Transform, validate_covariance

__all__ = ["MIN_PARALLAX_RAD", "pose_range_jacobian", "pose_range_variance", "pose_range_variance_reference"]

MIN_PARALLAX_RAD = 1e-6
"""Angle between the two rays below which a range has no finite derivative (a ray along the baseline)."""
_MIN_BB = math.sin(MIN_PARALLAX_RAD) ** 2


def pose_range_jacobian(
    rays_reference: NDArray, range_m: NDArray, reference_from_source: Transform
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The ranges the source's rays give back and their derivatives by the pose error.

    Args:
        rays_reference: (N, 3) unit rays of the reference cells, reference frame.
        range_m: (N,) ranges along them, metres (the point the source sees is range_m * ray).
        reference_from_source: the relative pose the ranges were triangulated with.

    Returns:
        ((N,) ranges, metres: range_m back; (N, 6) dr / d(v, w), metres per metre and per radian). Where the two
        rays are within `MIN_PARALLAX_RAD` of parallel (a ray along the baseline) the range is NaN and the
        derivative infinite.

    Raises:
        ValueError: rays and ranges that do not agree.
    """
    ranges, columns = _jacobian_columns(rays_reference, range_m, reference_from_source)
    jacobian = columns.T.copy()
    jacobian[~np.isfinite(jacobian)] = np.inf
    return ranges, jacobian


def _jacobian_columns(rays_reference, range_m, reference_from_source: Transform):
    """(ranges (N,), dr / d(v, w) as (6, N) columns, NaN or inf without parallax)."""
    f, r = _cells(rays_reference, range_m, "pose_range_jacobian")
    # components as (N,) columns: np.cross on (N, 3) rows costs several times more at the sensor's 12,000 cells
    f = f.T
    c = np.asarray(reference_from_source.translation_m, dtype=np.float64).reshape(3, 1)
    g = r * f - c
    g = g / np.maximum(np.sqrt(dot_columns(g, g)), 1e-300)
    a = cross_columns(c, g)
    b = cross_columns(f, g)
    bb = dot_columns(b, b)
    bb = np.where(bb > _MIN_BB, bb, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        ranges = dot_columns(a, b) / bb
        g_b = cross_columns(g, b)
        d_w = (
            cross_columns(c, g_b)
            + cross_columns(g, cross_columns(b, c))
            + cross_columns(g, cross_columns(a, f))
            - 2.0 * ranges * cross_columns(g, cross_columns(b, f))
        )
        return ranges, np.concatenate([g_b, d_w]) / bb


def _cells(rays_reference: NDArray, range_m: NDArray, name: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(N, 3) rays and (N,) ranges as contiguous float64, or a one-line error naming `name`."""
    f = np.ascontiguousarray(np.asarray(rays_reference, dtype=np.float64).reshape(-1, 3))
    r = np.ascontiguousarray(np.asarray(range_m, dtype=np.float64).reshape(-1))
    if len(f) != len(r):
        raise ValueError(f"{name}: {len(f)} rays but {len(r)} ranges")
    return f, r


def pose_range_variance(
    rays_reference: NDArray, range_m: NDArray, reference_from_source: Transform, covariance: NDArray
) -> NDArray[np.float64]:
    """(N,) variance of each range, m^2, that the (6, 6) covariance of the pose error delta = (v m, w rad)
    gives (module docstring); inf where the ray has no parallax. Compiled; `pose_range_variance_reference` is the
    same in plain NumPy.

    Raises:
        ValueError: a covariance that is not a finite, symmetric, positive semi-definite (6, 6) matrix
            (`validate_covariance`), or rays and ranges that do not agree.
    """
    cov = validate_covariance(covariance, "pose_range_variance: covariance")
    f, r = _cells(rays_reference, range_m, "pose_range_variance")
    c = np.asarray(reference_from_source.translation_m, dtype=np.float64)
    return _variance_kernel(f, r, c[0], c[1], c[2], cov)


def pose_range_variance_reference(
    rays_reference: NDArray, range_m: NDArray, reference_from_source: Transform, covariance: NDArray
) -> NDArray[np.float64]:
    """`pose_range_variance` from `pose_range_jacobian`'s columns, in NumPy (the compiled kernel's reference).

    Raises:
        ValueError: as `pose_range_variance`.
    """
    cov = validate_covariance(covariance, "pose_range_variance: covariance")
    _, columns = _jacobian_columns(rays_reference, range_m, reference_from_source)
    with np.errstate(invalid="ignore"):
        variance = np.sum((cov @ columns) * columns, axis=0)
    variance[~np.isfinite(variance)] = np.inf
    return variance


@numba.njit(cache=True, error_model="numpy")
def _variance_kernel(f, r, cx, cy, cz, cov):  # pragma: no cover - compiled
    """Per cell: g, a = c x g, b = f x g and the Jacobian of `_jacobian_columns`, then J cov J^T."""
    n = f.shape[0]
    out = np.empty(n)
    jac = np.empty(6)
    for i in range(n):
        fx, fy, fz = f[i, 0], f[i, 1], f[i, 2]
        gx, gy, gz = r[i] * fx - cx, r[i] * fy - cy, r[i] * fz - cz
        norm = max(math.sqrt(gx * gx + gy * gy + gz * gz), 1e-300)
        gx, gy, gz = gx / norm, gy / norm, gz / norm
        ax, ay, az = cy * gz - cz * gy, cz * gx - cx * gz, cx * gy - cy * gx
        bx, by, bz = fy * gz - fz * gy, fz * gx - fx * gz, fx * gy - fy * gx
        bb = bx * bx + by * by + bz * bz
        if not bb > _MIN_BB:
            out[i] = np.inf
            continue
        rng = (ax * bx + ay * by + az * bz) / bb
        # g x b, the derivative by v (times bb)
        px, py, pz = gy * bz - gz * by, gz * bx - gx * bz, gx * by - gy * bx
        # c x (g x b)
        q1x, q1y, q1z = cy * pz - cz * py, cz * px - cx * pz, cx * py - cy * px
        # g x (b x c)
        ux, uy, uz = by * cz - bz * cy, bz * cx - bx * cz, bx * cy - by * cx
        q2x, q2y, q2z = gy * uz - gz * uy, gz * ux - gx * uz, gx * uy - gy * ux
        # g x (a x f)
        ux, uy, uz = ay * fz - az * fy, az * fx - ax * fz, ax * fy - ay * fx
        q3x, q3y, q3z = gy * uz - gz * uy, gz * ux - gx * uz, gx * uy - gy * ux
        # g x (b x f)
        ux, uy, uz = by * fz - bz * fy, bz * fx - bx * fz, bx * fy - by * fx
        q4x, q4y, q4z = gy * uz - gz * uy, gz * ux - gx * uz, gx * uy - gy * ux
        jac[0], jac[1], jac[2] = px / bb, py / bb, pz / bb
        jac[3] = (q1x + q2x + q3x - 2.0 * rng * q4x) / bb
        jac[4] = (q1y + q2y + q3y - 2.0 * rng * q4y) / bb
        jac[5] = (q1z + q2z + q3z - 2.0 * rng * q4z) / bb
        total = 0.0
        for j in range(6):
            row = 0.0
            for k in range(6):
                row += cov[j, k] * jac[k]
            total += jac[j] * row
        out[i] = total if math.isfinite(total) else np.inf
    return out

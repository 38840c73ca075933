"""How far a relative pose's error moves the ranges triangulated with it.

The sweep ranges a reference ray f where it meets the source's ray g through the source centre c (both in the
reference frame): r f = c + s g, so r = ((c x g) . (f x g)) / |f x g|^2 (the least-squares intersection, exact
for rays that meet). A pose error delta = (v, w) applied on the left of reference_from_source, as
`reefmap.ranging.motion.pose_refine` gives its covariance, moves the source to c' = Exp(w) c + v and turns its
ray to g' = Exp(w) g while the source's image, and so its ray in its own frame, stays. To first order the range
moves by J delta, and a pose covariance S gives the range variance J S J^T.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.transform import Transform

__all__ = ["pose_range_jacobian", "pose_range_variance"]


def pose_range_jacobian(
    rays_reference: NDArray, range_m: NDArray, reference_from_source: Transform
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The ranges the source's rays give back and their derivatives by the pose error.

    Args:
        rays_reference: (N, 3) unit rays of the reference cells, reference frame.
        range_m: (N,) ranges along them, metres (the point the source sees is range_m * ray).
        reference_from_source: the relative pose the ranges were triangulated with.

    Returns:
        ((N,) ranges, metres: range_m back where the point is not at the source centre; (N, 6) dr / d(v, w),
        metres per metre and per radian). A ray along the baseline (no parallax) has an infinite derivative.

    Raises:
        ValueError: rays and ranges that do not agree.
    """
    f = np.asarray(rays_reference, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(range_m, dtype=np.float64).reshape(-1)
    if len(f) != len(r):
        raise ValueError(f"pose_range_jacobian: {len(f)} rays but {len(r)} ranges")
    c = np.broadcast_to(np.asarray(reference_from_source.translation_m, dtype=np.float64), f.shape)
    to_point = r[:, None] * f - c
    g = to_point / np.maximum(np.linalg.norm(to_point, axis=1), 1e-300)[:, None]
    a = np.cross(c, g)
    b = np.cross(f, g)
    bb = np.einsum("ij,ij->i", b, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        ranges = np.einsum("ij,ij->i", a, b) / bb
        g_b = np.cross(g, b)
        d_v = g_b / bb[:, None]
        d_w = (
            np.cross(c, g_b)
            + np.cross(g, np.cross(b, c))
            + np.cross(g, np.cross(a, f))
            - 2.0 * ranges[:, None] * np.cross(g, np.cross(b, f))
        ) / bb[:, None]
    jacobian = np.concatenate([d_v, d_w], axis=1)
    jacobian[~np.isfinite(jacobian)] = np.inf
    return ranges, jacobian


def pose_range_variance(
    rays_reference: NDArray, range_m: NDArray, reference_from_source: Transform, covariance: NDArray
) -> NDArray[np.float64]:
    """(N,) variance of each range, m^2, that the (6, 6) covariance of the pose error delta = (v m, w rad)
    gives (module docstring); inf where the ray has no parallax.

    Raises:
        ValueError: a covariance that is not a finite symmetric (6, 6) matrix, or rays and ranges that do not agree.
    """
    cov = np.asarray(covariance, dtype=np.float64)
    if cov.shape != (6, 6) or not np.all(np.isfinite(cov)) or not np.allclose(cov, cov.T, atol=1e-12):
        raise ValueError(f"pose_range_variance: need a finite symmetric (6, 6) covariance, got shape {cov.shape}")
    _, jacobian = pose_range_jacobian(rays_reference, range_m, reference_from_source)
    finite = np.all(np.isfinite(jacobian), axis=1)
    out = np.full(len(jacobian), np.inf)
    j = jacobian[finite]
    out[finite] = np.einsum("ij,jk,ik->i", j, cov, j)
    return out

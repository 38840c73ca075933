"""Map fusion: elevation and confidence bounds from each cell's horizontal uncertainty (DESIGN §6).

For every valid cell with horizontal covariance C (2x2, metres^2):
- eigenvalues l1 >= l2 and the major axis angle a of C; stds s_i = sqrt(l_i);
- the ellipse with semi-axes f s_i + res/2 (f = 2.486: the 95.45 % region of a 2-D Gaussian; the half
  cell as in elevation_mapping's full length "2 f s + resolution") holds the neighbours whose centres lie
  inside it;
- each valid neighbour at offset (u, v) in the ellipse's frame weighs the probability mass of its cell
  under N(0, diag(l1, l2)) in that frame, [Phi((|u|+r/2)/s1) - Phi((|u|-r/2)/s1)] * [same for v, s2],
  floored at `fusion_min_weight` (elevation_mapping's approximation of the rotated cell's mass);
- elevation = weighted mean of the neighbours' heights; lower_bound = weighted quantile q_lo of
  (h_i - k sigma_i); upper_bound = weighted quantile q_hi of (h_i + k sigma_i) (k = 2, q = 1 % / 99 %);
  the bounds are widened, where needed, to contain the elevation (elevation_mapping's CDF drops the
  smallest value's weight, so with few neighbours the 1 % quantile could otherwise exceed the mean).

`weighted_quantile` is elevation_mapping's weighted empirical CDF; the numba kernel finds the same quantile
by partial selection (it walks up from the minimum or down from the maximum, merging equal values), which is
O(n k) for the k values below the quantile instead of a sort per cell.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["cell_mass_1d", "ellipse_stencil", "fuse_unwrapped", "weighted_quantile"]

_SQRT2 = math.sqrt(2.0)
# Eigenvalue floor: keeps a degenerate (zero-width) ellipse axis from dividing by zero.
_MIN_EIGENVALUE = 1e-24


def weighted_quantile(values: ArrayLike, weights: ArrayLike, q: float) -> float:
    """Quantile `q` of a weighted empirical distribution, as elevation_mapping's fusion.

    Equal values merge into one with their summed weight. After sorting the distinct values, value k sits
    at cumulative probability (W_k - w_first) / (W - w_first) (W_k: weight through k), so the smallest
    sits at 0 and the largest at 1; between neighbours the quantile is interpolated linearly; q outside
    [0, 1] is clamped; a single distinct value is returned as it is. Values of zero weight are ignored.

    Args:
        values: (N,) finite floats.
        weights: (N,) finite, non-negative floats.
        q: the quantile.

    Returns:
        The quantile as a float.

    Raises:
        ValueError: no values (or no positive weight), mismatched shapes, non-finite values or weights,
            negative weights, or a non-finite q.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if v.shape != w.shape:
        raise ValueError(f"weighted_quantile: values {v.shape} and weights {w.shape} differ in shape")
    if not math.isfinite(q):
        raise ValueError(f"weighted_quantile: q must be finite, got {q}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
        raise ValueError("weighted_quantile: values and weights must be finite")
    if np.any(w < 0):
        raise ValueError("weighted_quantile: weights must be non-negative")
    keep = w > 0
    v, w = v[keep], w[keep]
    if v.size == 0:
        raise ValueError("weighted_quantile: no values with positive weight")
    distinct, inverse = np.unique(v, return_inverse=True)
    merged = np.bincount(inverse, weights=w, minlength=distinct.size)
    if distinct.size == 1:
        return float(distinct[0])
    cumulative = np.cumsum(merged)
    prob = (cumulative - merged[0]) / (cumulative[-1] - merged[0])
    return float(np.interp(min(max(q, 0.0), 1.0), prob, distinct))


@numba.njit(cache=True)
def cell_mass_1d(offset_m: float, std_m: float, resolution_m: float) -> float:
    """Probability mass of a cell of width `resolution_m` centred `offset_m` from the mean of N(0, std^2)."""
    half = 0.5 * resolution_m
    scale = 1.0 / (std_m * _SQRT2)
    return 0.5 * (math.erf((offset_m + half) * scale) - math.erf((offset_m - half) * scale))


@numba.njit(cache=True)
def ellipse_stencil(
    var_x: float,
    var_y: float,
    cov_xy: float,
    resolution_m: float,
    factor: float,
    min_weight: float,
    max_rows: int,
    max_cols: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Index offsets and weights of the cells inside a cell's fusion ellipse (see the module doc).

    Args:
        var_x, var_y, cov_xy: horizontal covariance of the centre cell, m^2.
        resolution_m: cell edge, metres.
        factor: ellipse std multiplier (2.486).
        min_weight: floor of a weight.
        max_rows, max_cols: the map size; offsets are bounded by it.

    Returns:
        (row offsets (K,), col offsets (K,), weights (K,)); row offset +1 is one cell toward -x.
    """
    half_tr = 0.5 * (var_x + var_y)
    disc = math.sqrt(max(0.25 * (var_x - var_y) ** 2 + cov_xy * cov_xy, 0.0))
    l1 = max(half_tr + disc, _MIN_EIGENVALUE)
    l2 = max(half_tr - disc, _MIN_EIGENVALUE)
    angle = 0.5 * math.atan2(2.0 * cov_xy, var_x - var_y)
    ca = math.cos(angle)
    sa = math.sin(angle)
    s1 = math.sqrt(l1)
    s2 = math.sqrt(l2)
    a1 = factor * s1 + 0.5 * resolution_m
    a2 = factor * s2 + 0.5 * resolution_m
    ext_x = math.sqrt((a1 * ca) ** 2 + (a2 * sa) ** 2)
    ext_y = math.sqrt((a1 * sa) ** 2 + (a2 * ca) ** 2)
    n_row = min(int(ext_x / resolution_m) + 1, max_rows)
    n_col = min(int(ext_y / resolution_m) + 1, max_cols)
    capacity = (2 * n_row + 1) * (2 * n_col + 1)
    d_row = np.empty(capacity, dtype=np.int64)
    d_col = np.empty(capacity, dtype=np.int64)
    weight = np.empty(capacity, dtype=np.float64)
    count = 0
    for di in range(-n_row, n_row + 1):
        dx = -di * resolution_m
        for dj in range(-n_col, n_col + 1):
            dy = -dj * resolution_m
            u = ca * dx + sa * dy
            v = -sa * dx + ca * dy
            if (u / a1) ** 2 + (v / a2) ** 2 <= 1.0:
                w = cell_mass_1d(abs(u), s1, resolution_m) * cell_mass_1d(abs(v), s2, resolution_m)
                d_row[count] = di
                d_col[count] = dj
                weight[count] = max(w, min_weight)
                count += 1
    return d_row[:count], d_col[:count], weight[:count]


@numba.njit(cache=True)
def _merged_weight(values: NDArray[np.float64], weights: NDArray[np.float64], n: int, value: float) -> float:
    total = 0.0
    for k in range(n):
        if values[k] == value:
            total += weights[k]
    return total


@numba.njit(cache=True)
def _quantile_select(values: NDArray[np.float64], weights: NDArray[np.float64], n: int, q: float) -> float:
    """`weighted_quantile` of values[:n] (weights > 0) by partial selection."""
    vmin = values[0]
    vmax = values[0]
    total = 0.0
    for k in range(n):
        vmin = min(vmin, values[k])
        vmax = max(vmax, values[k])
        total += weights[k]
    if vmin == vmax:
        return vmin
    if q <= 0.0:
        return vmin
    if q >= 1.0:
        return vmax
    w_first = _merged_weight(values, weights, n, vmin)
    denom = total - w_first
    if q <= 0.5:
        prev_v = vmin
        prev_p = 0.0
        cumulative = w_first
        while True:
            nxt = math.inf
            for k in range(n):
                if prev_v < values[k] < nxt:
                    nxt = values[k]
            cumulative += _merged_weight(values, weights, n, nxt)
            p = (cumulative - w_first) / denom
            if p >= q or nxt == vmax:
                return prev_v + (q - prev_p) / (p - prev_p) * (nxt - prev_v)
            prev_v = nxt
            prev_p = p
    prev_v = vmax
    prev_p = 1.0
    cumulative = total  # weight through prev_v
    while True:
        nxt = -math.inf
        for k in range(n):
            if nxt < values[k] < prev_v:
                nxt = values[k]
        cumulative -= _merged_weight(values, weights, n, prev_v)
        p = (cumulative - w_first) / denom
        if p <= q or nxt == vmin:
            return nxt + (q - p) / (prev_p - p) * (prev_v - nxt)
        prev_v = nxt
        prev_p = p


@numba.njit(cache=True, parallel=True)
def _fuse_kernel(
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    resolution_m: float,
    factor: float,
    min_weight: float,
    bound_sigmas: float,
    q_lower: float,
    q_upper: float,
    min_hvar: float,
    out_elevation: NDArray[np.float64],
    out_lower: NDArray[np.float64],
    out_upper: NDArray[np.float64],
) -> None:
    rows, cols = elevation.shape
    for i in numba.prange(rows):
        # Neighbouring cells mostly share one horizontal covariance: the stencil is rebuilt only on change.
        last_x = math.nan
        last_y = math.nan
        last_xy = math.nan
        d_row, d_col, weight = ellipse_stencil(min_hvar, min_hvar, 0.0, resolution_m, factor, min_weight, 1, 1)
        buf_h = np.empty(0, dtype=np.float64)
        buf_lo = np.empty(0, dtype=np.float64)
        buf_hi = np.empty(0, dtype=np.float64)
        buf_w = np.empty(0, dtype=np.float64)
        for j in range(cols):
            h0 = elevation[i, j]
            if not (math.isfinite(h0) and math.isfinite(variance[i, j])):
                out_elevation[i, j] = math.nan
                out_lower[i, j] = math.nan
                out_upper[i, j] = math.nan
                continue
            vx = hvar_x[i, j] if math.isfinite(hvar_x[i, j]) else min_hvar
            vy = hvar_y[i, j] if math.isfinite(hvar_y[i, j]) else min_hvar
            vxy = hvar_xy[i, j] if math.isfinite(hvar_xy[i, j]) else 0.0
            if vx != last_x or vy != last_y or vxy != last_xy:
                d_row, d_col, weight = ellipse_stencil(vx, vy, vxy, resolution_m, factor, min_weight, rows, cols)
                last_x, last_y, last_xy = vx, vy, vxy
                if buf_h.shape[0] < d_row.shape[0]:
                    buf_h = np.empty(d_row.shape[0], dtype=np.float64)
                    buf_lo = np.empty(d_row.shape[0], dtype=np.float64)
                    buf_hi = np.empty(d_row.shape[0], dtype=np.float64)
                    buf_w = np.empty(d_row.shape[0], dtype=np.float64)
            n = 0
            sum_w = 0.0
            sum_wh = 0.0
            for k in range(d_row.shape[0]):
                ii = i + d_row[k]
                jj = j + d_col[k]
                if ii < 0 or ii >= rows or jj < 0 or jj >= cols:
                    continue
                h = elevation[ii, jj]
                var = variance[ii, jj]
                if not (math.isfinite(h) and math.isfinite(var)):
                    continue
                sigma = math.sqrt(max(var, 0.0))
                w = weight[k]
                buf_h[n] = h
                buf_lo[n] = h - bound_sigmas * sigma
                buf_hi[n] = h + bound_sigmas * sigma
                buf_w[n] = w
                sum_w += w
                sum_wh += w * h
                n += 1
            mean = sum_wh / sum_w
            out_elevation[i, j] = mean
            out_lower[i, j] = min(_quantile_select(buf_lo, buf_w, n, q_lower), mean)
            out_upper[i, j] = max(_quantile_select(buf_hi, buf_w, n, q_upper), mean)


def fuse_unwrapped(
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    resolution_m: float,
    *,
    ellipse_factor: float = 2.486,
    min_weight: float = 2.0 * 1.1920929e-07,
    bound_sigmas: float = 2.0,
    lower_quantile: float = 0.01,
    upper_quantile: float = 0.99,
    min_horizontal_variance_m2: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Fuse unwrapped layers (row 0 at +x, column 0 at +y; no circular offset).

    Args:
        elevation, variance, hvar_x, hvar_y, hvar_xy: (rows, cols) float64; metres and m^2.
        resolution_m: cell edge, metres.
        ellipse_factor, min_weight, bound_sigmas, lower_quantile, upper_quantile: see `MapConfig`.
        min_horizontal_variance_m2: used where a valid cell's horizontal variance is missing;
            default (resolution / 2)^2.

    Returns:
        (elevation, lower_bound, upper_bound), each (rows, cols) float64 metres; NaN where the cell is invalid.

    Raises:
        ValueError: if the layers differ in shape or are not 2-D.
    """
    layers = [np.ascontiguousarray(a, dtype=np.float64) for a in (elevation, variance, hvar_x, hvar_y, hvar_xy)]
    shape = layers[0].shape
    if len(shape) != 2 or any(a.shape != shape for a in layers):
        raise ValueError(f"fuse_unwrapped: layers must share one 2-D shape, got {[a.shape for a in layers]}")
    min_hvar = (0.5 * resolution_m) ** 2 if min_horizontal_variance_m2 is None else min_horizontal_variance_m2
    out = [np.empty(shape) for _ in range(3)]
    _fuse_kernel(
        *layers,
        float(resolution_m),
        float(ellipse_factor),
        float(min_weight),
        float(bound_sigmas),
        float(lower_quantile),
        float(upper_quantile),
        float(min_hvar),
        *out,
    )
    return out[0], out[1], out[2]

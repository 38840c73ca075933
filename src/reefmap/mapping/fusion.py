"""Map fusion: elevation and confidence bounds from each cell's horizontal uncertainty (docs/architecture.md §6).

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

`weighted_quantile` is elevation_mapping's weighted empirical CDF. The numba kernel finds the same quantile
without sorting: while gathering a cell's neighbours it keeps the two most extreme distinct values (with
merged weights), which settle the 1 % / 99 % quantile in nearly every cell; otherwise it walks up from the
minimum or down from the maximum, merging equal values (O(n k) for the k values beyond the quantile).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["cell_mass_1d", "ellipse_stencil", "fuse_layers", "fusion_reach_cells", "weighted_quantile"]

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
def _eigenvalues(var_x: float, var_y: float, cov_xy: float) -> tuple[float, float]:
    """(larger, smaller) eigenvalue of the 2x2 covariance [[var_x, cov_xy], [cov_xy, var_y]]."""
    half_tr = 0.5 * (var_x + var_y)
    disc = math.sqrt(max(0.25 * (var_x - var_y) ** 2 + cov_xy * cov_xy, 0.0))
    return half_tr + disc, half_tr - disc


@numba.njit(cache=True)
def _cell_covariance(
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    i: int,
    j: int,
    min_hvar: float,
) -> tuple[float, float, float]:
    """(var_x, var_y, cov_xy) of a valid buffer cell (i, j): min_hvar for a missing variance, 0 for a missing
    covariance."""
    vx = hvar_x[i, j] if math.isfinite(hvar_x[i, j]) else min_hvar
    vy = hvar_y[i, j] if math.isfinite(hvar_y[i, j]) else min_hvar
    vxy = hvar_xy[i, j] if math.isfinite(hvar_xy[i, j]) else 0.0
    return vx, vy, vxy


@numba.njit(cache=True)
def _ellipse_axes(
    var_x: float, var_y: float, cov_xy: float, resolution_m: float, factor: float
) -> tuple[float, float, float, float, float, float]:
    """(cos a, sin a, s1, s2, semi-axis 1, semi-axis 2) of a horizontal covariance's fusion ellipse."""
    larger, smaller = _eigenvalues(var_x, var_y, cov_xy)
    l1 = max(larger, _MIN_EIGENVALUE)
    l2 = max(smaller, _MIN_EIGENVALUE)
    angle = 0.5 * math.atan2(2.0 * cov_xy, var_x - var_y)
    s1 = math.sqrt(l1)
    s2 = math.sqrt(l2)
    return math.cos(angle), math.sin(angle), s1, s2, factor * s1 + 0.5 * resolution_m, factor * s2 + 0.5 * resolution_m


@numba.njit(cache=True)
def _stencil_extent(
    var_x: float, var_y: float, cov_xy: float, resolution_m: float, factor: float, max_rows: int, max_cols: int
) -> tuple[int, int]:
    """Half extent (rows, cols) of the cell block that bounds the ellipse."""
    ca, sa, _, _, a1, a2 = _ellipse_axes(var_x, var_y, cov_xy, resolution_m, factor)
    ext_x = math.sqrt((a1 * ca) ** 2 + (a2 * sa) ** 2)
    ext_y = math.sqrt((a1 * sa) ** 2 + (a2 * ca) ** 2)
    return min(int(ext_x / resolution_m) + 1, max_rows), min(int(ext_y / resolution_m) + 1, max_cols)


@numba.njit(cache=True)
def _stencil_into(
    var_x: float,
    var_y: float,
    cov_xy: float,
    resolution_m: float,
    factor: float,
    min_weight: float,
    max_rows: int,
    max_cols: int,
    d_row: NDArray[np.int64],
    d_col: NDArray[np.int64],
    weight: NDArray[np.float64],
) -> int:
    """Fill the stencil arrays (capacity >= the bounding block) and return the number of cells."""
    ca, sa, s1, s2, a1, a2 = _ellipse_axes(var_x, var_y, cov_xy, resolution_m, factor)
    n_row, n_col = _stencil_extent(var_x, var_y, cov_xy, resolution_m, factor, max_rows, max_cols)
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
    return count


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
    n_row, n_col = _stencil_extent(var_x, var_y, cov_xy, resolution_m, factor, max_rows, max_cols)
    capacity = (2 * n_row + 1) * (2 * n_col + 1)
    d_row = np.empty(capacity, dtype=np.int64)
    d_col = np.empty(capacity, dtype=np.int64)
    weight = np.empty(capacity, dtype=np.float64)
    count = _stencil_into(
        var_x, var_y, cov_xy, resolution_m, factor, min_weight, max_rows, max_cols, d_row, d_col, weight
    )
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


@numba.njit(cache=True)
def _row_largest_eigenvalue(
    i: int,
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    min_hvar: float,
) -> float:
    """The largest eigenvalue of the horizontal covariances of buffer row i's valid cells (0 if none)."""
    largest = 0.0
    for j in range(elevation.shape[1]):
        if math.isfinite(elevation[i, j]) and math.isfinite(variance[i, j]):
            vx, vy, vxy = _cell_covariance(hvar_x, hvar_y, hvar_xy, i, j, min_hvar)
            largest = max(largest, _eigenvalues(vx, vy, vxy)[0])
    return largest


@numba.njit(cache=True)
def _reach_cells(largest_eigenvalue: float, resolution_m: float, factor: float) -> int:
    """Cells (with a margin of two) within which an ellipse of that largest eigenvalue finds its neighbours."""
    reach = factor * math.sqrt(max(largest_eigenvalue, _MIN_EIGENVALUE)) + 0.5 * resolution_m
    return int(reach / resolution_m) + 2


@numba.njit(cache=True)
def _largest_eigenvalue(
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    min_hvar: float,
) -> float:
    largest = 0.0
    for i in range(elevation.shape[0]):
        largest = max(largest, _row_largest_eigenvalue(i, elevation, variance, hvar_x, hvar_y, hvar_xy, min_hvar))
    return largest


def fusion_reach_cells(
    elevation: ArrayLike,
    variance: ArrayLike,
    hvar_x: ArrayLike,
    hvar_y: ArrayLike,
    hvar_xy: ArrayLike,
    resolution_m: float,
    *,
    ellipse_factor: float = 2.486,
    min_horizontal_variance_m2: float | None = None,
) -> int:
    """How many cells from a cell the fusion of these layers may look (`fuse_layers`' border): a cell's fused
    values depend on no cell farther away, so a part of a larger map with this many cells around it fuses as
    it would in the whole.

    Args:
        elevation, variance, hvar_x, hvar_y, hvar_xy: (rows, cols) layers, metres and m^2 (any buffer order).
        resolution_m: cell edge, metres.
        ellipse_factor, min_horizontal_variance_m2: as `fuse_layers`.

    Returns:
        The reach in cells (>= 2).

    Raises:
        ValueError: if the layers differ in shape or are not 2-D.
    """
    layers = [np.ascontiguousarray(a, dtype=np.float64) for a in (elevation, variance, hvar_x, hvar_y, hvar_xy)]
    if layers[0].ndim != 2 or any(a.shape != layers[0].shape for a in layers):
        raise ValueError(f"fusion_reach_cells: layers must share one 2-D shape, got {[a.shape for a in layers]}")
    min_hvar = (0.5 * resolution_m) ** 2 if min_horizontal_variance_m2 is None else min_horizontal_variance_m2
    largest = _largest_eigenvalue(*layers, float(min_hvar))
    return int(_reach_cells(largest, float(resolution_m), float(ellipse_factor)))


@numba.njit(cache=True)
def _pad_row(
    ui: int,
    i: int,
    col_of: NDArray[np.int64],
    pad: int,
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    bound_sigmas: float,
    low: NDArray[np.float64],
    high: NDArray[np.float64],
    height: NDArray[np.float64],
) -> None:
    """Write map-ordered row ui (buffer row i), with its left and right border, into the NaN-bordered flat
    copies (see `_fuse_kernel`)."""
    cols = col_of.shape[0]
    width = cols + 2 * pad
    row_start = (ui + pad) * width
    for flat in range(row_start, row_start + width):
        low[flat] = math.nan
        high[flat] = math.nan
        height[flat] = math.nan
    for uj in range(cols):
        j = col_of[uj]
        h = elevation[i, j]
        var = variance[i, j]
        if math.isfinite(h) and math.isfinite(var):
            sigma = math.sqrt(max(var, 0.0))
            flat = row_start + pad + uj
            low[flat] = h - bound_sigmas * sigma
            high[flat] = h + bound_sigmas * sigma
            height[flat] = h


@numba.njit(cache=True)
def _unwrapped_order(size: int, start: int) -> NDArray[np.int64]:
    """Buffer index of each map-ordered index of a circular buffer axis starting at `start`."""
    order = np.empty(size, dtype=np.int64)
    for k in range(size):
        order[k] = (k + start) % size
    return order


@numba.njit(cache=True, parallel=True)
def _fuse_kernel(
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    start_row: int,
    start_col: int,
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
    # Each parallel loop's body is one call to a serial function, and no array expression appears here (numba
    # would turn each into another parallel loop): numba's parallel passes then have little to compile (with the
    # whole fusion written inside the loops they took 28 s of a fresh demo's first-call compile on a 2 GHz Xeon).
    # The loop index is cast to int64 because numba types it int64 in one pass and uint64 in the next, which
    # would compile each callee twice.
    rows, cols = elevation.shape
    row_of = _unwrapped_order(rows, start_row)
    col_of = _unwrapped_order(cols, start_col)

    # 1. How far any ellipse reaches: a square on the largest major semi-axis, no trigonometry.
    row_largest = np.empty(rows)
    for i in numba.prange(rows):
        row_largest[i] = _row_largest_eigenvalue(np.int64(i), elevation, variance, hvar_x, hvar_y, hvar_xy, min_hvar)
    largest = 0.0
    for i in range(rows):
        largest = max(largest, row_largest[i])
    pad = min(_reach_cells(largest, resolution_m, factor), max(rows, cols))
    width = cols + 2 * pad
    capacity = (2 * pad + 1) * (2 * pad + 1)

    # 2. Map-ordered flat copies with a NaN border of `pad` cells: neighbour lookups need neither bounds checks
    #    nor ring-buffer arithmetic. `low` is NaN exactly where a cell is invalid.
    size = (rows + 2 * pad) * width
    low = np.empty(size)
    high = np.empty(size)
    height = np.empty(size)
    for k in range(pad * width):
        for flat in (k, size - 1 - k):
            low[flat] = math.nan
            high[flat] = math.nan
            height[flat] = math.nan
    for ui in numba.prange(rows):
        _pad_row(np.int64(ui), row_of[ui], col_of, pad, elevation, variance, bound_sigmas, low, high, height)

    # 3. Per cell: gather the ellipse, weighted mean, quantiles.
    for ui in numba.prange(rows):
        _fuse_row(
            np.int64(ui),
            row_of[ui],
            col_of,
            pad,
            width,
            capacity,
            low,
            high,
            height,
            hvar_x,
            hvar_y,
            hvar_xy,
            resolution_m,
            factor,
            min_weight,
            q_lower,
            q_upper,
            min_hvar,
            out_elevation,
            out_lower,
            out_upper,
        )


@numba.njit(cache=True)
def _fuse_row(
    ui: int,
    i: int,
    col_of: NDArray[np.int64],
    pad: int,
    width: int,
    capacity: int,
    low: NDArray[np.float64],
    high: NDArray[np.float64],
    height: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    resolution_m: float,
    factor: float,
    min_weight: float,
    q_lower: float,
    q_upper: float,
    min_hvar: float,
    out_elevation: NDArray[np.float64],
    out_lower: NDArray[np.float64],
    out_upper: NDArray[np.float64],
) -> None:
    """Gather each cell's ellipse, weighted mean and quantiles for map-ordered row `ui` (buffer row `i`),
    from the padded copies of `_fuse_kernel`."""
    cols = col_of.shape[0]
    d_row = np.empty(capacity, dtype=np.int64)
    d_col = np.empty(capacity, dtype=np.int64)
    offset = np.empty(capacity, dtype=np.int64)
    weight = np.empty(capacity, dtype=np.float64)
    buf_lo = np.empty(capacity, dtype=np.float64)
    buf_hi = np.empty(capacity, dtype=np.float64)
    buf_w = np.empty(capacity, dtype=np.float64)
    # Neighbouring cells mostly share one horizontal covariance: the stencil is rebuilt only on change.
    last_x = math.nan
    last_y = math.nan
    last_xy = math.nan
    count = 0
    for uj in range(cols):
        j = col_of[uj]
        base = (ui + pad) * width + uj + pad
        if math.isnan(low[base]):
            out_elevation[i, j] = math.nan
            out_lower[i, j] = math.nan
            out_upper[i, j] = math.nan
            continue
        vx, vy, vxy = _cell_covariance(hvar_x, hvar_y, hvar_xy, i, j, min_hvar)
        if vx != last_x or vy != last_y or vxy != last_xy:
            count = _stencil_into(vx, vy, vxy, resolution_m, factor, min_weight, pad, pad, d_row, d_col, weight)
            for k in range(count):
                offset[k] = d_row[k] * width + d_col[k]
            last_x, last_y, last_xy = vx, vy, vxy
        n = 0
        sum_w = 0.0
        sum_wh = 0.0
        lo1 = math.inf
        hmin = math.inf
        hi1 = -math.inf
        for k in range(count):
            flat = base + offset[k]
            lo = low[flat]
            if math.isnan(lo):
                continue
            hi = high[flat]
            w = weight[k]
            buf_lo[n] = lo
            buf_hi[n] = hi
            buf_w[n] = w
            sum_w += w
            sum_wh += w * height[flat]
            lo1 = min(lo1, lo)
            hmin = min(hmin, hi)
            hi1 = max(hi1, hi)
            n += 1
        # Merged weights of the extremes and the next distinct values: enough for the 1 % / 99 %
        # quantiles in nearly every cell; otherwise the general selection.
        lo1_w = 0.0
        hmin_w = 0.0
        hi1_w = 0.0
        lo2 = math.inf
        hi2 = -math.inf
        for k in range(n):
            lo = buf_lo[k]
            hi = buf_hi[k]
            w = buf_w[k]
            lo1_w += w if lo == lo1 else 0.0
            hmin_w += w if hi == hmin else 0.0
            hi1_w += w if hi == hi1 else 0.0
            lo2 = min(lo2, lo if lo > lo1 else math.inf)
            hi2 = max(hi2, hi if hi < hi1 else -math.inf)
        mean = sum_wh / sum_w
        if lo2 == math.inf or q_lower <= 0.0:
            lower = lo1
        else:
            lo2_w = 0.0
            for k in range(n):
                lo2_w += buf_w[k] if buf_lo[k] == lo2 else 0.0
            p = lo2_w / (sum_w - lo1_w)
            if p >= q_lower:
                lower = lo1 + q_lower / p * (lo2 - lo1)
            else:
                lower = _quantile_select(buf_lo, buf_w, n, q_lower)
        if hi2 == -math.inf or q_upper >= 1.0:
            upper = hi1
        else:
            p = (sum_w - hi1_w - hmin_w) / (sum_w - hmin_w)
            if p <= q_upper:
                upper = hi2 + (q_upper - p) / (1.0 - p) * (hi1 - hi2)
            else:
                upper = _quantile_select(buf_hi, buf_w, n, q_upper)
        out_elevation[i, j] = mean
        out_lower[i, j] = min(lower, mean)
        out_upper[i, j] = max(upper, mean)


def fuse_layers(
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    resolution_m: float,
    *,
    start_index: tuple[int, int] = (0, 0),
    ellipse_factor: float = 2.486,
    min_weight: float = 2.0 * 1.1920929e-07,
    bound_sigmas: float = 2.0,
    lower_quantile: float = 0.01,
    upper_quantile: float = 0.99,
    min_horizontal_variance_m2: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Fuse raw layers held in circular buffers (grid_map layout).

    Args:
        elevation, variance, hvar_x, hvar_y, hvar_xy: (rows, cols) float64 buffers; metres and m^2.
        resolution_m: cell edge, metres.
        start_index: buffer index of the +x/+y corner cell; (0, 0) for plain (unwrapped) arrays.
        ellipse_factor, min_weight, bound_sigmas, lower_quantile, upper_quantile: see `MapConfig`.
        min_horizontal_variance_m2: used where a valid cell's horizontal variance is missing;
            default (resolution / 2)^2.

    Returns:
        (elevation, lower_bound, upper_bound), each (rows, cols) float64 metres in the same buffer layout;
        NaN where the cell is invalid.

    Raises:
        ValueError: if the layers differ in shape or are not 2-D.
    """
    layers = [np.ascontiguousarray(a, dtype=np.float64) for a in (elevation, variance, hvar_x, hvar_y, hvar_xy)]
    shape = layers[0].shape
    if len(shape) != 2 or any(a.shape != shape for a in layers):
        raise ValueError(f"fuse_layers: layers must share one 2-D shape, got {[a.shape for a in layers]}")
    min_hvar = (0.5 * resolution_m) ** 2 if min_horizontal_variance_m2 is None else min_horizontal_variance_m2
    out = [np.empty(shape) for _ in range(3)]
    _fuse_kernel(
        *layers,
        int(start_index[0]) % shape[0],
        int(start_index[1]) % shape[1],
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

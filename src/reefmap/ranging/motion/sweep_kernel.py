"""The plane sweep's compiled kernel: each source's NCC score of every range hypothesis at every cell of the
block grid (`reefmap.ranging.motion.plane_sweep.sweep_scores` is its caller; `sweep_scores_reference` there is
the same computation written plainly, and the tests hold the two together).

Work item: one (source, hypothesis) pair, run in parallel. Its steps are loops over whole rows that the
compiler turns into vector code:
1. project every block's point at that range into the source (`_project`): the block grid coordinate, its
   bilinear weights and the index of its top-left neighbour, -1 where the source does not see the point;
2. sample the source there (`_sample`), into rows padded by half a window with their end values (edge
   replication, as `scipy.ndimage.uniform_filter(mode="nearest")`), with the squares and the products with
   the reference beside them;
3. window sums along each row (`_row_sums`), then down the columns at the cells' rows only, and the NCC at the
   cells only (`_cell_ncc`).
Every block is sampled (a cell's window reads its neighbours), but the column sums and the NCC are computed
at the cells only: with stride 2 a quarter of the blocks.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.distortion_kernel import distort

__all__ = ["box_mean", "cell_scores"]


def cell_scores(
    reference: NDArray[np.float64],
    sources: NDArray[np.float64],
    rotated: NDArray[np.float64],
    translations: NDArray[np.float64],
    hypotheses_m: NDArray[np.float64],
    intrinsics_blocks: NDArray[np.float64],
    distortion: NDArray[np.float64],
    half: int,
    stride: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """NCC of each source at each hypothesis and cell (the module docstring).

    Args:
        reference: (h, w) grey blocks of the reference frame, C-contiguous.
        sources: (S, h, w) grey blocks of the sources.
        rotated: (S, 3, h, w) each block's unit ray rotated into each source's frame (R ray).
        translations: (S, 3) each source's translation, metres (a block's point at range r lands at
            r R ray + t in the source's sensor frame).
        hypotheses_m: (K,) ranges, metres.
        intrinsics_blocks: (fx, fy, cx, cy) of the camera in block-grid units (pixels / s, centre shifted by
            (s - 1) / 2 first).
        distortion: (k1, k2, p1, p2, k3) of the camera.
        half: half the NCC window side, blocks.
        stride: the cells are every stride-th block in both directions, starting at (0, 0).

    Returns:
        ((S, K, hc, wc) NCC in [-1, 1], -1 where the source does not see the cell's point, 0 where either window
        is blank; (hc, wc) the grey variance of the reference window of each cell), with hc, wc =
        ceil(h / stride), ceil(w / stride).
    """
    ref = np.ascontiguousarray(reference, dtype=np.float64)
    mean_r = box_mean(ref, half)[::stride, ::stride]
    var_r = np.maximum(box_mean(ref * ref, half)[::stride, ::stride] - mean_r * mean_r, 0.0)
    scores = _scores_kernel(
        ref,
        np.ascontiguousarray(mean_r),
        np.ascontiguousarray(var_r),
        np.ascontiguousarray(sources, dtype=np.float64),
        np.ascontiguousarray(rotated, dtype=np.float64),
        np.ascontiguousarray(translations, dtype=np.float64),
        np.ascontiguousarray(hypotheses_m, dtype=np.float64),
        np.ascontiguousarray(intrinsics_blocks, dtype=np.float64),
        np.ascontiguousarray(distortion, dtype=np.float64),
        int(half),
        int(stride),
    )
    return scores, var_r


def box_mean(image: NDArray, half: int) -> NDArray[np.float64]:
    """(h, w) mean over (2 half + 1)^2 windows with edge replication (scipy's uniform_filter, mode "nearest")."""
    img = np.ascontiguousarray(image, dtype=np.float64)
    padded = np.pad(img, ((0, 0), (half, half)), mode="edge")
    rows = np.empty(img.shape)
    _row_sums(padded, rows, half)
    return _column_means(rows, half)


@numba.njit(cache=True, error_model="numpy")
def _column_means(rows, half):  # pragma: no cover - compiled
    h, w = rows.shape
    out = np.zeros((h, w))
    scale = 1.0 / ((2 * half + 1) ** 2)
    for r in range(h):
        o = out[r]
        for d in range(-half, half + 1):
            x = rows[min(max(r + d, 0), h - 1)]
            for c in range(w):
                o[c] += x[c]
        for c in range(w):
            o[c] *= scale
    return out


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _scores_kernel(
    reference, mean_r, var_r, sources, rotated, translations, hypotheses, intrinsics, distortion, half, stride
):  # pragma: no cover - compiled
    n_sources, h, w = sources.shape
    k_count = hypotheses.shape[0]
    out = np.empty((n_sources, k_count, mean_r.shape[0], mean_r.shape[1]))
    distorted = False
    for i in range(5):
        distorted = distorted or distortion[i] != 0.0
    for item in numba.prange(n_sources * k_count):
        n = item // k_count
        k = item - n * k_count
        index = np.empty((h, w), dtype=np.int64)
        frac_u = np.empty((h, w))
        frac_v = np.empty((h, w))
        padded = np.empty((3, h, w + 2 * half))
        sums = np.empty((3, h, w))
        _project(rotated[n], translations[n], hypotheses[k], intrinsics, distortion, distorted, index, frac_u, frac_v)
        _sample(sources[n], index, frac_u, frac_v, reference, padded, half)
        for m in range(3):
            _row_sums(padded[m], sums[m], half)
        _cell_ncc(sums, mean_r, var_r, index, half, stride, out[n, k])
    return out


@numba.njit(cache=True, error_model="numpy")
def _project(rot, t, range_m, intrinsics, distortion, distorted, index, frac_u, frac_v):  # pragma: no cover
    """Block grid coordinates of each block's point at `range_m` in the source: `index` of the top-left
    neighbour of the bilinear sample (v0 w + u0, -1 where unseen), `frac_u`, `frac_v` its weights."""
    h, w = index.shape
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    tx, ty, tz = t[0], t[1], t[2]
    # a sample at the last row or column is the bilinear mix of the two before it with weight 1 on the last
    u_top, v_top = w - 2.0, h - 2.0
    for r in range(h):
        rx, ry, rz = rot[0, r], rot[1, r], rot[2, r]
        out_i, out_u, out_v = index[r], frac_u[r], frac_v[r]
        for c in range(w):
            pz = range_m * rz[c] + tz
            xn = (range_m * rx[c] + tx) / pz
            yn = (range_m * ry[c] + ty) / pz
            if distorted:
                xn, yn = distort(xn, yn, distortion)
            gu = fx * xn + cx
            gv = fy * yn + cy
            seen = (pz > 0) & (gu >= 0) & (gu <= w - 1.0) & (gv >= 0) & (gv <= h - 1.0)
            gu = gu if seen else 0.0
            gv = gv if seen else 0.0
            u0 = np.floor(min(gu, u_top))
            v0 = np.floor(min(gv, v_top))
            out_u[c] = gu - u0
            out_v[c] = gv - v0
            out_i[c] = np.int64(v0 * w + u0) if seen else -1


@numba.njit(cache=True, error_model="numpy")
def _sample(src, index, frac_u, frac_v, reference, padded, half):  # pragma: no cover - compiled
    """Bilinear samples of `src` (an unseen point samples the grid's origin), their squares and their products
    with the reference, into padded[0], [1], [2]: rows padded by `half` with their end values."""
    h, w = index.shape
    flat = src.ravel()
    origin = flat[0]
    for r in range(h):
        ir, fu, fv, ref = index[r], frac_u[r], frac_v[r], reference[r]
        value, square, product = padded[0, r], padded[1, r], padded[2, r]
        for c in range(w):
            b = max(ir[c], 0)
            top = flat[b] + fu[c] * (flat[b + 1] - flat[b])
            bottom = flat[b + w] + fu[c] * (flat[b + w + 1] - flat[b + w])
            sample = top + fv[c] * (bottom - top)
            value[c + half] = sample if ir[c] >= 0 else origin
        for c in range(w):
            v = value[c + half]
            square[c + half] = v * v
            product[c + half] = ref[c] * v
        for row in (value, square, product):
            for d in range(half):
                row[d] = row[half]
                row[w + half + d] = row[w + half - 1]


@numba.njit(cache=True, error_model="numpy")
def _row_sums(padded, out, half):  # pragma: no cover - compiled
    """Sums of 2 half + 1 consecutive values of each padded row: out[r, c] = sum of padded[r, c : c + 2 half + 1]."""
    h, w = out.shape
    for r in range(h):
        row, o = padded[r], out[r]
        for c in range(w):
            o[c] = row[c]
        for d in range(1, 2 * half + 1):
            for c in range(w):
                o[c] += row[c + d]


@numba.njit(cache=True, error_model="numpy")
def _cell_ncc(sums, mean_r, var_r, index, half, stride, out):  # pragma: no cover - compiled
    """NCC at the cells from the row sums of the samples, their squares and their products with the reference."""
    _, h, w = sums.shape
    rows_c, cols_c = out.shape
    scale = 1.0 / ((2 * half + 1) ** 2)
    total = np.empty((3, w))
    for i in range(rows_c):
        r = i * stride
        for m in range(3):
            acc = total[m]
            for c in range(w):
                acc[c] = 0.0
            for d in range(-half, half + 1):
                x = sums[m, min(max(r + d, 0), h - 1)]
                for c in range(w):
                    acc[c] += x[c]
        o, mr, vr, ir = out[i], mean_r[i], var_r[i], index[r]
        for j in range(cols_c):
            c = j * stride
            mean_s = total[0, c] * scale
            var_s = max(total[1, c] * scale - mean_s * mean_s, 0.0)
            denom = math.sqrt(vr[j] * var_s)
            ncc = (total[2, c] * scale - mr[j] * mean_s) / denom if denom > 1e-12 else 0.0
            o[j] = min(max(ncc, -1.0), 1.0) if ir[c] >= 0 else -1.0

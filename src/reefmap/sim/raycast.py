"""Exact ray casting of a bilinear heightfield (numba, both cores).

Each ray is clipped to the terrain's box and height slab, then walks the grid cell by cell (a DDA),
skipping whole blocks of cells whose highest vertex lies below the ray. In a candidate cell the ray meets
the bilinear patch h = A + B u + C v + D u v where a quadratic in the ray parameter has its first root.
The result is the Euclidean range along the (unit) ray, the normal and the bilinear albedo at the hit.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["BLOCK_CELLS", "block_maxima", "cast_rays", "coprime_stride"]

BLOCK_CELLS = 8
_CHUNK = 256


def block_maxima(
    heights_m: NDArray[np.float64], block: int = BLOCK_CELLS
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Max pyramid for empty-space skipping: the highest corner of every cell (nx-1, ny-1), of every
    block of block x block cells, and of every superblock of block x block blocks."""
    h = heights_m
    cell_max = np.maximum(np.maximum(h[:-1, :-1], h[1:, :-1]), np.maximum(h[:-1, 1:], h[1:, 1:]))

    def reduce(level: NDArray[np.float64]) -> NDArray[np.float64]:
        nx, ny = level.shape
        bx, by = -(-nx // block), -(-ny // block)
        padded = np.full((bx * block, by * block), -np.inf)
        padded[:nx, :ny] = level
        return np.ascontiguousarray(padded.reshape(bx, block, by, block).max(axis=(1, 3)))

    block_max = reduce(cell_max)
    return np.ascontiguousarray(cell_max), block_max, reduce(block_max)


@numba.njit(cache=True, error_model="numpy")
def _cell_index(p: float, direction: float) -> int:
    # The cell the ray is entering: on a boundary, the one ahead in the direction of travel.
    return int(math.floor(p)) if direction >= 0.0 else int(math.ceil(p)) - 1


@numba.njit(cache=True, error_model="numpy")
def _first_root(a2: float, a1: float, a0: float, s_end: float) -> float:
    """Smallest s in [0, s_end] with a2 s^2 + a1 s + a0 = 0, given a0 < 0; inf if none."""
    if abs(a2) < 1e-12:
        if a1 > 0.0:
            s = -a0 / a1
            if s <= s_end:
                return max(s, 0.0)
        return math.inf
    disc = a1 * a1 - 4.0 * a2 * a0
    if disc < 0.0:
        return math.inf
    root = math.sqrt(disc)
    q = -0.5 * (a1 + root) if a1 >= 0.0 else -0.5 * (a1 - root)
    r1 = q / a2
    r2 = a0 / q if q != 0.0 else math.inf
    best = math.inf
    if 0.0 <= r1 <= s_end:
        best = r1
    if 0.0 <= r2 <= s_end and r2 < best:
        best = r2
    return best


@numba.njit(cache=True, parallel=True, error_model="numpy")
def cast_rays(
    origin_m: NDArray[np.float64],
    rotation: NDArray[np.float64],
    rays_sensor: NDArray[np.float64],
    heights_m: NDArray[np.float64],
    albedo: NDArray[np.float32],
    cell_max: NDArray[np.float64],
    block_max: NDArray[np.float64],
    super_max: NDArray[np.float64],
    block: int,
    terrain_origin_m: NDArray[np.float64],
    resolution_m: float,
    max_range_m: float,
    height_range_m: NDArray[np.float64],
    out_range: NDArray[np.float32],
    out_normal: NDArray[np.float32],
    out_albedo: NDArray[np.float32],
    out_rays: NDArray[np.float32],
    out_points: NDArray[np.float32],
) -> None:
    """Cast unit rays from one origin into the heightfield.

    Args:
        origin_m: (3,) ray origin, map frame, metres.
        rotation: (3, 3) map_from_sensor rotation.
        rays_sensor: (N, 3) unit directions, sensor frame (rotated here, not by a BLAS call: OpenBLAS's
            spinning threads would take the cores from this kernel).
        heights_m, albedo: the terrain's (nx, ny) heights and (nx, ny, 3) albedo.
        cell_max, block_max, super_max: the max pyramid from `block_maxima`.
        block: cells per block edge (blocks per superblock edge).
        terrain_origin_m: (2,) position of vertex (0, 0).
        resolution_m: vertex spacing.
        max_range_m: rays longer than this are misses.
        height_range_m: (2,) lowest and highest vertex.
        out_range: (N,) written: range along the ray, metres; inf for a miss.
        out_normal: (N, 3) written: unit normal at the hit (NaN for a miss).
        out_albedo: (N, 3) written: albedo at the hit (0 for a miss).
        out_rays: (N, 3) written: the unit directions in the map frame.
        out_points: (N, 3) written: hit points in the map frame (NaN for a miss).
    """
    h_min = height_range_m[0]
    h_max = height_range_m[1]
    inv_res = 1.0 / resolution_m
    gx0 = (origin_m[0] - terrain_origin_m[0]) * inv_res
    gy0 = (origin_m[1] - terrain_origin_m[1]) * inv_res
    n_rays = rays_sensor.shape[0]
    n_chunks = (n_rays + _CHUNK - 1) // _CHUNK
    # prange splits its range into one contiguous run per thread; image rows differ a lot in cost (open water
    # above, short rays below), so chunks of rays are visited in a scattered order to balance the threads.
    stride = coprime_stride(n_chunks)
    for c in numba.prange(n_chunks):
        start = ((c * stride) % n_chunks) * _CHUNK
        _cast_chunk(
            start,
            min(start + _CHUNK, n_rays),
            origin_m,
            rotation,
            rays_sensor,
            heights_m,
            albedo,
            cell_max,
            block_max,
            super_max,
            block,
            h_min,
            h_max,
            inv_res,
            gx0,
            gy0,
            max_range_m,
            out_range,
            out_normal,
            out_albedo,
            out_rays,
            out_points,
        )


@numba.njit(cache=True, error_model="numpy")
def _cast_chunk(
    start,
    stop,
    origin_m,
    rotation,
    rays_sensor,
    heights_m,
    albedo,
    cell_max,
    block_max,
    super_max,
    block,
    h_min,
    h_max,
    inv_res,
    gx0,
    gy0,
    max_range_m,
    out_range,
    out_normal,
    out_albedo,
    out_rays,
    out_points,
):
    """Cast rays start..stop-1 (see `cast_rays`).

    Compile time: a serial function called from the parallel loop, so that numba's parallel passes see a
    one-call loop body rather than the whole traversal; and only the three large steps (`_cast_one`, `_march`,
    `_hit_cell`) are inlined in numba's IR, which deep-copies a callee's IR at every call site, while LLVM
    inlines the small helpers by itself: the first call into an empty cache compiles in 12-14 s rather than
    43-54 s, at the same speed. Without the three IR inlines the traversal runs 1.3-2x slower."""
    direction = np.empty((_CHUNK, 3))
    for k in range(start, stop):
        d = direction[k - start]
        for row in range(3):
            d[row] = (
                rotation[row, 0] * rays_sensor[k, 0]
                + rotation[row, 1] * rays_sensor[k, 1]
                + rotation[row, 2] * rays_sensor[k, 2]
            )
            out_rays[k, row] = d[row]
        _cast_one(
            k,
            k - start,
            origin_m,
            direction,
            heights_m,
            albedo,
            cell_max,
            block_max,
            super_max,
            block,
            h_min,
            h_max,
            inv_res,
            gx0,
            gy0,
            max_range_m,
            out_range,
            out_normal,
            out_albedo,
        )
        r = out_range[k]
        for row in range(3):
            out_points[k, row] = origin_m[row] + r * d[row] if r < math.inf else math.nan


@numba.njit(cache=True)
def coprime_stride(n: int) -> int:
    """A stride coprime to n (from the prime 7919 up): (k * stride) % n for k = 0..n-1 visits every index once,
    in a scattered order, so that a parallel loop's contiguous runs per thread mix cheap and costly items."""
    stride = 7919
    while math.gcd(stride, n) != 1:
        stride += 2
    return stride


@numba.njit(cache=True, inline="always", error_model="numpy")
def _cast_one(
    k,
    kk,
    origin_m,
    directions,
    heights_m,
    albedo,
    cell_max,
    block_max,
    super_max,
    block,
    h_min,
    h_max,
    inv_res,
    gx0,
    gy0,
    max_range_m,
    out_range,
    out_normal,
    out_albedo,
):
    nx, ny = heights_m.shape
    oz = origin_m[2]
    out_range[k] = math.inf
    out_normal[k, 0] = math.nan
    out_normal[k, 1] = math.nan
    out_normal[k, 2] = math.nan
    out_albedo[k, 0] = 0.0
    out_albedo[k, 1] = 0.0
    out_albedo[k, 2] = 0.0
    gdx = directions[kk, 0] * inv_res
    gdy = directions[kk, 1] * inv_res
    dz = directions[kk, 2]
    # Clip to the height slab [h_min, h_max] and to the terrain's xy box [0, nx-1] x [0, ny-1].
    t0 = 0.0
    t1 = max_range_m
    if oz > h_max and dz >= 0.0:
        return
    if dz < 0.0:
        if oz > h_max:
            t0 = (oz - h_max) / -dz
        # a hair past the lowest vertex, so that a flat terrain (h_min == h_max) is not clipped away
        t1 = min(t1, (oz - h_min) / -dz * (1.0 + 1e-9) + 1e-9)
    elif dz > 0.0:
        t1 = min(t1, (h_max - oz) / dz * (1.0 + 1e-9) + 1e-9)
    t0, t1 = _clip_axis(gx0, gdx, nx - 1, t0, t1)
    t0, t1 = _clip_axis(gy0, gdy, ny - 1, t0, t1)
    if t1 <= t0:
        return
    _march(
        k,
        t0,
        t1,
        gx0,
        gy0,
        oz,
        gdx,
        gdy,
        dz,
        heights_m,
        albedo,
        cell_max,
        block_max,
        super_max,
        block,
        inv_res,
        out_range,
        out_normal,
        out_albedo,
    )


@numba.njit(cache=True, error_model="numpy")
def _clip_axis(p0: float, d: float, size: float, t0: float, t1: float) -> tuple[float, float]:
    if d == 0.0:
        if p0 < 0.0 or p0 > size:
            return t0, -1.0
        return t0, t1
    ta = (0.0 - p0) / d
    tb = (size - p0) / d
    return max(t0, min(ta, tb)), min(t1, max(ta, tb))


@numba.njit(cache=True, error_model="numpy")
def _index_at(p0: float, d: float, t: float, inv_size: float, low: int, high: int) -> int:
    return min(max(_cell_index((p0 + t * d) * inv_size, d), low), high)


@numba.njit(cache=True, error_model="numpy")
def _exit_at(p0: float, d: float, inv_d: float, index: int, size: int) -> float:
    if d == 0.0:
        return math.inf
    return ((index + (1 if d > 0.0 else 0)) * size - p0) * inv_d


@numba.njit(cache=True, inline="always", error_model="numpy")
def _march(
    k,
    t0,
    t1,
    gx0,
    gy0,
    oz,
    gdx,
    gdy,
    dz,
    heights_m,
    albedo,
    cell_max,
    block_max,
    super_max,
    block,
    inv_res,
    out_range,
    out_normal,
    out_albedo,
):
    """Three-level Amanatides-Woo traversal: superblocks, blocks inside open superblocks, cells inside open
    blocks; a level is open where the ray's lowest point over it is not above its highest vertex."""
    nx, ny = heights_m.shape
    size2 = block * block
    step_x = 1 if gdx > 0.0 else -1
    step_y = 1 if gdy > 0.0 else -1
    sinv_x = 1.0 / gdx if gdx != 0.0 else math.inf
    sinv_y = 1.0 / gdy if gdy != 0.0 else math.inf
    inv_x = abs(sinv_x)
    inv_y = abs(sinv_y)
    inv_block = 1.0 / block
    inv_size2 = 1.0 / size2
    n2x, n2y = super_max.shape
    n1x, n1y = block_max.shape
    si = _index_at(gx0, gdx, t0, inv_size2, 0, n2x - 1)
    sj = _index_at(gy0, gdy, t0, inv_size2, 0, n2y - 1)
    ts_x = _exit_at(gx0, gdx, sinv_x, si, size2)
    ts_y = _exit_at(gy0, gdy, sinv_y, sj, size2)
    t = t0
    while t < t1 and 0 <= si < n2x and 0 <= sj < n2y:
        ts_exit = min(ts_x, ts_y)
        stop2 = min(ts_exit, t1)
        if oz + dz * (stop2 if dz < 0.0 else t) <= super_max[si, sj]:
            bi = _index_at(gx0, gdx, t, inv_block, si * block, min(si * block + block, n1x) - 1)
            bj = _index_at(gy0, gdy, t, inv_block, sj * block, min(sj * block + block, n1y) - 1)
            tb_x = _exit_at(gx0, gdx, sinv_x, bi, block)
            tb_y = _exit_at(gy0, gdy, sinv_y, bj, block)
            tb = t
            while tb < stop2 and 0 <= bi < n1x and 0 <= bj < n1y:
                tb_exit = min(tb_x, tb_y)
                stop1 = min(tb_exit, stop2)
                if oz + dz * (stop1 if dz < 0.0 else tb) <= block_max[bi, bj]:
                    ci = _index_at(gx0, gdx, tb, 1.0, bi * block, min(bi * block + block, nx - 1) - 1)
                    cj = _index_at(gy0, gdy, tb, 1.0, bj * block, min(bj * block + block, ny - 1) - 1)
                    tc_x = _exit_at(gx0, gdx, sinv_x, ci, 1)
                    tc_y = _exit_at(gy0, gdy, sinv_y, cj, 1)
                    tc = tb
                    while tc < stop1 and 0 <= ci <= nx - 2 and 0 <= cj <= ny - 2:
                        tc_exit = min(tc_x, tc_y)
                        stop0 = min(tc_exit, stop1)
                        if oz + dz * (stop0 if dz < 0.0 else tc) <= cell_max[ci, cj]:
                            if _hit_cell(
                                k,
                                ci,
                                cj,
                                tc,
                                stop0,
                                gx0,
                                gy0,
                                oz,
                                gdx,
                                gdy,
                                dz,
                                heights_m,
                                albedo,
                                inv_res,
                                out_range,
                                out_normal,
                                out_albedo,
                            ):
                                return
                        if tc_x < tc_y:
                            ci += step_x
                            tc_x += inv_x
                        else:
                            cj += step_y
                            tc_y += inv_y
                        tc = max(tc_exit, tc)
                if tb_x < tb_y:
                    bi += step_x
                    tb_x += block * inv_x
                else:
                    bj += step_y
                    tb_y += block * inv_y
                tb = max(tb_exit, tb)
        if ts_x < ts_y:
            si += step_x
            ts_x += size2 * inv_x
        else:
            sj += step_y
            ts_y += size2 * inv_y
        t = max(ts_exit, t)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _hit_cell(
    k, ci, cj, t, t_end, gx0, gy0, oz, gdx, gdy, dz, heights_m, albedo, inv_res, out_range, out_normal, out_albedo
) -> bool:
    """Intersect the ray segment [t, t_end] with the bilinear patch of cell (ci, cj); write the hit."""
    h00 = heights_m[ci, cj]
    h10 = heights_m[ci + 1, cj]
    h01 = heights_m[ci, cj + 1]
    h11 = heights_m[ci + 1, cj + 1]
    b = h10 - h00
    c = h01 - h00
    d = h00 - h10 - h01 + h11
    us = gx0 + t * gdx - ci
    vs = gy0 + t * gdy - cj
    a0 = h00 + b * us + c * vs + d * us * vs - (oz + dz * t)
    if a0 >= 0.0:
        s = 0.0  # entered the cell at (or, by rounding, just below) the surface: the crossing is here
    else:
        a2 = d * gdx * gdy
        a1 = b * gdx + c * gdy + d * (us * gdy + vs * gdx) - dz
        s = _first_root(a2, a1, a0, t_end - t)
        if s == math.inf:
            return False
    u = min(max(us + s * gdx, 0.0), 1.0)
    v = min(max(vs + s * gdy, 0.0), 1.0)
    out_range[k] = t + s
    nxv = -(b + d * v) * inv_res
    nyv = -(c + d * u) * inv_res
    norm = math.sqrt(nxv * nxv + nyv * nyv + 1.0)
    out_normal[k, 0] = nxv / norm
    out_normal[k, 1] = nyv / norm
    out_normal[k, 2] = 1.0 / norm
    for ch in range(3):
        out_albedo[k, ch] = (
            albedo[ci, cj, ch] * (1 - u) * (1 - v)
            + albedo[ci + 1, cj, ch] * u * (1 - v)
            + albedo[ci, cj + 1, ch] * (1 - u) * v
            + albedo[ci + 1, cj + 1, ch] * u * v
        )
    return True

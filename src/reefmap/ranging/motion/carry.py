"""Carrying a frame's range evidence into the next frame: the recursive part of the per-block range filter.

A block's evidence is the sum of its sources' log likelihoods over the range hypotheses and the beyond state
(`reefmap.ranging.motion.posterior`), without the prior: the prior is the current frame's own (the network's
classes of this image), and carrying it as well would count it once per frame.

The previous frame's evidence is looked up, not pushed (no holes, no collisions): for each block of the new
frame and each hypothesis r_k, the point r_k * ray is carried into the previous camera with
`previous_from_current`, projected, and the previous frame's evidence read at the nearest block and at the
point's range there (linear in inverse range between that block's hypotheses), shifted so that the previous
block's largest value is 0. The beyond state reads the beyond state of the block the ray's direction falls
on. Where the point falls outside the previous frame (or behind it, or outside the sweep's ranges) that
hypothesis gets the log of the mean likelihood of the block's carried ones: no preference for or against
it. A block of which nothing is seen gets 0 everywhere. The carried evidence is multiplied by `decay` < 1:
old evidence fades, so that a surface that changes (a fish, a wrong pose) is forgotten, and the count of
frames behind it stays bounded (`frames` carries count * decay + 1 per frame: at most 1 / (1 - decay)).

`carry_evidence` is compiled; `carry_evidence_reference` is the same in NumPy for tests.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.distortion_kernel import distort
from reefmap.geometry.transform import Transform

__all__ = ["carry_evidence", "carry_evidence_reference"]

# A point that lands on the first or last hypothesis to rounding is still inside the sweep.
_EDGE = 1e-9


def _check(evidence, frames, rays, hypotheses_m, decay):
    ev = np.asarray(evidence, dtype=np.float64)
    count = np.asarray(frames, dtype=np.float64)
    hyp = np.asarray(hypotheses_m, dtype=np.float64)
    ray = np.asarray(rays, dtype=np.float64)
    if ev.ndim != 3 or ev.shape[0] != len(hyp) + 1 or count.shape != ev.shape[1:] or ray.shape != (*ev.shape[1:], 3):
        raise ValueError(
            f"carry_evidence: need evidence (K + 1, h, w), frames (h, w), rays (h, w, 3) for K = {len(hyp)}; got "
            f"{ev.shape}, {count.shape}, {ray.shape}"
        )
    if not (math.isfinite(decay) and 0 <= decay < 1):
        raise ValueError(f"decay: must lie in [0, 1), got {decay}")
    return ev, count, hyp, ray


def _pixel_to_cell(u: NDArray, v: NDArray, pitch_px: float, offset_px: float) -> tuple[NDArray, NDArray]:
    return (u - offset_px) / pitch_px, (v - offset_px) / pitch_px


def carry_evidence_reference(
    evidence: NDArray,
    frames: NDArray,
    previous_from_current: Transform,
    rays: NDArray,
    hypotheses_m: NDArray,
    camera: PinholeCamera,
    pitch_px: float,
    offset_px: float,
    decay: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`carry_evidence` in plain NumPy (the reference for the compiled kernel).

    Raises:
        ValueError: as `carry_evidence`.
    """
    ev, count, hyp, ray = _check(evidence, frames, rays, hypotheses_m, decay)
    k_count = len(hyp)
    h, w = ev.shape[1:]
    flat = ray.reshape(-1, 3)
    inverse = 1.0 / hyp
    step = inverse[0] - inverse[1]
    out = np.zeros_like(ev)
    shifted = ev - ev.max(axis=0, keepdims=True)
    carried_frames = np.zeros((h, w))

    def block_of(points):
        uv = camera.project(points)
        gu, gv = _pixel_to_cell(uv[:, 0], uv[:, 1], pitch_px, offset_px)
        with np.errstate(invalid="ignore"):
            bu, bv = np.rint(gu), np.rint(gv)
            inside = np.isfinite(bu) & np.isfinite(bv) & (bu >= 0) & (bu <= w - 1) & (bv >= 0) & (bv <= h - 1)
        bu = np.where(inside, bu, 0).astype(np.int64)
        bv = np.where(inside, bv, 0).astype(np.int64)
        return inside & (points[:, 2] > 0), bv, bu

    seen = np.zeros_like(ev, dtype=bool)
    for k, range_m in enumerate(hyp):
        points = previous_from_current.apply(flat * range_m)
        inside, bv, bu = block_of(points)
        position = (inverse[0] - 1.0 / np.linalg.norm(points, axis=1)) / step
        lo = np.clip(np.floor(position), 0, k_count - 2).astype(np.int64)
        frac = position - lo
        inside &= (position >= -_EDGE) & (position <= k_count - 1 + _EDGE)
        value = (1 - frac) * shifted[lo, bv, bu] + frac * shifted[lo + 1, bv, bu]
        out[k] = np.where(inside, value, 0.0).reshape(h, w)
        seen[k] = inside.reshape(h, w)
    direction = flat @ previous_from_current.rotation.T
    inside, bv, bu = block_of(direction)
    out[k_count] = np.where(inside, shifted[k_count, bv, bu], 0.0).reshape(h, w)
    seen[k_count] = inside.reshape(h, w)
    carried_frames = np.where(inside, count[bv, bu], 0.0).reshape(h, w)
    with np.errstate(divide="ignore"):
        neutral = np.log(np.sum(np.where(seen, np.exp(out), 0.0), axis=0) / np.maximum(seen.sum(axis=0), 1))
    out = np.where(seen, out, np.where(seen.any(axis=0), neutral, 0.0)[None])
    return out * decay, carried_frames * decay


def carry_evidence(
    evidence: NDArray,
    frames: NDArray,
    previous_from_current: Transform,
    rays: NDArray,
    hypotheses_m: NDArray,
    camera: PinholeCamera,
    pitch_px: float,
    offset_px: float,
    decay: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The previous frame's evidence and frame count, looked up from the new frame's blocks (module docstring).

    Args:
        evidence: (K + 1, h, w) the previous frame's log evidence (hypotheses, then beyond).
        frames: (h, w) how many frames the previous evidence holds (decayed count).
        previous_from_current: takes points from the new camera's sensor frame into the previous one's.
        rays: (h, w, 3) unit rays of the new frame's block centres (`block_rays`).
        hypotheses_m: (K,) ranges, nearest first, evenly spaced in inverse range.
        camera: the full-size camera.
        pitch_px, offset_px: the grid: cell (r, c) is centred on pixel (c * pitch_px + offset_px, r * pitch_px
            + offset_px) (a block grid of `downsample` s: pitch s, offset (s - 1) / 2).
        decay: factor in [0, 1) on the carried evidence and count.

    Returns:
        ((K + 1, h, w) carried log evidence, (h, w) carried frame count); both 0 where nothing is carried.

    Raises:
        ValueError: shapes that do not agree, or a decay outside [0, 1).
    """
    ev, count, hyp, ray = _check(evidence, frames, rays, hypotheses_m, decay)
    intrinsics = np.array([camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px], dtype=np.float64)
    return _carry_kernel(
        np.ascontiguousarray(ev),
        np.ascontiguousarray(count),
        np.ascontiguousarray(previous_from_current.rotation, dtype=np.float64),
        np.asarray(previous_from_current.translation_m, dtype=np.float64),
        np.ascontiguousarray(ray),
        hyp,
        intrinsics,
        np.asarray(camera.distortion, dtype=np.float64),
        float(pitch_px),
        float(offset_px),
        float(decay),
    )


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _carry_kernel(
    ev, count, rotation, translation, rays, hyp, intrinsics, distortion, pitch, offset, decay
):  # pragma: no cover
    k_count = hyp.shape[0]
    n_states, h, w = ev.shape
    top = np.empty((h, w))
    for r in numba.prange(h):
        for c in range(w):
            best = -np.inf
            for k in range(n_states):
                best = max(best, ev[k, r, c])
            top[r, c] = best
    out = np.zeros((n_states, h, w))
    frames = np.zeros((h, w))
    # One row of new blocks per parallel item; each hypothesis is a loop along the row (vector code), its
    # lookups a second loop.
    for r in numba.prange(h):
        direction = np.empty((3, w))
        for i in range(3):
            for c in range(w):
                direction[i, c] = (
                    rotation[i, 0] * rays[r, c, 0] + rotation[i, 1] * rays[r, c, 1] + (rotation[i, 2] * rays[r, c, 2])
                )
        block = np.empty(w, dtype=np.int64)
        position = np.empty(w)
        seen = np.zeros((n_states, w), dtype=np.bool_)
        for k in range(n_states):
            # the beyond state (k = K) follows the ray's direction, the hypotheses their points
            scale = hyp[k] if k < k_count else 1.0
            shift = 1.0 if k < k_count else 0.0
            _blocks(
                direction, scale, shift, translation, intrinsics, distortion, pitch, offset, h, w, hyp, block, position
            )
            values = out[k, r]
            for c in range(w):
                b = block[c]
                if b < 0:
                    continue
                br, bc = b // w, b - (b // w) * w
                if k < k_count:
                    lo = min(max(int(math.floor(position[c])), 0), k_count - 2)
                    frac = position[c] - lo
                    if position[c] < -_EDGE or position[c] > k_count - 1 + _EDGE:
                        continue
                    values[c] = (1.0 - frac) * ev[lo, br, bc] + frac * ev[lo + 1, br, bc] - top[br, bc]
                else:
                    values[c] = ev[k_count, br, bc] - top[br, bc]
                    frames[r, c] = count[br, bc] * decay
                seen[k, c] = True
        _fill_unseen_row(out, r, seen, decay)
    return out, frames


@numba.njit(cache=True, error_model="numpy")
def _blocks(
    direction, scale, shift, translation, intrinsics, distortion, pitch, offset, h, w, hyp, block, position
):  # pragma: no cover - compiled
    """For a row of points scale * direction + shift * translation (previous sensor frame): the nearest block
    of the previous grid (row * w + col, -1 when behind or outside) and the point's position on the previous
    block's hypotheses (fractional index, linear in inverse range)."""
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    inverse0 = 1.0 / hyp[0]
    step = inverse0 - 1.0 / hyp[1]
    tx, ty, tz = shift * translation[0], shift * translation[1], shift * translation[2]
    for c in range(direction.shape[1]):
        px = scale * direction[0, c] + tx
        py = scale * direction[1, c] + ty
        pz = scale * direction[2, c] + tz
        xd, yd = distort(px / pz, py / pz, distortion)
        bu = np.rint((fx * xd + cx - offset) / pitch)
        bv = np.rint((fy * yd + cy - offset) / pitch)
        inside = (pz > 0) & (bu >= 0) & (bu <= w - 1) & (bv >= 0) & (bv <= h - 1)
        block[c] = np.int64(bv * w + bu) if inside else -1
        position[c] = (inverse0 - 1.0 / math.sqrt(px * px + py * py + pz * pz)) / step


@numba.njit(cache=True, error_model="numpy")
def _fill_unseen_row(out, r, seen, decay):  # pragma: no cover - compiled
    """Unseen states of row r get the log mean likelihood of the seen ones (no preference); all times `decay`."""
    n_states, _, w = out.shape
    total = np.zeros(w)
    n_seen = np.zeros(w)
    for k in range(n_states):
        values, flags = out[k, r], seen[k]
        for c in range(w):
            if flags[c]:
                total[c] += math.exp(values[c])
                n_seen[c] += 1.0
    neutral = np.zeros(w)
    for c in range(w):
        if n_seen[c] > 0:
            neutral[c] = math.log(total[c] / n_seen[c])
    for k in range(n_states):
        values, flags = out[k, r], seen[k]
        for c in range(w):
            values[c] = (values[c] if flags[c] else neutral[c]) * decay

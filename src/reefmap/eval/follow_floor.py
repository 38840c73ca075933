"""The best a terrain follower could do: the least RMS clearance error of any height profile over a known
terrain that keeps the rate limits and never touches the terrain (`reefmap experiment follow`'s
`rate_limited_floor`).

It separates the follower's error from the vehicle's: no follower with the same climb and descent rates, not even
one that knew the terrain exactly, flies a lower RMS error over the same frames. Found by dynamic programming over
heights on a lattice of `resolution_m`: the cost so far of the best profile ending at each height, carried from
frame to frame through the heights one step of the rate limits can reach (a sliding minimum), then the cheapest
end traced back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from reefmap.planning.follow import FollowConfig

__all__ = ["FollowFloor", "rate_limited_floor"]

_MAX_LEVELS = 200_000
"""Heights of the lattice at most (a 200 m span at 1 mm): more is an absurd input."""
_MAX_CELLS = 50_000_000
"""Frames x heights at most (the trace back's 200 MB)."""


@dataclass(frozen=True)
class FollowFloor:
    """The best rate-limited profile.

    Attributes:
        rms_clearance_error_m: its RMS clearance error over the scored frames, metres.
        height_m: (N,) its height at each frame, metres.
    """

    rms_clearance_error_m: float
    height_m: NDArray[np.float64]


def rate_limited_floor(
    terrain_top_m: ArrayLike,
    dt_s: ArrayLike,
    start_m: float,
    scored: ArrayLike,
    cfg: FollowConfig,
    resolution_m: float = 0.001,
) -> FollowFloor:
    """The least RMS of (height − terrain top − `cfg.clearance_m`) over the scored frames, for heights that start
    at `start_m`, change between frames by at most `cfg.max_climb_m_s` up and `cfg.max_descent_m_s` down, and stay
    above the terrain's top at every frame (module docstring).

    Each step's reach is rounded to whole lattice steps; with a lattice much finer than a step (1 mm against the
    2–5 cm of a frame at the default rates) the floor is exact to about a millimetre.

    Args:
        terrain_top_m: (N,) the highest terrain within the vehicle's radius at each frame, metres.
        dt_s: (N-1,) seconds between consecutive frames.
        start_m: the height at the first frame, metres (above the first frame's terrain).
        scored: (N,) bool, the frames the RMS is taken over (at least one).
        cfg: the target clearance and the rate limits.
        resolution_m: the height lattice's spacing, metres.

    Raises:
        ValueError: wrong shapes, non-finite values, a time step <= 0, no scored frame, a start at or below the
            terrain, a lattice coarser than a frame's climb or descent or too large for the heights and frames, or
            a terrain no profile at the rate limits clears.
    """
    top = np.asarray(terrain_top_m, dtype=np.float64).reshape(-1)
    dt = np.asarray(dt_s, dtype=np.float64).reshape(-1)
    scored = np.asarray(scored, dtype=bool).reshape(-1)
    _check(top, dt, scored, float(start_m), resolution_m)
    heights, below_start = _lattice(top, float(start_m), cfg.clearance_m, resolution_m)
    climb = np.rint(cfg.max_climb_m_s * dt / resolution_m).astype(np.int64)
    descent = np.rint(cfg.max_descent_m_s * dt / resolution_m).astype(np.int64)
    if dt.size and min(climb.min(), descent.min()) < 1:
        raise ValueError(f"resolution: {resolution_m} m is coarser than a frame's climb or descent")
    if len(top) * len(heights) > _MAX_CELLS:
        raise ValueError(f"terrain_top: {len(top)} frames x {len(heights)} heights, more than {_MAX_CELLS}")
    cost = np.full(len(heights), np.inf)
    cost[below_start] = 0.0
    came_from = np.empty((len(top), len(heights)), dtype=np.int32)
    for k in range(len(top)):
        if k > 0:
            cost, came_from[k] = _reach(cost, int(climb[k - 1]), int(descent[k - 1]))
        error = heights - top[k] - cfg.clearance_m
        cost = cost + np.where(heights > top[k], error**2 if scored[k] else 0.0, np.inf)
    end = int(np.argmin(cost))
    if not math.isfinite(cost[end]):
        raise ValueError("terrain_top: no profile at these rate limits clears the terrain")
    path = np.empty(len(top), dtype=np.int64)
    path[-1] = end
    for k in range(len(top) - 1, 0, -1):
        path[k - 1] = came_from[k, path[k]]
    return FollowFloor(math.sqrt(cost[end] / np.count_nonzero(scored)), heights[path])


def _check(top: NDArray, dt: NDArray, scored: NDArray, start_m: float, resolution_m: float) -> None:
    if top.size == 0 or not np.isfinite(top).all():
        raise ValueError("terrain_top: expected N >= 1 finite heights")
    if dt.shape != (top.size - 1,) or not (np.isfinite(dt).all() and np.all(dt > 0)):
        raise ValueError(f"dt: expected {top.size - 1} finite time steps > 0 s, got shape {dt.shape}")
    if scored.shape != top.shape or not scored.any():
        raise ValueError(f"scored: expected {top.size} flags with at least one set")
    if not (math.isfinite(start_m) and start_m > top[0]):
        raise ValueError(f"start: must be above the first frame's terrain ({top[0]:.3f} m), got {start_m}")
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f"resolution: must be > 0 m, got {resolution_m}")


def _lattice(top: NDArray, start_m: float, clearance_m: float, resolution_m: float) -> tuple[NDArray, int]:
    """Heights from just below the lowest terrain top to the highest target (no profile gains from flying above
    every target or the start), with `start_m` on the lattice; and the start's index."""
    below = math.ceil((start_m - top.min()) / resolution_m) + 1
    above = max(0, math.ceil((top.max() + clearance_m - start_m) / resolution_m))
    if below + above + 1 > _MAX_LEVELS:
        raise ValueError(f"resolution: {below + above + 1} heights on the lattice, more than {_MAX_LEVELS}")
    return start_m + (np.arange(below + above + 1) - below) * resolution_m, below


def _reach(cost: NDArray, climb: int, descent: int) -> tuple[NDArray, NDArray]:
    """The least cost of reaching each height from the heights `descent` above to `climb` below it (lattice
    steps), and where it came from."""
    count = len(cost)
    best = np.full(count, np.inf)
    index = np.arange(count, dtype=np.int32)
    origin = index.copy()
    for shift in range(-descent, climb + 1):
        if abs(shift) >= count:
            continue
        target = slice(max(shift, 0), count + min(shift, 0))
        source = slice(max(-shift, 0), count - max(shift, 0))
        better = cost[source] < best[target]
        best[target] = np.where(better, cost[source], best[target])
        origin[target] = np.where(better, index[source], origin[target])
    return best, origin

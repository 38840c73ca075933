"""The best height profile along a line at a vehicle's climb and descent rates: least squares to a wanted height,
never at or below a floor.

The follow experiment's floor (`reefmap.eval.follow_floor`) is this plan over the whole line with the terrain
known exactly. Dynamic programming over heights on a lattice of `resolution_m`: the cost so far of the best
profile ending at each height, carried from point to point through the heights one step of the rate limits can
reach (a sliding minimum), then the cheapest end traced back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["HeightPlan", "plan_heights"]

_MAX_LEVELS = 200_000
"""Heights of the lattice at most (a 200 m span at 1 mm): more is an absurd input."""
_MAX_CELLS = 50_000_000
"""Points x heights at most (the trace back's 200 MB)."""


@dataclass(frozen=True)
class HeightPlan:
    """A planned profile.

    Attributes:
        height_m: (N,) the height at each point, metres.
        cost_m2: the sum of the weighted squared differences to the wanted heights, m^2.
    """

    height_m: NDArray[np.float64]
    cost_m2: float


def plan_heights(
    wanted_m: ArrayLike,
    floor_m: ArrayLike,
    weight: ArrayLike,
    dt_s: ArrayLike,
    start_m: float,
    climb_m_s: float,
    descent_m_s: float,
    resolution_m: float = 0.001,
) -> HeightPlan | None:
    """The heights h (from `start_m` at the first point, changing between points by at most `climb_m_s` up and
    `descent_m_s` down) that minimise sum weight (h - wanted)^2 with h above `floor_m` at every point.

    Each step's reach is rounded to whole lattice steps; with a lattice much finer than a step the plan is exact
    to about a lattice step.

    Args:
        wanted_m: (N,) the height wanted at each point, metres (any value where its weight is 0).
        floor_m: (N,) the height each point must be above, metres (-inf: no floor there).
        weight: (N,) >= 0, how much each point's difference counts.
        dt_s: (N-1,) seconds between consecutive points.
        start_m: the height at the first point, metres.
        climb_m_s, descent_m_s: the rate limits, m/s.
        resolution_m: the height lattice's spacing, metres.

    Returns:
        The plan, or None where no profile at the rate limits stays above the floor (the start at or below the
        first point's floor among them).

    Raises:
        ValueError: wrong shapes, non-finite values (a floor may be -inf, a wanted height NaN where its weight
            is 0), a time step <= 0, a negative weight or rate, a lattice coarser than a step's climb or
            descent, or a lattice too large for the heights and points.
    """
    wanted, floor, weight, dt = _checked(wanted_m, floor_m, weight, dt_s, start_m, resolution_m)
    climb = np.rint(climb_m_s * dt / resolution_m).astype(np.int64)
    descent = np.rint(descent_m_s * dt / resolution_m).astype(np.int64)
    if not (math.isfinite(climb_m_s) and math.isfinite(descent_m_s) and climb_m_s >= 0 and descent_m_s >= 0):
        raise ValueError(f"rates: climb and descent must be finite and >= 0 m/s, got {climb_m_s}, {descent_m_s}")
    if dt.size and min(climb.min(), descent.min()) < 1:
        raise ValueError(f"resolution: {resolution_m} m is coarser than a step's climb or descent")
    heights, start = _lattice(wanted, floor, weight, float(start_m), resolution_m)
    if len(wanted) * len(heights) > _MAX_CELLS:
        raise ValueError(f"wanted: {len(wanted)} points x {len(heights)} heights, more than {_MAX_CELLS}")
    cost = np.full(len(heights), np.inf)
    cost[start] = 0.0
    came_from = np.empty((len(wanted), len(heights)), dtype=np.int32)
    for k in range(len(wanted)):
        if k > 0:
            cost, came_from[k] = _reach(cost, int(climb[k - 1]), int(descent[k - 1]))
        step = weight[k] * (heights - wanted[k]) ** 2 if weight[k] > 0 else 0.0
        cost = cost + np.where(heights > floor[k], step, np.inf)
    end = int(np.argmin(cost))
    if not math.isfinite(cost[end]):
        return None
    path = np.empty(len(wanted), dtype=np.int64)
    path[-1] = end
    for k in range(len(wanted) - 1, 0, -1):
        path[k - 1] = came_from[k, path[k]]
    return HeightPlan(heights[path], float(cost[end]))


def _checked(wanted_m, floor_m, weight, dt_s, start_m: float, resolution_m: float) -> tuple[NDArray, ...]:
    wanted = np.asarray(wanted_m, dtype=np.float64).reshape(-1)
    floor = np.asarray(floor_m, dtype=np.float64).reshape(-1)
    weight = np.asarray(weight, dtype=np.float64).reshape(-1)
    dt = np.asarray(dt_s, dtype=np.float64).reshape(-1)
    n = wanted.size
    if n == 0 or floor.shape != (n,) or weight.shape != (n,):
        raise ValueError(f"wanted, floor, weight: expected N >= 1 values each, got {n}, {floor.size}, {weight.size}")
    if not (np.all(np.isfinite(weight)) and np.all(weight >= 0)):
        raise ValueError("weight: expected finite values >= 0")
    if not np.all(np.isfinite(wanted[weight > 0])):
        raise ValueError("wanted: expected finite heights where the weight is above 0")
    if np.any(np.isnan(floor)) or np.any(floor == np.inf):
        raise ValueError("floor: expected finite heights or -inf (no floor)")
    if dt.shape != (n - 1,) or not (np.isfinite(dt).all() and np.all(dt > 0)):
        raise ValueError(f"dt: expected {n - 1} finite time steps > 0 s, got shape {dt.shape}")
    if not math.isfinite(start_m):
        raise ValueError(f"start: expected a finite height, got {start_m}")
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f"resolution: must be > 0 m, got {resolution_m}")
    return wanted, floor, weight, dt


def _lattice(wanted: NDArray, floor: NDArray, weight: NDArray, start_m: float, resolution_m: float):
    """Heights from just below the lowest floor (or the start) to the highest wanted height (or the start): no
    profile gains from flying above every wanted height and the start; `start_m` on the lattice. And the start's
    index."""
    finite_floor = floor[np.isfinite(floor)]
    low = min(start_m, float(finite_floor.min()) if finite_floor.size else start_m, _min_wanted(wanted, weight))
    high = max(start_m, float(wanted[weight > 0].max()) if np.any(weight > 0) else start_m)
    below = math.ceil((start_m - low) / resolution_m) + 1
    above = max(0, math.ceil((high - start_m) / resolution_m))
    if below + above + 1 > _MAX_LEVELS:
        raise ValueError(f"resolution: {below + above + 1} heights on the lattice, more than {_MAX_LEVELS}")
    return start_m + (np.arange(below + above + 1) - below) * resolution_m, below


def _min_wanted(wanted: NDArray, weight: NDArray) -> float:
    used = wanted[weight > 0]
    return float(used.min()) if used.size else math.inf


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

"""The figure of a terrain-following run: the flown heights over the true terrain along the line."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from reefmap.viz.png import save_png

__all__ = ["BEST_PROFILE", "plot_follow"]

BEST_PROFILE = "best at the rate limits"
"""The name of the rate-limited floor's profile among the runs."""

_STYLES = {
    "default": {"color": "tab:blue"},
    "classes": {"color": "tab:orange"},
    "oracle": {"color": "tab:green"},
    "fixed_depth": {"color": "black", "ls": "-."},
    BEST_PROFILE: {"color": "0.45", "ls": "--", "lw": 1.0},
}


def plot_follow(
    terrain_x_m: NDArray[np.float64],
    terrain_top_m: NDArray[np.float64],
    runs: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]],
    highest_ahead: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    clearance_m: float,
    out_path: str | os.PathLike,
    *,
    title: str = "",
) -> Path:
    """Write a PNG: the true terrain under the line (its highest point within the vehicle's radius), the
    target height above it, each variant's flown height, and the map's highest upper bound in the corridor ahead
    at each of the default's frames.

    Args:
        terrain_x_m, terrain_top_m: (M,) positions along the line and the terrain's top there, metres.
        runs: variant -> ((N,) x, (N,) flown height), metres (NaN after a crash).
        highest_ahead: ((N,) x, (N,) highest upper bound ahead) of the default run, or None.
        clearance_m: the target clearance, metres.
        out_path: output PNG.
        title: figure title.

    Raises:
        OSError: if the file cannot be written.
    """
    fig, ax = plt.subplots(figsize=(10, 3.6))
    ax.fill_between(terrain_x_m, np.nanmin(terrain_top_m) - 0.2, terrain_top_m, color="0.8", label="true terrain")
    ax.plot(terrain_x_m, terrain_top_m + clearance_m, "k:", lw=0.8, label=f"terrain + {clearance_m:.2f} m")
    if highest_ahead is not None:
        ax.plot(
            *highest_ahead, color="tab:blue", lw=0.8, ls="--", alpha=0.7, label="default: highest upper bound ahead"
        )
    for name, (x, height) in runs.items():
        ax.plot(x, height, label=name, **{"lw": 1.4, **_STYLES.get(name, {})})
    ax.set_xlabel("x along the line [m]")
    ax.set_ylabel("height [m]")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    if title:
        ax.set_title(title, fontsize=9)
    return save_png(fig, out_path)

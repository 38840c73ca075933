"""The figure of a path's clearance: the path over the map's section along it, with its bounds and the truth."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from reefmap.viz.png import save_png

__all__ = ["plot_clearance"]


def plot_clearance(
    path_map: NDArray[np.float64],
    section: dict[str, NDArray[np.float64]],
    highest_m: NDArray[np.float64],
    radius_m: float,
    out_path: str | os.PathLike,
    *,
    truth_m: NDArray[np.float64] | None = None,
    title: str = "",
) -> Path:
    """Write a PNG: height against distance along the path of the path, the map under it (elevation, lower
    and upper bound), the highest upper bound within the radius, the truth when given; unknown stretches shaded.

    Args:
        path_map: (N, 3) waypoints, metres.
        section: "elevation", "lower_bound", "upper_bound": (N,) the map under each waypoint (NaN: none).
        highest_m: (N,) the highest upper bound within the radius (NaN: unknown).
        radius_m: the vehicle's radius (for the legend).
        out_path: output PNG.
        truth_m: (N,) true terrain height under each waypoint, or None.
        title: figure title.

    Raises:
        OSError: if the file cannot be written.
    """
    steps = np.linalg.norm(np.diff(path_map[:, :2], axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(steps)])
    fig, ax = plt.subplots(figsize=(10, 3.4))
    ax.fill_between(
        along,
        section["lower_bound"],
        section["upper_bound"],
        color="tab:blue",
        alpha=0.25,
        label="map: lower/upper bound",
    )
    ax.plot(along, section["elevation"], "tab:blue", lw=1.0, label="map: elevation")
    ax.plot(along, highest_m, "tab:red", lw=1.0, label=f"highest upper bound within {radius_m:.2f} m")
    if truth_m is not None:
        ax.plot(along, truth_m, "k--", lw=1.0, label="truth")
    ax.plot(along, path_map[:, 2], "tab:green", lw=1.6, label="path")
    unknown = ~np.isfinite(highest_m)
    if unknown.any():
        ax.fill_between(
            along,
            0,
            1,
            where=unknown,
            transform=ax.get_xaxis_transform(),
            color="0.85",
            label="unknown (no cell within the radius)",
        )
    ax.set_xlabel("distance along the path [m]")
    ax.set_ylabel("height [m]")
    ax.legend(loc="upper right", fontsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    return save_png(fig, out_path)

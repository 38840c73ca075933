"""Figures of a fused map: elevation, bound width, error against truth, a cross section with its bounds."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from reefmap.io.atomic import atomic_path
from reefmap.mapping.grid import GridMap

__all__ = ["plot_map_overview"]


def _extent(grid: GridMap) -> tuple[float, float, float, float]:
    (x0, y0), (lx, ly) = grid.position_m, grid.length_m
    # imshow of the unwrapped buffer: rows run from +x (top) to -x, columns from +y (left) to -y.
    return (y0 + ly / 2, y0 - ly / 2, x0 - lx / 2, x0 + lx / 2)


def plot_map_overview(
    fused: GridMap,
    truth_m: NDArray[np.float64] | None,
    path: str | os.PathLike,
    *,
    title: str = "",
    trajectory_xy_m: NDArray[np.float64] | None = None,
    section_y_m: float = 0.0,
) -> Path:
    """Write a 2x2 PNG: fused elevation, bound width, error (if truth), and the cross section at y.

    Args:
        fused: the fused map (layers elevation, lower_bound, upper_bound).
        truth_m: (rows, cols) true heights in buffer order, or None.
        path: output PNG.
        title: figure title.
        trajectory_xy_m: (N, 2) robot positions to overlay.
        section_y_m: y of the cross section, metres.

    Raises:
        ValueError: if `section_y_m` lies outside the map.
        OSError: if the file cannot be written.
    """
    elevation = fused.unwrapped("elevation")
    lower = fused.unwrapped("lower_bound")
    upper = fused.unwrapped("upper_bound")
    truth = None if truth_m is None else np.roll(truth_m, (-fused.start_index[0], -fused.start_index[1]), (0, 1))
    extent = _extent(fused)
    fig, axes = plt.subplots(2, 2, figsize=(11, 9), constrained_layout=True)
    panels = [
        (axes[0, 0], elevation, "fused elevation [m]", "viridis"),
        (axes[0, 1], upper - lower, "bound width upper - lower [m]", "magma"),
    ]
    if truth is not None:
        err = elevation - truth
        lim = float(np.nanmax(np.abs(err))) if np.any(np.isfinite(err)) else 1.0
        panels.append((axes[1, 0], err, "error (fused - truth) [m]", "coolwarm"))
    else:
        axes[1, 0].axis("off")
    for ax, data, label, cmap in panels:
        kwargs = {"vmin": -lim, "vmax": lim} if label.startswith("error") else {}
        im = ax.imshow(data, extent=extent, origin="upper", cmap=cmap, interpolation="nearest", **kwargs)
        ax.set_xlabel("y [m] (left is +y)")
        ax.set_ylabel("x [m]")
        ax.set_title(label)
        fig.colorbar(im, ax=ax, shrink=0.8)
        if trajectory_xy_m is not None and len(trajectory_xy_m):
            ax.plot(trajectory_xy_m[:, 1], trajectory_xy_m[:, 0], "w-", lw=1)
    for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
        ax.axvline(section_y_m, color="k", lw=0.5, ls="--")

    x, y = fused.cell_positions()
    col_positions = np.roll(y[0], -fused.start_index[1])
    col = int(np.argmin(np.abs(col_positions - section_y_m)))
    if abs(col_positions[col] - section_y_m) > fused.resolution_m:
        plt.close(fig)
        raise ValueError(f"section_y_m={section_y_m} lies outside the map {fused.describe()}")
    xs = np.roll(x[:, 0], -fused.start_index[0])
    ax = axes[1, 1]
    ax.fill_between(xs, lower[:, col], upper[:, col], color="tab:blue", alpha=0.25, label="lower/upper bound")
    ax.plot(xs, elevation[:, col], "tab:blue", lw=1.2, label="fused elevation")
    if truth is not None:
        ax.plot(xs, truth[:, col], "k--", lw=1, label="truth")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("height [m]")
    ax.set_title(f"cross section y = {col_positions[col]:.2f} m")
    ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return Path(path)

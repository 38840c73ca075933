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
from reefmap.viz.png import save_png

__all__ = ["plot_cross_sections", "plot_map_overview", "plot_truth_map", "write_map_figures"]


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
    truth = None if truth_m is None else fused.unwrap(truth_m)
    extent = _extent(fused)
    fig, axes = plt.subplots(2, 2, figsize=(11, 9))
    # a fixed layout: the constrained one measured every tick label again and again, most of the figure's time
    fig.subplots_adjust(left=0.07, right=0.97, bottom=0.06, top=0.93, wspace=0.25, hspace=0.22)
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

    x, y = (fused.unwrap(a) for a in fused.cell_positions())
    col_positions = y[0]
    col = int(np.argmin(np.abs(col_positions - section_y_m)))
    if abs(col_positions[col] - section_y_m) > fused.resolution_m:
        plt.close(fig)
        raise ValueError(f"section_y_m={section_y_m} lies outside the map {fused.describe()}")
    xs = x[:, 0]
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


def _section(fused: GridMap, layer: NDArray[np.float64], y_m: float) -> tuple[NDArray, NDArray, float] | None:
    """(x positions, unwrapped column values, column y) of the cells nearest the line y = y_m, or None."""
    x, y = (fused.unwrap(a) for a in fused.cell_positions())
    col_positions = y[0]
    col = int(np.argmin(np.abs(col_positions - y_m)))
    if abs(col_positions[col] - y_m) > fused.resolution_m:
        return None
    xs = x[:, 0]
    return xs, layer[:, col], float(col_positions[col])


def plot_cross_sections(
    fused: GridMap,
    truth_m: NDArray[np.float64] | None,
    path: str | os.PathLike,
    sections_y_m: tuple[float, ...] = (0.0, 0.5, 1.0),
    *,
    title: str = "",
    x_range_m: tuple[float, float] | None = None,
) -> Path:
    """Write a PNG with one panel per line y = const: fused elevation, the lower/upper band and the truth.

    Args:
        fused: the fused map.
        truth_m: (rows, cols) true heights in buffer order, or None.
        path: output PNG.
        sections_y_m: the lines, metres (lines outside the map are left out).
        title: figure title.
        x_range_m: x limits of the panels (default: the observed part).

    Raises:
        OSError: if the file cannot be written.
    """
    layers = {name: fused.unwrapped(name) for name in ("elevation", "lower_bound", "upper_bound")}
    truth = None if truth_m is None else fused.unwrap(truth_m)
    fig, axes = plt.subplots(len(sections_y_m), 1, figsize=(10, 2.6 * len(sections_y_m)), squeeze=False)
    observed_x = []
    for ax, y_m in zip(axes[:, 0], sections_y_m, strict=True):
        section = _section(fused, layers["elevation"], y_m)
        if section is None:
            ax.set_title(f"y = {y_m:.2f} m lies outside the map")
            ax.axis("off")
            continue
        xs, elevation, y_col = section
        lower = _section(fused, layers["lower_bound"], y_m)[1]
        upper = _section(fused, layers["upper_bound"], y_m)[1]
        observed_x += list(xs[np.isfinite(elevation)])
        ax.fill_between(xs, lower, upper, color="tab:blue", alpha=0.25, label="lower/upper bound")
        ax.plot(xs, elevation, "tab:blue", lw=1.2, label="fused elevation")
        if truth is not None:
            ax.plot(xs, _section(fused, truth, y_m)[1], "k--", lw=1, label="truth")
        ax.set_ylabel("height [m]")
        ax.set_title(f"cross section y = {y_col:.2f} m", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    for ax in axes[:, 0]:
        if x_range_m is not None:
            ax.set_xlim(*x_range_m)
        elif observed_x:
            ax.set_xlim(min(observed_x) - 0.2, max(observed_x) + 0.2)
    axes[-1, 0].set_xlabel("x [m]")
    if title:
        fig.suptitle(title)
    return save_png(fig, path)


def plot_truth_map(fused: GridMap, truth_m: NDArray[np.float64], path: str | os.PathLike, *, title: str = "") -> Path:
    """Write a PNG of the true heights on the map's cells (buffer order in, drawn like the fused map).

    Raises:
        OSError: if the file cannot be written.
    """
    truth = fused.unwrap(truth_m)
    fig, ax = plt.subplots(figsize=(6, 8))
    fig.subplots_adjust(left=0.12, right=0.95, bottom=0.07, top=0.95)
    im = ax.imshow(truth, extent=_extent(fused), origin="upper", cmap="viridis", interpolation="nearest")
    ax.set_xlabel("y [m] (left is +y)")
    ax.set_ylabel("x [m]")
    ax.set_title(title or "true terrain, map frame [m]")
    fig.colorbar(im, ax=ax, shrink=0.8)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return Path(path)


def write_map_figures(fused: GridMap, truth_m, out: Path, title: str, trajectory_xy_m=None) -> list[str]:
    """Map overview and cross sections, and the truth map when truth is given; returns the file names.

    Raises:
        OSError: if a figure cannot be written.
    """
    names = ["map_overview.png", "cross_sections.png"]
    plot_map_overview(fused, truth_m, out / names[0], title=title, trajectory_xy_m=trajectory_xy_m)
    plot_cross_sections(fused, truth_m, out / names[1], title=title)
    if truth_m is not None:
        plot_truth_map(fused, truth_m, out / "truth_map.png")
        names.append("truth_map.png")
    return names

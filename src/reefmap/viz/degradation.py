"""Figure of the degradation experiment: mean range variance against noise and blur (as the paper's)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from reefmap.io.atomic import atomic_path

__all__ = ["plot_degradation"]


def plot_degradation(result: dict, path: str | os.PathLike) -> Path:
    """Two panels: mean per-frame range variance vs Gaussian noise sigma and vs blur kernel size, with the
    pixel accuracy on a second axis where the result has it.

    Raises:
        OSError: if the file cannot be written.
    """
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, key, label in (
        (axes[0], "noise", "Gaussian noise sigma (image in [0, 1])"),
        (axes[1], "blur", "blur kernel size [px]"),
    ):
        sweep = result[key]
        ax.plot(sweep["levels"], sweep["mean_var_m2"], "o-")
        ax.set_xlabel(label)
        ax.set_ylabel("mean range variance per frame [m$^2$]")
        ax.set_title(f"{key}: Spearman {sweep['spearman']:.2f}")
        if sweep.get("pixel_accuracy") is not None:
            twin = ax.twinx()
            twin.plot(sweep["levels"], sweep["pixel_accuracy"], "s--", color="tab:orange")
            twin.set_ylabel("pixel accuracy", color="tab:orange")
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return Path(path)

"""Training-curve figure."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from reefmap.io.atomic import atomic_path

__all__ = ["plot_training_curve"]


def plot_training_curve(history: list[dict], path: str | os.PathLike) -> Path:
    """Loss and validation accuracy / mIoU per epoch.

    Raises:
        OSError: if the file cannot be written.
    """
    epochs = [h["epoch"] for h in history]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    ax1.plot(epochs, [h["train_loss"] for h in history], "o-")
    ax1.set_xlabel("epoch")
    ax1.set_ylabel("training loss (focal)")
    ax2.plot(epochs, [h["val_pixel_accuracy"] for h in history], "o-", label="pixel accuracy")
    ax2.plot(epochs, [h["val_mean_iou"] for h in history], "s-", label="mean IoU")
    ax2.set_xlabel("epoch")
    ax2.set_ylim(0, 1)
    ax2.legend()
    ax2.set_title("validation")
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return Path(path)

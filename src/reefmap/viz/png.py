"""Writing a figure: one atomic PNG, and the figure closed (pyplot keeps every open figure alive)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib.pyplot as plt

from reefmap.io.atomic import atomic_path

__all__ = ["save_png"]


def save_png(fig: plt.Figure, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Lay the figure out, write it to `path` atomically and close it.

    Raises:
        OSError: if the file cannot be written.
    """
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return Path(path)

"""How much of the true class edges' shape the predicted edges reproduce: the edge row gain.

The map's height along a line follows the terrain only as far as the classifier's class edges follow it: over
a crest the true edges bulge up the frame, and a classifier that draws straight bands where the truth bulges
maps a swell as a flat floor (the transect relief gain of `reefmap.eval`). Pixel accuracy hides this, since a
band drawn straight loses only the few rows of the bulge. Here each image column's edge row is compared
with the truth's:

- the edge row of edge k (between class k - 1 and class k) in a column is H - (number of pixels of a class
  below k): for a column whose classes grow up the frame that is the first row of the near side, and a
  speckle pixel moves it by one row, not to the speckle's row;
- `within_frame_gain`: the least-squares slope of the predicted edge rows on the true ones after each frame's
  mean row is taken off both (the shape of the edge across the frame: 1 = the bulges in full, 0 = a straight
  band);
- `across_frame_gain`: the slope of the frames' mean predicted rows on their mean true rows (whether the band
  as a whole moves up and down the frame as the terrain ahead rises and falls);
- `offset_px`: mean predicted minus true row (negative: the edge is drawn higher in the frame, i.e. nearer
  than it is on a floor seen from above).

A column counts where both the prediction and the truth have pixels on both sides of the edge.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["column_edge_rows", "edge_row_gains"]


def column_edge_rows(labels: NDArray, edge_class: int) -> NDArray[np.float64]:
    """(N, W) float64 row of class edge `edge_class` in each column of (N, H, W) class images: H minus the
    number of the column's pixels of a class below `edge_class`; NaN where the column lies wholly on one side.

    Raises:
        ValueError: labels not (N, H, W), or an edge class that is not in 1 .. max class.
    """
    lab = np.asarray(labels)
    if lab.ndim != 3:
        raise ValueError(f"column_edge_rows: labels must be (N, H, W), got shape {lab.shape}")
    if edge_class < 1:
        raise ValueError(f"column_edge_rows: edge_class must be >= 1, got {edge_class}")
    height = lab.shape[1]
    below = (lab < edge_class).sum(axis=1)
    rows = (height - below).astype(np.float64)
    rows[(below == 0) | (below == height)] = np.nan
    return rows


def _slope(x: NDArray, y: NDArray) -> float | None:
    """Least-squares slope of y on x; None where x does not vary."""
    dx = x - x.mean()
    var = float((dx * dx).sum())
    if x.size < 2 or var <= 0:
        return None
    return float((dx * (y - y.mean())).sum() / var)


def edge_row_gains(predicted_rows: NDArray, true_rows: NDArray) -> dict[str, object]:
    """Edge row gains of one edge from (N, W) predicted and true `column_edge_rows` of the same frames.

    Returns:
        {"columns": columns with both rows, "frames": frames with two or more such columns,
        "within_frame_gain", "across_frame_gain", "offset_px", "true_within_frame_sd_px",
        "true_across_frame_sd_px"}; a gain is None where the truth's rows do not vary (fewer than two
        such frames for the across-frame one).

    Raises:
        ValueError: arrays of different shapes or not 2-D.
    """
    pred = np.asarray(predicted_rows, dtype=np.float64)
    true = np.asarray(true_rows, dtype=np.float64)
    if pred.shape != true.shape or pred.ndim != 2:
        raise ValueError(f"edge_row_gains: predicted rows {pred.shape}, true rows {true.shape}: differ or not 2-D")
    both = np.isfinite(pred) & np.isfinite(true)
    per_frame = both.sum(axis=1)
    frames = per_frame >= 2
    if not frames.any():
        return {
            "columns": int(both.sum()),
            "frames": 0,
            "within_frame_gain": None,
            "across_frame_gain": None,
            "offset_px": None,
            "true_within_frame_sd_px": None,
            "true_across_frame_sd_px": None,
        }
    keep = both & frames[:, None]
    count = np.maximum(per_frame, 1)
    mean_pred = np.where(keep, pred, 0.0).sum(axis=1) / count
    mean_true = np.where(keep, true, 0.0).sum(axis=1) / count
    x = (true - mean_true[:, None])[keep]
    y = (pred - mean_pred[:, None])[keep]
    return {
        "columns": int(keep.sum()),
        "frames": int(frames.sum()),
        "within_frame_gain": _slope(x, y),
        "across_frame_gain": _slope(mean_true[frames], mean_pred[frames]),
        "offset_px": float((pred - true)[keep].mean()),
        "true_within_frame_sd_px": float(x.std()),
        "true_across_frame_sd_px": float(mean_true[frames].std()),
    }

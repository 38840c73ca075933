"""Range estimation per pixel: the coarse range classes and their scores here, the network that predicts
them in `reefmap.ranging.network`, and range from the camera's own motion in `reefmap.ranging.motion`.

This package imports neither PyTorch nor ONNX Runtime; `reefmap.ranging.network` imports them where it runs
a model.
"""

from reefmap.ranging.bins import CLASS_NAMES, RangeBins, labels_from_range, range_moments
from reefmap.ranging.edges import edge_range_errors, edge_range_scores, top_edge_mask
from reefmap.ranging.metrics import calibration, confusion_matrix, segmentation_scores

__all__ = [
    "CLASS_NAMES",
    "RangeBins",
    "calibration",
    "confusion_matrix",
    "edge_range_errors",
    "edge_range_scores",
    "labels_from_range",
    "range_moments",
    "segmentation_scores",
    "top_edge_mask",
]

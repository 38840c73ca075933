"""The range network: its architecture (`config`, `model`), training (`train`, `losses`, the augmentation in
`degradation` and `pooled_augmentation`, `training_split`), probability calibration, inference with ONNX
Runtime or PyTorch (`infer`) and its evaluation (`evaluate`).

Importing this package needs no PyTorch: `model`, `train` and `losses` import it, inference loads it only
for the torch backend.
"""

from reefmap.ranging.network.calibration import LogitCalibration
from reefmap.ranging.network.config import ERFNetConfig
from reefmap.ranging.network.infer import SHIPPED_MODEL_DIR, RangeEstimator

__all__ = ["SHIPPED_MODEL_DIR", "ERFNetConfig", "LogitCalibration", "RangeEstimator"]

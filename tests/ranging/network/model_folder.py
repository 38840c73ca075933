"""A model folder as `reefmap export-model` lays it out, for tests with small untrained or tiny networks."""

import json
from dataclasses import asdict
from pathlib import Path

import torch

from reefmap.ranging.network.calibration import LogitCalibration
from reefmap.ranging.network.infer import export_onnx
from reefmap.ranging.network.model import RangeNet


def write_model_folder(
    net: RangeNet, folder: Path, width_px: int, height_px: int, calibration: LogitCalibration | None = None
) -> Path:
    """range_net.pt, range_net.onnx and a minimal model_card.json of `net` in `folder` (created)."""
    folder.mkdir(parents=True, exist_ok=True)
    state = {"model": net.state_dict(), "config": asdict(net.config)}
    if calibration is not None:
        state["calibration"] = calibration.to_dict()
    torch.save(state, folder / "range_net.pt")
    export_onnx(net, folder / "range_net.onnx", width_px=width_px, height_px=height_px, calibration=calibration)
    (folder / "model_card.json").write_text(json.dumps({"input_size": [width_px, height_px]}))
    return folder

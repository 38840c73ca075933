"""Ranging benchmarks: `inference_hz` (the shipped model at 512x384 through the default backend, ONNX Runtime,
2 threads, idle threads not spinning), `inference_spinning_hz` (the same with spinning threads, the lowest
latency back to back), `inference_torch_hz`, and the peer `erfnet_full_ratio`: our inference time over that of the
full-size ERFNet (Romera et al.: widths 16/64/128, 2.06 M parameters at 20 classes) exported the same way and
run by the same runtime on the same input."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from reefmap.bench.timing import median_seconds
from reefmap.ranging.network.infer import RangeEstimator, export_onnx
from reefmap.ranging.network.model import ERFNetConfig, RangeNet

__all__ = ["run_ranging_bench"]


def run_ranging_bench(repeats: int = 30) -> dict[str, float]:
    """Run the ranging benchmarks; returns the named figures."""
    image = np.random.default_rng(0).integers(0, 256, (384, 512, 3), dtype=np.uint8)
    ours = RangeEstimator()
    ours_s = median_seconds(lambda: ours.probabilities(image), repeats=repeats)
    spinning = RangeEstimator(allow_spinning=True)
    spinning_s = median_seconds(lambda: spinning.probabilities(image), repeats=repeats)
    torch_backend = RangeEstimator(backend="torch")
    torch_s = median_seconds(lambda: torch_backend.probabilities(image), repeats=max(5, repeats // 3))
    import onnxruntime as ort

    from reefmap.ranging.network.inputs import normalise

    full = RangeNet(ERFNetConfig(widths=(16, 64, 128), blocks_per_stage=(0, 5, 8), decoder_blocks=2, num_classes=20))
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(full, Path(tmp) / "erfnet.onnx")
        options = ort.SessionOptions()
        options.intra_op_num_threads = 2
        options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")  # as ours
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        batch = normalise(image[None])
        full_s = median_seconds(lambda: session.run(None, {"image": batch}), repeats=max(5, repeats // 3))
    return {
        "inference_hz": 1.0 / ours_s,
        "inference_spinning_hz": 1.0 / spinning_s,
        "inference_torch_hz": 1.0 / torch_s,
        "erfnet_full_hz": 1.0 / full_s,
        "erfnet_full_ratio": ours_s / full_s,
    }

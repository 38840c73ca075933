"""`RangeEstimator`: class probabilities, range mean and variance per pixel, with ONNX Runtime (default) or
PyTorch.

Input: RGB uint8 images (H, W, 3) or batches (N, H, W, 3) of the model's size (the shipped model: 512x384);
they are normalised as in training: [0, 1], then (x - 0.5) / 0.25. Output probabilities are float32
(N, C, H, W), softmax over the classes of the calibrated logits (`reefmap.ranging.network.calibration`; the
exported ONNX graph includes the calibration, the torch backend applies the one stored in range_net.pt).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera
from reefmap.ranging.bins import RangeBins, range_moments
from reefmap.ranging.network.calibration import LogitCalibration
from reefmap.ranging.network.config import ERFNetConfig
from reefmap.ranging.network.familiarity import Familiarity, flattening, lens_distance
from reefmap.ranging.network.inputs import normalise

if TYPE_CHECKING:
    import torch

    from reefmap.ranging.network.model import RangeNet

__all__ = [
    "SHIPPED_MODEL_DIR",
    "RangeEstimator",
    "channel_softmax",
    "export_onnx",
    "load_checkpoint",
    "load_torch_model",
    "network_config_from_dict",
    "network_from_checkpoint",
    "read_checkpoint",
]

logger = logging.getLogger(__name__)

SHIPPED_MODEL_DIR = Path(__file__).parents[1] / "models"
_ONNX_NAME = "range_net.onnx"
_TORCH_NAME = "range_net.pt"
_OUTPUTS = ["probabilities", "feature_distance"]
# The familiarity's scalars, in the ONNX file's metadata under this key (the lens term needs the camera).
_LENS_KEYS = ("onset", "rate", "training_focal_px", "lens_rate")
_LENS_METADATA = "reefmap.familiarity"


def load_torch_model(path: str | os.PathLike) -> RangeNet:
    """A `RangeNet` from a checkpoint written by training (`best.pt`) or shipped (`range_net.pt`).

    Raises:
        ValueError: missing or corrupt file, naming it.
    """
    return load_checkpoint(path)[0]


def load_checkpoint(path: str | os.PathLike) -> tuple[RangeNet, LogitCalibration]:
    """The network and its probability calibration (identity where the file has none, as training's).

    Raises:
        ValueError: missing or corrupt file, naming it.
    """
    return network_from_checkpoint(read_checkpoint(path), str(path))


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint's saved dictionary (`config`, `model`, optional `calibration` and more), read without
    executing anything from the file (`weights_only`).

    Raises:
        ValueError: a missing or unreadable file, or one without a network config, naming it.
    """
    import torch

    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: model file not found")
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file; all mean the same to the user
        raise ValueError(f"{p}: corrupt or incompatible model file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict) or "config" not in state or "model" not in state:
        raise ValueError(f"{p}: corrupt or incompatible model file (no network config and weights in it)")
    return state


def network_from_checkpoint(state: dict, source: str) -> tuple[RangeNet, LogitCalibration]:
    """The network (in eval mode) and its calibration from a checkpoint's dictionary (`read_checkpoint`);
    `source` names the file in errors.

    Raises:
        ValueError: an architecture, weights or calibration the network cannot take, naming `source`.
    """
    from reefmap.ranging.network.model import RangeNet

    architecture = network_config_from_dict(state["config"], source)  # its errors name the file and the option
    try:
        model = RangeNet(architecture)
        model.load_state_dict(state["model"])
        calibration = LogitCalibration.from_dict(state.get("calibration"))
    except Exception as exc:
        raise ValueError(f"{source}: corrupt or incompatible model file ({type(exc).__name__}: {exc})") from exc
    model.eval()
    return model, calibration


# Architecture options of earlier checkpoints that the network no longer has; off, they change nothing.
_RETIRED_OPTIONS = {
    "contrast_input": False,
    "frame_context": False,
    "tilt_input": False,
    "intrinsics_px": [0.0, 0.0, 0.0, 0.0],
    "skip_connections": False,
    "shift_average": False,
}


def network_config_from_dict(values: dict, source: str) -> ERFNetConfig:
    """The `ERFNetConfig` of a checkpoint's or model card's architecture dict.

    Options the network no longer has are accepted where they are off (docs/experiments.md says what they were).

    Raises:
        ValueError: naming `source`, for something not a mapping, an option that is on but no longer exists, an
            unknown option or an invalid value.
    """
    if not isinstance(values, dict):
        raise ValueError(f"{source}: the architecture is not a mapping ({type(values).__name__})")
    kept = {}
    for key, value in values.items():
        if key in _RETIRED_OPTIONS:
            if (list(value) if isinstance(value, list | tuple) else value) != _RETIRED_OPTIONS[key]:
                raise ValueError(f"{source}: architecture option {key}={value!r} is no longer supported")
            continue
        kept[key] = tuple(value) if isinstance(value, list) else value
    try:
        return ERFNetConfig(**kept)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: unknown or invalid architecture ({exc})") from exc


def channel_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over the classes (axis 1) of (N, C, H, W) logits, written as max, exp, sum and divide.

    The same values as `torch.softmax(logits, dim=1)` (to float32 rounding), but it exports to elementwise and
    reduction ONNX nodes instead of one Softmax node: ONNX Runtime 1.32's Softmax kernel treats every pixel as
    a separate 4-element row, and on a 512x384 frame it took 65 of the shipped model's 98 ms a frame on one
    thread (the decomposed form 9 ms).

    Returns:
        (N, C, H, W) probabilities, the dtype of `logits`; each pixel's sum to 1.

    Raises:
        IndexError: if `logits` has fewer than two axes.
    """
    shifted = logits - logits.amax(dim=1, keepdim=True)  # exp never overflows; the largest term is 1
    exp = shifted.exp()
    return exp / exp.sum(dim=1, keepdim=True)


def _probability_head(net: RangeNet, calibration: LogitCalibration):
    """torch module: image batch -> calibrated softmax probabilities (what the ONNX file computes), and with a
    familiarity also each image's feature distance (N,)."""
    import torch

    scale = float(calibration.inverse_temperature)
    bias = torch.tensor(calibration.class_bias or [0.0] * net.config.num_classes, dtype=torch.float32)
    familiarity = calibration.familiarity
    if familiarity is not None and familiarity.num_features != net.config.widths[-1]:
        raise ValueError(
            f"calibration: the familiarity measures {familiarity.num_features} features, "
            f"the network has {net.config.widths[-1]}"
        )

    class _Probabilities(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net
            self.register_buffer("bias", bias.view(1, -1, 1, 1))
            if familiarity is not None:
                self.register_buffer("feature_mean", torch.tensor(familiarity.feature_mean, dtype=torch.float32))
                self.register_buffer("whitening", torch.tensor(familiarity.whitening.T, dtype=torch.float32))

        def forward(self, x: torch.Tensor):
            if familiarity is None:
                return channel_softmax(self.net(x) * scale + self.bias)
            logits, features = self.net.forward_with_features(x)
            distance = ((features - self.feature_mean) @ self.whitening).square().sum(dim=1).sqrt()
            flat = 1.0 / (1.0 + familiarity.rate * torch.relu(distance - familiarity.onset))
            return channel_softmax((logits * scale + self.bias) * flat.view(-1, 1, 1, 1)), distance

    return _Probabilities().eval()


def export_onnx(
    model: RangeNet,
    path: str | os.PathLike,
    width_px: int = 512,
    height_px: int = 384,
    calibration: LogitCalibration | None = None,
) -> Path:
    """Export to ONNX (opset 17) with a dynamic batch axis; the output `probabilities` is softmax probabilities
    of the calibrated logits (`calibration`, default identity), and with a familiarity a second output
    `feature_distance` (N,) holds each image's distance. The graph's input is `image` (N, 3, H, W).

    Raises:
        ValueError: if the size is not a multiple of the network's stride, or a familiarity of another width.
    """
    import torch

    if width_px % model.stride or height_px % model.stride:
        raise ValueError(f"export_onnx: size {width_px}x{height_px} must be a multiple of {model.stride}")

    wrapper = _probability_head(model.eval(), calibration or LogitCalibration())
    inputs = (torch.zeros(1, 3, height_px, width_px),)
    names = ["image"]
    outputs = ["probabilities"] if (calibration is None or calibration.familiarity is None) else _OUTPUTS
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(
        wrapper,
        inputs,
        str(out),
        input_names=names,
        output_names=outputs,
        dynamic_axes={name: {0: "batch"} for name in names + outputs},
        opset_version=17,
        dynamo=False,
    )
    if calibration is not None and calibration.familiarity is not None:
        _store_lens_terms(out, calibration.familiarity)
    return out


def _store_lens_terms(path: Path, familiarity) -> None:
    """The familiarity's scalars in the ONNX file's metadata: the graph applies the feature term, and
    `RangeEstimator` reads these for the lens term, which needs the camera."""
    import onnx

    graph = onnx.load(str(path))
    entry = graph.metadata_props.add()
    entry.key = _LENS_METADATA
    entry.value = json.dumps(_lens_of(familiarity))
    onnx.save(graph, str(path))


def _lens_of(familiarity: Familiarity) -> dict[str, float]:
    """The familiarity's scalars the lens term needs: what the ONNX metadata records."""
    return {key: float(getattr(familiarity, key)) for key in _LENS_KEYS}


def _lens_terms(metadata: dict[str, str], path: Path) -> dict[str, float] | None:
    """The familiarity's scalars from an ONNX file's metadata (None where it has none).

    Raises:
        ValueError: naming the file, where the entry is not JSON, lacks a scalar or holds one that is not a
            number >= 0.
    """
    if _LENS_METADATA not in metadata:
        return None
    try:
        record = json.loads(metadata[_LENS_METADATA])
        terms = {key: float(record[key]) for key in _LENS_KEYS}
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: bad familiarity metadata ({type(exc).__name__}: {exc})") from exc
    if not all(np.isfinite(v) and v >= 0 for v in terms.values()) or terms["training_focal_px"] <= 0:
        raise ValueError(f"{path}: bad familiarity metadata {terms}")
    return terms


class RangeEstimator:
    """Coarse range estimation of RGB images.

    Args:
        model_dir: folder with `range_net.onnx` / `range_net.pt` and `model_card.json`; default: the shipped model.
        backend: "onnxruntime" (default) or "torch".
        bins: range classes (must match the model's class count).
        threads: CPU threads for the backend.
        allow_spinning: let ONNX Runtime's idle threads spin between calls (lower latency for back-to-back
            inference; off by default because in the pipeline the spinning threads slow the sensor model and
            map update that run between frames: 33 instead of 17 ms per frame, measured).

    Raises:
        ValueError: unknown backend, missing or corrupt model files.
    """

    def __init__(
        self,
        model_dir: str | os.PathLike | None = None,
        backend: str = "onnxruntime",
        bins: RangeBins | None = None,
        threads: int = 2,
        allow_spinning: bool = False,
    ) -> None:
        self.model_dir = Path(model_dir) if model_dir is not None else SHIPPED_MODEL_DIR
        self.backend = backend
        self.bins = bins or RangeBins()
        card_path = self.model_dir / "model_card.json"
        self.card = json.loads(card_path.read_text()) if card_path.exists() else {}
        self.width_px, self.height_px = self.card.get("input_size", [512, 384])
        if backend == "onnxruntime":
            import onnxruntime as ort

            path = self.model_dir / _ONNX_NAME
            if not path.exists():
                raise ValueError(f"{path}: model file not found")
            options = ort.SessionOptions()
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
            options.add_session_config_entry("session.intra_op.allow_spinning", "1" if allow_spinning else "0")
            try:
                self._session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            except Exception as exc:  # onnxruntime raises its own exception types for unreadable models
                raise ValueError(f"{path}: corrupt ONNX model ({type(exc).__name__}: {exc})") from exc
            self.num_classes = int(self._session.get_outputs()[0].shape[1])
            self.has_familiarity = [o.name for o in self._session.get_outputs()] == _OUTPUTS
            metadata = self._session.get_modelmeta().custom_metadata_map
            self._lens = _lens_terms(metadata, path) if self.has_familiarity else None
            self.model_file = path
        elif backend == "torch":
            import torch

            torch.set_num_threads(threads)
            net, calibration = load_checkpoint(self.model_dir / _TORCH_NAME)
            self._model = _probability_head(net, calibration)
            self.num_classes = net.config.num_classes
            self.has_familiarity = calibration.familiarity is not None
            familiarity = calibration.familiarity
            self._lens = None if familiarity is None else _lens_of(familiarity)
            self.model_file = self.model_dir / _TORCH_NAME
        else:
            raise ValueError(f"backend {backend!r} unknown; use 'onnxruntime' or 'torch'")
        if self.num_classes != self.bins.num_classes:
            raise ValueError(f"model has {self.num_classes} classes but the bins define {self.bins.num_classes}")
        self.model_sha256 = hashlib.sha256(self.model_file.read_bytes()).hexdigest()
        """SHA-256 of the model file the backend runs (range_net.onnx or range_net.pt)."""

    @property
    def model_name(self) -> str:
        """The model card's name (the folder's name where there is no card)."""
        return str(self.card.get("name", self.model_dir.name))

    def _check(self, images: NDArray) -> NDArray[np.uint8]:
        a = np.asarray(images)
        if a.ndim == 3:
            a = a[None]
        if a.ndim != 4 or a.shape[-1] != 3:
            raise ValueError(f"images: expected (H, W, 3) or (N, H, W, 3) RGB, got shape {np.asarray(images).shape}")
        if a.dtype != np.uint8:
            raise ValueError(f"images: expected uint8 RGB, got {a.dtype}")
        if a.shape[1:3] != (self.height_px, self.width_px):
            raise ValueError(
                f"images: the model takes {self.width_px}x{self.height_px} pixels, got {a.shape[2]}x{a.shape[1]}"
            )
        return a

    def probabilities(self, images: NDArray, camera: PinholeCamera | None = None) -> NDArray[np.float32]:
        """(N, C, H, W) float32 class probabilities of uint8 RGB images (H, W, 3) or (N, H, W, 3); with the
        `camera` (at the model's input size) the familiarity's lens term flattens them too.

        Raises:
            ValueError: wrong shape, size, dtype or channel count, or a camera of another size.
        """
        return self.probabilities_and_distance(images, camera)[0]

    def probabilities_and_distance(
        self, images: NDArray, camera: PinholeCamera | None = None
    ) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
        """The class probabilities as `probabilities`, and (N,) each image's feature distance from the training
        frames (`reefmap.ranging.network.familiarity`; None for a model without a familiarity).

        Raises:
            ValueError: as `probabilities`.
        """
        batch = normalise(self._check(images))
        if self.backend == "onnxruntime":
            outputs = self._session.run(None, {"image": batch})
        else:
            import torch

            with torch.no_grad():
                result = self._model(torch.from_numpy(batch))
            outputs = [t.numpy() for t in result] if isinstance(result, tuple) else [result.numpy()]
        if not self.has_familiarity:
            return outputs[0], None
        probabilities, distance = outputs
        if camera is not None and self._lens is not None and self._lens["lens_rate"] > 0:
            probabilities = self._through_lens(probabilities, distance, camera)
        return probabilities, distance

    def _through_lens(self, probabilities: NDArray, distance: NDArray, camera: PinholeCamera) -> NDArray:
        """The graph's probabilities, softmax(g(d) z), raised to g(d, f) / g(d) and normalised: softmax(g(d, f) z)."""
        if (camera.width_px, camera.height_px) != (self.width_px, self.height_px):
            raise ValueError(
                f"camera: {camera.width_px}x{camera.height_px} pixels, the model takes {self.width_px}x{self.height_px}"
            )
        t = self._lens
        lens = lens_distance(camera.fx_px, t["training_focal_px"])
        g_image = flattening(distance, t["onset"], t["rate"])
        power = (flattening(distance, t["onset"], t["rate"], lens, t["lens_rate"]) / g_image).astype(np.float32)
        if np.all(power >= 1.0 - 1e-6):  # the training lens: nothing to flatten
            return probabilities
        raised = np.power(probabilities, power.reshape(-1, 1, 1, 1))
        return raised / raised.sum(axis=1, keepdims=True)

    def estimate(self, images: NDArray) -> tuple[NDArray[np.float32], NDArray, NDArray]:
        """(probabilities (N, C, H, W), range mean (N, H, W) m, range variance (N, H, W) m^2) of images as
        `probabilities` takes them.

        Raises:
            ValueError: as `probabilities`.
        """
        probs = self.probabilities(images)
        mu, var = range_moments(np.moveaxis(probs, 1, 0), self.bins)
        return probs, mu, var

    def describe(self) -> dict:
        """Backend, model folder and the model card."""
        return {
            "backend": self.backend,
            "model_dir": str(self.model_dir),
            "model_sha256": self.model_sha256,
            "bins": asdict(self.bins),
            **self.card,
        }

"""Post-hoc calibration of the class probabilities: an inverse temperature and a per-class bias on the logits.

Training with median-frequency class weights and degradation-aware label smoothing leaves the network's
probabilities under-confident and tilted toward the rare classes (the weighted loss's optimum is
p_w(c|x) proportional to w_c p(c|x)). The range variance the mapper trusts comes straight from these
probabilities, so they should be calibrated. Following Guo et al., "On Calibration of Modern Neural Networks"
(ICML 2017; temperature and vector scaling) and Menon et al., "Long-tail learning via logit adjustment"
(ICLR 2021), we fit softmax(s * z + b), s > 0 and b with b[0] = 0 (softmax ignores a common shift),
by minimising the NLL of the true class on held-out (validation) pixels. It cannot change the network's
features, only how their logits are read; the argmax may change where the bias does.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize
from scipy.special import log_softmax

from reefmap.ranging.network.familiarity import Familiarity
from reefmap.ranging.network.training_split import SplitArrays

if TYPE_CHECKING:
    from reefmap.ranging.network.model import RangeNet

__all__ = ["LogitCalibration", "fit_calibration", "fit_logit_calibration", "mean_nll"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LogitCalibration:
    """calibrated logits = g(d) (inverse_temperature * logits + class_bias), g the familiarity's flattening of
    the image's feature distance d (1 without one); `apply` applies the part that needs no features."""

    inverse_temperature: float = 1.0
    """s > 0; above 1 sharpens the distribution, below 1 flattens it."""
    class_bias: tuple[float, ...] | None = None
    """(C,) added to the logits; None: no bias."""
    familiarity: Familiarity | None = None
    """The flattening of images far from the training frames (`reefmap.ranging.network.familiarity`), applied to
    the calibrated logits by the exported graphs; None: every image keeps its probabilities."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.inverse_temperature) and self.inverse_temperature > 0):
            raise ValueError(f"calibration: inverse_temperature must be finite and > 0, got {self.inverse_temperature}")
        if self.class_bias is not None and not np.all(np.isfinite(self.class_bias)):
            raise ValueError(f"calibration: class_bias must be finite, got {self.class_bias}")

    def apply(self, logits: ArrayLike, axis: int = 1) -> NDArray[np.float64]:
        """Calibrated logits; the class axis is `axis`.

        Raises:
            ValueError: the class count differs from the bias's.
        """
        z = np.asarray(logits, dtype=np.float64) * self.inverse_temperature
        if self.class_bias is None:
            return z
        if z.shape[axis] != len(self.class_bias):
            raise ValueError(f"calibration: {z.shape[axis]} classes in the logits, {len(self.class_bias)} in the bias")
        shape = [1] * z.ndim
        shape[axis] = len(self.class_bias)
        return z + np.asarray(self.class_bias).reshape(shape)

    def to_dict(self) -> dict:
        data = {
            "inverse_temperature": float(self.inverse_temperature),
            "class_bias": None if self.class_bias is None else [float(b) for b in self.class_bias],
        }
        if self.familiarity is not None:
            data["familiarity"] = self.familiarity.to_dict()
        return data

    @classmethod
    def from_dict(cls, data: dict | None) -> LogitCalibration:
        """From `to_dict`'s output; None or {} is the identity.

        Raises:
            ValueError: unknown keys or invalid values.
        """
        if not data:
            return cls()
        unknown = set(data) - {"inverse_temperature", "class_bias", "familiarity"}
        if unknown:
            raise ValueError(f"calibration: unknown keys {sorted(unknown)}")
        bias = data.get("class_bias")
        familiarity = data.get("familiarity")
        return cls(
            float(data.get("inverse_temperature", 1.0)),
            None if bias is None else tuple(float(b) for b in bias),
            None if familiarity is None else Familiarity.from_dict(familiarity),
        )


def mean_nll(logits: ArrayLike, labels: ArrayLike) -> float:
    """Mean negative log-likelihood of the true classes under softmax(logits); logits (N, C), labels (N,)."""
    z = np.asarray(logits, dtype=np.float64)
    y = np.asarray(labels)
    return float(-np.mean(log_softmax(z, axis=1)[np.arange(len(y)), y]))


def _nll_and_gradient(params: NDArray, logits: NDArray, onehot: NDArray) -> tuple[float, NDArray]:
    s, bias = params[0], np.concatenate([[0.0], params[1:]])
    lp = log_softmax(s * logits + bias, axis=1)
    n = len(logits)
    nll = -float(np.sum(lp * onehot)) / n
    residual = (np.exp(lp) - onehot) / n  # dNLL / d(calibrated logits)
    grad_s = float(np.sum(residual * logits))
    grad_bias = residual.sum(axis=0)[1:]
    return nll, np.concatenate([[grad_s], grad_bias])


def fit_logit_calibration(logits: ArrayLike, labels: ArrayLike, *, with_bias: bool = True) -> LogitCalibration:
    """The inverse temperature (and class bias) minimising the mean NLL of `labels`.

    Args:
        logits: (N, C) logits or log-probabilities (the same thing up to a per-row shift) of held-out pixels.
        labels: (N,) true classes in [0, C).
        with_bias: fit the class bias too (else temperature scaling only).

    Raises:
        ValueError: shapes, non-finite logits, labels out of range, or a failed optimisation.
    """
    z = np.asarray(logits, dtype=np.float64)
    y = np.asarray(labels)
    if z.ndim != 2 or y.shape != (len(z),) or len(z) == 0:
        raise ValueError(f"fit_logit_calibration: expected (N, C) logits and (N,) labels, got {z.shape} and {y.shape}")
    if not np.all(np.isfinite(z)):
        raise ValueError("fit_logit_calibration: logits must be finite (pass log-probabilities clipped above 0)")
    c = z.shape[1]
    if y.min() < 0 or y.max() >= c:
        raise ValueError(f"fit_logit_calibration: labels must lie in [0, {c}), got [{y.min()}, {y.max()}]")
    onehot = np.eye(c)[y]
    start = np.concatenate([[1.0], np.zeros(c - 1 if with_bias else 0)])
    bounds = [(1e-3, 1e3)] + [(None, None)] * (len(start) - 1)
    if with_bias:
        result = minimize(_nll_and_gradient, start, args=(z, onehot), jac=True, method="L-BFGS-B", bounds=bounds)
    else:

        def temperature_only(p: NDArray) -> tuple[float, NDArray]:
            nll, grad = _nll_and_gradient(np.concatenate([p, np.zeros(c - 1)]), z, onehot)
            return nll, grad[:1]

        result = minimize(temperature_only, start, jac=True, method="L-BFGS-B", bounds=bounds)
    if not np.all(np.isfinite(result.x)):
        raise ValueError(f"fit_logit_calibration: optimisation failed ({result.message})")
    bias = tuple(np.concatenate([[0.0], result.x[1:]])) if with_bias else None
    return LogitCalibration(float(result.x[0]), bias)


def fit_calibration(model: RangeNet, frames: SplitArrays, fitted_on: str) -> tuple[LogitCalibration, dict]:
    """Fit the probability calibration of a torch `model` on held-out `frames` (every 4th pixel's logits).

    Args:
        model: the network (`reefmap.ranging.network.model.RangeNet`; needs PyTorch).
        frames: full frames with their labels, e.g. the validation split of the training sets.
        fitted_on: what the frames are, for the record.

    Returns:
        The calibration and its record for the model card (frames, terrains, pixels, NLL before and after).

    Raises:
        ValueError: no frames, or mismatched images and labels.
    """
    from reefmap.ranging.network.train import pixel_logits

    if len(frames.images) == 0:
        raise ValueError(f"fit_calibration: no frames in the {fitted_on}")
    logits, labels = pixel_logits(model, frames.images, frames.labels, stride_px=4)
    calibration = fit_logit_calibration(logits, labels)
    record = {
        **calibration.to_dict(),
        "fitted_on": fitted_on,
        "frames": len(frames.images),
        "terrains": len(set(frames.terrain_seeds)),
        "pixels": len(labels),
        "nll_before": mean_nll(LogitCalibration().apply(logits), labels),
        "nll_after": mean_nll(calibration.apply(logits), labels),
    }
    logger.info("calibration %s: NLL %.3f -> %.3f", calibration, record["nll_before"], record["nll_after"])
    return calibration, record

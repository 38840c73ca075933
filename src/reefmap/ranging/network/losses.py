"""The training loss of the range network: class-weighted, with per-sample target smoothing (the
degradation-aware targets of `reefmap.ranging.network.degradation`).

`focal_loss` is the class-weighted focal loss (Lin et al., "Focal Loss for Dense Object Detection", ICCV 2017).
"""

from __future__ import annotations

import torch
from torch.nn import functional

__all__ = ["focal_loss"]


def focal_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    weights: torch.Tensor,
    gamma: float,
    smoothing: torch.Tensor | None = None,
) -> torch.Tensor:
    """Class-weighted focal loss, mean over pixels weighted by w_label.

    Per pixel: -sum_c q_c (1 - p_c)^gamma log p_c with targets q = (1 - eps) onehot(label) + eps / C, eps the
    sample's `smoothing` ((N,) in [0, 1), default 0: the plain focal loss -(1 - p_t)^gamma log p_t).

    Args:
        logits: (N, C, H, W) class logits.
        labels: (N, H, W) int64 class indices in [0, C); any other value (IGNORE_LABEL: unmeasured) weighs 0.
        weights: (C,) class weights.
        gamma: focal exponent (0: cross-entropy).
        smoothing: (N,) per-sample eps in [0, 1), or None.

    Raises:
        ValueError: smoothing of the wrong length.
    """
    log_p = functional.log_softmax(logits, dim=1)
    focal = -((1 - log_p.exp()) ** gamma) * log_p  # (N, C, H, W)
    valid = (labels >= 0) & (labels < logits.shape[1])
    labels = torch.where(valid, labels, torch.zeros_like(labels))
    per_pixel = focal.gather(1, labels.unsqueeze(1)).squeeze(1)
    if smoothing is not None:
        if smoothing.shape != (logits.shape[0],):
            raise ValueError(
                f"focal_loss: smoothing must have shape ({logits.shape[0]},), got {tuple(smoothing.shape)}"
            )
        eps = smoothing.view(-1, 1, 1).to(logits.dtype)
        per_pixel = (1 - eps) * per_pixel + eps * focal.mean(dim=1)
    w = weights[labels] * valid
    return (w * per_pixel).sum() / w.sum().clamp_min(1e-12)

"""The training losses of the range network, both class-weighted and with per-sample target smoothing (the
degradation-aware targets of `reefmap.ranging.degradation`).

- `focal_loss`: the class-weighted focal loss (Lin et al., "Focal Loss for Dense Object Detection", ICCV 2017).
- `ordinal_loss`: the classes near < mid < far < free are ordered ranges, and a categorical loss charges
  reading a mid pixel as free no more than reading it as far. The class probabilities P (softmax of the
  logits, so nothing about the network, its export or its calibration changes) give, for each inner class
  edge k = 1 .. C-1, the probability that the range lies beyond it, P(c >= k) = sum_{c >= k} P_c. Each edge is
  a binary question with its own target 1[label >= k], and the loss is the mean of the edges' (focal) binary
  cross-entropies: a prediction two classes off fails two edges. This is the threshold decomposition of
  ordinal regression as DORN uses it for monocular depth (Fu et al., "Deep Ordinal Regression Network for
  Monocular Depth Estimation", CVPR 2018), here on the cumulative sums of a softmax so that the probabilities
  stay a distribution; without the focal term each edge's score is a proper one (its minimum lies at the true
  cumulative probability). The mapper reads the class edges (pipeline sensor model), which are exactly these
  binary decisions.
- `edge_pixel_weights`: a per-pixel weight map that weighs the pixels within a few rows or columns of a true
  class change more (`TrainConfig.edge_loss_gain`). Both losses are means over pixels, which region interiors
  dominate, while the map reads only where the bands end: a network that draws straight bands where the true
  ones bulge over a crest loses only the pixels of the bulge. The idea is the border weights of U-Net
  (Ronneberger et al., MICCAI 2015), here as a band of fixed width instead of their Gaussian of the distance.
"""

from __future__ import annotations

import torch
from torch.nn import functional

__all__ = ["cumulative_log_probabilities", "edge_pixel_weights", "focal_loss", "ordinal_loss"]


def _sample_smoothing(smoothing: torch.Tensor, logits: torch.Tensor, caller: str) -> torch.Tensor:
    """The per-sample smoothing eps as (N, 1, 1) in the logits' dtype; a one-line error names the caller."""
    if smoothing.shape != (logits.shape[0],):
        raise ValueError(f"{caller}: smoothing must have shape ({logits.shape[0]},), got {tuple(smoothing.shape)}")
    return smoothing.view(-1, 1, 1).to(logits.dtype)


def _class_weighted_mean(
    per_pixel: torch.Tensor,
    labels: torch.Tensor,
    weights: torch.Tensor,
    pixel_weights: torch.Tensor | None,
    caller: str,
) -> torch.Tensor:
    """Mean of (N, H, W) per-pixel losses, each pixel weighted by its class's weight times its pixel weight."""
    w = weights[labels]
    if pixel_weights is not None:
        if pixel_weights.shape != labels.shape:
            raise ValueError(
                f"{caller}: pixel_weights {tuple(pixel_weights.shape)} must match labels {tuple(labels.shape)}"
            )
        w = w * pixel_weights.to(w.dtype)
    return (w * per_pixel).sum() / w.sum().clamp_min(1e-12)


_EDGE_BLOCK_PX = 4


def edge_pixel_weights(labels: torch.Tensor, radius_px: int, gain: float) -> torch.Tensor:
    """(N, H, W) weights 1 + gain within `radius_px` rows and columns (a square) of a class change, else 1.

    From a radius of 4 px on, the band is made on 4 x 4 pixel blocks, so that its rim lies up to 3 px further
    out (rounded out to the block grid); below that, exactly.

    Args:
        labels: (N, H, W) int class indices.
        radius_px: half-width of the band around each change, pixels of the labels' grid (>= 0).
        gain: extra weight of the band (>= 0).

    Raises:
        ValueError: labels not 3-D, a negative radius, or a negative or non-finite gain.
    """
    if labels.ndim != 3:
        raise ValueError(f"edge_pixel_weights: labels must be (N, H, W), got {tuple(labels.shape)}")
    if radius_px < 0 or not (gain >= 0 and gain < float("inf")):
        raise ValueError(f"edge_pixel_weights: need radius_px >= 0 and a finite gain >= 0, got {radius_px}, {gain}")
    change = torch.zeros(labels.shape, dtype=torch.bool, device=labels.device)
    vertical = labels[:, 1:] != labels[:, :-1]
    change[:, 1:] |= vertical
    change[:, :-1] |= vertical
    horizontal = labels[:, :, 1:] != labels[:, :, :-1]
    change[:, :, 1:] |= horizontal
    change[:, :, :-1] |= horizontal
    near = change.unsqueeze(1).float()
    height, width = labels.shape[1:]
    block = _EDGE_BLOCK_PX if radius_px >= _EDGE_BLOCK_PX else 1
    if block > 1:
        # dilated on a grid of blocks (a block is near where any of its pixels is): the band's rim is rounded
        # out to whole blocks, and the dilation costs a block's area less (82 -> 6 ms a 12-crop batch on one thread)
        near = functional.max_pool2d(near, block, stride=block, ceil_mode=True)
    reach = -(-radius_px // block)
    if reach > 0:
        # a square max-pool is a column pool then a row pool: 2 (2r + 1) comparisons a pixel, not (2r + 1)^2
        side = 2 * reach + 1
        near = functional.max_pool2d(near, (side, 1), stride=1, padding=(reach, 0))
        near = functional.max_pool2d(near, (1, side), stride=1, padding=(0, reach))
    if block > 1:
        near = near.repeat_interleave(block, dim=2).repeat_interleave(block, dim=3)[:, :, :height, :width]
    return 1.0 + gain * near[:, 0]


def focal_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    weights: torch.Tensor,
    gamma: float,
    smoothing: torch.Tensor | None = None,
    pixel_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Class-weighted focal loss, mean over pixels weighted by w_label (times `pixel_weights`, if given).

    Per pixel: -sum_c q_c (1 - p_c)^gamma log p_c with targets q = (1 - eps) onehot(label) + eps / C, eps the
    sample's `smoothing` ((N,) in [0, 1), default 0: the plain focal loss -(1 - p_t)^gamma log p_t).

    Args:
        logits: (N, C, H, W) class logits.
        labels: (N, H, W) int64 class indices in [0, C).
        weights: (C,) class weights.
        gamma: focal exponent (0: cross-entropy).
        smoothing: (N,) per-sample eps in [0, 1), or None.
        pixel_weights: (N, H, W) extra weight of each pixel (`edge_pixel_weights`), or None.

    Raises:
        ValueError: smoothing of the wrong length, pixel weights of another shape than the labels.
    """
    log_p = functional.log_softmax(logits, dim=1)
    focal = -((1 - log_p.exp()) ** gamma) * log_p  # (N, C, H, W)
    per_pixel = focal.gather(1, labels.unsqueeze(1)).squeeze(1)
    if smoothing is not None:
        eps = _sample_smoothing(smoothing, logits, "focal_loss")
        per_pixel = (1 - eps) * per_pixel + eps * focal.mean(dim=1)
    return _class_weighted_mean(per_pixel, labels, weights, pixel_weights, "focal_loss")


def cumulative_log_probabilities(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """log P(c < k) and log P(c >= k) for the inner edges k = 1 .. C-1 of softmax(logits).

    Args:
        logits: (N, C, H, W) class logits, C >= 2.

    Returns:
        (log_below, log_above), each (N, C-1, H, W); exp(log_below) + exp(log_above) = 1 at every edge.

    Raises:
        ValueError: fewer than two classes or not 4-D.
    """
    if logits.ndim != 4 or logits.shape[1] < 2:
        raise ValueError(f"cumulative_log_probabilities: expected (N, C>=2, H, W) logits, got {tuple(logits.shape)}")
    log_p = functional.log_softmax(logits, dim=1)
    # one logsumexp per edge: torch.logcumsumexp gives the same values but its CPU kernel made the loss cost
    # 0.5 s of a 12-crop training step (7x these slices), which tripled the step
    edges = range(1, logits.shape[1])
    log_below = torch.cat([torch.logsumexp(log_p[:, :k], dim=1, keepdim=True) for k in edges], dim=1)
    log_above = torch.cat([torch.logsumexp(log_p[:, k:], dim=1, keepdim=True) for k in edges], dim=1)
    return log_below, log_above


def ordinal_loss(
    logits: torch.Tensor,
    labels: torch.Tensor,
    weights: torch.Tensor,
    gamma: float,
    smoothing: torch.Tensor | None = None,
    pixel_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Class-weighted mean over the inner class edges of the focal binary cross-entropy of P(c >= k).

    Per pixel and edge k: -[q_k (1 - a_k)^gamma log a_k + (1 - q_k) a_k^gamma log(1 - a_k)] with a_k =
    P(c >= k) and the target q_k = (1 - eps) 1[label >= k] + eps (C - k) / C, the edge's share of the uniform
    distribution (eps the sample's `smoothing`, as in `focal_loss`: a degraded crop is trained toward
    uncertainty at every edge). The pixels are weighted by w_label, as in `focal_loss`.

    Args:
        logits: (N, C, H, W) class logits.
        labels: (N, H, W) int64 class indices in [0, C).
        weights: (C,) class weights.
        gamma: focal exponent (0: plain binary cross-entropy).
        smoothing: (N,) per-sample eps in [0, 1), or None.
        pixel_weights: (N, H, W) extra weight of each pixel, as in `focal_loss`, or None.

    Raises:
        ValueError: logits not (N, C>=2, H, W), or labels, weights, smoothing or pixel weights of mismatched
            shapes.
    """
    log_below, log_above = cumulative_log_probabilities(logits)  # checks the logits' shape
    num_classes = logits.shape[1]
    if labels.shape != (logits.shape[0], *logits.shape[2:]) or weights.shape != (num_classes,):
        raise ValueError(
            f"ordinal_loss: logits {tuple(logits.shape)}, labels {tuple(labels.shape)} and weights "
            f"{tuple(weights.shape)} do not match"
        )
    edges = torch.arange(1, num_classes, device=logits.device).view(1, -1, 1, 1)
    target = (labels.unsqueeze(1) >= edges).to(logits.dtype)  # (N, C-1, H, W)
    if smoothing is not None:
        eps = _sample_smoothing(smoothing, logits, "ordinal_loss").unsqueeze(1)
        target = (1 - eps) * target + eps * (num_classes - edges).to(logits.dtype) / num_classes
    above, below = log_above.exp(), log_below.exp()
    per_edge = -(target * below**gamma * log_above + (1 - target) * above**gamma * log_below)
    return _class_weighted_mean(per_edge.mean(dim=1), labels, weights, pixel_weights, "ordinal_loss")

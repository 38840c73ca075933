"""The running mean of a network's weights over the last epochs of a training run.

Stochastic weight averaging (Izmailov et al., "Averaging Weights Leads to Wider Optima and Better
Generalization", UAI 2018): the weights after each epoch at a small, constant learning rate lie around a
minimum rather than in it, and their mean generalises better than any one of them, at no cost at inference
(the averaged network is the same network). BatchNorm's running statistics are averaged like the weights,
as in weight "soups" of networks that share a trajectory (Wortsman et al., ICML 2022), instead of being
re-estimated with a pass over the training frames: the epochs averaged here differ little, so neither do
their statistics.
"""

from __future__ import annotations

import torch

__all__ = ["fold_into_average"]


def fold_into_average(
    average: dict[str, torch.Tensor] | None, state: dict[str, torch.Tensor], count: int
) -> dict[str, torch.Tensor]:
    """The mean of `count` states, given the mean of the first `count - 1` and the newest.

    Floating-point tensors are averaged (in float64, returned in their own dtype); others (BatchNorm's
    `num_batches_tracked`) are the newest state's.

    Args:
        average: the mean so far (None when `count` is 1); not modified.
        state: a `state_dict()`; copied, never aliased.
        count: how many states the result averages, >= 1.

    Raises:
        ValueError: count < 1, or `average` and `state` differ in keys or shapes.
    """
    if count < 1:
        raise ValueError(f"fold_into_average: count must be >= 1, got {count}")
    if average is None or count == 1:
        return {k: v.detach().clone() for k, v in state.items()}
    if average.keys() != state.keys():
        raise ValueError("fold_into_average: the average and the new state have different keys")
    out = {}
    for key, value in state.items():
        mean = average[key]
        if mean.shape != value.shape:
            raise ValueError(
                f"fold_into_average: {key} is {tuple(mean.shape)} in the average, {tuple(value.shape)} now"
            )
        if value.is_floating_point():
            updated = mean.double() + (value.detach().double() - mean.double()) / count
            out[key] = updated.to(value.dtype)
        else:
            out[key] = value.detach().clone()
    return out

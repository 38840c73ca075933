import math

import pytest
import torch

from reefmap.ranging.network.losses import focal_loss

ONES = torch.ones(4)


def _confident(label: int, margin: float = 6.0) -> torch.Tensor:
    logits = torch.full((1, 4, 1, 1), -margin, dtype=torch.float64)
    logits[0, label] = margin
    return logits


def test_uniform_probabilities_give_the_cross_entropy_times_the_focal_term():
    # P = 1/4 for every class: -(1 - 1/4)^gamma log(1/4)
    for gamma in (0.0, 2.0):
        loss = focal_loss(torch.zeros(1, 4, 1, 1), torch.tensor([[[1]]]), ONES, gamma)
        assert loss.item() == pytest.approx(-(0.75**gamma) * math.log(0.25))


def test_class_weights_weigh_the_pixels_and_smoothing_is_checked():
    logits = torch.cat([_confident(0), _confident(3)], dim=3)  # read near, read free
    labels = torch.tensor([[[0, 1]]])  # right, then wrong
    wrong = focal_loss(_confident(3), torch.tensor([[[1]]]), ONES, 2.0).item()
    right = focal_loss(_confident(0), torch.tensor([[[0]]]), ONES, 2.0).item()
    assert focal_loss(logits, labels, ONES, 2.0).item() == pytest.approx(0.5 * (wrong + right))
    weighted = focal_loss(logits, labels, torch.tensor([1.0, 3.0, 1.0, 1.0], dtype=torch.float64), 2.0)
    assert weighted.item() == pytest.approx(0.25 * right + 0.75 * wrong)
    assert focal_loss(logits, labels, ONES, 2.0, torch.zeros(1)).item() == pytest.approx(
        focal_loss(logits, labels, ONES, 2.0).item()
    )
    with pytest.raises(ValueError, match="smoothing"):
        focal_loss(logits, labels, ONES, 2.0, torch.zeros(2))


def test_ignored_pixels_weigh_nothing():
    from reefmap.ranging.measured import IGNORE_LABEL

    logits = torch.cat([_confident(0), _confident(3), _confident(2)], dim=3)
    labels = torch.tensor([[[0, 1, IGNORE_LABEL]]])
    kept = focal_loss(logits[..., :2], labels[..., :2], ONES, 2.0)
    assert focal_loss(logits, labels, ONES, 2.0).item() == pytest.approx(kept.item())

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from reefmap.ranging.losses import cumulative_log_probabilities, edge_pixel_weights, focal_loss, ordinal_loss
from reefmap.ranging.model import ERFNetConfig
from reefmap.ranging.train import TrainConfig
from tests.ranging.test_training_and_inference import _clean_loss_ratio, _tiny_frames, _train_tiny

ONES = torch.ones(4)


def _confident(label: int, num_classes: int = 4, margin: float = 6.0) -> torch.Tensor:
    logits = torch.full((1, num_classes, 1, 1), -margin, dtype=torch.float64)
    logits[0, label] = margin
    return logits


def _pixel(label: int) -> torch.Tensor:
    return torch.tensor([[[label]]])


def test_uniform_probabilities_give_the_edges_binary_cross_entropy():
    # P = 1/4 each: P(beyond edge k) = 3/4, 1/2, 1/4; a mid pixel is beyond edge 1 only
    loss = ordinal_loss(torch.zeros(1, 4, 1, 1), _pixel(1), ONES, 0.0)
    assert loss.item() == pytest.approx(-(math.log(0.75) + math.log(0.5) + math.log(0.75)) / 3)


def test_reading_two_classes_off_costs_more_than_one():
    # the categorical focal loss charges a true mid pixel read far or read free the same; the ordinal loss
    # charges free (two edges wrong) about twice far (one edge wrong)
    costs = [ordinal_loss(_confident(c), _pixel(1), ONES, 2.0).item() for c in range(4)]
    focal = [focal_loss(_confident(c), _pixel(1), ONES, 2.0).item() for c in range(4)]
    assert costs[1] < 1e-9 and costs[3] > 1.8 * costs[2] and costs[2] == pytest.approx(costs[0], rel=0.1)
    assert focal[2] == pytest.approx(focal[3])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=5, max_size=5))
def test_cumulative_probabilities_against_sums_of_the_softmax(values):
    logits = torch.tensor(values, dtype=torch.float64).view(1, 5, 1, 1)
    log_below, log_above = cumulative_log_probabilities(logits)
    p = torch.softmax(logits, dim=1)[0, :, 0, 0].numpy()
    for k in range(1, 5):
        assert math.exp(log_below[0, k - 1, 0, 0]) == pytest.approx(p[:k].sum(), abs=1e-12)
        assert math.exp(log_above[0, k - 1, 0, 0]) == pytest.approx(p[k:].sum(), abs=1e-12)
    assert torch.isfinite(log_below).all() and torch.isfinite(log_above).all()


def test_smoothed_targets_are_met_by_the_smoothed_distribution():
    # without the focal term the loss of a soft target is a proper score: its gradient vanishes where the
    # softmax equals the smoothed target distribution (1 - eps) onehot + eps / C
    eps = 0.4
    target = np.full(4, eps / 4)
    target[2] += 1 - eps
    logits = torch.tensor(np.log(target), dtype=torch.float64).view(1, 4, 1, 1).requires_grad_(True)
    ordinal_loss(logits, _pixel(2), ONES, 0.0, torch.tensor([eps], dtype=torch.float64)).backward()
    assert logits.grad.abs().max().item() < 1e-9
    # and the unsmoothed loss pushes the same distribution toward its class
    sharp = logits.detach().clone().requires_grad_(True)
    ordinal_loss(sharp, _pixel(2), ONES, 0.0).backward()
    assert sharp.grad[0, 2, 0, 0] < 0 and (sharp.grad[0, [0, 1, 3], 0, 0] > 0).all()
    plain = ordinal_loss(logits.detach(), _pixel(2), ONES, 2.0)
    assert ordinal_loss(logits.detach(), _pixel(2), ONES, 2.0, torch.zeros(1)).item() == pytest.approx(plain.item())


def test_class_weights_weigh_the_pixels():
    logits = torch.cat([_confident(0), _confident(3)], dim=3)  # (1, 4, 1, 2): read near, read free
    labels = torch.tensor([[[0, 1]]])  # right, then wrong by two classes
    wrong = ordinal_loss(_confident(3), _pixel(1), ONES, 2.0).item()
    assert ordinal_loss(logits, labels, ONES, 2.0).item() == pytest.approx(wrong / 2)
    assert ordinal_loss(logits, labels, torch.tensor([0.0, 1.0, 1.0, 1.0], dtype=torch.float64), 2.0).item() == (
        pytest.approx(wrong)
    )


def test_mismatched_inputs_are_refused():
    logits = torch.zeros(2, 4, 3, 3)
    with pytest.raises(ValueError, match="do not match"):
        ordinal_loss(logits, torch.zeros(2, 3, 4, dtype=torch.int64), ONES, 2.0)
    with pytest.raises(ValueError, match="do not match"):
        ordinal_loss(logits, torch.zeros(2, 3, 3, dtype=torch.int64), torch.ones(3), 2.0)
    with pytest.raises(ValueError, match="smoothing"):
        ordinal_loss(logits, torch.zeros(2, 3, 3, dtype=torch.int64), ONES, 2.0, torch.zeros(3))
    with pytest.raises(ValueError, match="C>=2"):
        cumulative_log_probabilities(torch.zeros(2, 1, 3, 3))
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="ordinal_loss_weight"):
            TrainConfig(ordinal_loss_weight=bad)


def _slow_edge_weights(labels: torch.Tensor, radius_px: int, gain: float) -> torch.Tensor:
    """The obvious reference: a pixel is near where any pixel within radius_px rows and columns has a
    neighbour (up, down, left or right) of another class."""
    lab = labels.numpy()
    n, h, w = lab.shape
    change = np.zeros(lab.shape, bool)
    change[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    change[:, :-1] |= lab[:, 1:] != lab[:, :-1]
    change[:, :, 1:] |= lab[:, :, 1:] != lab[:, :, :-1]
    change[:, :, :-1] |= lab[:, :, 1:] != lab[:, :, :-1]
    out = np.ones(lab.shape)
    for k in range(n):
        for r in range(h):
            for c in range(w):
                window = change[k, max(r - radius_px, 0) : r + radius_px + 1, max(c - radius_px, 0) : c + radius_px + 1]
                out[k, r, c] += gain * window.any()
    return torch.from_numpy(out)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), radius=st.integers(0, 3), gain=st.floats(0.0, 5.0))
def test_edge_weights_below_the_block_size_match_the_reference(seed, radius, gain):
    labels = torch.from_numpy(np.random.default_rng(seed).integers(0, 2, (2, 9, 11)))
    labels[:, :, 5:] = 1  # regions as well as speckle
    np.testing.assert_allclose(edge_pixel_weights(labels, radius, gain), _slow_edge_weights(labels, radius, gain))


def test_edge_weights_from_the_block_size_round_the_band_out_to_blocks():
    labels = torch.zeros(1, 40, 8, dtype=torch.int64)
    labels[:, :20] = 1  # one horizontal edge between rows 19 and 20
    rows = edge_pixel_weights(labels, 8, 3.0)[0, :, 0]
    exact = _slow_edge_weights(labels, 8, 3.0)[0, :, 0]
    # every row the exact band holds is in; the rim reaches out to whole 4-row blocks (rows 8 .. 31 here)
    assert bool((rows[exact > 1] == 4.0).all())
    np.testing.assert_array_equal(torch.nonzero(rows > 1)[:, 0].numpy(), np.arange(8, 32))
    assert edge_pixel_weights(torch.zeros(2, 5, 5, dtype=torch.int64), 8, 3.0).eq(1.0).all()  # no edge
    for bad in ((-1, 1.0), (2, -1.0), (2, float("nan")), (2, float("inf"))):
        with pytest.raises(ValueError, match="radius_px"):
            edge_pixel_weights(labels, *bad)
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        edge_pixel_weights(labels[0], 2, 1.0)


def test_pixel_weights_weigh_both_losses_and_are_checked():
    logits = torch.cat([_confident(0), _confident(3)], dim=3)  # read near, read free
    labels = torch.tensor([[[0, 1]]])  # right, then wrong
    for loss in (focal_loss, ordinal_loss):
        plain = loss(logits, labels, ONES, 2.0).item()
        assert loss(logits, labels, ONES, 2.0, None, torch.ones(1, 1, 2)).item() == pytest.approx(plain)
        wrong = loss(_confident(3), _pixel(1), ONES, 2.0).item()
        # the wrong pixel weighs 3: 3 wrong / (1 + 3)
        heavy = loss(logits, labels, ONES, 2.0, None, torch.tensor([[[1.0, 3.0]]])).item()
        assert heavy == pytest.approx(0.75 * wrong, rel=1e-6)
        with pytest.raises(ValueError, match="pixel_weights"):
            loss(logits, labels, ONES, 2.0, None, torch.ones(1, 2, 1))
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="edge_loss_gain"):
            TrainConfig(edge_loss_gain=bad)
    with pytest.raises(ValueError, match="edge_loss_radius_px"):
        TrainConfig(edge_loss_radius_px=0)


@pytest.mark.slow
def test_tiny_training_with_edge_weights_lowers_the_loss(tmp_path):
    images, labels = _tiny_frames()
    model = ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 2), position_input=True)
    cfg = _train_tiny(images, labels, tmp_path, model, edge_loss_gain=3.0, edge_loss_radius_px=4, seed=3)
    assert _clean_loss_ratio(cfg, images, labels, tmp_path) < 0.8


@pytest.mark.slow
def test_tiny_training_with_the_ordinal_loss_lowers_the_loss(tmp_path):
    images, labels = _tiny_frames()
    model = ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 2), position_input=True)
    cfg = _train_tiny(images, labels, tmp_path, model, ordinal_loss_weight=1.0, seed=3)
    assert _clean_loss_ratio(cfg, images, labels, tmp_path) < 0.8

"""The auxiliary log-range head: target, loss, shared features, training signal and export."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from reefmap.ranging.network.infer import RangeEstimator
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from reefmap.ranging.network.train import (
    SplitArrays,
    TrainConfig,
    log_range_loss,
    log_range_target,
    normalise,
    train,
)
from reefmap.ranging.network.training_split import RANGE_TARGET_MAX_M
from tests.ranging.network.model_folder import write_model_folder
from tests.ranging.network.test_training_and_inference import _tiny_frames


def test_log_range_target_clips_both_ends_and_rejects_nan():
    target = log_range_target(np.array([[0.01, 1.0, 2.5, np.inf, 50.0]], np.float32))
    assert target.dtype == np.float16
    np.testing.assert_allclose(target, np.log([[0.1, 1.0, 2.5, RANGE_TARGET_MAX_M, RANGE_TARGET_MAX_M]]), atol=2e-3)
    with pytest.raises(ValueError, match="NaN"):
        log_range_target(np.array([1.0, np.nan]))


def test_log_range_loss_is_zero_at_the_target_and_grows_with_the_error():
    target = torch.log(torch.tensor([[[2.0, 3.0]]]))
    assert log_range_loss(target, target.half()) == pytest.approx(0.0, abs=1e-3)
    near = log_range_loss(target + 0.05, target)
    far = log_range_loss(target + 0.5, target)
    assert 0 < near < far
    assert far == pytest.approx(0.5 - 0.05, rel=1e-4)  # Huber: linear beyond beta = 0.1


def test_range_head_shares_the_class_logits():
    torch.manual_seed(0)
    config = ERFNetConfig(
        widths=(8, 16, 24),
        blocks_per_stage=(0, 1, 1),
        position_input=True,
        input_stride=2,
        frame_size_px=(64, 64),
        range_head=True,
    )
    model = RangeNet(config).eval()
    x = torch.randn(2, 3, 64, 64)
    logits, log_range = model.forward_with_log_range(x)
    assert logits.shape == (2, 4, 64, 64) and log_range.shape == (2, 64, 64)
    assert torch.equal(logits, model(x))
    plain = RangeNet(ERFNetConfig(frame_size_px=(64, 64)))
    with pytest.raises(ValueError, match="no range head"):
        plain.forward_with_log_range(x)


def test_range_loss_needs_the_head_and_the_targets(tmp_path):
    with pytest.raises(ValueError, match="range_head"):
        TrainConfig(range_loss_weight=0.5)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="range_loss_weight must be finite"):
            TrainConfig(model=ERFNetConfig(range_head=True), range_loss_weight=bad)
    images, labels = _tiny_frames(count=2)
    cfg = TrainConfig(
        model=ERFNetConfig(range_head=True),
        range_loss_weight=0.5,
        epochs=1,
        batch_size=2,
        crop_width_px=64,
        crop_height_px=48,
    )
    split = SplitArrays(images, labels, [0, 0])
    with pytest.raises(ValueError, match="log_ranges"):
        train(split, split, tmp_path, cfg, progress=False)


def _haze_world(count=8, width=64, height=48):
    """Frames whose colour is a function of range (two channels attenuated at different rates, as water
    does): a network can read the range off every pixel, so a short training must learn it."""
    rng = np.random.default_rng(0)
    rows = np.linspace(0.0, 1.0, height)[:, None]
    cols = np.linspace(-1.0, 1.0, width)[None, :]
    ranges = []
    for _ in range(count):
        floor = rng.uniform(0.8, 1.5) / np.clip(1.05 - rows + 0.2 * rng.uniform(-1, 1) * cols, 0.15, None)
        ranges.append(np.where(floor > 5.0, np.inf, floor).astype(np.float32))
    ranges = np.stack(ranges)
    r = np.minimum(ranges, 8.0)
    images = np.stack([np.exp(-0.6 * r), np.exp(-0.25 * r), 0.5 + 0.0 * r], axis=-1)
    labels = np.select([r < 2, r < 3, r < 4], [0, 1, 2], 3).astype(np.uint8)
    return (images * 255).astype(np.uint8), labels, ranges


def test_tiny_training_learns_the_range_and_exports(tmp_path):
    images, labels, ranges = _haze_world()
    targets = log_range_target(ranges)
    cfg = TrainConfig(
        model=ERFNetConfig(widths=(8, 16, 32), blocks_per_stage=(0, 1, 1), range_head=True),
        epochs=60,
        batch_size=4,
        crop_width_px=64,
        crop_height_px=48,
        learning_rate=5e-3,
        lr_step_epochs=100,
        range_loss_weight=1.0,
        threads=1,
        seed=2,
    )
    split = SplitArrays(images, labels, [0] * len(images), targets)
    train(split, SplitArrays(images[:2], labels[:2], [1, 1]), tmp_path, cfg, progress=False)

    def predicted_log_range(model):
        model.train()  # batch statistics: a few dozen steps do not settle BatchNorm's running averages
        with torch.no_grad():
            return model.forward_with_log_range(torch.from_numpy(normalise(images)))[1]

    torch.manual_seed(cfg.seed)
    initial = RangeNet(replace(cfg.model, frame_size_px=(64, 48)))
    trained = RangeNet(initial.config)
    trained.load_state_dict(torch.load(tmp_path / "last.pt", weights_only=True)["model"])
    truth = torch.from_numpy(targets)
    before, after = predicted_log_range(initial), predicted_log_range(trained)
    assert log_range_loss(after, truth) < 0.2 * log_range_loss(before, truth)
    # where the range is, not only its level: the prediction follows the target pixel by pixel
    correlation = np.corrcoef(after.numpy().ravel(), targets.astype(np.float32).ravel())[0, 1]
    assert correlation > 0.9
    # the export carries the class probabilities only, and ONNX Runtime agrees with PyTorch
    trained.eval()
    model_dir = write_model_folder(trained, tmp_path / "model", 64, 48)
    np.testing.assert_allclose(
        RangeEstimator(model_dir).probabilities(images[:2]),
        RangeEstimator(model_dir, backend="torch").probabilities(images[:2]),
        atol=1e-4,
    )

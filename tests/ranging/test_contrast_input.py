"""The block contrast input channels (`ERFNetConfig.contrast_input`)."""

import numpy as np
import pytest
import torch

from reefmap.ranging.infer import RangeEstimator, load_checkpoint
from reefmap.ranging.model import ERFNetConfig, RangeNet, block_statistics
from tests.ranging.model_folder import write_model_folder


def _reference_statistics(x: np.ndarray, step: int) -> np.ndarray:
    """Slow and obvious: loop over the blocks, numpy's mean and population variance (plus the 1e-6)."""
    n, c, h, w = x.shape
    out = np.zeros((n, 2 * c, h // step, w // step))
    for i in range(h // step):
        for j in range(w // step):
            block = x[:, :, i * step : (i + 1) * step, j * step : (j + 1) * step].reshape(n, c, -1)
            out[:, :c, i, j] = block.mean(axis=2)
            out[:, c:, i, j] = np.sqrt(block.var(axis=2) + 1e-6)
    return out


@pytest.mark.parametrize("step", [2, 4])
def test_block_statistics_are_each_blocks_mean_and_deviation(step):
    x = np.random.default_rng(step).normal(0.0, 2.0, (2, 3, 16, 24))
    fast = block_statistics(torch.from_numpy(x), step, with_spread=True).numpy()
    np.testing.assert_allclose(fast, _reference_statistics(x, step), atol=1e-9)
    np.testing.assert_array_equal(block_statistics(torch.from_numpy(x), step, with_spread=False).numpy(), fast[:, :3])


def test_flat_blocks_have_no_contrast_and_a_checkerboard_its_amplitude():
    """A uniform image gives deviations of sqrt(1e-6) (the epsilon), not NaN; a +-a checkerboard gives a."""
    flat = torch.full((1, 3, 8, 8), 0.7, dtype=torch.float32)  # E[x^2] - E[x]^2 rounds away from 0 in float32
    spread = block_statistics(flat, 4, with_spread=True)[:, 3:]
    assert torch.isfinite(spread).all() and spread.max() < 2e-3
    rows, cols = np.indices((8, 8))
    board = torch.from_numpy(np.where((rows + cols) % 2 == 0, 0.3, -0.3)[None, None].repeat(3, axis=1))
    np.testing.assert_allclose(block_statistics(board, 4, with_spread=True)[:, 3:].numpy(), 0.3, atol=1e-5)


def test_contrast_input_needs_pooling():
    with pytest.raises(ValueError, match="contrast_input"):
        ERFNetConfig(contrast_input=True)  # input_stride 1
    assert ERFNetConfig(contrast_input=True, input_stride=2).contrast_input


def test_the_network_sees_detail_that_pooling_alone_removes():
    """Two images with equal 4x4 block means but different detail get the same logits without the channels
    and different logits with them."""
    torch.manual_seed(0)
    rows, cols = np.indices((48, 64))
    board = np.where((rows + cols) % 2 == 0, 0.5, -0.5).astype(np.float32)
    plain = torch.zeros(1, 3, 48, 64)
    textured = plain + torch.from_numpy(board)
    for contrast, differs in ((False, False), (True, True)):
        config = ERFNetConfig(
            widths=(8, 16), blocks_per_stage=(0, 1), frame_size_px=(64, 48), input_stride=4, contrast_input=contrast
        )
        model = RangeNet(config).eval()
        with torch.no_grad():
            gap = (model(plain) - model(textured)).abs().max().item()
        assert (gap > 1e-3) == differs, (contrast, gap)


def test_contrast_network_exports_and_the_backends_agree(tmp_path):
    torch.manual_seed(0)
    config = ERFNetConfig(
        widths=(8, 16, 24),
        blocks_per_stage=(0, 1, 1),
        position_input=True,
        frame_size_px=(64, 64),
        input_stride=4,
        contrast_input=True,
    )
    write_model_folder(RangeNet(config).eval(), tmp_path, 64, 64)
    images = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    np.testing.assert_allclose(
        RangeEstimator(tmp_path).probabilities(images),
        RangeEstimator(tmp_path, backend="torch").probabilities(images),
        atol=1e-4,
    )
    model, _ = load_checkpoint(tmp_path / "range_net.pt")
    assert model.config.contrast_input

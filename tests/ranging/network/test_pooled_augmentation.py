"""Augmentation of pooled frames (`reefmap.ranging.network.pooled_augmentation`, `TrainConfig.pooled_augmentation`)
against the full-resolution augmentation followed by the network's pooling, on block-constant frames (where
the pooled path is exact but for the noise, whose moments are checked by Monte Carlo)."""

import numpy as np
import pytest
import torch
from scipy.ndimage import convolve1d, uniform_filter

from reefmap.ranging.network.degradation import BLUR_KERNELS_PX, draw_degradation, draw_tone
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from reefmap.ranging.network.pooled_augmentation import augment_pooled, clipped_noise_moments, pooled_box_kernel
from reefmap.ranging.network.train import SplitArrays, TrainConfig, _augment, _BatchMaker, _pooled_frames


def _block_constant(count, height, width, stride, seed, top=255):
    """uint8 frames (count, height, width, 3) in [0, top] constant within stride x stride blocks."""
    shape = (count, height // stride, width // stride, 3)
    blocks = np.random.default_rng(seed).integers(0, top + 1, shape, dtype=np.uint8)
    return blocks.repeat(stride, axis=1).repeat(stride, axis=2)


def _pool(images, stride):
    n, h, w, c = images.shape
    return images.reshape(n, h // stride, stride, w // stride, stride, c).mean(axis=(2, 4))


@pytest.mark.parametrize("size", BLUR_KERNELS_PX)
@pytest.mark.parametrize("stride", [2, 4])
def test_pooled_box_kernel_is_the_full_resolution_box_then_pooling(size, stride):
    full = _block_constant(1, 48, 64, stride, size)[0].astype(np.float64)
    expected = _pool(uniform_filter(full, size=(size, size, 1), mode="nearest")[None], stride)[0]
    kernel = pooled_box_kernel(size, stride)
    assert kernel.sum() == pytest.approx(1.0) and np.allclose(kernel, kernel[::-1])
    pooled = _pool(full[None], stride)[0]
    got = convolve1d(convolve1d(pooled, kernel, axis=0, mode="nearest"), kernel, axis=1, mode="nearest")
    np.testing.assert_allclose(got, expected, atol=1e-9)
    with pytest.raises(ValueError, match="odd"):
        pooled_box_kernel(4, stride)


def test_clipped_noise_moments_match_monte_carlo_and_the_unclipped_limit():
    means = np.array([-0.1, 0.0, 0.05, 0.3, 0.5, 0.9, 1.1])
    draws = np.clip(means + 0.3 * np.random.default_rng(0).standard_normal((400_000, 1)), 0.0, 1.0)
    mean, var = clipped_noise_moments(means, 0.3)
    np.testing.assert_allclose(mean, draws.mean(axis=0), atol=2e-3)
    np.testing.assert_allclose(var, draws.var(axis=0), atol=1e-3)
    assert mean[2] > 0.05 + 0.05  # a dark pixel is brightened by the clipping: the bias a plain sigma / s drops
    # far from the bounds nothing is clipped: the normal's own moments
    mid, spread = clipped_noise_moments(np.array([0.5]), 0.01)
    assert mid[0] == pytest.approx(0.5, abs=1e-9) and spread[0] == pytest.approx(1e-4, rel=1e-6)
    with pytest.raises(ValueError, match="sigma"):
        clipped_noise_moments(means, 0.0)


def test_pooled_augmentation_draws_as_the_full_one_and_equals_it_without_noise():
    """Same seed, same draws (the target smoothing of every frame agrees); on the frames drawn without noise
    the pooled result is the pooled full-resolution result (gamma, cast and blur exact on constant blocks).
    Values up to 200 stay below 1 under any gamma and cast: clipping a blurred bright edge before or after the
    pooling differs, and is left out of the comparison."""
    stride = 4
    frames = _block_constant(24, 48, 64, stride, 3, top=200)
    full, smoothing_full = _augment(frames, np.random.default_rng(11))
    pooled, smoothing = augment_pooled(_pooled_frames(frames, stride), np.random.default_rng(11), stride)
    np.testing.assert_array_equal(smoothing, smoothing_full)
    assert pooled.shape == (24, 12, 16, 3) and pooled.dtype == np.float32
    expected = _pool(full * 0.25 + 0.5, stride)  # back to [0, 1], then the network's pooling
    noiseless = [k for k, (_, sigma) in enumerate(_replayed_degradations(24, 11)) if sigma == 0]
    assert 4 <= len(noiseless) < 24
    np.testing.assert_allclose(pooled[noiseless], expected[noiseless], atol=2e-5)
    assert pooled.min() >= 0.0 and pooled.max() <= 1.0


def test_white_balance_is_drawn_and_applied_alike_at_both_resolutions():
    """Every frame balanced, no gamma or cast: the pooled path is the pooled full one where no noise was drawn,
    and a balanced frame's unclipped channel means agree."""
    from reefmap.ranging.network.degradation import ToneRanges

    tone = ToneRanges(gamma=(1.0, 1.0), cast=(1.0, 1.0), white_balance_share=1.0)
    stride = 4
    frames = _block_constant(16, 48, 64, stride, 5, top=120)
    frames[..., 0] //= 3  # a red-poor cast, as in water
    full, smoothing_full = _augment(frames, np.random.default_rng(3), tone)
    pooled, smoothing = augment_pooled(_pooled_frames(frames, stride), np.random.default_rng(3), stride, tone)
    np.testing.assert_array_equal(smoothing, smoothing_full)
    rng = np.random.default_rng(3)
    rng.integers(2**62)
    plain = []
    for k in range(16):
        assert draw_tone(rng, tone)[2]
        size, sigma = draw_degradation(rng)
        if sigma == 0 and size == 1:
            plain.append(k)
    assert plain
    expected = _pool(full * 0.25 + 0.5, stride)
    np.testing.assert_allclose(pooled[plain], expected[plain], atol=2e-5)
    means = pooled[plain].reshape(len(plain), -1, 3).mean(axis=1)
    np.testing.assert_allclose(means, np.repeat(means.mean(axis=1, keepdims=True), 3, axis=1), rtol=1e-4)


def _replayed_degradations(count, seed):
    """The (blur, sigma) draws of a batch of `count` frames, replayed in the augmentation's order."""
    rng = np.random.default_rng(seed)
    rng.integers(2**62)  # the noise generator's seed
    draws = []
    for _ in range(count):
        draw_tone(rng)
        draws.append(draw_degradation(rng))
    return draws


def test_the_network_takes_pooled_frames_as_its_own_pooling_would_give():
    torch.manual_seed(0)
    config = ERFNetConfig(
        widths=(8, 16), blocks_per_stage=(0, 1), frame_size_px=(64, 48), input_stride=4, position_input=True
    )
    model = RangeNet(config).eval()
    x = torch.randn(2, 3, 48, 64)
    pooled = torch.nn.functional.avg_pool2d(x, 4)
    origin = torch.tensor([[0, 0], [0, 0]])
    with torch.no_grad():
        torch.testing.assert_close(model(pooled, None, 4, pooled_input=True), model(x, None, 4))
        torch.testing.assert_close(model(pooled, origin, 1, pooled_input=True), model(x, origin, 1))
    stride_one = RangeNet(ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 1)))
    with pytest.raises(ValueError, match="pooled input"):
        stride_one(pooled, pooled_input=True)


def test_pooled_augmentation_config_needs_a_pooling_network():
    with pytest.raises(ValueError, match="pooled_augmentation"):
        TrainConfig(model=ERFNetConfig(), pooled_augmentation=True)
    assert TrainConfig(model=ERFNetConfig(input_stride=2), pooled_augmentation=True).pooled_augmentation


def test_pooled_batches_are_pooled_crops_on_the_pooled_grid():
    frames = _block_constant(6, 48, 64, 4, 5)
    labels = np.random.default_rng(1).integers(0, 4, (6, 48, 64), dtype=np.uint8)
    model = ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 1), input_stride=4, position_input=True)
    cfg = TrainConfig(
        model=model, crop_width_px=32, crop_height_px=32, batch_size=3, loss_stride_px=4, pooled_augmentation=True
    )
    maker = _BatchMaker(SplitArrays(frames, labels, [0] * 6), cfg, model, np.random.default_rng(3))
    batch = maker(np.array([0, 2, 5]))
    assert tuple(batch.x.shape) == (3, 3, 8, 8) and batch.x.is_contiguous(memory_format=torch.channels_last)
    assert tuple(batch.labels.shape) == (3, 8, 8)
    assert (batch.origin % 4 == 0).all() and (batch.origin[:, 1] <= 32).all()


def test_tiny_whole_frame_training_on_pooled_frames_lowers_the_loss(tmp_path):
    from tests.ranging.network.test_training_and_inference import _clean_loss_ratio, _tiny_frames, _train_tiny

    images, labels = _tiny_frames()
    model = ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 2), position_input=True, input_stride=4)
    cfg = _train_tiny(images, labels, tmp_path, model, loss_stride_px=4, seed=2, pooled_augmentation=True)
    assert _clean_loss_ratio(cfg, images, labels, tmp_path) < 0.8
    # train() flushes denormal floats to zero while it runs (tests/ranging/test_tilt.py), not after it
    assert float(torch.tensor([1e-39], dtype=torch.float32)[0] * 1.0) > 0.0

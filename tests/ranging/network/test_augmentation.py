"""The training augmentation (`reefmap.ranging.network.train._augment`) against a slow, obvious reference: the
per-frame float pipeline it replaced (u / 255, ** gamma, * cast, box blur, noise, clip, normalise)."""

import numpy as np
import pytest
import torch
from scipy.ndimage import uniform_filter

from reefmap.ranging.network.degradation import (
    BLUR_KERNEL_SHARES,
    BLUR_KERNELS_PX,
    MAX_NOISE_SIGMA,
    degradation_smoothing,
)
from reefmap.ranging.network.train import _augment, _input_tensor, normalise


def _reference_augment(batch_u8, rng):
    """The same draws from `rng` and the torch noise generator, computed the plain way, per frame."""
    noise_generator = torch.Generator().manual_seed(int(rng.integers(2**62)))
    images = batch_u8.astype(np.float32) / 255.0
    out, smoothing = np.empty_like(images), np.zeros(len(images), np.float32)
    for k, image in enumerate(images):
        gamma = rng.uniform(0.8, 1.25)
        cast = rng.uniform(0.9, 1.1, 3).astype(np.float32)
        x = image**gamma * cast
        size, sigma = 1, 0.0
        if rng.random() < 0.35:
            size = int(rng.choice(BLUR_KERNELS_PX, p=BLUR_KERNEL_SHARES))
            x = uniform_filter(x, size=(size, size, 1), mode="nearest")
        if rng.random() < 0.5:
            sigma = MAX_NOISE_SIGMA * rng.random() ** 2
            x = x + sigma * torch.randn(x.shape, generator=noise_generator, dtype=torch.float32).numpy()
        out[k] = np.clip(x, 0.0, 1.0)
        smoothing[k] = degradation_smoothing(size, sigma)
    return (out - 0.5) / 0.25, smoothing


def test_augmentation_matches_the_plain_per_frame_reference():
    batch = np.random.default_rng(4).integers(0, 256, (40, 24, 32, 3), dtype=np.uint8)
    fast, smoothing = _augment(batch, np.random.default_rng(8))
    slow, smoothing_slow = _reference_augment(batch, np.random.default_rng(8))
    assert fast.dtype == np.float32 and fast.shape == batch.shape
    np.testing.assert_array_equal(smoothing, smoothing_slow)
    assert (smoothing > 0).any() and (smoothing == 0).any()  # both degraded and clean frames were drawn
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-6)


def test_input_tensor_is_a_channels_last_view_of_the_augmented_frames():
    frames = np.random.default_rng(2).integers(0, 256, (3, 8, 16, 3), dtype=np.uint8)
    images = (frames.astype(np.float32) / 255 - 0.5) / 0.25
    tensor = _input_tensor(images)
    assert tensor.shape == (3, 3, 8, 16) and tensor.is_contiguous(memory_format=torch.channels_last)
    assert tensor.data_ptr() == images.__array_interface__["data"][0]  # no copy
    np.testing.assert_array_equal(tensor.numpy(), normalise(frames))


def test_augmentation_is_reproducible_bounded_and_smooths_the_degraded_samples():
    batch = np.random.default_rng(5).integers(1, 256, (64, 12, 16, 3), dtype=np.uint8)
    out, smoothing = _augment(batch, np.random.default_rng(6))
    again, smoothing_again = _augment(batch, np.random.default_rng(6))
    assert out.shape == batch.shape
    assert np.array_equal(out, again) and np.array_equal(smoothing, smoothing_again)
    images = out * 0.25 + 0.5  # back to [0, 1]
    assert float(images.min()) >= -1e-6 and float(images.max()) <= 1.0 + 1e-6
    # about half the samples stay clean (no blur, no noise: smoothing 0), the others are degraded and smoothed
    clean = smoothing == 0
    assert 10 < clean.sum() < 54 and np.all(smoothing[~clean] > 0) and np.all(smoothing < 1)
    # a clean sample is its input under one gamma and one colour cast per channel
    k = int(np.flatnonzero(clean)[0])
    src, dst = batch[k].reshape(-1, 3) / 255.0, images[k].reshape(-1, 3)
    keep = (dst > 0.01).all(axis=1) & (dst < 0.99).all(axis=1)
    fit = [np.polyfit(np.log(src[keep, c]), np.log(dst[keep, c]), 1) for c in range(3)]
    gammas = [f[0] for f in fit]
    np.testing.assert_allclose(gammas, gammas[0], atol=1e-4)
    assert 0.8 <= gammas[0] <= 1.25 and all(0.9 <= np.exp(f[1]) <= 1.1 for f in fit)


def test_batches_made_in_a_worker_thread_are_those_of_a_serial_loop():
    """`train` cuts the next batch in a worker thread; one worker takes them in order, so each batch, random
    draws included, is the batch a serial loop makes from the same seed."""
    from concurrent.futures import ThreadPoolExecutor

    from reefmap.ranging.network.model import ERFNetConfig
    from reefmap.ranging.network.train import SplitArrays, TrainConfig, _BatchMaker

    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (10, 48, 64, 3), dtype=np.uint8)
    labels = rng.integers(0, 4, (10, 48, 64), dtype=np.uint8)
    log_ranges = rng.random((10, 48, 64)).astype(np.float16)
    split = SplitArrays(images, labels, list(range(10)), log_ranges)
    model = ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 1), input_stride=2, range_head=True)
    cfg = TrainConfig(model=model, crop_width_px=32, crop_height_px=32, loss_stride_px=2, range_loss_weight=0.5)
    batches = [np.array([0, 3, 5]), np.array([1, 2, 9]), np.array([4, 6, 7])]
    serial = _BatchMaker(split, cfg, model, np.random.default_rng(7))
    expected = [serial(idx) for idx in batches]
    threaded = _BatchMaker(split, cfg, model, np.random.default_rng(7))
    with ThreadPoolExecutor(max_workers=1) as worker:
        got = [future.result() for future in [worker.submit(threaded, idx) for idx in batches]]
    for a, b in zip(expected, got, strict=True):
        assert a.x.shape == (3, 3, 32, 32) and a.labels.shape == (3, 16, 16) and a.log_range.shape == (3, 16, 16)
        for name in ("x", "origin", "labels", "smoothing", "log_range"):
            assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert not torch.equal(expected[0].x, expected[1].x)


def test_tone_ranges_are_checked():
    from reefmap.ranging.network.degradation import ToneRanges

    for bad in ({"gamma": (0.0, 1.0)}, {"cast": (1.2, 1.1)}, {"white_balance_share": 1.5}):
        with pytest.raises(ValueError, match="tone"):
            ToneRanges(**bad)

"""The frame-context branch (ERFNetConfig.frame_context): a crop sees a summary of its whole frame."""

import numpy as np
import pytest
import torch

from reefmap.ranging.infer import RangeEstimator, load_torch_model
from reefmap.ranging.model import CONTEXT_THUMBNAIL_PX, ERFNetConfig, RangeNet
from reefmap.ranging.train import _augment, _thumbnails
from tests.ranging.model_folder import write_model_folder
from tests.ranging.test_training_and_inference import _clean_loss_ratio, _tiny_frames, _train_tiny

FRAME = (128, 96)  # two thumbnails' worth: the context pools by 2


def _context_net(**overrides) -> RangeNet:
    torch.manual_seed(0)
    config = dict(widths=(8, 16), blocks_per_stage=(0, 1), position_input=True, frame_size_px=FRAME)
    return RangeNet(ERFNetConfig(**{**config, **overrides})).eval()


def test_a_crop_sees_its_frame_through_the_context():
    """Two frames equal inside a crop and different outside it: with the context branch the crop's logits
    differ (once the branch has weights: it starts as no change of the deepest features, but its input
    channels act at once), without it they are the same; a whole frame gives itself its context."""
    model = _context_net(frame_context=True)
    assert model.config.context_pool_px == 2
    rng = np.random.default_rng(0)
    frames = torch.from_numpy(rng.normal(0, 1, (2, 3, FRAME[1], FRAME[0])).astype(np.float32))
    frames[1, :, :48, :64] = frames[0, :, :48, :64]
    crops = frames[:, :, :48, :64]
    origin = torch.zeros(2, 2, dtype=torch.int64)
    thumbnails = torch.nn.functional.avg_pool2d(frames, 2)
    with torch.no_grad():
        seen = model(crops, origin, 1, thumbnails)
        assert not torch.allclose(seen[0], seen[1], atol=1e-4)
        torch.testing.assert_close(model(frames), model(frames, None, 1, thumbnails))
        blind = _context_net()(crops, origin)
    torch.testing.assert_close(blind[0], blind[1])


def test_frame_context_checks_its_sizes():
    with pytest.raises(ValueError, match="whole multiple of the 64x48 context thumbnail"):
        ERFNetConfig(frame_context=True, frame_size_px=(100, 48))
    assert ERFNetConfig(frame_context=True).context_pool_px == 8  # 512x384 frames
    model = _context_net(frame_context=True)
    with pytest.raises(ValueError, match="64x48 thumbnails, got 32x24"):
        model(torch.zeros(1, 3, 48, 64), torch.zeros(1, 2, dtype=torch.int64), 1, torch.zeros(1, 3, 24, 32))


def test_thumbnails_are_block_means():
    frames = np.random.default_rng(1).integers(0, 256, (3, 16, 24, 3), dtype=np.uint8)
    thumbs = _thumbnails(frames, 4, chunk=2)
    assert thumbs.shape == (3, 4, 6, 3) and thumbs.dtype == np.float32
    np.testing.assert_allclose(thumbs[2, 1, 2], frames[2, 4:8, 8:12].reshape(-1, 3).mean(axis=0) / 255, rtol=1e-6)
    np.testing.assert_allclose(thumbs, _thumbnails(frames, 4), rtol=0)


def test_thumbnail_augmentation_follows_its_crop():
    """Gamma and colour cast are the crop's; where the crop got no blur or noise, a uniform thumbnail of the
    same grey ends the same colour as the crop."""
    crops = np.full((40, 8, 8, 3), 128, np.uint8)
    thumbs = np.full((40, 4, 4, 3), 128 / 255, np.float32)
    out, smoothing, out_thumbs = _augment(crops, np.random.default_rng(3), thumbs, 8)
    clean = smoothing == 0
    assert 5 < clean.sum() < 40
    np.testing.assert_allclose(out_thumbs[clean], out[clean, :4, :4] * 0.25 + 0.5, rtol=1e-6)
    assert not np.allclose(out_thumbs[clean][0], out_thumbs[clean][1])  # a new gamma and cast per sample
    assert _augment(crops, np.random.default_rng(3))[2] is None


def test_tiny_training_with_frame_context_lowers_the_loss_and_exports(tmp_path):
    """Crops a quarter of the frame, each with its frame's thumbnail: the clean whole-frame loss falls, and
    the ONNX graph (which pools its own thumbnail) agrees with PyTorch."""
    images, labels = _tiny_frames(width=FRAME[0], height=FRAME[1])
    model = ERFNetConfig(widths=(8, 16, 32), blocks_per_stage=(0, 1, 2), position_input=True, frame_context=True)
    cfg = _train_tiny(images, labels, tmp_path, model, seed=1)
    assert _clean_loss_ratio(cfg, images, labels, tmp_path) < 0.8
    model = load_torch_model(tmp_path / "best.pt")
    assert model.config.frame_context and tuple(model.config.frame_size_px) == FRAME
    model_dir = write_model_folder(model, tmp_path / "model", *FRAME)
    np.testing.assert_allclose(
        RangeEstimator(model_dir).probabilities(images[:3]),
        RangeEstimator(model_dir, backend="torch").probabilities(images[:3]),
        atol=1e-4,
    )
    assert CONTEXT_THUMBNAIL_PX == (64, 48)

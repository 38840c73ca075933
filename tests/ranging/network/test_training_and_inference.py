import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from reefmap.ranging.bins import labels_from_range
from reefmap.ranging.network.degradation import degradation_smoothing
from reefmap.ranging.network.infer import RangeEstimator, load_torch_model
from reefmap.ranging.network.model import ERFNetConfig, RangeNet, count_parameters
from reefmap.ranging.network.train import (
    SplitArrays,
    TrainConfig,
    focal_loss,
    median_frequency_weights,
    normalise,
    split_of_terrain,
    train,
)
from reefmap.sim.config import CameraConfig
from reefmap.sim.frames import frame_rng
from reefmap.sim.optics import OpticsConfig, form_image
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.terrain import make_terrain
from tests.ranging.network.model_folder import write_model_folder


def _tiny_frames(count=8, width=64, height=48, with_ranges=False):
    cam_cfg = CameraConfig(width_px=width, height_px=height, pitch_down_deg=25.0)
    camera = cam_cfg.camera()
    terrain = make_terrain("bommies", 3, (-1, 9, -4, 4), 0.04)
    renderer = TerrainRenderer(terrain)
    images, labels, ranges = [], [], []
    for k in range(count):
        from reefmap.geometry.transform import Transform

        pose = Transform.from_ypr(0.3 * (k - count / 2) / count, 0, 0, [0.5 + 0.3 * k, 0.0, 1.2])
        geometry = renderer.render(camera, pose @ cam_cfg.base_from_sensor())
        image, _ = form_image(geometry, camera, OpticsConfig(fish=False), frame_rng(0, k))
        images.append(image)
        labels.append(labels_from_range(geometry.range_m))
        ranges.append(geometry.range_m)
    if with_ranges:
        return np.stack(images), np.stack(labels), np.stack(ranges)
    return np.stack(images), np.stack(labels)


def _train_tiny(images, labels, run_dir, model, data_record=None, **overrides):
    """Train on tiny frames (all in the training split, the first two again as validation) with the small
    run's defaults (20 epochs of 2 crops of 64x48, lr 3e-3, no decay); returns the TrainConfig used."""
    settings = dict(epochs=20, batch_size=2, crop_width_px=64, crop_height_px=48, learning_rate=3e-3)
    cfg = TrainConfig(model=model, lr_step_epochs=100, **{**settings, **overrides})
    split = SplitArrays(images, labels, [0] * len(images))
    train(split, SplitArrays(images[:2], labels[:2], [1, 1]), run_dir, cfg, progress=False, data_record=data_record)
    return cfg


def _clean_loss_ratio(cfg, images, labels, run_dir):
    """Focal loss on the clean training frames (no augmentation, no target smoothing) of RUN/last.pt over that
    of the same network at its initialisation (train() seeds torch with cfg.seed before building it).
    Batch statistics (train mode): a few dozen steps do not settle BatchNorm's running averages."""
    frame_size = (images.shape[2], images.shape[1])

    def clean_loss(model):
        model.train()
        with torch.no_grad():
            x = torch.from_numpy(normalise(images))
            return focal_loss(model(x), torch.from_numpy(labels.astype(np.int64)), torch.ones(4), 2.0).item()

    torch.manual_seed(cfg.seed)
    initial = RangeNet(replace(cfg.model, frame_size_px=frame_size))
    trained = RangeNet(replace(cfg.model, frame_size_px=frame_size))
    trained.load_state_dict(torch.load(run_dir / "last.pt", weights_only=True)["model"])
    return clean_loss(trained) / clean_loss(initial)


def test_model_is_small_and_full_resolution():
    model = RangeNet()
    assert count_parameters(model) < 1_000_000
    assert model(torch.zeros(1, 3, 384, 512)).shape == (1, 4, 384, 512)


def test_split_is_by_terrain_and_stable():
    splits = [split_of_terrain(s) for s in range(2000)]
    assert splits == [split_of_terrain(s) for s in range(2000)]
    share = {k: splits.count(k) / len(splits) for k in ("train", "val", "test")}
    assert 0.07 < share["test"] < 0.13 and 0.07 < share["val"] < 0.13


def test_median_frequency_weights_and_focal_loss():
    labels = np.array([0] * 60 + [1] * 30 + [2] * 10)
    w = median_frequency_weights(labels, 4)
    np.testing.assert_allclose(w, [0.3 / 0.6, 1.0, 0.3 / 0.1, 0.0])
    logits = torch.tensor([[[[4.0]], [[0.0]], [[0.0]], [[0.0]]]])
    easy = focal_loss(logits, torch.tensor([[[0]]]), torch.ones(4), 2.0)
    hard = focal_loss(logits, torch.tensor([[[1]]]), torch.ones(4), 2.0)
    assert 0 <= easy < hard


def test_position_channels_of_a_crop_are_those_of_its_place_in_the_frame():
    model = RangeNet(ERFNetConfig(position_input=True, frame_size_px=(64, 48)))
    frame = torch.zeros(2, 3, 48, 64)
    full = model._positions(frame, None, 1)
    assert full.shape == (2, 2, 48, 64)
    np.testing.assert_allclose(full[0, 0, 0, [0, -1]], [-1 + 1 / 64, 1 - 1 / 64], atol=1e-6)  # u: columns
    np.testing.assert_allclose(full[0, 1, [0, -1], 0], [-1 + 1 / 48, 1 - 1 / 48], atol=1e-6)  # v: rows
    origin = torch.tensor([[16, 32], [0, 0]])
    crops = model._positions(frame[:, :, :16, :16], origin, 1)
    np.testing.assert_allclose(crops[0], full[0, :, 16:32, 32:48], atol=1e-6)
    np.testing.assert_allclose(crops[1], full[1, :, :16, :16], atol=1e-6)
    # on a pooled grid (input_stride): the positions of the cells are the block means of the pixels' own
    for step in (2, 4):
        pooled_full = torch.nn.functional.avg_pool2d(full, step)
        np.testing.assert_allclose(model._positions(frame[:, :, ::step, ::step], None, step), pooled_full, atol=1e-6)
        cells = model._positions(frame[:, :, : 16 // step, : 16 // step], origin, step)
        np.testing.assert_allclose(
            cells[0], pooled_full[0, :, 16 // step : 32 // step, 32 // step : 48 // step], atol=1e-6
        )
    # without position input the network ignores origins and sees RGB only
    plain = RangeNet(ERFNetConfig()).eval()
    x = torch.randn(1, 3, 32, 32)
    assert torch.equal(plain(x), plain(x, torch.tensor([[5, 5]])))


def test_degradation_smoothing_grows_with_blur_and_noise():
    assert degradation_smoothing(1, 0.0) == 0.0
    blur = [degradation_smoothing(k, 0.0) for k in (1, 3, 5, 9, 15, 21)]
    noise = [degradation_smoothing(1, s) for s in (0.0, 0.02, 0.05, 0.1, 0.2, 0.3)]
    assert np.all(np.diff(blur) > 0) and np.all(np.diff(noise) > 0)
    assert blur[-1] == pytest.approx(0.6) and noise[-1] == pytest.approx(0.6)
    assert degradation_smoothing(21, 0.3) == pytest.approx(1 - 0.4 * 0.4)
    assert degradation_smoothing(99, 9.0) == degradation_smoothing(21, 0.3)  # capped


def test_smoothed_focal_loss_wants_uncertain_probabilities():
    labels = torch.tensor([[[0]]])
    logits = torch.tensor([[[[2.0]], [[0.0]], [[0.0]], [[0.0]]]])
    plain = focal_loss(logits, labels, torch.ones(4), 2.0)
    assert focal_loss(logits, labels, torch.ones(4), 2.0, torch.zeros(1)) == pytest.approx(plain.item())

    def optimum(eps):
        z = torch.zeros(1, 4, 1, 1, requires_grad=True)
        opt = torch.optim.Adam([z], lr=0.1)
        for _ in range(400):
            opt.zero_grad()
            focal_loss(z, labels, torch.ones(4), 2.0, torch.tensor([eps])).backward()
            opt.step()
        return torch.softmax(z, 1)[0, :, 0, 0].detach().numpy()

    sharp, soft, softer = optimum(0.0), optimum(0.2), optimum(0.6)
    assert sharp[0] > 0.9
    assert sharp[0] > soft[0] > softer[0] > 0.25  # the labelled class stays the most likely
    assert np.all(softer[1:] < softer[0])
    with pytest.raises(ValueError, match="smoothing"):
        focal_loss(logits, labels, torch.ones(4), 2.0, torch.zeros(2))


def test_tiny_training_lowers_the_loss_and_exports(tmp_path):
    images, labels = _tiny_frames()
    cfg = TrainConfig(
        model=ERFNetConfig(widths=(8, 16, 32, 64), position_input=True),
        epochs=15,
        batch_size=2,
        crop_width_px=64,
        crop_height_px=48,
        learning_rate=3e-3,
        lr_step_epochs=100,
        seed=1,
    )
    split = SplitArrays(images, labels, [0] * len(images))
    summary = train(split, SplitArrays(images[:2], labels[:2], [1, 1]), tmp_path, cfg, progress=False)
    history = json.loads((tmp_path / "training.json").read_text())["history"]
    assert summary["epochs_run"] == 15
    assert history[-1]["train_loss"] < history[0]["train_loss"]

    assert _clean_loss_ratio(cfg, images, labels, tmp_path) < 0.8
    # resume: a second call with more epochs continues from last.pt
    more = train(
        split,
        SplitArrays(images[:2], labels[:2], [1, 1]),
        tmp_path,
        replace(cfg, epochs=16),
        progress=False,
    )
    assert more["epochs_run"] == 16
    # the resumed run's clock goes on from the recorded training time: the wall time is the whole run's
    resumed = json.loads((tmp_path / "training.json").read_text())["history"]
    assert resumed[-1]["elapsed_min"] > resumed[-2]["elapsed_min"] == history[-1]["elapsed_min"]
    assert more["wall_min"] >= resumed[-1]["elapsed_min"]
    # export round trip: ONNX Runtime and PyTorch agree to 1e-4 on probabilities, single image and batch
    model = load_torch_model(tmp_path / "best.pt")
    model_dir = write_model_folder(model, tmp_path / "model", 64, 48)
    ort = RangeEstimator(model_dir)
    pt = RangeEstimator(model_dir, backend="torch")
    np.testing.assert_allclose(ort.probabilities(images[:3]), pt.probabilities(images[:3]), atol=1e-4)
    single = ort.probabilities(images[0])
    assert single.shape == (1, 4, 48, 64)
    np.testing.assert_allclose(single.sum(axis=1), 1.0, atol=1e-5)
    _, mu, var = ort.estimate(images[0])
    assert mu.shape == (1, 48, 64) and np.all(var >= 0) and np.all(var <= 2.25 + 1e-5)
    with pytest.raises(ValueError, match="64x48"):
        ort.probabilities(np.zeros((40, 40, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        ort.probabilities(np.zeros((48, 64, 3), np.float32))
    with pytest.raises(ValueError, match="RGB"):
        ort.probabilities(np.zeros((48, 64), np.uint8))


def test_missing_and_corrupt_model_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        RangeEstimator(tmp_path)
    (tmp_path / "range_net.onnx").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="corrupt ONNX"):
        RangeEstimator(tmp_path)
    (tmp_path / "range_net.pt").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt or incompatible"):
        RangeEstimator(tmp_path, backend="torch")
    with pytest.raises(ValueError, match="backend"):
        RangeEstimator(tmp_path, backend="tensorrt")


def test_input_stride_keeps_full_resolution_and_exports(tmp_path):
    """A stride-2 network runs at half resolution inside but gives full-resolution probabilities, and its
    ONNX export agrees with PyTorch (average pooling and bilinear upsampling included)."""
    torch.manual_seed(0)
    config = ERFNetConfig(
        widths=(8, 16, 24), blocks_per_stage=(0, 1, 1), position_input=True, frame_size_px=(64, 64), input_stride=2
    )
    model = RangeNet(config).eval()
    assert model.stride == 16
    x = torch.randn(2, 3, 64, 64)
    assert model(x).shape == (2, 4, 64, 64)
    crop = model(x[:, :, :32, :32], torch.tensor([[0, 0], [32, 32]]))
    assert crop.shape == (2, 4, 32, 32)
    write_model_folder(model, tmp_path, 64, 64)
    images = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    np.testing.assert_allclose(
        RangeEstimator(tmp_path).probabilities(images),
        RangeEstimator(tmp_path, backend="torch").probabilities(images),
        atol=1e-4,
    )
    with pytest.raises(ValueError, match="input_stride"):
        ERFNetConfig(input_stride=3)


def test_coarse_output_stride_is_the_logit_grid_before_upsampling():
    """Logits on a coarser grid (training's `loss_stride_px`): at the input stride they are the network's own
    grid, and upsampling them the rest of the way gives the full-resolution output exactly."""
    torch.manual_seed(0)
    config = ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 1), frame_size_px=(64, 48), input_stride=4)
    model = RangeNet(config).eval()
    x = torch.randn(2, 3, 48, 64)
    full = model(x)
    coarse = model(x, None, 4)
    assert coarse.shape == (2, 4, 12, 16) and model(x, None, 2).shape == (2, 4, 24, 32)
    again = torch.nn.functional.interpolate(coarse, scale_factor=4, mode="bilinear", align_corners=False)
    torch.testing.assert_close(again, full, atol=1e-5, rtol=0)
    for bad in (0, 3, 8):
        with pytest.raises(ValueError, match="output_stride"):
            model(x, None, bad)


def test_loss_stride_must_divide_the_input_stride():
    with pytest.raises(ValueError, match="loss_stride_px"):
        TrainConfig(loss_stride_px=2)  # input_stride 1
    with pytest.raises(ValueError, match="loss_stride_px"):
        TrainConfig(model=ERFNetConfig(input_stride=4), loss_stride_px=3)
    assert TrainConfig(model=ERFNetConfig(input_stride=4), loss_stride_px=2).loss_stride_px == 2


def test_whole_frame_training_on_a_coarse_loss_grid_lowers_the_loss(tmp_path):
    """The full-frame recipe (crop = frame, input_stride 4, loss on a 2-px grid) learns the tiny frames: its
    full-resolution clean loss falls well below that of the initial network."""
    images, labels = _tiny_frames()
    model = ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 2), position_input=True, input_stride=4)
    cfg = _train_tiny(images, labels, tmp_path, model, loss_stride_px=2, seed=2)
    assert _clean_loss_ratio(cfg, images, labels, tmp_path) < 0.8


def test_flip_average_is_mirror_equivariant_for_frames_and_crops_and_exports(tmp_path):
    """With `flip_average` the output on a mirrored frame is the mirrored output (exactly, by construction),
    a crop's mirrored crop sits at the mirrored place, the logits are the mean of the two passes, and the
    ONNX graph computes the same."""
    torch.manual_seed(0)
    config = ERFNetConfig(
        widths=(8, 16, 24), blocks_per_stage=(0, 1, 1), position_input=True, frame_size_px=(64, 48), input_stride=2
    )
    plain = RangeNet(config).eval()
    averaged = RangeNet(replace(config, flip_average=True)).eval()
    averaged.load_state_dict(plain.state_dict())
    x = torch.randn(2, 3, 48, 64)
    with torch.no_grad():
        out = averaged(x)
        np.testing.assert_allclose(averaged(x.flip(3)), out.flip(3), atol=1e-5)
        np.testing.assert_allclose(out, 0.5 * (plain(x) + plain(x.flip(3)).flip(3)), atol=1e-6)
        assert not torch.allclose(plain(x.flip(3)), plain(x).flip(3), atol=1e-3)  # the plain net is not
        origin = torch.tensor([[16, 0], [0, 32]])
        crop = x[:, :, 16:48, :32].clone()  # a copy: filling it must not write into x
        crop[1] = x[1, :, :32, 32:]
        mirrored_origin = torch.tensor([[16, 32], [0, 0]])
        expected = 0.5 * (plain(crop, origin) + plain(crop.flip(3), mirrored_origin).flip(3))
        np.testing.assert_allclose(averaged(crop, origin), expected, atol=1e-6)
    write_model_folder(averaged, tmp_path, 64, 48)
    images = np.random.default_rng(1).integers(0, 256, (2, 48, 64, 3), dtype=np.uint8)
    onnx = RangeEstimator(tmp_path).probabilities(images)
    np.testing.assert_allclose(onnx, RangeEstimator(tmp_path, backend="torch").probabilities(images), atol=1e-4)
    np.testing.assert_allclose(RangeEstimator(tmp_path).probabilities(images[:, :, ::-1]), onnx[..., ::-1], atol=1e-4)


def test_channel_softmax_is_the_softmax_and_exports_without_a_softmax_node(tmp_path):
    """The decomposed softmax equals torch's (large logits included: no overflow), and the exported graph
    holds no Softmax node (ONNX Runtime's kernel for it is the slow one, infer.channel_softmax)."""
    import onnx

    from reefmap.ranging.network.infer import channel_softmax

    logits = torch.randn(2, 4, 6, 5) * 5.0
    logits[0, 2, 0, 0] = 1000.0
    logits[1, :, 1, 1] = -1000.0
    p = channel_softmax(logits)
    assert torch.isfinite(p).all()
    torch.testing.assert_close(p, torch.softmax(logits, dim=1), atol=1e-6, rtol=0)
    torch.testing.assert_close(p.sum(dim=1), torch.ones(2, 6, 5))

    torch.manual_seed(0)
    model = RangeNet(ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 1), frame_size_px=(32, 32)))
    folder = write_model_folder(model.eval(), tmp_path, 32, 32)
    ops = {node.op_type for node in onnx.load(str(folder / "range_net.onnx")).graph.node}
    assert "Softmax" not in ops and {"Exp", "ReduceSum"} <= ops


def test_the_shipped_onnx_graph_has_no_softmax_node():
    import onnx

    from reefmap.ranging.network.infer import SHIPPED_MODEL_DIR

    ops = {node.op_type for node in onnx.load(str(SHIPPED_MODEL_DIR / "range_net.onnx")).graph.node}
    assert "Softmax" not in ops

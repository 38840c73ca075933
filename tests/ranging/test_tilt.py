"""The camera-tilt input (ERFNetConfig.tilt_input): each pixel's ray depression from the camera's down direction."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.ranging.infer import RangeEstimator, load_torch_model
from reefmap.ranging.model import ERFNetConfig, RangeNet
from reefmap.ranging.tilt import check_down_sensor, down_for_camera_pitch, down_in_sensor, ray_depression_sines
from reefmap.ranging.train import TrainConfig, train
from reefmap.ranging.training_split import SplitArrays
from reefmap.sim.config import CameraConfig
from tests.ranging.model_folder import write_model_folder
from tests.ranging.test_training_and_inference import _tiny_frames

FRAME = (64, 48)
CAMERA = PinholeCamera.from_fov(*FRAME, 80.0)
INTRINSICS = (CAMERA.fx_px, CAMERA.fy_px, CAMERA.cx_px, CAMERA.cy_px)


def _tilt_net(**overrides) -> RangeNet:
    torch.manual_seed(0)
    config = dict(
        widths=(8, 16), blocks_per_stage=(0, 1), position_input=True, tilt_input=True, frame_size_px=FRAME,
        intrinsics_px=INTRINSICS,
    )  # fmt: skip
    return RangeNet(ERFNetConfig(**{**config, **overrides})).eval()


@pytest.mark.parametrize("pitch_deg", [0.0, 10.0, 20.0, 30.0])
def test_a_level_camera_looks_down_by_its_pitch(pitch_deg):
    """The simulator's mounting on a level vehicle, anywhere and with any heading: the optical axis's
    depression is the pitch, and the down direction is (0, cos a, sin a)."""
    mount = CameraConfig(pitch_down_deg=pitch_deg).base_from_sensor()
    vehicle = Transform.from_ypr(0.7, 0.0, 0.0, [3.0, -1.0, 2.0])
    down = down_in_sensor(vehicle @ mount)
    np.testing.assert_allclose(down, down_for_camera_pitch(pitch_deg), atol=1e-12)
    assert down[2] == pytest.approx(np.sin(np.radians(pitch_deg)))


@settings(max_examples=30, deadline=None)
@given(
    yaw=st.floats(-3.1, 3.1),
    pitch=st.floats(-0.6, 0.6),
    roll=st.floats(-0.6, 0.6),
    mount_deg=st.floats(0.0, 40.0),
)
def test_ray_depression_is_the_rays_angle_below_the_horizontal(yaw, pitch, roll, mount_deg):
    """Against the geometry: each pixel's unit ray turned into the map frame (z up) points down by
    -z; the reference formula from the down direction alone gives the same sine."""
    map_from_sensor = (
        Transform.from_ypr(yaw, pitch, roll, [0.0, 0.0, 1.0])
        @ CameraConfig(pitch_down_deg=mount_deg).base_from_sensor()
    )
    rows, cols = np.array([0.0, 11.0, 47.0]), np.array([0.0, 31.5, 63.0])
    pixels = np.stack(np.meshgrid(cols, rows), axis=-1).reshape(-1, 2)
    rays = CAMERA.rays(pixels)
    rays_map = rays @ map_from_sensor.rotation.T
    expected = (-rays_map[:, 2] / np.linalg.norm(rays, axis=1)).reshape(3, 3)
    got = ray_depression_sines(down_in_sensor(map_from_sensor)[None], INTRINSICS, rows, cols)[0]
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_down_directions_are_checked_and_normalised():
    downs = check_down_sensor([0.0, 2.0, 0.0], 3)
    assert downs.shape == (3, 3) and downs.dtype == np.float32
    np.testing.assert_allclose(downs, [[0, 1, 0]] * 3)
    with pytest.raises(ValueError, match=r"down_sensor: expected \(3,\) or \(2, 3\)"):
        check_down_sensor(np.zeros((3, 3)) + 1, 2)
    with pytest.raises(ValueError, match="down_sensor: non-finite"):
        check_down_sensor([0.0, np.nan, 1.0], 1)
    with pytest.raises(ValueError, match="down_sensor: a zero vector"):
        check_down_sensor([0.0, 0.0, 0.0], 1)
    with pytest.raises(ValueError, match="focal lengths"):
        ray_depression_sines(np.array([[0.0, 1.0, 0.0]]), (0.0, 1.0, 0.0, 0.0), [0.0], [0.0])


@pytest.mark.parametrize("step", [1, 2, 4])
def test_the_network_computes_the_reference_channel(step):
    """The in-graph channel at the centres of the network's input cells (the mean of each cell's pixels),
    for whole frames and for crops at their place in the frame."""
    net = _tilt_net()
    down = down_for_camera_pitch([12.0, 27.0])
    h, w = FRAME[1] // step, FRAME[0] // step
    cell = lambda n, origin=0.0: origin + np.arange(n) * step + (step - 1) / 2  # noqa: E731
    whole = net._ray_depression(torch.zeros(2, 3, h, w), None, step, torch.from_numpy(down).float())
    np.testing.assert_allclose(whole[:, 0], ray_depression_sines(down, INTRINSICS, cell(h), cell(w)), atol=1e-6)
    origin = torch.tensor([[8, 16], [0, 32]])
    crops = net._ray_depression(torch.zeros(2, 3, h // 2, w // 2), origin, step, torch.from_numpy(down).float())
    for k, (top, left) in enumerate(origin.tolist()):
        expected = ray_depression_sines(down[k : k + 1], INTRINSICS, cell(h // 2, top), cell(w // 2, left))[0]
        np.testing.assert_allclose(crops[k, 0], expected, atol=1e-6)


def test_the_tilt_reaches_the_output_and_is_required():
    net = _tilt_net()
    x = torch.from_numpy(np.random.default_rng(0).normal(0, 1, (1, 3, FRAME[1], FRAME[0])).astype(np.float32))
    with torch.no_grad():
        level = net(x, down_sensor=torch.tensor([[0.0, 0.94, 0.34]]))
        steep = net(x, down_sensor=torch.tensor([[0.0, 0.5, 0.87]]))
    assert not torch.allclose(level, steep, atol=1e-4)
    with pytest.raises(ValueError, match="pass down_sensor"):
        net(x)
    with pytest.raises(ValueError, match=r"down_sensor must be \(N, 3\)"):
        net(x, down_sensor=torch.zeros(1, 2))
    with pytest.raises(ValueError, match="tilt_input needs the camera's intrinsics_px"):
        RangeNet(ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 1), tilt_input=True))


def test_flip_average_with_the_tilt_is_mirror_equivariant():
    """A mirrored image is seen by a camera whose down direction's x is mirrored (principal point centred)."""
    net = _tilt_net(flip_average=True)
    x = torch.from_numpy(np.random.default_rng(1).normal(0, 1, (1, 3, FRAME[1], FRAME[0])).astype(np.float32))
    down = torch.tensor([[0.2, 0.9, 0.39]])
    with torch.no_grad():
        direct = net(x, down_sensor=down)
        mirrored = net(x.flip(3), down_sensor=down * torch.tensor([-1.0, 1.0, 1.0]))
    torch.testing.assert_close(mirrored.flip(3), direct, atol=1e-5, rtol=1e-5)


def test_training_with_the_tilt_needs_the_frames_pitch(tmp_path):
    images, labels = _tiny_frames(count=2)
    cfg = TrainConfig(
        model=ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 1), tilt_input=True),
        epochs=1, batch_size=2, crop_width_px=64, crop_height_px=48,
    )  # fmt: skip
    split = SplitArrays(images, labels, [0, 0])
    with pytest.raises(ValueError, match=r"tilt_input needs the datasets' camera_info\.yaml and camera pitches"):
        train(split, split, tmp_path, cfg, progress=False)


def test_tiny_training_with_the_tilt_exports_and_the_estimator_asks_for_it(tmp_path):
    """A tilt-aware network trains on frames with their pitch (the intrinsics land in its config), exports to
    ONNX with a second input that agrees with PyTorch, and its estimator refuses images without a down
    direction; an estimator of a model without the input ignores one."""
    images, labels = _tiny_frames(count=4)  # rendered with the camera pitched 25 deg down, level vehicle
    down = np.repeat(down_for_camera_pitch(25.0)[None], 4, axis=0).astype(np.float32)
    split = SplitArrays(images, labels, [0] * 4, down_sensor=down, intrinsics_px=INTRINSICS)
    cfg = TrainConfig(
        model=ERFNetConfig(widths=(8, 16), blocks_per_stage=(0, 1), position_input=True, tilt_input=True),
        epochs=2, batch_size=2, crop_width_px=32, crop_height_px=32, lr_step_epochs=100,
    )  # fmt: skip
    during = []
    train(split, split, tmp_path, cfg, progress=False, on_epoch=lambda _: during.append(np.float64(1e-310) * 1.0))
    # Training flushes denormal floats to zero (they slowed a trained network's CPU arithmetic 2x) while it
    # runs, and only then: the setting is process-wide.
    assert during == [0.0, 0.0] and np.float64(1e-310) * np.float64(1.0) > 0.0
    model = load_torch_model(tmp_path / "best.pt")
    assert model.config.tilt_input and model.config.intrinsics_px == pytest.approx(INTRINSICS)
    model_dir = write_model_folder(model, tmp_path / "model", *FRAME)
    onnx, torch_backend = RangeEstimator(model_dir), RangeEstimator(model_dir, backend="torch")
    assert onnx.needs_down_sensor and torch_backend.needs_down_sensor
    np.testing.assert_allclose(
        onnx.probabilities(images[:2], down[:2]), torch_backend.probabilities(images[:2], down[:2]), atol=1e-4
    )
    np.testing.assert_allclose(onnx.probabilities(images[:2], down[0]), onnx.probabilities(images[:2], down[:2]))
    with pytest.raises(ValueError, match="this model takes the camera's tilt; pass down_sensor"):
        onnx.probabilities(images[:1])
    plain = write_model_folder(_tilt_net(tilt_input=False), tmp_path / "plain", *FRAME)
    plain_estimator = RangeEstimator(plain)
    assert not plain_estimator.needs_down_sensor
    np.testing.assert_array_equal(
        plain_estimator.probabilities(images[:1], down[0]), plain_estimator.probabilities(images[:1])
    )


def test_evaluating_a_tilt_model_on_frames_without_their_pitch_is_refused(tmp_path):
    from reefmap.cli.ranging import run_evaluate_model
    from tests.io.test_training_data import _dataset

    model_dir = write_model_folder(_tilt_net(), tmp_path / "model", *FRAME)
    _dataset(tmp_path / "data")  # frames.csv without pitch_down_deg
    with pytest.raises(ValueError, match="the model takes the camera's tilt, but the frames do not say it"):
        run_evaluate_model(
            str(model_dir), [str(tmp_path / "data")], str(tmp_path / "out"), split="train", backend="onnxruntime"
        )

import csv
import json
from dataclasses import asdict

import numpy as np
import pytest
import torch

from reefmap.cli import main
from reefmap.io.dataset import write_png
from reefmap.ranging.network.infer import RangeEstimator, load_checkpoint
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from reefmap.ranging.network.train import split_of_terrain


def _dataset(root, frames=4):
    """A minimal dataset folder whose frames all fall in the validation split."""
    seeds = [s for s in range(500) if split_of_terrain(s) == "val"][:2]
    rng = np.random.default_rng(0)
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    with open(root / "frames.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["index", "terrain_index", "terrain_seed"])
        for k in range(frames):
            image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
            labels = np.repeat(np.array([3, 2, 1, 0], np.uint8), 12)[:, None].repeat(64, axis=1)
            write_png(root / "images" / f"{k:06d}.png", image)
            write_png(root / "labels" / f"{k:06d}.png", labels)
            writer.writerow([k, k % 2, seeds[k % 2]])


def _checkpoint_and_dataset(tmp_path, seed):
    """An untrained 64x48 position-input network's checkpoint (run/best.pt), a dataset with validation
    frames (data/) and the model folder to write (model/)."""
    torch.manual_seed(seed)
    net = RangeNet(ERFNetConfig(position_input=True, frame_size_px=(64, 48)))
    ckpt = tmp_path / "run" / "best.pt"
    ckpt.parent.mkdir()
    torch.save({"model": net.state_dict(), "config": asdict(net.config), "epoch": 3}, ckpt)
    _dataset(tmp_path / "data")
    return ckpt, tmp_path / "model"


def test_export_model_with_calibration(tmp_path, capsys):
    ckpt, out = _checkpoint_and_dataset(tmp_path, seed=0)
    assert main(["export-model", str(ckpt), "--out", str(out), "--calibrate", str(tmp_path / "data")]) == 0
    card = json.loads((out / "model_card.json").read_text())
    cal = card["calibration"]
    assert card["input_size"] == [64, 48]
    assert cal["frames"] == 4 and cal["terrains"] == 2 and cal["pixels"] == 4 * 12 * 16
    assert cal["nll_after"] < cal["nll_before"]  # an untrained net's probabilities are far from calibrated
    text = (out / "MODEL_CARD.md").read_text()
    assert "## Calibration" in text and "- none: the probabilities are not flattened" in text
    assert "no familiarity" in capsys.readouterr().out
    assert load_checkpoint(out / "range_net.pt")[1].inverse_temperature == pytest.approx(cal["inverse_temperature"])
    images = np.zeros((1, 48, 64, 3), np.uint8)
    np.testing.assert_allclose(
        RangeEstimator(out).probabilities(images), RangeEstimator(out, backend="torch").probabilities(images), atol=1e-4
    )
    # no validation frames: one clear line, nothing half-written
    (tmp_path / "empty").mkdir()
    assert main(["export-model", str(ckpt), "--out", str(tmp_path / "m2"), "--calibrate", str(tmp_path / "empty")]) == 2
    assert "frames.csv" in capsys.readouterr().err and not (tmp_path / "m2").exists()


def test_the_card_states_the_training_frames_envelope(tmp_path):
    ckpt, out = _checkpoint_and_dataset(tmp_path, seed=2)
    envelope = {"altitude_m": [0.4, 2.9], "camera_pitch_down_deg": [-5.0, 45.0], "horizontal_fov_deg": [35.0, 99.9]}
    (ckpt.parent / "training.json").write_text(json.dumps({"summary": {"camera_envelope": envelope}, "history": []}))
    assert main(["export-model", str(ckpt), "--out", str(out)]) == 0
    card = json.loads((out / "model_card.json").read_text())
    assert {k: card["training_envelope"][k] for k in envelope} == envelope
    assert "horizontal field of view [35.0, 99.9] deg" in (out / "MODEL_CARD.md").read_text()
    # a run without the record: the dataset planner's defaults, no lens stated
    (ckpt.parent / "training.json").unlink()
    assert main(["export-model", str(ckpt), "--out", str(tmp_path / "plain")]) == 0
    plain = json.loads((tmp_path / "plain" / "model_card.json").read_text())["training_envelope"]
    assert plain["altitude_m"] == [0.4, 1.6] and "horizontal_fov_deg" not in plain


def test_export_model_with_flip_average(tmp_path):
    """--flip-average: both files average each image with its mirror image, calibrated so, and say so."""
    ckpt, out = _checkpoint_and_dataset(tmp_path, seed=1)
    argv = ["export-model", str(ckpt), "--out", str(out), "--calibrate", str(tmp_path / "data"), "--flip-average"]
    assert main(argv) == 0
    assert json.loads((out / "model_card.json").read_text())["architecture"]["flip_average"] is True
    assert load_checkpoint(out / "range_net.pt")[0].config.flip_average
    images = np.random.default_rng(2).integers(0, 256, (1, 48, 64, 3), dtype=np.uint8)
    onnx = RangeEstimator(out).probabilities(images)
    np.testing.assert_allclose(onnx, RangeEstimator(out, backend="torch").probabilities(images), atol=1e-4)
    np.testing.assert_allclose(RangeEstimator(out).probabilities(images[:, :, ::-1]), onnx[..., ::-1], atol=1e-4)


def test_export_into_the_training_run_is_refused_and_the_run_kept(tmp_path, capsys):
    ckpt, _ = _checkpoint_and_dataset(tmp_path, seed=2)
    assert main(["export-model", str(ckpt), "--out", str(ckpt.parent)]) == 2
    assert "would replace or lie inside the input" in capsys.readouterr().err
    assert ckpt.exists()

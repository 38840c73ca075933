"""`reefmap train --init MODEL --data REAL_DIR`: fine-tuning the shipped network on real frames with holes."""

import json

import torch

from reefmap.cli import main
from reefmap.ranging.network.infer import SHIPPED_MODEL_DIR, load_torch_model
from tests.io.test_real_frames import write_real_folder


def test_finetuning_starts_from_the_model_and_keeps_its_architecture(tmp_path):
    data = write_real_folder(tmp_path / "real", ["0000", "0001", "0002"])
    out = tmp_path / "ft"
    args = ["train", "--init", str(SHIPPED_MODEL_DIR), "--data", str(data), "--frames", "0000-0001"]
    assert main([*args, "--out", str(out), "--epochs", "2", "--no-progress"]) == 0
    tuned = load_torch_model(out / "best.pt")
    shipped = load_torch_model(SHIPPED_MODEL_DIR / "range_net.pt")
    assert tuned.config.widths == shipped.config.widths and not tuned.config.flip_average
    pairs = zip(tuned.state_dict().values(), shipped.state_dict().values(), strict=True)
    assert any(not torch.equal(a, b) for a, b in pairs)
    summary = json.loads((out / "training.json").read_text())["summary"]
    assert summary["train_frames"] == 2 and summary["epochs_run"] == 2
    # the last weights are kept: best.pt is the second epoch's
    assert torch.load(out / "best.pt", weights_only=True)["epoch"] == 2


def test_finetuning_errors_are_one_line(tmp_path, capsys):
    real = write_real_folder(tmp_path / "real", ["0000"])
    sim = tmp_path / "sim"
    sim.mkdir()
    (sim / "frames.csv").write_text("frame,terrain_seed\n")
    base = ["train", "--init", str(SHIPPED_MODEL_DIR), "--out", str(tmp_path / "o"), "--no-progress"]
    assert main([*base, "--data", str(real), "--data", str(sim)]) != 0
    assert "not both" in capsys.readouterr().err
    assert main([*base, "--data", str(real), "--frames", "0007-0009"]) != 0
    assert "no frame in the selection" in capsys.readouterr().err
    assert main([*base[:2], str(tmp_path / "nothing"), *base[3:], "--data", str(real)]) != 0
    assert "model file not found" in capsys.readouterr().err


def test_frames_needs_real_folders(tmp_path, capsys):
    sim = tmp_path / "sim"
    sim.mkdir()
    assert main(["train", "--data", str(sim), "--frames", "0000", "--out", str(tmp_path / "o")]) != 0
    assert "--frames selects frames of real-frame folders" in capsys.readouterr().err

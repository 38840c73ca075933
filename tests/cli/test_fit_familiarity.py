import csv
import json
from dataclasses import asdict

import numpy as np
import pytest
import torch

from reefmap.cli import main
from reefmap.geometry.camera import PinholeCamera
from reefmap.io.camera_info import write_camera_info_yaml
from reefmap.io.dataset import write_png
from reefmap.ranging.network.infer import RangeEstimator, load_checkpoint
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from reefmap.ranging.network.train import split_of_terrain


def _dataset(root, seed, fov_deg=None):
    """Nine 64x48 frames on terrains of every split; with `fov_deg`, each frame's own field of view."""
    seeds = {split: [s for s in range(2000) if split_of_terrain(s) == split][:3] for split in ("train", "val", "test")}
    terrains = [s for split in ("train", "val", "test") for s in seeds[split]]
    rng = np.random.default_rng(seed)
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    write_camera_info_yaml(PinholeCamera.from_fov(64, 48, 80.0), root / "camera_info.yaml")
    with open(root / "frames.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["index", "terrain_index", "terrain_seed", "horizontal_fov_deg"])
        for k, terrain in enumerate(terrains):
            image = rng.integers(40, 220, (48, 64, 3), dtype=np.uint8)
            labels = np.repeat(np.array([3, 2, 1, 0], np.uint8), 12)[:, None].repeat(64, axis=1)
            write_png(root / "images" / f"{k:06d}.png", image)
            write_png(root / "labels" / f"{k:06d}.png", labels)
            writer.writerow([k, k, terrain, "" if fov_deg is None else fov_deg[k % len(fov_deg)]])


@pytest.fixture
def folders(tmp_path):
    torch.manual_seed(0)
    net = RangeNet(ERFNetConfig(widths=(4, 8, 8, 16), position_input=True, frame_size_px=(64, 48)))
    ckpt = tmp_path / "run" / "best.pt"
    ckpt.parent.mkdir()
    torch.save({"model": net.state_dict(), "config": asdict(net.config), "epoch": 1}, ckpt)
    _dataset(tmp_path / "reference", 0)
    _dataset(tmp_path / "wide", 1, fov_deg=[40.0, 60.0, 100.0])
    model = tmp_path / "model"
    assert main(["export-model", str(ckpt), "--out", str(model), "--calibrate", str(tmp_path / "reference")]) == 0
    return tmp_path, model


def test_fit_familiarity_writes_the_folder_with_it(folders, capsys):
    root, model = folders
    before = load_checkpoint(model / "range_net.pt")[1]
    out = root / "familiar"
    args = ["fit-familiarity", str(model), "--reference", str(root / "reference"), "--wide", str(root / "wide")]
    assert main([*args, "--out", str(out)]) == 0
    assert "reefmap fit-familiarity: onset" in capsys.readouterr().out
    card = json.loads((out / "model_card.json").read_text())
    record = card["familiarity"]
    assert set(record["sets"]) == {"held_out", "held_out_cast", "held_out_grey_world", "wide", "wide_cast"}
    assert record["sets"]["held_out"]["frames"] == 6 and record["reference_frames"] == 3
    assert record["training_focal_px"] == pytest.approx(PinholeCamera.from_fov(64, 48, 80.0).fx_px)
    text = (out / "MODEL_CARD.md").read_text()
    assert "## Familiarity" in text and "- none:" not in text and "reference frames" in text
    after = load_checkpoint(out / "range_net.pt")[1]
    # the temperature and the bias stay; the familiarity is the one in the card
    assert (after.inverse_temperature, after.class_bias) == (before.inverse_temperature, before.class_bias)
    assert after.familiarity.onset == pytest.approx(record["onset"])
    images = np.random.default_rng(2).integers(0, 256, (2, 48, 64, 3), dtype=np.uint8)
    p_onnx, d_onnx = RangeEstimator(out).probabilities_and_distance(images)
    p_torch, d_torch = RangeEstimator(out, backend="torch").probabilities_and_distance(images)
    np.testing.assert_allclose(d_onnx, d_torch, rtol=1e-4)
    np.testing.assert_allclose(p_onnx, p_torch, atol=1e-4)
    # in place: the folder is replaced as a whole
    assert main([*args, "--out", str(model)]) == 0
    assert json.loads((model / "model_card.json").read_text())["familiarity"]["onset"] == record["onset"]


def test_fit_familiarity_refuses_an_output_inside_a_dataset_and_a_missing_model(folders, capsys):
    root, model = folders
    args = ["--reference", str(root / "reference"), "--wide", str(root / "wide")]
    assert main(["fit-familiarity", str(model), *args, "--out", str(root / "wide" / "m")]) == 2
    assert "would replace or lie inside the input" in capsys.readouterr().err
    assert main(["fit-familiarity", str(root / "none"), *args, "--out", str(root / "m")]) == 2
    assert "model file not found" in capsys.readouterr().err
    assert not (root / "m").exists()

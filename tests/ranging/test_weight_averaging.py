"""Averaging the weights of the last epochs: the arithmetic, and a run that averages, resumes and exports."""

import json
from dataclasses import asdict

import pytest
import torch

from reefmap.ranging.infer import load_torch_model
from reefmap.ranging.model import ERFNetConfig
from reefmap.ranging.train import SplitArrays, TrainConfig, train
from reefmap.ranging.weight_averaging import fold_into_average
from tests.ranging.test_training_and_inference import _tiny_frames


def _states(n):
    gen = torch.Generator().manual_seed(0)
    return [
        {"w": torch.randn(3, 2, generator=gen), "h": torch.randn(4, generator=gen).half(), "steps": torch.tensor(k)}
        for k in range(n)
    ]


def test_folding_one_state_at_a_time_gives_the_mean():
    states = _states(5)
    kept = [{k: v.clone() for k, v in s.items()} for s in states]
    average = None
    for count, state in enumerate(states, start=1):
        average = fold_into_average(average, state, count)
    torch.testing.assert_close(average["w"], torch.stack([s["w"] for s in states]).mean(0))
    torch.testing.assert_close(average["h"], torch.stack([s["h"].float() for s in states]).mean(0).half())
    assert average["h"].dtype == torch.float16
    assert int(average["steps"]) == 4  # integer buffers: the newest
    for state, copy in zip(states, kept, strict=True):  # inputs untouched
        for key in state:
            assert torch.equal(state[key], copy[key])
    first = fold_into_average(None, states[0], 1)
    first["w"] += 1
    assert not torch.equal(first["w"], states[0]["w"])  # a copy, not an alias


def test_folding_rejects_bad_counts_and_mismatched_states():
    a, b = _states(2)
    with pytest.raises(ValueError, match="count"):
        fold_into_average(None, a, 0)
    with pytest.raises(ValueError, match="keys"):
        fold_into_average(a, {"w": b["w"]}, 2)
    with pytest.raises(ValueError, match="w is"):
        fold_into_average(a, {**b, "w": torch.zeros(2, 3)}, 2)
    with pytest.raises(ValueError, match="average_from_epoch"):
        TrainConfig(average_from_epoch=-1)


def test_a_run_averages_its_last_epochs_across_a_resume_and_exports(tmp_path):
    images, labels = _tiny_frames(count=4)
    split = SplitArrays(images, labels, [0] * len(images))
    val = SplitArrays(images[:2], labels[:2], [1, 1])
    cfg = TrainConfig(
        model=ERFNetConfig(widths=(8, 16, 32, 64)),
        epochs=2,
        batch_size=2,
        crop_width_px=64,
        crop_height_px=48,
        learning_rate=3e-3,
        average_from_epoch=2,
    )
    after = []
    for epochs in (2, 3):  # the second call resumes from last.pt
        train(
            split, val, tmp_path, TrainConfig(**{**asdict(cfg), "model": cfg.model, "epochs": epochs}), progress=False
        )
        after.append(torch.load(tmp_path / "last.pt", weights_only=False)["model"])
    saved = torch.load(tmp_path / "averaged.pt", weights_only=False)
    assert saved["averaged_epochs"] == [2, 3]
    for key, value in saved["model"].items():
        if value.is_floating_point():
            torch.testing.assert_close(value, (after[0][key] + after[1][key]) / 2)
    summary = json.loads((tmp_path / "training.json").read_text())["summary"]
    assert summary["averaged_epochs"] == [2, 3]
    assert summary["averaged_val_mean_iou"] == pytest.approx(saved["val"]["mean_iou"])
    model = load_torch_model(tmp_path / "averaged.pt")  # what `reefmap export-model` reads
    loaded = model.state_dict()
    for key, value in saved["model"].items():
        torch.testing.assert_close(loaded[key], value)


def test_no_average_without_the_option(tmp_path):
    images, labels = _tiny_frames(count=4)
    split = SplitArrays(images, labels, [0] * len(images))
    cfg = TrainConfig(
        model=ERFNetConfig(widths=(8, 16, 32, 64)), epochs=1, batch_size=2, crop_width_px=64, crop_height_px=48
    )
    summary = train(split, SplitArrays(images[:2], labels[:2], [1, 1]), tmp_path, cfg, progress=False)
    assert not (tmp_path / "averaged.pt").exists() and "averaged_epochs" not in summary

"""The budget-fitted learning-rate schedule and the weight average of `reefmap.ranging.network.train`."""

import json

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from reefmap.ranging.network.model import ERFNetConfig
from reefmap.ranging.network.train import TrainConfig, WeightAverage, budget_epochs, scheduled_learning_rate
from tests.ranging.network.test_training_and_inference import _tiny_frames, _train_tiny


def test_the_schedule_of_the_full_run_is_the_step_decay():
    cfg = TrainConfig(epochs=32, lr_step_epochs=11, lr_gamma=0.3, learning_rate=1e-3)
    rates = [scheduled_learning_rate(cfg, e, 32) for e in range(32)]
    expected = [1e-3 * 0.3 ** (e // 11) for e in range(32)]
    np.testing.assert_allclose(rates, expected)


def test_a_shorter_run_cuts_the_rate_at_the_same_shares():
    cfg = TrainConfig(epochs=32, lr_step_epochs=11, lr_gamma=0.3, learning_rate=1e-3)
    # 16 planned epochs: the cuts of epochs 11 and 22 come at 5.5 and 11, i.e. from epochs 6 and 11 on
    rates = [scheduled_learning_rate(cfg, e, 16) for e in range(16)]
    assert rates.count(1e-3) == 6 and rates[6] == pytest.approx(3e-4) and rates[11] == pytest.approx(9e-5)


@given(st.integers(1, 60), st.integers(0, 60), st.floats(0.0, 200.0), st.floats(0.01, 100.0))
def test_budget_epochs_lie_between_the_done_and_the_configured(epochs, done, elapsed, minutes):
    cfg = TrainConfig(epochs=epochs, max_minutes=72.0)
    done = min(done, epochs)
    planned = budget_epochs(cfg, done, elapsed, minutes)
    assert max(done, 1) <= planned <= epochs
    more = int(np.floor(max(72.0 - elapsed, 0.0) / minutes + 1e-9))
    if max(done, 1) <= done + more <= epochs:
        assert planned == done + more


def test_one_slow_epoch_does_not_shrink_the_plan():
    cfg = TrainConfig(epochs=32, max_minutes=60.0)
    # a first epoch of 10 min (setup, a stalled machine), then 3 min each: 44 min are left after three epochs,
    # 14 more of the typical 3 min; the mean (5.3 min) would have planned 11 in all
    assert budget_epochs(cfg, 3, 16.0, float(np.median([10.0, 3.0, 3.0]))) == 17
    assert budget_epochs(cfg, 3, 70.0, 3.0) == 3  # past the budget: what is done
    assert budget_epochs(cfg, 0, 0.0, 1.0) == 32 and budget_epochs(cfg, 2, 1.0, float("nan")) == 32


def test_weight_average_follows_the_warmed_up_exponential_average():
    net = torch.nn.BatchNorm1d(1)
    average = WeightAverage(net, decay=0.5)
    expected = net.weight.detach().clone()
    for t, value in enumerate([2.0, 4.0, 8.0]):
        with torch.no_grad():
            net.weight.fill_(value)
        net.num_batches_tracked.fill_(t + 1)
        decay = min(0.5, (1 + t) / (10 + t))
        expected = decay * expected + (1 - decay) * value
        average.update(net)
        np.testing.assert_allclose(average.model.weight.detach().numpy(), expected.numpy(), rtol=1e-6)
        # integer buffers are copied, not averaged
        assert int(average.model.num_batches_tracked) == t + 1
    assert not any(p.requires_grad for p in average.model.parameters())


def test_a_budget_too_small_for_the_schedule_shortens_the_run(tmp_path):
    images, labels = _tiny_frames(count=4)
    model = ERFNetConfig(widths=(4, 8, 8, 8), blocks_per_stage=(0, 1, 1, 1))
    envelope = {"altitude_m": [0.5, 2.5], "camera_pitch_down_deg": [-3.0, 40.0], "horizontal_fov_deg": [40.0, 95.5]}
    _train_tiny(
        images,
        labels,
        tmp_path,
        model,
        data_record={"camera_envelope": envelope},
        epochs=5,
        max_minutes=1e-6,
        fit_schedule_to_budget=True,
    )
    summary = json.loads((tmp_path / "training.json").read_text())["summary"]
    # one epoch passes any budget this small: the plan shrinks to it and the run stops there
    assert summary["epochs_run"] == 1 and summary["planned_epochs"] == 1
    # what the command knows of the data is kept with the summary (the model card's training envelope)
    assert summary["camera_envelope"] == envelope
    # the same command again resumes with the clock on record, which has spent the budget: no epoch more, with
    # or without the budget plan
    for fit in (True, False):
        _train_tiny(images, labels, tmp_path, model, epochs=5, max_minutes=1e-6, fit_schedule_to_budget=fit)
        summary = json.loads((tmp_path / "training.json").read_text())["summary"]
        assert summary["epochs_run"] == 1, fit


def test_best_checkpoint_holds_the_average_with_ema(tmp_path):
    images, labels = _tiny_frames(count=4)
    model = ERFNetConfig(widths=(4, 8, 8, 8), blocks_per_stage=(0, 1, 1, 1))
    _train_tiny(images, labels, tmp_path, model, epochs=2, ema_decay=0.9)
    best = torch.load(tmp_path / "best.pt", weights_only=True)["model"]
    last = torch.load(tmp_path / "last.pt", weights_only=True)
    assert "average" in last and last["average"]["updates"] == 2 * (len(images) // 2)
    key = next(k for k in best if k.endswith("weight"))
    # the raw weights moved on; best.pt is one of the averages (the last one when the last epoch was best)
    assert not torch.equal(best[key], last["model"][key])
    # resuming the finished run with the average on works; without it the checkpoint still loads
    _train_tiny(images, labels, tmp_path, model, epochs=2, ema_decay=0.9)


@pytest.mark.parametrize("value", [-0.1, 1.0, float("nan")])
def test_ema_decay_must_lie_in_zero_one(value):
    with pytest.raises(ValueError, match="ema_decay"):
        TrainConfig(ema_decay=value)


def test_a_label_beyond_the_classes_is_refused():
    from reefmap.ranging.network.train import median_frequency_weights

    with pytest.raises(ValueError, match="label 4 outside the 4 classes"):
        median_frequency_weights(np.array([0, 1, 4], dtype=np.uint8), 4)

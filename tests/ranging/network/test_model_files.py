"""Model files and training checkpoints: nothing in them runs, a kill while saving never breaks a run, and a
resumed run is the uninterrupted one."""

import pathlib
from dataclasses import asdict

import numpy as np
import pytest
import torch

from reefmap.cli import main
from reefmap.ranging.network.infer import RangeEstimator, load_checkpoint
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from tests.ranging.network.model_folder import write_model_folder
from tests.ranging.network.test_training_and_inference import _tiny_frames, _train_tiny

SMALL = ERFNetConfig(widths=(4, 8, 8, 8), blocks_per_stage=(0, 1, 1, 1))


class _Payload:
    """Unpickling this creates the marker file: what a crafted model file would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def _with_payload(path, marker):
    state = torch.load(path, weights_only=True)
    state["payload"] = _Payload(marker)
    torch.save(state, path)


def test_a_model_file_with_a_payload_is_refused_and_nothing_runs(tmp_path):
    folder = write_model_folder(RangeNet(ERFNetConfig(frame_size_px=(64, 48))), tmp_path / "model", 64, 48)
    marker = tmp_path / "pwned"
    _with_payload(folder / "range_net.pt", marker)
    with pytest.raises(ValueError, match=r"range_net\.pt: corrupt or incompatible model file"):
        RangeEstimator(folder, backend="torch")
    assert not marker.exists()


@pytest.mark.parametrize("saved", [[1, 2, 3], {"model": {}}, {"config": {}}, torch.zeros(3)])
def test_a_model_file_without_a_network_in_it_is_refused_naming_it(tmp_path, saved):
    from reefmap.ranging.network.infer import load_checkpoint

    path = tmp_path / "range_net.pt"
    torch.save(saved, path)
    with pytest.raises(ValueError, match=r"range_net\.pt: corrupt or incompatible model file"):
        load_checkpoint(path)


def test_export_model_refuses_a_checkpoint_with_a_payload(tmp_path, capsys):
    net = RangeNet(ERFNetConfig(position_input=True, frame_size_px=(64, 48)))
    ckpt = tmp_path / "best.pt"
    torch.save({"model": net.state_dict(), "config": asdict(net.config), "epoch": 1}, ckpt)
    marker = tmp_path / "pwned"
    _with_payload(ckpt, marker)
    assert main(["export-model", str(ckpt), "--out", str(tmp_path / "model")]) == 2
    assert "best.pt: corrupt or incompatible model file" in capsys.readouterr().err
    assert not marker.exists() and not (tmp_path / "model").exists()


def test_a_resumed_run_refuses_a_last_checkpoint_with_a_payload(tmp_path):
    images, labels = _tiny_frames(count=4)
    _train_tiny(images, labels, tmp_path, SMALL, epochs=1)
    marker = tmp_path / "pwned"
    _with_payload(tmp_path / "last.pt", marker)
    with pytest.raises(ValueError, match=r"last\.pt: unreadable or unsafe checkpoint"):
        _train_tiny(images, labels, tmp_path, SMALL, epochs=2)
    assert not marker.exists()


def test_earlier_checkpoints_load_and_a_retired_option_that_is_on_is_named(tmp_path):
    net = RangeNet(ERFNetConfig(frame_size_px=(64, 48)))
    config = {**asdict(net.config), "tilt_input": False, "intrinsics_px": [0.0, 0.0, 0.0, 0.0]}
    torch.save({"model": net.state_dict(), "config": config}, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt")[0].config == net.config
    torch.save({"model": net.state_dict(), "config": {**config, "tilt_input": True}}, tmp_path / "tilt.pt")
    with pytest.raises(ValueError, match="tilt_input=True is no longer supported"):
        load_checkpoint(tmp_path / "tilt.pt")
    shipped = RangeEstimator(backend="torch")  # the shipped weights, written before these checks
    assert shipped.probabilities(np.zeros((384, 512, 3), np.uint8)).shape == (1, 4, 384, 512)


def test_a_kill_while_saving_leaves_the_last_checkpoint_whole(tmp_path, monkeypatch):
    """A save that dies half-way (as a killed process would) leaves last.pt as the epoch before wrote it, and
    the next run resumes from it."""
    images, labels = _tiny_frames(count=4)
    _train_tiny(images, labels, tmp_path, SMALL, epochs=1)
    before = (tmp_path / "last.pt").read_bytes()
    real_save = torch.save

    def dying_save(obj, f, *args, **kwargs):
        f.write(b"\x80\x02partial")
        raise KeyboardInterrupt  # stands in for the signal

    monkeypatch.setattr(torch, "save", dying_save)
    with pytest.raises(KeyboardInterrupt):
        _train_tiny(images, labels, tmp_path, SMALL, epochs=2)
    monkeypatch.setattr(torch, "save", real_save)
    assert (tmp_path / "last.pt").read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    _train_tiny(images, labels, tmp_path, SMALL, epochs=2)
    assert torch.load(tmp_path / "last.pt", weights_only=True)["epoch"] == 1


def test_a_resumed_run_is_the_uninterrupted_run(tmp_path):
    images, labels = _tiny_frames(count=4)
    _train_tiny(images, labels, tmp_path / "whole", SMALL, epochs=3)
    _train_tiny(images, labels, tmp_path / "parts", SMALL, epochs=1)
    _train_tiny(images, labels, tmp_path / "parts", SMALL, epochs=3)
    whole = torch.load(tmp_path / "whole" / "last.pt", weights_only=True)
    parts = torch.load(tmp_path / "parts" / "last.pt", weights_only=True)
    for key, value in whole["model"].items():
        torch.testing.assert_close(parts["model"][key], value, rtol=0, atol=0, msg=key)
    assert [r["train_loss"] for r in parts["history"]] == [r["train_loss"] for r in whole["history"]]

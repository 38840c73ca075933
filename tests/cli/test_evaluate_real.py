import json

import numpy as np
import pytest

from reefmap.cli import main
from tests.io.test_real_frames import write_real_folder


def test_evaluate_real_writes_pooled_per_frame_and_twin_scores(tmp_path, capsys):
    data = write_real_folder(tmp_path / "real", ["0000", "0001"])
    assert main(["evaluate", "real", str(data), "--out", str(tmp_path / "out")]) == 0
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    for key in ("pixel_accuracy", "mean_iou", "per_class_iou", "confusion_matrix", "nll", "ece"):
        assert key in metrics
    assert [f["frame"] for f in metrics["frames"]] == ["0000", "0001"]
    assert all(f["feature_distance"] > 0 for f in metrics["frames"])  # the shipped model has a familiarity
    # 2 m everywhere but the corner hole: each frame's valid pixels are all of the mid class
    cm = np.array(metrics["confusion_matrix"])
    assert cm.sum() == sum(f["valid_pixels"] for f in metrics["frames"]) and cm.sum(axis=1)[1] == cm.sum()
    assert 0.0 <= metrics["grey_world"]["mean_abs_accuracy_gap"] <= 1.0
    assert metrics["frames_scored"] == 2 and metrics["skipped_by_reason"] == {}
    assert (tmp_path / "out" / "frames" / "0000.png").stat().st_size > 0
    assert "reefmap evaluate real: 2 frames" in capsys.readouterr().out


def test_evaluate_real_without_a_usable_frame_fails_with_the_reasons(tmp_path, capsys):
    data = write_real_folder(tmp_path / "real", ["0000"], depths={"depth_0000": np.ones((3, 3), np.float32)})
    assert main(["evaluate", "real", str(data), "--out", str(tmp_path / "out"), "--no-figures"]) != 0
    assert "no usable frame (1 depth and image sizes differ)" in capsys.readouterr().err


@pytest.mark.parametrize("missing", ["frames.csv", "depth_m.npz"])
def test_evaluate_real_names_a_missing_file(tmp_path, capsys, missing):
    data = write_real_folder(tmp_path / "real", ["0000"])
    (data / missing).unlink()
    assert main(["evaluate", "real", str(data), "--out", str(tmp_path / "out")]) != 0
    assert missing in capsys.readouterr().err

"""The image-degradation experiment: sweep bookkeeping, consistency with plain evaluation, the command."""

import json

import numpy as np
import pytest
import torch

from reefmap.cli import main
from reefmap.ranging.network.evaluate import BLUR_KERNELS, NOISE_LEVELS, degradation_sweep, evaluate_estimator
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.ranging.network.model import ERFNetConfig, RangeNet
from tests.cli.test_export_model import _dataset
from tests.ranging.network.model_folder import write_model_folder


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    torch.manual_seed(0)
    net = RangeNet(ERFNetConfig(widths=(8, 16, 32), blocks_per_stage=(0, 1, 1), frame_size_px=(64, 48))).eval()
    return write_model_folder(net, tmp_path_factory.mktemp("model"), 64, 48)


def test_sweep_levels_and_the_clean_level_agree_with_evaluation(tiny_model):
    estimator = RangeEstimator(tiny_model)
    rng = np.random.default_rng(1)
    images = rng.integers(0, 256, (3, 48, 64, 3), dtype=np.uint8)
    labels = rng.integers(0, 4, (3, 48, 64), dtype=np.uint8)
    result = degradation_sweep(estimator, images, labels=labels)
    assert result["noise"]["levels"] == list(NOISE_LEVELS) and result["blur"]["levels"] == list(BLUR_KERNELS)
    clean_var = float(np.mean([estimator.estimate(f[None])[2].mean() for f in images]))
    clean_accuracy = evaluate_estimator(estimator, images, labels)["pixel_accuracy"]
    for sweep in (result["noise"], result["blur"]):
        assert len(sweep["mean_var_m2"]) == len(sweep["pixel_accuracy"]) == 6
        assert -1.0 <= sweep["spearman"] <= 1.0
        assert all(0.0 <= v <= 2.25 + 1e-6 for v in sweep["mean_var_m2"])  # class ranges 2..5 m
        # sigma 0 and kernel 1 leave the image as it is
        assert sweep["mean_var_m2"][0] == pytest.approx(clean_var, rel=1e-6)
        assert sweep["pixel_accuracy"][0] == pytest.approx(clean_accuracy)
    assert "pixel_accuracy" not in degradation_sweep(estimator, images[:1])["blur"]
    with pytest.raises(ValueError, match="labels"):
        degradation_sweep(estimator, images, labels=labels[:2])


def test_degradation_command_writes_metrics_and_figure(tiny_model, tmp_path, capsys):
    _dataset(tmp_path / "data")
    out = tmp_path / "deg"
    args = ["experiment", "degradation", "--model", str(tiny_model), "--data", str(tmp_path / "data")]
    assert main([*args, "--split", "all", "--frames", "3", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 3 and set(metrics["blur"]) == {"levels", "mean_var_m2", "spearman", "pixel_accuracy"}
    assert (out / "degradation.png").stat().st_size > 0
    assert "Spearman noise" in capsys.readouterr().out
    assert main([*args, "--split", "test", "--out", str(tmp_path / "none")]) == 2  # no test terrains there
    assert "no test frames" in capsys.readouterr().err

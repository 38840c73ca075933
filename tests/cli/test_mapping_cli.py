import json

import numpy as np
import pytest

from reefmap.cli import main
from reefmap.io.map_archive import load_map_npz


def test_map_a_dataset_then_score_it(tmp_path, capsys):
    data, mapped, scored = tmp_path / "sim2", tmp_path / "map", tmp_path / "eval"
    # 10 frames: the default mode (the posterior sensor) measures from the first frame on
    assert main(["simulate", "scenario", "sim2", "--out", str(data), "--frames", "10", "--no-progress"]) == 0
    assert main(["map", str(data), "--out", str(mapped), "--no-progress"]) == 0
    for name in ("map.npz", "summary.json", "config.yaml", "map_overview.png", "cross_sections.png"):
        assert (mapped / name).stat().st_size > 0, name
    summary = json.loads((mapped / "summary.json").read_text())
    assert summary["frames"] == 10 and summary["frames_skipped"] == 0 and summary["observed_cells"] > 1000
    assert summary["frames_motion_measured"] == 10
    grids, meta = load_map_npz(mapped / "map.npz")
    assert "fused" in grids and meta["first_frame"] == 0 and "sensor" in meta["config"]
    assert main(["evaluate", "map", str(mapped), "--truth", str(data), "--out", str(scored)]) == 0
    metrics = json.loads((scored / "metrics.json").read_text())
    for key in (
        "transect_max_abs_error_m",
        "max_abs_error_m",
        "rmse_m",
        "mae_m",
        "coverage",
        "useful_coverage",
        "bounds_containment",
        "mean_bound_width_m",
        "cross_sections",
    ):
        assert key in metrics, key
    assert metrics["observed_cells"] == summary["observed_cells"]
    assert 0 < metrics["coverage"] <= 1 and np.isfinite(metrics["rmse_m"])
    assert (scored / "truth_map.png").stat().st_size > 0
    assert "transect max |error|" in capsys.readouterr().out


def test_map_and_evaluate_errors_are_one_line(tmp_path, capsys):
    assert main(["map", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing" in err[0]
    assert (
        main(
            [
                "evaluate",
                "map",
                str(tmp_path / "maps"),
                "--truth",
                str(tmp_path / "truth"),
                "--out",
                str(tmp_path / "e"),
            ]
        )
        == 2
    )
    assert "map.npz" in capsys.readouterr().err
    assert main(["experiment", "sim2", "--out", str(tmp_path / "x"), "--variants", "bogus"]) == 2
    assert "bogus" in capsys.readouterr().err


def test_experiment_sim2_writes_metrics_and_figures(tmp_path):
    out = tmp_path / "sim2"
    args = ["experiment", "sim2", "--out", str(out), "--frames", "10", "--variants", "oracle", "--no-progress"]
    assert main(args) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["variants"]) == {"default", "oracle"}
    assert metrics["frames"] == 10 and metrics["experiment"] == "sim2"
    assert metrics["rmse_m"] == metrics["variants"]["default"]["rmse_m"] > 0  # top level = the default row
    for name in ("map_overview.png", "cross_sections.png", "truth_map.png", "config.yaml", "sim_config.yaml"):
        assert (out / name).stat().st_size > 0, name


def test_experiment_reef_maps_the_cast_frames_beside_the_plain_ones(tmp_path, capsys):
    out = tmp_path / "reef"
    args = ["experiment", "reef", "--out", str(out), "--frames", "12", "--variants", "color_cast", "--no-progress"]
    assert main(args) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["experiment"] == "reef" and set(metrics["variants"]) == {"default", "color_cast"}
    plain, cast = metrics["variants"]["default"], metrics["variants"]["color_cast"]
    assert cast["color_cast"] and not plain["color_cast"]
    # the network and the sweep saw other images: another map, scored the same way
    assert cast["observed_cells"] > 0 and cast["observed_cells"] != plain["observed_cells"]
    assert 0 <= cast["useful_coverage"] <= cast["coverage"] <= 1
    assert "useful" in capsys.readouterr().out


def test_experiment_on_several_seeds_summarises_them(tmp_path, capsys):
    out = tmp_path / "seeds"
    # 30 frames (2.4 m flown): the first cells of the transect are seen, inside the flown span
    args = ["experiment", "sim2", "--out", str(out), "--frames", "30", "--variants", "oracle", "--no-progress"]
    assert main([*args, "--seeds", "0,3"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [0, 3] and set(summary["variants"]) == {"default", "oracle"}
    transect = summary["variants"]["oracle"]["transect_max_abs_error_m"]
    per_seed = [json.loads((out / f"seed_{s}" / "metrics.json").read_text()) for s in (0, 3)]
    assert transect["per_seed"] == [m["variants"]["oracle"]["transect_max_abs_error_m"] for m in per_seed]
    assert transect["seeds_scored"] == 2 and transect["min"] <= transect["median"] <= transect["max"]
    assert transect["min"] < transect["max"]  # two terrains, two different maps
    assert len(summary["variants"]["default"]["useful_coverage"]["per_seed"]) == 2
    worst = summary["variants"]["default"]["cross_section_max_abs_error_m"]["per_seed"][0]
    assert worst == max(c["max_abs_error_m"] for c in per_seed[0]["cross_sections"].values())
    assert "median [min, max]" in capsys.readouterr().out
    assert main([*args, "--seeds", "1,1"]) == 2
    assert "distinct seeds" in capsys.readouterr().err
    assert main([*args, "--seeds", "1,x"]) == 2
    assert "comma-separated integers" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: --seed and --seeds exclude each other
        main([*args, "--seed", "1", "--seeds", "1,2"])

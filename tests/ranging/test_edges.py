"""Class edges: the top-edge mask the sensor model measures from, and the edge range error score."""

import json

import numpy as np
import pytest

from reefmap.cli import main
from reefmap.io.dataset import write_frame_files
from reefmap.ranging.bins import RangeBins, labels_from_range
from reefmap.ranging.edges import EDGE_RANGE_CAP_M, edge_range_errors, edge_range_scores, top_edge_mask
from tests.cli.test_export_model import _dataset
from tests.ranging.network.test_degradation import tiny_model  # noqa: F401 (fixture)

FREE = 3


def test_top_edges_end_runs_where_a_farther_class_starts():
    column = np.array([3, 3, 2, 2, 1, 1, 0, 0])[:, None]  # top row first
    np.testing.assert_array_equal(np.nonzero(top_edge_mask(column, FREE)[:, 0])[0], [2, 4, 6])
    # a jump over classes is an edge, unless only adjacent edges are wanted (occlusion boundary)
    jump = np.array([3, 3, 0, 0])[:, None]
    assert top_edge_mask(jump, FREE)[2, 0] and not top_edge_mask(jump, FREE, adjacent_only=True).any()
    # nearer above (an overhanging object) is no edge; the top row never is; free never measures
    assert not top_edge_mask(np.array([0, 1, 2])[:, None], FREE).any()
    assert not top_edge_mask(np.array([[0, 1], [3, 3]]), FREE).any()
    # unknown pixels (negative) neither measure nor make the pixel below them an edge
    assert not top_edge_mask(np.array([-1, 0])[:, None], FREE).any()
    assert not top_edge_mask(np.array([1, -1])[:, None], FREE).any()
    with pytest.raises(ValueError, match="labels"):
        top_edge_mask(np.zeros(4), FREE)


def _receding_floor(rows=40, near_m=1.5, far_m=5.5):
    """One image column of a floor receding toward the top row: range falls linearly from far_m (top) to
    near_m (bottom), so each class edge is crossed once, at a known row."""
    return np.linspace(far_m, near_m, rows)[:, None].repeat(3, axis=1)


def test_true_labels_have_edges_within_a_pixel_of_their_range():
    range_m = _receding_floor()
    errors, classes = edge_range_errors(labels_from_range(range_m), range_m)
    step = (5.5 - 1.5) / 39  # range change per row
    assert sorted(set(classes.tolist())) == [0, 1, 2] and len(errors) == 9  # three edges in three columns
    assert np.all(errors <= 0) and np.all(errors > -step)


def test_edges_drawn_too_late_or_against_open_water_count_their_distance():
    range_m = _receding_floor()
    labels = labels_from_range(range_m)
    shifted = np.roll(labels, -4, axis=0)  # every band ends 4 rows higher: farther than its edge
    shifted[-4:] = 0
    errors, classes = edge_range_errors(shifted, range_m)
    step = (5.5 - 1.5) / 39
    np.testing.assert_allclose(errors, 4 * step + edge_range_errors(labels, range_m)[0], atol=1e-9)
    # a far region drawn into open water (its top edge pixel has no surface): capped, not infinite
    sky = np.full((4, 1), np.inf)
    sky[3:] = 3.5
    errors, classes = edge_range_errors(np.array([[3], [3], [2], [2]]), sky)
    np.testing.assert_allclose(errors, [EDGE_RANGE_CAP_M - 4.0])
    assert classes.tolist() == [2]
    with pytest.raises(ValueError, match="differ"):
        edge_range_errors(labels, range_m[:-1])
    with pytest.raises(ValueError, match="NaN"):
        edge_range_errors(labels, np.full_like(range_m, np.nan))


def test_edge_scores_by_hand():
    errors = np.array([0.1, -0.2, 0.5, 1.0])
    classes = np.array([0, 0, 1, 2])
    scores = edge_range_scores(errors, classes, frames=2, true_edges=6)
    assert scores["count"] == 4 and scores["edges_per_frame"] == 2.0 and scores["true_edges_per_frame"] == 3.0
    assert scores["median_abs_m"] == pytest.approx(0.35) and scores["bias_m"] == pytest.approx(0.35)
    assert scores["within_0_25_m"] == pytest.approx(0.5)
    assert scores["per_edge"]["2"]["count"] == 2 and scores["per_edge"]["2"]["mean_abs_m"] == pytest.approx(0.15)
    assert scores["per_edge"]["4"]["bias_m"] == pytest.approx(1.0)
    empty = edge_range_scores(np.zeros(0), np.zeros(0, int), frames=1, true_edges=0, bins=RangeBins())
    assert empty["count"] == 0 and empty["median_abs_m"] is None
    with pytest.raises(ValueError, match="frames"):
        edge_range_scores(errors, classes[:2], frames=1, true_edges=0)


def test_evaluate_model_scores_edges_where_the_dataset_has_ranges(tiny_model, tmp_path, capsys):  # noqa: F811
    _dataset(tmp_path / "plain")
    out = tmp_path / "plain_eval"
    assert (
        main(
            [
                "evaluate",
                "model",
                str(tiny_model),
                "--data",
                str(tmp_path / "plain"),
                "--split",
                "all",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 4 and "edge_range_error" not in metrics
    rng = np.random.default_rng(0)
    data = tmp_path / "with_ranges"
    range_m = _receding_floor(rows=48).repeat(22, axis=1)[:, :64]
    for k in range(3):
        image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        write_frame_files(data, k, image, labels_from_range(range_m), range_m)
    (data / "frames.csv").write_text("index,terrain_index,terrain_seed\n" + "".join(f"{k},0,5\n" for k in range(3)))
    out = tmp_path / "ranged_eval"
    assert main(["evaluate", "model", str(tiny_model), "--data", str(data), "--split", "all", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    truth = metrics["truth_edge_range_error"]
    assert truth["count"] == 3 * 3 * 64 and truth["true_edges_per_frame"] == 3 * 64
    assert truth["median_abs_m"] < 0.1 and set(truth["per_edge"]) == {"2", "3", "4"}
    edges = metrics["edge_range_error"]
    assert edges["true_edges_per_frame"] == 3 * 64
    assert ("edge range error" in capsys.readouterr().out) == (edges["count"] > 0)

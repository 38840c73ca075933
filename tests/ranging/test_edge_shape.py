"""Edge row gains: how much of the true class edges' shape the predicted edges reproduce."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reefmap.cli import main
from reefmap.ranging.edge_shape import column_edge_rows, edge_row_gains
from tests.cli.test_export_model import _dataset
from tests.ranging.network.test_degradation import tiny_model  # noqa: F401 (fixture)


def _banded(edge_rows: np.ndarray, height: int = 40) -> np.ndarray:
    """(N, H, W) labels, class 1 above the given (N, W) edge rows and class 0 from them down."""
    rows = np.arange(height)[None, :, None]
    return (rows < edge_rows[:, None, :]).astype(np.uint8)


def test_edge_row_is_the_first_row_of_the_near_side_and_speckle_moves_it_one_row():
    labels = _banded(np.array([[10, 25, 39]]))
    np.testing.assert_array_equal(column_edge_rows(labels, 1), [[10, 25, 39]])
    speckled = labels.copy()
    speckled[0, 35, 0] = 1  # a far pixel deep in the near region
    assert column_edge_rows(speckled, 1)[0, 0] == 11
    # a column wholly on one side has no edge row
    whole = np.zeros((1, 40, 2), np.uint8)
    whole[0, :, 1] = 1
    assert np.isnan(column_edge_rows(whole, 1)).all()
    with pytest.raises(ValueError, match="edge_class"):
        column_edge_rows(labels, 0)
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        column_edge_rows(labels[0], 1)


def test_the_truth_itself_has_gain_one_and_straight_bands_gain_zero():
    rng = np.random.default_rng(0)
    shape = 20 + 5 * np.sin(np.linspace(0, 3, 32))[None, :]
    true_rows = np.round(shape + rng.integers(-3, 4, (6, 1))).astype(float)  # bulges; frames shifted
    same = edge_row_gains(true_rows, true_rows)
    assert same["within_frame_gain"] == pytest.approx(1.0) and same["across_frame_gain"] == pytest.approx(1.0)
    assert same["offset_px"] == 0 and same["columns"] == 6 * 32 and same["frames"] == 6
    # straight bands at each frame's mean true row: none of the shape, all of the frame-to-frame motion
    straight = np.repeat(true_rows.mean(axis=1, keepdims=True), 32, axis=1)
    flat = edge_row_gains(straight, true_rows)
    assert flat["within_frame_gain"] == pytest.approx(0.0, abs=1e-12)
    assert flat["across_frame_gain"] == pytest.approx(1.0)
    # drawn 4 rows higher: the same shape, the offset says so
    higher = edge_row_gains(true_rows - 4, true_rows)
    assert higher["within_frame_gain"] == pytest.approx(1.0) and higher["offset_px"] == pytest.approx(-4.0)
    assert higher["true_within_frame_sd_px"] == pytest.approx((true_rows - true_rows.mean(1, keepdims=True)).std())


@settings(max_examples=40, deadline=None)
@given(
    gain=st.floats(-2.0, 2.0),
    frame_gain=st.floats(-2.0, 2.0),
    seed=st.integers(0, 2**16),
)
def test_gains_recover_a_linear_response_of_shape_and_frame_motion(gain, frame_gain, seed):
    """Predicted rows = a frame term frame_gain * (frame's mean true row) + gain * (the true shape) + c."""
    rng = np.random.default_rng(seed)
    true_rows = rng.uniform(5, 35, (5, 16))
    true_rows[rng.random(true_rows.shape) < 0.1] = np.nan  # columns without an edge are left out
    mean = np.nanmean(true_rows, axis=1, keepdims=True)
    predicted = 7.0 + frame_gain * mean + gain * (true_rows - mean)
    scores = edge_row_gains(predicted, true_rows)
    assert scores["within_frame_gain"] == pytest.approx(gain, abs=1e-9)
    assert scores["across_frame_gain"] == pytest.approx(frame_gain, abs=1e-9)


def test_no_usable_columns_or_no_variation_give_none_and_bad_shapes_an_error():
    empty = edge_row_gains(np.full((2, 3), np.nan), np.full((2, 3), np.nan))
    assert empty["frames"] == 0 and empty["within_frame_gain"] is None and empty["offset_px"] is None
    level = np.full((1, 8), 12.0)  # one frame, a straight true edge: nothing to follow
    scores = edge_row_gains(level + 1, level)
    assert scores["within_frame_gain"] is None and scores["across_frame_gain"] is None
    assert scores["offset_px"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="differ"):
        edge_row_gains(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="differ"):
        edge_row_gains(np.zeros(3), np.zeros(3))


def test_evaluate_model_reports_edge_row_gains(tiny_model, tmp_path, capsys):  # noqa: F811
    _dataset(tmp_path / "data")
    out = tmp_path / "eval"
    args = ["evaluate", "model", str(tiny_model), "--data", str(tmp_path / "data"), "--split", "all"]
    assert main([*args, "--out", str(out)]) == 0
    gains = json.loads((out / "metrics.json").read_text())["edge_row_gain"]
    assert set(gains) == {"2", "3", "4"}
    assert all(set(g) >= {"within_frame_gain", "across_frame_gain", "offset_px", "columns"} for g in gains.values())
    assert "edge row gain at the 2 / 3 / 4 m edges" in capsys.readouterr().out


def test_a_perfect_classifier_has_gain_one_in_evaluate(tmp_path):
    """The truth scored against itself through evaluate_estimator: every edge that varies has gain 1."""
    from reefmap.ranging.network.evaluate import evaluate_estimator

    class Oracle:
        """Probabilities that are the labels' one-hot (the estimator interface evaluate_estimator uses)."""

        num_classes = 4

        def __init__(self, labels):
            from reefmap.ranging.bins import RangeBins

            self.bins = RangeBins()
            self._labels = labels
            self._next = 0

        def probabilities(self, images, down=None):
            labels = self._labels[self._next : self._next + len(images)]
            self._next += len(images)
            return np.moveaxis(np.eye(4, dtype=np.float32)[labels], -1, 1)

    rng = np.random.default_rng(3)
    bulge = 18 + 6 * np.sin(np.linspace(0, 2 * np.pi, 24))
    near_rows = np.round(bulge[None, :] + rng.integers(-4, 5, (5, 1))).astype(int)
    rows = np.arange(40)[None, :, None]
    labels = np.where(rows >= near_rows[:, None, :], 0, np.where(rows >= near_rows[:, None, :] - 6, 1, 3))
    labels = labels.astype(np.uint8)
    images = np.zeros((*labels.shape, 3), np.uint8)
    scores = evaluate_estimator(Oracle(labels), images, labels, batch=2)
    assert scores["edge_row_gain"]["2"]["within_frame_gain"] == pytest.approx(1.0)
    assert scores["edge_row_gain"]["3"]["within_frame_gain"] == pytest.approx(1.0)
    # no far (3-4 m) class here: the 4 m edge's rows are the 3 m edge's
    assert scores["edge_row_gain"]["4"]["offset_px"] == 0

import numpy as np
import pytest

from reefmap.ranging.measured import IGNORE_LABEL
from reefmap.ranging.network.labelled_scores import LabelledScores


def one_hot(classes, c=4, p=0.9):
    probs = np.full((c, *classes.shape), (1 - p) / (c - 1))
    np.put_along_axis(probs, classes[None], p, axis=0)
    return probs


def test_scores_by_hand_with_holes_left_out():
    truth = np.array([[0, 0, 1, 1], [2, 2, 3, IGNORE_LABEL]], np.uint8)
    predicted = np.array([[0, 1, 1, 1], [2, 0, 3, 0]])
    scores = LabelledScores(4, calibration_stride=1)
    frame = scores.add(one_hot(predicted)[None], truth[None], ["a"])[0]
    assert frame["valid_pixels"] == 7
    assert frame["pixel_accuracy"] == pytest.approx(5 / 7)
    result = scores.result()
    # IoU: class 0 1/3 (tp 1, union 3), 1 2/3, 2 1/2, 3 1
    assert result["per_class_iou"] == pytest.approx([1 / 3, 2 / 3, 1 / 2, 1.0])
    assert result["mean_iou"] == pytest.approx((1 / 3 + 2 / 3 + 1 / 2 + 1) / 4)
    assert result["nll"] == pytest.approx((5 * -np.log(0.9) + 2 * -np.log(0.1 / 3)) / 7)
    # every pixel's confidence is 0.9, 5 of 7 right: ECE |5/7 - 0.9|
    assert result["ece"] == pytest.approx(abs(5 / 7 - 0.9))
    assert result["frames"] == [frame]


def test_a_frame_without_valid_pixels_scores_none_and_an_empty_set_raises():
    scores = LabelledScores(4)
    holes = np.full((1, 2, 2), IGNORE_LABEL, np.uint8)
    frame = scores.add(one_hot(np.zeros((2, 2), int))[None], holes, ["x"])[0]
    assert frame["pixel_accuracy"] is None and frame["valid_pixels"] == 0
    with pytest.raises(ValueError, match="no valid pixel"):
        scores.result()


def test_bad_batches_are_refused():
    scores = LabelledScores(4)
    with pytest.raises(ValueError, match=r"LabelledScores\.add"):
        scores.add(np.zeros((1, 3, 2, 2)), np.zeros((1, 2, 2), np.uint8), ["a"])
    with pytest.raises(ValueError, match="labels must be"):
        scores.add(one_hot(np.zeros((2, 2), int))[None], np.full((1, 2, 2), 7, np.uint8), ["a"])

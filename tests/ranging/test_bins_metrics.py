import numpy as np
import pytest

from reefmap.ranging.bins import RangeBins, labels_from_range, range_moments
from reefmap.ranging.metrics import calibration, confusion_matrix, segmentation_scores


def test_labels_from_range_follow_the_bins():
    r = np.array([0.2, 0.45, 1.99, 2.0, 2.5, 3.0, 3.99, 4.0, 10.0, np.inf, np.nan])
    np.testing.assert_array_equal(labels_from_range(r), [0, 0, 0, 1, 1, 2, 2, 3, 3, 3, 3])
    with pytest.raises(ValueError, match="non-negative"):
        labels_from_range(np.array([-1.0]))


def test_range_moments_paper_example():
    p = np.array([0.5, 0.0, 0.0, 0.5]).reshape(4, 1, 1)
    mu, var = range_moments(p)
    assert mu[0, 0] == pytest.approx(3.5) and var[0, 0] == pytest.approx(2.25)
    mu, var = range_moments(np.eye(4)[:, 1].reshape(4, 1))
    assert mu[0] == pytest.approx(3.0) and var[0] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="classes"):
        range_moments(np.ones((3, 2)))
    with pytest.raises(ValueError, match="edges_m"):
        RangeBins(edges_m=(3.0, 2.0))


def test_confusion_matrix_and_scores_by_hand():
    truth = np.array([0, 0, 0, 1, 1, 2, 2, 2, 3, 3])
    pred = np.array([0, 0, 1, 1, 1, 2, 0, 2, 3, 2])
    cm = confusion_matrix(truth, pred, 4)
    np.testing.assert_array_equal(cm, [[2, 1, 0, 0], [0, 2, 0, 0], [1, 0, 2, 0], [0, 0, 1, 1]])
    s = segmentation_scores(cm)
    assert s["pixel_accuracy"] == pytest.approx(7 / 10)
    assert s["mean_class_accuracy"] == pytest.approx(np.mean([2 / 3, 1.0, 2 / 3, 0.5]))
    # IoU_c = tp / (true_c + pred_c - tp)
    expected_iou = [2 / (3 + 3 - 2), 2 / (2 + 3 - 2), 2 / (3 + 3 - 2), 1 / (2 + 1 - 1)]
    np.testing.assert_allclose(s["per_class_iou"], expected_iou)
    assert s["mean_iou"] == pytest.approx(np.mean(expected_iou))
    with pytest.raises(ValueError, match="class indices"):
        confusion_matrix([5], [0], 4)


def test_calibration_of_perfect_and_uniform_predictions():
    labels = np.array([0, 1, 2, 3])
    perfect = np.eye(4)
    assert calibration(perfect, labels)["nll"] == pytest.approx(0.0, abs=1e-9)
    assert calibration(perfect, labels)["ece"] == pytest.approx(0.0)
    uniform = np.full((4, 4), 0.25)
    c = calibration(uniform, labels)
    assert c["nll"] == pytest.approx(np.log(4))
    assert c["ece"] == pytest.approx(0.0, abs=1e-9)  # confidence 0.25 with accuracy 0.25 (argmax picks class 0)

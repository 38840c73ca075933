import numpy as np
import pytest

from reefmap.ranging.bins import RangeBins
from reefmap.ranging.measured import IGNORE_LABEL, labels_with_holes
from reefmap.ranging.white_balance import grey_world


def test_holes_and_their_rims_are_ignored():
    r = np.full((9, 9), 2.5)
    r[4, 4] = np.nan
    r[0, 8] = 7.0  # measured free space is a class, not a hole
    labels = labels_with_holes(r, RangeBins(), margin_px=2)
    ignored = np.argwhere(labels == IGNORE_LABEL)
    # the diamond of radius 2 around the hole: 13 pixels
    assert len(ignored) == 13 and np.all(np.abs(ignored - 4).sum(axis=1) <= 2)
    assert labels[0, 8] == RangeBins().free_class
    assert labels[0, 0] == 1  # 2.5 m: the mid class of the bins (2, 3 and 4 m edges)
    assert np.count_nonzero(labels_with_holes(r, margin_px=0) == IGNORE_LABEL) == 1


def test_measured_label_errors():
    with pytest.raises(ValueError, match="negative"):
        labels_with_holes(np.full((3, 3), -1.0))
    with pytest.raises(ValueError, match="margin_px"):
        labels_with_holes(np.ones((3, 3)), margin_px=-1)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        labels_with_holes(np.ones(3))


def test_grey_world_takes_out_a_colour_cast():
    rng = np.random.default_rng(1)
    grey = rng.integers(40, 200, (20, 30, 1)).astype(np.float64)
    cast = np.clip(grey * [0.3, 0.8, 0.9], 0, 255).astype(np.uint8)
    balanced = grey_world(cast).astype(np.float64)
    means = balanced.reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(means, means.mean(), rtol=0.01)
    # the channels agree pixel by pixel once the cast's gains are divided out
    np.testing.assert_allclose(balanced[..., 0], balanced[..., 1], atol=3.0)


def test_grey_world_caps_the_gain_and_checks_its_input():
    dark_red = np.zeros((4, 4, 3), np.uint8)
    dark_red[..., 1:] = 100
    dark_red[..., 0] = 1
    assert grey_world(dark_red, max_gain=8.0)[..., 0].max() == 8
    with pytest.raises(ValueError, match="uint8"):
        grey_world(np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="max_gain"):
        grey_world(dark_red, max_gain=0.5)

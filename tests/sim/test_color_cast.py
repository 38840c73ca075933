"""The blue-green cast of real water: the transmission and backscatter model, and what it leaves the sweep."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.ranging.motion.plane_sweep import grey_blocks, window_ncc
from reefmap.sim.color_cast import BACKSCATTER, TRANSMISSION, blue_green_cast


def test_each_channel_is_scaled_and_lifted():
    image = np.array([[[0, 0, 0], [255, 255, 255], [100, 200, 50]]], dtype=np.uint8)
    cast = blue_green_cast(image)
    expected = np.clip(np.rint(image * TRANSMISSION + 255 * BACKSCATTER), 0, 255)
    np.testing.assert_array_equal(cast, expected)
    # red is mostly gone and black is lifted to a green-blue veil
    assert cast[0, 1, 0] < 0.35 * 255 and cast[0, 0, 2] > cast[0, 0, 1] > cast[0, 0, 0]


def test_the_sweep_still_matches_the_cast_texture():
    """NCC ignores gain and offset: a textured image and its cast correlate almost perfectly (the channels of a
    reef image move together; the cast weighs them differently)."""
    rng = np.random.default_rng(0)
    texture = rng.uniform(0, 1, size=(48, 64, 1))
    image = np.rint(255 * texture * np.array([0.9, 1.0, 0.8])).astype(np.uint8)
    ncc, _ = window_ncc(grey_blocks(image, 2), grey_blocks(blue_green_cast(image), 2), 5)
    assert np.median(ncc) > 0.98


def test_bad_images_are_refused():
    with pytest.raises(ValueError, match="uint8"):
        blue_green_cast(np.zeros((4, 4, 3)))

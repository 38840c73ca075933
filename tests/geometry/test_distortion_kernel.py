"""The compiled lens distortion against the camera's NumPy form."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.distortion_kernel import distort

coefficient = st.floats(-0.3, 0.3, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(st.tuples(coefficient, coefficient, coefficient, coefficient, coefficient), st.integers(0, 2**31 - 1))
def test_distort_is_the_cameras_distortion(distortion, seed):
    camera = replace(PinholeCamera.from_fov(64, 48, 80.0), distortion=distortion)
    xy = np.random.default_rng(seed).uniform(-0.8, 0.8, size=(20, 2))
    expected = camera.distort_normalized(xy)
    coefficients = np.asarray(distortion, dtype=np.float64)
    got = np.array([distort(x, y, coefficients) for x, y in xy])
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-14)

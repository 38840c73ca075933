import numpy as np
import pytest

from reefmap.geometry.camera import PinholeCamera
from reefmap.io.model_input import camera_for_model, fit_image, fit_nearest, model_window

MODEL = (512, 384)


@pytest.mark.parametrize(
    ("size", "window"),
    [
        ((512, 384), (0, 0, 512, 384)),
        ((1024, 768), (0, 0, 1024, 768)),
        ((968, 608), (78, 0, 811, 608)),  # FLSea: wider than 4:3, the sides cut
        ((400, 400), (0, 50, 400, 300)),  # taller: top and bottom cut
        ((1920, 1080), (240, 0, 1440, 1080)),
    ],
)
def test_model_window_is_the_largest_centred_window_of_the_models_aspect(size, window):
    assert model_window(*size, MODEL) == window
    w, h = window[2:]
    assert abs(w / h - 4 / 3) < 0.01 or window == (0, 0, *size)


def test_fitted_camera_projects_where_the_fitted_image_shows_the_point():
    """A bright dot drawn at a projected point of a 968x608 image lands, after fitting, at the fitted
    camera's projection of the same point (within the half pixel of the resampling)."""
    cam = PinholeCamera(968, 608, 1175.4, 1174.3, 466.3, 271.2)
    fitted = camera_for_model(cam, MODEL)
    assert (fitted.width_px, fitted.height_px) == MODEL
    point = np.array([[0.1, -0.05, 1.5]])
    u, v = cam.project(point)[0]
    image = np.zeros((608, 968, 3), np.uint8)
    image[round(v) - 3 : round(v) + 4, round(u) - 3 : round(u) + 4] = 255
    small = fit_image(image, MODEL)
    rows, cols = np.nonzero(small[..., 0] > 100)
    weights = small[rows, cols, 0].astype(float)
    fu, fv = fitted.project(point)[0]
    # the dot's 7 px square centred on the rounded pixel: its centroid within the rounding plus resampling
    assert abs(np.average(cols, weights=weights) - fu) < 0.7
    assert abs(np.average(rows, weights=weights) - fv) < 0.7


def test_model_sized_inputs_pass_through():
    image = np.arange(384 * 512 * 3, dtype=np.uint32).astype(np.uint8).reshape(384, 512, 3)
    cam = PinholeCamera(512, 384, 400.0, 400.0, 255.5, 191.5)
    assert fit_image(image, MODEL) is not None and np.array_equal(fit_image(image, MODEL), image)
    assert camera_for_model(cam, MODEL) is cam


def test_fit_nearest_takes_input_values_only():
    depth = np.where(np.random.default_rng(0).random((608, 968)) < 0.3, 0.0, 2.5).astype(np.float32)
    fitted = fit_nearest(depth, MODEL)
    assert fitted.shape == (384, 512)
    assert set(np.unique(fitted)) <= {0.0, 2.5}


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="fit_image"):
        fit_image(np.zeros((10, 10), np.uint8), MODEL)
    with pytest.raises(ValueError, match="fit_nearest"):
        fit_nearest(np.zeros((10, 10, 3)), MODEL)
    with pytest.raises(ValueError, match="positive"):
        model_window(0, 10, MODEL)

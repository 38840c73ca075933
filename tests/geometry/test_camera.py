import cv2
import numpy as np
import pytest

from reefmap.geometry.camera import PinholeCamera

DISTORTED = PinholeCamera(512, 384, 305.0, 303.0, 255.3, 190.7, (-0.28, 0.09, 0.0012, -0.0008, -0.012))


def _points(rng, n=200):
    x = rng.uniform(-0.8, 0.8, n)
    y = rng.uniform(-0.6, 0.6, n)
    z = rng.uniform(0.3, 5.0, n)
    return np.column_stack([x * z, y * z, z])


def test_project_matches_opencv(rng):
    points = _points(rng)
    ours = DISTORTED.project(points)
    theirs, _ = cv2.projectPoints(
        points, np.zeros(3), np.zeros(3), DISTORTED.intrinsic_matrix, np.array(DISTORTED.distortion)
    )
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), atol=1e-9)


def test_undistort_matches_opencv_iterated(rng):
    pixels = np.column_stack([rng.uniform(0, 511, 300), rng.uniform(0, 383, 300)])
    ours = DISTORTED.undistort_normalized(pixels)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    theirs = cv2.undistortPoints(
        pixels.reshape(-1, 1, 2),
        DISTORTED.intrinsic_matrix,
        np.array(DISTORTED.distortion),
        criteria=criteria,
    ).reshape(-1, 2)
    np.testing.assert_allclose(ours, theirs, atol=1e-8)


def test_project_then_unproject_round_trip(rng):
    points = _points(rng)
    rays = DISTORTED.rays(DISTORTED.project(points))
    expected = points / np.linalg.norm(points, axis=1, keepdims=True)
    np.testing.assert_allclose(rays, expected, atol=1e-9)


def test_pixel_rays_are_unit_and_centre_is_optical_axis():
    cam = PinholeCamera.from_fov(64, 48, 80.0)
    rays = cam.pixel_rays
    assert rays.shape == (48, 64, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=2), 1.0, atol=1e-12)
    centre = cam.rays(np.array([[cam.cx_px, cam.cy_px]]))[0]
    np.testing.assert_allclose(centre, [0, 0, 1], atol=1e-12)
    # the horizontal field of view is what was asked for (edges of the outer pixels)
    edge = cam.rays(np.array([[-0.5, cam.cy_px], [63.5, cam.cy_px]]))
    np.testing.assert_allclose(np.degrees(np.arccos(edge[0] @ edge[1])), 80.0, atol=1e-9)
    for fov in (38.0, 80.0, 120.0):  # and the camera says it back
        assert PinholeCamera.from_fov(968, 608, fov).horizontal_fov_deg == pytest.approx(fov, abs=1e-9)


def test_points_behind_give_nan():
    assert np.all(np.isnan(DISTORTED.project(np.array([[0.0, 0.0, -1.0]]))))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fx_px": -1.0}, "fx_px"),
        ({"width_px": 0}, "image size"),
        ({"distortion": (0.1, 0.2)}, "distortion"),
        ({"cy_px": float("nan")}, "cy_px"),
    ],
)
def test_bad_camera_is_rejected(kwargs, match):
    base = {"width_px": 10, "height_px": 10, "fx_px": 5.0, "fy_px": 5.0, "cx_px": 5.0, "cy_px": 5.0}
    with pytest.raises(ValueError, match=match):
        PinholeCamera(**{**base, **kwargs})


def test_shape_errors():
    with pytest.raises(ValueError, match="points_sensor"):
        DISTORTED.project(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="pixels"):
        DISTORTED.rays(np.zeros((3, 3)))


def test_cropped_camera_projects_as_the_window_of_the_full_image(rng):
    cam = PinholeCamera(640, 480, 500.0, 510.0, 321.0, 239.0, (-0.1, 0.02, 0.001, -0.002, 0.0))
    window = cam.cropped(40, 30, 400, 300)
    points = np.column_stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.2, 0.2, 50), rng.uniform(1, 3, 50)])
    np.testing.assert_allclose(window.project(points), cam.project(points) - [40, 30], atol=1e-9)
    assert (window.width_px, window.height_px) == (400, 300)


@pytest.mark.parametrize("window", [(0, 0, 0, 10), (-1, 0, 10, 10), (600, 0, 41, 10), (0, 400, 10, 81)])
def test_cropped_outside_the_image_is_rejected(window):
    with pytest.raises(ValueError, match="not inside"):
        PinholeCamera(640, 480, 500.0, 500.0, 320.0, 240.0).cropped(*window)

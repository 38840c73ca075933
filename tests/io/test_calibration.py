import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from reefmap.geometry.camera import PinholeCamera
from reefmap.io.calibration import camera_from_camera_info, load_calibration
from reefmap.io.camera_info import write_camera_info_yaml

CAMERA = PinholeCamera(640, 480, 520.5, 521.25, 318.2, 241.7, (-0.21, 0.05, 0.001, -0.0005, 0.0))


def test_ros_camera_info_yaml_round_trips(tmp_path):
    path = write_camera_info_yaml(CAMERA, tmp_path / "cam.yaml")
    assert load_calibration(path) == CAMERA


def test_opencv_filestorage_written_by_opencv(tmp_path):
    path = tmp_path / "opencv.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", CAMERA.intrinsic_matrix)
    fs.write("distortion_coefficients", np.array(CAMERA.distortion).reshape(1, 5))
    fs.release()
    assert path.read_text().startswith("%YAML") and "!!opencv-matrix" in path.read_text()
    cam = load_calibration(path)
    assert cam.width_px == 640 and cam.height_px == 480
    np.testing.assert_allclose(cam.intrinsic_matrix, CAMERA.intrinsic_matrix)
    np.testing.assert_allclose(cam.distortion, CAMERA.distortion)
    # the OpenCV sample's names and an image_size pair; 4 coefficients
    fs = cv2.FileStorage(str(tmp_path / "k.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("K", CAMERA.intrinsic_matrix)
    fs.write("D", np.array(CAMERA.distortion[:4]))
    fs.write("image_size", np.array([640, 480]))
    fs.release()
    np.testing.assert_allclose(load_calibration(tmp_path / "k.yaml").distortion, CAMERA.distortion)


def test_kalibr_camchain(tmp_path):
    path = tmp_path / "camchain.yaml"
    path.write_text(
        "cam0:\n"
        "  cam_overlaps: []\n"
        "  camera_model: pinhole\n"
        "  distortion_coeffs: [-0.21, 0.05, 0.001, -0.0005]\n"
        "  distortion_model: radtan\n"
        "  intrinsics: [520.5, 521.25, 318.2, 241.7]\n"
        "  resolution: [640, 480]\n"
        "  rostopic: /camera/image_raw\n"
        "  T_cam_imu:\n"
        "  - [1.0, 0.0, 0.0, 0.0]\n"
        "  - [0.0, 1.0, 0.0, 0.0]\n"
        "  - [0.0, 0.0, 1.0, 0.0]\n"
        "  - [0.0, 0.0, 0.0, 1.0]\n"
        "cam1:\n"
        "  camera_model: omni\n"
        "  intrinsics: [1.0, 520.5, 521.25, 318.2, 241.7]\n"
        "  resolution: [640, 480]\n"
    )
    assert load_calibration(path) == CAMERA
    with pytest.raises(ValueError, match=r"cam1.*camera_model 'omni'"):
        load_calibration(path, camera="cam1")
    with pytest.raises(ValueError, match="no camera 'cam2'"):
        load_calibration(path, camera="cam2")


@pytest.mark.parametrize("store", [Stores.ROS1_NOETIC, Stores.ROS2_HUMBLE])
def test_camera_info_messages(store):
    ts = get_typestore(store)
    info = ts.types["sensor_msgs/msg/CameraInfo"]
    header = ts.types["std_msgs/msg/Header"]
    stamp = ts.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0)
    roi = ts.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    fields = {
        "header": header(stamp=stamp, frame_id="cam", **({"seq": 0} if store == Stores.ROS1_NOETIC else {})),
        "height": 480,
        "width": 640,
        "distortion_model": "plumb_bob",
        "binning_x": 0,
        "binning_y": 0,
        "roi": roi,
    }
    names = ("D", "K", "R", "P") if store == Stores.ROS1_NOETIC else ("d", "k", "r", "p")
    arrays = (np.array(CAMERA.distortion), CAMERA.intrinsic_matrix.ravel(), np.eye(3).ravel(), np.zeros(12))
    msg = info(**fields, **dict(zip(names, arrays, strict=True)))
    assert camera_from_camera_info(msg) == CAMERA
    zero = info(**fields, **dict(zip(names, (arrays[0], np.zeros(9), arrays[2], arrays[3]), strict=True)))
    with pytest.raises(ValueError, match="all zeros"):
        camera_from_camera_info(zero)


@pytest.mark.parametrize(
    "text, message",
    [
        ("image_width: 640\nimage_height: 480\n", "missing field 'camera_matrix'"),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [500, 0, 320, 0, 500]}\n",
            "9 values",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: {data: [500, 3, 320, 0, 500, 240, 0, 0, 1]}\n",
            "skew",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: {data: [500, 0, 920, 0, 500, 240, 0, 0, 1]}\n",
            "outside",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: {data: [500, 0, 320, 0, 500, 240, 0, 0, 1]}\n"
            "distortion_model: equidistant\ndistortion_coefficients: {data: [0.1, 0, 0, 0]}\n",
            "equidistant",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: {data: [500, 0, 320, 0, 500, 240, 0, 0, 1]}\n"
            "distortion_model: rational_polynomial\ndistortion_coefficients: {data: [0.1, 0, 0, 0, 0, 0.2, 0, 0]}\n",
            "rational_polynomial",
        ),
        (
            "image_width: 640\nimage_height: 480\ncamera_matrix: {data: [-500, 0, 320, 0, 500, 240, 0, 0, 1]}\n",
            "fx_px",
        ),
        ("[1, 2, 3]\n", "mapping"),
        ("foo: {bar: 1}\n", "unknown calibration format"),
        ("image_width: [640\n", "invalid YAML"),
    ],
)
def test_bad_calibration_is_one_clear_line(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as info:
        load_calibration(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_calibration_file(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        load_calibration(tmp_path / "nope.yaml")

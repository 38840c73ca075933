"""`reefmap label stereo`: a rectified pair of a fronto-parallel textured plane at a known depth."""

import numpy as np
from PIL import Image

from reefmap.cli import main
from reefmap.geometry.camera import PinholeCamera
from reefmap.io.camera_info import write_camera_info_yaml
from reefmap.io.real_frames import open_real_frames

DISPARITY_PX = 8
CAMERA = PinholeCamera(160, 120, 100.0, 100.0, 79.5, 59.5)
BASELINE_M = 0.12


def _pair(seed):
    """A plane at z = fx B / d: the right image is the left one moved d pixels to the left."""
    texture = np.random.default_rng(seed).integers(0, 256, (60, 90, 3), dtype=np.uint8)
    wide = np.asarray(Image.fromarray(texture).resize((180, 120), Image.BILINEAR))
    return wide[:, :160], wide[:, DISPARITY_PX : 160 + DISPARITY_PX]


def test_pairs_become_a_real_frame_folder_with_the_planes_depth(tmp_path, capsys):
    left, right = tmp_path / "left", tmp_path / "right"
    left.mkdir()
    right.mkdir()
    for k in range(2):
        a, b = _pair(k)
        Image.fromarray(a).save(left / f"{k:04d}.png")
        Image.fromarray(b).save(right / f"{k:04d}.png")
    Image.fromarray(_pair(5)[0]).save(left / "lonely.png")
    calib = write_camera_info_yaml(CAMERA, tmp_path / "cam.yaml")
    out = tmp_path / "labelled"
    args = ["label", "stereo", str(left), str(right), "--calib", str(calib), "--baseline-m", str(BASELINE_M)]
    assert main([*args, "--num-disparities", "32", "--out", str(out)]) == 0
    assert "2 pairs labelled, skipped: 1 no right image" in capsys.readouterr().out
    frames = list(open_real_frames(out, (160, 120)).frames())
    assert [f.frame for f in frames] == ["0000", "0001"]
    depth = np.load(out / "depth_m.npz")["depth_0000"]
    matched = depth[:, 40:] > 0  # SGBM leaves the first num_disparities columns unmatched
    assert matched.mean() > 0.8
    np.testing.assert_allclose(np.median(depth[:, 40:][matched]), 100.0 * BASELINE_M / DISPARITY_PX, rtol=0.02)


def test_label_stereo_errors_are_one_line(tmp_path, capsys):
    calib = write_camera_info_yaml(CAMERA, tmp_path / "cam.yaml")
    (tmp_path / "l").mkdir()
    (tmp_path / "r").mkdir()
    base = [
        "label",
        "stereo",
        str(tmp_path / "l"),
        str(tmp_path / "r"),
        "--calib",
        str(calib),
        "--out",
        str(tmp_path / "o"),
    ]
    assert main([*base, "--baseline-m", "0.1"]) != 0
    assert "no stereo pair could be labelled" in capsys.readouterr().err
    assert main([*base, "--baseline-m", "-1"]) != 0
    assert "baseline_m: must be positive" in capsys.readouterr().err
    distorted = write_camera_info_yaml(
        PinholeCamera(160, 120, 100.0, 100.0, 79.5, 59.5, (0.1, 0, 0, 0, 0)), tmp_path / "d.yaml"
    )
    assert main([*base[:5], str(distorted), *base[6:], "--baseline-m", "0.1"]) != 0
    assert "rectify the pair first" in capsys.readouterr().err

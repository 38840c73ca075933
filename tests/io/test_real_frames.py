import csv

import numpy as np
import pytest
from PIL import Image

from reefmap.io.real_frames import open_real_frames, range_from_depth

SIZE = (64, 48)
HEADER = ["frame", "image", "fx_px", "fy_px", "cx_px", "cy_px"]


def write_real_folder(root, frames, depths=None, rows=None):
    """A real-frame folder of 80x50 frames (wider than the model's 4:3, as FLSea): `frames` names, depth 2 m
    with a hole in the top-left corner unless `depths` gives them; `rows` replaces frames.csv's rows."""
    (root / "images").mkdir(parents=True)
    rng = np.random.default_rng(0)
    arrays = {}
    for name in frames:
        Image.fromarray(rng.integers(0, 255, (50, 80, 3), dtype=np.uint8)).save(root / "images" / f"{name}.png")
        depth = np.full((50, 80), 2.0, np.float16)
        depth[:10, :10] = 0
        arrays[f"depth_{name}"] = depth
    arrays.update(depths or {})
    np.savez(root / "depth_m.npz", **arrays)
    with open(root / "frames.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(HEADER)
        writer.writerows(rows or [[n, f"images/{n}.png", 90.0, 90.0, 39.5, 24.5] for n in frames])
    return root


def test_range_from_depth_is_the_length_along_each_ray():
    from reefmap.geometry.camera import PinholeCamera

    cam = PinholeCamera(80, 50, 90.0, 90.0, 39.5, 24.5)
    depth = np.full((50, 80), 2.0)
    depth[0, 0] = 0.0
    r = range_from_depth(depth, cam)
    rays = cam.pixel_rays
    np.testing.assert_allclose(r[1:, 1:], 2.0 / rays[1:, 1:, 2], rtol=1e-6)
    assert np.isnan(r[0, 0])


def test_frames_are_fitted_to_the_model_with_their_range(tmp_path):
    frames = open_real_frames(write_real_folder(tmp_path / "d", ["0000", "0001"]), SIZE)
    read = list(frames.frames())
    assert [f.frame for f in read] == ["0000", "0001"] and not frames.skipped
    f = read[0]
    assert f.image.shape == (48, 64, 3) and f.range_m.shape == (48, 64)
    assert (f.camera.width_px, f.camera.height_px) == SIZE
    assert np.isnan(f.range_m[0, 0]) and np.all(f.range_m[-1] >= 2.0)
    assert f.image_full.shape == (50, 80, 3)


def test_unusable_frames_are_skipped_and_counted(tmp_path):
    names = ["0000", "0001", "0002", "0003", "0004", "0005", "0006"]
    rows = [
        ["0000", "images/0000.png", 90, 90, 39.5, 24.5],
        ["0001", "../outside.png", 90, 90, 39.5, 24.5],
        ["0002", "images/0002.png", -90, 90, 39.5, 24.5],
        ["0003", "images/0003.png", 90, 90, 39.5, 24.5],
        ["0004", "images/0004.png", 90, 90, 39.5, 24.5],
        ["0005", "images/missing.png", 90, 90, 39.5, 24.5],
        ["0006", "images/0006.png", 90, "nan", 39.5, 24.5],
        ["0007", "images/0000.png", 90],
    ]
    bad = {"depth_0003": np.full((50, 80), np.nan, np.float32), "depth_0004": np.ones((5, 5), np.float32)}
    root = write_real_folder(tmp_path / "d", names, depths=bad, rows=rows)
    (tmp_path / "outside.png").write_bytes((root / "images" / "0000.png").read_bytes())
    frames = open_real_frames(root, SIZE)
    assert [f.frame for f in frames.frames()] == ["0000"]
    assert frames.skipped == {
        "image path outside the folder": 1,
        "intrinsics not positive finite numbers": 2,
        "depth negative, non-finite or absurd": 1,
        "depth and image sizes differ": 1,
        "image missing or unreadable": 1,
        "row incomplete": 1,
    }


def test_folder_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        open_real_frames(tmp_path / "nothing", SIZE)
    root = write_real_folder(tmp_path / "d", ["0000"])
    (root / "frames.csv").write_text("frame,image\n0000,images/0000.png\n")
    with pytest.raises(ValueError, match=r"frames\.csv: missing columns fx_px"):
        open_real_frames(root, SIZE)
    (root / "frames.csv").write_text(",".join(HEADER) + "\n")
    with pytest.raises(ValueError, match="no frames"):
        open_real_frames(root, SIZE)
    (root / "frames.csv").write_text(",".join(HEADER) + "\n0,a,1,1,1,1\n0,b,1,1,1,1\n")
    with pytest.raises(ValueError, match="listed 2 times"):
        open_real_frames(root, SIZE)
    write_real_folder(tmp_path / "e", ["0000"])
    (tmp_path / "e" / "depth_m.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"depth_m\.npz: not a readable npz"):
        list(open_real_frames(tmp_path / "e", SIZE).frames())


def test_a_pickled_depth_array_is_not_loaded(tmp_path):
    """An object array in the archive would need pickle: it is refused, not executed."""
    root = write_real_folder(tmp_path / "d", ["0000"])
    np.savez(root / "depth_m.npz", depth_0000=np.array([{"a": 1}], dtype=object))
    frames = open_real_frames(root, SIZE)
    assert list(frames.frames()) == []
    assert frames.skipped == {"depth array unreadable": 1}


@pytest.mark.parametrize(
    ("selection", "chosen"),
    [
        ("0001-0002", ["0001", "0002"]),
        ("0000,0002", ["0000", "0002"]),
        ("0002", ["0002"]),
        (None, ["0000", "0001", "0002"]),
    ],
)
def test_frame_selection(tmp_path, selection, chosen):
    root = write_real_folder(tmp_path / "d", ["0000", "0001", "0002"])
    assert [f.frame for f in open_real_frames(root, SIZE, selection).frames()] == chosen


@pytest.mark.parametrize("selection", ["0002-0001", "-0001", "0000,,0001"])
def test_a_malformed_selection_is_refused(tmp_path, selection):
    root = write_real_folder(tmp_path / "d", ["0000"])
    with pytest.raises(ValueError, match="frames"):
        open_real_frames(root, SIZE, selection)


def test_the_writer_writes_what_the_reader_reads(tmp_path):
    from reefmap.geometry.camera import PinholeCamera
    from reefmap.io.real_frames import RealFolderWriter

    cam = PinholeCamera(80, 50, 90.0, 90.0, 39.5, 24.5)
    writer = RealFolderWriter(tmp_path / "w")
    depth = np.full((50, 80), 1.5, np.float32)
    depth[0, 0] = np.nan
    writer.add("a", np.zeros((50, 80, 3), np.uint8), depth, cam)
    for bad in ("a", "../b", ""):
        with pytest.raises(ValueError, match="plain, new name"):
            writer.add(bad, np.zeros((50, 80, 3), np.uint8), depth, cam)
    with pytest.raises(ValueError, match="differ"):
        writer.add("c", np.zeros((40, 80, 3), np.uint8), depth, cam)
    writer.close()
    (frame,) = open_real_frames(tmp_path / "w", (80, 50)).frames()
    assert np.isnan(frame.range_m[0, 0])
    np.testing.assert_allclose(frame.range_m[25, 40], 1.5 * np.sqrt(1 + (0.5 / 90) ** 2 + (0.5 / 90) ** 2), rtol=1e-6)

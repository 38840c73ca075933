"""Loading training splits, with and without the range images."""

import csv
import json

import numpy as np
import pytest

from reefmap.geometry.camera import PinholeCamera
from reefmap.io.camera_info import write_camera_info_yaml
from reefmap.io.dataset import DATASET_FORMAT, write_png
from reefmap.io.training_data import camera_envelope_of, load_split, split_fov_deg
from reefmap.ranging.network.train import log_range_target, split_of_terrain


def _dataset(root, frames=3):
    seeds = [s for s in range(500) if split_of_terrain(s) == "train"][:2]
    rng = np.random.default_rng(0)
    for sub in ("images", "labels", "ranges"):
        (root / sub).mkdir(parents=True)
    ranges = []
    with open(root / "frames.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["index", "terrain_index", "terrain_seed"])
        for k in range(frames):
            write_png(root / "images" / f"{k:06d}.png", rng.integers(0, 256, (8, 16, 3), dtype=np.uint8))
            write_png(root / "labels" / f"{k:06d}.png", rng.integers(0, 4, (8, 16), dtype=np.uint8))
            range_m = rng.uniform(0.5, 5.0, (8, 16)).astype(np.float32)
            range_m[0] = np.inf
            np.savez_compressed(root / "ranges" / f"{k:06d}.npz", range_m=range_m)
            ranges.append(range_m)
            writer.writerow([k, k % 2, seeds[k % 2]])
    return np.stack(ranges)


def test_ranges_are_loaded_only_when_asked(tmp_path):
    ranges = _dataset(tmp_path)
    plain = load_split([tmp_path], "train")
    assert plain.log_ranges is None and plain.images.shape == (3, 8, 16, 3)
    with_ranges = load_split([tmp_path], "train", ranges=True)
    np.testing.assert_array_equal(with_ranges.log_ranges, log_range_target(ranges))
    np.testing.assert_array_equal(with_ranges.labels, plain.labels)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda path: path.write_bytes(b"not an archive"), "corrupt range image"),
        (lambda path: path.write_bytes(path.read_bytes()[:40]), "corrupt range image"),  # truncated zip
        (lambda path: path.unlink(), "range image not found"),
        (lambda path: np.savez(path, depth=np.zeros((8, 16))), "corrupt range image"),
        (lambda path: np.savez(path, range_m=np.zeros((4, 4), np.float32)), "shape"),
        (lambda path: np.savez(path, range_m=np.full((8, 16), np.nan, np.float32)), "NaN"),
    ],
)
def test_a_bad_range_file_is_named(tmp_path, damage, message):
    _dataset(tmp_path)
    bad = tmp_path / "ranges" / "000001.npz"
    damage(bad)
    with pytest.raises(ValueError, match=message) as error:
        load_split([tmp_path], "train", ranges=True)
    assert "000001.npz" in str(error.value)


def test_a_scenario_folder_is_one_terrain_evaluated_whole(tmp_path):
    """`reefmap simulate scenario` writes no frames.csv: its frames load as split 'all' (terrain seed -1), and
    any other split is a one-line error rather than an empty or arbitrary selection."""
    rng = np.random.default_rng(1)
    for sub in ("images", "labels"):
        (tmp_path / sub).mkdir()
    for k in range(2):
        write_png(tmp_path / "images" / f"{k:06d}.png", rng.integers(0, 256, (8, 16, 3), dtype=np.uint8))
        write_png(tmp_path / "labels" / f"{k:06d}.png", np.full((8, 16), k, np.uint8))
    (tmp_path / "metadata.json").write_text(json.dumps({"format": DATASET_FORMAT, "frames": 2}))
    split = load_split([tmp_path], "all")
    assert split.images.shape == (2, 8, 16, 3) and split.terrain_seeds == [-1, -1]
    np.testing.assert_array_equal(split.labels[:, 0, 0], [0, 1])
    with pytest.raises(ValueError, match=r"scenario folder.*'test'"):
        load_split([tmp_path], "test")
    with pytest.raises(ValueError, match=r"no camera_info\.yaml"):
        split_fov_deg(tmp_path, "all")
    assert np.isnan(split_fov_deg(tmp_path, "all", unknown_lens=True)).tolist() == [True, True]
    write_camera_info_yaml(PinholeCamera.from_fov(16, 8, 70.0), tmp_path / "camera_info.yaml")
    np.testing.assert_allclose(split_fov_deg(tmp_path, "all"), [70.0, 70.0])  # each frame its camera's lens
    with pytest.raises(ValueError, match=r"scenario folder.*'test'"):
        split_fov_deg(tmp_path, "test")
    (tmp_path / "metadata.json").unlink()
    for load in (load_split, split_fov_deg):
        with pytest.raises(ValueError, match="not a training dataset"):
            load([tmp_path] if load is load_split else tmp_path, "all")


@pytest.mark.parametrize(("folder", "shape"), [("images", (8, 12, 3)), ("labels", (6, 16))])
def test_a_frame_of_another_size_is_named(tmp_path, folder, shape):
    _dataset(tmp_path)
    write_png(tmp_path / folder / "000002.png", np.zeros(shape, dtype=np.uint8))
    with pytest.raises(ValueError, match=r"000002\.png.*shape") as error:
        load_split([tmp_path], "train")
    assert folder in str(error.value)


def test_the_class_counts_span_the_chunks():
    from reefmap.ranging.network.train import median_frequency_weights

    labels = np.zeros((1 << 22) + 10, dtype=np.uint8)
    labels[-10:] = 1  # only in the second chunk
    weights = median_frequency_weights(labels, 4)
    assert weights[1] > 0 and weights[2] == weights[3] == 0


def test_median_frequency_weights_leave_ignored_pixels_out():
    from reefmap.ranging.measured import IGNORE_LABEL
    from reefmap.ranging.network.train import median_frequency_weights

    labels = np.array([0, 0, 1, 1, IGNORE_LABEL, IGNORE_LABEL, IGNORE_LABEL], dtype=np.uint8)
    np.testing.assert_allclose(median_frequency_weights(labels, 4), [1.0, 1.0, 0.0, 0.0])


def test_real_folders_load_with_holes_ignored_and_a_selection(tmp_path):
    from reefmap.io.training_data import is_real_folder, load_real_split
    from reefmap.ranging.measured import IGNORE_LABEL
    from tests.io.test_real_frames import write_real_folder

    root = write_real_folder(tmp_path / "real", ["0000", "0001", "0002"])
    assert is_real_folder(root) and not is_real_folder(tmp_path)
    split = load_real_split([root], (64, 48), frames="0001-0002")
    assert split.images.shape == (2, 48, 64, 3) and split.labels.shape == (2, 48, 64)
    assert split.terrain_seeds == [-1, -1] and split.log_ranges is None
    assert (split.labels == IGNORE_LABEL).any() and (split.labels == 1).any()  # 2 m and more along the rays: mid
    with pytest.raises(ValueError, match="no frame in the selection"):
        load_real_split([root], (64, 48), frames="0005-0009")


def test_the_camera_envelope_is_that_of_the_frames(tmp_path):
    """Least and greatest altitude, pitch and field of view over the frames of the training sets; a frame without
    its own field of view has its folder's camera's; folders that are not training sets add nothing."""
    rows = {"a": [(0.5, 12.0, ""), (1.3, 25.0, "")], "b": [(2.5, -3.0, "40.0"), (0.9, 40.0, "95.5")]}
    for name, frames in rows.items():
        root = tmp_path / name
        root.mkdir()
        write_camera_info_yaml(PinholeCamera.from_fov(64, 48, 80.0), root / "camera_info.yaml")
        with open(root / "frames.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["index", "terrain_seed", "altitude_m", "pitch_down_deg", "horizontal_fov_deg"])
            writer.writerows([k, 1, *frame] for k, frame in enumerate(frames))
    (tmp_path / "scenario").mkdir()
    assert camera_envelope_of([tmp_path / "a"]) == {
        "altitude_m": [0.5, 1.3],
        "camera_pitch_down_deg": [12.0, 25.0],
        "horizontal_fov_deg": [80.0, 80.0],
    }
    assert camera_envelope_of([tmp_path / "a", tmp_path / "b", tmp_path / "scenario"]) == {
        "altitude_m": [0.5, 2.5],
        "camera_pitch_down_deg": [-3.0, 40.0],
        "horizontal_fov_deg": [40.0, 95.5],
    }
    assert camera_envelope_of([tmp_path / "scenario"]) is None
    np.testing.assert_allclose(split_fov_deg(tmp_path / "b", "all"), [40.0, 95.5])
    for bad in ("nan", "180", "-5"):  # a field of view read from the file is an angle, or the row is refused
        with open(tmp_path / "b" / "frames.csv", "a") as handle:
            handle.write(f"9,1,1.0,10,{bad}\n")
        for read in (lambda: split_fov_deg(tmp_path / "b", "all"), lambda: camera_envelope_of([tmp_path / "b"])):
            with pytest.raises(ValueError, match=r"frames\.csv: bad frame row .*not an angle"):
                read()
        lines = (tmp_path / "b" / "frames.csv").read_text().splitlines()
        (tmp_path / "b" / "frames.csv").write_text("\n".join(lines[:-1]) + "\n")
    with open(tmp_path / "a" / "frames.csv", "a") as handle:
        handle.write("2,1,high,10,\n")
    with pytest.raises(ValueError, match=r"frames\.csv: bad frame row"):
        camera_envelope_of([tmp_path / "a"])

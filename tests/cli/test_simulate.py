import csv
import json
from pathlib import Path

import numpy as np
import pytest

from reefmap.cli import main
from reefmap.io.dataset import DatasetReader
from reefmap.io.terrain_file import load_terrain, save_terrain_npz
from reefmap.ranging.bins import labels_from_range
from reefmap.sim.dataset_plan import TERRAIN_EXTENT_M, UNRECORDED_TERRAIN_EXTENT_M, terrain_extent
from reefmap.sim.terrain import make_terrain

SMALL = "camera:\n  width_px: 64\n  height_px: 48\n"


@pytest.fixture
def small_config(tmp_path):
    path = tmp_path / "sim.yaml"
    path.write_text(SMALL)
    return str(path)


def test_scenario_dataset_round_trips(tmp_path, small_config):
    out = tmp_path / "sim2"
    assert (
        main(
            [
                "simulate",
                "scenario",
                "sim2",
                "--out",
                str(out),
                "--frames",
                "3",
                "--config",
                small_config,
                "--stereo",
                "--no-progress",
            ]
        )
        == 0
    )
    data = DatasetReader(out)
    assert len(data) == 3 and data.metadata["scenario"] == "sim2"
    camera = data.camera()
    assert (camera.width_px, camera.height_px) == (64, 48)
    image, labels, range_m = data.image(2), data.labels(2), data.range_m(2)
    assert image.shape == (48, 64, 3) and labels.shape == (48, 64) and range_m.dtype == np.float32
    np.testing.assert_array_equal(labels, labels_from_range(range_m))
    assert data.right_image(0).shape == (48, 64, 3)
    poses = data.poses()
    assert [p.frame for p in poses] == [0, 1, 2]
    np.testing.assert_allclose(poses[0].map_from_base.translation_m, [0, 0, 1], atol=1e-9)
    assert poses[2].estimate.covariance[0, 0] > 0
    truth = data.truth()
    assert truth["heights_m"].ndim == 2 and truth["seen"].any()
    assert data.base_from_sensor().matrix.shape == (4, 4)
    assert "optics:" in (out / "config.yaml").read_text()


def test_scenario_is_deterministic(tmp_path, small_config):
    for name in ("a", "b"):
        assert (
            main(
                [
                    "simulate",
                    "scenario",
                    "reef",
                    "--out",
                    str(tmp_path / name),
                    "--frames",
                    "2",
                    "--config",
                    small_config,
                    "--no-progress",
                ]
            )
            == 0
        )
    for sub in ("images/000001.png", "labels/000001.png", "poses.csv"):
        assert (tmp_path / "a" / sub).read_bytes() == (tmp_path / "b" / sub).read_bytes()


def test_training_dataset_is_resumable_and_deterministic(tmp_path, small_config):
    out = tmp_path / "ds"
    args = [
        "simulate",
        "dataset",
        "--out",
        str(out),
        "--images",
        "12",
        "--seed",
        "3",
        "--config",
        small_config,
        "--workers",
        "1",
        "--no-progress",
    ]
    assert main(args) == 0
    first = (out / "images" / "000011.png").read_bytes()
    (out / "images" / "000011.png").unlink()
    mtime = (out / "images" / "000000.png").stat().st_mtime_ns
    assert main([*args, "--preview"]) == 0
    assert (out / "images" / "000011.png").read_bytes() == first  # re-rendered identically
    assert (out / "images" / "000000.png").stat().st_mtime_ns == mtime  # kept, not redone
    assert (out / "preview.png").exists()
    frames = (out / "frames.csv").read_text().splitlines()
    assert len(frames) == 13 and "terrain_seed" in frames[0]
    assert json.loads((out / "metadata.json").read_text())["frames"] == 12


def test_user_terrain_and_water(tmp_path, small_config):
    terrain = make_terrain("fractal_seabed", 1, (-3, 20, -6, 6), 0.04)
    path = save_terrain_npz(terrain, tmp_path / "bathy.npz")
    assert load_terrain(path).shape == terrain.shape
    out = tmp_path / "user"
    assert (
        main(
            [
                "simulate",
                "scenario",
                "sim1",
                "--out",
                str(out),
                "--frames",
                "1",
                "--config",
                small_config,
                "--terrain",
                str(path),
                "--water",
                "3C",
                "--no-progress",
            ]
        )
        == 0
    )
    assert DatasetReader(out).metadata["water_type"] == "3C"


def test_geotiff_terrain(tmp_path):
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    heights = np.add.outer(np.arange(20.0), np.arange(30.0)).astype(np.float32) * 0.01  # rows north -> south
    path = tmp_path / "bathy.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        height=20,
        width=30,
        count=1,
        dtype="float32",
        transform=from_origin(100.0, 50.0, 0.5, 0.5),
    ) as dst:
        dst.write(heights, 1)
    terrain = load_terrain(path)
    assert terrain.shape == (30, 20) and terrain.resolution_m == 0.5
    # the north-west pixel (row 0, col 0) is at easting 100.25, northing 49.75
    assert terrain.height_m(100.25, 49.75) == pytest.approx(0.0)
    assert terrain.height_m(100.25 + 0.5 * 29, 49.75) == pytest.approx(0.29)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["scenario", "sim3"], "scenario 'sim3' unknown"),
        (["scenario", "sim1", "--water", "IV"], "Jerlov"),
        (["scenario", "sim1", "--frames", "0"], "--frames"),
        (["dataset", "--images", "0"], "--images"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path, capsys, args, match):
    assert main(["simulate", *args, "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


def test_negative_altitude_and_camera_below_terrain(tmp_path, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("altitude_m: -1.0\n")
    assert main(["simulate", "scenario", "sim2", "--out", str(tmp_path / "a"), "--config", str(cfg)]) == 2
    assert "altitude_m" in capsys.readouterr().err
    cfg.write_text("altitude_m: 0.2\n")  # sim2's crests rise above 0.2 m
    assert main(["simulate", "scenario", "sim2", "--out", str(tmp_path / "b"), "--config", str(cfg)]) == 2
    assert "below the terrain" in capsys.readouterr().err


def test_sunless_dataset_records_the_light(tmp_path, small_config):
    out = tmp_path / "dark"
    args = ["simulate", "dataset", "--out", str(out), "--images", "3", "--config", small_config]
    assert main([*args, "--workers", "1", "--sunless-fraction", "1", "--no-progress"]) == 0
    header, *rows = (out / "frames.csv").read_text().splitlines()
    sun_column = header.split(",").index("sun")
    assert [row.split(",")[sun_column] for row in rows] == ["False"] * 3
    assert json.loads((out / "metadata.json").read_text())["sunless_fraction"] == 1.0
    # Lamps alone still light the frame: not a black image.
    image = DatasetReader(out).image(0)
    assert image.mean() > 5


def test_hazy_dataset_records_each_frames_haze(tmp_path, small_config):
    out = tmp_path / "hazy"
    args = ["simulate", "dataset", "--out", str(out), "--images", "3", "--config", small_config, "--workers", "1"]
    assert main([*args, "--backscatter-gain", "0.5", "2", "--no-progress"]) == 0
    header, *rows = (out / "frames.csv").read_text().splitlines()
    column = header.split(",").index("backscatter_gain")
    gains = [float(row.split(",")[column]) for row in rows]
    assert all(0.5 <= g <= 2.0 for g in gains) and len(set(gains)) == 3
    assert json.loads((out / "metadata.json").read_text())["backscatter_gain_range"] == [0.5, 2.0]
    # Resuming with another range, or without the option, is refused; a folder made without the option keeps
    # resuming without it.
    assert main([*args, "--backscatter-gain", "0.5", "1", "--no-progress"]) != 0
    assert main([*args, "--no-progress"]) != 0
    plain = tmp_path / "plain"
    plain_args = [
        "simulate",
        "dataset",
        "--out",
        str(plain),
        "--images",
        "2",
        "--config",
        small_config,
        "--workers",
        "1",
    ]
    assert main([*plain_args, "--no-progress"]) == 0
    assert "backscatter_gain_range" not in json.loads((plain / "generation.json").read_text())
    assert main([*plain_args, "--backscatter-gain", "1", "1", "--no-progress"]) == 0


def test_camera_envelope_is_drawn_per_frame_and_recorded(tmp_path, small_config, capsys):
    out = tmp_path / "wide"
    args = ["simulate", "dataset", "--out", str(out), "--images", "3", "--config", small_config, "--workers", "1"]
    envelope = ["--fov", "40", "100", "--pitch-down", "0", "45", "--altitude", "0.5", "2.5"]
    assert main([*args, *envelope, "--no-progress"]) == 0
    with open(out / "frames.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert all(40 <= float(r["horizontal_fov_deg"]) <= 100 for r in rows)
    assert all(0 <= float(r["pitch_down_deg"]) <= 45 and 0.5 <= float(r["altitude_m"]) <= 2.5 for r in rows)
    recorded = json.loads((out / "metadata.json").read_text())["camera_envelope"]
    assert recorded == {"altitude_m": [0.5, 2.5], "pitch_down_deg": [0.0, 45.0], "horizontal_fov_deg": [40.0, 100.0]}
    # Resuming with another envelope, or without it, is refused; the same one resumes.
    assert main([*args, "--fov", "40", "90", "--pitch-down", "0", "45", "--altitude", "0.5", "2.5"]) != 0
    assert main([*args, "--no-progress"]) != 0
    assert main([*args, *envelope, "--no-progress"]) == 0
    capsys.readouterr()
    assert main([*args, "--fov", "100", "40"]) != 0
    assert "--fov: needs 10 <= low <= high <= 170" in capsys.readouterr().err


def _made_dataset(out, small_config):
    """Make a two-frame dataset at `out`; returns its command (without --no-progress), its generation.json
    and that record as read back, to be edited as an earlier version would have written it."""
    args = ["simulate", "dataset", "--out", str(out), "--images", "2", "--config", small_config, "--workers", "1"]
    assert main([*args, "--no-progress"]) == 0
    record = out / "generation.json"
    return args, record, json.loads(record.read_text())


def test_folder_made_before_a_config_field_existed_still_resumes(tmp_path, small_config, capsys):
    args, record, request = _made_dataset(tmp_path / "old", small_config)
    # As a version before `backscatter_gain` existed wrote it: the frames are those of the default, 1.
    del request["config"]["optics"]["backscatter_gain"]
    record.write_text(json.dumps(request))
    assert main([*args, "--no-progress"]) == 0
    # A field this version does not know is another config, refused.
    request["config"]["optics"]["haze_from_the_future"] = 1.0
    record.write_text(json.dumps(request))
    assert main([*args, "--no-progress"]) != 0
    assert "config" in capsys.readouterr().err


def test_folder_made_before_the_extent_was_recorded_resumes_only_on_its_terrains(tmp_path, small_config, capsys):
    args, record, request = _made_dataset(tmp_path / "small_terrains", small_config)
    assert request["terrain_extent_m"] == list(terrain_extent())
    # As versions before the extent was recorded wrote it: their frames are of 10 x 8 m terrains, which
    # resuming with today's default terrains would mix in.
    del request["terrain_extent_m"]
    record.write_text(json.dumps(request))
    assert main([*args, "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "terrain_extent_m" in err and len(err.strip().splitlines()) == 1
    assert main([*args, "--terrain-extent", *(f"{v:g}" for v in UNRECORDED_TERRAIN_EXTENT_M), "--no-progress"]) == 0


def test_terrain_extent_option_sizes_the_generated_terrains(tmp_path, small_config, capsys, monkeypatch):
    import reefmap.sim.dataset_render as simulate

    extents = []
    make = simulate.make_terrain

    def recording_make_terrain(family, seed, extent_m, *args, **kwargs):
        extents.append(tuple(extent_m))
        return make(family, seed, extent_m, *args, **kwargs)

    monkeypatch.setattr(simulate, "make_terrain", recording_make_terrain)
    out = tmp_path / "small_terrains"
    args = ["simulate", "dataset", "--out", str(out), "--images", "11", "--config", small_config, "--workers", "1"]
    assert main([*args, "--terrain-extent", "-1", "9", "-4", "4", "--no-progress"]) == 0
    assert extents == [(-1.0, 9.0, -4.0, 4.0)] * 2  # two terrains of ten frames
    assert json.loads((out / "generation.json").read_text())["terrain_extent_m"] == [-1.0, 9.0, -4.0, 4.0]
    assert DatasetReader(out).metadata["terrain_extent_m"] == [-1.0, 9.0, -4.0, 4.0]
    capsys.readouterr()
    # Resuming on the default terrains would mix two terrain sizes in one folder.
    assert main([*args, "--no-progress"]) != 0
    err = capsys.readouterr().err
    assert "terrain_extent_m" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "extent, words",
    [
        (["0", "9", "-4", "4"], "vehicle's area"),
        (["9", "-1", "-4", "4"], "X0 < X1"),
        (["-1", "9", "-4", "inf"], "finite"),
    ],
)
def test_bad_terrain_extent_is_a_clear_error(tmp_path, capsys, extent, words):
    out = tmp_path / "bad"
    assert main(["simulate", "dataset", "--out", str(out), "--images", "2", "--terrain-extent", *extent]) != 0
    err = capsys.readouterr().err
    assert "--terrain-extent" in err and words in err and len(err.strip().splitlines()) == 1
    assert not (out / "frames.csv").exists()


def test_terrain_extent_and_terrain_file_exclude_each_other(tmp_path, capsys):
    terrain = tmp_path / "t.npz"
    save_terrain_npz(make_terrain("fractal_seabed", 0, (-1.0, 9.0, -4.0, 4.0), 0.1), terrain)
    args = ["simulate", "dataset", "--out", str(tmp_path / "d"), "--images", "1", "--terrain", str(terrain)]
    assert main([*args, "--terrain-extent", "-1", "9", "-4", "4"]) != 0
    err = capsys.readouterr().err
    assert "--terrain-extent" in err and "--terrain" in err and len(err.strip().splitlines()) == 1


def test_terrain_extent_help_gives_the_default(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "dataset", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "default " + " ".join(f"{v:g}" for v in TERRAIN_EXTENT_M) in help_text


@pytest.mark.parametrize("gain", [["0", "1"], ["2", "1"], ["nan", "1"]])
def test_bad_haze_range_is_a_clear_error(tmp_path, small_config, capsys, gain):
    out = tmp_path / "bad"
    args = ["simulate", "dataset", "--out", str(out), "--images", "2", "--backscatter-gain", *gain]
    assert main(args) != 0
    err = capsys.readouterr().err
    assert "--backscatter-gain" in err and len(err.strip().splitlines()) == 1
    assert not (out / "frames.csv").exists()


def test_bad_sunless_fraction_is_a_clear_error(tmp_path, small_config, capsys):
    out = tmp_path / "bad"
    args = ["simulate", "dataset", "--out", str(out), "--images", "2", "--sunless-fraction", "2"]
    assert main(args) != 0
    assert "--sunless-fraction" in capsys.readouterr().err
    assert not (out / "frames.csv").exists()


def test_resuming_with_other_settings_is_refused(tmp_path, small_config, capsys):
    out = tmp_path / "ds"
    args = ["simulate", "dataset", "--out", str(out), "--images", "2", "--config", small_config, "--workers", "1"]

    def snapshot() -> dict[str, bytes]:
        return {p.name: p.read_bytes() for p in [*(out / "images").iterdir(), out / "frames.csv"]}

    assert main([*args, "--no-progress"]) == 0
    before = snapshot()
    for extra, named in ((["--sunless-fraction", "0.5"], "sunless_fraction"), (["--seed", "4"], "seed")):
        assert main([*args, *extra, "--no-progress"]) != 0
        assert named in capsys.readouterr().err
    assert snapshot() == before
    # The same settings resume (nothing left to render).
    assert main([*args, "--no-progress"]) == 0
    (out / "generation.json").write_text("not json")
    assert main([*args, "--no-progress"]) != 0
    assert "generation.json" in capsys.readouterr().err


def test_a_dataset_is_not_written_into_a_folder_of_another_kind(tmp_path, small_config, capsys):
    """A scenario folder is no training set to resume, a training set no scenario to overwrite, and a folder of
    other files neither: one line each, the folder untouched."""
    scenario = tmp_path / "scenario"
    assert main(["simulate", "scenario", "sim2", "--out", str(scenario), "--frames", "3", "--no-progress"]) == 0
    before = sorted(p.relative_to(scenario) for p in scenario.rglob("*"))
    training = tmp_path / "training"
    dataset = ["simulate", "dataset", "--images", "2", "--config", small_config, "--workers", "1", "--no-progress"]
    assert main([*dataset, "--out", str(training)]) == 0
    capsys.readouterr()
    assert main([*dataset, "--out", str(scenario)]) == 2
    assert "holds a scenario folder" in capsys.readouterr().err
    assert sorted(p.relative_to(scenario) for p in scenario.rglob("*")) == before
    training_files = sorted(p.relative_to(training) for p in training.rglob("*"))
    assert main(["simulate", "scenario", "sim2", "--out", str(training), "--frames", "3", "--no-progress"]) == 2
    assert "holds a training dataset" in capsys.readouterr().err
    assert sorted(p.relative_to(training) for p in training.rglob("*")) == training_files
    other = tmp_path / "notes"
    other.mkdir()
    (other / "dive.txt").write_text("mine")
    assert main([*dataset, "--out", str(other)]) == 2
    assert "holds other files" in capsys.readouterr().err
    # a scenario folder is replaced whole by the next scenario into it
    assert main(["simulate", "scenario", "sim1", "--out", str(scenario), "--frames", "2", "--no-progress"]) == 0
    assert json.loads((scenario / "metadata.json").read_text())["scenario"] == "sim1"
    assert not (scenario / "images" / "000002.png").exists()


def _children(pid):
    """PIDs of the running processes whose parent is `pid` (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


@pytest.mark.slow
def test_the_rendering_workers_end_with_a_killed_parent(tmp_path):
    """SIGKILL the parent while its two workers render 512x384 frames: they are gone within a second (they
    watch their parent; the previous code's workers rendered on to the end of their terrain's frames, 4 s)."""
    import signal
    import subprocess
    import sys
    import time

    argv = [sys.executable, "-m", "reefmap.cli", "simulate", "dataset", "--out", str(tmp_path / "d"), "--images"]
    parent = subprocess.Popen([*argv, "80", "--workers", "2", "--no-progress"], stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2:
        time.sleep(0.2)
        workers = [p for p in _children(parent.pid) if "spawn_main" in _cmdline(p)]
    assert len(workers) == 2, "the pool did not start"
    time.sleep(3.0)  # into the rendering
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    killed = time.monotonic()
    while time.monotonic() - killed < 1.0 and [p for p in workers if _running(p)]:
        time.sleep(0.05)
    assert not [p for p in workers if _running(p)]


def _cmdline(pid):
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="ignore")
    except OSError:
        return ""


def _running(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def test_a_navigation_preset_dead_reckons_the_estimated_poses(tmp_path):
    import yaml

    runs = {}
    for nav in (None, "poor"):
        out = tmp_path / str(nav)
        extra = [] if nav is None else ["--nav", nav]
        assert main(["simulate", "scenario", "sim2", "--out", str(out), "--frames", "3", "--no-progress", *extra]) == 0
        runs[nav] = DatasetReader(str(out)).poses()
    assert yaml.safe_load((tmp_path / "poor" / "config.yaml").read_text())["nav"]["velocity_scale_sd"] == 0.01
    assert yaml.safe_load((tmp_path / "None" / "config.yaml").read_text())["nav"] is None
    for plain, poor in zip(runs[None], runs["poor"], strict=True):
        np.testing.assert_allclose(plain.map_from_base.matrix, poor.map_from_base.matrix)
        assert not np.allclose(plain.estimate.transform.matrix, poor.estimate.transform.matrix)

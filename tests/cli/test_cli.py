import json

import numpy as np
import pytest

from reefmap.cli import main
from reefmap.io.map_archive import load_map_npz


def test_demo_writes_its_outputs_and_maps_well(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "25", "--no-progress"]) == 0
    for name in ("map.npz", "metrics.json", "config.yaml", "map_overview.png"):
        assert (out / name).stat().st_size > 0, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 25
    assert metrics["rmse_m"] < 0.005
    assert metrics["bounds_containment"] > 0.95
    assert 0.5 < metrics["coverage"] <= 1.0
    grids, meta = load_map_npz(out / "map.npz")
    assert set(grids) == {"raw", "fused"}
    assert np.isfinite(grids["fused"]["elevation"]).sum() == metrics["observed_cells"]
    assert "config" in meta
    assert "reefmap demo summary" in capsys.readouterr().out


def test_demo_with_a_config_file_and_bad_config(tmp_path, capsys):
    cfg = tmp_path / "map.yaml"
    cfg.write_text("length_m: [6.0, 4.0]\nresolution_m: 0.04\n")
    assert main(["demo", "--out", str(tmp_path / "a"), "--frames", "10", "--no-progress", "--config", str(cfg)]) == 0
    assert "resolution_m: 0.04" in (tmp_path / "a" / "config.yaml").read_text()
    cfg.write_text("resolution: 0.04\n")
    assert main(["demo", "--out", str(tmp_path / "b"), "--frames", "10", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown key" in err[0] and "map.yaml" in err[0]


def test_demo_rejects_too_few_frames_and_unwritable_output(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "1"]) == 2
    assert "--frames" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["demo", "--out", str(blocker / "out"), "--frames", "3", "--no-progress"]) == 2
    assert "cannot write" in capsys.readouterr().err


def test_bench_writes_the_contract_keys(tmp_path):
    path = tmp_path / "bench.json"
    assert main(["bench", "--only", "mapping", "--repeats", "1", "--json", str(path)]) == 0
    record = json.loads(path.read_text())
    for key in ("map_update_hz", "fuse_hz_std_1cm", "fuse_hz_std_2cm", "octomap_insert_ratio", "machine", "versions"):
        assert key in record
    assert record["map_update_hz"] > 0 and record["octomap_insert_ratio"] > 0


def test_help_explains_commands(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "demo" in text and "bench" in text

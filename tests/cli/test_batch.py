"""`reefmap batch`: every dive into its own folder, a failing dive reported while the others go on."""

from __future__ import annotations

import json

import pytest

from reefmap.cli import main
from reefmap.cli.batch import dive_names


@pytest.fixture(scope="module")
def dives(tmp_path_factory):
    root = tmp_path_factory.mktemp("dives")
    assert main(["simulate", "scenario", "sim2", "--out", str(root / "sim2"), "--frames", "8", "--no-progress"]) == 0
    (root / "broken").mkdir()
    return root


def test_a_failing_dive_is_reported_and_the_others_are_mapped(dives, tmp_path, capsys):
    out = tmp_path / "batch"
    assert main(["batch", str(dives / "broken"), str(dives / "sim2"), "--out", str(out), "--formats", "npz"]) == 2
    batch = json.loads((out / "batch.json").read_text())
    assert (batch["ok"], batch["failed"]) == (1, 1)
    broken, good = batch["dives"]
    assert broken["status"] == "failed" and "broken" in broken["error"]
    assert good["status"] == "ok" and good["frames"] == 8 and good["observed_cells"] > 0
    assert (out / "sim2" / "map.npz").exists() and not (out / "broken" / "map.npz").exists()
    assert "1 of 2 dives failed" in capsys.readouterr().err


def test_dive_names_must_differ():
    assert dive_names(["a/dive1.bag", "b/dive2/", "c/dive3.mcap"]) == ["dive1", "dive2", "dive3"]
    with pytest.raises(ValueError, match="both map into dive1/"):
        dive_names(["a/dive1.bag", "b/dive1"])
    with pytest.raises(ValueError, match="no dives"):
        dive_names([])

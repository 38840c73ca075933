"""Output folders replaced as a whole: a kill at any moment leaves the old complete output or the new one."""

import json
import signal
import subprocess
import sys
import time

import pytest

from reefmap.io.map_archive import load_map_npz
from reefmap.io.output_folder import check_separate, staged_output


def test_a_failed_run_leaves_the_previous_output_and_a_finished_one_replaces_it_whole(tmp_path):
    out = tmp_path / "out"
    with staged_output(out) as work:
        (work / "a.txt").write_text("first")
        (work / "stale.txt").write_text("only in the first run")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "stale.txt"]
    with pytest.raises(RuntimeError), staged_output(out) as work:
        (work / "a.txt").write_text("second")
        raise RuntimeError("the run fails")
    assert (out / "a.txt").read_text() == "first"
    with staged_output(out) as work:
        (work / "a.txt").write_text("third")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"] and (out / "a.txt").read_text() == "third"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_the_leftovers_of_killed_runs_are_tidied_and_a_half_swap_is_put_back(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "out"
    (tmp_path / f".out.staging-{dead.pid}-x").mkdir()
    old = tmp_path / f".out.old-{dead.pid}"
    old.mkdir()
    (old / "a.txt").write_text("the previous output, swapped out when the run was killed")
    with pytest.raises(RuntimeError), staged_output(out):
        raise RuntimeError("fails at once")
    assert (out / "a.txt").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_file_or_an_input_is_no_output_folder(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OSError, match="exists and is not a folder"), staged_output(tmp_path / "file"):
        pass
    with pytest.raises(ValueError, match="would replace or lie inside the input"):
        check_separate(tmp_path / "data" / "maps", tmp_path / "data")
    with pytest.raises(ValueError, match="would replace or lie inside the input"):
        check_separate(tmp_path, tmp_path / "data")
    check_separate(tmp_path / "maps", tmp_path / "data", None)


def _consistent(out):
    """The folder holds one run's outputs: every file its summary names, and the map of that summary."""
    summary = json.loads((out / "summary.json").read_text())
    names = {name.rstrip("/") for name in summary["outputs"]} | {"summary.json", "config.yaml"}
    assert {p.name for p in out.iterdir()} == names
    _, metadata = load_map_npz(out / "map.npz")
    assert metadata["summary"]["frames"] == summary["frames"]
    return summary["frames"]


@pytest.mark.slow
def test_a_kill_at_any_moment_leaves_one_complete_run(tmp_path):
    from reefmap.cli import main

    data = tmp_path / "sim2"
    assert main(["simulate", "scenario", "sim2", "--out", str(data), "--frames", "6", "--no-progress"]) == 0
    out = tmp_path / "map"
    assert main(["map", str(data), "--out", str(out), "--no-progress"]) == 0
    assert _consistent(out) == 6
    argv = [sys.executable, "-m", "reefmap.cli", "map", str(data), "--out", str(out), "--every", "2", "--no-progress"]
    started = time.perf_counter()
    assert subprocess.run(argv, capture_output=True, timeout=300).returncode == 0
    whole_s = time.perf_counter() - started
    assert _consistent(out) == 3
    # killed by a signal at several moments of a run that maps 6 frames instead of 3
    argv[-2] = "1"
    for share, sig in ((0.4, signal.SIGINT), (0.85, signal.SIGKILL), (0.98, signal.SIGINT)):
        run = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(share * whole_s)
        run.send_signal(sig)
        run.wait(timeout=300)
        assert _consistent(out) in (3, 6)
    # the next run tidies what the killed ones left beside the folder
    assert main(["map", str(data), "--out", str(out), "--no-progress"]) == 0
    assert _consistent(out) == 6 and not [p for p in tmp_path.iterdir() if p.name.startswith(".map.")]

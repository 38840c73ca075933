"""The commands on a local Ray: the same bytes as the local processes, and a killed run resumed."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

from reefmap.cli import main

SMALL = "camera:\n  width_px: 64\n  height_px: 48\n"


def _files(root: Path) -> dict[str, bytes]:
    """Every file's bytes but a killed writer's temporary (`.NAME.*.tmp`: a resumed run leaves those younger than
    5 minutes, which may be another writer's, `reefmap.io.atomic.remove_stale_temporaries`)."""
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not (p.name.startswith(".") and p.name.endswith(".tmp"))
    }


def _dataset(out: Path, config: Path, images: int, *extra: str) -> list[str]:
    return ["simulate", "dataset", "--out", str(out), "--images", str(images), "--seed", "4", "--config",
            str(config), "--no-progress", *extra]  # fmt: skip


def test_a_dataset_rendered_on_ray_is_the_local_processes_bytes(tmp_path):
    config = tmp_path / "sim.yaml"
    config.write_text(SMALL)
    assert main(_dataset(tmp_path / "plain", config, 24, "--workers", "2")) == 0
    assert main(_dataset(tmp_path / "ray", config, 24, "--ray", "local")) == 0
    plain, on_ray = _files(tmp_path / "plain"), _files(tmp_path / "ray")
    assert len(plain) > 70 and plain == on_ray


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.slow
def test_a_killed_ray_run_leaves_no_process_and_resumes_to_the_same_bytes(tmp_path):
    config = tmp_path / "sim.yaml"
    config.write_text(SMALL)
    # enough frames that the run is still going when its first ones are on disk
    frames = 60
    assert main(_dataset(tmp_path / "plain", config, frames, "--workers", "2")) == 0
    out = tmp_path / "ray"
    argv = [sys.executable, "-m", "reefmap.cli", *_dataset(out, config, frames, "--ray", "local")]
    driver = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while (
        time.monotonic() < deadline
        and len(list((out / "images").glob("*.png")) if (out / "images").exists() else []) < 5
    ):
        time.sleep(0.1)
    assert driver.poll() is None, "the run ended before it could be killed"
    ray_processes = _descendants(driver.pid)
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and [p for p in ray_processes if _alive(p)]:
        time.sleep(0.2)
    assert not [p for p in ray_processes if _alive(p)], "Ray's processes outlived the killed run"
    rendered = len(list((out / "images").glob("*.png")))
    assert 0 < rendered < frames
    assert main(_dataset(out, config, frames, "--ray", "local")) == 0
    assert _files(out) == _files(tmp_path / "plain")


def test_a_batch_on_ray_maps_what_the_local_batch_maps(tmp_path):
    import json

    import numpy as np

    from reefmap.io.map_archive import load_map_npz

    dive = tmp_path / "sim2"
    assert main(["simulate", "scenario", "sim2", "--out", str(dive), "--frames", "8", "--no-progress"]) == 0
    (tmp_path / "broken").mkdir()
    inputs = [str(tmp_path / "broken"), str(dive)]
    assert main(["batch", *inputs, "--out", str(tmp_path / "local"), "--formats", "npz"]) == 2
    assert main(["batch", *inputs, "--out", str(tmp_path / "ray"), "--formats", "npz", "--ray", "local"]) == 2
    local, on_ray = (json.loads((tmp_path / f / "batch.json").read_text()) for f in ("local", "ray"))
    assert [r["status"] for r in on_ray["dives"]] == [r["status"] for r in local["dives"]] == ["failed", "ok"]
    assert on_ray["dives"][0]["error"] == local["dives"][0]["error"]
    a, b = (load_map_npz(tmp_path / f / "sim2" / "map.npz")[0]["fused"] for f in ("local", "ray"))
    for layer in ("elevation", "lower_bound", "upper_bound", "variance"):
        np.testing.assert_array_equal(a[layer], b[layer])


def test_experiment_seeds_on_ray_give_the_local_summary(tmp_path):
    import json

    args = ["experiment", "sim2", "--frames", "8", "--variants", "oracle", "--seeds", "3", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "local")]) == 0
    assert main([*args, "--out", str(tmp_path / "ray"), "--ray", "local"]) == 0
    local, on_ray = (json.loads((tmp_path / f / "summary.json").read_text()) for f in ("local", "ray"))
    assert on_ray == local
    for seed in (3,):
        a, b = (json.loads((tmp_path / f / f"seed_{seed}" / "metrics.json").read_text()) for f in ("local", "ray"))
        for timing in ("wall_s", "timings_s"):
            a.pop(timing), b.pop(timing)
        for variant in a["variants"].values():
            variant.pop("wall_s")
        for variant in b["variants"].values():
            variant.pop("wall_s")
        assert a == b
        assert (tmp_path / "ray" / f"seed_{seed}" / "map_overview.png").stat().st_size > 0

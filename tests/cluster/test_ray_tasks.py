"""The Ray engine on a local Ray (2 CPUs): results, a killed worker's task run again, no task outliving the
stream, and the one-line errors."""

from __future__ import annotations

import os
import time

import pytest

ray = pytest.importorskip("ray")

from reefmap.cluster import ray_session, run_tasks  # noqa: E402


@pytest.fixture
def session(local_ray):
    return local_ray


def _square(x):
    return x * x


def _die_once(marker):
    """Kill this worker the first time (as a machine lost or an OOM kill would), succeed when run again."""
    if not os.path.exists(marker):
        with open(marker, "w") as handle:
            handle.write(str(os.getpid()))
        os._exit(1)
    return os.getpid()


def _fail(_):
    raise ValueError("frame 3: corrupt")


def _slow_write(path):
    time.sleep(3.0)
    with open(path, "w") as handle:
        handle.write("ran")
    return path


def test_every_item_comes_back_with_its_index(session):
    assert session["CPU"] == 2
    results = dict(run_tasks(_square, range(9), max_in_flight=3))
    assert results == {i: i * i for i in range(9)}


def test_a_task_whose_worker_died_is_run_again(session, tmp_path):
    marker = tmp_path / "died"
    [(index, pid)] = list(run_tasks(_die_once, [str(marker)]))
    assert index == 0 and marker.exists() and int(marker.read_text()) != pid


def test_a_task_error_is_raised_as_itself(session):
    with pytest.raises(ValueError, match="frame 3: corrupt"):
        list(run_tasks(_fail, [0]))


def test_tasks_left_when_the_stream_stops_are_cancelled(session, tmp_path):
    stream = run_tasks(_slow_write, [str(tmp_path / f"{i}.txt") for i in range(6)], max_in_flight=6)
    next(stream)
    stream.close()
    time.sleep(4.0)
    # two ran on the two CPUs (one read, one finishing as it was cancelled at most); the queued four never did
    assert len(list(tmp_path.iterdir())) <= 2


def test_bad_addresses_are_one_line():
    with pytest.raises(ValueError, match="--ray: give an address"):
        with ray_session(""):
            pass

"""The watchdog of a local Ray: once the process it watches is gone, the processes that process started (and
theirs) are killed, and nothing else is."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from reefmap.cluster.reaper import _descendants, _stat, watch

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the watchdog reads /proc")

# a driver that starts a child, which starts a grandchild, then waits: the grandchild's pid on stdout
_DRIVER = (
    "import subprocess, sys, time\n"
    "child = subprocess.Popen([sys.executable, '-c', "
    '\'import subprocess, sys, time; g = subprocess.Popen(["sleep", "300"]); print(g.pid, flush=True); '
    "time.sleep(300)'], stdout=sys.stdout)\n"
    "time.sleep(300)\n"
)


def _alive(pid: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[2] != "Z"


def test_stat_reads_parent_start_and_state_and_none_when_gone():
    parent, started, state = _stat(os.getpid())
    assert parent == os.getppid() and started > 0 and state == "R"
    gone = subprocess.Popen(["true"])
    gone.wait()
    assert _stat(gone.pid) is None


def test_the_descendants_of_a_process_and_not_the_skipped_one():
    driver = subprocess.Popen([sys.executable, "-c", _DRIVER], stdout=subprocess.PIPE, text=True)
    try:
        grandchild = int(driver.stdout.readline())
        found = _descendants(driver.pid, skip=-1)
        assert grandchild in found and len(found) == 2
        assert found[grandchild] == _stat(grandchild)[1]
        assert _descendants(driver.pid, skip=grandchild).keys() == found.keys() - {grandchild}
    finally:
        for pid in _descendants(driver.pid, skip=-1):
            os.kill(pid, signal.SIGKILL)
        driver.kill()
        driver.wait()


def test_a_killed_driver_takes_its_descendants_with_it():
    driver = subprocess.Popen([sys.executable, "-c", _DRIVER], stdout=subprocess.PIPE, text=True)
    grandchild = int(driver.stdout.readline())
    # the watchdog's loop in a thread here (its first note of the tree at once, no interpreter to start)
    reaper = threading.Thread(target=watch, args=(driver.pid, 0.05), daemon=True)
    reaper.start()
    bystander = subprocess.Popen(["sleep", "300"])
    try:
        time.sleep(0.5)
        driver.kill()
        driver.wait()
        reaper.join(timeout=60)
        assert not reaper.is_alive()
        for _ in range(100):
            if not _alive(grandchild):
                break
            time.sleep(0.05)
        assert not _alive(grandchild)
        assert _alive(bystander.pid)
    finally:
        bystander.kill()
        bystander.wait()
        if _alive(grandchild):
            os.kill(grandchild, signal.SIGKILL)


def test_watch_returns_at_once_for_a_process_already_gone():
    gone = subprocess.Popen(["true"])
    gone.wait()
    watch(gone.pid, period_s=0.01)

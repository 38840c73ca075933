"""A watchdog for a local Ray: when the command that started it dies without shutting it down (SIGKILL, the OOM
killer), the processes Ray started for it are killed too.

Ray's raylet and workers end with their driver, but agents it starts can stay behind, reparented to init
(ray-project/ray #52385). The watchdog is a small process that notes the driver's descendants every half
second with their start times (so that a reused process id is never killed) and kills those still alive once
the driver is gone. Linux only (it reads /proc); elsewhere `start_reaper` starts nothing.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

__all__ = ["start_reaper", "watch"]


def _stat(pid: int) -> tuple[int, int, str] | None:
    """(parent pid, start time in clock ticks, state) of a process, None when it is gone."""
    # a scan reads every process's stat twice a second: os.open / os.read costs a fifth of pathlib's read_text
    try:
        handle = os.open(f"/proc/{pid}/stat", os.O_RDONLY)
        try:
            data = os.read(handle, 4096)
        finally:
            os.close(handle)
        fields = data.rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return int(fields[1]), int(fields[19]), fields[0].decode()


def _descendants(root: int, skip: int) -> dict[int, int]:
    """{pid: start time} of every descendant of `root` but `skip`."""
    children: dict[int, list[tuple[int, int]]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit() and (stat := _stat(int(name))) is not None:
            children.setdefault(stat[0], []).append((int(name), stat[1]))
    found: dict[int, int] = {}
    todo = [root]
    while todo:
        for pid, started in children.get(todo.pop(), []):
            if pid != skip and pid not in found:
                found[pid] = started
                todo.append(pid)
    return found


def watch(driver: int, period_s: float = 0.5) -> None:
    """Note `driver`'s descendants until it is gone, then kill the ones still running (the watchdog's loop)."""
    me = os.getpid()
    known: dict[int, int] = {}
    while (stat := _stat(driver)) is not None and stat[2] != "Z":
        known.update(_descendants(driver, me))
        time.sleep(period_s)
    for pid, started in known.items():
        now = _stat(pid)
        if now is not None and now[1] == started:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


def start_reaper() -> subprocess.Popen | None:
    """Start the watchdog of this process (None off Linux); terminate it after a clean shutdown."""
    if not sys.platform.startswith("linux"):
        return None
    code = "import sys; from reefmap.cluster.reaper import watch; watch(int(sys.argv[1]))"
    return subprocess.Popen(
        [sys.executable, "-c", code, str(os.getpid())],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )

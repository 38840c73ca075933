"""Timing helpers and the machine/version record every benchmark JSON carries."""

from __future__ import annotations

import os
import platform
import statistics
import subprocess
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

__all__ = ["environment_record", "median_seconds"]


def median_seconds(
    func: Callable[[], object], repeats: int, warmup: int = 2, setup: Callable[[], object] | None = None
) -> float:
    """Median wall time of `func()` over `repeats` runs after `warmup` untimed runs; `setup()` runs untimed
    before each call.

    Raises:
        ValueError: if repeats < 1.
    """
    if repeats < 1:
        raise ValueError(f"repeats: must be >= 1, got {repeats}")
    for _ in range(warmup):
        if setup is not None:
            setup()
        func()
    times = []
    for _ in range(repeats):
        if setup is not None:
            setup()
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parents[3]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def cpu_model_name(cpuinfo: str | os.PathLike = "/proc/cpuinfo") -> str | None:
    """The CPU's model name from Linux's /proc/cpuinfo, None where there is none (other systems).

    Speed figures are only comparable on the same CPU model: platform.processor() says just "x86_64" on
    Linux, and one virtual machine can run on hosts about 3x apart in speed.
    """
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        return None
    return None


def environment_record() -> dict[str, object]:
    """Machine, versions and commit for a benchmark JSON."""
    versions = {}
    for name in (
        "reefmap",
        "numpy",
        "numba",
        "scipy",
        "torch",
        "onnxruntime",
        "opencv-python-headless",
        "octomap-python",
    ):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_model": cpu_model_name(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
        },
        "versions": versions,
        "commit": _git_commit(),
    }

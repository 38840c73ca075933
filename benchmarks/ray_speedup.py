"""Ray against the local processes: `reefmap simulate dataset` of the same frames both ways, timed A/B.

    python benchmarks/ray_speedup.py [--images 200] [--repeats 1] [--json FILE]

Each run is the whole command in a fresh process (`python -m reefmap.cli simulate dataset`), so the times hold
Ray's start (a local Ray on this machine's cores) and the local pool's process start alike. Reports the median
wall time of each path, their ratio (Ray / local), whether the two folders hold the same bytes, the time of a
frame and of a task (a terrain's 10 frames) on one core (from the local run: its wall time times its cores over
the frames), and from it what N machines of this kind would take for 100,000 frames. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FRAMES_PER_TASK = 10


def _run(out: Path, images: int, *extra: str) -> float:
    argv = [sys.executable, "-m", "reefmap.cli", "simulate", "dataset", "--out", str(out), "--images", str(images)]
    started = time.perf_counter()
    subprocess.run([*argv, "--seed", "7", "--no-progress", *extra], check=True, capture_output=True)
    return time.perf_counter() - started


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args(argv)
    cores = os.cpu_count() or 1
    local_s, ray_s, same = [], [], True
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            local, on_ray = Path(tmp) / f"local{k}", Path(tmp) / f"ray{k}"
            local_s.append(_run(local, args.images, "--workers", str(cores)))
            ray_s.append(_run(on_ray, args.images, "--ray", "local"))
            same &= _files(local) == _files(on_ray)
    local_m, ray_m = statistics.median(local_s), statistics.median(ray_s)
    per_frame_s = (local_m * cores) / args.images
    report = {
        "images": args.images,
        "cores": cores,
        "local_processes_s": round(local_m, 2),
        "ray_local_s": round(ray_m, 2),
        "ray_over_local": round(ray_m / local_m, 3),
        "same_bytes": same,
        "per_frame_core_s": round(per_frame_s, 3),
        "task_core_s": round(per_frame_s * FRAMES_PER_TASK, 2),
        "estimate_100k_frames_h": {
            str(n): round(100_000 * per_frame_s / (n * cores) / 3600, 2) for n in (1, 4, 16, 64)
        },
    }
    print(json.dumps(report, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Ray against the local processes: `reefmap simulate dataset` of the same frames both ways, timed A/B.

    python benchmarks/ray_speedup.py [--images 200] [--repeats 1] [--json FILE]

Each run is the whole command in a fresh process (`python -m reefmap.cli simulate dataset`), three ways: the
local processes (`--workers` this machine's cores), `--ray local` (a Ray started and shut down by the command,
so its times hold Ray's start) and `--ray HOST:PORT` to a Ray already running on this machine (`ray start --head`
with the same cores, started before and stopped after that run alone, as a cluster outlives its commands).
Reports the median wall time of each, their ratios to the local processes, Ray's start (the difference of the
two Ray runs), whether the folders hold the same bytes, the time of a frame and of a task (a terrain's 10
frames) on one core (from the local run: its wall time times its cores over the frames), and from it what N
machines of this kind would take for 100,000 frames. A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FRAMES_PER_TASK = 10


def _run(out: Path, images: int, *extra: str, env: dict[str, str] | None = None) -> float:
    argv = [sys.executable, "-m", "reefmap.cli", "simulate", "dataset", "--out", str(out), "--images", str(images)]
    started = time.perf_counter()
    argv += ["--seed", "7", "--no-progress", *extra]
    subprocess.run(argv, check=True, capture_output=True, env={**os.environ, **(env or {})})
    return time.perf_counter() - started


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextlib.contextmanager
def _running_ray(cores: int):
    """A Ray head on this machine for the block (`ray start --head --block`, whose end stops what it started);
    yields its address once a driver can join it."""
    port = _free_port()
    ray_cli = str(Path(sys.executable).with_name("ray"))
    argv = [ray_cli, "start", "--head", "--block", "--port", str(port), "--num-cpus", str(cores)]
    argv += ["--include-dashboard=false", "--disable-usage-stats"]
    head = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    address = f"127.0.0.1:{port}"
    try:
        join = f"import ray; ray.init(address={address!r}); ray.shutdown()"
        env = {**os.environ, "RAY_AUTH_MODE": "token"}
        for _ in range(60):
            if subprocess.run([sys.executable, "-c", join], capture_output=True, env=env, timeout=120).returncode == 0:
                break
            time.sleep(1.0)
        else:
            raise RuntimeError(f"ray start --head on port {port} did not come up")
        yield address
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(timeout=60)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args(argv)
    cores = os.cpu_count() or 1
    local_s, ray_s, running_s, same = [], [], [], True
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            local, on_ray, on_running = (Path(tmp) / f"{way}{k}" for way in ("local", "ray", "running"))
            local_s.append(_run(local, args.images, "--workers", str(cores)))
            ray_s.append(_run(on_ray, args.images, "--ray", "local"))
            with _running_ray(cores) as address:
                running_s.append(_run(on_running, args.images, "--ray", address, env={"RAY_AUTH_MODE": "token"}))
            same &= _files(local) == _files(on_ray) == _files(on_running)
    local_m, ray_m, running_m = (statistics.median(t) for t in (local_s, ray_s, running_s))
    per_frame_s = (local_m * cores) / args.images
    report = {
        "images": args.images,
        "cores": cores,
        "local_processes_s": round(local_m, 2),
        "ray_local_s": round(ray_m, 2),
        "ray_over_local": round(ray_m / local_m, 3),
        "ray_running_s": round(running_m, 2),
        "ray_running_over_local": round(running_m / local_m, 3),
        "ray_start_s": round(ray_m - running_m, 2),
        "runs_s": {
            "local_processes": [round(t, 2) for t in local_s],
            "ray_local": [round(t, 2) for t in ray_s],
            "ray_running": [round(t, 2) for t in running_s],
        },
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

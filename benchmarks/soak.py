"""Soak benchmark: an hour of 5 Hz frames through the Pipeline, a fault every 100 frames.

    python benchmarks/soak.py [--minutes 60] [--mode classes|default] [--json FILE]

The reef scenario's first frames are rendered once and looped (each loop flown on along x, so the vehicle
keeps moving); every 100th frame carries a fault, in turn: a pose that is NaN (the pose source has none), a
pose 1e7 m out (a jump), a corrupt image (truncated PNG bytes through reefmap's decoder) and a stamp before the
previous frame's. Reports the frames mapped, the faults skipped, the peak RSS, and whether the final map is
valid (finite layers where observed, lower <= elevation <= upper, positive variances, the window at the
vehicle). A benchmark, not a test: it takes minutes to an hour.
"""

from __future__ import annotations

import argparse
import io
import json
import resource
import sys
import time

import numpy as np
from PIL import Image

from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.io.image_file import decode_image_file
from reefmap.mapping.config import MapConfig
from reefmap.pipeline.config import PipelineConfig
from reefmap.pipeline.pipeline import Pipeline
from reefmap.pipeline.stream import SourceFrame, map_stream
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.sim.config import SimConfig
from reefmap.sim.frames import simulate_scenario
from reefmap.sim.scenarios import make_scenario

FAULTS = ("nan_pose", "pose_jump", "corrupt_image", "out_of_order_stamp")
RATE_HZ = 5.0
LOOP_FRAMES = 60


def _loop(count: int):
    """`count` frames of the reef scenario's first LOOP_FRAMES, looped and flown on; with the faults."""
    sim = SimConfig()
    frames = list(simulate_scenario(make_scenario("reef", 0), sim, frames=range(LOOP_FRAMES)))
    loop_length_m = frames[-1].estimate.transform.translation_m[0] - frames[0].estimate.transform.translation_m[0]
    step_m = loop_length_m / (LOOP_FRAMES - 1)
    buffer = io.BytesIO()
    Image.fromarray(frames[0].image).save(buffer, format="PNG")
    truncated = buffer.getvalue()[: len(buffer.getvalue()) // 2]
    period_ns = round(1e9 / RATE_HZ)
    for k in range(count):
        source = frames[k % LOOP_FRAMES]
        shift = np.array([(k // LOOP_FRAMES) * (loop_length_m + step_m), 0.0, 0.0])
        pose = source.estimate
        pose = PoseWithCovariance(
            Transform(pose.transform.rotation, pose.transform.translation_m + shift), pose.covariance
        )
        stamp = k * period_ns
        fault = FAULTS[(k // 100) % len(FAULTS)] if k % 100 == 99 else None
        if fault == "nan_pose":
            yield SourceFrame(stamp, source.image, None, "pose log row with NaN: no pose"), fault
        elif fault == "pose_jump":
            far = Transform(pose.transform.rotation, pose.transform.translation_m + [1e7, 0.0, 0.0])
            yield SourceFrame(stamp, source.image, PoseWithCovariance(far, pose.covariance)), fault
        elif fault == "corrupt_image":
            try:
                image = decode_image_file(io.BytesIO(truncated), f"frame {k}", rgb=True)
            except ValueError as exc:
                yield SourceFrame(stamp, None, None, str(exc)), fault
                continue
            yield SourceFrame(stamp, image, pose), fault
        elif fault == "out_of_order_stamp":
            yield SourceFrame(stamp - 3 * period_ns, source.image, pose), fault
        else:
            yield SourceFrame(stamp, source.image, pose), None


def _valid(pipeline: Pipeline, last_xy: np.ndarray) -> dict:
    fused = pipeline.fused()
    elevation, lower, upper, var = (fused[k] for k in ("elevation", "lower_bound", "upper_bound", "variance"))
    seen = np.isfinite(elevation)
    ordered = bool(np.all(lower[seen] <= elevation[seen] + 1e-9) and np.all(elevation[seen] <= upper[seen] + 1e-9))
    finite = bool(np.all(np.isfinite(lower[seen])) and np.all(np.isfinite(upper[seen])) and np.all(var[seen] > 0))
    at_vehicle = bool(np.linalg.norm(np.asarray(fused.position_m) - last_xy) < 1.0)
    return {
        "observed_cells": int(seen.sum()),
        "bounds_ordered": ordered,
        "finite": finite,
        "window_at_vehicle": at_vehicle,
    }


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="length of the stream (default 60)")
    parser.add_argument("--mode", choices=["classes", "default"], default="default", help="the motion sensor or not")
    parser.add_argument("--json", help="write the figures to this file")
    args = parser.parse_args(argv)
    count = int(args.minutes * 60 * RATE_HZ)
    config = PipelineConfig().resolved() if args.mode == "default" else PipelineConfig()
    sim = SimConfig()
    estimator = RangeEstimator()
    motion = config.motion if args.mode == "default" else None
    pipeline = Pipeline(
        estimator, sim.camera.camera(), sim.camera.base_from_sensor(), MapConfig(), config.sensor, motion_config=motion
    )
    injected: dict[str, int] = dict.fromkeys(FAULTS, 0)
    last_xy = np.zeros(2)

    def frames():
        nonlocal last_xy
        for frame, fault in _loop(count):
            if fault:
                injected[fault] += 1
            elif frame.pose is not None:
                last_xy = frame.pose.transform.translation_m[:2]
            yield frame

    started = time.perf_counter()
    run = map_stream(frames(), pipeline, name="soak")
    wall_s = time.perf_counter() - started
    figures = {
        "minutes_of_stream": args.minutes,
        "mode": args.mode,
        "frames": count,
        "frames_mapped": run.frames,
        "faults_injected": injected,
        "frames_skipped": dict(run.skipped),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "wall_s": round(wall_s, 1),
        "map": _valid(pipeline, last_xy),
    }
    print(json.dumps(figures, indent=2))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(figures, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

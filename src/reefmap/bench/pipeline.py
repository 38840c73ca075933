"""End-to-end benchmark: `end_to_end_fps` and the stereo peer.

- end_to_end_fps: per camera frame, range inference (shipped model, default backend) + sensor model + map
  update (motion update, window move, Kalman update) on the live robot-centric map (MapConfig(): 5 x 5 m at
  2 cm), with fusion of the whole map at 5 Hz beside it; rendering excluded (frames are rendered first).
  A second of stream holds fps frames and 5 fusions: fps = (1 - 5 t_fuse) / t_frame, with t_frame and t_fuse
  the medians. The parts are reported too (`frame_inference_ms`, `frame_sensor_map_ms`, `fuse_ms`).
  The pipeline is the default one (`PipelineConfig().motion`: the posterior sensor, two plane sweeps a frame),
  timed over the frames after the stream holds the longest lag (before that, a frame sweeps fewer sources).
- pose_refine_ms: of the default's frame, the refinement of its sources' relative poses from the images
  (`reefmap.ranging.motion.pose_refine`, both sources), median over the same frames.
  The map has its dive map on (`MapConfig.dive_map`, the default): the cells the window leaves are folded in.
- end_to_end_fps_no_dive: the default with the dive map off.
- end_to_end_fps_gated: the same with the gated motion sensor (`gated_motion_config()`).
- end_to_end_fps_classes: the same with the class edges measuring (no motion sensor).
  The four pipelines take the same frames in turn, alternating frame by frame in one process, so that a host
  whose speed drifts during the run weighs on all alike (timed one after the other, one run on the 2-core VM
  read the dive map as 10 ms a frame dearer; alternated, it costs 0.2 ms).
- stereo_sgbm_ratio: our per-frame ranging time (inference) over OpenCV StereoSGBM's on the same frame's
  stereo pair (the simulator's right image); below 1 means the network is faster.
"""

from __future__ import annotations

import statistics
import time

from reefmap.bench.timing import median_seconds
from reefmap.mapping.config import MapConfig
from reefmap.peers.stereo import SgbmStereo
from reefmap.pipeline.config import PipelineConfig
from reefmap.pipeline.motion_sensor import gated_motion_config
from reefmap.pipeline.pipeline import Pipeline
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.sim.config import SimConfig
from reefmap.sim.frames import simulate_scenario
from reefmap.sim.scenarios import make_scenario

__all__ = ["FUSION_RATE_HZ", "run_pipeline_bench"]

FUSION_RATE_HZ = 5.0


def run_pipeline_bench(repeats: int = 30) -> dict[str, float]:
    """Run the end-to-end benchmark over `max(repeats, 10)` frames of the reef scenario; returns the figures."""
    sim = SimConfig()
    scenario = make_scenario("reef", 0)
    count = min(max(repeats, 10), len(scenario.path))
    frames = list(simulate_scenario(scenario, sim, stereo=True, frames=range(count)))
    estimator = RangeEstimator()
    estimator.probabilities(frames[0].image)  # warm
    camera, mount = sim.camera.camera(), sim.camera.base_from_sensor()
    motion = PipelineConfig().motion
    pipelines = {
        "default": Pipeline(estimator, camera, mount, MapConfig(), motion_config=motion),
        "no_dive": Pipeline(estimator, camera, mount, MapConfig(dive_map=False), motion_config=motion),
        "gated": Pipeline(estimator, camera, mount, MapConfig(), motion_config=gated_motion_config()),
        "classes": Pipeline(estimator, camera, mount, MapConfig()),
    }
    times = _time_streams(pipelines, frames, max(motion.sweep.lags_frames))
    frame_s, inference_s, fuse_s, refine_s = times["default"]
    no_dive_s, gated_s, classes_s = (times[name][0] for name in ("no_dive", "gated", "classes"))
    t_frame, t_fuse, t_inference = (statistics.median(v) for v in (frame_s, fuse_s, inference_s))
    stereo = SgbmStereo(sim.camera.camera(), sim.camera.stereo_baseline_m)
    pair = frames[len(frames) // 2]
    stereo_s = median_seconds(lambda: stereo(pair.image, pair.right_image), repeats=max(5, repeats // 3))
    return {
        "end_to_end_fps": (1.0 - FUSION_RATE_HZ * t_fuse) / t_frame,
        "end_to_end_fps_no_dive": (1.0 - FUSION_RATE_HZ * t_fuse) / statistics.median(no_dive_s),
        "end_to_end_fps_gated": (1.0 - FUSION_RATE_HZ * t_fuse) / statistics.median(gated_s),
        "end_to_end_fps_classes": (1.0 - FUSION_RATE_HZ * t_fuse) / statistics.median(classes_s),
        "frame_inference_ms": 1e3 * t_inference,
        "pose_refine_ms": 1e3 * statistics.median(refine_s),
        "frame_sensor_map_ms": 1e3 * (t_frame - t_inference),
        "fuse_ms": 1e3 * t_fuse,
        "stereo_sgbm_hz": 1.0 / stereo_s,
        "stereo_sgbm_ratio": t_inference / stereo_s,
    }


def _time_streams(pipelines: dict[str, Pipeline], frames: list, warm_up: int) -> dict[str, tuple[list[float], ...]]:
    """Per pipeline, (frame, inference, fusion, pose refinement) seconds of each frame after the first `warm_up`
    (the motion sensor's stream holds the longest lag from then on); the refinement's are 0 for sensors without
    it. The pipelines take each frame in turn, the first of them rotating from frame to frame, so that a host
    whose speed drifts over the run, and the caches one pipeline leaves the next, weigh on all alike."""
    names = list(pipelines)
    times: dict[str, tuple[list[float], ...]] = {name: ([], [], [], []) for name in names}
    for index, frame in enumerate(frames):
        for turn in range(len(names)):
            name = names[(index + turn) % len(names)]
            pipeline = pipelines[name]
            start = time.perf_counter()
            result = pipeline.process(frame.image, frame.stamp_ns, frame.estimate)
            elapsed = time.perf_counter() - start
            start = time.perf_counter()
            pipeline.fused()
            if index >= warm_up:
                frame_s, inference_s, fuse_s, refine_s = times[name]
                frame_s.append(elapsed)
                inference_s.append(result.inference_s)
                fuse_s.append(time.perf_counter() - start)
                refine_s.append(getattr(pipeline.motion, "last_refine_s", 0.0))
    return times

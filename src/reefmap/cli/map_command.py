"""`reefmap map INPUT --out DIR`: a dataset folder, an image folder with a pose log, or a ROS bag to a map.

Writes map.npz (raw and fused layers, geometry, frame, stamps, config), map.tif (GeoTIFF), map.ply (mesh),
map_bag/ (grid_map_msgs/GridMap in a ROS 2 MCAP bag), figures, summary.json and config.yaml.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from reefmap import __version__
from reefmap.cli.commands import CommandGroups, add_progress_option
from reefmap.config import config_to_dict
from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.io.atomic import write_json
from reefmap.io.config import load_config, save_config
from reefmap.io.frame_source import SourceFrame, in_window
from reefmap.io.map_archive import save_map_npz
from reefmap.mapping.grid import GridMap
from reefmap.pipeline.config import InputConfig, PipelineConfig
from reefmap.pipeline.pipeline import Pipeline
from reefmap.ranging.network.infer import RangeEstimator

__all__ = ["MapSource", "SourceOptions", "open_source", "run_map"]

logger = logging.getLogger(__name__)

EXPORTS = ("npz", "tif", "ply", "gridmap")
_SAMPLE_EVERY = 10  # keep every 10th accepted frame's image for the frames figure


@dataclass(frozen=True)
class SourceOptions:
    """How to read an input (the `reefmap map` flags)."""

    calib: str | None = None
    """Calibration file (required for image folders, overrides a bag's CameraInfo)."""
    poses: str | None = None
    """CSV pose log (image folders)."""
    pose_frame: str = "enu"
    """The pose log's frames: enu or ned."""
    image_topic: str | None = None
    """Bag image topic (None: the only one)."""
    pose_topic: str | None = None
    """Bag pose topic (None: the only one)."""
    camera_info_topic: str | None = None
    """Bag CameraInfo topic (None: the only one)."""


@dataclass
class MapSource:
    """What `reefmap map` needs of an input: camera, mounting, frames, and a description for the summary."""

    kind: str
    camera: PinholeCamera
    base_from_sensor: Transform
    frames: Callable[[int | None, int | None], Iterator[SourceFrame]]
    """(start_ns, end_ns) -> the frames in that window, in order."""
    first_stamp_ns: int
    frame_name: str
    report: dict = field(default_factory=dict)
    close: Callable[[], None] | None = None


def _dataset_source(path: Path, camera: PinholeCamera | None) -> MapSource:
    from reefmap.io.dataset import DatasetReader

    reader = DatasetReader(path)
    records = reader.poses()
    if not records:
        raise ValueError(f"{path}: the dataset has no poses")

    def frames(start_ns: int | None, end_ns: int | None) -> Iterator[SourceFrame]:
        for record in records:
            stamp = record.stamp_ns
            if not in_window(stamp, start_ns, end_ns):
                continue
            try:
                image = reader.image(record.frame)
            except ValueError as exc:
                yield SourceFrame(stamp, None, None, str(exc))
                continue
            yield SourceFrame(stamp, image, record.estimate)

    return MapSource(
        "dataset",
        camera or reader.camera(),
        reader.base_from_sensor(),
        frames,
        records[0].stamp_ns,
        "map (x forward, y left, z up): the frame of the dataset's estimated poses",
        {"first_frame": records[0].frame},
    )


def _default_mount(config: InputConfig, what: str) -> tuple[Transform, str]:
    if config.base_from_sensor is not None:
        return Transform.from_matrix(np.asarray(config.base_from_sensor)), "config input.base_from_sensor"
    from reefmap.sim.config import CameraConfig

    logger.warning(
        "%s: no camera mounting given; assuming the simulator's (0.2 m forward, 20 deg down). Set "
        "input.base_from_sensor in --config for your vehicle.",
        what,
    )
    return CameraConfig().base_from_sensor(), "simulator default (warned)"


def open_source(input_path: str, config: InputConfig, options: SourceOptions | None = None) -> MapSource:
    """Open a dataset folder, a ROS bag, or an image folder (with `options.poses` and `options.calib`).

    Raises:
        ValueError: a missing or unrecognised input, missing --poses / --calib, or any error of the readers.
    """
    from reefmap.io.bag import BagSource, is_bag
    from reefmap.io.calibration import load_calibration

    opts = options or SourceOptions()
    calib, poses, pose_frame = opts.calib, opts.poses, opts.pose_frame
    path = Path(input_path)
    if not path.exists():
        raise ValueError(f"{path}: input not found")
    camera = load_calibration(calib) if calib else None
    if path.is_dir() and (path / "metadata.json").exists():
        if poses:
            raise ValueError(f"{path}: a dataset folder holds its poses; --poses is for image folders")
        return _dataset_source(path, camera)
    if is_bag(path):
        if poses:
            raise ValueError(f"{path}: a bag holds its poses; --poses is for image folders")
        bag = BagSource(
            path,
            config,
            image_topic=opts.image_topic,
            pose_topic=opts.pose_topic,
            camera_info_topic=opts.camera_info_topic,
            camera=camera,
        )
        return MapSource(
            "bag",
            bag.camera,
            bag.base_from_sensor,
            bag.frames,
            bag.first_image_stamp_ns(),
            f"{bag.report.world_frame or 'odom'} (ENU, z up; REP-105), the frame of the bag's poses",
            bag.report.as_dict(),
            bag.close,
        )
    if path.is_dir():
        from reefmap.io.frame_source import ImageFolderSource
        from reefmap.io.pose_log import read_pose_log

        if not poses:
            raise ValueError(f"{path}: an image folder needs a pose log (--poses FILE.csv)")
        if camera is None:
            raise ValueError(f"{path}: an image folder needs the camera calibration (--calib FILE.yaml)")
        log, report = read_pose_log(poses, pose_frame, config.pose_noise, config.max_pose_gap_s)
        folder = ImageFolderSource(path, log)
        mount, mount_from = _default_mount(config, str(path))
        return MapSource(
            "images",
            camera,
            mount,
            folder.frames,
            folder.first_image_stamp_ns(),
            f"the pose log's world frame as ENU (z up){' (converted from NED)' if pose_frame == 'ned' else ''}",
            {"pose_log": report.as_dict(), "mount_from": mount_from, "images": len(folder)},
        )
    raise ValueError(
        f"{path}: not a dataset folder (metadata.json), a ROS bag (.bag, .db3, .mcap or a rosbag2 folder) "
        "or a folder of images"
    )


def _fit_to_model(camera: PinholeCamera, estimator: RangeEstimator) -> tuple[PinholeCamera, bool]:
    size = (estimator.width_px, estimator.height_px)
    if (camera.width_px, camera.height_px) == size:
        return camera, False
    scaled = camera.scaled(*size)
    logger.info(
        "images of %dx%d are resized to the model's %dx%d (camera scaled with them)",
        camera.width_px,
        camera.height_px,
        *size,
    )
    return scaled, True


def run_map(
    input_path: str,
    out_dir: str,
    *,
    model: str | None = None,
    config_path: str | None = None,
    options: SourceOptions | None = None,
    every: int = 1,
    start_s: float | None = None,
    end_s: float | None = None,
    exports: tuple[str, ...] = EXPORTS,
    origin: str | None = None,
    rerun_path: str | None = None,
    progress: bool = True,
) -> dict:
    """Map a recording; see the module for the outputs.

    `start_s` / `end_s` are seconds after the first image's stamp; `rerun_path`: also write a rerun recording.

    Raises:
        ValueError: bad input, options, model or config (one line, naming the input).
        OSError: the output folder is not writable.
    """
    from reefmap.cli.mapping import write_map_figures
    from reefmap.io.map_export import GeoOrigin, write_geotiff, write_grid_map_bag, write_ply

    if every < 1:
        raise ValueError(f"--every: must be >= 1, got {every}")
    if start_s is not None and end_s is not None and end_s < start_s:
        raise ValueError(f"--end ({end_s} s) lies before --start ({start_s} s)")
    unknown = sorted(set(exports) - set(EXPORTS))
    if unknown:
        raise ValueError(f"--formats: unknown {unknown}; choose from {', '.join(EXPORTS)}")
    geo = GeoOrigin.parse(origin) if origin else None
    # The configuration the pipeline runs (the map with the motion sensor's confirmation) is the one saved.
    config = (load_config(PipelineConfig, config_path) if config_path else PipelineConfig()).resolved()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"{out}: cannot create the output folder ({exc.strerror or exc})") from exc
    estimator = RangeEstimator(model)
    source = open_source(input_path, config.input, options)
    recording = None
    try:
        if rerun_path:
            from reefmap.viz.rerun_recording import RerunRecording

            recording = RerunRecording(rerun_path, estimator.bins)
        run = _map_frames(source, estimator, config, every, start_s, end_s, progress, input_path, recording)
        if recording is not None:
            recording.log_map(run.fused)
            recording.close()
    finally:
        if source.close is not None:
            source.close()
    save_config(config, out / "config.yaml")
    summary, fused, samples = run.summary, run.fused, run.state.samples
    metadata = {
        "frame": source.frame_name,
        "input": str(input_path),
        "input_kind": source.kind,
        "first_stamp_ns": summary["first_stamp_ns"],
        "last_stamp_ns": summary["last_stamp_ns"],
        "first_frame": source.report.get("first_frame"),
        "config": config_to_dict(config),
        "model": {"name": estimator.model_name, "dir": str(estimator.model_dir), "sha256": estimator.model_sha256},
        "summary": summary,
        "reefmap_version": __version__,
    }
    written = []
    if "npz" in exports:
        save_map_npz({"raw": run.raw, "fused": fused}, out / "map.npz", metadata=metadata)
        written.append("map.npz")
    if summary["observed_cells"]:
        if "tif" in exports:
            write_geotiff(fused, out / "map.tif", geo)
            written.append("map.tif")
        if "ply" in exports:
            write_ply(fused, out / "map.ply")
            written.append("map.ply")
    if "gridmap" in exports:
        write_grid_map_bag(fused, out / "map_bag", summary["last_stamp_ns"] or 0, frame_id=_ros_frame(source))
        written.append("map_bag/")
    title = f"reefmap map {Path(input_path).name}"
    written += write_map_figures(fused, None, out, title, np.array(run.state.trajectory).reshape(-1, 2))
    if samples:
        from reefmap.viz.frames import plot_frames

        chosen = [samples[k] for k in np.unique(np.linspace(0, len(samples) - 1, min(4, len(samples))).astype(int))]
        probs = [estimator.probabilities(image)[0] for _, image in chosen]
        plot_frames(
            [(image, p, None, f"t = {stamp * 1e-9:.2f} s") for (stamp, image), p in zip(chosen, probs, strict=True)],
            out / "frames.png",
            estimator.bins,
        )
        written.append("frames.png")
    if rerun_path:
        written.append(str(rerun_path))
    if source.kind == "dataset" and "npz" in exports and (Path(input_path) / "truth.npz").exists():
        from reefmap.cli.mapping import run_evaluate_map

        # a simulated dataset knows its truth: score the map and redraw the figures with the error map
        summary["metrics"] = run_evaluate_map(str(out), str(input_path), str(out))
        written += ["metrics.json", "truth_map.png"]
    summary["outputs"] = written
    write_json(out / "summary.json", summary)
    skipped = ", ".join(f"{n} {why}" for why, n in summary["skipped_by_reason"].items()) or "none"
    print(
        f"reefmap map ({source.kind}): {summary['frames']} frames mapped, {summary['frames_skipped']} skipped "
        f"({skipped}); {summary['frames_motion_measured']} measured from the camera's motion; "
        f"{summary['observed_cells']} cells observed; {summary['wall_s']:.1f} s -> {out}/ "
        f"({', '.join(written)})"
    )
    return summary


def _ros_frame(source: MapSource) -> str:
    world = source.report.get("world_frame") if source.kind == "bag" else ""
    return world.removesuffix("_ned") if world else "odom"


def _reason_kind(reason: str) -> str:
    """A short category of a skip reason for the counts ('pose gap of 1.2 s' -> 'pose gap')."""
    for key in ("pose gap", "before the pose log", "after the pose log", "corrupt", "not found", "encoding", "size"):
        if key in reason:
            return key
    return reason.split(":")[0][:40]


@dataclass
class _RunState:
    """What the frame loop accumulates."""

    skipped: Counter = field(default_factory=Counter)
    trajectory: list = field(default_factory=list)
    samples: list = field(default_factory=list)
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None
    size_checked: bool = False


def _map_one(
    frame: SourceFrame, pipeline: Pipeline, source: MapSource, resize: bool, state: _RunState, name, recording
) -> None:
    """Fuse one frame, or count why not. The first image's size must match the calibration (else every frame
    would be skipped): a mismatch there is an error, later a skipped frame."""
    if frame.skip_reason or frame.image is None or frame.pose is None:
        kind = _reason_kind(frame.skip_reason or "no pose")
        if state.skipped[kind] == 0:
            logger.warning("%s: frame at %d ns skipped: %s", name, frame.stamp_ns, frame.skip_reason)
        state.skipped[kind] += 1
        return
    h, w = frame.image.shape[:2]
    expected = (source.camera.width_px, source.camera.height_px)
    if (w, h) != expected:
        message = f"image size {w}x{h} differs from the calibration's {expected[0]}x{expected[1]}"
        if not state.size_checked:
            raise ValueError(f"{name}: {message}")
        if state.skipped["size"] == 0:
            logger.warning("%s: frame at %d ns skipped: %s", name, frame.stamp_ns, message)
        state.skipped["size"] += 1
        return
    state.size_checked = True
    image = frame.image
    camera = pipeline.camera
    if resize:
        image = np.asarray(Image.fromarray(image).resize((camera.width_px, camera.height_px), Image.BILINEAR))
    result = pipeline.process(image, frame.stamp_ns, frame.pose)
    if not result.accepted:
        state.skipped[_reason_kind(result.reason)] += 1
        return
    if state.first_stamp_ns is None:
        state.first_stamp_ns = frame.stamp_ns
    state.last_stamp_ns = frame.stamp_ns
    state.trajectory.append(frame.pose.transform.translation_m[:2].tolist())
    if (pipeline.frames_accepted - 1) % _SAMPLE_EVERY == 0:
        state.samples.append((frame.stamp_ns, image))
    if recording is not None:
        points = pipeline.last_measurements.points_map if pipeline.last_measurements is not None else np.zeros((0, 3))
        recording.log_frame(
            frame.stamp_ns, image, pipeline.last_probabilities, points, frame.pose.transform.translation_m
        )


@dataclass
class _RunResult:
    """The frame loop's outcome: the summary (for summary.json and the archive), the maps, what it kept."""

    summary: dict
    fused: GridMap
    raw: GridMap
    state: _RunState


def _map_frames(source, estimator, config, every, start_s, end_s, progress, input_path, recording) -> _RunResult:
    camera, resize = _fit_to_model(source.camera, estimator)
    pipeline = Pipeline(
        estimator, camera, source.base_from_sensor, config.map, config.sensor, motion_config=config.motion
    )
    start_ns = None if start_s is None else source.first_stamp_ns + round(start_s * 1e9)
    end_ns = None if end_s is None else source.first_stamp_ns + round(end_s * 1e9)
    state = _RunState()
    started = time.perf_counter()
    with tqdm(desc="map", unit="frame", disable=not progress) as bar:
        for k, frame in enumerate(source.frames(start_ns, end_ns)):
            if k % every:
                continue
            bar.update(1)
            _map_one(frame, pipeline, source, resize, state, input_path, recording)
    if pipeline.frames_accepted == 0:
        detail = ", ".join(f"{n} {why}" for why, n in state.skipped.items()) or "the input holds no frame in range"
        raise ValueError(f"{input_path}: no frame could be mapped ({detail})")
    fused = pipeline.fused()
    summary = {
        "frames": pipeline.frames_accepted,
        "frames_skipped": sum(state.skipped.values()),
        "frames_motion_measured": pipeline.frames_motion_measured,
        "skipped_by_reason": dict(state.skipped),
        "observed_cells": int(np.count_nonzero(np.isfinite(fused["elevation"]))),
        "first_stamp_ns": state.first_stamp_ns,
        "last_stamp_ns": state.last_stamp_ns,
        "wall_s": round(time.perf_counter() - started, 3),
        "model": str(estimator.model_dir),
        "input": str(input_path),
        "input_kind": source.kind,
        "camera": {"width_px": camera.width_px, "height_px": camera.height_px, "resized": resize},
        "input_report": source.report,
    }
    return _RunResult(summary, fused, pipeline.mapper.map.grid, state)


def register(groups: CommandGroups) -> None:
    """`reefmap map`."""
    mp = groups.top.add_parser(
        "map",
        help="map a recording: a dataset folder, an image folder + pose log, or a ROS bag",
        description="Map a recording with the range network, the sensor model and the elevation mapper. INPUT is "
        "a dataset folder (the simulator's format), a ROS 1 .bag / ROS 2 .db3 / .mcap bag (or its folder), or a "
        "folder of images named by their stamps with --poses and --calib. Writes map.npz, map.tif, map.ply, "
        "map_bag/ (grid_map_msgs/GridMap), figures, summary.json and config.yaml (docs/usage.md).",
    )
    mp.add_argument("input", help="dataset folder, bag, or image folder")
    mp.add_argument("--out", required=True, help="output folder")
    mp.add_argument("--model", help="model folder (default: the shipped model)")
    mp.add_argument(
        "--config", help="YAML pipeline config (sections map: MapConfig, sensor: SensorModelConfig, input: InputConfig)"
    )
    mp.add_argument("--calib", help="camera calibration: ROS camera_info, OpenCV FileStorage or Kalibr camchain YAML")
    mp.add_argument("--poses", help="CSV pose log for an image folder (columns: docs/usage.md)")
    mp.add_argument("--pose-frame", default="enu", choices=["enu", "ned"], help="the pose log's frames (default enu)")
    mp.add_argument("--image-topic", help="bag image topic (default: the only Image / CompressedImage topic)")
    mp.add_argument("--pose-topic", help="bag pose topic (default: the only Odometry / PoseWithCovarianceStamped)")
    mp.add_argument("--camera-info-topic", help="bag CameraInfo topic (default: the only one)")
    mp.add_argument("--every", type=int, default=1, help="use every N-th frame (default 1)")
    mp.add_argument("--start", type=float, help="first frame, seconds after the first image")
    mp.add_argument("--end", type=float, help="last frame, seconds after the first image")
    mp.add_argument("--formats", default="npz,tif,ply,gridmap", help="outputs to write (default npz,tif,ply,gridmap)")
    mp.add_argument("--origin", help="EASTING,NORTHING[,EPSG] of the map origin to georeference the GeoTIFF")
    mp.add_argument("--rerun", metavar="FILE.rrd", help='also write a rerun recording (pip install "reefmap[rerun]")')
    add_progress_option(mp)
    mp.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_map(
        args.input,
        args.out,
        model=args.model,
        config_path=args.config,
        options=SourceOptions(
            args.calib, args.poses, args.pose_frame, args.image_topic, args.pose_topic, args.camera_info_topic
        ),
        every=args.every,
        start_s=args.start,
        end_s=args.end,
        exports=tuple(f.strip() for f in args.formats.split(",") if f.strip()),
        origin=args.origin,
        rerun_path=args.rerun,
        progress=not args.no_progress,
    )

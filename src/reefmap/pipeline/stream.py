"""A recording through the pipeline: frames in order, each fused or counted as skipped with its reason, and
a few accepted frames kept (with their class probabilities) for the figures.

The readers of recordings (`reefmap.io`) yield `SourceFrame`s; `map_stream` is the frame loop of `reefmap
map`. Its memory does not grow with the recording: it keeps the vehicle's track as one (x, y) per accepted
frame and at most `MAX_SAMPLES` sample frames.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from reefmap.geometry.transform import PoseWithCovariance
from reefmap.mapping.dive_map import DiveMap
from reefmap.mapping.dive_tiles import needs_tiles
from reefmap.mapping.elevation_map import ElevationMap, fuse_map
from reefmap.mapping.grid import GridMap
from reefmap.mapping.memory import available_memory_bytes
from reefmap.pipeline.pipeline import Pipeline

__all__ = ["MAX_SAMPLES", "SourceFrame", "StreamResult", "map_stream", "skip_kind"]

logger = logging.getLogger(__name__)

MAX_SAMPLES = 8
"""Sample frames kept for the figures, spread evenly over the accepted frames."""

_SKIP_KINDS = (
    "pose jumps",
    "lies beyond",
    "too large",
    "not after the previous",
    "pose gap",
    "before the pose log",
    "after the pose log",
    "corrupt",
    "not found",
    "encoding",
    "size",
)


@dataclass
class SourceFrame:
    """One image of a recording: its stamp, the decoded image or why not, and the pose or why not."""

    stamp_ns: int
    image: NDArray[np.uint8] | None
    pose: PoseWithCovariance | None
    skip_reason: str = ""


def skip_kind(reason: str) -> str:
    """A short category of a skip reason for the counts ('pose gap of 1.2 s' -> 'pose gap')."""
    for key in _SKIP_KINDS:
        if key in reason:
            return key
    return reason.split(":")[0][:40]


@dataclass
class _Samples:
    """Every `stride`-th accepted frame, the stride doubling (and every other sample dropped) whenever
    `MAX_SAMPLES` are held: the kept frames stay evenly spread however long the recording."""

    stride: int = 1
    frames: list[tuple[int, NDArray[np.uint8], NDArray[np.float32]]] = field(default_factory=list)

    def offer(self, index: int, stamp_ns: int, image: NDArray, probabilities: NDArray | None) -> None:
        if index % self.stride or probabilities is None:
            return
        self.frames.append((stamp_ns, image, probabilities))
        if len(self.frames) > MAX_SAMPLES:
            self.frames = self.frames[::2]
            self.stride *= 2

    def chosen(self, count: int) -> list[tuple[int, NDArray[np.uint8], NDArray[np.float32]]]:
        """`count` of the kept frames, evenly spread, first and last included."""
        if not self.frames:
            return []
        picks = np.unique(np.linspace(0, len(self.frames) - 1, min(count, len(self.frames))).astype(int))
        return [self.frames[k] for k in picks]


@dataclass
class StreamResult:
    """What `map_stream` made of a recording.

    Attributes:
        fused: the fused robot-centric window at the end.
        raw: the window's raw layers.
        dive_fused: the whole dive fused (the window when the dive map is off); None for a dive written tile
            by tile (`reefmap.mapping.dive_tiles.needs_tiles`, with the memory available now: then
            `fused_tiles(dive_map, window)` gives it).
        dive_raw: the whole dive's raw layers (None with `dive_fused`).
        dive_map: the dive map (None when it is off).
        window: the live window at the end (the pipeline's).
        dive_stats: the dive map's counts (`DiveMap.stats`; empty when it is off).
        frames: accepted frames.
        skipped: skipped frames by `skip_kind`.
        frames_motion_measured: accepted frames measured from the camera's motion.
        pose_refinements: the sources' relative poses by the refinement's outcome (`Pipeline.pose_refinements`).
        map_lengths: the refined ones by what became of their length (`Pipeline.map_lengths`).
        fit_matches: their matches the epipolar fits kept and rejected (`Pipeline.fit_matches`).
        step_restarts: frames whose navigation step restarted the step filter, by reason (`Pipeline.step_restarts`).
        first_stamp_ns, last_stamp_ns: stamps of the first and the last accepted frame.
        trajectory_xy_m: (n, 2) the vehicle's map-frame (x, y) at each accepted frame, metres.
        track_stamps_ns: (n,) int64 stamps of the accepted frames.
        camera_track_m: (n, 3) the camera's optical centre in the map frame at each accepted frame, metres (the
            vehicle's base moved by the mounting: exact also where a tilting camera's base is a virtual one).
        samples: up to `MAX_SAMPLES` accepted frames as (stamp_ns, image, class probabilities (C, H, W)).
        wall_s: seconds the loop took.
    """

    fused: GridMap
    raw: GridMap
    dive_fused: GridMap | None
    dive_raw: GridMap | None
    dive_map: DiveMap | None
    window: ElevationMap
    dive_stats: dict[str, int]
    frames: int
    skipped: Counter
    frames_motion_measured: int
    pose_refinements: dict[str, int]
    map_lengths: dict[str, int]
    fit_matches: dict[str, int]
    step_restarts: dict[str, int]
    first_stamp_ns: int | None
    last_stamp_ns: int | None
    trajectory_xy_m: NDArray[np.float64]
    track_stamps_ns: NDArray[np.int64]
    camera_track_m: NDArray[np.float64]
    samples: list[tuple[int, NDArray[np.uint8], NDArray[np.float32]]]
    wall_s: float


def map_stream(
    frames: Iterable[SourceFrame],
    pipeline: Pipeline,
    *,
    name: str = "stream",
    progress: bool = False,
    on_accepted: Callable[[SourceFrame, Pipeline], None] | None = None,
) -> StreamResult:
    """Fuse every usable frame of a recording; count the others by why they were skipped.

    Args:
        frames: the recording's frames in order, at the pipeline camera's size.
        pipeline: the pipeline to run them through (with its estimator).
        name: the recording's name for warnings and errors.
        progress: show a progress bar.
        on_accepted: called after each accepted frame (a recording of the run, say).

    Returns:
        The maps, the counts, the track and the sample frames.

    Raises:
        ValueError: naming the recording, when no frame could be mapped.
    """
    skipped: Counter = Counter()
    samples = _Samples()
    trajectory: list[NDArray[np.float64]] = []
    track_stamps: list[int] = []
    camera_track: list[NDArray[np.float64]] = []
    started = time.perf_counter()
    for frame in tqdm(frames, desc="map", unit="frame", disable=not progress):
        if frame.skip_reason or frame.image is None or frame.pose is None:
            _count_skip(skipped, frame, frame.skip_reason or "no pose", name)
            continue
        result = pipeline.process(frame.image, frame.stamp_ns, frame.pose)
        if not result.accepted:
            skipped[skip_kind(result.reason)] += 1
            continue
        trajectory.append(frame.pose.transform.translation_m[:2].copy())
        track_stamps.append(frame.stamp_ns)
        camera_track.append(frame.pose.transform.apply(pipeline.base_from_sensor.translation_m))
        samples.offer(pipeline.frames_accepted - 1, frame.stamp_ns, frame.image, pipeline.last_probabilities)
        if on_accepted is not None:
            on_accepted(frame, pipeline)
    if pipeline.frames_accepted == 0:
        detail = ", ".join(f"{n} {why}" for why, n in skipped.items()) or "the input holds no frame in range"
        raise ValueError(f"{name}: no frame could be mapped ({detail})")
    dive, window = pipeline.mapper.dive, pipeline.mapper.map
    dive_raw = dive_fused = None
    if dive is None or not needs_tiles(dive, window, available_memory_bytes()):
        dive_raw, dive_scan = pipeline.mapper.dive_raw()
        dive_fused = fuse_map(dive_raw, dive_scan, pipeline.map_config)
    return StreamResult(
        fused=pipeline.fused(),
        raw=window.grid,
        dive_fused=dive_fused,
        dive_raw=dive_raw,
        dive_map=dive,
        window=window,
        dive_stats={} if dive is None else dive.stats,
        frames=pipeline.frames_accepted,
        skipped=skipped,
        frames_motion_measured=pipeline.frames_motion_measured,
        pose_refinements=pipeline.pose_refinements,
        map_lengths=pipeline.map_lengths,
        fit_matches=pipeline.fit_matches,
        step_restarts=pipeline.step_restarts,
        first_stamp_ns=track_stamps[0] if track_stamps else None,
        last_stamp_ns=track_stamps[-1] if track_stamps else None,
        trajectory_xy_m=np.array(trajectory, dtype=np.float64).reshape(-1, 2),
        track_stamps_ns=np.array(track_stamps, dtype=np.int64),
        camera_track_m=np.array(camera_track, dtype=np.float64).reshape(-1, 3),
        samples=samples.chosen(4),
        wall_s=round(time.perf_counter() - started, 3),
    )


def _count_skip(skipped: Counter, frame: SourceFrame, reason: str, name: str) -> None:
    kind = skip_kind(reason)
    if skipped[kind] == 0:
        logger.warning("%s: frame at %d ns skipped: %s", name, frame.stamp_ns, reason)
    skipped[kind] += 1

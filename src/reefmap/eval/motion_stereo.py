"""Ranges from the camera's motion scored against true ranges (`reefmap evaluate motion-stereo`): every n-th
frame of a sequence plane-swept against earlier frames, once per kind of relative pose, its block ranges
compared with the blocks' mean true range by band of true range.

The kinds of relative pose: from the true poses, from the estimated (navigation) poses, and the estimated ones
refined from the images as the default pipeline refines them (`refined_source_moves`: the pipeline is run over
the sequence with the estimated poses and each reference frame's refined relative poses are taken from it).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.pipeline.config import PipelineConfig
from reefmap.pipeline.pipeline import Pipeline, ProbabilityEstimator
from reefmap.ranging.motion.plane_sweep import (
    MotionStereoConfig,
    block_rays,
    grey_blocks,
    range_errors_by_band,
    sweep_blocks,
)

__all__ = ["SourceMoves", "block_means", "evaluate_motion_stereo", "moves_from_poses", "refined_source_moves"]

SourceMoves = Callable[[int, int], Transform]
"""(reference frame index, lag in frames) -> source_from_reference, the relative pose a sweep uses."""


def block_means(range_m: NDArray, downsample: int) -> NDArray[np.float64]:
    """(H / s, W / s) mean true range of each s x s block of (H, W) ranges; not finite where any of its pixels
    sees no surface."""
    h, w = range_m.shape
    blocks = range_m.astype(np.float64).reshape(h // downsample, downsample, w // downsample, downsample)
    return blocks.mean(axis=(1, 3))


def moves_from_poses(map_from_sensor: Sequence[Transform]) -> SourceMoves:
    """The relative poses of a sequence's camera poses (one per frame)."""
    return lambda index, lag: map_from_sensor[index - lag].inverse() @ map_from_sensor[index]


def references_of(frame_count: int, config: MotionStereoConfig, every: int) -> list[int]:
    """Every `every`-th frame index from the first with all its sources."""
    return list(range(max(config.lags_frames), frame_count, every))


def refined_source_moves(
    image: Callable[[int], NDArray[np.uint8]],
    stamps_ns: Sequence[int],
    map_from_base: Sequence[PoseWithCovariance],
    estimator: ProbabilityEstimator,
    camera: PinholeCamera,
    base_from_sensor: Transform,
    lags_frames: Sequence[int],
    references: Sequence[int],
) -> SourceMoves:
    """The relative poses the default pipeline sweeps with, refined from the images, at the reference frames.

    The pipeline (`PipelineConfig().motion` with `lags_frames` as its sources) maps the whole sequence with the
    given poses; after each reference frame its posterior sensor's source moves are kept.

    Args:
        image: index -> (H, W, 3) uint8 RGB frame.
        stamps_ns: each frame's stamp, increasing.
        map_from_base: each frame's (estimated) vehicle pose with its covariance.
        estimator: the range network (the refinement matches cells its posterior ranged).
        camera: the frames' camera.
        base_from_sensor: the camera's mounting.
        lags_frames: the sources, in frames before each reference.
        references: the frames whose relative poses are wanted.

    Returns:
        (index, lag) -> source_from_reference: refined, or the navigation's where the refinement fell back.

    Raises:
        ValueError: the pipeline skipped a frame (its lags would no longer be frames of the sequence).
    """
    motion = PipelineConfig().motion
    motion = replace(motion, sweep=replace(motion.sweep, lags_frames=tuple(lags_frames)))
    pipeline = Pipeline(estimator, camera, base_from_sensor, motion_config=motion)
    wanted, last = set(references), max(references)
    moves: dict[tuple[int, int], Transform] = {}
    for index in range(last + 1):
        result = pipeline.process(image(index), stamps_ns[index], map_from_base[index])
        if not result.accepted:
            raise ValueError(f"frame {index}: the pipeline skipped it ({result.reason})")
        if index in wanted:
            moves.update({(index, lag): move for lag, move in pipeline.motion.last_source_moves.items()})
    return lambda index, lag: moves[(index, lag)]


def evaluate_motion_stereo(
    frame_count: int,
    image: Callable[[int], NDArray[np.uint8]],
    true_range_m: Callable[[int], NDArray],
    camera: PinholeCamera,
    source_moves: Mapping[str, SourceMoves],
    config: MotionStereoConfig,
    every: int,
    name: str = "sequence",
) -> tuple[dict[str, dict], int]:
    """Median range errors per band of true range of the sweeps with each kind of pose.

    Args:
        frame_count: frames in the sequence (consecutive, as a stream).
        image: index -> (H, W, 3) uint8 RGB frame.
        true_range_m: index -> (H, W) true range, metres (inf: no surface).
        camera: the frames' camera.
        source_moves: per kind of relative pose ("true_pose", "estimated_pose", ...), the relative poses
            (`moves_from_poses`, `refined_source_moves`).
        config: the sweep (its lags are frames before each reference).
        every: every n-th frame from the first with all its sources is a reference.
        name: the sequence's name for errors.

    Returns:
        ({kind: `range_errors_by_band`}, number of reference frames).

    Raises:
        ValueError: every < 1, or too few frames for the lags.
    """
    if every < 1:
        raise ValueError(f"--every: must be >= 1, got {every}")
    references = references_of(frame_count, config, every)
    if not references:
        raise ValueError(
            f"{name}: {frame_count} frames, but the lags {list(config.lags_frames)} need more than "
            f"{max(config.lags_frames)}"
        )
    estimated: dict[str, list] = {name: [] for name in source_moves}
    truth = []
    grid = block_rays(camera, config.downsample)
    for index in references:
        truth.append(block_means(true_range_m(index), config.downsample))
        # each frame is read and reduced to grey blocks once, for every kind of pose
        reference = grey_blocks(image(index), config.downsample)
        sources = [grey_blocks(image(index - lag), config.downsample) for lag in config.lags_frames]
        for name, move in source_moves.items():
            moves = [move(index, lag) for lag in config.lags_frames]
            estimated[name].append(sweep_blocks(reference, sources, moves, camera, config, grid=grid).range_m)
    true_range = np.stack(truth)
    return {name: range_errors_by_band(np.stack(ranges), true_range) for name, ranges in estimated.items()}, len(
        references
    )

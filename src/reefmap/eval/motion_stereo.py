"""Ranges from the camera's motion scored against true ranges (`reefmap evaluate motion-stereo`): every n-th
frame of a sequence plane-swept against earlier frames, once per kind of pose, its block ranges compared with
the blocks' mean true range by band of true range."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.plane_sweep import (
    MotionStereoConfig,
    block_rays,
    grey_blocks,
    range_errors_by_band,
    sweep_blocks,
)

__all__ = ["block_means", "evaluate_motion_stereo"]


def block_means(range_m: NDArray, downsample: int) -> NDArray[np.float64]:
    """(H / s, W / s) mean true range of each s x s block of (H, W) ranges; not finite where any of its pixels
    sees no surface."""
    h, w = range_m.shape
    blocks = range_m.astype(np.float64).reshape(h // downsample, downsample, w // downsample, downsample)
    return blocks.mean(axis=(1, 3))


def evaluate_motion_stereo(
    frame_count: int,
    image: Callable[[int], NDArray[np.uint8]],
    true_range_m: Callable[[int], NDArray],
    camera: PinholeCamera,
    map_from_sensor: Mapping[str, Sequence[Transform]],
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
        map_from_sensor: per kind of pose ("true_pose", "estimated_pose", ...), the camera pose of every frame.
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
    first = max(config.lags_frames)
    references = list(range(first, frame_count, every))
    if not references:
        raise ValueError(
            f"{name}: {frame_count} frames, but the lags {list(config.lags_frames)} need more than {first}"
        )
    estimated: dict[str, list] = {name: [] for name in map_from_sensor}
    truth = []
    grid = block_rays(camera, config.downsample)
    for index in references:
        truth.append(block_means(true_range_m(index), config.downsample))
        # each frame is read and reduced to grey blocks once, for every kind of pose
        reference = grey_blocks(image(index), config.downsample)
        sources = [grey_blocks(image(index - lag), config.downsample) for lag in config.lags_frames]
        for name, poses in map_from_sensor.items():
            moves = [poses[index - lag].inverse() @ poses[index] for lag in config.lags_frames]
            estimated[name].append(sweep_blocks(reference, sources, moves, camera, config, grid=grid).range_m)
    true_range = np.stack(truth)
    return {name: range_errors_by_band(np.stack(ranges), true_range) for name, ranges in estimated.items()}, len(
        references
    )

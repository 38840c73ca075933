"""Rendering a training dataset's frames (`reefmap simulate dataset`): every planned frame of a terrain in one
job, the jobs spread over processes.

Each frame follows from the dataset's seed and its index alone (`reefmap.sim.dataset_plan`), so a resumed
run renders the missing frames exactly as an uninterrupted one would. Writing a frame is the caller's
(`write`, a picklable function such as `functools.partial(reefmap.io.dataset.write_frame_files, root)`).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from reefmap.config import config_from_dict
from reefmap.ranging.bins import labels_from_range
from reefmap.sim.config import SimConfig
from reefmap.sim.dataset_plan import (
    VEHICLE_EDGE_MARGIN_M,
    CameraEnvelope,
    FramePlan,
    frame_config,
    frame_pose,
    plan_frame,
)
from reefmap.sim.frames import frame_rng
from reefmap.sim.optics import form_image
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.terrain import Terrain, make_terrain

__all__ = [
    "DatasetSettings",
    "FrameWriter",
    "render_dataset_jobs",
    "render_job",
    "render_job_task",
    "render_planned_frame",
]

FrameWriter = Callable[[int, NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]], None]
"""write(index, image (H, W, 3) uint8, labels (H, W) uint8, range_m (H, W) float32)."""


@dataclass(frozen=True)
class DatasetSettings:
    """What every frame of a training dataset is drawn from."""

    config: dict
    """The simulator config (`SimConfig` as a plain dict: it travels to the worker processes)."""
    seed: int
    """The dataset's seed."""
    water: tuple[str, ...]
    """Jerlov types the frames draw from."""
    sunless_fraction: float
    """Share of frames without sunlight."""
    backscatter_gain_range: tuple[float, float]
    """Range of each frame's haze scale."""
    terrain: Terrain | None
    """A user terrain for every frame, or None: a generated terrain per job."""
    terrain_extent_m: tuple[float, float, float, float] | None
    """Extent of each generated terrain, metres (None with a user terrain)."""
    envelope: CameraEnvelope = field(default_factory=CameraEnvelope)
    """The altitudes, camera pitches and fields of view the frames draw from."""

    def plan(self, index: int) -> FramePlan:
        """The plan of frame `index`."""
        return plan_frame(
            self.seed, index, self.water, self.sunless_fraction, self.backscatter_gain_range, self.envelope
        )


def render_planned_frame(
    plan: FramePlan, terrain: Terrain, renderer: TerrainRenderer, cfg: SimConfig, seed: int
) -> tuple[FramePlan, NDArray[np.uint8], NDArray[np.float32]]:
    """The image and the true ranges of one planned frame; the plan with the vehicle kept inside the terrain.

    Raises:
        ValueError: a plan the renderer cannot draw (a camera outside the terrain's extent and height range).
    """
    rng = frame_rng(seed, plan.index, 13)
    frame_cfg = frame_config(cfg, plan, rng)
    edge = VEHICLE_EDGE_MARGIN_M
    x = float(np.clip(plan.x_m, terrain.extent_m[0] + edge, terrain.extent_m[1] - edge))
    y = float(np.clip(plan.y_m, terrain.extent_m[2] + edge, terrain.extent_m[3] - edge))
    plan = replace(plan, x_m=x, y_m=y)
    # Altitude above the highest ground under the vehicle and under the camera ahead of it, so that the
    # camera never starts inside a wall.
    mount = frame_cfg.camera.base_from_sensor()
    lever = mount.translation_m[0] + 0.1
    yaw = np.radians(plan.yaw_deg)
    cx = float(np.clip(x + lever * np.cos(yaw), terrain.extent_m[0], terrain.extent_m[1]))
    cy = float(np.clip(y + lever * np.sin(yaw), terrain.extent_m[2], terrain.extent_m[3]))
    ground = max(float(terrain.height_m(x, y)), float(terrain.height_m(cx, cy)))
    camera = frame_cfg.camera.camera()
    geometry = renderer.render(camera, frame_pose(plan, ground) @ mount)
    image, _ = form_image(geometry, camera, frame_cfg.optics, frame_rng(seed, plan.index), time_s=plan.index * 0.37)
    return plan, image, geometry.range_m


_WORKER: dict = {}


def _exit_with_parent(parent_pid: int, period_s: float = 0.1) -> None:
    """End this worker process as soon as its parent is gone (a killed `reefmap simulate dataset` leaves no
    rendering processes behind)."""
    while True:
        time.sleep(period_s)
        if os.getppid() != parent_pid:
            os._exit(1)


def _init_worker(settings: DatasetSettings, write: FrameWriter, threads: int, parent_pid: int | None = None) -> None:
    import numba

    numba.set_num_threads(threads)
    if parent_pid is not None:
        threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()
    _WORKER.update(settings=settings, cfg=config_from_dict(SimConfig, settings.config), write=write)


def render_job(
    settings: DatasetSettings, job: tuple[int, list[int]], cfg: SimConfig | None = None
) -> list[tuple[dict, NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float32]]]:
    """Render one job (terrain index, frame indices) without writing it: per frame (its plan as the dict of a
    frames.csv row, image (H, W, 3) uint8, labels (H, W) uint8, range_m (H, W) float32), in the job's order.
    What the processes of `render_dataset_jobs` write, for an engine that writes elsewhere (`reefmap.cluster`).

    Raises:
        ValueError: a plan the renderer cannot draw.
    """
    cfg = cfg or config_from_dict(SimConfig, settings.config)
    plans = [settings.plan(i) for i in job[1]]
    terrain = settings.terrain or make_terrain(plans[0].family, plans[0].terrain_seed, settings.terrain_extent_m)
    renderer = TerrainRenderer(terrain, cfg.max_range_m)
    frames = []
    for plan in plans:
        plan, image, range_m = render_planned_frame(plan, terrain, renderer, cfg, settings.seed)
        frames.append((asdict(plan), image, labels_from_range(range_m), range_m))
    return frames


def render_job_task(task: tuple[DatasetSettings, tuple[int, list[int]]]) -> list[tuple]:
    """`render_job` of (settings, job) in a worker with one numba thread, as the local processes render
    (a task of `reefmap.cluster.run_tasks`)."""
    import numba

    numba.set_num_threads(1)
    return render_job(*task)


def _render_job(job: tuple[int, list[int]]) -> list[dict]:
    """Render and write one terrain's frames; their plans as dicts (the rows of frames.csv)."""
    settings, cfg, write = _WORKER["settings"], _WORKER["cfg"], _WORKER["write"]
    rows = []
    for row, image, labels, range_m in render_job(settings, job, cfg):
        write(row["index"], image, labels, range_m)
        rows.append(row)
    return rows


def render_dataset_jobs(
    jobs: list[tuple[int, list[int]]], settings: DatasetSettings, write: FrameWriter, workers: int
) -> Iterator[int]:
    """Render the jobs (terrain index, frame indices), one process per worker (spawned: numba's threads and
    fork do not mix); yields the number of frames of each finished job, in the order they finish.

    Raises:
        ValueError: workers < 1. Whatever `write` raises.
    """
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    if workers == 1 or len(jobs) <= 1:
        _init_worker(settings, write, os.cpu_count() or 1)
        for job in jobs:
            yield len(_render_job(job))
        return
    ctx = multiprocessing.get_context("spawn")
    # the pool's processes share the cores: one numba thread each
    with ctx.Pool(workers, initializer=_init_worker, initargs=(settings, write, 1, os.getpid())) as pool:
        for rows in pool.imap_unordered(_render_job, jobs):
            yield len(rows)

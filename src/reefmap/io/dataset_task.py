"""The task that renders a dataset's job and encodes its frames' files, for an engine that runs it on another
process or machine (`reefmap simulate dataset --ray`, docs/scale.md).

In a module of its own so that a worker loads only the simulator and the dataset's file layout to run it, not
the command line and its plotting (about 2 s of imports a worker on this machine).
"""

from __future__ import annotations

from reefmap.io.dataset import encode_frame_files
from reefmap.sim.dataset_render import DatasetSettings, render_job_task

__all__ = ["render_and_encode_task"]


def render_and_encode_task(task: tuple[DatasetSettings, tuple[int, list[int]]]) -> list[list[tuple[str, bytes]]]:
    """One job rendered (`render_job_task`: (settings, (terrain index, frame indices))) and each of its frames
    encoded into its files' (relative path, bytes) (`encode_frame_files`), so that the compression runs where
    the task does and the command only writes.

    Raises:
        ValueError: as `render_job_task` and `encode_frame_files`.
    """
    return [
        encode_frame_files(row["index"], image, labels, range_m)
        for row, image, labels, range_m in render_job_task(task)
    ]

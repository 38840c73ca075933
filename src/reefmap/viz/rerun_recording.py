"""An optional rerun (https://rerun.io) recording of a mapping run, written headless to an `.rrd` file:
per frame the camera image, the predicted range classes (a segmentation image), the range variance and the
frame's height measurements (points in the map frame); the vehicle trajectory; the fused map as a mesh
coloured by bound width. Open it with `rerun FILE.rrd`. Needs the extra: `pip install "reefmap[rerun]"`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from reefmap.mapping.grid import GridMap
from reefmap.mapping.mesh import grid_mesh
from reefmap.ranging.bins import RangeBins, range_moments

__all__ = ["RerunRecording"]

# near, mid, far, free: the colours of the frames figure
_CLASS_COLOURS = [(220, 60, 40), (240, 190, 40), (60, 170, 90), (40, 90, 200)]
_CLASS_NAMES = ["near", "mid", "far", "free"]


class RerunRecording:
    """Writes a rerun recording to `path` as frames arrive.

    Raises:
        ValueError: rerun is not installed (naming the extra to install).
        OSError: the file cannot be written.
    """

    def __init__(self, path: str | os.PathLike, bins: RangeBins | None = None) -> None:
        try:
            import rerun as rr
        except ImportError as exc:
            raise ValueError('--rerun needs the rerun SDK: pip install "reefmap[rerun]"') from exc
        self._rr = rr
        self.path = Path(path)
        self.bins = bins or RangeBins()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(f"{self.path}: cannot write ({exc.strerror or exc})") from exc
        self._partial = self.path.with_name(f".{self.path.name}.partial")
        self._rec = rr.RecordingStream("reefmap")
        self._rec.save(str(self._partial))
        info = rr.AnnotationInfo
        classes = [
            info(id=k, label=name, color=c)
            for k, (name, c) in enumerate(zip(_CLASS_NAMES, _CLASS_COLOURS, strict=True))
        ]
        self._rec.log("camera/classes", rr.AnnotationContext(classes), static=True)
        self._trajectory: list[NDArray[np.float64]] = []

    def log_frame(
        self, stamp_ns: int, image: NDArray[np.uint8], probabilities: NDArray, points_map: NDArray, position_m
    ) -> None:
        """One frame: image (H, W, 3), class probabilities (C, H, W), measurement points (N, 3) map frame,
        and the vehicle position (3,) map frame."""
        rr = self._rr
        self._rec.set_time("stamp", timestamp=stamp_ns * 1e-9)
        self._rec.log("camera/image", rr.Image(image).compress(jpeg_quality=90))  # 10x smaller files
        self._rec.log("camera/classes", rr.SegmentationImage(np.argmax(probabilities, axis=0).astype(np.uint8)))
        _, var = range_moments(probabilities, self.bins)
        self._rec.log("camera/range_variance", rr.DepthImage(np.asarray(var, dtype=np.float16)))
        self._rec.log("map/measurements", rr.Points3D(np.asarray(points_map, dtype=np.float32), radii=0.01))
        self._trajectory.append(np.asarray(position_m, dtype=np.float64))
        self._rec.log("map/vehicle", rr.Points3D(np.asarray(position_m, dtype=np.float32)[None], radii=0.05))

    def log_pipeline_frame(self, frame, pipeline) -> None:
        """One accepted frame of `reefmap.pipeline.stream.map_stream` (a `SourceFrame` and the `Pipeline` just
        after it): `log_frame` with the pipeline's probabilities and measurement points."""
        measured = pipeline.last_measurements
        points = measured.points_map if measured is not None else np.zeros((0, 3))
        self.log_frame(
            frame.stamp_ns, frame.image, pipeline.last_probabilities, points, frame.pose.transform.translation_m
        )

    def log_map(self, fused: GridMap) -> None:
        """The fused map as a mesh coloured by bound width (blue narrow -> red wide), and the trajectory."""
        rr = self._rr
        vertices, faces, width, _ = grid_mesh(fused)
        if len(faces):
            scale = np.clip(width / max(float(np.nanpercentile(width, 95)), 1e-6), 0, 1)
            colours = np.stack([255 * scale, 80 * np.ones_like(scale), 255 * (1 - scale)], 1).astype(np.uint8)
            self._rec.log(
                "map/fused",
                rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, vertex_colors=colours),
                static=True,
            )
        if len(self._trajectory) > 1:
            self._rec.log("map/trajectory", rr.LineStrips3D([np.array(self._trajectory)]), static=True)

    def close(self) -> Path:
        """Finish the file (renamed into place: an interrupted run leaves no half recording)."""
        self._rec.flush()
        self._rec.disconnect()
        os.replace(self._partial, self.path)
        return self.path

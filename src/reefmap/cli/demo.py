"""`reefmap demo`: map an analytic reef-like terrain from a moving camera and score it.

At this stage the measurements are perfect points of the terrain inside the camera's footprint (the range
network and the simulator replace them in later steps); their height variances come from the real sensor
model (range variance along the ray, pose rotation covariance) and the pose covariance grows like
odometry drift, so the motion update, the window move and the fusion all run as in the full pipeline.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from reefmap import __version__
from reefmap.config import config_to_dict
from reefmap.eval.map_scores import score_map
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.io.atomic import write_atomic
from reefmap.io.config import load_config, save_config
from reefmap.io.map_archive import save_map_npz
from reefmap.mapping.config import MapConfig
from reefmap.mapping.mapper import ElevationMapper
from reefmap.pipeline.measurement import height_measurements
from reefmap.sim.analytic import BommieTerrain, SineTerrain, SumTerrain, perfect_measurements

logger = logging.getLogger(__name__)

ALTITUDE_M = 1.0
SPEED_M_S = 0.5
FRAME_RATE_HZ = 10.0
CAMERA_PITCH_DOWN_RAD = math.radians(30.0)
POINTS_PER_FRAME = 2000
RANGE_STD_FRACTION = 0.02  # range std as a share of range, for the demo's nominal measurement noise
# Odometry-like random-walk growth of the pose covariance per second (x, y, z, roll, pitch, yaw).
POSE_COV_RATE = np.diag([4e-6, 4e-6, 1e-6, 0.0, 0.0, 1e-7])
POSE_COV_BASE = np.diag([1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
HALF_FOV_RAD = math.radians(40.0)
FOOTPRINT_M = (0.5, 2.5)


def demo_terrain() -> SumTerrain:
    """Undulating seabed with two bommies beside the path, as a SumTerrain."""
    return (
        SineTerrain(level_m=-0.1, amplitude_m=0.12, wavelength_x_m=2.5, wavelength_y_m=4.0)
        + BommieTerrain(centre_x_m=3.0, centre_y_m=0.9, peak_m=0.5, radius_m=0.35)
        + BommieTerrain(centre_x_m=5.0, centre_y_m=-0.7, peak_m=0.35, radius_m=0.25)
    )


def base_from_sensor() -> Transform:
    """Forward camera pitched down: optical z forward/down, x to the vehicle's right (-y), y down-ish."""
    # Columns are the optical axes in the base frame (x forward, y left, z up).
    c, s = math.cos(CAMERA_PITCH_DOWN_RAD), math.sin(CAMERA_PITCH_DOWN_RAD)
    rotation = np.column_stack([[0.0, -1.0, 0.0], [-s, 0.0, -c], [c, 0.0, -s]])
    return Transform(rotation, np.array([0.2, 0.0, 0.0]))


def run_demo(
    out_dir: str, *, config_path: str | None = None, seed: int = 0, frames: int = 120, progress: bool = True
) -> dict:
    """Run the demo and write its outputs; returns the metrics.

    Raises:
        ValueError: a bad config or frame count.
        OSError: if the output folder is not writable.
    """
    if frames < 2:
        raise ValueError(f"--frames: need at least 2, got {frames}")
    out = Path(out_dir)
    config = load_config(MapConfig, config_path) if config_path else replace(MapConfig(), length_m=(12.0, 5.0))
    save_config(config, out / "config.yaml")
    rng = np.random.default_rng(seed)
    terrain = demo_terrain()
    mapper = ElevationMapper(config)
    mount = base_from_sensor()
    dt = 1.0 / FRAME_RATE_HZ
    trajectory = []
    sensor_poses = []
    started = time.perf_counter()
    for k in tqdm(range(frames), desc="demo frames", unit="frame", disable=not progress):
        t = k * dt
        map_from_base = Transform.from_ypr(0.0, 0.0, 0.0, [SPEED_M_S * t, 0.0, ALTITUDE_M])
        pose = PoseWithCovariance(map_from_base, POSE_COV_BASE + POSE_COV_RATE * t)
        map_from_sensor = map_from_base @ mount
        points_true = perfect_measurements(
            terrain,
            map_from_sensor,
            rng,
            POINTS_PER_FRAME,
            min_distance_m=FOOTPRINT_M[0],
            max_distance_m=FOOTPRINT_M[1],
            half_fov_rad=HALF_FOV_RAD,
        )
        points_sensor = map_from_sensor.inverse().apply(points_true)
        range_var = (RANGE_STD_FRACTION * np.linalg.norm(points_sensor, axis=1)) ** 2
        points_map, var_h = height_measurements(points_sensor, range_var, pose, mount)
        mapper.process(round(t * 1e9), pose, points_map, var_h)
        trajectory.append(map_from_base.translation_m[:2])
        sensor_poses.append(map_from_sensor)
    mapping_s = time.perf_counter() - started
    fused = mapper.fused()
    x, y = fused.cell_positions()
    visible = np.zeros(fused.size, dtype=bool)
    for map_from_sensor in sensor_poses:
        visible |= _footprint(x, y, map_from_sensor)
    truth = terrain.height_m(x, y)
    scores = score_map(fused["elevation"], fused["lower_bound"], fused["upper_bound"], truth, visible)
    metrics = {
        **scores.as_dict(),
        "frames": frames,
        "points_per_frame": POINTS_PER_FRAME,
        "wall_s": round(mapping_s, 3),
        "reefmap_version": __version__,
        "seed": seed,
    }
    save_map_npz(
        {"raw": mapper.map.grid, "fused": fused},
        out / "map.npz",
        metadata={
            "frame": "map (x forward, y left, z up)",
            "last_stamp_ns": mapper.last_stamp_ns,
            "config": config_to_dict(config),
        },
    )
    write_atomic(out / "metrics.json", lambda h: h.write(json.dumps(metrics, indent=2).encode()))
    from reefmap.viz.map_figures import plot_map_overview

    plot_map_overview(
        fused,
        truth,
        out / "map_overview.png",
        title=f"reefmap demo: {frames} frames, analytic reef",
        trajectory_xy_m=np.array(trajectory),
    )
    _print_summary(metrics, out)
    return metrics


def _footprint(x: np.ndarray, y: np.ndarray, map_from_sensor: Transform) -> np.ndarray:
    """Cells (by centre) inside one frame's ground footprint, the same wedge the measurements sample."""
    origin = map_from_sensor.translation_m
    forward = map_from_sensor.rotation[:, 2]
    heading = math.atan2(forward[1], forward[0])
    dx, dy = x - origin[0], y - origin[1]
    dist = np.hypot(dx, dy)
    bearing = np.abs(np.angle(np.exp(1j * (np.arctan2(dy, dx) - heading))))
    return (dist >= FOOTPRINT_M[0]) & (dist <= FOOTPRINT_M[1]) & (bearing <= HALF_FOV_RAD)


def _print_summary(metrics: dict, out: Path) -> None:
    rows = [
        ("frames", f"{metrics['frames']}"),
        ("observed cells", f"{metrics['observed_cells']}"),
        ("coverage", f"{metrics['coverage']:.3f}"),
        ("RMSE", f"{metrics['rmse_m'] * 1000:.2f} mm"),
        ("max |error|", f"{metrics['max_abs_error_m'] * 1000:.2f} mm"),
        ("bounds containment", f"{metrics['bounds_containment']:.3f}"),
        ("mean bound width", f"{metrics['mean_bound_width_m'] * 1000:.1f} mm"),
        ("mapping time", f"{metrics['wall_s']:.2f} s"),
    ]
    width = max(len(k) for k, _ in rows)
    print("reefmap demo summary")
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")
    print(f"outputs in {out}/: map.npz, metrics.json, config.yaml, map_overview.png")

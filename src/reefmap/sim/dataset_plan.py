"""Diverse training frames: which terrain, water, light and camera pose each frame of a dataset gets.

Every frame's parameters follow from (seed, frame index) alone, so a dataset is deterministic per seed and
an interrupted run resumes by skipping the frames already on disk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from reefmap.geometry.rotations import matrix_from_ypr
from reefmap.geometry.transform import Transform
from reefmap.sim.config import SimConfig
from reefmap.sim.frames import frame_rng
from reefmap.sim.terrain import FAMILIES

__all__ = [
    "ALTITUDE_RANGE_M",
    "ENVELOPE_LIMITS",
    "FRAMES_PER_TERRAIN",
    "PITCH_DOWN_RANGE_DEG",
    "TRAINING_WATER",
    "UNRECORDED_TERRAIN_EXTENT_M",
    "VEHICLE_AREA_M",
    "VEHICLE_EDGE_MARGIN_M",
    "CameraEnvelope",
    "FramePlan",
    "check_backscatter_gain_range",
    "check_envelope_range",
    "check_terrain_extent",
    "frame_config",
    "frame_pose",
    "plan_frame",
    "terrain_extent",
]

FRAMES_PER_TERRAIN = 10
# The operating envelope the shipped model is trained for: 0.4-1.6 m above the terrain below the vehicle
# (flying 0.25-1 m from the reef's nearest parts), the forward camera's 20 deg mount +-10 deg of vehicle pitch.
# A monocular range classifier reads range partly from where a surface appears in the frame; that cue only
# exists for a known mounting, so the training poses follow the deployment's instead of any pose at all.
ALTITUDE_RANGE_M = (0.4, 1.6)
PITCH_DOWN_RANGE_DEG = (10.0, 30.0)
# Where the vehicle is put on each terrain (x0, x1, y0, y1), metres: looking along +x within +-40 deg of yaw.
VEHICLE_AREA_M = (0.0, 2.5, -1.5, 1.5)
# The vehicle is kept this far inside a terrain's edge (a user terrain's too), metres.
VEHICLE_EDGE_MARGIN_M = 0.5
# By default each training terrain reaches at least 14.5 m ahead of the vehicle (x 0-2.5 m, y +-1.5 m, looking along +x
# within +-40 deg of yaw) and 6.5 m to its sides: along the camera's axis at least 9.7 m at the largest yaw.
# On 10 x 8 m terrains the floor ends 6.5-9 m ahead, in plain view, and a network trained on them reads floors
# that go on as nearer than they are (docs/dataset.md, "Terrain extent"). The shipped model is trained on
# 10 x 8 m terrains all the same (`make model` passes --terrain-extent -1 9 -4 4): on the larger ones its recipe
# scored better on held-out frames and worse on the scenarios' maps (docs/experiments.md).
TERRAIN_EXTENT_M = (-1.0, 17.0, -8.0, 8.0)
# The terrain extent of a dataset folder whose generation record names none (the generator's first default).
UNRECORDED_TERRAIN_EXTENT_M = (-1.0, 9.0, -4.0, 4.0)
# Clear oceanic reef water most often (the defaults), murkier and coastal types less often.
TRAINING_WATER = ("IB", "II", "IB", "II", "IA", "III", "1C", "3C")


ENVELOPE_LIMITS = {"altitude_m": (0.1, 50.0), "pitch_down_deg": (-60.0, 89.0), "horizontal_fov_deg": (10.0, 170.0)}
"""The widest range each field of `CameraEnvelope` may take (the renderer's and the camera's limits)."""


def check_envelope_range(field: str, pair: tuple[float, float] | list[float], name: str | None = None) -> tuple:
    """`pair` as two floats (low, high) for the `CameraEnvelope` field `field`.

    Raises:
        ValueError: naming `name` (default: the field), unless both are finite and inside `ENVELOPE_LIMITS`
            with low <= high.
    """
    lowest, highest = ENVELOPE_LIMITS[field]
    low, high = (float(v) for v in pair)
    if not (math.isfinite(low) and math.isfinite(high) and lowest <= low <= high <= highest):
        raise ValueError(f"{name or field}: needs {lowest:g} <= low <= high <= {highest:g}, got {low:g} {high:g}")
    return low, high


@dataclass(frozen=True)
class CameraEnvelope:
    """The camera poses and lenses a dataset's frames are drawn from (each uniformly, per frame)."""

    altitude_m: tuple[float, float] = ALTITUDE_RANGE_M
    """Height of the vehicle above the terrain below it, metres (low, high)."""
    pitch_down_deg: tuple[float, float] = PITCH_DOWN_RANGE_DEG
    """Downward tilt of the optical axis from the horizontal, degrees (low, high; negative looks up)."""
    horizontal_fov_deg: tuple[float, float] | None = None
    """Horizontal field of view, degrees (low, high); None: the simulator config's camera for every frame."""

    def __post_init__(self) -> None:
        for field in ENVELOPE_LIMITS:
            if getattr(self, field) is not None:
                object.__setattr__(self, field, check_envelope_range(field, getattr(self, field)))

    @property
    def is_default(self) -> bool:
        """Whether this is the shipped model's envelope (folders record an envelope only where it is not)."""
        return self == CameraEnvelope()


@dataclass(frozen=True)
class FramePlan:
    """What one training frame shows."""

    index: int
    terrain_index: int
    terrain_seed: int
    family: str
    water_type: str
    depth_m: float
    altitude_m: float
    pitch_down_deg: float
    yaw_deg: float
    x_m: float
    y_m: float
    sun: bool = True
    """Whether sunlight reaches the frame (off: lit by the vehicle's lamps alone, as at night or deep)."""
    backscatter_gain: float = 1.0
    """Scale on the water type's veiling haze (`OpticsConfig.backscatter_gain`)."""
    horizontal_fov_deg: float | None = None
    """The camera's horizontal field of view, degrees; None: the simulator config's."""


def terrain_extent() -> tuple[float, float, float, float]:
    """The default extent (x0, x1, y0, y1) of each training terrain, metres."""
    return TERRAIN_EXTENT_M


def check_terrain_extent(
    extent_m: tuple[float, ...] | list[float], name: str = "terrain_extent_m"
) -> tuple[float, float, float, float]:
    """`extent_m` as four floats (x0, x1, y0, y1), metres.

    Raises:
        ValueError: not four finite numbers, x0 >= x1 or y0 >= y1, or an extent that does not hold the
            vehicle's area (`VEHICLE_AREA_M`) with `VEHICLE_EDGE_MARGIN_M` to spare on each side.
    """
    values = tuple(float(v) for v in extent_m)
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{name}: expected four finite numbers X0 X1 Y0 Y1 (metres), got {list(extent_m)}")
    x0, x1, y0, y1 = values
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"{name}: needs X0 < X1 and Y0 < Y1, got {list(values)}")
    ax0, ax1, ay0, ay1 = VEHICLE_AREA_M
    margin = VEHICLE_EDGE_MARGIN_M
    if x0 > ax0 - margin or x1 < ax1 + margin or y0 > ay0 - margin or y1 < ay1 + margin:
        raise ValueError(
            f"{name}: {list(values)} must hold the vehicle's area x {ax0:g}..{ax1:g} m, y {ay0:g}..{ay1:g} m "
            f"with {margin:g} m to spare"
        )
    return x0, x1, y0, y1


def plan_frame(
    seed: int,
    index: int,
    water_types: tuple[str, ...] = TRAINING_WATER,
    sunless_fraction: float = 0.0,
    backscatter_gain_range: tuple[float, float] = (1.0, 1.0),
    envelope: CameraEnvelope | None = None,
) -> FramePlan:
    """The parameters of frame `index` of a dataset with `seed` (terrain chosen by index // 10).

    Args:
        seed, index: the dataset's seed and the frame's index.
        water_types: the Jerlov types to draw from (uniformly).
        sunless_fraction: share of frames without sunlight, in [0, 1]; drawn from a stream of its own, so
            that every other parameter of a frame is the same whatever the share.
        backscatter_gain_range: (low, high) of the haze scale, drawn log-uniformly per frame from a stream of
            its own (every other parameter stays the same); (1, 1), the default, draws nothing.

    Raises:
        ValueError: `sunless_fraction` outside [0, 1], `water_types` empty, or `backscatter_gain_range` not
            0 < low <= high (finite).
        envelope: the altitude, pitch and field-of-view ranges (default `CameraEnvelope()`). The altitude and
            pitch take the same draws whatever their ranges; the field of view is drawn from a stream of its
            own, so that every other parameter of a frame is the same with it or without.
    """
    if not 0.0 <= sunless_fraction <= 1.0:
        raise ValueError(f"sunless_fraction: must be in [0, 1], got {sunless_fraction}")
    check_backscatter_gain_range(backscatter_gain_range)
    if not water_types:
        raise ValueError("water_types: at least one Jerlov type is needed")
    envelope = envelope or CameraEnvelope()
    terrain_index = index // FRAMES_PER_TERRAIN
    terrain_rng = np.random.default_rng(np.random.SeedSequence([seed, terrain_index, 11]))
    family = FAMILIES[terrain_index % len(FAMILIES)]
    terrain_seed = int(terrain_rng.integers(0, 2**31 - 1))
    rng = frame_rng(seed, index, 12)
    return FramePlan(
        index=index,
        terrain_index=terrain_index,
        terrain_seed=terrain_seed,
        family=family,
        water_type=str(water_types[int(rng.integers(len(water_types)))]),
        depth_m=float(rng.uniform(1.0, 10.0)),
        altitude_m=float(rng.uniform(*envelope.altitude_m)),
        pitch_down_deg=float(rng.uniform(*envelope.pitch_down_deg)),
        yaw_deg=float(rng.uniform(-40.0, 40.0)),
        x_m=float(rng.uniform(VEHICLE_AREA_M[0], VEHICLE_AREA_M[1])),
        y_m=float(rng.uniform(VEHICLE_AREA_M[2], VEHICLE_AREA_M[3])),
        sun=not (sunless_fraction > 0.0 and frame_rng(seed, index, 14).random() < sunless_fraction),
        backscatter_gain=_draw_haze_gain(seed, index, backscatter_gain_range),
        horizontal_fov_deg=_draw_fov(seed, index, envelope.horizontal_fov_deg),
    )


def check_backscatter_gain_range(
    gain_range: tuple[float, float], name: str = "backscatter_gain_range"
) -> tuple[float, float]:
    """`gain_range` as two floats (low, high).

    Raises:
        ValueError: naming `name`, unless 0 < low <= high, both finite.
    """
    low, high = (float(v) for v in gain_range)
    if not (math.isfinite(low) and math.isfinite(high) and 0.0 < low <= high):
        raise ValueError(f"{name}: needs 0 < low <= high, got {low} {high}")
    return low, high


def _draw_haze_gain(seed: int, index: int, gain_range: tuple[float, float]) -> float:
    low, high = (float(v) for v in gain_range)
    if low == high:  # nothing to draw: no generator made (plan_frame runs twice per frame of a dataset)
        return low
    return float(math.exp(frame_rng(seed, index, 15).uniform(math.log(low), math.log(high))))


def _draw_fov(seed: int, index: int, fov_range_deg: tuple[float, float] | None) -> float | None:
    if fov_range_deg is None:
        return None
    return float(frame_rng(seed, index, 16).uniform(*fov_range_deg))


def frame_config(base: SimConfig, plan: FramePlan, rng: np.random.Generator) -> SimConfig:
    """The simulator config of a planned frame: water, light, effects varied around `base`.

    A sunless frame (`plan.sun` false) always has its lamps on: without either it would be black.
    """
    optics = replace(
        base.optics,
        water_type=plan.water_type,
        depth_m=plan.depth_m,
        backscatter_gain=plan.backscatter_gain,
        sun_elevation_deg=float(rng.uniform(25.0, 90.0)),
        sun_azimuth_deg=float(rng.uniform(-180.0, 180.0)),
        sky_fraction=float(rng.uniform(0.2, 0.6)),
        lamps=bool(rng.random() < 0.6),
        lamp_power=float(rng.uniform(0.1, 0.5)),
        snow_per_m3=float(rng.uniform(0.0, 60.0)),
        motion_blur_px=float(rng.choice([0.0, 0.0, 2.0, 3.0])),
        caustic_strength=float(rng.uniform(0.0, 0.9)),
        exposure_target=float(rng.uniform(0.25, 0.5)),
    )
    if not plan.sun:
        optics = replace(optics, sun=False, caustics=False, lamps=True)
    camera = replace(base.camera, pitch_down_deg=plan.pitch_down_deg)
    if plan.horizontal_fov_deg is not None:
        camera = replace(camera, horizontal_fov_deg=plan.horizontal_fov_deg)
    return replace(base, optics=optics, camera=camera)


def frame_pose(plan: FramePlan, ground_height_m: float) -> Transform:
    """The vehicle pose of a planned frame: `altitude_m` above the terrain below it."""
    return Transform(
        matrix_from_ypr(math.radians(plan.yaw_deg), 0.0, 0.0),
        np.array([plan.x_m, plan.y_m, ground_height_m + plan.altitude_m]),
    )

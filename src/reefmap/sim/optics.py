"""Underwater image formation (docs/architecture.md §7): Akkaynak-Treibitz with sunlight, caustics, lamps,
forward scatter, marine snow, transient fish, vignetting, motion blur and sensor noise. Every effect can be
switched off.

    I_c = J_c T_c(z) + blur(J_c F_c(z)) + B_inf,c E_cam,c Back_c(z)

with J the light leaving the surface (albedo x (sun + lamps) / pi), T the direct transmission, F the
forward-scattered share and Back the backscatter fraction of `reefmap.sim.water`. Radiometry is in relative
units (surface irradiance 1); auto exposure maps the frame to the sensor's range as a camera would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d

from reefmap.geometry.camera import PinholeCamera
from reefmap.sim.raycast import coprime_stride
from reefmap.sim.render import GeometryImage
from reefmap.sim.water import JERLOV_TYPES, RANGE_TABLE_M, JerlovType, WaterOptics, water_optics

__all__ = ["FishSpec", "OpticsConfig", "form_image", "random_fish"]

_REFRACTIVE_INDEX = 1.34
_SNELL_HALF_ANGLE = math.asin(1.0 / _REFRACTIVE_INDEX)
_SNELL_COS = math.cos(_SNELL_HALF_ANGLE)


@dataclass(frozen=True)
class OpticsConfig:
    """Water, light and camera effects."""

    water_type: JerlovType = "IB"
    """Jerlov water type: I, IA, IB, II, III (oceanic), 1C, 3C, 5C, 7C, 9C (coastal)."""
    depth_m: float = 5.0
    """Camera depth below the surface, metres (sunlight falls off with depth)."""
    backscatter_gain: float = 1.0
    """Scale on the water type's B-infinity (the veiling haze). The path-radiance gain behind B-infinity
    (k = 3 in `reefmap.sim.water`) is an assumed value, not a measurement, and real water of one Jerlov type
    hazes more or less with its particles; training sets draw this per frame (`--backscatter-gain LO HI`)."""
    sun: bool = True
    """Sunlight (direct + sky), attenuated with depth by Kd."""
    sun_elevation_deg: float = 60.0
    """Sun elevation above the horizon in air, degrees (refracted at the surface)."""
    sun_azimuth_deg: float = 30.0
    """Sun azimuth in the map frame, degrees from +x toward +y."""
    sky_fraction: float = 0.35
    """Share of the downwelling light that is diffuse."""
    caustics: bool = True
    """Moving caustic network on the seabed (fades with depth)."""
    caustic_strength: float = 0.6
    """Caustic contrast at 0 m depth."""
    glint: bool = True
    """Sparkling Snell's window for rays that look up through the surface."""
    glare: bool = True
    """Forward-scatter halo around the sun's direction in open water."""
    lamps: bool = True
    """Two vehicle lamps beside the camera, inverse-square falloff with a cos^k beam."""
    lamp_power: float = 0.25
    """Lamp intensity relative to the surface irradiance at 1 m."""
    lamp_beam_exponent: float = 3.0
    """k of the cos^k beam pattern."""
    lamp_separation_m: float = 0.35
    """Distance between the two lamps (left/right of the camera), metres."""
    vignetting: bool = True
    """Natural cos^4 falloff plus lens vignetting."""
    vignetting_strength: float = 0.3
    """Extra corner darkening of the lens (0 = none)."""
    forward_scatter: bool = True
    """Blur of the forward-scattered light (grows with range)."""
    marine_snow: bool = True
    """Particles in the water column lit by the lamps."""
    snow_per_m3: float = 40.0
    """Marine snow density, particles per cubic metre."""
    fish: bool = True
    """Transient fish in the water column (labels keep the terrain behind)."""
    max_fish: int = 3
    """Up to this many fish per frame."""
    sensor_noise: bool = True
    """Shot and read noise."""
    full_well_electrons: float = 4000.0
    """Electrons at a full pixel (sets the shot noise)."""
    read_noise: float = 0.004
    """Read noise std as a share of full scale."""
    motion_blur_px: float = 0.0
    """Length of a linear motion blur, pixels (0 = none)."""
    motion_blur_vertical: bool = False
    """Blur along image y instead of x."""
    auto_exposure: bool = True
    """Scale the frame so that its mean is `exposure_target`."""
    exposure_target: float = 0.38
    """Mean linear intensity after auto exposure."""
    exposure_gain: float = 1.0
    """Fixed gain when auto exposure is off."""

    def __post_init__(self) -> None:
        if self.water_type not in JERLOV_TYPES:
            raise ValueError(f"water_type {self.water_type!r} unknown; Jerlov types: {', '.join(JERLOV_TYPES)}")
        if not (0.0 <= self.depth_m <= 200.0):
            raise ValueError(f"depth_m: must be in [0, 200], got {self.depth_m}")
        if not (0.0 < self.sun_elevation_deg <= 90.0):
            raise ValueError(f"sun_elevation_deg: must be in (0, 90], got {self.sun_elevation_deg}")
        for name in ("sky_fraction", "vignetting_strength"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: must be in [0, 1], got {getattr(self, name)}")
        for name in (
            "caustic_strength",
            "lamp_power",
            "lamp_beam_exponent",
            "lamp_separation_m",
            "snow_per_m3",
            "backscatter_gain",
            "read_noise",
            "motion_blur_px",
            "exposure_gain",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value}")
        if self.max_fish < 0:
            raise ValueError(f"max_fish: must be >= 0, got {self.max_fish}")
        if not (self.full_well_electrons > 0 and 0 < self.exposure_target < 1):
            raise ValueError("full_well_electrons must be > 0 and exposure_target in (0, 1)")


@dataclass(frozen=True)
class FishSpec:
    """An ellipsoidal fish in the sensor frame: centre (m), semi-axes (m), yaw about the sensor y axis, colour."""

    centre_sensor_m: tuple[float, float, float]
    semi_axes_m: tuple[float, float, float]
    yaw_rad: float
    colour: tuple[float, float, float]


def random_fish(rng: np.random.Generator, camera: PinholeCamera, count: int) -> list[FishSpec]:
    """Fish inside the camera's view, 0.5-3.5 m away, 10-35 cm long."""
    fish = []
    palette = [(0.75, 0.72, 0.62), (0.85, 0.70, 0.20), (0.30, 0.35, 0.55), (0.80, 0.40, 0.25), (0.15, 0.15, 0.18)]
    for _ in range(count):
        z = rng.uniform(0.5, 3.5)
        u = rng.uniform(0.1, 0.9) * camera.width_px
        v = rng.uniform(0.1, 0.9) * camera.height_px
        x = (u - camera.cx_px) / camera.fx_px * z
        y = (v - camera.cy_px) / camera.fy_px * z
        length = rng.uniform(0.05, 0.175)
        fish.append(
            FishSpec(
                (x, y, z),
                (length, length * rng.uniform(0.3, 0.45), length * rng.uniform(0.15, 0.3)),
                rng.uniform(-math.pi, math.pi),
                palette[int(rng.integers(len(palette)))],
            )
        )
    return fish


def _sun_direction(cfg: OpticsConfig) -> NDArray[np.float64]:
    """Unit vector of travel of the refracted sunlight underwater (pointing down), map frame."""
    cos_in_water = math.cos(math.radians(cfg.sun_elevation_deg)) / _REFRACTIVE_INDEX
    elevation = math.acos(cos_in_water)
    az = math.radians(cfg.sun_azimuth_deg)
    return -np.array([math.cos(elevation) * math.cos(az), math.cos(elevation) * math.sin(az), math.sin(elevation)])


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _add_box_blur(src: NDArray[np.float32], size: int, dst: NDArray[np.float32]) -> None:
    """dst += the size x size box mean of src (edges repeat the border pixel, as scipy's mode="nearest")."""
    rows, cols, channels = src.shape
    half = size // 2
    inv = np.float32(1.0 / (size * size))
    horizontal = np.empty_like(src)
    for i in numba.prange(rows):
        for c in range(channels):
            total = np.float32(0.0)
            for k in range(-half - 1, half):  # the window of column -1, to be shifted in below
                total += src[i, min(max(k, 0), cols - 1), c]
            for j in range(cols):
                total += src[i, min(j + half, cols - 1), c] - src[i, max(j - half - 1, 0), c]
                horizontal[i, j, c] = total
    for i in numba.prange(rows):
        for k in range(i - half, i + half + 1):
            row = horizontal[min(max(k, 0), rows - 1)]
            for j in range(cols):
                for c in range(channels):
                    dst[i, j, c] += row[j, c] * inv


def _render_fish(
    fish: list[FishSpec], camera: PinholeCamera, rays_sensor: NDArray, radiance_at, image: NDArray
) -> NDArray[np.bool_]:
    """Draw fish over the image (in place); returns the fish mask."""
    mask = np.zeros(image.shape[:2], dtype=bool)
    depth_order = sorted(fish, key=lambda f: -f.centre_sensor_m[2])  # far first, near fish drawn over
    for f in depth_order:
        c = np.asarray(f.centre_sensor_m)
        axes = np.asarray(f.semi_axes_m)
        cy, sy = math.cos(f.yaw_rad), math.sin(f.yaw_rad)
        rot = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])  # body -> sensor, about sensor y
        # Bounding box of the projected ellipsoid, generous: the projection of its bounding sphere.
        radius = axes.max()
        u = camera.fx_px * c[0] / c[2] + camera.cx_px
        v = camera.fy_px * c[1] / c[2] + camera.cy_px
        r_px = camera.fx_px * radius / max(c[2] - radius, 0.05) + 2
        u0, u1 = int(max(u - r_px, 0)), int(min(u + r_px + 1, camera.width_px))
        v0, v1 = int(max(v - r_px, 0)), int(min(v + r_px + 1, camera.height_px))
        if u0 >= u1 or v0 >= v1:
            continue
        d = rays_sensor[v0:v1, u0:u1] @ rot / axes  # rays in the fish's scaled body frame
        o = (-c @ rot) / axes
        a = np.sum(d * d, axis=-1)
        b = 2.0 * (d @ o)
        cc = float(o @ o) - 1.0
        disc = b * b - 4 * a * cc
        inside = disc > 0
        t = np.where(inside, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        inside &= t > 0
        if not inside.any():
            continue
        d_in = d[inside]
        local = (o + t[inside][:, None] * d_in) * axes  # hit points in the body frame (unscaled)
        normal = local / axes**2
        normal /= np.linalg.norm(normal, axis=-1, keepdims=True) + 1e-12
        shade = 0.55 + 0.45 * np.clip(-normal[:, 1], 0, 1)  # lit from above (body y points down in sensor)
        stripes = 1.0 + 0.15 * np.sin(local[:, 0] / axes[0] * 9.0)
        colour = np.asarray(f.colour, dtype=np.float32) * (shade * stripes)[:, None]
        sub = image[v0:v1, u0:u1]
        sub[inside] = radiance_at(colour, t[inside] * np.linalg.norm(d_in * axes, axis=-1))
        mask[v0:v1, u0:u1] |= inside
    return mask


_CAUSTIC_INV_PERIOD = 1.0 / 1.5  # the caustic pattern repeats every 1.5 m


@lru_cache(maxsize=1)
def _caustic_tile(size: int = 256) -> NDArray[np.float64]:
    """A tileable caustic network (zero mean, bright thin ridges): ridges of a sum of waves with integer
    wave numbers, so that it wraps seamlessly."""
    u, v = np.meshgrid(np.arange(size) / size, np.arange(size) / size, indexing="ij")
    waves = sum(
        np.sin(2 * np.pi * (kx * u + ky * v) + phase)
        for kx, ky, phase in ((3, 1, 0.3), (-1, 4, 1.9), (2, -3, 4.1), (5, 2, 2.6))
    )
    ridge = np.exp(-(waves**2) * 1.8)
    return np.ascontiguousarray(0.5 * (ridge - ridge.mean()) / ridge.std())


@numba.njit(cache=True, inline="always", error_model="numpy")
def _sample_tile(tile: NDArray[np.float64], u: float, v: float) -> float:
    n = tile.shape[0]
    fu = (u - math.floor(u)) * n
    fv = (v - math.floor(v)) * n
    i = int(fu)
    j = int(fv)
    a = fu - i
    b = fv - j
    i1 = (i + 1) % n
    j1 = (j + 1) % n
    i %= n
    j %= n
    return (tile[i, j] * (1 - a) + tile[i1, j] * a) * (1 - b) + (tile[i, j1] * (1 - a) + tile[i1, j1] * a) * b


@numba.njit(cache=True, inline="always", error_model="numpy")
def _table_position(scale: float, size: int, r: float) -> tuple[int, float]:
    pos = min(max(r, 0.0), (size - 1) / scale) * scale
    i = min(int(pos), size - 2)
    return i, pos - i


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _shade(
    range_m,
    hit,
    points,
    normal,
    albedo,
    cam_depth_m,
    cam_z_m,
    sun_on,
    sun_dir,
    sky_fraction,
    kd,
    caustic_fade,
    time_s,
    lamp_pos,
    lamp_axis,
    lamp_power,
    beam_exponent,
    direct_t,
    forward_t,
    back_t,
    table_scale,
    b_inf,
    out_image,
    out_scattered,
    rays,
    glare,
    glint,
    e_cam,
    caustic_tile,
):
    """Per pixel: light at the surface (sun + caustics + lamps), the radiance leaving it, and what reaches the
    camera directly, forward-scattered and as backscatter."""
    rows = range_m.shape[0]
    integer_beam = beam_exponent == math.floor(beam_exponent) and beam_exponent <= 16
    stride = coprime_stride(rows)  # rows in a scattered order: open-water rows are cheap, the threads stay balanced
    # The loop body is one call to a serial function: numba's parallel passes then compile a small function
    # (with the shading written inside the loop they took 12 s of a fresh demo's first-call compile).
    for row in numba.prange(rows):
        _shade_row(
            (row * stride) % rows,
            integer_beam,
            range_m,
            hit,
            points,
            normal,
            albedo,
            cam_depth_m,
            cam_z_m,
            sun_on,
            sun_dir,
            sky_fraction,
            kd,
            caustic_fade,
            time_s,
            lamp_pos,
            lamp_axis,
            lamp_power,
            beam_exponent,
            direct_t,
            forward_t,
            back_t,
            table_scale,
            b_inf,
            out_image,
            out_scattered,
            rays,
            glare,
            glint,
            e_cam,
            caustic_tile,
        )


@numba.njit(cache=True, error_model="numpy")
def _shade_row(
    i,
    integer_beam,
    range_m,
    hit,
    points,
    normal,
    albedo,
    cam_depth_m,
    cam_z_m,
    sun_on,
    sun_dir,
    sky_fraction,
    kd,
    caustic_fade,
    time_s,
    lamp_pos,
    lamp_axis,
    lamp_power,
    beam_exponent,
    direct_t,
    forward_t,
    back_t,
    table_scale,
    b_inf,
    out_image,
    out_scattered,
    rays,
    glare,
    glint,
    e_cam,
    caustic_tile,
):
    """Shade image row i (see `_shade`)."""
    cols = range_m.shape[1]
    size = direct_t.shape[0]
    n_lamps = lamp_pos.shape[0]
    lamp_gain = np.empty(n_lamps)
    lamp_index = np.empty(n_lamps, dtype=np.int64)
    lamp_frac = np.empty(n_lamps)
    for j in range(cols):
        if not hit[i, j]:
            # Open water: backscatter at infinity, the forward-scatter halo around the sun, and the
            # sparkling Snell's window for rays that look up through the surface.
            halo = 0.0
            sparkle = 0.0
            if sun_on:
                rx, ry, rz = rays[i, j, 0], rays[i, j, 1], rays[i, j, 2]
                if glare:
                    cos_to_sun = min(max(-(rx * sun_dir[0] + ry * sun_dir[1] + rz * sun_dir[2]), -1.0), 1.0)
                    halo = 3.0 * math.exp(-(1.0 - cos_to_sun) * 12.0)
                if glint and rz > _SNELL_COS:
                    bright = math.sin(rx * 90 + time_s * 3) * math.sin(ry * 85 - time_s * 2) > 0.9
                    sparkle = 0.5 * (0.2 + 0.8 * bright)
            for ch in range(3):
                out_image[i, j, ch] = b_inf[ch] * (1.0 + halo) + sparkle * e_cam[ch]
                out_scattered[i, j, ch] = 0.0
            continue
        px, py, pz = points[i, j, 0], points[i, j, 1], points[i, j, 2]
        nx_, ny_, nz_ = normal[i, j, 0], normal[i, j, 1], normal[i, j, 2]
        sun_term = 0.0
        depth = max(cam_depth_m + cam_z_m - pz, 0.0)
        if sun_on:
            cos_sun = max(-(nx_ * sun_dir[0] + ny_ * sun_dir[1] + nz_ * sun_dir[2]), 0.0)
            direct = (1.0 - sky_fraction) * cos_sun
            if caustic_fade > 0.0 and direct > 0.0:
                # Caustic network fixed to the light field: project the point along the sunlight, then two
                # drifting samples of a tileable pattern (cheaper than evaluating the waves per pixel).
                dot = px * sun_dir[0] + py * sun_dir[1] + pz * sun_dir[2]
                x = (px - dot * sun_dir[0]) * _CAUSTIC_INV_PERIOD
                y = (py - dot * sun_dir[1]) * _CAUSTIC_INV_PERIOD
                pattern = _sample_tile(caustic_tile, x + 0.031 * time_s, y - 0.017 * time_s) + _sample_tile(
                    caustic_tile, 0.73 * y - 0.023 * time_s + 0.37, 0.73 * x + 0.029 * time_s + 0.11
                )
                direct *= 1.0 + caustic_fade * pattern
            sun_term = direct + sky_fraction * (0.5 + 0.5 * nz_)
        for lamp in range(n_lamps):
            dx = px - lamp_pos[lamp, 0]
            dy = py - lamp_pos[lamp, 1]
            dz = pz - lamp_pos[lamp, 2]
            dist = math.sqrt(dx * dx + dy * dy + dz * dz) + 1e-6
            cos_beam = max((dx * lamp_axis[0] + dy * lamp_axis[1] + dz * lamp_axis[2]) / dist, 0.0)
            cos_surface = max(-(dx * nx_ + dy * ny_ + dz * nz_) / dist, 0.0)
            beam = 1.0
            if integer_beam:
                for _ in range(int(beam_exponent)):
                    beam *= cos_beam
            else:
                beam = cos_beam**beam_exponent
            lamp_gain[lamp] = lamp_power * beam * cos_surface / (dist * dist)
            lamp_index[lamp], lamp_frac[lamp] = _table_position(table_scale, size, dist)
        zi, zf = _table_position(table_scale, size, range_m[i, j])
        for ch in range(3):
            e = math.exp(-kd[ch] * depth) * sun_term if sun_on else 0.0
            for lamp in range(n_lamps):
                li = lamp_index[lamp]
                lf = lamp_frac[lamp]
                e += lamp_gain[lamp] * (direct_t[li, ch] * (1.0 - lf) + direct_t[li + 1, ch] * lf)
            radiance = albedo[i, j, ch] * e / math.pi
            direct_share = direct_t[zi, ch] * (1.0 - zf) + direct_t[zi + 1, ch] * zf
            forward_share = forward_t[zi, ch] * (1.0 - zf) + forward_t[zi + 1, ch] * zf
            back_share = back_t[zi, ch] * (1.0 - zf) + back_t[zi + 1, ch] * zf
            out_image[i, j, ch] = radiance * direct_share + b_inf[ch] * back_share
            out_scattered[i, j, ch] = radiance * forward_share


def form_image(
    geometry: GeometryImage,
    camera: PinholeCamera,
    cfg: OpticsConfig,
    rng: np.random.Generator,
    *,
    time_s: float = 0.0,
    fish: list[FishSpec] | None = None,
    water: WaterOptics | None = None,
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """The 8-bit sRGB image a camera sees of the rendered geometry.

    Args:
        geometry: from `TerrainRenderer.render`.
        camera: the camera that rendered it.
        cfg: optics settings.
        rng: random generator for snow, noise (seeded by the caller: same seed, same bytes).
        time_s: time for the caustics' motion.
        fish: fish to draw (default: `random_fish` with up to `cfg.max_fish` if `cfg.fish`).
        water: coefficients to use instead of those of `cfg.water_type` (e.g. clear water in tests).

    Returns:
        ((H, W, 3) uint8 image, (H, W) bool mask of fish pixels).
    """
    water = water if water is not None else water_optics(cfg.water_type)
    e_cam = np.exp(-water.kd_per_m * cfg.depth_m).astype(np.float32) if cfg.sun else np.zeros(3, np.float32)
    b_inf = (water.backscatter_inf * e_cam * cfg.backscatter_gain).astype(np.float32)
    image = _lit_scene(geometry, cfg, water, e_cam, b_inf, time_s)
    z = geometry.range_m

    def radiance_at(colour: NDArray, dist: NDArray) -> NDArray:
        light = e_cam * 0.8 + (cfg.lamp_power * 2 / np.maximum(dist, 0.1) ** 2)[:, None] * cfg.lamps
        return colour * light / math.pi * water.transmission(dist) + b_inf * water.backscatter(dist)

    if cfg.marine_snow and cfg.snow_per_m3 > 0:
        _add_marine_snow(image, camera, cfg, rng, z, water, e_cam)
    if fish is None:
        fish = random_fish(rng, camera, int(rng.integers(0, cfg.max_fish + 1))) if cfg.fish else []
    hit = geometry.hit
    fish_mask = _render_fish(fish, camera, camera.pixel_rays, radiance_at, image) if fish else np.zeros(hit.shape, bool)
    return _exposed(image, camera, cfg, rng), fish_mask


def _lit_scene(
    geometry: GeometryImage, cfg: OpticsConfig, water: WaterOptics, e_cam: NDArray, b_inf: NDArray, time_s: float
) -> NDArray[np.float32]:
    """(H, W, 3) linear radiance at the camera: sun, sky, caustics and lamps on the terrain, through the water,
    with the forward-scattered part blurred."""
    hit = geometry.hit
    z = geometry.range_m
    points = geometry.points_map
    normal = geometry.normal_map
    cam_pos = geometry.map_from_sensor.translation_m
    rot = geometry.map_from_sensor.rotation
    sun_dir = _sun_direction(cfg)
    lamp_positions = (
        np.array([cam_pos + rot @ np.array([side * cfg.lamp_separation_m, -0.05, 0.0]) for side in (-0.5, 0.5)])
        if cfg.lamps
        else np.zeros((0, 3))
    )
    image = np.empty((*hit.shape, 3), dtype=np.float32)
    scattered = np.empty((*hit.shape, 3), dtype=np.float32)
    _shade(
        z,
        hit,
        points,
        normal,
        geometry.albedo,
        float(cfg.depth_m),
        float(cam_pos[2]),
        bool(cfg.sun),
        sun_dir,
        float(cfg.sky_fraction),
        water.kd_per_m,
        math.exp(-cfg.depth_m / 6.0) * cfg.caustic_strength * cfg.caustics,
        float(time_s),
        lamp_positions,
        rot[:, 2].copy(),
        float(cfg.lamp_power),
        float(cfg.lamp_beam_exponent),
        water.direct_transmission,
        water.forward_transmission,
        water.backscatter_fraction,
        (len(RANGE_TABLE_M) - 1) / RANGE_TABLE_M[-1],
        b_inf.astype(np.float64),
        image,
        scattered,
        geometry.rays_map,
        bool(cfg.glare),
        bool(cfg.glint),
        e_cam.astype(np.float64),
        _caustic_tile(),
    )
    if cfg.forward_scatter:
        _add_box_blur(scattered, 7, image)
    else:
        image += scattered

    return image


def _exposed(image: NDArray[np.float32], camera: PinholeCamera, cfg: OpticsConfig, rng) -> NDArray[np.uint8]:
    """The 8-bit sRGB image of the radiance: vignetting, exposure, motion blur and sensor noise."""
    vignette = _vignetting(camera, cfg.vignetting_strength) if cfg.vignetting else _flat(camera)
    gain = cfg.exposure_gain
    if cfg.auto_exposure:
        gain = cfg.exposure_target / max(_weighted_mean(image, vignette), 1e-6)
    if cfg.motion_blur_px >= 1.0:
        image *= vignette[..., None] * np.float32(gain)
        image = uniform_filter1d(
            image, size=int(round(cfg.motion_blur_px)), axis=0 if cfg.motion_blur_vertical else 1, mode="nearest"
        )
        vignette, gain = _flat(camera), 1.0
    # One seed per image row from the frame's generator: the noise is reproducible whatever the thread count.
    row_seeds = rng.integers(1, 2**63 - 1, size=image.shape[0], dtype=np.int64)
    out = np.empty(image.shape, dtype=np.uint8)
    _expose(
        image,
        vignette,
        float(gain),
        row_seeds,
        bool(cfg.sensor_noise),
        1.0 / cfg.full_well_electrons,
        cfg.read_noise**2,
        _SRGB_LUT,
        out,
    )
    return out


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _weighted_mean(image: NDArray[np.float32], weight: NDArray[np.float32]) -> float:
    rows, cols, channels = image.shape
    # np.empty and a plain loop for the sum: np.zeros and .sum() would each become one more parallel loop for
    # numba to compile.
    row_sums = np.empty(rows)
    for i in numba.prange(rows):
        total = 0.0
        for j in range(cols):
            w = weight[i, j]
            for c in range(channels):
                total += image[i, j, c] * w
        row_sums[i] = total
    total = 0.0
    for i in range(rows):
        total += row_sums[i]
    return total / (rows * cols * channels)


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _expose(image, vignette, gain, row_seeds, with_noise, inv_full_well, read_var, lut, out) -> None:
    """Vignetting and gain, shot (Poisson, in its Gaussian limit) and read noise in one draw of both
    variances, then the sRGB curve through a lookup table of linear codes.

    The normal deviates come from a xorshift64* generator per row (Box-Muller), 4x faster than numpy's
    Generator for a full frame, and seeded from it."""
    rows, cols, channels = image.shape
    top = lut.shape[0] - 1
    for i in numba.prange(rows):
        state = np.uint64(row_seeds[i])
        spare = 0.0
        have_spare = False
        for j in range(cols):
            scale = vignette[i, j] * gain
            for c in range(channels):
                v = min(max(image[i, j, c] * scale, 0.0), 1.0)
                if with_noise:
                    if have_spare:
                        normal = spare
                        have_spare = False
                    else:
                        state ^= state >> np.uint64(12)
                        state ^= state << np.uint64(25)
                        state ^= state >> np.uint64(27)
                        u1 = ((state * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
                        state ^= state >> np.uint64(12)
                        state ^= state << np.uint64(25)
                        state ^= state >> np.uint64(27)
                        u2 = ((state * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
                        radius = math.sqrt(-2.0 * math.log(max(u1, 1e-300)))
                        normal = radius * math.cos(2.0 * math.pi * u2)
                        spare = radius * math.sin(2.0 * math.pi * u2)
                        have_spare = True
                    v = min(max(v + math.sqrt(v * inv_full_well + read_var) * normal, 0.0), 1.0)
                out[i, j, c] = lut[int(v * top + 0.5)]


def _srgb_lut(size: int) -> NDArray[np.uint8]:
    linear = np.linspace(0.0, 1.0, size)
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)
    return (srgb * 255.0 + 0.5).astype(np.uint8)


_LUT_SIZE = 16384  # linear codes: finer than one 8-bit sRGB step everywhere, including the dark end
_SRGB_LUT = _srgb_lut(_LUT_SIZE)


@lru_cache(maxsize=8)
def _flat(camera: PinholeCamera) -> NDArray[np.float32]:
    return np.ones((camera.height_px, camera.width_px), dtype=np.float32)


@lru_cache(maxsize=8)
def _vignetting(camera: PinholeCamera, strength: float) -> NDArray[np.float32]:
    """(H, W) natural cos^4 falloff times a lens's quadratic corner darkening."""
    cos_axis = camera.pixel_rays[..., 2]
    r2 = ((np.arange(camera.width_px) - camera.cx_px) / (camera.width_px / 2)) ** 2
    r2 = r2[None, :] + (((np.arange(camera.height_px) - camera.cy_px) / (camera.height_px / 2)) ** 2)[:, None]
    return (cos_axis**4 * (1.0 - strength * np.clip(r2 / 2, 0, 1))).astype(np.float32)


def _add_marine_snow(image, camera, cfg, rng, z, water, e_cam) -> None:
    """Lamp-lit particles between the camera and the terrain (drawn where they are in front of it)."""
    h_fov = 2 * math.atan(camera.width_px / (2 * camera.fx_px))
    v_fov = 2 * math.atan(camera.height_px / (2 * camera.fy_px))
    far = 3.0
    volume = far**3 / 3 * 4 * math.tan(h_fov / 2) * math.tan(v_fov / 2)
    count = int(rng.poisson(cfg.snow_per_m3 * volume))
    if count == 0:
        return
    depth = far * rng.uniform(0.05, 1.0, count) ** (1 / 3)  # uniform in the pyramid's volume
    iu = rng.integers(0, camera.width_px, count)
    iv = rng.integers(0, camera.height_px, count)
    lamp = cfg.lamp_power if cfg.lamps else 0.0
    brightness = (0.15 * lamp / depth**2 + 0.03 * float(e_cam.mean())) * rng.uniform(0.3, 1.0, count)
    big = camera.fx_px * rng.uniform(0.0005, 0.002, count) / depth > 1.0  # near flakes cover 3x3 pixels
    visible = depth < z[iv, iu]
    light = (brightness[:, None] * water.transmission(depth)).astype(np.float32)
    flat = image.reshape(-1, 3)
    offsets = [(0, 0, 1.0)] + [(dv, du, 0.5) for dv in (-1, 0, 1) for du in (-1, 0, 1) if dv or du]
    for dv, du, weight in offsets:
        sel = visible if (dv == 0 and du == 0) else visible & big
        v = np.clip(iv[sel] + dv, 0, camera.height_px - 1)
        u = np.clip(iu[sel] + du, 0, camera.width_px - 1)
        np.add.at(flat, v * camera.width_px + u, light[sel] * np.float32(weight))

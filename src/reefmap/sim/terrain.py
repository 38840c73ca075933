"""Heightfield terrains: heights and albedo on a regular grid, bilinear in between, seeded procedural families.

A `Terrain` stores vertex heights `heights_m[i, j]` at map-frame position
`(origin_m[0] + i * resolution_m, origin_m[1] + j * resolution_m)` (i along x, j along y, h up) and a
per-vertex RGB albedo in [0, 1]. Heights and albedo between vertices are bilinear; the renderer intersects
rays with exactly that bilinear surface, so the truth map and the rendered images agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FAMILIES", "MATERIALS", "Terrain", "fractal_noise", "make_terrain"]

# Linear-RGB albedo of the seabed materials (reflectances of sand, coral and rock under white light,
# after the reef spectra of Hochberg et al. 2003; kept low and saturated as underwater reflectances are).
MATERIALS: dict[str, tuple[float, float, float]] = {
    "sand": (0.55, 0.50, 0.40),
    "rock": (0.22, 0.21, 0.20),
    "algae": (0.16, 0.24, 0.10),
    "coral_brown": (0.32, 0.22, 0.13),
    "coral_purple": (0.30, 0.16, 0.32),
    "coral_green": (0.18, 0.32, 0.20),
    "coral_pale": (0.52, 0.46, 0.38),
}


@dataclass
class Terrain:
    """A heightfield with albedo.

    Attributes:
        heights_m: (nx, ny) float64 vertex heights, metres, map frame (h up).
        albedo: (nx, ny, 3) float32 linear-RGB reflectance in [0, 1].
        resolution_m: vertex spacing, metres.
        origin_m: (x, y) of vertex (0, 0), metres.
    """

    heights_m: NDArray[np.float64]
    albedo: NDArray[np.float32]
    resolution_m: float
    origin_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        h = np.ascontiguousarray(self.heights_m, dtype=np.float64)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"heights_m: expected a 2-D array of at least 2x2 vertices, got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError(f"heights_m: {int(np.count_nonzero(~np.isfinite(h)))} heights are NaN or inf")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution_m: must be positive, got {self.resolution_m}")
        a = np.ascontiguousarray(self.albedo, dtype=np.float32)
        if a.shape != (*h.shape, 3):
            raise ValueError(f"albedo: expected shape {(*h.shape, 3)}, got {a.shape}")
        if not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 1:
            raise ValueError("albedo: values must be finite and in [0, 1]")
        origin = tuple(float(v) for v in self.origin_m)
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"origin_m: expected two finite numbers, got {self.origin_m}")
        self.heights_m, self.albedo, self.origin_m = h, a, origin

    @classmethod
    def from_array(
        cls,
        heights_m: ArrayLike,
        resolution_m: float,
        origin_m: tuple[float, float] = (0.0, 0.0),
        albedo: ArrayLike | None = None,
    ) -> Terrain:
        """A terrain from a user height array (i along x, j along y); default albedo: sand.

        Raises:
            ValueError: bad shapes, NaN heights, non-positive resolution.
        """
        h = np.asarray(heights_m, dtype=np.float64)
        if albedo is None:
            albedo = np.broadcast_to(np.asarray(MATERIALS["sand"], dtype=np.float32), (*h.shape, 3)).copy()
        return cls(h, np.asarray(albedo, dtype=np.float32), float(resolution_m), origin_m)

    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny) vertices."""
        return self.heights_m.shape  # type: ignore[return-value]

    @property
    def extent_m(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max), metres."""
        nx, ny = self.shape
        x0, y0 = self.origin_m
        return (x0, x0 + (nx - 1) * self.resolution_m, y0, y0 + (ny - 1) * self.resolution_m)

    def contains(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.bool_]:
        """True where (x, y) lies on the terrain."""
        x0, x1, y0, y1 = self.extent_m
        x, y = np.asarray(x_m), np.asarray(y_m)
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def _cell_coordinates(self, x_m: ArrayLike, y_m: ArrayLike):
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        if not np.all(self.contains(x, y)):
            raise ValueError(f"position outside the terrain extent {self.extent_m}")
        fx = (x - self.origin_m[0]) / self.resolution_m
        fy = (y - self.origin_m[1]) / self.resolution_m
        nx, ny = self.shape
        i = np.clip(np.floor(fx).astype(np.int64), 0, nx - 2)
        j = np.clip(np.floor(fy).astype(np.int64), 0, ny - 2)
        return i, j, fx - i, fy - j

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        """Bilinear height at (x, y), metres.

        Raises:
            ValueError: for positions outside the terrain.
        """
        i, j, u, v = self._cell_coordinates(x_m, y_m)
        h = self.heights_m
        return (
            h[i, j] * (1 - u) * (1 - v)
            + h[i + 1, j] * u * (1 - v)
            + h[i, j + 1] * (1 - u) * v
            + h[i + 1, j + 1] * u * v
        )

    def normal(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        """Unit upward normal (..., 3) of the bilinear surface at (x, y).

        Raises:
            ValueError: for positions outside the terrain.
        """
        i, j, u, v = self._cell_coordinates(x_m, y_m)
        h = self.heights_m
        dhdx = ((h[i + 1, j] - h[i, j]) * (1 - v) + (h[i + 1, j + 1] - h[i, j + 1]) * v) / self.resolution_m
        dhdy = ((h[i, j + 1] - h[i, j]) * (1 - u) + (h[i + 1, j + 1] - h[i + 1, j]) * u) / self.resolution_m
        n = np.stack([-dhdx, -dhdy, np.ones_like(dhdx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def triangles(self) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
        """The heightfield as a triangle mesh: vertices (nx*ny, 3) float32 (map frame) and two triangles per
        cell (2 (nx-1)(ny-1), 3) uint32, split along the (i, j)-(i+1, j+1) diagonal; for peers such as Open3D
        and for mesh export."""
        nx, ny = self.shape
        x = self.origin_m[0] + np.arange(nx) * self.resolution_m
        y = self.origin_m[1] + np.arange(ny) * self.resolution_m
        gx, gy = np.meshgrid(x, y, indexing="ij")
        vertices = np.column_stack([gx.ravel(), gy.ravel(), self.heights_m.ravel()]).astype(np.float32)
        idx = np.arange(nx * ny).reshape(nx, ny)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
        faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])]).astype(np.uint32)
        return vertices, faces

    def max_height_m(self) -> float:
        """Highest vertex, metres."""
        return float(self.heights_m.max())

    def rescaled(self, resolution_m: float) -> Terrain:
        """The same surface resampled (bilinear) at another vertex spacing.

        Raises:
            ValueError: if the new resolution is not positive or leaves fewer than 2x2 vertices.
        """
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"resolution_m: must be positive, got {resolution_m}")
        x0, x1, y0, y1 = self.extent_m
        nx = int(math.floor((x1 - x0) / resolution_m + 1e-9)) + 1
        ny = int(math.floor((y1 - y0) / resolution_m + 1e-9)) + 1
        if nx < 2 or ny < 2:
            raise ValueError(f"resolution_m {resolution_m} leaves fewer than 2x2 vertices")
        xs = x0 + np.arange(nx) * resolution_m
        ys = y0 + np.arange(ny) * resolution_m
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        heights = self.height_m(gx, gy)
        i, j, u, v = self._cell_coordinates(gx, gy)
        a = self.albedo
        u, v = u[..., None], v[..., None]
        albedo = (
            a[i, j] * (1 - u) * (1 - v)
            + a[i + 1, j] * u * (1 - v)
            + a[i, j + 1] * (1 - u) * v
            + a[i + 1, j + 1] * u * v
        )
        return Terrain(heights, np.clip(albedo, 0, 1).astype(np.float32), resolution_m, (x0, y0))

    def with_detail(self, amplitude_m: float, seed: int, wavelength_m: float = 0.3) -> Terrain:
        """The terrain with fractal roughness of standard deviation `amplitude_m` added (features up to
        `wavelength_m`), e.g. to give coarse bathymetry the texture a camera sees.

        Raises:
            ValueError: for a negative amplitude or non-positive wavelength.
        """
        if not (amplitude_m >= 0 and wavelength_m > 0):
            raise ValueError("with_detail: amplitude must be >= 0 and wavelength > 0")
        rng = np.random.default_rng(seed)
        noise = fractal_noise(self.shape, self.resolution_m, rng, max_wavelength_m=wavelength_m, exponent=2.0)
        return Terrain(self.heights_m + amplitude_m * noise, self.albedo, self.resolution_m, self.origin_m)


def fractal_noise(
    shape: tuple[int, int],
    resolution_m: float,
    rng: np.random.Generator,
    *,
    max_wavelength_m: float = 4.0,
    exponent: float = 2.0,
) -> NDArray[np.float64]:
    """Zero-mean, unit-std fractal (power-law spectrum) noise by spectral synthesis.

    Args:
        shape: (nx, ny).
        resolution_m: sample spacing.
        rng: seeded generator.
        max_wavelength_m: longer wavelengths are suppressed.
        exponent: spectral slope beta of the amplitude spectrum |k|^-beta (2 ~ natural seabed).

    Returns:
        (nx, ny) float64.
    """
    nx, ny = shape
    kx = np.fft.fftfreq(nx, d=resolution_m)[:, None]
    ky = np.fft.rfftfreq(ny, d=resolution_m)[None, :]
    k = np.sqrt(kx**2 + ky**2)
    k_min = 1.0 / max_wavelength_m
    amplitude = np.where(k > 0, (np.maximum(k, k_min)) ** (-exponent), 0.0)
    amplitude *= np.exp(-((k_min / np.maximum(k, 1e-12)) ** 2))  # roll off beyond the longest wavelength
    phase = rng.uniform(0, 2 * np.pi, amplitude.shape)
    spectrum = amplitude * (rng.normal(size=amplitude.shape) + 1.0) * np.exp(1j * phase)
    field = np.fft.irfft2(spectrum, s=(nx, ny))
    std = field.std()
    return (field - field.mean()) / (std if std > 0 else 1.0)


def _grid(extent_m, resolution_m):
    x0, x1, y0, y1 = extent_m
    nx = int(round((x1 - x0) / resolution_m)) + 1
    ny = int(round((y1 - y0) / resolution_m)) + 1
    xs = x0 + np.arange(nx) * resolution_m
    ys = y0 + np.arange(ny) * resolution_m
    return np.meshgrid(xs, ys, indexing="ij")


def _texture(base: str, shape, resolution_m, rng, contrast=0.25) -> NDArray[np.float32]:
    """A material's albedo with fractal colour variation and fine speckle (the texture the CNN reads)."""
    colour = np.asarray(MATERIALS[base], dtype=np.float64)
    coarse = fractal_noise(shape, resolution_m, rng, max_wavelength_m=1.0, exponent=1.5)
    fine = fractal_noise(shape, resolution_m, rng, max_wavelength_m=0.1, exponent=1.0)
    shade = 1.0 + contrast * (0.7 * coarse + 0.5 * fine)
    tint = 1.0 + 0.06 * fractal_noise(shape, resolution_m, rng, max_wavelength_m=2.0)[..., None] * rng.normal(size=3)
    return np.clip(colour * shade[..., None] * tint, 0.0, 1.0).astype(np.float32)


def _blend(mask, a, b):
    return (a * (1 - mask[..., None]) + b * mask[..., None]).astype(np.float32)


def _fractal_seabed(x, y, res, rng):
    h = 0.12 * fractal_noise(x.shape, res, rng, max_wavelength_m=5.0) + 0.02 * fractal_noise(
        x.shape, res, rng, max_wavelength_m=0.5
    )
    sand = _texture("sand", x.shape, res, rng)
    rock = _texture("rock", x.shape, res, rng, 0.35)
    mask = np.clip((h - 0.05) / 0.1, 0, 1)
    return h, _blend(mask, sand, rock)


def _bommies(x, y, res, rng, count=None, keep_clear_y=None):
    ripples = 0.015 * np.sin(2 * np.pi * (x * 0.9 + 0.3 * y) / 0.35 + rng.uniform(0, 6.3))
    h = ripples + 0.03 * fractal_noise(x.shape, res, rng, max_wavelength_m=3.0)
    x_lo, x_hi, y_lo, y_hi = x.min(), x.max(), y.min(), y.max()
    area = (x_hi - x_lo) * (y_hi - y_lo)
    count = count if count is not None else int(rng.integers(max(2, int(area / 12)), max(3, int(area / 5))))
    albedo = _texture("sand", x.shape, res, rng)
    rough = fractal_noise(x.shape, res, rng, max_wavelength_m=0.4)
    materials = [k for k in MATERIALS if k.startswith("coral")] + ["algae"]
    textures = {}
    xs, ys = x[:, 0], y[0, :]
    for _ in range(count):
        cx = rng.uniform(x_lo, x_hi)
        cy = rng.uniform(y_lo, y_hi)
        radius = rng.uniform(0.3, 1.4)
        if keep_clear_y is not None and abs(cy) < keep_clear_y + radius:
            # keep the band |y| < keep_clear_y free (a path for the vehicle)
            cy = math.copysign(keep_clear_y + radius + abs(rng.normal(0, 0.5)), cy if cy != 0 else 1.0)
        height = rng.uniform(0.25, 1.6) * radius
        squash = rng.uniform(0.7, 1.3)
        material = str(rng.choice(materials))
        if material not in textures:
            textures[material] = _texture(material, x.shape, res, rng, 0.45)
        # Work inside the bommie's bounding box only.
        ix = np.flatnonzero(np.abs(xs - cx) <= radius)
        iy = np.flatnonzero(np.abs(ys - cy) <= radius / squash)
        if ix.size == 0 or iy.size == 0:
            continue
        box = np.ix_(ix, iy)
        r = np.hypot(x[box] - cx, (y[box] - cy) * squash) / radius
        mound = height * np.clip(1 - r**2, 0, None) ** 0.6 * (1 + 0.12 * rough[box])
        h[box] = np.maximum(h[box], mound)
        albedo[box] = _blend(np.clip((mound - 0.02) / 0.05, 0, 1), albedo[box], textures[material][box])
    return h, albedo


def _rubble(x, y, res, rng):
    h = 0.04 * fractal_noise(x.shape, res, rng, max_wavelength_m=3.0)
    albedo = _texture("sand", x.shape, res, rng)
    rock = _texture("rock", x.shape, res, rng, 0.4)
    algae = _texture("algae", x.shape, res, rng, 0.4)
    blocks = np.zeros_like(h)
    # The grid's bounds once: a full-grid min / max per block cost most of a large terrain's generation.
    x_lo, x_hi, y_lo, y_hi = x.min(), x.max(), y.min(), y.max()
    area = (x_hi - x_lo) * (y_hi - y_lo)
    for _ in range(int(area * 6)):
        cx, cy = rng.uniform(x_lo, x_hi), rng.uniform(y_lo, y_hi)
        size = rng.uniform(0.05, 0.3)
        sl = (np.abs(x[:, 0] - cx) < 2 * size, np.abs(y[0, :] - cy) < 2 * size)
        if not sl[0].any() or not sl[1].any():
            continue
        xi, yi = np.ix_(sl[0], sl[1])
        d = np.maximum(np.abs(x[xi, yi] - cx), np.abs(y[xi, yi] - cy) * rng.uniform(0.6, 1.4)) / size
        blocks[xi, yi] = np.maximum(blocks[xi, yi], size * 0.8 * np.clip(1 - d**3, 0, None))
    h = h + blocks
    mask = np.clip(blocks / 0.03, 0, 1)
    cover = np.clip(fractal_noise(x.shape, res, rng, max_wavelength_m=1.0), 0, 1)
    return h, _blend(mask, albedo, _blend(cover, rock, algae))


def _walls(x, y, res, rng, channel_half_width=None, wall_height=None):
    half = channel_half_width if channel_half_width is not None else rng.uniform(0.8, 2.0)
    height = wall_height if wall_height is not None else rng.uniform(1.5, 3.0)
    meander = 0.3 * np.sin(2 * np.pi * x / rng.uniform(6, 14) + rng.uniform(0, 6.3))
    dist = np.abs(y - meander) - half
    wall = height / (1 + np.exp(-dist / 0.12))
    rough = 0.05 * fractal_noise(x.shape, res, rng, max_wavelength_m=0.8)
    h = wall * (1 + rough) + 0.03 * fractal_noise(x.shape, res, rng, max_wavelength_m=3.0)
    albedo = _blend(
        np.clip(wall / 0.3, 0, 1),
        _texture("sand", x.shape, res, rng),
        _texture(str(rng.choice(["coral_brown", "rock", "coral_green"])), x.shape, res, rng, 0.45),
    )
    return h, albedo


def _sand_waves(x, y, res, rng):
    # Sand waves and swales (0.1-0.6 m crest to trough, 1.5-6 m apart, any heading), often crossed by a
    # longer undulation, with algae, rock or green coral settling on the crests: the soft bottoms between reef
    # patches. Their height is the cue a forward camera has to read from shading and texture alone.
    heading = rng.uniform(0.0, np.pi)
    along = x * np.cos(heading) + y * np.sin(heading)
    across = -x * np.sin(heading) + y * np.cos(heading)
    amplitude = rng.uniform(0.05, 0.3)
    wavelength = rng.uniform(1.5, 6.0)
    wave = np.sin(2 * np.pi * along / wavelength + rng.uniform(0, 2 * np.pi))
    if rng.random() < 0.6:
        wave = wave * np.cos(2 * np.pi * across / rng.uniform(3.0, 9.0) + rng.uniform(0, 2 * np.pi))
    h = amplitude * wave + 0.05 * fractal_noise(x.shape, res, rng, max_wavelength_m=5.0)
    h = h + 0.01 * fractal_noise(x.shape, res, rng, max_wavelength_m=0.3)
    albedo = _texture("sand", x.shape, res, rng)
    if rng.random() < 0.75:
        cover = _texture(str(rng.choice(["algae", "algae", "rock", "coral_green"])), x.shape, res, rng, 0.4)
        onset = rng.uniform(-0.3, 0.7) * amplitude
        width = rng.uniform(0.2, 1.0) * amplitude
        albedo = _blend(np.clip((h - onset) / width, 0, 1), albedo, cover)
    return h, albedo


# One table names the families and builds them; its order is FAMILIES' order, which seeds each family's terrains.
_BUILDERS = {
    "fractal_seabed": _fractal_seabed,
    "bommies": _bommies,
    "rubble": _rubble,
    "walls": _walls,
    "sand_waves": _sand_waves,
}
FAMILIES = tuple(_BUILDERS)


def make_terrain(
    family: str, seed: int, extent_m: tuple[float, float, float, float], resolution_m: float = 0.02, **kwargs
) -> Terrain:
    """A seeded procedural terrain.

    Args:
        family: one of `FAMILIES`: fractal_seabed, bommies (coral bommies on sand), rubble, walls (walls and
            channels higher than the vehicle), sand_waves (undulating sand, cover on the crests).
        seed: random seed; the same seed gives the same terrain.
        extent_m: (x_min, x_max, y_min, y_max), metres.
        resolution_m: vertex spacing (<= 2 cm for the simulator's truth), metres.
        **kwargs: family options (bommies: count, keep_clear_y; walls: channel_half_width, wall_height).

    Returns:
        The terrain; heights are around 0 m (the seabed), map frame.

    Raises:
        ValueError: unknown family or a bad extent.
    """
    if family not in FAMILIES:
        raise ValueError(f"terrain family {family!r} unknown; families: {', '.join(FAMILIES)}")
    x0, x1, y0, y1 = extent_m
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"extent_m: need x_max > x_min and y_max > y_min, got {extent_m}")
    rng = np.random.default_rng(np.random.SeedSequence([seed, FAMILIES.index(family)]))
    x, y = _grid(extent_m, resolution_m)
    h, albedo = _BUILDERS[family](x, y, resolution_m, rng, **kwargs)
    return Terrain(h, np.clip(albedo, 0, 1).astype(np.float32), resolution_m, (x0, y0))

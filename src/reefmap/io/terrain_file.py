"""User terrains from files: `.npz` (heights_m, resolution_m, optional origin_m, albedo) or GeoTIFF."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from reefmap.sim.terrain import Terrain

__all__ = ["load_terrain", "save_terrain_npz"]


def save_terrain_npz(terrain: Terrain, path: str | os.PathLike) -> Path:
    """Write a terrain as `.npz`.

    Raises:
        OSError: if the file cannot be written.
    """
    from reefmap.io.atomic import write_atomic

    return write_atomic(
        path,
        lambda h: np.savez_compressed(
            h,
            heights_m=terrain.heights_m,
            resolution_m=terrain.resolution_m,
            origin_m=np.asarray(terrain.origin_m),
            albedo=terrain.albedo,
        ),
    )


def load_terrain(path: str | os.PathLike) -> Terrain:
    """Load a heightmap as a terrain (i along x, j along y, metres, h up).

    `.npz`: arrays `heights_m` (nx, ny), `resolution_m`, optional `origin_m` (2,) and `albedo` (nx, ny, 3).
    GeoTIFF (`.tif`, `.tiff`): band 1 = height (metres, up), square pixels; x = easting (columns),
    y = northing (rows, flipped to increase with j); nodata cells are filled with the lowest valid height.

    Raises:
        ValueError: missing, corrupt or unsupported files, naming the file and the problem.
    """
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: terrain file not found")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        try:
            with np.load(p) as data:
                if "heights_m" not in data or "resolution_m" not in data:
                    raise ValueError(f"{p}: a terrain .npz needs arrays 'heights_m' and 'resolution_m'")
                origin = tuple(data["origin_m"]) if "origin_m" in data else (0.0, 0.0)
                albedo = data["albedo"] if "albedo" in data else None
                return Terrain.from_array(data["heights_m"], float(data["resolution_m"]), origin, albedo)
        except (OSError, zipfile.BadZipFile, EOFError) as exc:
            raise ValueError(f"{p}: corrupt terrain file ({exc})") from exc
    if suffix in (".tif", ".tiff"):
        import rasterio
        from rasterio.errors import RasterioIOError

        try:
            with rasterio.open(p) as src:
                band = src.read(1, masked=True).astype(np.float64)
                res_x, res_y = src.res
                if abs(res_x - res_y) > 1e-9 * max(res_x, res_y):
                    raise ValueError(f"{p}: pixels must be square, got {res_x} x {res_y}")
                bounds = src.bounds
        except RasterioIOError as exc:
            raise ValueError(f"{p}: cannot read GeoTIFF ({exc})") from exc
        if band.mask.all():
            raise ValueError(f"{p}: every height is nodata")
        heights = band.filled(float(band.min()))
        # rows run north to south; the terrain's j runs with y (north): transpose and flip.
        heights = heights[::-1, :].T
        origin = (bounds.left + res_x / 2, bounds.bottom + res_y / 2)
        return Terrain.from_array(heights, float(res_x), origin)
    raise ValueError(f"{p}: unsupported terrain format {suffix!r} (use .npz or .tif)")

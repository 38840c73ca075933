"""Probabilistic robot-centric elevation mapping (docs/architecture.md §6)."""

from reefmap.mapping.config import MapConfig
from reefmap.mapping.dive_map import TILE_LAYERS, DiveMap
from reefmap.mapping.elevation_map import BASIC_LAYERS, FUSED_LAYERS, RAW_LAYERS, ElevationMap, UpdateStats, fuse_map
from reefmap.mapping.grid import BufferRegion, GridMap
from reefmap.mapping.mapper import ElevationMapper, FrameStats

__all__ = [
    "BASIC_LAYERS",
    "FUSED_LAYERS",
    "RAW_LAYERS",
    "TILE_LAYERS",
    "BufferRegion",
    "DiveMap",
    "ElevationMap",
    "ElevationMapper",
    "FrameStats",
    "GridMap",
    "MapConfig",
    "UpdateStats",
    "fuse_map",
]

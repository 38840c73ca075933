"""Adapters to files and recordings: YAML configs, dataset folders, images, calibration files, CSV pose logs,
ROS bags (reading and writing), map archives and exports (GeoTIFF, PLY, grid_map bags), training splits.

Each module imports its own format library; nothing here is imported by the core.
"""

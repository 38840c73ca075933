"""The plane a match's window sees, from the source's ranged cells around it."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.geometry.camera import PinholeCamera
from reefmap.ranging.motion.match_align import window_offsets
from reefmap.ranging.motion.plane_sweep import block_rays
from reefmap.ranging.motion.pose_refine import PoseRefineConfig
from reefmap.ranging.motion.window_plane import window_ranges

CAMERA = PinholeCamera.from_fov(256, 192, 80.0)
DOWNSAMPLE = 4
DEFAULT_MISFIT = PoseRefineConfig().plane_max_misfit


def _plane_range(rays: np.ndarray, normal: np.ndarray, distance_m: float) -> np.ndarray:
    """Range along unit rays to the plane normal . X = distance (camera frame)."""
    return distance_m / (rays @ normal)


def _cells(stride: int = 2):
    uv, grid_rays = block_rays(CAMERA, DOWNSAMPLE)
    index = np.stack(np.meshgrid(np.arange(uv.shape[1]), np.arange(uv.shape[0]), indexing="xy"), axis=-1)
    return index[::stride, ::stride].reshape(-1, 2), grid_rays[::stride, ::stride].reshape(-1, 3), grid_rays


def _window_rays(index: np.ndarray, grid_rays: np.ndarray, half: int) -> np.ndarray:
    offsets = window_offsets(half).astype(int)
    cols = np.clip(index[:, None, 0] + offsets[None, :, 0], 0, grid_rays.shape[1] - 1)
    rows = np.clip(index[:, None, 1] + offsets[None, :, 1], 0, grid_rays.shape[0] - 1)
    return grid_rays[rows, cols]


def test_the_blocks_of_a_window_on_a_slanted_plane_get_the_plane_s_ranges():
    index, rays, grid_rays = _cells()
    # a floor 1 m below the camera, the camera pitched 30 degrees down (y down, z ahead)
    normal = np.array([0.0, np.cos(np.radians(30)), np.sin(np.radians(30))])
    range_m = _plane_range(rays, normal, 1.0)
    inside = (index[:, 0] > 2) & (index[:, 1] > 2) & (index[:, 0] < 60) & (index[:, 1] < 44) & (range_m > 0)
    cells = np.flatnonzero(inside)[::7]
    window = _window_rays(index[cells], grid_rays, 2)
    got = window_ranges(index[cells], rays[cells], range_m[cells], index, rays, range_m, window, 2, 0.05)
    np.testing.assert_allclose(got, _plane_range(window, normal, 1.0), rtol=1e-9)
    # the cell's range for every block misses the plane's by the floor's foreshortening
    assert np.max(np.abs(range_m[cells][:, None] / _plane_range(window, normal, 1.0) - 1)) > 0.02


def test_a_window_without_a_plane_keeps_the_cell_s_range():
    index, rays, grid_rays = _cells()
    range_m = np.full(len(index), 2.0)
    cell = np.flatnonzero((index[:, 0] == 32) & (index[:, 1] == 24))
    window = _window_rays(index[cell], grid_rays, 2)
    constant = np.full((1, window.shape[1]), 1.7)
    # alone: no neighbours within reach
    got = window_ranges(
        index[cell], rays[cell], np.array([1.7]), index[cell], rays[cell], np.array([1.7]), window, 2, 0.05
    )
    np.testing.assert_array_equal(got, constant)
    # a step in the surface across the window (a face's edge): the cells stray from any plane
    stepped = np.where(index[:, 0] > index[cell[0], 0], 1.0, 3.0)
    got = window_ranges(index[cell], rays[cell], np.array([1.7]), index, rays, stepped, window, 2, DEFAULT_MISFIT)
    np.testing.assert_array_equal(got, constant)
    # cells in one row cannot tell the plane's tilt across it
    row = index[:, 1] == index[cell[0], 1]
    got = window_ranges(index[cell], rays[cell], np.array([1.7]), index[row], rays[row], range_m[row], window, 2, 0.05)
    np.testing.assert_array_equal(got, constant)


def test_mismatched_inputs_are_refused():
    index, rays, grid_rays = _cells()
    window = _window_rays(index[:2], grid_rays, 2)
    with pytest.raises(ValueError, match="block rays"):
        window_ranges(index[:2], rays[:2], np.ones(2), index, rays, np.ones(len(index)), window[:1], 2, 0.05)
    with pytest.raises(ValueError, match="agree in length"):
        window_ranges(index[:2], rays[:2], np.ones(2), index, rays, np.ones(3), window, 2, 0.05)
    with pytest.raises(ValueError, match="reach_blocks"):
        window_ranges(index[:2], rays[:2], np.ones(2), index, rays, np.ones(len(index)), window, -1, 0.05)


def _planes_reference(index, cell_rays, cell_range, all_index, all_rays, all_range, rays, reach, max_misfit):
    """Plain NumPy: each window's least-squares plane in inverse depth over the cells within reach."""
    out = np.repeat(cell_range[:, None], rays.shape[1], axis=1).astype(float)
    depth = all_range * all_rays[:, 2]
    for i, (c, r) in enumerate(index):
        near = (np.abs(all_index[:, 0] - c) <= reach) & (np.abs(all_index[:, 1] - r) <= reach) & (depth > 0)
        if near.sum() < 3:
            continue
        basis = np.column_stack(
            [np.ones(near.sum()), all_rays[near, 0] / all_rays[near, 2], all_rays[near, 1] / all_rays[near, 2]]
        )
        inverse = 1.0 / depth[near]
        if np.linalg.matrix_rank(basis) < 3:
            continue
        coef = np.linalg.lstsq(basis, inverse, rcond=None)[0]
        if np.sqrt(np.mean((basis @ coef - inverse) ** 2)) > max_misfit / (cell_range[i] * cell_rays[i, 2]):
            continue
        w = coef[0] + coef[1] * rays[i, :, 0] / rays[i, :, 2] + coef[2] * rays[i, :, 1] / rays[i, :, 2]
        if np.all(w > 0):
            out[i] = 1.0 / (w * rays[i, :, 2])
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_compiled_fit_matches_the_plain_one(seed):
    rng = np.random.default_rng(seed)
    index, rays, grid_rays = _cells()
    normal = np.array([0.1, np.cos(np.radians(35)), np.sin(np.radians(35))])
    # a rough floor: some windows hold a plane within the limit, some do not; a fifth of the cells unranged
    range_m = _plane_range(rays, normal / np.linalg.norm(normal), 1.0) * rng.lognormal(0, 0.1, len(index))
    ranged = (range_m > 0) & (rng.random(len(index)) > 0.2)
    cells = np.flatnonzero(ranged)[::5]
    window = _window_rays(index[cells], grid_rays, 2)
    args = (index[cells], rays[cells], range_m[cells], index[ranged], rays[ranged], range_m[ranged], window, 2, 0.06)
    got = window_ranges(*args)
    expected = _planes_reference(*args)
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    on_plane = np.any(got != range_m[cells][:, None], axis=1)
    assert 0.1 < on_plane.mean() < 0.9, on_plane.mean()

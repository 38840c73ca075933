"""A multi-layer 2-D grid with grid_map semantics (ANYbotics grid_map), so that it can be written as a
`grid_map_msgs/GridMap` without copying.

Semantics (as grid_map):
- `position_m` is the centre of the window in the map frame; `length_m = size * resolution_m`.
- Cell (0, 0) of the *unwrapped* index is the +x/+y corner; rows grow toward -x, columns toward -y.
- Data lives in circular buffers: buffer index = (unwrapped index + start_index) mod size. Moving the
  window changes `start_index` and `position_m`; data stays where it is in memory and fixed in the map
  frame; cells that come into view are cleared to NaN.
- NaN means unknown.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["BufferRegion", "GridMap", "grid_size_cells"]


@dataclass(frozen=True)
class BufferRegion:
    """A rectangle of buffer cells, not wrapping: rows start_index[0] .. +size[0], cols likewise."""

    start_index: tuple[int, int]
    size: tuple[int, int]

    @property
    def slices(self) -> tuple[slice, slice]:
        """(row_slice, col_slice) into a layer buffer."""
        (r, c), (nr, nc) = self.start_index, self.size
        return slice(r, r + nr), slice(c, c + nc)


def _wrapped_ranges(start: int, count: int, size: int) -> list[tuple[int, int]]:
    """Buffer ranges (start, length) covering `count` cells from `start`, split where they wrap."""
    start %= size
    if start + count <= size:
        return [(start, count)]
    return [(start, size - start), (0, count - (size - start))]


def grid_size_cells(length_m: tuple[float, float], resolution_m: float) -> tuple[int, int]:
    """(rows, cols) of a window `length_m` (x, y) metres long at `resolution_m`: each rounded to whole cells, at
    least one."""
    rows, cols = (max(1, round(v / resolution_m)) for v in length_m)
    return rows, cols


class GridMap:
    """Layers of (rows, cols) float64 buffers over a square-celled window.

    Args:
        length_m: (lx, ly) window size in metres; rounded to whole cells.
        resolution_m: cell edge in metres.
        position_m: (x, y) of the window centre in the map frame, metres.
        layers: names of the layers to create (all NaN).
        basic_layers: layers that must all be finite for a cell to be valid; default: all layers.

    Raises:
        ValueError: non-positive or non-finite sizes, no layers, duplicate names, or unknown basic layers.
    """

    def __init__(
        self,
        length_m: tuple[float, float],
        resolution_m: float,
        position_m: tuple[float, float] = (0.0, 0.0),
        layers: Iterable[str] = ("elevation",),
        basic_layers: Iterable[str] | None = None,
    ) -> None:
        if not (math.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"resolution_m: must be positive and finite, got {resolution_m}")
        lengths = tuple(float(v) for v in length_m)
        if len(lengths) != 2 or not all(math.isfinite(v) and v > 0 for v in lengths):
            raise ValueError(f"length_m: expected two positive lengths, got {length_m}")
        rows, cols = grid_size_cells(lengths, resolution_m)
        layer_names = tuple(layers)
        if not layer_names or len(set(layer_names)) != len(layer_names):
            raise ValueError(f"layers: need one or more distinct names, got {layer_names}")
        basic = layer_names if basic_layers is None else tuple(basic_layers)
        missing = set(basic) - set(layer_names)
        if missing:
            raise ValueError(f"basic_layers: {sorted(missing)} are not layers")
        self._resolution_m = float(resolution_m)
        self._size = (int(rows), int(cols))
        self._start_index = (0, 0)
        self._position_m = self._checked_position(position_m, "position_m")
        self._origin_m = self._position_m.copy()
        self._offset_cells = (0, 0)
        self._layers: dict[str, NDArray[np.float64]] = {name: np.full(self._size, np.nan) for name in layer_names}
        self._basic_layers = basic

    @staticmethod
    def _checked_position(position_m: ArrayLike, name: str) -> NDArray[np.float64]:
        p = np.asarray(position_m, dtype=np.float64).reshape(-1)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{name}: expected two finite coordinates (x, y), got {position_m!r}")
        return p

    @staticmethod
    def _checked_positions(positions_m: ArrayLike) -> NDArray[np.float64]:
        """(N, 2) positions as a contiguous float64 array (non-finite rows are allowed: they lie outside)."""
        p = np.ascontiguousarray(positions_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"positions_m: expected shape (N, 2), got {p.shape}")
        return p

    # --- geometry -----------------------------------------------------------------------------------------
    @property
    def resolution_m(self) -> float:
        """Cell edge in metres."""
        return self._resolution_m

    @property
    def size(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self._size

    @property
    def length_m(self) -> tuple[float, float]:
        """(lx, ly) = size * resolution, metres."""
        return (self._size[0] * self._resolution_m, self._size[1] * self._resolution_m)

    @property
    def position_m(self) -> NDArray[np.float64]:
        """(2,) window centre in the map frame, metres (a copy)."""
        return self._position_m.copy()

    @property
    def start_index(self) -> tuple[int, int]:
        """Buffer index of the unwrapped cell (0, 0)."""
        return self._start_index

    @property
    def offset_cells(self) -> tuple[int, int]:
        """Whole cells (x, y) the window has moved since it was made: its position is the first one plus this
        times the resolution, computed from the integers so that no drift accumulates over a long run."""
        return self._offset_cells

    def global_indices(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The lattice index of each buffer row, (rows,), and of each buffer column, (cols,): the unwrapped index
        the cell had when the window was made (0 at its +x/+y corner then), fixed in the map frame however the
        window moves. Cell (i, j) of the lattice is centred at (x0 - (i + 0.5) res, y0 - (j + 0.5) res), (x0, y0)
        the first corner."""
        rows = (np.arange(self._size[0]) - self._start_index[0]) % self._size[0] - self._offset_cells[0]
        cols = (np.arange(self._size[1]) - self._start_index[1]) % self._size[1] - self._offset_cells[1]
        return rows.astype(np.int64), cols.astype(np.int64)

    @property
    def first_corner_m(self) -> NDArray[np.float64]:
        """(x, y) of the +x/+y corner of the window as it was made, metres: the origin of `global_indices`."""
        return self._origin_m + 0.5 * np.asarray(self.length_m)

    @property
    def layers(self) -> tuple[str, ...]:
        """Layer names in creation order."""
        return tuple(self._layers)

    @property
    def basic_layers(self) -> tuple[str, ...]:
        """Layers that must be finite for a cell to be valid."""
        return self._basic_layers

    def add_layer(self, name: str, fill: float = np.nan) -> None:
        """Add a layer filled with `fill`.

        Raises:
            ValueError: if the layer exists.
        """
        if name in self._layers:
            raise ValueError(f"add_layer: layer {name!r} exists")
        self._layers[name] = np.full(self._size, fill, dtype=np.float64)

    def __getitem__(self, layer: str) -> NDArray[np.float64]:
        """The raw (rows, cols) circular buffer of `layer` (a view; writes go to the map).

        Raises:
            KeyError: for an unknown layer, listing the layers.
        """
        try:
            return self._layers[layer]
        except KeyError:
            raise KeyError(f"unknown layer {layer!r}; layers: {', '.join(self._layers)}") from None

    def __contains__(self, layer: object) -> bool:
        return layer in self._layers

    def unwrapped(self, layer: str) -> NDArray[np.float64]:
        """A copy of `layer` with the circular buffer unrolled: row 0 at +x, column 0 at +y."""
        return self.unwrap(self[layer])

    def _checked_cells(self, array: ArrayLike, name: str) -> NDArray:
        a = np.asarray(array)
        if a.shape[:2] != self._size:
            raise ValueError(f"{name}: expected an array of the grid's {self._size} cells, got shape {a.shape}")
        return a

    def unwrap(self, array: ArrayLike) -> NDArray:
        """A copy of a per-cell array in buffer order, unrolled into spatial order (row 0 at +x, column 0 at +y),
        as `unwrapped` does for a layer.

        Args:
            array: (rows, cols, ...) any dtype, in buffer order.

        Raises:
            ValueError: if its first two axes are not the grid's size.
        """
        a = self._checked_cells(array, "unwrap")
        return np.roll(a, shift=(-self._start_index[0], -self._start_index[1]), axis=(0, 1))

    def wrap(self, array: ArrayLike) -> NDArray:
        """The inverse of `unwrap`: a per-cell array in spatial order, rolled into buffer order.

        Args:
            array: (rows, cols, ...) any dtype, in spatial order.

        Raises:
            ValueError: if its first two axes are not the grid's size.
        """
        a = self._checked_cells(array, "wrap")
        return np.roll(a, shift=self._start_index, axis=(0, 1))

    def is_inside(self, position_m: ArrayLike) -> bool:
        """True if (x, y) lies inside the window (closed toward +x/+y, open toward -x/-y, as the indices).

        Raises:
            ValueError: if the position is not two finite numbers.
        """
        p = self._checked_position(position_m, "position_m")
        return bool(self.buffer_indices(p[None, :])[1][0])

    def unwrapped_indices(self, positions_m: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Vectorised unwrapped (row, col) of many positions and whether each is inside.

        Args:
            positions_m: (N, 2) map-frame (x, y), metres.

        Returns:
            ((N, 2) int64 unwrapped indices, (N,) bool inside mask); indices of outside points are clipped.

        Raises:
            ValueError: if the input is not (N, 2).
        """
        p = self._checked_positions(positions_m)
        corner_offset = self._corner_m() - p
        with np.errstate(invalid="ignore"):
            idx_float = np.floor(corner_offset / self._resolution_m)
        inside = np.all(np.isfinite(idx_float), axis=1)
        inside &= np.all((idx_float >= 0) & (idx_float < np.asarray(self._size)), axis=1)
        idx = np.where(np.isfinite(idx_float), idx_float, 0).astype(np.int64)
        idx = np.clip(idx, 0, np.asarray(self._size) - 1)
        return idx, inside

    def _corner_m(self) -> NDArray[np.float64]:
        """(x, y) of the window's +x/+y corner, metres: the origin of the unwrapped index."""
        return self._position_m + 0.5 * np.asarray(self.length_m)

    def buffer_indices(self, positions_m: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Buffer (row, col) of many positions and whether each is inside: `unwrapped_indices` followed by
        `buffer_from_unwrapped`, in one compiled pass (the same arithmetic, so the same cells; tested).

        The cell lookup of `ElevationMap.add`, `index_from_position` and `is_inside` (one mechanism, so a point
        lands where the map says it does); for a 2,000-point scan the two numpy passes with their temporaries
        took longer than the measurement update itself. `unwrapped_indices` stays as its numpy form.

        Args:
            positions_m: (N, 2) map-frame (x, y), metres.

        Returns:
            ((N, 2) int64 buffer indices, (N,) bool inside mask); the indices of outside points are clipped
            into the window and mean nothing.

        Raises:
            ValueError: if the input is not (N, 2).
        """
        p = self._checked_positions(positions_m)
        corner = self._corner_m()
        return _buffer_indices(p, corner[0], corner[1], self._resolution_m, *self._size, *self._start_index)

    def buffer_from_unwrapped(self, unwrapped_index: ArrayLike) -> NDArray[np.int64]:
        """Buffer index of unwrapped indices (..., 2)."""
        u = np.asarray(unwrapped_index, dtype=np.int64)
        return (u + np.asarray(self._start_index)) % np.asarray(self._size)

    def unwrapped_from_buffer(self, buffer_index: ArrayLike) -> NDArray[np.int64]:
        """Unwrapped index of buffer indices (..., 2)."""
        b = np.asarray(buffer_index, dtype=np.int64)
        return (b - np.asarray(self._start_index)) % np.asarray(self._size)

    def index_from_position(self, position_m: ArrayLike) -> tuple[int, int]:
        """Buffer (row, col) of the cell containing (x, y).

        Raises:
            ValueError: if the position is not finite or lies outside the window.
        """
        p = self._checked_position(position_m, "position_m")
        idx, inside = self.buffer_indices(p[None, :])
        if not inside[0]:
            raise ValueError(f"position {tuple(p)} lies outside the map window {self.describe()}")
        row, col = idx[0]
        return int(row), int(col)

    def position_from_index(self, index: tuple[int, int]) -> NDArray[np.float64]:
        """(x, y) of the centre of buffer cell (row, col), metres.

        Raises:
            ValueError: if the index is outside the buffer.
        """
        row, col = (int(i) for i in index)
        if not (0 <= row < self._size[0] and 0 <= col < self._size[1]):
            raise ValueError(f"index {(row, col)} outside the buffer of size {self._size}")
        u = self.unwrapped_from_buffer((row, col))
        offset = 0.5 * np.asarray(self.length_m) - (u + 0.5) * self._resolution_m
        return self._position_m + offset

    def cell_axes(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """x of the cell centres of each buffer row, (rows,), and y of each buffer column, (cols,); metres,
        map frame (the grid is axis-aligned: a row shares one x, a column one y)."""
        rows = np.arange(self._size[0])
        cols = np.arange(self._size[1])
        urow = (rows - self._start_index[0]) % self._size[0]
        ucol = (cols - self._start_index[1]) % self._size[1]
        x = self._position_m[0] + 0.5 * self.length_m[0] - (urow + 0.5) * self._resolution_m
        y = self._position_m[1] + 0.5 * self.length_m[1] - (ucol + 0.5) * self._resolution_m
        return x, y

    def cell_positions(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(x, y) of every buffer cell's centre, each (rows, cols), metres."""
        x, y = self.cell_axes()
        return np.broadcast_to(x[:, None], self._size).copy(), np.broadcast_to(y[None, :], self._size).copy()

    def is_valid(self, index: tuple[int, int]) -> bool:
        """True if every basic layer is finite at buffer cell (row, col).

        Raises:
            ValueError: if the index is outside the buffer.
        """
        row, col = (int(i) for i in index)
        if not (0 <= row < self._size[0] and 0 <= col < self._size[1]):
            raise ValueError(f"index {(row, col)} outside the buffer of size {self._size}")
        return all(math.isfinite(self._layers[name][row, col]) for name in self._basic_layers)

    def valid_mask(self) -> NDArray[np.bool_]:
        """(rows, cols) bool buffer: every basic layer finite."""
        mask = np.ones(self._size, dtype=bool)
        for name in self._basic_layers:
            mask &= np.isfinite(self._layers[name])
        return mask

    def clear(self) -> None:
        """Set every cell of every layer to NaN."""
        for data in self._layers.values():
            data.fill(np.nan)

    def move(self, position_m: ArrayLike) -> list[BufferRegion]:
        """Shift the window to the whole-cell position nearest `position_m`, without copying data.

        Cells that stay in view keep their data (fixed in the map frame); cells that come into view are set to
        NaN in every layer.

        Args:
            position_m: (x, y) new centre, metres.

        Returns:
            The buffer regions that were cleared (none if the window did not move); they may overlap.

        Raises:
            ValueError: if the position is not two finite numbers.
        """
        shift_cells, new_start, cleared = self._planned_move(position_m)
        for region in cleared:
            for data in self._layers.values():
                data[region.slices] = np.nan
        self._start_index = new_start
        self._offset_cells = (self._offset_cells[0] + int(shift_cells[0]), self._offset_cells[1] + int(shift_cells[1]))
        self._position_m = self._origin_m + np.asarray(self._offset_cells, dtype=np.float64) * self._resolution_m
        return cleared

    def leaving_mask(self, position_m: ArrayLike) -> NDArray[np.bool_]:
        """(rows, cols) bool buffer: the cells whose data `move(position_m)` would clear (they leave the window);
        nothing changes.

        Raises:
            ValueError: if the position is not two finite numbers.
        """
        mask = np.zeros(self._size, dtype=bool)
        for region in self._planned_move(position_m)[2]:
            mask[region.slices] = True
        return mask

    def _planned_move(self, position_m: ArrayLike) -> tuple[NDArray[np.int64], tuple[int, int], list[BufferRegion]]:
        """(the shift in whole cells, the start index after it, the buffer regions it clears) of a move."""
        target = self._checked_position(position_m, "position_m")
        shift_cells = np.rint((target - self._position_m) / self._resolution_m).astype(np.int64)
        if not np.any(shift_cells):
            return shift_cells, self._start_index, []
        rows, cols = self._size
        if abs(shift_cells[0]) >= rows or abs(shift_cells[1]) >= cols:
            return shift_cells, (0, 0), [BufferRegion((0, 0), self._size)]
        # A +x move by s cells raises every cell's unwrapped row by s, so start_index falls by s; the s rows now
        # at unwrapped 0..s-1 are new (s > 0), or the last |s| rows (s < 0). Same for columns.
        new_start = (
            (self._start_index[0] - int(shift_cells[0])) % rows,
            (self._start_index[1] - int(shift_cells[1])) % cols,
        )
        cleared: list[BufferRegion] = []
        s_row, s_col = int(shift_cells[0]), int(shift_cells[1])
        if s_row:
            first = 0 if s_row > 0 else rows + s_row
            for start, count in _wrapped_ranges(new_start[0] + first, abs(s_row), rows):
                cleared.append(BufferRegion((start, 0), (count, cols)))
        if s_col:
            first = 0 if s_col > 0 else cols + s_col
            for start, count in _wrapped_ranges(new_start[1] + first, abs(s_col), cols):
                cleared.append(BufferRegion((0, start), (rows, count)))
        return shift_cells, new_start, cleared

    def describe(self) -> str:
        """One line: size, resolution and extent."""
        (x0, y0), (lx, ly) = self._position_m, self.length_m
        return (
            f"{self._size[0]}x{self._size[1]} cells at {self._resolution_m} m, "
            f"x [{x0 - lx / 2:.3f}, {x0 + lx / 2:.3f}], y [{y0 - ly / 2:.3f}, {y0 + ly / 2:.3f}]"
        )

    def empty_like(self, layers: Iterable[str], basic_layers: Iterable[str] | None = None) -> GridMap:
        """A new all-NaN map with this one's geometry and start index and the given layers.

        Raises:
            ValueError: as the constructor, for bad layer names.
        """
        out = GridMap(self.length_m, self._resolution_m, tuple(self._position_m), layers, basic_layers)
        out.set_start_index(self._start_index)
        return out

    def set_start_index(self, start_index: tuple[int, int]) -> None:
        """Declare the circular-buffer offset of the data (as grid_map's `setStartIndex`), e.g. when
        loading buffers written elsewhere; no data moves.

        Raises:
            ValueError: if the index is outside the buffer.
        """
        row, col = (int(i) for i in start_index)
        if not (0 <= row < self._size[0] and 0 <= col < self._size[1]):
            raise ValueError(f"start_index {(row, col)} outside the buffer of size {self._size}")
        self._start_index = (row, col)

    def copy(self) -> GridMap:
        """A deep copy."""
        out = GridMap.__new__(GridMap)
        out._resolution_m = self._resolution_m
        out._size = self._size
        out._start_index = self._start_index
        out._position_m = self._position_m.copy()
        out._origin_m = self._origin_m.copy()
        out._offset_cells = self._offset_cells
        out._layers = {name: data.copy() for name, data in self._layers.items()}
        out._basic_layers = self._basic_layers
        return out


@numba.njit(cache=True)
def _buffer_indices(
    positions: NDArray[np.float64],
    corner_x: float,
    corner_y: float,
    resolution: float,
    rows: int,
    cols: int,
    start_row: int,
    start_col: int,
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Kernel of `GridMap.buffer_indices`; the expressions of `unwrapped_indices` per point."""
    n = positions.shape[0]
    out = np.empty((n, 2), dtype=np.int64)
    inside = np.empty(n, dtype=np.bool_)
    size = (rows, cols)
    start = (start_row, start_col)
    corner = (corner_x, corner_y)
    for i in range(n):
        ok = True
        for axis in range(2):
            f = np.floor((corner[axis] - positions[i, axis]) / resolution)
            if not math.isfinite(f):
                ok = False
                u = 0
            else:
                if f < 0 or f >= size[axis]:
                    ok = False
                u = int(min(max(f, 0.0), size[axis] - 1.0))
            out[i, axis] = (u + start[axis]) % size[axis]
        inside[i] = ok
    return out, inside

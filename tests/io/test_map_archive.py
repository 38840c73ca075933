import numpy as np
import pytest

from reefmap.io.map_archive import load_map_npz, save_map_npz
from reefmap.mapping.elevation_map import ElevationMap


def test_round_trip_keeps_layers_and_geometry(tmp_path, rng):
    emap = ElevationMap((1.0, 0.6), 0.02)
    emap.move((0.33, -0.12))
    points = np.column_stack([rng.uniform(-0.1, 0.8, 500), rng.uniform(-0.4, 0.1, 500), rng.normal(size=500)])
    emap.add(points, np.full(500, 1e-3))
    fused = emap.fused()
    path = save_map_npz({"raw": emap.grid, "fused": fused}, tmp_path / "map.npz", metadata={"frame": "map"})
    grids, meta = load_map_npz(path)
    assert meta == {"frame": "map"}
    for name, original in (("raw", emap.grid), ("fused", fused)):
        loaded = grids[name]
        assert loaded.start_index == original.start_index and loaded.size == original.size
        np.testing.assert_allclose(loaded.position_m, original.position_m)
        for layer in original.layers:
            np.testing.assert_array_equal(loaded[layer], original[layer])
        assert loaded.index_from_position((0.4, -0.1)) == original.index_from_position((0.4, -0.1))
    assert not list(tmp_path.glob(".map.npz*"))  # no temporary left behind


def test_corrupt_and_missing_archives(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_map_npz(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(ValueError, match="corrupt"):
        load_map_npz(bad)


def test_unwritable_output_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    emap = ElevationMap((0.2, 0.2), 0.02)
    with pytest.raises(OSError, match="cannot write"):
        save_map_npz({"raw": emap.grid}, blocker / "map.npz")

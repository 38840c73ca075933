import pytest

from reefmap.io.atomic import atomic_folder, write_atomic


def test_write_atomic_leaves_the_old_file_on_error(tmp_path):
    path = write_atomic(tmp_path / "a.txt", lambda h: h.write(b"old"))

    def fail(handle):
        handle.write(b"half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_atomic(path, fail)
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_atomic_folder_replaces_only_on_success(tmp_path):
    target = tmp_path / "bag"
    target.mkdir()
    (target / "old").write_text("old")
    with pytest.raises(RuntimeError), atomic_folder(target) as partial:
        partial.mkdir()
        (partial / "new").write_text("half")
        raise RuntimeError("interrupted")
    assert [p.name for p in target.iterdir()] == ["old"] and [p.name for p in tmp_path.iterdir()] == ["bag"]
    with atomic_folder(target) as partial:
        assert not partial.exists()  # a writer that creates its folder itself gets a free name
        partial.mkdir()
        (partial / "new").write_text("new")
    assert [p.name for p in target.iterdir()] == ["new"] and [p.name for p in tmp_path.iterdir()] == ["bag"]


def test_a_killed_writers_temporaries_are_removed_by_the_next_writer(tmp_path):
    import os
    import time

    from reefmap.io.atomic import remove_stale_temporaries

    (tmp_path / "images").mkdir()
    stale = tmp_path / "images" / ".000003.png.abc123.tmp"
    fresh = tmp_path / "images" / ".000004.png.def456.tmp"
    for path in (stale, fresh):
        path.write_bytes(b"half")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    assert remove_stale_temporaries(tmp_path) == 1
    assert not stale.exists() and fresh.exists()  # a writer may still be at work on a fresh one

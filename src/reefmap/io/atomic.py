"""Atomic file writing: a temporary file in the target folder, then a rename."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from reefmap.io.output_folder import current_umask, swap_in

__all__ = ["atomic_folder", "atomic_path", "remove_stale_temporaries", "write_atomic", "write_json"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success it is renamed onto `path`, on error removed.

    Raises:
        OSError: if the folder cannot be created or written, naming the path.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix or ".tmp", dir=target.parent)
    except OSError as exc:
        raise OSError(f"{target}: cannot write ({exc.strerror or exc})") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp makes the file private (0600); give it the mode a plain open() would have
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a fresh, not yet existing folder path of the same name as `path`, inside a hidden staging folder
    beside it (a bag writer names its data file after its folder, so the finished bag's files carry the final
    name); on success it replaces `path` in one step (`reefmap.io.output_folder.swap_in`: an older folder or
    file of that name is removed only then), on error it is removed.

    Raises:
        OSError: if the parent folder cannot be created.
    """
    target = Path(path)
    staging = target.with_name(f".{target.name}.partial")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"{target}: cannot write ({exc.strerror or exc})") from exc
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    try:
        yield staging / target.name
        swap_in(staging / target.name, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def write_atomic(path: str | os.PathLike, write: Callable[[IO[bytes]], None]) -> Path:
    """Write a file atomically through `write(file_object)`; returns the final path.

    Raises:
        OSError: if the target cannot be written, naming the path.
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        write(handle)
    return Path(path)


def _json_default(value):
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_json(path: str | os.PathLike, data: object) -> Path:
    """Write `data` as indented JSON atomically (numpy scalars and arrays as plain numbers and lists).

    Raises:
        OSError: if the target cannot be written. TypeError: an unserialisable value.
    """
    import json

    text = json.dumps(data, indent=2, default=_json_default).encode()
    return write_atomic(path, lambda handle: handle.write(text))


def remove_stale_temporaries(folder: str | os.PathLike, older_than_s: float = 300.0) -> int:
    """Remove the temporary files (`.NAME.*.tmp`) that a killed writer left in `folder` and its subfolders;
    those younger than `older_than_s` may belong to a writer still at work and stay. Returns how many went.

    Raises:
        Nothing: a file that cannot be removed is left.
    """
    import time

    root = Path(folder)
    if not root.is_dir():
        return 0
    now = time.time()
    removed = 0
    for path in root.rglob(".*.tmp"):
        try:
            if path.is_file() and now - path.stat().st_mtime > older_than_s:
                path.unlink()
                removed += 1
        except OSError:
            continue
    return removed

"""Output folders replaced as a whole: a run writes into a staging folder beside `--out` and swaps it in at
the end, so that a kill at any moment leaves either the previous complete output or the new complete one.

On Linux the swap is one `renameat2(RENAME_EXCHANGE)` of the two folders; where that is not available, two
renames, and a folder left half-swapped by a kill between them is put back by the next run. Staging folders
of runs that were killed are removed by the next run into the same place.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["check_separate", "current_umask", "staged_output", "swap_in"]

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _leftovers(out: Path) -> list[tuple[Path, str, int]]:
    """(path, kind, pid) of the staging ('staging') and swapped-out ('old') folders of runs into `out`."""
    found = []
    for kind in ("staging", "old"):
        for path in out.parent.glob(f".{out.name}.{kind}-*"):
            pid_text = path.name.removeprefix(f".{out.name}.{kind}-").split("-")[0]
            if pid_text.isdigit():
                found.append((path, kind, int(pid_text)))
    return found


def _tidy(out: Path) -> None:
    """Put back an output a killed swap left out, and remove the folders of runs that are not running."""
    for path, kind, pid in _leftovers(out):
        if _pid_alive(pid) and pid != os.getpid():
            continue
        if kind == "old" and not out.exists():
            path.rename(out)
        else:
            shutil.rmtree(path, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2); False where the system cannot."""
    libc_name = ctypes.util.find_library("c")
    if libc_name is None:
        return False
    libc = ctypes.CDLL(libc_name, use_errno=True)
    renameat2 = getattr(libc, "renameat2", None)
    if renameat2 is None:
        return False
    result = renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if result == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(code, f"cannot swap {a} and {b} ({os.strerror(code)})")


def swap_in(finished: Path, out: Path) -> None:
    """Put the finished folder `finished` (beside `out`, on its file system) in the place of `out`, whatever was
    there (a folder, a file or nothing), in one step where the system can; the previous one is removed after.

    Raises:
        OSError: where the system refuses the renames.
    """
    if not out.exists():
        finished.rename(out)
        return
    if _exchange(finished, out):
        _remove(finished)  # now the previous output
        return
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    out.rename(old)
    finished.rename(out)
    _remove(old)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def check_separate(out: str | os.PathLike, *inputs: str | os.PathLike | None) -> None:
    """Refuse an output folder that is an input or holds one, or lies inside one: replacing it would replace
    or mix into the input.

    Raises:
        ValueError: naming the output and the input.
    """
    target = Path(out).resolve()
    for item in inputs:
        if item is None:
            continue
        source = Path(item).resolve()
        if target == source or source.is_relative_to(target) or target.is_relative_to(source):
            raise ValueError(f"--out {out}: the output folder would replace or lie inside the input {item}")


@contextlib.contextmanager
def staged_output(out: str | os.PathLike) -> Iterator[Path]:
    """Yield a fresh staging folder beside `out`; on success it replaces `out` as a whole, on error (or a
    signal) it is removed and `out` is left as it was.

    Raises:
        OSError: naming `out`, where it is a file or its folder cannot be written.
    """
    target = Path(out)
    if target.exists() and not target.is_dir():
        raise OSError(f"--out {target}: exists and is not a folder")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _tidy(target)
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.staging-{os.getpid()}-", dir=target.parent))
    except OSError as exc:
        raise OSError(f"--out {target}: cannot write there ({exc.strerror or exc})") from exc
    try:
        yield staging
        os.chmod(staging, 0o777 & ~current_umask())
        swap_in(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def current_umask() -> int:
    """The process's file-creation mask, read without changing it (os.umask can only set it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask

"""Atomic file writes: a file appears whole under its name, or not at all; and a lock for caches.

The file is written to a temporary file in the target's directory, given the
mode an ordinary ``open(path, "w")`` would give it (``0o666`` less the
process umask; :func:`tempfile.mkstemp` alone would leave it ``0o600``),
fsynced, then moved over the target with :func:`os.replace`.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "write_text_atomic", "exclusive_lock", "current_umask", "default_file_mode"]

_UMASK_LOCK = threading.Lock()


def _umask_from_proc() -> int | None:
    """The umask from ``/proc/self/status`` (Linux 4.7+), or ``None`` where it is not there."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        return None
    return None


def current_umask() -> int:
    """Return the process umask without changing it where the platform allows.

    On Linux it is read from ``/proc/self/status``. Elsewhere it is read by
    setting and restoring it with :func:`os.umask`, under a lock: calls of this
    function do not race each other, but a file created by another thread in
    between would get the temporary mask ``0o077`` (stricter, never looser).

    Returns
    -------
    int
        The umask, e.g. ``0o022``.
    """
    mask = _umask_from_proc()
    if mask is not None:
        return mask
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def default_file_mode() -> int:
    """Return the permission bits a new file gets from ``open(path, "w")``: ``0o666 & ~umask``."""
    return 0o666 & ~current_umask()


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success fsync it and move it over ``path``.

    The file ends up with the mode :func:`default_file_mode` gives (the umask
    is followed, whatever the mode of a file it replaces). On any exception
    the temporary file is removed and an existing ``path`` is left untouched.

    Parameters
    ----------
    path : str or os.PathLike
        The target file.

    Yields
    ------
    pathlib.Path
        The temporary file to write (it exists, empty).

    Raises
    ------
    FileNotFoundError
        If the target directory does not exist.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise FileNotFoundError(f"cannot write {path}: directory {directory} does not exist")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, default_file_mode())
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # persist the rename (best effort, not on every platform)
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically and return the path.

    Parameters
    ----------
    path : str or os.PathLike
        The target file; see :func:`atomic_path`.
    text : str
        The content.

    Returns
    -------
    pathlib.Path
        The written path.
    """
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


@contextlib.contextmanager
def exclusive_lock(path) -> Iterator[None]:
    """Hold an exclusive advisory lock (``flock``) on the file ``path`` while the block runs.

    Processes that fill one cache entry (the seeds of a parallel sweep that need the same data)
    take the entry's lock, look again whether it is there, and compute it only if not: one
    computes, the others wait and read. The lock file is created if needed and left in place
    (removing it would let a waiting process lock a file no one else sees). The lock is released
    when the block ends, or when the process dies.

    Parameters
    ----------
    path : str or os.PathLike
        The lock file; its directory is created if needed.

    Notes
    -----
    Where :mod:`fcntl` is missing (Windows) the block runs without a lock: the cache then stays
    correct (its files are written atomically) but parallel runs may compute an entry twice.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on Linux or macOS
        yield
        return
    with open(path, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield

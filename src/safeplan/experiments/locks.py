"""One process per output folder: an exclusive lock held for the whole run.

The lock is ``fcntl.flock`` on ``FOLDER/.lock``, which holds the holder's PID. The
operating system releases it when the process ends, however it ends, so a lock left
by a killed run never blocks the resume that follows.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from safeplan.errors import ConfigError

LOCK_NAME = ".lock"


@contextmanager
def exclusive(lock_file: Path, what: str) -> Iterator[None]:
    """Hold ``lock_file`` (made if absent) for the ``with`` block; another process
    holding it is a one-line error naming ``what`` and the holder's PID."""
    lock_file.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock_file, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            raise ConfigError(
                f"{what}: in use by another safeplan process (PID {holder}); wait for it to end or use another folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def folder_lock(folder: Path, option: str = "--out") -> contextmanager:
    """The lock of an output folder (``FOLDER/.lock``); a file in the folder's place is
    a one-line error."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{option} {folder}: is a file, not a folder")
    return exclusive(folder / LOCK_NAME, f"{option} {folder}")

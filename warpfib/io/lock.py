"""One writer per run directory: `run` and `resume` hold a lock on DIR/.lock for their whole life.

The lock is fcntl.flock on that file, taken without waiting: a second writer is refused with the
pid of the holder, which writes it into the file while it holds the lock and empties the file
when it lets go. The system drops a lock when its process ends, however it ends, so the lock of
a killed run is simply taken over by the next writer. The file itself stays: removing it would
let two writers lock two different files.
"""

import contextlib
import fcntl
import os
from pathlib import Path

from warpfib.io.atomic import OutputError, reason

LOCK_FILE = ".lock"


class DirectoryInUse(ValueError):
    """Another process holds the run directory's lock."""


class RunLock:
    """While entered, this process is the one writer of `folder` (an existing directory)."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_FILE
        self._fd = None

    def __enter__(self):
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise OutputError(self.path, reason(err)) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise DirectoryInUse(
                f"{self.folder} is in use by another warpfib process (pid {holder}, "
                f"which holds {self.path}); wait for it to end or stop it first"
            ) from None
        with contextlib.suppress(OSError):  # the pid only informs a refused writer
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc):
        with contextlib.suppress(OSError):
            os.ftruncate(self._fd, 0)  # at rest the file is empty: a refused run leaves the directory as it was
        os.close(self._fd)  # lets go of the lock
        self._fd = None

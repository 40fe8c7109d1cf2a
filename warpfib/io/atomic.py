"""Files replaced whole: written beside their target, synced, then renamed over it.

A rename within one folder is atomic, so a reader, a kill at any instant or a full disk only
ever meets the old file or the new one, never half of one. A write that fails — OSError, or the
RuntimeError that h5py raises for HDF5 — removes its temporary file and raises OutputError
naming the target; the old file stays as it was. HDF5 files are written through a Python file
that keeps the first write error (`hdf5_file`): written directly, HDF5 meets a full disk as it
closes the file, where h5py reports nothing or a RuntimeError and leaves a half-closed file
behind that crashes the interpreter at exit.
"""

import contextlib
import errno
import os
from pathlib import Path

import h5py

TEMPORARY_MARK = ".tmp"
WRITE_ERRORS = (OSError, RuntimeError)  # RuntimeError: HDF5's, through h5py


class OutputError(Exception):
    """A file of a run could not be written (disk full, read-only, removed); names the path.

    step: the step the run had reached when the write failed (None before the first step);
    checkpoint: the step of the last good checkpoint then (None if there is none)."""

    def __init__(self, path, reason: str, step=None, checkpoint=None):
        super().__init__(f"cannot write {path}: {reason}")
        self.path, self.reason, self.step, self.checkpoint = Path(path), reason, step, checkpoint

    def at(self, step, checkpoint) -> "OutputError":
        """The same failure, marked with where the run stopped."""
        return OutputError(self.path, self.reason, step, checkpoint)


def parts_folder(path) -> Path:
    """The folder beside a file that holds its parts: series.h5 -> series.d."""
    path = Path(path)
    return path.with_name(f"{path.stem}.d")


def temporary_path(path) -> Path:
    """The name a file is written under before it replaces `path`: hidden, same folder and
    extension (the writers pick their format by extension), e.g. .series.tmp.h5."""
    path = Path(path)
    return path.with_name(f".{path.stem}{TEMPORARY_MARK}{path.suffix}")


def is_temporary(path) -> bool:
    path = Path(path)
    return path.name.startswith(".") and path.stem.endswith(TEMPORARY_MARK)


def replace(path, write):
    """Write `path` whole: write(temporary_path) fills the temporary file, which is then synced
    to disk and renamed over `path`. A write error on the way -> OutputError; nothing is left
    behind."""
    path = Path(path)
    temporary = temporary_path(path)
    try:
        write(temporary)
        _sync(temporary)
        os.replace(temporary, path)
    except WRITE_ERRORS as err:
        _discard(temporary)
        raise OutputError(path, reason(err)) from None
    except BaseException:
        _discard(temporary)
        raise


def _discard(temporary: Path):
    with contextlib.suppress(OSError):  # e.g. a read-only disk refuses even to look
        temporary.unlink(missing_ok=True)


def reason(err: Exception) -> str:
    """One line for a write error: "No space left on device" rather than HDF5's error stack."""
    code = getattr(err, "errno", None) or next((c for c in _CODES if f"errno = {c}," in str(err)), None)
    if code:
        return os.strerror(code)
    return (str(err).strip().splitlines() or [type(err).__name__])[0]


_CODES = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO)  # as HDF5 quotes them


@contextlib.contextmanager
def hdf5_file(temporary):
    """A new HDF5 file at `temporary` for `replace` to fill, written through a Python file
    object: the first write that fails (a full disk) is kept and raised once HDF5 has closed
    the file, which it then does cleanly."""
    with open(temporary, "wb", buffering=0) as raw:  # unbuffered: nothing left to fail when it closes
        sink = _FirstError(raw)
        with h5py.File(sink, "w") as f:
            yield f
    if sink.error is not None:
        raise sink.error


class _FirstError:
    """A binary file for h5py that keeps its first write error and drops every write after it:
    HDF5 never meets the error, so it never holds a half-closed file (which crashes the
    interpreter when it exits), and the file is discarded anyway."""

    def __init__(self, raw):
        self._raw, self.error = raw, None

    def __getattr__(self, name):  # seek, tell, read, readinto
        return getattr(self._raw, name)

    def _guarded(self, call, *args, dropped=None):
        if self.error is None:
            try:
                return call(*args)
            except OSError as err:
                self.error = err
        return dropped

    def write(self, data):
        data = memoryview(data).cast("B")
        self._guarded(self._write_all, data)
        return data.nbytes

    def _write_all(self, data):
        while data:
            data = data[self._raw.write(data) :]

    def truncate(self, size=None):
        return self._guarded(self._raw.truncate, size, dropped=size)

    def flush(self):
        self._guarded(self._raw.flush)


def writable(path):
    """OutputError unless the run can write `path`: a folder it creates files in, or a file it
    replaces or removes (not made read-only or immutable). Changes nothing."""
    path = Path(path)
    try:
        if path.is_dir():
            if not os.access(path, os.W_OK | os.X_OK):
                raise OSError(errno.EACCES, os.strerror(errno.EACCES))
        elif path.exists():
            os.close(os.open(path, os.O_WRONLY))  # no O_TRUNC, nothing written: refused if read-only or immutable
    except OSError as err:
        raise OutputError(path, reason(err)) from None


def write_text(path, text: str):
    replace(path, lambda temporary: Path(temporary).write_text(text, encoding="utf-8"))


def _sync(path):
    """Data on disk before the rename makes it visible: after a power cut the folder then holds
    the old file or the whole new one."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_temporaries(folder):
    """Temporary files a killed writer left in `folder` (they are never read)."""
    folder = Path(folder)
    if folder.is_dir():
        for path in folder.iterdir():
            if path.is_file() and is_temporary(path):
                _discard(path)

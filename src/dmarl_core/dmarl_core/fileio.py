"""Atomic file writes: a reader (or a run killed half-way) never sees half a file. The one writer of the
project: `AtomicFile` streams into a temporary name in the same folder, then fsyncs and renames over the
target; `atomic_write` / `atomic_write_json` are the one-shot forms."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, BinaryIO


def _readable_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask  # mkstemp makes 0600; results should read like any file the user writes


def check_writable(path: str | os.PathLike, what: str) -> Path:
    """Name a place that cannot be written before any work starts: `path` is a file to be written (its folder is
    made if missing). Tries a temporary file beside it; raises OSError('<what> <path>: cannot write there
    (<reason>)')."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".probe")
        os.close(fd)
        os.unlink(probe)
    except (FileExistsError, NotADirectoryError):
        raise OSError(f"{what} {path}: cannot write there (a part of the path is a file, not a folder)") from None
    except OSError as exc:
        raise OSError(f"{what} {path}: cannot write there ({exc.strerror or exc})") from None
    return path


class AtomicFile:
    """`with AtomicFile(path) as fh: fh.write(...)`: the data appears at `path` only when the block ends
    without an error; on an error the temporary file is removed and an old `path` is kept. `temp_name` names
    the temporary file (a recorder uses `BAG_0.mcap.part`, so a crash leaves a readable prefix under that name);
    by default it is a hidden unique name."""

    def __init__(self, path: str | os.PathLike, temp_name: str | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.named_temp = temp_name is not None
        if temp_name is None:
            fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
            self.temp = Path(tmp)
            self.fh: BinaryIO = os.fdopen(fd, "wb")
        else:
            self.temp = self.path.with_name(temp_name)
            self.fh = open(self.temp, "wb")
        os.chmod(self.temp, _readable_mode())

    def __enter__(self) -> BinaryIO:
        return self.fh

    def commit(self) -> Path:
        """Move the data to `path`; on a failure (a full disk) an old `path` is kept, the temporary file removed (a
        named one kept: it is a readable prefix), and the OSError raised."""
        try:
            self.fh.flush()
            os.fsync(self.fh.fileno())
            self.fh.close()
            os.replace(self.temp, self.path)
        except OSError:
            self.abort(keep_temp=self.named_temp)  # a named temporary file is a readable prefix: kept
            raise
        fsync_dir(self.path.parent)
        return self.path

    def abort(self, keep_temp: bool = False) -> None:
        """Give up: close the file (what cannot be flushed is dropped) and remove it unless `keep_temp`."""
        try:
            self.fh.close()
        except OSError:
            pass  # the buffer could not be written (a full disk): nothing more to keep
        if not keep_temp:
            self.temp.unlink(missing_ok=True)

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


def fsync_dir(folder: str | os.PathLike) -> None:
    """Make a rename in `folder` durable."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically (temporary file, fsync, rename)."""
    with AtomicFile(path) as fh:
        fh.write(data)
    return Path(path)


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())




def write_result(path: str | os.PathLike, obj: Any, log_error, what: str) -> bool:
    """Write a node's result file at the end of a run; if the write fails late (a full disk, a folder gone
    read-only) say what was lost through `log_error` and return False: the run's other files and an older `path`
    are kept, and the node goes on to exit with RESULT_NOT_WRITTEN instead of a traceback."""
    try:
        atomic_write_json(path, obj)
    except OSError as exc:
        log_error(f"could not write {path} ({exc.strerror or exc}): {what} is lost; an older file there is kept")
        return False
    return True

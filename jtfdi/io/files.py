"""Safe file writing: atomic replacement, output paths checked before the work, one writer per file."""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import os
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from ..exceptions import InputError, LockError


def check_output_path(path: str | Path, *, what: str = "output file") -> Path:
    """Check that `path` can be written, before any long work that will write it.

    Raises:
        InputError: the path is a folder, its folder does not exist, or is not writable.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{what} {path} is a folder; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"cannot write {what} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise InputError(f"cannot write {what} {path}: folder {parent} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(f"cannot write {what} {path}: the file is read-only")
    return path


@contextlib.contextmanager
def atomic_writer(path: str | Path, mode: str = "wb", *, what: str = "file") -> Iterator[IO]:
    """Open a temporary file beside `path`; on success flush, fsync and rename it onto `path`.

    A reader never sees a half-written file: if the writer is killed or raises,
    `path` keeps its old content (or stays absent) and the temporary file is removed.

    Raises:
        InputError: the folder does not exist or is not writable.
    """
    path = check_output_path(path, what=what)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        text = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **text) as fh:  # type: ignore[call-overload]
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str, *, what: str = "file") -> Path:
    """Write `text` (UTF-8) to `path` atomically (see `atomic_writer`)."""
    with atomic_writer(path, "w", what=what) as fh:
        fh.write(text)
    return Path(path)


def atomic_write(path: str | Path, write: Callable[[IO], object], *, what: str = "file") -> Path:
    """Call `write(binary file)` on a temporary file and move it onto `path` atomically."""
    with atomic_writer(path, "wb", what=what) as fh:
        write(fh)
    return Path(path)


def lock_path(path: str | Path) -> Path:
    """The lock file of `path`: `path` + `.lock`, beside it."""
    path = Path(path)
    return path.with_name(path.name + ".lock")


def _holder(fd: int) -> str:
    """Who holds the lock, from its file: the holder writes it just after locking, so wait a little."""
    deadline = time.monotonic() + 2.0
    while True:
        text = os.pread(fd, 512, 0).decode("utf-8", "replace").strip()
        if text or time.monotonic() > deadline:
            return text or "a process that has not said who it is"
        time.sleep(0.01)


@contextlib.contextmanager
def exclusive_lock(path: str | Path, *, what: str = "file") -> Iterator[Path]:
    """Hold the lock of `path` (an exclusive `fcntl.flock` of `lock_path(path)`) for the block.

    Non-blocking: a second writer fails at once, told which process holds the
    lock (its pid, host and start time are written into the lock file, and
    emptied when it lets go). The lock file stays after the block: removing it
    would let a third writer lock a new file while a second still holds the old one. The lock is advisory,
    per open file, so two writers in one process exclude each other too; it
    ends when the holder exits, however it exits.

    Args:
        path: the file to be written.
        what: what the file is, for the message.

    Yields:
        The lock file.

    Raises:
        LockError: another writer holds the lock, or the file system cannot lock.
        InputError: the folder of `path` does not exist or is not writable.
    """
    lock = lock_path(path)
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise InputError(f"cannot make the lock file {lock} of {what} {path}: {err.strerror or err}") from err
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            raise LockError(
                f"{what} {path} is being written by another writer ({holder}); lock file {lock}. "
                f"Wait for it to finish, or write to another file"
            ) from None
        except OSError as err:
            raise LockError(f"cannot lock {lock} for {what} {path}: {err.strerror or err}") from err
        stamp = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {stamp}\n".encode(), 0)
        try:
            yield lock
        finally:
            os.ftruncate(fd, 0)  # an empty lock file names no holder: none is left
    finally:
        os.close(fd)  # releases the lock

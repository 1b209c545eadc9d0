"""Safe file writing: atomic replacement, output paths checked before the work, one writer per file."""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import os
import socket
import stat
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO

from ..exceptions import InputError, JtfdiError, LockError, OutputError


def _same_file(a: Path, b: Path) -> bool:
    """Whether `a` and `b` name one file: the same path after symlinks, or one inode (a hardlink)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # either is missing: no inode to share
        return False


def _inside(path: Path, folder: Path) -> bool:
    """Whether `path` lies inside the folder `folder` (after symlinks)."""
    real, top = Path(os.path.realpath(path)), Path(os.path.realpath(folder))
    return top in real.parents


def check_output_path(
    path: str | Path,
    inputs: Sequence[str | Path] = (),
    *,
    what: str = "output file",
    suffixes: Sequence[str] = (),
) -> Path:
    """Check that `path` can be written, before any long work that will write it.

    Args:
        path: the file to write.
        inputs: files (or bag folders) the command reads: the output may be none of them,
            by path, symlink or hardlink, nor lie inside one of the folders.
        what: what the file is, for the message.
        suffixes: the suffixes the file may end in (lower case, with the dot); empty: any.

    Raises:
        InputError: the path is a folder, a FIFO, device or socket (only regular files are
            replaced), an input, has a wrong suffix, its folder does not exist or is not writable.
    """
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise InputError(f"{what} {path} must end in {' or '.join(suffixes)}, got {path.name!r}")
    if path.is_dir():
        raise InputError(f"{what} {path} is a folder; give a file name")
    for given in inputs:
        source = Path(given)
        if _same_file(path, source):
            raise InputError(f"{what} {path} is the input {source}: write to another file")
        if source.is_dir() and _inside(path, source):
            raise InputError(f"{what} {path} is inside the input folder {source}: write elsewhere")
    _check_kind(path, what)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"cannot write {what} {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise InputError(f"cannot write {what} {path}: folder {parent} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(f"cannot write {what} {path}: the file is read-only")
    return path


def _check_kind(path: Path, what: str) -> None:
    """Refuse a path that holds anything but a regular file (a FIFO, device, socket)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as err:
        raise InputError(f"cannot write {what} {path}: {err.strerror or err}") from err
    if not stat.S_ISREG(st.st_mode):
        kind = next(
            (name for test, name in _KINDS if test(st.st_mode)),
            "not a regular file",
        )
        raise InputError(f"{what} {path} is {kind}, not a regular file: jtfdi replaces only regular files")


_KINDS = (
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISDIR, "a folder"),
)


def _umask() -> int:
    """The process's umask, read without changing it (Linux), else by setting and restoring it."""
    with contextlib.suppress(OSError, ValueError, StopIteration):
        with open("/proc/self/status", encoding="ascii") as fh:
            line = next(line for line in fh if line.startswith("Umask:"))
        return int(line.split()[1], 8)
    old = os.umask(0o022)
    os.umask(old)
    return old


def _target(path: Path) -> Path:
    """The file a write of `path` replaces: a symlink's target (the link stays a link)."""
    return Path(os.path.realpath(path)) if path.is_symlink() else path


@contextlib.contextmanager
def atomic_writer(path: str | Path, mode: str = "wb", *, what: str = "file") -> Iterator[IO]:
    """Open a temporary file beside `path`; on success flush, fsync and rename it onto `path`.

    A reader never sees a half-written file: if the writer is killed or raises,
    `path` keeps its old content (or stays absent) and the temporary file is removed.
    Only a regular file (or nothing) is replaced; a symlink's target is written, the
    link kept. The new file keeps the mode of the file it replaces, else gets
    0666 less the umask (as `open` would), not the temporary file's 0600.

    Raises:
        InputError: the folder does not exist or is not writable, or the path holds a
            FIFO, device or socket.
        OutputError: the write failed (disk full, a file system that refuses files).
    """
    path = _target(check_output_path(path, what=what))
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    except OSError as err:
        raise OutputError(f"cannot write {what} {path}: {err.strerror or err}") from err
    try:
        try:
            old = os.stat(path).st_mode & 0o7777
        except FileNotFoundError:
            old = 0o666 & ~_umask()
        os.fchmod(fd, old)
        text = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **text) as fh:  # type: ignore[call-overload]
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        _check_kind(path, what)  # again: a FIFO planted while writing is not replaced either
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(err, OSError) and not isinstance(err, JtfdiError):
            raise OutputError(f"cannot write {what} {path}: {err.strerror or err}") from err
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
    """The lock file of `path`: `path` + `.lock`, beside it (beside a symlink's target)."""
    path = Path(os.path.realpath(path))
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
        # No symlink followed (a planted `CSV.lock` link would truncate its target), no FIFO
        # waited on; what is opened must be a regular file.
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    except OSError as err:
        why = "it is a symlink" if err.errno == errno.ELOOP else (err.strerror or str(err))
        raise InputError(f"cannot make the lock file {lock} of {what} {path}: {why}") from err
    data_fd = -1
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError(f"the lock file {lock} of {what} {path} is not a regular file")
        locked = False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            locked = True
            # The file itself too: a hardlink of it has another lock file but the same inode.
            data_fd = _lock_data(path)
        except BlockingIOError:
            holder = "a writer through another name of it" if locked else _holder(fd)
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
        if data_fd != -1:
            os.close(data_fd)
        os.close(fd)  # releases the lock


def _lock_data(path: str | Path) -> int:
    """An exclusive flock on the file at `path` itself, if it is a regular file; its fd or -1.

    Raises:
        BlockingIOError: another writer holds it (through a hardlink or symlink of `path`).
    """
    try:
        fd = os.open(os.path.realpath(path), os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return -1  # absent (the writer creates it) or unreadable: the lock file alone guards it
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            return -1
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BaseException:
        os.close(fd)
        raise
    return fd

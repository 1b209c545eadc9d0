"""Safe file writing: atomic replacement and output paths checked before the work that fills them."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

from ..exceptions import InputError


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

"""Safe file writing: no output is an input, only regular files are replaced, modes kept, locks not fooled."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from jtfdi.exceptions import InputError, LockError, OutputError
from jtfdi.io.files import atomic_write_text, check_output_path, exclusive_lock, lock_path


def test_output_may_not_be_an_input(tmp_path: Path) -> None:
    log = tmp_path / "in.npz"
    log.write_bytes(b"x")
    with pytest.raises(InputError, match="is the input"):
        check_output_path(log, [log])
    link = tmp_path / "alias.npz"
    link.symlink_to(log)
    with pytest.raises(InputError, match="is the input"):
        check_output_path(link, [log])
    hard = tmp_path / "hard.npz"
    os.link(log, hard)
    with pytest.raises(InputError, match="is the input"):
        check_output_path(hard, [log])
    bag = tmp_path / "bag"
    bag.mkdir()
    with pytest.raises(InputError, match="inside the input folder"):
        check_output_path(bag / "x.npz", [bag])
    assert check_output_path(tmp_path / "out.npz", [log, bag]) == tmp_path / "out.npz"


def test_suffixes_are_checked(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"must end in \.html"):
        check_output_path(tmp_path / "c.json", what="HTML page", suffixes=(".html",))
    check_output_path(tmp_path / "page.HTML", what="HTML page", suffixes=(".html",))


def test_only_regular_files_are_replaced(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="a FIFO, not a regular file"):
        atomic_write_text(fifo, "hello")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    with pytest.raises(InputError, match="character device"):
        check_output_path("/dev/null")
    assert not list(tmp_path.glob(".pipe.*"))  # no temporary file left


def test_a_symlink_target_is_written_and_the_link_kept(tmp_path: Path) -> None:
    target = tmp_path / "real.txt"
    target.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink()
    assert target.read_text() == "new"


def test_modes_follow_the_umask_and_the_old_file(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        fresh = atomic_write_text(tmp_path / "fresh.txt", "a")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(fresh).st_mode) == 0o640
    kept = tmp_path / "kept.txt"
    kept.write_text("a")
    os.chmod(kept, 0o604)
    atomic_write_text(kept, "b")
    assert stat.S_IMODE(os.stat(kept).st_mode) == 0o604
    assert kept.read_text() == "b"


def test_write_errors_are_one_line(tmp_path: Path) -> None:
    with pytest.raises((OutputError, InputError), match="cannot write"):
        atomic_write_text("/proc/self/jtfdi-test.txt", "x")
    if Path("/dev/full").exists():
        # /dev/full is a device: refused before writing; a full disk is simulated below.
        with pytest.raises(InputError, match="character device"):
            atomic_write_text("/dev/full", "x")


def test_disk_full_is_an_output_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import errno

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(OutputError, match="No space left on device"):
        atomic_write_text(target, "new")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_lock_never_follows_a_planted_symlink(tmp_path: Path) -> None:
    csv = tmp_path / "runs.csv"
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    lock_path(csv).symlink_to(victim)
    with pytest.raises(InputError, match="symlink"), exclusive_lock(csv):
        pass
    assert victim.read_text() == "precious"


@pytest.mark.parametrize("alias", ["symlink", "hardlink"])
def test_an_alias_cannot_take_a_second_lock(tmp_path: Path, alias: str) -> None:
    csv = tmp_path / "runs.csv"
    csv.write_text("a,b\n")
    other = tmp_path / "other.csv"
    if alias == "symlink":
        other.symlink_to(csv)
    else:
        os.link(csv, other)
    with (
        exclusive_lock(csv),
        pytest.raises(LockError, match="being written by another writer"),
        exclusive_lock(other),
    ):
        pass
    with exclusive_lock(other):  # free again once the first lets go
        pass

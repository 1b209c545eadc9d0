"""The Franka CSV reader on two excerpts of the franka-touch recordings (tests/data/franka)."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path

import numpy as np
import pytest

import jtfdi
from jtfdi.io.log import logs_equal

DATA = Path(__file__).resolve().parent.parent / "data" / "franka"
EXCERPTS = ("c3_head.csv.gz", "f2_head.csv.gz")


def raw_table(path: Path) -> tuple[list[str], np.ndarray]:
    """The file's columns and rows, parsed line by line in Python (not by numpy's reader)."""
    with gzip.open(path, "rt") as fh:
        lines = fh.read().splitlines()
    columns = lines[0].split(",")
    return columns, np.array([[float(x) for x in line.split(",")] for line in lines[1:]])


def column(columns: list[str], rows: np.ndarray, name: str) -> np.ndarray:
    return rows[:, columns.index(name)]


def block(columns: list[str], rows: np.ndarray, base: str) -> np.ndarray:
    return np.stack([column(columns, rows, f"{base}{j}") for j in range(7)], axis=1)


def test_excerpts_are_small_and_licensed() -> None:
    assert (DATA / "LICENSE").read_text().startswith("MIT License")
    assert "2a3ecad21211e8cacb48a24155dc98f0c2800233" in (DATA / "README.md").read_text()
    assert sum(p.stat().st_size for p in DATA.iterdir()) < 200_000


@pytest.mark.parametrize("name", EXCERPTS)
def test_signals_extra_and_metadata(name: str) -> None:
    path = DATA / name
    log = jtfdi.load_log(path, format="franka")
    columns, rows = raw_table(path)
    assert log.joint_names == jtfdi.load("panda").joint_names
    assert log.tau_m is None and not log.has_tau_m and "motor torque" in log.metadata["tau_m"]
    assert np.all(np.diff(log.t) > 0)
    # Kept rows are the file's rows minus exact duplicates, in order; index tells which.
    index = column(columns, rows, "index")
    kept = np.isin(index, log.extra["index"])
    meta = log.metadata["import"]
    assert meta["rows_read"] == len(rows) and meta["rows_kept"] == len(log) == kept.sum()
    assert sorted(meta["duplicate_indices"]) == sorted(index[~kept].tolist())
    np.testing.assert_array_equal(log.t, column(columns, rows, "time")[kept])
    np.testing.assert_array_equal(log.q, block(columns, rows, "q")[kept])
    np.testing.assert_array_equal(log.qd, block(columns, rows, "dq")[kept])
    np.testing.assert_array_equal(log.tau_J, block(columns, rows, "tau_J")[kept])
    for base in ("tau_ext", "tau_J_d", "q_d", "dq_d", "e", "de", "etau_J"):
        np.testing.assert_array_equal(log.extra[base], block(columns, rows, base)[kept])
    np.testing.assert_array_equal(log.extra["label"], column(columns, rows, "label")[kept])
    assert set(np.unique(log.extra["label"])) == {0.0, 1.0}
    # Every removed row is a copy of the row before it in everything but `index`.
    removed = np.flatnonzero(~kept)
    assert removed.size == meta["duplicate_rows_removed"] > 0
    others = [c for c, n in enumerate(columns) if n != "index"]
    np.testing.assert_array_equal(rows[removed][:, others], rows[removed - 1][:, others])
    # `repeated` flags exactly the kept rows whose state equals the previous kept row's.
    state = np.hstack([log.q, log.qd, log.tau_J, log.extra["tau_ext"], log.extra["e"]])
    same = np.concatenate([[False], np.all(np.diff(state, axis=0) == 0, axis=1)])
    np.testing.assert_array_equal(log.extra["repeated"] == 1.0, same)
    assert meta["stale_rows"] == same.sum() > 0.4 * len(log)


def test_drop_keeps_only_fresh_rows() -> None:
    path = DATA / EXCERPTS[0]
    keep = jtfdi.load_log(path, format="franka")
    drop = jtfdi.load_log(path, format="franka", repeats="drop")
    fresh = keep.extra["repeated"] == 0
    np.testing.assert_array_equal(drop.t, keep.t[fresh])
    np.testing.assert_array_equal(drop.tau_J, keep.tau_J[fresh])
    assert "repeated" not in drop.extra
    assert drop.metadata["import"]["stale_rows_removed"] == int((~fresh).sum())
    assert drop.dt > 1.5 * keep.dt  # about 10 ms against 5 ms


def test_plain_csv_reads_the_same(tmp_path: Path) -> None:
    path = DATA / EXCERPTS[1]
    plain = tmp_path / "f2.csv"
    with gzip.open(path, "rb") as src, plain.open("wb") as dst:
        shutil.copyfileobj(src, dst)
    a = jtfdi.load_log(path, format="franka")
    b = jtfdi.load_log(plain, format="franka")
    assert a.metadata["file"] != b.metadata["file"]
    assert np.array_equal(a.t, b.t) and np.array_equal(a.extra["tau_ext"], b.extra["tau_ext"])


def test_round_trip_through_jtfdi_npz(tmp_path: Path) -> None:
    log = jtfdi.load_log(DATA / EXCERPTS[0], format="franka")
    back = jtfdi.load_log(log.save(tmp_path / "c3.npz"))
    assert logs_equal(log, back)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


HEADER = ",".join(["index", "time"] + [f"{b}{j}" for b in ("tau_J", "q", "dq") for j in range(7)] + ["label"])


def row(index: int, t: float, value: float, label: int = 0) -> str:
    return ",".join([str(index), repr(t)] + [repr(value)] * 21 + [str(label)])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("index,time,q0\n1,0.0,0.1\n", "missing columns"),
        (HEADER + "\n" + row(1, 0.0, 1.0) + "\n" + row(2, 0.01, 2.0)[:-2] + "\n", "numeric columns"),
        (HEADER + "\n" + row(1, 0.01, 1.0) + "\n" + row(2, 0.0, 2.0) + "\n", "time goes backwards"),
        (HEADER + "\n" + row(1, 0.0, 1.0) + "\n" + row(2, 0.0, 2.0) + "\n", "cannot be ordered"),
        (HEADER + "\n" + row(1, 0.0, 1.0) + "\n" + row(2, 0.0, 1.0, 1) + "\n", "cannot be ordered"),
        (HEADER + "\n" + row(1, 0.0, 1.0) + "\n" + row(2, 0.0, 1.0) + "\n", "fewer than 2 samples"),
        (HEADER + "\n", "expected rows"),
    ],
)
def test_bad_files(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(jtfdi.LogError, match=match):
        jtfdi.load_log(write(tmp_path, text), format="franka")


def test_bad_options(tmp_path: Path) -> None:
    with pytest.raises(jtfdi.LogError, match="`repeats` must be"):
        jtfdi.load_log(DATA / EXCERPTS[0], format="franka", repeats="merge")
    with pytest.raises(jtfdi.LogError, match="not found"):
        jtfdi.load_log(tmp_path / "none.csv", format="franka")


def test_a_small_hand_written_file(tmp_path: Path) -> None:
    """Duplicate (same time, same content) removed; stale (new time, same state) kept and flagged."""
    text = "\n".join(
        [HEADER, row(1, 0.0, 1.0), row(2, 0.005, 1.0, 1), row(3, 0.005, 1.0, 1), row(4, 0.015, 2.0, 1)]
    )
    log = jtfdi.load_log(write(tmp_path, text + "\n"), format="franka")
    np.testing.assert_array_equal(log.t, [0.0, 0.005, 0.015])
    np.testing.assert_array_equal(log.extra["index"], [1, 2, 4])
    np.testing.assert_array_equal(log.extra["repeated"], [0, 1, 0])
    np.testing.assert_array_equal(log.extra["label"], [0, 1, 1])
    assert log.metadata["import"]["duplicate_indices"] == [3.0]

"""Reader of Franka Panda CSV logs (libfranka `RobotState` columns, one per joint with a 0-based suffix).

`load_log(path, format="franka")` reads a plain or gzip CSV whose first line
names the columns: `time` [s], and per joint `tau_J0..6` (measured link-side
joint torque [N m]), `q0..6` [rad], `dq0..6` [rad/s], plus whatever else the
recorder wrote (`index`, `label`, `tau_J_d`, `tau_ext`, `q_d`, `dq_d`, `e`,
`de`, `etau_J`, ...). The log gets `q`, `qd = dq`, `tau_J` and no `tau_m`
(libfranka logs the desired joint torque `tau_J_d`, not the motor torque,
so the rotor-side observer cannot run; the link-side residual can). Every
other column is kept by name in `Log.extra`: a group `NAME0..NAME6` as a
(T, 7) array `extra["NAME"]`, any other column as a (T,) array.

Repeated rows (decided from the franka-touch recordings, see
docs/LOG_FORMAT.md "Franka logs"): the recorder writes rows at 200 Hz but
the robot state in them is refreshed only about every 10 ms, so about 55 %
of rows copy the previous row's state exactly; 8-15 rows per file even
repeat the previous timestamp, and each of those is a copy of the previous
row in every column but `index`. The rule:

1. A row equal to the previous one in every column except `index` (time
   included) is a duplicate: it is removed, and counted with its `index` in
   `metadata["import"]`. A row that repeats the previous timestamp but
   differs in any other column, or a time that goes backwards, is a
   `LogError` (there is no order to give it).
2. A row whose robot state (every column but `index`, `time` and `label`)
   equals the previous row's is stale. With `repeats="keep"` (default) it
   stays, flagged `extra["repeated"] = 1` (0 on fresh rows): the label has
   its own clock and changes on stale rows, so keeping them keeps the label
   edges where they were recorded. With `repeats="drop"` only fresh rows
   stay (label edges then move to the next fresh row, at most one stale run
   later); the count is in `metadata["import"]`.

Nothing is dropped silently: `extra["index"]` keeps each row's `index`, so
the removed ones can be found.
"""

from __future__ import annotations

import gzip
import re
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..exceptions import LogError
from .log import Log, register_format
from .plausible import check_angles, check_magnitudes, check_time_step

#: Joint names of the Panda arm, as `jtfdi.load("panda")` names them.
PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
#: The Panda's joint limits [rad] (its URDF's, example-robot-data), to check that `q` is in radians.
PANDA_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
PANDA_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: The Panda's joint velocity [rad/s] and torque [N m] limits (its URDF's).
PANDA_VELOCITY = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
PANDA_EFFORT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Columns that become the log's signals (per joint, suffix 0..6) and time.
SIGNAL_COLUMNS = {"q": "q", "dq": "qd", "tau_J": "tau_J"}
TIME_COLUMN = "time"
#: Columns that are not robot state: they do not count when a row is compared with the previous.
NOT_STATE = ("index", "time", "label")

Repeats = Literal["keep", "drop"]
_SUFFIX = re.compile(r"^(.*?)(\d+)$")


def _open(path: Path) -> Any:
    with path.open("rb") as fh:
        gz = fh.read(2) == b"\x1f\x8b"
    return gzip.open(path, "rt", encoding="utf-8") if gz else path.open(encoding="utf-8")


def _groups(columns: list[str], n: int) -> tuple[dict[str, list[int]], dict[str, int]]:
    """Per-joint groups `{base: [col of joint 0..n-1]}` and single columns `{name: col}`."""
    found: dict[str, dict[int, int]] = {}
    for col, name in enumerate(columns):
        m = _SUFFIX.match(name)
        if m and m.group(1):
            found.setdefault(m.group(1), {})[int(m.group(2))] = col
    groups = {base: [js[j] for j in range(n)] for base, js in found.items() if sorted(js) == list(range(n))}
    grouped = {c for cols in groups.values() for c in cols}
    singles = {name: col for col, name in enumerate(columns) if col not in grouped}
    return groups, singles


def _read_table(path: Path) -> tuple[list[str], np.ndarray]:
    """Return the stripped header names and the (rows, columns) numbers of a Franka CSV."""
    try:
        with _open(path) as fh:
            columns = [c.strip() for c in fh.readline().strip().split(",")]
            with warnings.catch_warnings():
                # An empty table is reported below, with the file's name.
                warnings.filterwarnings("ignore", "loadtxt: input contained no data", UserWarning)
                values = np.loadtxt(fh, delimiter=",", ndmin=2, dtype=np.float64)
    except (OSError, EOFError, UnicodeDecodeError) as err:
        raise LogError(f"{path}: cannot read: {err}") from err
    except ValueError as err:
        raise LogError(f"{path}: not a table of {len(columns)} numeric columns: {err}") from err
    return columns, values


def _repeated_rows(
    path: Path, columns: list[str], values: np.ndarray, t: np.ndarray, index_col: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """Return the (rows,) bool masks of duplicate rows and of stale rows (rules 1 and 2)."""
    dt = np.diff(t)
    # 1. Duplicates: a copy of the previous row in every column but `index`.
    others = [c for c in range(len(columns)) if c != index_col]
    same_all = np.concatenate([[False], np.all(values[1:, others] == values[:-1, others], axis=1)])
    same_time = np.concatenate([[False], dt == 0])
    clash = np.flatnonzero(same_time & ~same_all)
    if clash.size:
        k = int(clash[0])
        raise LogError(
            f"{path}: data row {k + 1} repeats the time {t[k]!r} of the row before but differs from it; "
            f"the rows cannot be ordered"
        )
    duplicate = same_all
    # 2. Stale rows: the robot state equals the previous row's.
    state = [c for c in range(len(columns)) if columns[c] not in NOT_STATE]
    stale = np.concatenate([[False], np.all(values[1:, state] == values[:-1, state], axis=1)]) & ~duplicate
    return duplicate, stale


def read_franka(path: str | Path, *, repeats: Repeats = "keep", robot: str = "panda") -> Log:
    """Read a Franka CSV (plain or gzip) into a `Log`; see the module docstring for the rules.

    Args:
        path: the CSV file (`.csv` or `.csv.gz`; gzip is recognised by content).
        repeats: `"keep"` stale rows (flagged in `extra["repeated"]`) or `"drop"` them.
        robot: robot name stored in the log.

    Returns:
        The log: `t` [s] (strictly increasing), `q` [rad], `qd` [rad/s], `tau_J` [N m],
        `tau_m = None`, the other columns in `extra`, and `metadata["import"]` with the
        counts of removed and stale rows.

    Raises:
        LogError: unreadable file, missing columns, ragged or non-numeric rows, time going
            backwards, or a repeated timestamp on a row that is not a copy of the previous one.
    """
    path = Path(path)
    if repeats not in ("keep", "drop"):
        raise LogError(f"`repeats` must be 'keep' or 'drop', got {repeats!r}")
    if not path.is_file():
        raise LogError(f"log file not found: {path}")
    n = len(PANDA_JOINTS)
    columns, values = _read_table(path)
    if len(set(columns)) != len(columns):
        raise LogError(f"{path}: repeated column names in the header")
    groups, singles = _groups(columns, n)
    missing = [f"{b}0..{b}{n - 1}" for b in SIGNAL_COLUMNS if b not in groups]
    if TIME_COLUMN not in singles:
        missing.insert(0, TIME_COLUMN)
    if missing:
        raise LogError(f"{path}: not a Franka log; missing columns {', '.join(missing)}")
    if values.shape[0] == 0 or values.shape[1] != len(columns):
        raise LogError(f"{path}: expected rows of {len(columns)} numbers, got shape {values.shape}")
    t_col = singles[TIME_COLUMN]
    index_col = singles.get("index")
    t = values[:, t_col]
    if not np.all(np.isfinite(t)):
        bad = np.flatnonzero(~np.isfinite(t))[:5].tolist()
        raise LogError(f"{path}: `time` has non-finite values at data rows {bad}")
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0)
    if back.size:
        k = int(back[0]) + 1
        raise LogError(f"{path}: time goes backwards at data row {k + 1} ({t[k]!r} after {t[k - 1]!r})")

    duplicate, stale = _repeated_rows(path, columns, values, t, index_col)
    keep = ~duplicate & ~stale if repeats == "drop" else ~duplicate
    if not np.all(np.diff(t[keep]) > 0):  # pragma: no cover - rule 1 leaves distinct times
        raise LogError(f"{path}: time is not strictly increasing after removing duplicates")
    rows = values[keep]

    def block(base: str) -> np.ndarray:
        return rows[:, groups[base]]

    extra: dict[str, np.ndarray] = {}
    for base in groups:
        if base not in SIGNAL_COLUMNS:
            extra[base] = block(base)
    for name, col in singles.items():
        if name != TIME_COLUMN:
            extra[name] = rows[:, col]
    if repeats == "keep":
        extra["repeated"] = stale[keep].astype(float)
    for name in extra:
        if not name or set(name) & set('.,[]"#\n\r'):
            raise LogError(f"{path}: column name {name!r} cannot be an extra column name")
    t_kept = t[keep]
    index = values[:, index_col] if index_col is not None else np.arange(values.shape[0], dtype=float)
    metadata = {
        "source": "franka",
        "file": path.name,
        "tau_m": "absent: a Franka log holds no motor torque (tau_J_d is the desired joint torque)",
        "import": {
            "format": "franka",
            "repeats": repeats,
            "rows_read": int(values.shape[0]),
            "rows_kept": int(keep.sum()),
            "duplicate_rows_removed": int(duplicate.sum()),
            "duplicate_indices": [float(i) for i in index[duplicate]],
            "stale_rows": int(stale.sum()),
            "stale_rows_removed": int(stale.sum()) if repeats == "drop" else 0,
            "rule": (
                "rows equal to the previous one in every column but `index` (time included) are "
                "removed; rows whose state (all but index, time, label) equals the previous row's "
                + ("are removed" if repeats == "drop" else "are kept, flagged in extra['repeated']")
            ),
        },
    }
    if t_kept.size < 2:
        raise LogError(f"{path}: fewer than 2 samples after removing repeated rows")
    check_time_step(t_kept, f"{path}: `time`")
    check_angles(block("q"), PANDA_LOWER, PANDA_UPPER, PANDA_JOINTS, f"{path}: `q`")
    check_magnitudes(block("dq"), PANDA_VELOCITY, PANDA_JOINTS, f"{path}: `dq`", "rad/s")
    check_magnitudes(block("tau_J"), PANDA_EFFORT, PANDA_JOINTS, f"{path}: `tau_J`", "N m")
    try:
        return Log(
            t=t_kept,
            q=block("q"),
            qd=block("dq"),
            tau_J=block("tau_J"),
            tau_m=None,
            robot=robot,
            joint_names=PANDA_JOINTS,
            dt=float(np.median(np.diff(t_kept))),
            metadata=metadata,
            extra=extra,
        )
    except LogError as err:
        raise LogError(f"{path}: {err}") from err


register_format("franka", read_franka, "Franka Panda CSV (libfranka RobotState columns, plain or gzip)")

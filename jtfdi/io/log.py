"""Time-series logs of a run (simulated or recorded): arrays, truth, NPZ and CSV files.

The schema (column names, units, file layouts) is in `docs/LOG_FORMAT.md`.
Both formats round-trip bit for bit: NPZ stores the float64 arrays, CSV
writes each float with `repr` (the shortest string that reads back to the
same double).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import LogError

FORMAT_NAME = "jtfdi-log"
FORMAT_VERSION = 1

#: Signals every log has, (T, n) each, in file order after `t`.
MEASURED = ("q", "tau_m", "tau_J")
#: Truth a simulation knows and a robot does not, (T, n) each, optional.
TRUTH = ("q_true", "v_true", "tau_J_true", "f", "f_sensor", "tau_m_noise")
SIGNALS = MEASURED + TRUTH

UNITS = {
    "t": "s",
    "q": "rad",
    "tau_m": "N m",
    "tau_J": "N m",
    "q_true": "rad",
    "v_true": "rad/s",
    "tau_J_true": "N m",
    "f": "N m",
    "f_sensor": "N m",
    "tau_m_noise": "N m",
}

_FORBIDDEN = set(',[]"\n\r#')


@dataclass(frozen=True, eq=False)
class Log:
    """One run, sampled at `t_k`: what the robot measured and, for simulations, the truth.

    Every (T, n) array is row k = sample k, column i = joint `joint_names[i]`.
    Torques are joint side (`tau_m` is `N` times the motor torque).
    Arrays are stored as read-only float64 copies.

    Attributes:
        t: (T,) sample times [s], strictly increasing.
        q: (T, n) measured joint angles (encoder) [rad].
        tau_m: (T, n) commanded motor torque, held over `[t_k, t_k+1)` [N m].
        tau_J: (T, n) measured joint torque (with sensor faults and noise) [N m].
        robot: robot name.
        joint_names: (n,) joint names, base first.
        dt: nominal sample period [s].
        q_true: (T, n) true joint angles [rad], or None.
        v_true: (T, n) true joint velocities [rad/s], or None.
        tau_J_true: (T, n) joint torque without sensor faults and noise [N m], or None.
        f: (T, n) actuator fault, added to `tau_m` over the sample [N m], or None.
        f_sensor: (T, n) sensor fault, added to the measured `tau_J` [N m], or None.
        tau_m_noise: (T, n) motor-torque noise, added to `tau_m` over the sample [N m], or None.
        fault_labels: one label per fault of the run.
        metadata: JSON-serialisable settings of the run.
    """

    t: np.ndarray
    q: np.ndarray
    tau_m: np.ndarray
    tau_J: np.ndarray
    robot: str
    joint_names: tuple[str, ...]
    dt: float
    q_true: np.ndarray | None = None
    v_true: np.ndarray | None = None
    tau_J_true: np.ndarray | None = None
    f: np.ndarray | None = None
    f_sensor: np.ndarray | None = None
    tau_m_noise: np.ndarray | None = None
    fault_labels: tuple[str, ...] = ()
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        setattr_ = object.__setattr__
        if not isinstance(self.robot, str):
            raise LogError(f"`robot` must be a string, got {self.robot!r}")
        names = tuple(self.joint_names) if not isinstance(self.joint_names, str) else ()
        if not names or not all(isinstance(j, str) and j for j in names):
            raise LogError(f"`joint_names` must be a non-empty sequence of names, got {self.joint_names!r}")
        if len(set(names)) != len(names):
            raise LogError(f"`joint_names` has duplicates: {names}")
        setattr_(self, "joint_names", names)
        n = len(names)
        try:
            dt = float(self.dt)
        except (TypeError, ValueError) as err:
            raise LogError(f"`dt` must be a number, got {self.dt!r}") from err
        if not (math.isfinite(dt) and dt > 0):
            raise LogError(f"`dt` must be finite and > 0, got {self.dt!r}")
        setattr_(self, "dt", dt)
        t = _frozen_array(self.t, "t")
        if t.ndim != 1 or t.size == 0:
            raise LogError(f"`t` must have shape (T,) with T >= 1, got {t.shape}")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise LogError(f"`t` must be strictly increasing; t[{k}] = {t[k]} >= t[{k + 1}] = {t[k + 1]}")
        setattr_(self, "t", t)
        for name in SIGNALS:
            value = getattr(self, name)
            if value is None:
                if name in MEASURED:
                    raise LogError(f"`{name}` is required")
                continue
            arr = _frozen_array(value, name)
            if arr.shape != (t.size, n):
                raise LogError(f"`{name}` must have shape ({t.size}, {n}) (T, n), got {arr.shape}")
            setattr_(self, name, arr)
        labels = (self.fault_labels,) if isinstance(self.fault_labels, str) else tuple(self.fault_labels)
        if not all(isinstance(s, str) for s in labels):
            raise LogError(f"`fault_labels` must be strings, got {self.fault_labels!r}")
        setattr_(self, "fault_labels", labels)
        try:
            meta = json.loads(json.dumps(dict(self.metadata), allow_nan=False))
        except (TypeError, ValueError) as err:
            raise LogError(f"`metadata` must be JSON-serialisable (finite numbers): {err}") from err
        setattr_(self, "metadata", meta)

    # ------------------------------------------------------------------ views
    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def has_truth(self) -> bool:
        """Whether the log carries the simulation truth (`q_true`, `v_true`, `f`, ...)."""
        return self.q_true is not None

    def __repr__(self) -> str:
        truth = [s for s in TRUTH if getattr(self, s) is not None]
        return (
            f"Log({self.robot!r}, T={len(self)}, n={self.n}, dt={self.dt!r}, "
            f"truth={truth}, faults={list(self.fault_labels)})"
        )

    def signals(self) -> dict[str, np.ndarray]:
        """`{name: (T, n) array}` of the signals present, in file order."""
        return {s: getattr(self, s) for s in SIGNALS if getattr(self, s) is not None}

    def header(self) -> dict[str, Any]:
        """The non-array fields as a JSON-serialisable dict (the files' header)."""
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "dt": self.dt,
            "fault_labels": list(self.fault_labels),
            "metadata": dict(self.metadata),
        }

    # --------------------------------------------------------------- writing
    def save(self, path: str | Path) -> Path:
        """Write the log to `path`: NPZ if it ends in `.npz`, CSV if `.csv` (see docs/LOG_FORMAT.md).

        Returns:
            The path written.

        Raises:
            LogError: other suffix, or a joint name that cannot be a CSV column.
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            arrays = {"t": self.t, **self.signals()}
            with path.open("wb") as fh:
                np.savez(fh, header=np.array(json.dumps(self.header())), **arrays)  # type: ignore[arg-type]
        elif suffix == ".csv":
            bad = [j for j in self.joint_names if set(j) & _FORBIDDEN]
            if bad:
                raise LogError(f"joint names {bad} contain one of {sorted(_FORBIDDEN)}; save as .npz instead")
            path.write_text(self._csv_text(), encoding="utf-8")
        else:
            raise LogError(f"log file must end in .npz or .csv, got {path.name!r}")
        return path

    def _csv_text(self) -> str:
        signals = self.signals()
        columns = ["t"] + [f"{s}[{j}]" for s in signals for j in self.joint_names]
        table = np.column_stack([self.t, *signals.values()])
        buf = io.StringIO()
        buf.write(f"# {FORMAT_NAME} {FORMAT_VERSION}\n")
        buf.write(f"# {json.dumps(self.header())}\n")
        buf.write(",".join(columns) + "\n")
        for row in table.tolist():
            buf.write(",".join(map(repr, row)) + "\n")
        return buf.getvalue()


def _frozen_array(value: object, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise LogError(f"`{name}` must be numeric: {err}") from err
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise LogError(f"`{name}` has a non-finite value at index {tuple(int(i) for i in bad)}")
    arr.setflags(write=False)
    return arr


def _check_header(header: Mapping[str, Any], source: str) -> None:
    if header.get("format") != FORMAT_NAME:
        raise LogError(f"{source}: not a {FORMAT_NAME} file (header format {header.get('format')!r})")
    version = header.get("version")
    if version != FORMAT_VERSION:
        raise LogError(
            f"{source}: {FORMAT_NAME} version {version!r} not supported (this is {FORMAT_VERSION})"
        )
    missing = [k for k in ("robot", "joint_names", "dt") if k not in header]
    if missing:
        raise LogError(f"{source}: header misses {', '.join(missing)}")


def _from_header(header: Mapping[str, Any], arrays: Mapping[str, np.ndarray], source: str) -> Log:
    _check_header(header, source)
    try:
        return Log(
            robot=header["robot"],
            joint_names=tuple(header["joint_names"]),
            dt=header["dt"],
            fault_labels=tuple(header.get("fault_labels", ())),
            metadata=header.get("metadata", {}),
            **arrays,
        )
    except LogError as err:
        raise LogError(f"{source}: {err}") from err


def _load_npz(path: Path) -> Log:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as err:
        raise LogError(f"{path}: not a readable .npz file: {err}") from err
    if "header" not in arrays:
        raise LogError(f"{path}: no `header` entry; not a {FORMAT_NAME} file")
    try:
        header = json.loads(str(arrays.pop("header")))
    except ValueError as err:
        raise LogError(f"{path}: malformed header: {err}") from err
    if not isinstance(header, dict):
        raise LogError(f"{path}: malformed header (not a JSON object)")
    unknown = sorted(set(arrays) - {"t", *SIGNALS})
    if unknown:
        raise LogError(f"{path}: unknown arrays {unknown}; known are t, {', '.join(SIGNALS)}")
    missing = [k for k in ("t", *MEASURED) if k not in arrays]
    if missing:
        raise LogError(f"{path}: missing arrays {', '.join(missing)}")
    return _from_header(header, arrays, str(path))


def _parse_column(name: str) -> tuple[str, str]:
    if name == "t":
        return "t", ""
    if not name.endswith("]") or "[" not in name:
        raise ValueError(name)
    signal, joint = name[:-1].split("[", 1)
    return signal, joint


def _load_csv(path: Path) -> Log:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise LogError(f"{path}: cannot read: {err}") from err
    lines = text.splitlines()
    comments = []
    while lines and lines[0].startswith("#"):
        comments.append(lines.pop(0)[1:].strip())
    header: dict[str, Any] | None = None
    for c in comments:
        if c.startswith("{"):
            try:
                header = json.loads(c)
            except ValueError as err:
                raise LogError(f"{path}: malformed JSON header line: {err}") from err
    if not lines:
        raise LogError(f"{path}: no column header row")
    rows = list(csv.reader(lines))
    columns = [c.strip() for c in rows[0]]
    if columns[:1] != ["t"]:
        raise LogError(f"{path}: first column must be `t`, got {columns[:1]}")
    groups: dict[str, list[str]] = {}
    where: dict[str, list[int]] = {}
    for col, c in enumerate(columns[1:], start=1):
        try:
            signal, joint = _parse_column(c)
        except ValueError:
            raise LogError(f"{path}: column {c!r} is not `signal[joint]`") from None
        if signal not in SIGNALS:
            raise LogError(
                f"{path}: unknown signal {signal!r} in column {c!r}; known are {', '.join(SIGNALS)}"
            )
        groups.setdefault(signal, []).append(joint)
        where.setdefault(signal, []).append(col)
    missing = [s for s in MEASURED if s not in groups]
    if missing:
        raise LogError(f"{path}: missing columns for {', '.join(missing)}")
    joints = groups["q"]
    for signal, js in groups.items():
        if js != joints:
            raise LogError(f"{path}: columns of {signal} name joints {js}, those of q name {joints}")
    body = rows[1:]
    width = len(columns)
    values = np.empty((len(body), width))
    for k, row in enumerate(body):
        if len(row) != width:
            raise LogError(f"{path}: line {k + len(comments) + 2} has {len(row)} fields, expected {width}")
        try:
            values[k] = [float(x) for x in row]
        except ValueError as err:
            raise LogError(f"{path}: line {k + len(comments) + 2}: {err}") from err
    arrays: dict[str, np.ndarray] = {"t": values[:, 0]}
    for signal, cols in where.items():
        arrays[signal] = values[:, cols]
    if header is None:
        # A recorded log: only the columns. dt is the median sample spacing.
        if values.shape[0] < 2:
            raise LogError(f"{path}: a CSV without header line needs at least 2 samples to infer dt")
        header = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "robot": "",
            "joint_names": joints,
            "dt": float(np.median(np.diff(values[:, 0]))),
        }
    else:
        _check_header(header, str(path))
        if list(header["joint_names"]) != joints:
            raise LogError(
                f"{path}: header joint_names {header['joint_names']} differ from the columns {joints}"
            )
    return _from_header(header, arrays, str(path))


def load_log(path: str | Path) -> Log:
    """Read a log written by `Log.save` (or a recorded CSV in the same schema).

    Args:
        path: a `.npz` or `.csv` file.

    Returns:
        The log.

    Raises:
        LogError: missing file, other suffix, malformed content.
    """
    path = Path(path)
    if not path.is_file():
        raise LogError(f"log file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _load_npz(path)
    if suffix == ".csv":
        return _load_csv(path)
    raise LogError(f"log file must end in .npz or .csv, got {path.name!r}")


def logs_equal(a: Log, b: Log) -> bool:
    """Whether two logs are identical, arrays bit for bit (NaN-free by construction)."""
    if a.header() != b.header():
        return False
    sa, sb = a.signals(), b.signals()
    if sa.keys() != sb.keys() or a.t.tobytes() != b.t.tobytes():
        return False
    return all(sa[k].tobytes() == sb[k].tobytes() for k in sa)


def check_log(robot: Any, log: Any) -> None:
    """Check that a log belongs to a robot and is well formed.

    Raises:
        LogError: joint count or names differ, shapes disagree, time not increasing, non-finite data.
    """
    names = tuple(getattr(log, "joint_names", ()))
    if len(names) != robot.n:
        raise LogError(
            f"log has {len(names)} joints ({', '.join(names)}), robot '{robot.name}' has {robot.n} "
            f"({', '.join(robot.joint_names)})"
        )
    if names != robot.joint_names:
        raise LogError(
            f"log joints {', '.join(names)} differ from robot '{robot.name}' joints "
            f"{', '.join(robot.joint_names)}"
        )
    t = np.asarray(log.t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise LogError(f"log `t` must be (T,) with T >= 2, got shape {t.shape}")
    for name in ("q", "tau_m", "tau_J"):
        arr = np.asarray(getattr(log, name), dtype=float)
        if arr.shape != (t.size, robot.n):
            raise LogError(f"log `{name}` must have shape ({t.size}, {robot.n}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise LogError(
                f"log `{name}` has non-finite values at samples "
                f"{np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[:5].tolist()}"
            )
    if not np.all(np.isfinite(t)):
        raise LogError("log `t` has non-finite values")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise LogError(
            f"log `t` must increase strictly: t[{bad[0] + 1}] = {t[bad[0] + 1]!r} after "
            f"t[{bad[0]}] = {t[bad[0]]!r}"
        )

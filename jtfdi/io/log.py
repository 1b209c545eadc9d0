"""Time-series logs of a run (simulated or recorded): arrays, truth, NPZ and CSV files.

The schema (column names, units, file layouts) is in `docs/LOG_FORMAT.md`.
Both formats round-trip bit for bit: NPZ stores the float64 arrays, CSV
writes each float with `repr` (the shortest string that reads back to the
same double).
"""

from __future__ import annotations

import csv
import inspect
import io
import json
import math
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import LogError
from .files import atomic_write, atomic_writer
from .plausible import warn_time_step

FORMAT_NAME = "jtfdi-log"
FORMAT_VERSION = 2
#: Versions this reader accepts (version 1 had no `qd`, no `extra` and required `tau_m`).
READABLE_VERSIONS = (1, 2)

#: Signals every log has, (T, n) each.
REQUIRED = ("q", "tau_J")
#: Measured signals a log may lack, (T, n) each: many robots expose no motor torque, some
#: no velocity.
OPTIONAL = ("tau_m", "qd")
MEASURED = ("q", "tau_m", "tau_J", "qd")
#: Truth a simulation knows and a robot does not, (T, n) each, optional.
TRUTH = ("q_true", "v_true", "tau_J_true", "f", "f_sensor", "tau_m_noise", "tau_ext_true")
SIGNALS = MEASURED + TRUTH
#: Prefix of the columns (CSV) and arrays (NPZ) that hold `Log.extra`.
EXTRA = "extra."

UNITS = {
    "t": "s",
    "q": "rad",
    "tau_m": "N m",
    "tau_J": "N m",
    "qd": "rad/s",
    "q_true": "rad",
    "v_true": "rad/s",
    "tau_J_true": "N m",
    "f": "N m",
    "f_sensor": "N m",
    "tau_m_noise": "N m",
    "tau_ext_true": "N m",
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
        tau_m: (T, n) commanded motor torque, held over `[t_k, t_k+1)` [N m], or None
            when the robot does not expose it (the rotor-side observer then cannot run).
        tau_J: (T, n) measured joint torque (with sensor faults and noise) [N m].
        robot: robot name.
        joint_names: (n,) joint names, base first.
        dt: nominal sample period [s].
        qd: (T, n) measured joint velocity [rad/s], or None.
        q_true: (T, n) true joint angles [rad], or None.
        v_true: (T, n) true joint velocities [rad/s], or None.
        tau_J_true: (T, n) joint torque without sensor faults and noise [N m], or None.
        f: (T, n) actuator fault, added to `tau_m` over the sample [N m], or None.
        f_sensor: (T, n) sensor fault, added to the measured `tau_J` [N m], or None.
        tau_m_noise: (T, n) motor-torque noise, added to `tau_m` over the sample [N m], or None.
        tau_ext_true: (T, n) joint torque of the external forces on the links, `J_c^T F` [N m],
            or None.
        fault_labels: one label per fault of the run.
        metadata: JSON-serialisable settings of the run. Keys jtfdi reads: `noise_bound`
            (declared bound c_n of unmodelled rotor-side torques [N m]), `q_resolution`
            (encoder resolution [rad], scalar or (n,)), `torque_timing` ("after" or "before").
        extra: `{name: (T,) or (T, n) array}` of further columns kept by name (labels,
            a controller's own estimates, ...): jtfdi carries them and does not read them.
    """

    t: np.ndarray
    q: np.ndarray
    tau_m: np.ndarray | None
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
    tau_ext_true: np.ndarray | None = None
    fault_labels: tuple[str, ...] = ()
    metadata: Mapping[str, Any] = field(default_factory=dict)
    qd: np.ndarray | None = None
    extra: Mapping[str, np.ndarray] = field(default_factory=dict)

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
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float, np.integer, np.floating)):
            raise LogError(f"`dt` must be a number, got {self.dt!r}")
        dt = float(self.dt)
        if not (math.isfinite(dt) and dt > 0):
            raise LogError(f"`dt` must be finite and > 0, got {self.dt!r}")
        setattr_(self, "dt", dt)
        t = _frozen_array(self.t, "t")
        if t.ndim != 1 or t.size == 0:
            raise LogError(f"`t` must have shape (T,) with T >= 1, got {t.shape}")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            k = int(np.flatnonzero(~(np.diff(t) > 0))[0])
            raise LogError(f"`t` must be strictly increasing; t[{k}] = {t[k]} >= t[{k + 1}] = {t[k + 1]}")
        setattr_(self, "t", t)
        for name in SIGNALS:
            value = getattr(self, name)
            if value is None:
                if name in REQUIRED:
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
        if not isinstance(self.metadata, Mapping):
            raise LogError(f"`metadata` must be a mapping, got {type(self.metadata).__name__}")
        try:
            meta = json.loads(json.dumps(dict(self.metadata), allow_nan=False))
        except (TypeError, ValueError) as err:
            raise LogError(f"`metadata` must be JSON-serialisable (finite numbers): {err}") from err
        except RecursionError:
            raise LogError(f"`metadata`: nested deeper than {MAX_DEPTH} levels") from None
        check_depth(meta, "`metadata`")
        setattr_(self, "metadata", meta)
        if not isinstance(self.extra, Mapping):
            raise LogError(f"`extra` must be a mapping of name to array, got {type(self.extra).__name__}")
        extra = {}
        for key, value in self.extra.items():
            if not isinstance(key, str) or not key or set(key) & (_FORBIDDEN | {"."}):
                raise LogError(
                    f"`extra` names must be non-empty strings without {sorted(_FORBIDDEN)}, got {key!r}"
                )
            arr = _frozen_array(value, f"extra[{key!r}]", finite=False)
            if arr.shape not in ((t.size,), (t.size, n)):
                raise LogError(
                    f"`extra[{key!r}]` must have shape ({t.size},) or ({t.size}, {n}), got {arr.shape}"
                )
            extra[key] = arr
        setattr_(self, "extra", extra)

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

    @property
    def has_tau_m(self) -> bool:
        """Whether the log has the motor torque `tau_m` (the rotor-side observer needs it)."""
        return self.tau_m is not None

    def __repr__(self) -> str:
        present = [s for s in OPTIONAL + TRUTH if getattr(self, s) is not None]
        return (
            f"Log({self.robot!r}, T={len(self)}, n={self.n}, dt={self.dt!r}, "
            f"signals={['q', 'tau_J', *present]}, extra={list(self.extra)}, faults={list(self.fault_labels)})"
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
        """Write the log to `path` atomically: NPZ if it ends in `.npz`, CSV if `.csv`.

        The file is written beside `path` and renamed onto it once complete, so
        an interrupted save leaves the previous file (or none), never a fragment.
        The layouts are in docs/LOG_FORMAT.md.

        Returns:
            The path written.

        Raises:
            LogError: other suffix, or a joint name that cannot be a CSV column.
            InputError: the folder does not exist or is not writable.
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            arrays = {"t": self.t, **self.signals(), **{EXTRA + k: v for k, v in self.extra.items()}}
            header = np.array(json.dumps(self.header()))
            atomic_write(path, lambda fh: np.savez(fh, header=header, **arrays), what="log file")  # type: ignore[arg-type]
        elif suffix == ".csv":
            bad = [j for j in self.joint_names if set(j) & _FORBIDDEN]
            if bad:
                raise LogError(f"joint names {bad} contain one of {sorted(_FORBIDDEN)}; save as .npz instead")
            with atomic_writer(path, "w", what="log file") as fh:
                self._write_csv(fh)
        else:
            raise LogError(f"log file must end in .npz or .csv, got {path.name!r}")
        return path

    def _columns(self) -> tuple[list[str], list[np.ndarray]]:
        columns, blocks = ["t"], [self.t[:, None]]
        for s, arr in self.signals().items():
            columns += [f"{s}[{j}]" for j in self.joint_names]
            blocks.append(arr)
        for key, arr in self.extra.items():
            if arr.ndim == 1:
                columns.append(EXTRA + key)
                blocks.append(arr[:, None])
            else:
                columns += [f"{EXTRA}{key}[{j}]" for j in self.joint_names]
                blocks.append(arr)
        return columns, blocks

    def _write_csv(self, fh: Any) -> None:
        columns, blocks = self._columns()
        fh.write(f"# {FORMAT_NAME} {FORMAT_VERSION}\n")
        fh.write(f"# {json.dumps(self.header())}\n")
        fh.write(",".join(columns) + "\n")
        # Row by row in chunks: repr of each float (exact round trip), bounded memory.
        table = np.column_stack(blocks) if len(blocks) > 1 else blocks[0]
        for start in range(0, table.shape[0], 4096):
            fh.write("".join(",".join(map(repr, row)) + "\n" for row in table[start : start + 4096].tolist()))


def _frozen_array(value: object, name: str, *, finite: bool = True) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise LogError(f"`{name}` must be numeric: {err}") from err
    if finite and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise LogError(f"`{name}` has a non-finite value at index {tuple(int(i) for i in bad)}")
    arr.setflags(write=False)
    return arr


def _check_header(header: Mapping[str, Any], source: str) -> None:
    if header.get("format") != FORMAT_NAME:
        raise LogError(f"{source}: not a {FORMAT_NAME} file (header format {header.get('format')!r})")
    version = header.get("version")
    if version not in READABLE_VERSIONS:
        raise LogError(
            f"{source}: {FORMAT_NAME} version {version!r} not supported (this reads "
            f"{', '.join(map(str, READABLE_VERSIONS))})"
        )
    missing = [k for k in ("robot", "joint_names", "dt") if k not in header]
    if missing:
        raise LogError(f"{source}: header misses {', '.join(missing)}")
    types = {
        "robot": (str,),
        "joint_names": (list, tuple),
        "dt": (int, float),
        "fault_labels": (list, tuple),
        "metadata": (dict,),
    }
    for key, allowed in types.items():
        if key in header and (not isinstance(header[key], allowed) or isinstance(header[key], bool)):
            raise LogError(
                f"{source}: header field `{key}` has the wrong type ({type(header[key]).__name__})"
            )


def _from_header(
    header: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray],
    source: str,
    extra: Mapping[str, np.ndarray] | None = None,
) -> Log:
    _check_header(header, source)
    if header["version"] == 1 and "tau_m" not in arrays:
        raise LogError(f"{source}: missing arrays tau_m (required in version 1)")
    try:
        return Log(
            robot=header["robot"],
            joint_names=tuple(header["joint_names"]),
            dt=header["dt"],
            fault_labels=tuple(header.get("fault_labels", ())),
            metadata=header.get("metadata", {}),
            extra=dict(extra or {}),
            **{k: v for k, v in arrays.items() if k != "tau_m"},
            tau_m=arrays.get("tau_m"),
        )
    except LogError as err:
        raise LogError(f"{source}: {err}") from err


#: Deepest nesting of lists and objects a header or mapping may have (jtfdi's own use 3).
MAX_DEPTH = 64


def check_depth(value: Any, what: str, limit: int = MAX_DEPTH) -> None:
    """Refuse `value` (parsed JSON or TOML) nested deeper than `limit`, without recursion.

    Raises:
        LogError: too deep (what would be a RecursionError later, in a copy or a dump).
    """
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, Mapping) else item if isinstance(item, list) else ()
        for child in children:
            if isinstance(child, (Mapping, list)):
                if depth + 1 > limit:
                    raise LogError(f"{what}: nested deeper than {limit} levels")
                stack.append((child, depth + 1))


def parse_json(text: str, what: str) -> Any:
    """`json.loads(text)` with every failure a one-line `LogError` naming `what`.

    Raises:
        LogError: not JSON, or nested deeper than `MAX_DEPTH` (a RecursionError in `json`).
    """
    try:
        value = json.loads(text)
    except ValueError as err:
        raise LogError(f"{what}: {err}") from err
    except RecursionError:
        raise LogError(f"{what}: nested deeper than {MAX_DEPTH} levels") from None
    check_depth(value, what)
    return value


def _check_npz_members(path: Path) -> None:
    """Refuse an .npz whose member headers claim more data than the member holds.

    numpy allocates what an .npy header claims before it reads: a header of 1e14
    elements is a MemoryError (or an allocation of all memory). Each member's
    claimed size is checked against its size in the zip first.

    Raises:
        LogError: a member claims more bytes than it has, or has a malformed header.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    read = (
                        np.lib.format.read_array_header_1_0
                        if version == (1, 0)
                        else np.lib.format.read_array_header_2_0
                    )
                    shape, _, dtype = read(fh, max_header_size=10_000)
                claimed = math.prod(shape) * dtype.itemsize
                if claimed > info.file_size:
                    raise LogError(
                        f"{path}: entry {info.filename[:-4]!r} claims shape {shape} ({claimed:.3g} bytes) "
                        f"but holds {info.file_size} bytes; a damaged or forged file"
                    )
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        if isinstance(err, LogError):
            raise
        raise LogError(f"{path}: not a readable .npz file: {err}") from err


def _load_npz(path: Path) -> Log:
    _check_npz_members(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, MemoryError) as err:
        raise LogError(f"{path}: not a readable .npz file: {err or type(err).__name__}") from err
    # numpy hands a zip member that is not an .npy file over as bytes (found by tests/test_fuzz.py).
    raw_members = sorted(k for k, v in arrays.items() if not isinstance(v, np.ndarray))
    if raw_members:
        raise LogError(f"{path}: entries {raw_members} are not .npy arrays; not a {FORMAT_NAME} file")
    if "header" not in arrays:
        raise LogError(f"{path}: no `header` entry; not a {FORMAT_NAME} file")
    raw = arrays.pop("header")
    if raw.shape != () or raw.dtype.kind != "U":
        raise LogError(f"{path}: malformed header (expected a JSON string)")
    header = parse_json(str(raw), f"{path}: malformed header")
    if not isinstance(header, dict):
        raise LogError(f"{path}: malformed header (not a JSON object)")
    extra = {k[len(EXTRA) :]: arrays.pop(k) for k in list(arrays) if k.startswith(EXTRA)}
    unknown = sorted(set(arrays) - {"t", *SIGNALS})
    if unknown:
        raise LogError(f"{path}: unknown arrays {unknown}; known are t, {', '.join(SIGNALS)}")
    missing = [k for k in ("t", *REQUIRED) if k not in arrays]
    if missing:
        raise LogError(f"{path}: missing arrays {', '.join(missing)}")
    for k, v in arrays.items():
        if v.dtype.kind not in "fiu":
            raise LogError(f"{path}: array `{k}` is not numeric (dtype {v.dtype})")
    return _from_header(header, arrays, str(path), extra)


def _parse_column(name: str) -> tuple[str, str]:
    if name == "t":
        return "t", ""
    if name.startswith(EXTRA) and "[" not in name:
        return name, ""
    if not name.endswith("]") or "[" not in name:
        raise ValueError(name)
    signal, joint = name[:-1].split("[", 1)
    return signal, joint


def numeric_rows(path: Any, body: str, width: int) -> np.ndarray:
    """(rows, width) floats of a robot CSV's comma-separated body (the readers' one parser).

    Raises:
        LogError: no rows, a malformed number, or rows of another width than the header's.
    """
    try:
        values = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=np.float64)
    except ValueError as err:
        raise LogError(f"{path}: malformed numeric rows: {err}") from err
    if values.size == 0:
        raise LogError(f"{path}: no data rows")
    if values.shape[1] != width:
        raise LogError(f"{path}: rows have {values.shape[1]} fields, the header names {width}")
    return values


def _read_table(path: Path, skip: int, width: int, first_line: int) -> np.ndarray:
    """The numeric rows of a CSV after its `skip` header lines, (T, width) float64.

    numpy's C reader keeps memory at the size of the table; when it refuses the
    file, a line-by-line pass finds the line and says what is wrong with it.
    """
    try:
        values = np.loadtxt(path, delimiter=",", skiprows=skip, ndmin=2, dtype=np.float64, encoding="utf-8")
    except ValueError:
        values = None
    if values is not None and (values.size == 0 or values.shape[1] == width):
        return values.reshape(-1, width)
    try:
        with path.open(encoding="utf-8") as fh:
            for k, line in enumerate(fh):
                if k < skip or not line.strip():
                    continue
                fields = line.rstrip("\r\n").split(",")
                if len(fields) != width:
                    raise LogError(f"{path}: line {k + 1} has {len(fields)} fields, expected {width}")
                try:
                    [float(x) for x in fields]
                except ValueError as err:
                    raise LogError(f"{path}: line {k + 1}: {err}") from err
    except UnicodeDecodeError as err:  # found by tests/test_fuzz.py: bytes that are not UTF-8
        raise LogError(f"{path}: not UTF-8 text: {err}") from err
    raise LogError(f"{path}: cannot read the numeric rows")  # pragma: no cover


def _load_csv(path: Path) -> Log:
    try:
        with path.open(encoding="utf-8") as fh:
            comments: list[str] = []
            line = fh.readline()
            while line.startswith("#"):
                comments.append(line[1:].strip())
                line = fh.readline()
            column_line = line
    except (OSError, UnicodeDecodeError) as err:
        raise LogError(f"{path}: cannot read: {err}") from err
    header: dict[str, Any] | None = None
    for c in comments:
        if c.startswith("{"):
            header = parse_json(c, f"{path}: malformed JSON header line")
            if not isinstance(header, dict):
                raise LogError(f"{path}: malformed JSON header line (not an object)")
    if not column_line.strip():
        raise LogError(f"{path}: no column header row")
    columns = [c.strip() for c in next(csv.reader([column_line]))]
    if columns[:1] != ["t"]:
        raise LogError(f"{path}: first column must be `t`, got {columns[:1]}")
    groups: dict[str, list[str]] = {}
    where: dict[str, list[int]] = {}
    for col, c in enumerate(columns[1:], start=1):
        try:
            signal, joint = _parse_column(c)
        except ValueError:
            raise LogError(f"{path}: column {c!r} is not `signal[joint]`") from None
        if signal not in SIGNALS and not signal.startswith(EXTRA):
            raise LogError(
                f"{path}: unknown signal {signal!r} in column {c!r}; known are {', '.join(SIGNALS)} "
                f"(and {EXTRA}NAME for extra columns)"
            )
        groups.setdefault(signal, []).append(joint)
        where.setdefault(signal, []).append(col)
    missing = [s for s in REQUIRED if s not in groups]
    if missing:
        raise LogError(f"{path}: missing columns for {', '.join(missing)}")
    joints = groups["q"]
    for signal, js in groups.items():
        if js != joints and not (signal.startswith(EXTRA) and js == [""]):
            raise LogError(f"{path}: columns of {signal} name joints {js}, those of q name {joints}")
    values = _read_table(path, len(comments) + 1, len(columns), len(comments) + 2)
    arrays: dict[str, np.ndarray] = {"t": values[:, 0]}
    extra: dict[str, np.ndarray] = {}
    for signal, cols in where.items():
        if signal.startswith(EXTRA):
            extra[signal[len(EXTRA) :]] = values[:, cols[0]] if groups[signal] == [""] else values[:, cols]
        else:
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
    return _from_header(header, arrays, str(path), extra)


#: Readers of the log formats jtfdi knows, by name: `(path, **options) -> Log`.
_READERS: dict[str, Callable[..., Log]] = {}
_FORMAT_NOTES: dict[str, str] = {}


def register_format(name: str, reader: Callable[..., Log], note: str) -> None:
    """Make `load_log(path, format=name)` call `reader(path, **options)` (for `jtfdi.io` importers)."""
    _READERS[name] = reader
    _FORMAT_NOTES[name] = note


def log_formats() -> dict[str, str]:
    """`{format name: what it reads}` of `load_log`."""
    return {"jtfdi": "jtfdi's own NPZ or CSV (docs/LOG_FORMAT.md)", **_FORMAT_NOTES}


def _load_jtfdi(path: Path) -> Log:
    """Read jtfdi's own NPZ or CSV log; a median step no robot runs at warns (`io/plausible.py`)."""
    suffix = path.suffix.lower()
    if suffix == ".npz":
        log = _load_npz(path)
    elif suffix == ".csv":
        log = _load_csv(path)
    else:
        raise LogError(f"log file must end in .npz or .csv, got {path.name!r}")
    warn_time_step(log.t, f"{path}: `t`", stacklevel=4)  # the caller of load_log
    return log


def load_log(path: str | Path, format: str | None = None, **options: Any) -> Log:
    """Read a log: jtfdi's own NPZ or CSV, or a robot's log in a known format.

    Args:
        path: the file (or bag folder).
        format: `"jtfdi"` (default: `Log.save`'s NPZ or CSV, or a recorded CSV in the
            same schema) or a name of `log_formats()`, e.g. `"franka"`, `"kinova"`.
        **options: options of the format's reader.

    Returns:
        The log.

    Raises:
        LogError: missing file, unknown format, other suffix, malformed content.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"log file not found: {path}")
    if not path.is_file() and not path.is_dir():
        # A FIFO or device would block the reader or read forever.
        raise LogError(f"{path} is not a regular file or a folder (a FIFO, device or socket); not a log")
    if format is None or format == "jtfdi":
        if options:
            raise LogError(f"jtfdi's own logs take no reader options, got {', '.join(options)}")
        if not path.is_file():
            raise LogError(f"log file not found: {path} is a folder")
        return _load_jtfdi(path)
    if format not in _READERS:
        raise LogError(f"unknown log format {format!r}; formats are {', '.join(log_formats())}")
    reader = _READERS[format]
    try:
        inspect.signature(reader).bind(path, **options)
    except TypeError as err:
        takes = [
            p.name
            for p in inspect.signature(reader).parameters.values()
            if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
        ][1:]
        raise LogError(f"the {format} reader takes the options {', '.join(takes) or 'none'}; {err}") from None
    return reader(path, **options)


def logs_equal(a: Log, b: Log) -> bool:
    """Whether two logs are identical, arrays bit for bit (NaN-free by construction)."""
    if a.header() != b.header():
        return False
    sa, sb = a.signals(), b.signals()
    if sa.keys() != sb.keys() or a.t.tobytes() != b.t.tobytes() or a.extra.keys() != b.extra.keys():
        return False
    return all(sa[k].tobytes() == sb[k].tobytes() for k in sa) and all(
        a.extra[k].tobytes() == b.extra[k].tobytes() for k in a.extra
    )


def joints_mismatch(robot: Any, names: tuple[str, ...], what: str = "log") -> str | None:
    """What differs between `names` (a log's joints) and the robot's joints, or None if they agree.

    The same joints in another order are said to be so, with the fix (reorder the columns),
    rather than as a mismatch of names.
    """
    names = tuple(names)
    if names == tuple(robot.joint_names):
        return None
    robot_joints = ", ".join(robot.joint_names)
    if len(names) != robot.n:
        return (
            f"{what} has {len(names)} joints ({', '.join(names)}), robot '{robot.name}' has {robot.n} "
            f"({robot_joints})"
        )
    if sorted(names) == sorted(robot.joint_names):
        return (
            f"{what} has the same joints as robot '{robot.name}' in another order ({', '.join(names)}): "
            f"reorder its columns to the robot's order {robot_joints}"
        )
    return f"{what} joints {', '.join(names)} differ from robot '{robot.name}' joints {robot_joints}"


def stretches(log: Any, skip: np.ndarray | None = None, gap_periods: float = 3.0) -> list[tuple[int, int]]:
    """`[start, end)` ranges of samples not skipped, cut at gaps, plan resets and skipped samples.

    A gap is a step longer than `gap_periods` median steps; a plan reset or a reader's gap
    is a nonzero `extra["restart"]` / `extra["gap"]` at the sample that starts anew.

    Args:
        log: the log (`t`, and `extra` if it has one).
        skip: (T,) bool, samples left out (None: none).
        gap_periods: the gap rule [median steps].
    """
    t = np.asarray(log.t, dtype=float)
    steps = np.diff(t)
    dt = float(np.median(steps)) if steps.size else 0.0
    cut = np.zeros(t.size, bool)
    cut[1:] = steps > gap_periods * dt
    extra = getattr(log, "extra", {}) or {}
    for key in ("gap", "restart"):
        flag = extra.get(key)
        if flag is not None and np.shape(flag) == t.shape:
            cut |= np.asarray(flag) != 0
    valid = np.ones(t.size, bool) if skip is None else ~np.asarray(skip, dtype=bool)
    change = cut.copy()
    change[1:] |= valid[1:] != valid[:-1]
    starts = np.flatnonzero(change | (np.arange(t.size) == 0))
    ends = np.append(starts[1:], t.size)
    return [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if valid[a]]


def check_joints(robot: Any, names: tuple[str, ...], what: str = "log") -> None:
    """Refuse a log whose joints are not the robot's, in the robot's order (see `joints_mismatch`).

    Raises:
        LogError: another count, other names, or the same names in another order.
    """
    problem = joints_mismatch(robot, names, what)
    if problem is not None:
        raise LogError(problem)


def check_log(robot: Any, log: Any, *, tau_m: bool = True) -> None:
    """Check that a log belongs to a robot and is well formed.

    Args:
        robot: the robot.
        log: the log.
        tau_m: whether the log must have the motor torque (False: the link side alone runs).

    Raises:
        LogError: joint count or names differ, shapes disagree, time not increasing, non-finite data.
    """
    check_joints(robot, tuple(getattr(log, "joint_names", ())))
    t = np.asarray(log.t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise LogError(f"log `t` must be (T,) with T >= 2, got shape {t.shape}")
    for name in ("q", "tau_m", "tau_J"):
        value = getattr(log, name, None)
        if value is None and name == "tau_m" and not tau_m:
            continue
        if value is None:
            raise LogError(
                f"log has no `{name}`"
                + ("; the rotor-side observer needs the motor torque" if name == "tau_m" else "")
            )
        arr = np.asarray(value, dtype=float)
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


def missing_channels(robot: Any, log: Any, signals: tuple[str, ...] = ("tau_J", "tau_m")) -> np.ndarray:
    """(n,) True on the joints whose torque channels (of `signals`) carry no data.

    A joint's channel is missing when the log's `metadata["missing_channels"]` names
    it under "tau_J" or "tau_m" (readers such as the Kinova one record all-zero
    columns there), or when its `tau_J` reads exactly 0 on every sample while its
    `tau_m` does not (a loaded joint whose torque sensor gives nothing: a real sensor
    always reads some noise). `signals=("tau_J",)` asks for the torque sensors alone (the
    link side needs no `tau_m`).

    Raises:
        LogError: `missing_channels` that is not a mapping of lists of joint names, or
            names a joint the robot does not have.
    """
    n = robot.n
    out = np.zeros(n, dtype=bool)
    meta = getattr(log, "metadata", None) or {}
    channels = meta.get("missing_channels", {}) or {}
    if not isinstance(channels, Mapping):
        raise LogError(f"log metadata `missing_channels` must map channels to joint names, got {channels!r}")
    for signal in signals:
        names = channels.get(signal, []) or []
        if isinstance(names, str) or not isinstance(names, (list, tuple)):
            raise LogError(f"log metadata `missing_channels[{signal!r}]` must be a list of joint names")
        for name in names:
            if name not in robot.joint_names:
                raise LogError(
                    f"log metadata `missing_channels[{signal!r}]` names joint {name!r}, which robot "
                    f"'{robot.name}' does not have ({', '.join(robot.joint_names)})"
                )
            out[robot.joint_names.index(name)] = True
    tau_J = getattr(log, "tau_J", None)
    tau_m = getattr(log, "tau_m", None)
    if "tau_J" in signals and tau_J is not None and tau_m is not None:
        tJ = np.asarray(tau_J, dtype=float)
        tm = np.asarray(tau_m, dtype=float)
        if tJ.ndim == 2 and tJ.shape == tm.shape and tJ.shape[1] == n:
            out |= np.all(tJ == 0.0, axis=0) & np.any(tm != 0.0, axis=0)
    return out

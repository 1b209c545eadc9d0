"""Reader of Kinova Gen3 CSV logs (gzip or plain): `load_log(path, format="kinova")`.

The files are those of the Gen3 identification data set (github.com/wissem01chiha/
dynamic-identification, MIT; `tests/data/kinova/` holds an excerpt). One row per sample,
columns `Time`, then `<Group>1..<Group>7` for the groups `Position`, `Velocity`,
`Torque`, `TorqueSm`, `TorqueCur`, `Temp`, `Cur`, `PositionCmptd`, `VelocityCmptd`,
`AccCmptd`, `TorqueCmptd`. No column says what it is; the mapping below was decided
from the data (an analysis kept outside the repository, whose sections are cited as
"notes §k"; each finding is stated here with its numbers):

- `t = Time * dt`, `dt` = 1e-3 s by default. `Time` is a sample counter (0..N-1, step
  exactly 1, no gaps; notes §1). A least-squares fit of `diff(Position)` against
  `Velocity` gives 1.000-1.014 ms per file, and the step is bimodal (0.985-0.987 and
  1.061-1.066 ms in a 3:1 beat, median over 100 rows 0.997-1.006 ms), so 1 ms is the
  nominal period to about 0.5 %, with +-4 % jitter per row. Pass `dt=` for another
  period; the time stays a uniform grid because the counter is all the file has.
- `q = Position` [rad]: it integrates `Velocity` with a factor 1.000 +- 0.01 (notes §2).
  Joints 1, 3, 5 and 7 are continuous on the Gen3; the values stay in [-1.571, 2.328]
  rad with no 2 pi jump, but they are `np.unwrap`-ed in case a file crosses +-pi.
- `qd = Velocity` [rad/s], the measured velocity (it leads d(Position)/dt by 3-5 rows,
  notes §5).
- `tau_m = TorqueCur` [N m]: `TorqueCur = Cur * k` to 9e-5 N m with k = 9.13 N m/A on
  joints 1-4 and 5.852 N m/A on joints 5-7 (notes §3), a joint-side motor torque from
  the current that includes all gear friction. Where `TorqueCur` is absent (or all zero
  while `Cur` is not) it is computed as `Cur * k` (`torque_constant=`).
- `tau_J = TorqueSm` [N m], the link-side joint torque sensor: noise at rest 0.011-0.040
  N m, it reacts to the stale-sample transients and lags `TorqueCur` by 5-9 ms (j1-j4),
  it reads about 0 at the upright pose, and `TorqueCur - TorqueSm` at a given speed
  matches the friction of the unloaded vertical-axis trapez files (notes §3). It holds
  data only in `opti_traj_testing1` (all joints) and `RunTrajectory1` (joints 2-7); a
  channel that is all zero is *missing* (see below).
- `Torque` is **not** a measurement and never `tau_J`: a rigid-body model fitted to it
  against the *reference* states reproduces it to RMS 2e-5..3e-4 N m; it has almost no
  noise (high-frequency std 1e-4..8e-3 N m against 0.07 for `TorqueCur`), ignores the
  glitch transients, is frozen on the moving joint of four trapez files and is all zero
  in `Trajectory1` (notes §3). The source's own loader calls it "torque_rne". It is kept
  as `extra["torque_model"]` (inverse dynamics of the reference, not measured).
- `Temp` [deg C] and `Cur` [A] are kept as `extra["temperature"]` and `extra["current"]`;
  the `*Cmptd` references as `extra["position_reference"]`, `["velocity_reference"]`,
  `["acceleration_reference"]`, `["torque_reference"]` (they may hold NaN and 1e235 rows
  in `opti_traj_testing1`, notes §3); any other column is kept by its own name.

Missing channels. An all-zero `TorqueSm<i>` is a channel the robot did not record, not a
zero torque. The log is kept (its `tau_J` column for that joint reads 0 and must not be
trusted), the joints are listed in `log.metadata["missing_channels"]["tau_J"]`, and a
`ModelWarning` says so. The same holds for `tau_m` and `torque_model`.

Stale samples (notes §1, §4). Each actuator now and then repeats its Position *and*
Velocity exactly while it moves (|v| > 0.05 rad/s), 19-158 times per file, or skips a
sample (a step above 1.6 times `v dt` while |v| > 0.1 rad/s); the current loop answers
2-4 rows later with a spike of 10-25 N m (j1-j4). `extra["stale_sample"]` (T, n) flags
the events per joint and `extra["stale"]` (T,) is the mask of the notes: 1.0 from 2 rows
before to 15 rows after an event on any joint, 0.0 elsewhere. `jtfdi.identify` leaves
the masked rows out.

Trailing rows. The last 30 rows are dropped by default (`trim_end=`): `Torque` drops to 0
or jumps in the last 11-21 rows of some files (notes §3, recommendation (a)). The counts
are in `log.metadata["import"]`.
"""

from __future__ import annotations

import gzip
import re
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import integer, positive
from ..exceptions import InputError, LogError, ModelWarning
from .log import Log, numeric_rows, register_format
from .plausible import check_time_step

#: Joint names of the Gen3 URDF (`robots/gen3.urdf`), base first.
JOINT_NAMES = tuple(f"joint_{i}" for i in range(1, 8))
#: Continuous joints of the Gen3 (ros_kortex), whose angles are unwrapped.
CONTINUOUS = ("joint_1", "joint_3", "joint_5", "joint_7")
#: Joint-side torque constants [N m/A]: `TorqueCur = Cur * k` (fitted, notes §3).
TORQUE_CONSTANT = (9.13, 9.13, 9.13, 9.13, 5.852, 5.852, 5.852)
#: Nominal sample period [s] (notes §1: fitted 1.000-1.014 ms per file).
DEFAULT_DT = 1e-3
#: Rows dropped at the end of a file (notes, recommendation (a)).
DEFAULT_TRIM_END = 30
#: Speed above which a repeated sample is stale [rad/s], and above which a step is checked for a skip.
STALE_SPEED = 0.05
SKIP_SPEED = 0.1
#: A step of more than this many times `v dt` is a skipped sample.
SKIP_RATIO = 1.6
#: Rows masked before and after each stale or skipped sample (notes §4).
MASK_BEFORE = 2
MASK_AFTER = 15

#: Per-joint column groups and the `extra` names they are kept under.
_EXTRA_GROUPS = {
    "Torque": "torque_model",
    "Temp": "temperature",
    "Cur": "current",
    "PositionCmptd": "position_reference",
    "VelocityCmptd": "velocity_reference",
    "AccCmptd": "acceleration_reference",
    "TorqueCmptd": "torque_reference",
}
_MAPPED = ("Position", "Velocity", "TorqueSm", "TorqueCur")
_EXTRA_NAME = re.compile(r"[^A-Za-z0-9_\-]")


def _read_text(path: Path) -> str:
    """The file's text; gzip is recognised by its magic bytes, not by the suffix."""
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        return raw.decode("utf-8")
    except (OSError, EOFError, gzip.BadGzipFile, UnicodeDecodeError) as err:
        raise LogError(f"{path}: cannot read as a (gzip) CSV file: {err}") from err


def _table(path: Path) -> tuple[list[str], np.ndarray]:
    text = _read_text(path)
    first, _, body = text.partition("\n")
    columns = [c.strip() for c in first.strip().split(",")]
    if not columns or columns[0] != "Time":
        raise LogError(f"{path}: not a Kinova Gen3 log: the first column must be `Time`, got {columns[:1]}")
    if len(set(columns)) != len(columns):
        dup = sorted({c for c in columns if columns.count(c) > 1})
        raise LogError(f"{path}: duplicate columns {dup}")
    values = numeric_rows(path, body, len(columns))
    return columns, values


def _group(columns: list[str], name: str, n: int) -> list[int] | None:
    """Column indices of `name1..name<n>`, None if the group is absent; partial groups are an error."""
    idx = [columns.index(f"{name}{i}") if f"{name}{i}" in columns else -1 for i in range(1, n + 1)]
    if all(i < 0 for i in idx):
        return None
    if any(i < 0 for i in idx):
        absent = [f"{name}{i + 1}" for i, c in enumerate(idx) if c < 0]
        raise LogError(f"columns {', '.join(absent)} are missing (the other {name} columns are present)")
    return idx


def stale_events(q: np.ndarray, qd: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Stale and skipped samples per joint (notes §1): the rule of `extra["stale_sample"]`.

    A sample k of joint i is stale when its position and velocity equal those of sample
    k-1 exactly while `|qd| > STALE_SPEED`; it is skipped when the step `q_k - q_k-1` is
    more than `SKIP_RATIO` times `v dt` (v the mean of the two velocities) while
    `|v| > SKIP_SPEED`.

    Args:
        q: (T, n) joint angles as read (before unwrapping) [rad].
        qd: (T, n) joint velocities [rad/s].
        dt: sample period [s].

    Returns:
        `(stale, skipped)`, each a (T, n) bool array (row 0 is never flagged).
    """
    T, n = q.shape
    stale = np.zeros((T, n), dtype=bool)
    skipped = np.zeros((T, n), dtype=bool)
    if T < 2:
        return stale, skipped
    stale[1:] = (q[1:] == q[:-1]) & (qd[1:] == qd[:-1]) & (np.abs(qd[1:]) > STALE_SPEED)
    v_mean = 0.5 * (qd[1:] + qd[:-1])
    moving = np.abs(v_mean) > SKIP_SPEED
    ratio = np.divide(np.diff(q, axis=0), v_mean * dt, out=np.ones_like(v_mean), where=moving)
    skipped[1:] = moving & (ratio > SKIP_RATIO)
    return stale, skipped


def stale_mask(events: np.ndarray, before: int = MASK_BEFORE, after: int = MASK_AFTER) -> np.ndarray:
    """(T,) bool: rows from `before` rows before to `after` rows after an event on any joint.

    Args:
        events: (T,) or (T, n) bool flags.
        before: rows masked before each event.
        after: rows masked after each event (the current spikes come 2-4 rows later and
            settle within about 15, notes §1).
    """
    flags = events.any(axis=1) if events.ndim == 2 else events.astype(bool)
    T = flags.size
    mask = np.zeros(T, dtype=bool)
    for k in np.flatnonzero(flags):
        mask[max(0, k - before) : min(T, k + after + 1)] = True
    return mask


def _torque_constants(torque_constant: Sequence[float] | None, n: int) -> np.ndarray | None:
    """Return the (n,) joint-side torque constants [N m/A] to use, None when there are none."""
    if torque_constant is None:
        return np.array(TORQUE_CONSTANT) if n == len(TORQUE_CONSTANT) else None
    k_t = np.asarray(torque_constant, dtype=float)
    if k_t.shape != (n,) or not np.all(np.isfinite(k_t)) or np.any(k_t <= 0):
        raise InputError(f"`torque_constant` must be {n} finite numbers > 0 [N m/A], got {torque_constant!r}")
    return k_t


def _column_groups(
    path: Path, columns: list[str], n: int, k_t: np.ndarray | None
) -> dict[str, list[int] | None]:
    """Return the column indices of every mapped and extra group, checking that the needed ones exist."""
    try:
        groups = {g: _group(columns, g, n) for g in (*_MAPPED, *_EXTRA_GROUPS)}
    except LogError as err:
        raise LogError(f"{path}: {err}") from err
    for g in ("Position", "Velocity"):
        if groups[g] is None:
            raise LogError(f"{path}: no {g}1..{g}{n} columns")
    if groups["TorqueCur"] is None and (groups["Cur"] is None or k_t is None):
        raise LogError(
            f"{path}: no TorqueCur1..{n} columns, and no Cur columns with torque constants to compute "
            f"tau_m from (pass `torque_constant=`)"
        )
    return groups


def _block(values: np.ndarray, groups: dict[str, list[int] | None], g: str) -> np.ndarray:
    """Return the (T, n) columns of group `g`, which must be present."""
    idx = groups[g]
    assert idx is not None
    return values[:, idx]


def _check_counter(path: Path, counter: np.ndarray, q_raw: np.ndarray, qd: np.ndarray, dt: float) -> None:
    """Raise `LogError` unless Time, Position, Velocity are finite and Time an increasing counter."""
    for g, arr in (("Time", counter[:, None]), ("Position", q_raw), ("Velocity", qd)):
        if not np.all(np.isfinite(arr)):
            k = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
            raise LogError(f"{path}: non-finite {g} value in data row {k + 1}")
    if np.any(np.diff(counter) <= 0):
        k = int(np.flatnonzero(np.diff(counter) <= 0)[0])
        raise LogError(
            f"{path}: `Time` must increase strictly; row {k + 2} has {counter[k + 1]!r} after {counter[k]!r}"
        )

    step = float(np.median(np.diff(counter)))
    if step < 0.5:
        raise LogError(
            f"{path}: `Time` steps by {step:.6g} (median): a sample counter steps by 1; in seconds? "
            f"The reader takes `Time` as a counter and t = Time * dt (dt = {dt!r} s)"
        )
    check_time_step(counter * dt, f"{path}: `Time` * dt")


def _unwrap(q_raw: np.ndarray, names: tuple[str, ...]) -> tuple[np.ndarray, list[str]]:
    """Return `q` with the continuous joints unwrapped, and the names of those it changed."""
    q = q_raw.copy()
    unwrapped: list[str] = []
    for i, name in enumerate(names):
        if name in CONTINUOUS:
            q[:, i] = np.unwrap(q_raw[:, i])
            if np.any(q[:, i] != q_raw[:, i]):
                unwrapped.append(name)
    return q, unwrapped


def _torques(
    path: Path,
    values: np.ndarray,
    groups: dict[str, list[int] | None],
    names: tuple[str, ...],
    k_t: np.ndarray | None,
    keep: int,
) -> tuple[np.ndarray, np.ndarray, list[str], dict[str, list[str]], float | None]:
    """Return `tau_m`, `tau_J`, the joints whose `tau_m` is Cur x k_t, the zero channels, the deviation."""
    missing: dict[str, list[str]] = {}
    from_current: list[str] = []
    if groups["TorqueCur"] is not None:
        tau_m = _block(values, groups, "TorqueCur").copy()
    else:
        tau_m = np.zeros_like(_block(values, groups, "Velocity"))
        from_current = list(names)
    current = _block(values, groups, "Cur") if groups["Cur"] is not None else None
    if current is not None and k_t is not None:
        for i, name in enumerate(names):
            if name in from_current or (not np.any(tau_m[:, i]) and np.any(current[:, i])):
                tau_m[:, i] = current[:, i] * k_t[i]
                if name not in from_current:
                    from_current.append(name)
    tau_J = (
        _block(values, groups, "TorqueSm").copy()
        if groups["TorqueSm"] is not None
        else np.zeros_like(_block(values, groups, "Velocity"))
    )
    for signal, arr in (("tau_m", tau_m), ("tau_J", tau_J)):
        if not np.all(np.isfinite(arr)):
            k = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
            raise LogError(f"{path}: non-finite {signal} value in data row {k + 1}")
        absent = [name for i, name in enumerate(names) if not np.any(arr[:keep, i])]
        if absent:
            missing[signal] = absent
    deviation = None
    if groups["TorqueCur"] is not None and current is not None and k_t is not None:
        deviation = float(np.max(np.abs(_block(values, groups, "TorqueCur") - current * k_t)))
    return tau_m, tau_J, from_current, missing, deviation


def _extra_columns(
    values: np.ndarray,
    groups: dict[str, list[int] | None],
    columns: list[str],
    names: tuple[str, ...],
    keep: int,
    missing: dict[str, list[str]],
) -> dict[str, np.ndarray]:
    """Return the extra groups and unmapped columns, adding an all-zero `torque_model` to `missing`."""
    extra: dict[str, np.ndarray] = {}
    for g, name in _EXTRA_GROUPS.items():
        if groups[g] is not None:
            extra[name] = _block(values, groups, g)
    if "torque_model" in extra:
        absent = [name for i, name in enumerate(names) if not np.any(extra["torque_model"][:keep, i])]
        if absent:
            missing["torque_model"] = absent
    used = {0} | {c for g in groups.values() if g is not None for c in g}
    for c, col in enumerate(columns):
        if c not in used:
            extra[_EXTRA_NAME.sub("_", col) or f"column_{c}"] = values[:, c]
    return extra


def read_kinova(
    path: str | Path,
    *,
    dt: float = DEFAULT_DT,
    trim_end: int = DEFAULT_TRIM_END,
    unwrap: bool = True,
    torque_constant: Sequence[float] | None = None,
    joint_names: Sequence[str] | None = None,
    robot: str = "gen3",
) -> Log:
    """Read a Kinova Gen3 CSV log (gzip or plain); the column mapping is the module's docstring.

    Args:
        path: the `.csv.gz` or `.csv` file.
        dt: sample period [s]; `t = Time * dt` (default 1 ms, the fitted period to 0.5 %).
        trim_end: rows dropped at the end of the file (default 30, where `Torque` has end
            artefacts); the count is in `metadata["import"]`.
        unwrap: `np.unwrap` the continuous joints 1, 3, 5 and 7.
        torque_constant: (n,) joint-side torque constants [N m/A] used where `TorqueCur`
            is missing (default 9.13 on joints 1-4, 5.852 on 5-7).
        joint_names: (n,) joint names (default `joint_1 .. joint_7`, the Gen3 URDF).
        robot: robot name of the log.

    Returns:
        The log: `q`, `qd`, `tau_m`, `tau_J` and the extra columns of the docstring;
        `metadata["missing_channels"]` names the joints of every all-zero channel,
        `metadata["import"]` holds the row counts.

    Raises:
        LogError: unreadable file, missing columns, `Time` not strictly increasing,
            non-finite values in a mapped column.
        InputError: bad options.

    Warns:
        ModelWarning: a channel is missing (all zero) for some joints.
    """
    path = Path(path)
    dt = positive(dt, "dt")
    trim_end = integer(trim_end, "trim_end", 0)
    columns, values = _table(path)
    n = sum(1 for c in columns if re.fullmatch(r"Position\d+", c))
    if n == 0:
        raise LogError(f"{path}: no Position<i> columns; columns are {', '.join(columns)}")
    names = tuple(joint_names) if joint_names is not None else tuple(f"joint_{i}" for i in range(1, n + 1))
    if len(names) != n:
        raise InputError(f"`joint_names` must name the {n} joints of {path.name}, got {len(names)}")
    k_t = _torque_constants(torque_constant, n)
    groups = _column_groups(path, columns, n, k_t)
    rows_in_file = values.shape[0]
    keep = max(rows_in_file - trim_end, 0)
    if keep < 2:
        raise LogError(f"{path}: {rows_in_file} rows, {keep} left after `trim_end` = {trim_end}; need >= 2")
    counter = values[:, 0]
    q_raw = _block(values, groups, "Position")
    qd = _block(values, groups, "Velocity")
    _check_counter(path, counter, q_raw, qd, dt)
    stale, skipped = stale_events(q_raw, qd, dt)
    events = stale | skipped
    mask = stale_mask(events)
    q, unwrapped = _unwrap(q_raw, names) if unwrap else (q_raw.copy(), [])
    tau_m, tau_J, from_current, missing, deviation = _torques(path, values, groups, names, k_t, keep)
    extra = _extra_columns(values, groups, columns, names, keep, missing)
    extra["stale_sample"] = events.astype(float)
    extra["stale"] = mask.astype(float)
    metadata: dict[str, Any] = {
        "source": f"Kinova Gen3 CSV {path.name} (jtfdi.io.kinova)",
        "columns": {
            "t": f"Time * {dt!r} s (Time is a sample counter)",
            "q": "Position" + (" (joints 1, 3, 5, 7 unwrapped)" if unwrap else ""),
            "qd": "Velocity",
            "tau_m": "TorqueCur"
            + (f" (Cur * torque constant on {', '.join(from_current)})" if from_current else ""),
            "tau_J": "TorqueSm",
            "extra.torque_model": "Torque: inverse dynamics of the reference trajectory, not measured",
        },
        "torque_constant": None if k_t is None else k_t.tolist(),
        "missing_channels": missing,
        "import": {
            "rows_in_file": int(rows_in_file),
            "rows_kept": int(keep),
            "trimmed_end": int(rows_in_file - keep),
            "stale_samples": int(stale[:keep].sum()),
            "skipped_samples": int(skipped[:keep].sum()),
            "stale_rows_masked": int(mask[:keep].sum()),
            "stale_rule": (
                f"stale: Position and Velocity repeat exactly with |v| > {STALE_SPEED} rad/s; skipped: "
                f"step > {SKIP_RATIO} v dt with |v| > {SKIP_SPEED} rad/s; masked {MASK_BEFORE} rows before "
                f"to {MASK_AFTER} after, any joint"
            ),
            "unwrapped": unwrapped,
            "tau_m_from_current": from_current,
            "tau_m_vs_current_max_deviation": deviation,
        },
    }
    if missing:
        listed = "; ".join(f"{s}: {', '.join(j)}" for s, j in missing.items())
        warnings.warn(
            f"{path.name}: all-zero (missing) channels, kept as zeros that must not be trusted: {listed}",
            ModelWarning,
            stacklevel=3,
        )
    try:
        return Log(
            t=counter[:keep] * dt,
            q=q[:keep],
            qd=qd[:keep],
            tau_m=tau_m[:keep],
            tau_J=tau_J[:keep],
            robot=robot,
            joint_names=names,
            dt=dt,
            metadata=metadata,
            extra={k: v[:keep] for k, v in extra.items()},
        )
    except LogError as err:
        raise LogError(f"{path}: {err}") from err


def _reader(path: Path, **options: Any) -> Log:
    allowed = {"dt", "trim_end", "unwrap", "torque_constant", "joint_names", "robot"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise LogError(
            f"unknown option(s) {', '.join(unknown)} of format 'kinova'; "
            f"options are {', '.join(sorted(allowed))}"
        )
    if path.is_dir():
        raise LogError(f"log file not found: {path} is a folder")
    if "unwrap" in options and not isinstance(options["unwrap"], bool):
        raise InputError(f"`unwrap` must be True or False, got {options['unwrap']!r}")
    return read_kinova(path, **options)


register_format("kinova", _reader, "Kinova Gen3 CSV logs, gzip or plain (jtfdi.io.kinova)")

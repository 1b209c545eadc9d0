"""Reader of the KUKA LBR iiwa 14 joint logs (gzip or plain CSV): `load_log(path, format="iiwa")`.

The files are those of the iiwa data set of the Harvard Agile Robotics Lab (Drake fork,
`examples/kuka_iiwa_arm/experiment_data/`, BSD 3-Clause; `tests/data/iiwa/` holds
excerpts). One row per `lcmt_iiwa_status` message, header `t, q1..q7, dq1..dq7,
tau_J1..tau_J7`, the original text tokens (at most 6 significant digits). Mapping:

- `q = q1..q7` [rad], `joint_position_measured`.
- `tau_J = -tau_J1..7` [N m]: the logged `joint_torque_measured` is the *negative* of the
  joint torque of the rigid-body convention Pinocchio uses (`tau = M qdd + C qd + g`):
  regressed on Pinocchio's gravity torque at rest it has slopes -0.99 to -1.02 on joints
  2-6 (correlation -0.999), and the velocity-odd (friction) part is negative on every
  swept joint, 1 and 7 included. The reader flips it (`metadata["columns"]["tau_J"]`).
- `dq1..dq7` [rad/s] are `joint_velocity_estimated`: a low-pass filtered derivative of
  `q` delayed by 37-65 ms. A momentum observer fed with it sees the delay as a torque
  (`M` times the acceleration times the delay), so it is **not** the log's `qd` by
  default: it is kept as `extra["dq_estimated"]`, and the link side then differentiates
  `q`. Pass `use_dq=True` to make it `qd` anyway.
- `t` [s] is the time since the start of the current plan: it goes back to about 0 at
  each new plan (a *reset*). The reader makes one increasing time axis: after a reset the
  next plan's times follow the last row of the previous one. Where `q` is continuous
  across the reset (the 200 Hz multi-joint motions) the step is one sample period plus
  the new plan's first `t`; where `q` jumps (the arm moved while nothing was logged, the
  chirps) the step is `reset_gap` (default 1 s), a gap after which jtfdi's observers
  restart. `extra["restart"]` (T,) is 1.0 on the first row of each new plan.
- Gaps: a step longer than 3 sample periods (the chirp loggers write only while a joint
  moves faster than 0.01 rad/s; a few messages were lost) is flagged in `extra["gap"]`
  (T,), 1.0 on the first row after it; their count and the largest are in
  `metadata["import"]`.
- Static snapshots (`static_test__*`): one row per pose, seconds apart, the first `t` a
  Unix-epoch artefact (about 1.485e9 s). They are no time series: the reader refuses them.

`dt` is the median step (1 ms or 5 ms). `metadata["noise_bound"]` is not declared: the
data set states none.
"""

from __future__ import annotations

import gzip
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import positive
from ..exceptions import InputError, LogError
from .log import Log, numeric_rows, register_format

#: Joint names of `robots/iiwa14.urdf`, base first.
JOINT_NAMES = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
#: Columns of a file, in order.
COLUMNS = (
    "t",
    *(f"q{i}" for i in range(1, 8)),
    *(f"dq{i}" for i in range(1, 8)),
    *(f"tau_J{i}" for i in range(1, 8)),
)
#: Steps longer than this many sample periods are gaps.
GAP_PERIODS = 3.0
#: Step placed after a reset across which `q` jumps [s] (longer than any `max_gap`).
DEFAULT_RESET_GAP = 1.0
#: A time above this is a Unix-epoch stamp, not a time since the plan start [s].
EPOCH = 1e8
#: `q` is continuous across a reset when no joint moves more than this [rad] (30x the
#: 6-digit resolution near 1 rad, far below the 0.13-0.6 rad jumps of the chirp resets).
CONTINUITY = 3e-4


def _table(path: Path) -> np.ndarray:
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        text = raw.decode("utf-8")
    except (OSError, EOFError, gzip.BadGzipFile, UnicodeDecodeError) as err:
        raise LogError(f"{path}: cannot read as a (gzip) CSV file: {err}") from err
    first, _, body = text.partition("\n")
    columns = tuple(c.strip() for c in first.strip().split(","))
    if columns != COLUMNS:
        raise LogError(
            f"{path}: not a KUKA iiwa log: the header must be {', '.join(COLUMNS[:2])}, ..., tau_J7 "
            f"(22 columns), got {', '.join(columns[:4])}{', ...' if len(columns) > 4 else ''} "
            f"({len(columns)} columns)"
        )
    if not body.strip():
        raise LogError(f"{path}: no data rows")
    values = numeric_rows(path, body, len(COLUMNS))
    if not np.all(np.isfinite(values)):
        k = int(np.flatnonzero(~np.all(np.isfinite(values), axis=1))[0])
        raise LogError(f"{path}: non-finite value in data row {k + 1}")
    return values


def monotonic_time(
    t: np.ndarray, q: np.ndarray, dt: float, reset_gap: float = DEFAULT_RESET_GAP
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One increasing time axis from per-plan times that go back at each new plan.

    Args:
        t: (T,) time since the start of the current plan [s].
        q: (T, n) joint angles [rad], to tell a continuous reset from one the arm moved across.
        dt: sample period [s].
        reset_gap: step placed after a reset across which `q` jumps [s].

    Returns:
        `(time, restart, jumped)`: (T,) increasing times [s], (T,) bool True on the first
        row of each new plan, (T,) bool True where that row's `q` jumped.
    """
    steps = np.diff(t)
    restart = np.zeros(t.size, bool)
    restart[1:] = steps <= 0
    jumped = np.zeros(t.size, bool)
    jumped[1:] = restart[1:] & (np.max(np.abs(np.diff(q, axis=0)), axis=1) > CONTINUITY)
    new_steps = steps.copy()
    at = np.flatnonzero(restart[1:])
    # The plan's first row is t[k] after its start; its start is one period (or a gap) after the last row.
    new_steps[at] = np.where(jumped[at + 1], reset_gap, dt) + np.maximum(t[at + 1], 0.0)
    time = np.concatenate([[0.0], np.cumsum(new_steps)]) + t[0]
    return time, restart, jumped


def _sample_period(path: Path, t_plan: np.ndarray) -> float:
    """Return the sample period of the logged `t`, refusing static snapshot files."""
    if np.any(np.abs(t_plan) > EPOCH):
        k = int(np.flatnonzero(np.abs(t_plan) > EPOCH)[0])
        raise LogError(
            f"{path}: row {k + 1} has t = {t_plan[k]:.6g} s, a Unix-epoch time stamp: a static snapshot "
            f"file of the iiwa data set (one row per pose), not a time series; it cannot be diagnosed"
        )
    steps = np.diff(t_plan)
    forward = steps[steps > 0]
    if forward.size == 0:
        raise LogError(f"{path}: `t` never increases; no sample period can be found")
    dt = float(np.round(np.median(forward), 6))
    if not dt < 0.1:
        raise LogError(
            f"{path}: the median step of `t` is {dt:g} s: rows are snapshots seconds apart (a static "
            f"test), not a time series sampled at 200 Hz or 1 kHz"
        )
    return dt


def _gaps(t: np.ndarray, dt: float) -> np.ndarray:
    """Return the (T,) bool flags, True on the first row after a step longer than `GAP_PERIODS` periods."""
    gap = np.zeros(t.size, bool)
    gap[1:] = np.diff(t) > GAP_PERIODS * dt
    return gap


def _pair_with_lag(
    path: Path,
    tau_lag: float,
    lag_rows: int,
    gap: np.ndarray,
    restart: np.ndarray,
    series: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Return `(t, t_plan, q, dq, tau, restart, dropped)` with `q`, `dq` `lag_rows` rows before `tau`."""
    t, t_plan, q, dq, tau_logged = series
    # Pair each torque with the position `lag_rows` earlier, within one stretch (no gap or
    # reset between them); the rows that have none are dropped (their step becomes a gap).
    brk = gap | restart
    brk[0] = True
    sid = np.cumsum(brk) - 1
    starts_restart = restart[np.flatnonzero(brk)]
    rows = np.arange(lag_rows, t.size)
    keep = rows[sid[rows] == sid[rows - lag_rows]]
    if keep.size < 2:
        raise LogError(f"{path}: fewer than 2 rows left after `tau_lag` = {tau_lag:g} s")
    dropped = int(t.size - keep.size)
    new_sid = sid[keep]
    first = np.concatenate([[False], new_sid[1:] != new_sid[:-1]])
    restart = first & starts_restart[new_sid]
    lagged = keep - lag_rows
    return t[keep], t_plan[keep], q[lagged], dq[lagged], tau_logged[keep], restart, dropped


def _import_notes(
    dt: float,
    lag_rows: int,
    dropped: int,
    reset_gap: float,
    restart: np.ndarray,
    jumped: np.ndarray,
    ordinary: np.ndarray,
    new_steps: np.ndarray,
) -> list[str]:
    """Return the notes of `metadata["import"]`: the torque lag, the plan resets and the gaps."""
    notes: list[str] = []
    if lag_rows:
        notes.append(
            f"tau_J paired with q {lag_rows * dt:g} s earlier (tau_lag); "
            f"{dropped} rows without a partner dropped"
        )
    if restart.any():
        notes.append(
            f"{int(restart.sum())} plan reset(s) (t back to ~0) made monotonic; "
            f"{int(jumped.sum())} with a jump of q, placed {reset_gap:g} s later (the observers restart)"
        )
    if ordinary.any():
        notes.append(
            f"{int(ordinary.sum())} gap(s) longer than {GAP_PERIODS:g} periods "
            f"(largest {float(new_steps[ordinary].max()):.4g} s)"
        )
    return notes


def read_iiwa(
    path: str | Path,
    *,
    use_dq: bool = False,
    reset_gap: float = DEFAULT_RESET_GAP,
    tau_lag: float = 0.0,
    joint_names: Sequence[str] | None = None,
    robot: str = "iiwa14",
) -> Log:
    """Read a KUKA iiwa CSV log (gzip or plain); the mapping is the module's docstring.

    Args:
        path: the `.csv.gz` or `.csv` file.
        use_dq: make the logged velocity estimate `dq` (delayed by 37-65 ms) the log's
            `qd`; by default it is `extra["dq_estimated"]` only.
        reset_gap: step placed after a plan reset across which `q` jumps [s].
        tau_lag: pair each row's `tau_J` with `q` (and `dq`) this long earlier [s], rounded to
            rows (default 0: as logged). The logged torque lags the logged position: shifting it
            by 39 ms (1 kHz chirp) or 95 ms (200 Hz sweep) lowers the RMS of `tau_J` minus the
            URDF's rigid-body torque on joint 2 from 17 to 7 N m and from 8.9 to 2.2 N m.
            Causal: the position is delayed, not the torque advanced, so a detection delay
            counts from the sample that measured the torque. Rows with no partner in their
            stretch (the first ones after a gap or reset) are dropped.
        joint_names: (7,) joint names (default `iiwa_joint_1 .. 7`, `robots/iiwa14.urdf`).
        robot: robot name of the log.

    Returns:
        The log: `q`, `tau_J` (sign flipped), `qd` only with `use_dq`; `extra["dq_estimated"]`,
        `extra["tau_J_logged"]` (the logged sign), `extra["restart"]`, `extra["gap"]` and
        `extra["plan_time"]` (the logged `t`); `metadata["import"]` has the counts.

    Raises:
        LogError: unreadable file, wrong header, non-finite values, a static snapshot file
            (a Unix-epoch time stamp, or rows seconds apart), fewer than 2 rows.
        InputError: bad options.
    """
    path = Path(path)
    if not isinstance(use_dq, bool):
        raise InputError(f"`use_dq` must be True or False, got {use_dq!r}")
    reset_gap = positive(reset_gap, "reset_gap")
    tau_lag = positive(tau_lag, "tau_lag", zero=True)
    names = tuple(joint_names) if joint_names is not None else JOINT_NAMES
    if len(names) != 7:
        raise InputError(f"`joint_names` must name the 7 joints of an iiwa log, got {len(names)}")
    values = _table(path)
    if values.shape[0] < 2:
        raise LogError(f"{path}: {values.shape[0]} data row(s); a log needs >= 2")
    t_plan = values[:, 0]
    dt = _sample_period(path, t_plan)
    q = values[:, 1:8]
    dq = values[:, 8:15]
    tau_logged = values[:, 15:22]
    t, restart, jumped = monotonic_time(t_plan, q, dt, reset_gap)
    lag_rows = round(tau_lag / dt)
    dropped = 0
    if lag_rows > 0:
        t, t_plan, q, dq, tau_logged, restart, dropped = _pair_with_lag(
            path, tau_lag, lag_rows, _gaps(t, dt), restart, (t, t_plan, q, dq, tau_logged)
        )
    new_steps = np.diff(t)
    gap = _gaps(t, dt)
    ordinary = gap[1:] & ~restart[1:]
    metadata: dict[str, Any] = {
        "source": f"KUKA LBR iiwa 14 CSV {path.name} (jtfdi.io.iiwa)",
        "columns": {
            "t": "t made monotonic across plan resets (extra.plan_time is the logged t)",
            "q": "q1..q7" + (f" of {lag_rows} rows earlier than tau_J (tau_lag)" if lag_rows else ""),
            "tau_J": "-tau_J1..7 (the logged joint_torque_measured has the opposite sign of Pinocchio's)",
            "qd": "dq1..dq7 (joint_velocity_estimated, delayed 37-65 ms)" if use_dq else "not set",
            "extra.dq_estimated": "dq1..dq7, joint_velocity_estimated: filtered, delayed 37-65 ms",
        },
        "import": {
            "rows": int(t.size),
            "dt": dt,
            "resets": int(restart.sum()),
            "resets_with_jump": int(jumped.sum()),
            "tau_lag_s": lag_rows * dt,
            "rows_dropped_for_tau_lag": dropped,
            "reset_gap": reset_gap,
            "gaps": int(ordinary.sum()),
            "largest_gap_s": float(new_steps[ordinary].max()) if ordinary.any() else 0.0,
            "notes": _import_notes(dt, lag_rows, dropped, reset_gap, restart, jumped, ordinary, new_steps),
        },
    }
    extra = {
        "dq_estimated": dq,
        "tau_J_logged": tau_logged,
        "plan_time": t_plan,
        "restart": restart.astype(float),
        "gap": gap.astype(float),
    }
    try:
        return Log(
            t=t,
            q=q,
            qd=dq if use_dq else None,
            tau_m=None,
            tau_J=-tau_logged,
            robot=robot,
            joint_names=names,
            dt=dt,
            metadata=metadata,
            extra=extra,
        )
    except LogError as err:
        raise LogError(f"{path}: {err}") from err


def _reader(path: Path, **options: Any) -> Log:
    allowed = {"use_dq", "reset_gap", "tau_lag", "joint_names", "robot"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise LogError(
            f"unknown option(s) {', '.join(unknown)} of format 'iiwa'; "
            f"options are {', '.join(sorted(allowed))}"
        )
    if path.is_dir():
        raise LogError(f"log file not found: {path} is a folder")
    return read_iiwa(path, **options)


register_format("iiwa", _reader, "KUKA LBR iiwa 14 CSV logs (t, q, dq, tau_J), gzip or plain (jtfdi.io.iiwa)")

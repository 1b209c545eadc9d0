"""Real data, Kinova Gen3: rotor-side friction identified on some recordings, faults scored on others.

    python benchmarks/real_data_kinova.py [--data DIR] [--only friction|detection] [OUT.md]

prints two markdown sections (or writes them to OUT.md): `section()`, the friction model
fitted on one recording and scored on the other, and `detection_section()`, fault
detection with that model on the real logs (false alarms, and semi-synthetic actuator
steps: detection, isolation and delay per joint as the step grows). The recordings are
those of github.com/wissem01chiha/dynamic-identification (MIT; see the folder's LICENSE),
read with `jtfdi.load_log(path, format="kinova")`; the folder is read only when this runs,
and a missing folder is an error that says so. Only two of them have a joint torque
sensor channel (`TorqueSm`): `opti_traj_testing1` (all joints) and `RunTrajectory1`
(joints 2-7); the others have no measured `tau_J` and cannot be used.

- Friction (`section`, `rotations`): a two-way rotation, identify on one file, score on
  the other, never on a file used for the fit.
- Detection (`detection_section`, `detection_folds`): `RunTrajectory1` cannot be scored
  (no joint-1 torque: no row of the observer can be monitored), so the scoring is a time
  split of `opti_traj_testing1` into `PARTS` parts, each scored with everything identified
  on `RunTrajectory1` and the other parts. `inject_step` / `injection_cases` add a step to
  the logged motor torque of one joint (semi-synthetic actuator faults); `blank_mask` is
  how the detector treats the stale samples of the Gen3 logs.

It takes about 90 s on two shared cores (the friction section alone about 2 s). This
is not a `bench_*.py` module: it reads data outside the repository and is not run by
`run.py`.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import os
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import jtfdi
from jtfdi.detection.friction import Identification, ResidualStats

#: The recordings with a measured joint torque (TorqueSm), the only ones usable here.
SENSOR_FILES = ("opti_traj_testing1", "RunTrajectory1")
#: Samples slower than this are left out of fits and scores [rad/s] (static friction).
MIN_SPEED = 0.05


@dataclass(frozen=True)
class Rotation:
    """One fold: fit on `train`, score on `test`.

    Attributes:
        train: name of the recording the models were fitted on.
        test: name of the scoring recording.
        fixed: friction fitted with the robot's J (`jtfdi.load("gen3")`).
        fitted: friction and J fitted together.
        test_log: the scoring log (stale rows flagged in `extra["stale"]`).
        score_fixed: statistics of `test_log` under `fixed`.
        score_fitted: statistics of `test_log` under `fitted`.
        score_seen: under `fixed`, only the directions of motion seen in `train`.
        score_stale: under `fixed`, with the stale rows kept.
    """

    train: str
    test: str
    fixed: Identification
    fitted: Identification
    test_log: jtfdi.Log
    score_fixed: ResidualStats
    score_fitted: ResidualStats
    score_seen: ResidualStats
    score_stale: ResidualStats


def load_recordings(folder: str | Path, names: Sequence[str] = SENSOR_FILES) -> dict[str, jtfdi.Log]:
    """The recordings `names` of `folder` (`NAME.csv.gz`) as Kinova logs (missing-channel warnings off)."""
    folder = Path(folder)
    out = {}
    for name in names:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            out[name] = jtfdi.load_log(folder / f"{name}.csv.gz", format="kinova")
    return out


def seen_directions_mask(fit: Identification, log: jtfdi.Log) -> np.ndarray:
    """(T, n) True where the sample's direction of motion was not identified in `fit` (to leave out)."""
    assert log.qd is not None
    mask = np.zeros((len(log), log.n), dtype=bool)
    mask |= (log.qd > 0) & ~fit.fitted[:, 0]
    mask |= (log.qd < 0) & ~fit.fitted[:, 1]
    return mask


def without_stale_mask(log: jtfdi.Log) -> jtfdi.Log:
    """The log without its `extra["stale"]` column (so that scoring keeps the stale rows)."""
    return dataclasses.replace(log, extra={k: v for k, v in log.extra.items() if k != "stale"})


def rotations(folder: str | Path, robot: jtfdi.Robot | None = None) -> list[Rotation]:
    """Both folds of the two sensor recordings, fitted with and without J."""
    robot = jtfdi.load("gen3") if robot is None else robot
    logs = load_recordings(folder)
    out = []
    for train, test in ((SENSOR_FILES[0], SENSOR_FILES[1]), (SENSOR_FILES[1], SENSOR_FILES[0])):
        fixed = jtfdi.identify(robot, logs[train], min_speed=MIN_SPEED)
        fitted = jtfdi.identify(robot, logs[train], min_speed=MIN_SPEED, inertia=True)
        log = logs[test]
        out.append(
            Rotation(
                train=train,
                test=test,
                fixed=fixed,
                fitted=fitted,
                test_log=log,
                score_fixed=fixed.score(robot, log),
                score_fitted=fitted.score(robot, log),
                score_seen=fixed.score(robot, log, exclude=seen_directions_mask(fixed, log)),
                score_stale=fixed.score(robot, without_stale_mask(log)),
            )
        )
    return out


# ----------------------------------------------------------------------------- fault injection
def inject_step(log: jtfdi.Log, joint: int | str, amplitude: float, t0: float) -> jtfdi.Log:
    """A copy of `log` with `amplitude` added to the logged `tau_m` of one joint from `t0` on.

    The drive did not give that torque, so in the rotor equation
    `J d/dt(T qd) = tau_m - tau_J - f_fric + f` this is an actuator fault
    `f = -amplitude` from the first sample with `t >= t0` (relative tolerance 1e-12,
    as in `jtfdi.simulate`). `log.f` holds it; the label and the settings are in
    `fault_labels` and `metadata["injected_fault"]`.

    Args:
        log: a recorded log with `tau_m`.
        joint: joint index or name.
        amplitude: step added to the logged `tau_m` [N m].
        t0: onset [s], on the log's time axis.

    Returns:
        The semi-synthetic log.
    """
    if log.tau_m is None:
        raise jtfdi.InputError("`log` has no `tau_m` to inject a fault into")
    if isinstance(joint, str):
        if joint not in log.joint_names:
            raise jtfdi.InputError(f"joint {joint!r} not in the log; joints are {', '.join(log.joint_names)}")
        j = log.joint_names.index(joint)
    else:
        j = int(joint)
        if not 0 <= j < log.n:
            raise jtfdi.InputError(f"`joint` must be in 0..{log.n - 1}, got {joint!r}")
    if not (math.isfinite(amplitude) and math.isfinite(t0)):
        raise jtfdi.InputError(f"`amplitude` and `t0` must be finite, got {amplitude!r}, {t0!r}")
    on = log.t >= t0 - 1e-12 * max(abs(t0), 1.0)
    if not on.any():
        raise jtfdi.InputError(f"`t0` = {t0!r} s is after the log's end ({log.t[-1]!r} s)")
    tau_m = log.tau_m.copy()
    tau_m[on, j] += amplitude
    f = np.zeros_like(tau_m) if log.f is None else log.f.copy()
    f[on, j] -= amplitude
    name = log.joint_names[j]
    label = (
        f"injected step on logged tau_m of {name} (joint {j}): {amplitude:+g} N m from t0={t0:g} s "
        f"(f = {-amplitude:g})"
    )
    meta = dict(log.metadata)
    meta["injected_fault"] = {"joint": j, "joint_name": name, "amplitude": float(amplitude), "t0": float(t0)}
    return dataclasses.replace(log, tau_m=tau_m, f=f, fault_labels=(*log.fault_labels, label), metadata=meta)


def injection_cases(
    log: jtfdi.Log,
    amplitudes: Sequence[float],
    t0: float,
    joints: Sequence[int] | None = None,
) -> Iterator[tuple[str, jtfdi.Log]]:
    """`(label, log)` for each joint (default: those with a `tau_J`) and each amplitude (signs as given)."""
    missing = set(log.metadata.get("missing_channels", {}).get("tau_J", []))
    chosen = (
        [j for j in range(log.n) if log.joint_names[j] not in missing] if joints is None else list(joints)
    )
    for j in chosen:
        for a in amplitudes:
            yield f"{log.joint_names[j]} {a:+g} N m at {t0:g} s", inject_step(log, j, a, t0)


# ----------------------------------------------------------------------------- fault detection
#: The Gen3 logs' sample period [s] (`jtfdi.io.kinova`).
SAMPLE_PERIOD = 1e-3
#: The scoring is a time split of `opti_traj_testing1` into this many consecutive parts (see
#: `detection_folds`); `RunTrajectory1` is always in the identification data.
PARTS = 3
#: A joint's residual is not tested from its own stale or skipped sample on: that row and
#: this many after it (`blank_mask`).
BLANK_ROWS = 10
#: The detector's velocity bound: this times the largest ||qd|| of the identification data.
ALPHA_MARGIN = 1.1
#: Fault onsets [s after the start of the scoring part] and the time allowed to detect [s].
ONSETS = (0.3, 0.7, 1.1)
WINDOW = 0.3
#: The goal: every joint isolated at this share of its rated torque (the URDF effort).
GOAL_SHARE = 0.1
#: Amplitudes of the grid, as shares of the rated torque.
GRID_SHARES = (0.025, 0.05, 0.1, 0.15, 0.2, 0.3)
#: The "tuned" noise bound puts the identification data at 1 / this of the thresholds.
TUNED_MARGIN = 1.25
#: The noise bounds compared, each from the identification data only (`DetectionFold.noise`).
BOUNDS = ("max", "p99.9", "tuned")
#: Rows at each end of a log where the Savitzky-Golay derivative of `identify` is one-sided.
EDGE_ROWS = 15


def log_rows(log: jtfdi.Log, start: int, stop: int) -> jtfdi.Log:
    """Rows `start..stop-1` of `log`: every per-sample array cut, times kept, `metadata["rows"]` set."""
    if not 0 <= start < stop <= len(log):
        raise jtfdi.InputError(f"rows {start}..{stop} not inside the log's 0..{len(log)}")
    cut = slice(start, stop)
    names = ("q", "tau_m", "tau_J", "qd", "q_true", "v_true", "tau_J_true", "f", "f_sensor")
    arrays: dict[str, Any] = {
        name: None if getattr(log, name) is None else np.asarray(getattr(log, name))[cut]
        for name in (*names, "tau_m_noise", "tau_ext_true")
    }
    extra = {k: np.asarray(v)[cut] for k, v in log.extra.items()}
    meta = {**log.metadata, "rows": [int(start), int(stop)]}
    return dataclasses.replace(log, t=log.t[cut], extra=extra, metadata=meta, **arrays)


def drop_stale_rows(log: jtfdi.Log) -> jtfdi.Log:
    """`log` without the rows where any joint has a stale or skipped sample (times kept, so gaps)."""
    keep = ~(np.asarray(log.extra["stale_sample"]) != 0).any(axis=1)
    names = ("q", "tau_m", "tau_J", "qd", "q_true", "v_true", "tau_J_true", "f", "f_sensor")
    arrays: dict[str, Any] = {
        name: None if getattr(log, name) is None else np.asarray(getattr(log, name))[keep]
        for name in (*names, "tau_m_noise", "tau_ext_true")
    }
    extra = {k: np.asarray(v)[keep] for k, v in log.extra.items()}
    return dataclasses.replace(log, t=log.t[keep], extra=extra, **arrays)


def reversals(log: jtfdi.Log, min_speed: float = MIN_SPEED) -> list[list[int]]:
    """Per joint, the rows where the direction of motion changes (samples slower than `min_speed` skipped)."""
    assert log.qd is not None
    out = []
    for i in range(log.n):
        moving = np.nonzero(np.abs(log.qd[:, i]) >= min_speed)[0]
        change = np.nonzero(np.diff(np.sign(log.qd[moving, i])))[0]
        out.append([int(moving[c + 1]) for c in change])
    return out


def inertia_term(robot: jtfdi.Robot, fit: Identification, log: jtfdi.Log) -> np.ndarray:
    """(T, n) |J d/dt(T qd)| of `log` under `fit` [N m], NaN where `unmodelled_torque` is."""
    without = dataclasses.replace(fit, J=np.zeros_like(fit.J))
    term = np.abs(np.asarray(without.residual(robot, log)) - np.asarray(fit.residual(robot, log)))
    return np.where(np.isnan(unmodelled_torque(robot, fit, log)), np.nan, term)


def with_inertia(robot: jtfdi.Robot, J: np.ndarray) -> jtfdi.Robot:
    """The robot with joint-side rotor inertias `J` [kg m^2] (same URDF, tip and gear ratios)."""
    return jtfdi.from_urdf(
        robot.urdf_path,
        tip=robot.tip,
        rotor_inertia=np.asarray(J) / robot.gear_ratio**2,
        gear_ratio=robot.gear_ratio,
        name=robot.name,
    )


def blank_mask(log: jtfdi.Log, rows: int = BLANK_ROWS) -> np.ndarray:
    """(T, n) True on the samples of a joint not to test: its stale or skipped samples and `rows` after.

    A stale sample is a repeated actuator packet (position, velocity and motor torque equal
    to the previous row's, and the torque sensor too in `opti_traj_testing1`): the joint's
    data slip by one sample, the observer's residual jumps by about `|qd| dt` and recovers
    within a few observer time constants. Only that joint's column is blanked, from the
    flagged row on (a real-time detector knows a packet is repeated when it arrives); the
    observer runs through. A skipped sample (a double step) is the slip undone.
    """
    events = np.asarray(log.extra["stale_sample"]) != 0
    out = np.zeros_like(events)
    for k, i in zip(*np.nonzero(events), strict=True):
        out[k : k + rows + 1, i] = True
    return out


def missing_tau_J(log: jtfdi.Log) -> np.ndarray:
    """(n,) True on the joints whose `tau_J` the reader found missing (all zero)."""
    names = set(log.metadata.get("missing_channels", {}).get("tau_J", []))
    return np.array([name in names for name in log.joint_names])


def unmodelled_torque(robot: jtfdi.Robot, fit: Identification, log: jtfdi.Log) -> np.ndarray:
    """(T, n) `tau_m - tau_J - J d/dt(T qd) - f_fric(qd)` under `fit` [N m], NaN where not used.

    Not used: the reader's stale mask (`extra["stale"]`, the rows `identify` leaves out),
    the filter edges and joints without a `tau_J`.
    """
    r = np.array(fit.residual(robot, log), dtype=float)
    r[np.asarray(log.extra["stale"]) != 0] = np.nan
    r[:EDGE_ROWS] = np.nan
    r[len(log) - EDGE_ROWS :] = np.nan
    r[:, missing_tau_J(log)] = np.nan
    return r


@dataclass(frozen=True)
class DetectionFold:
    """One fold of the detection study: identify on `train_logs`, score on `test_log`.

    Attributes:
        test: label of the scoring data (rows and times of `opti_traj_testing1`).
        train: labels of the identification data.
        fit: the friction model identified on `train_logs` (with the robot's J).
        train_logs: the identification logs.
        test_log: the scoring log (never used by `fit`, `alpha` or the noise bounds).
        alpha: the detector's velocity bound [rad/s].
        noise: `{name: (n,) bound}` of the unmodelled torque, from the identification data
            only [N m]: "max" (largest |unmodelled_torque|), "p99.9" (its 99.9th percentile),
            "tuned" (scaled so that the detector's largest |q_tilde| / threshold on the
            identification logs is 1 / TUNED_MARGIN).
        noise_where: (n,) label of the identification log holding the largest value.
        ratio: `{name: (n,)}` largest |q_tilde| / threshold of the detector with that bound
            on the identification logs (tested samples only).
        lag: (n,) rows by which each joint's tau_J was re-paired (`repaired_tau_J`); () none.
    """

    test: str
    train: tuple[str, ...]
    fit: Identification
    train_logs: tuple[jtfdi.Log, ...]
    test_log: jtfdi.Log
    alpha: float
    noise: Mapping[str, np.ndarray]
    noise_where: tuple[str, ...]
    ratio: Mapping[str, np.ndarray]
    lag: tuple[int, ...] = ()


def detector_options(fold: DetectionFold, bound: str) -> dict[str, Any]:
    """Options of `jtfdi.diagnose` for a fold and a noise bound: cascade thresholds, designed gains,
    friction at the measured velocity."""
    return {
        "friction": fold.fit.friction,
        "friction_velocity": "measured",
        "noise_bound": np.asarray(fold.noise[bound], dtype=float),
        "alpha": fold.alpha,
        "sample_period": SAMPLE_PERIOD,
        "thresholds": "cascade",
    }


def diagnose_log(
    robot: jtfdi.Robot, log: jtfdi.Log, options: Mapping[str, Any], *, blank: bool = True
) -> jtfdi.Diagnosis:
    """`jtfdi.diagnose` with the stale samples blanked (`blank_mask`, unless `blank` is False).

    A log with a missing `tau_J` (RunTrajectory1, joint 1) runs every row with the missing
    reading at 0 and never tests the missing joints: the missing torque reaches a later
    row i only through `T_i1` (|T_i1| <= 1/N = 0.01, and 0 for joint 2, whose axis is
    perpendicular to joint 1's), so its rows 2-7 serve as identification data, never scored.
    """
    exclude = blank_mask(log) if blank else np.zeros((len(log), log.n), dtype=bool)
    missing = missing_tau_J(log)
    extra: dict[str, Any] = {}
    if missing.any():
        exclude = exclude | missing[None, :]
        extra["monitored"] = log.n
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.diagnose(robot, log, exclude=exclude, **options, **extra)


def max_ratio(d: jtfdi.Diagnosis) -> np.ndarray:
    """(n,) largest |residual| / threshold over the tested samples (0 where none is tested)."""
    tested = np.isfinite(d.threshold)
    return np.where(tested, d.ratio, 0.0).max(axis=0)


def _label(log: jtfdi.Log, name: str) -> str:
    rows = log.metadata.get("rows")
    if rows is None:
        return f"`{name}`"
    return f"`{name}` rows {rows[0]}-{rows[1] - 1} ({log.t[0]:.2f}-{log.t[-1]:.2f} s)"


def opti_parts(logs: Mapping[str, jtfdi.Log], parts: int = PARTS) -> list[jtfdi.Log]:
    """`opti_traj_testing1` in `parts` consecutive pieces of (nearly) equal length."""
    opti = logs[SENSOR_FILES[0]]
    cuts = np.linspace(0, len(opti), parts + 1).round().astype(int)
    return [log_rows(opti, int(a), int(b)) for a, b in itertools.pairwise(cuts)]


def _fold(
    robot: jtfdi.Robot,
    train_logs: tuple[jtfdi.Log, ...],
    train: tuple[str, ...],
    test_log: jtfdi.Log,
    test: str,
    lag: tuple[int, ...] = (),
) -> DetectionFold:
    """A fold: the friction, velocity bound and noise bounds from `train_logs` only."""
    fit = jtfdi.identify(robot, list(train_logs), min_speed=MIN_SPEED)
    alpha = ALPHA_MARGIN * max(float(np.max(np.linalg.norm(np.asarray(lg.qd), axis=1))) for lg in train_logs)
    residuals = [np.abs(unmodelled_torque(robot, fit, lg)) for lg in train_logs]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # joint 1 of RunTrajectory1: all NaN
        peaks = np.nan_to_num(np.array([np.nanmax(r, axis=0) for r in residuals]), nan=0.0)
        p999 = np.nanpercentile(np.vstack(residuals), 99.9, axis=0)
    noise = {"max": peaks.max(axis=0), "p99.9": p999}
    fold = DetectionFold(
        test=test,
        train=train,
        fit=fit,
        train_logs=train_logs,
        test_log=test_log,
        alpha=alpha,
        noise=noise,
        noise_where=tuple(train[int(i)] for i in np.argmax(peaks, axis=0)),
        ratio={},
        lag=lag,
    )
    ratio = {name: _train_ratio(robot, fold, name) for name in noise}
    # The settled threshold is linear in c_n + c_d (c_d from the gains and alpha): scale c_n
    # so that c_n + c_d becomes TUNED_MARGIN * ratio * (c_max + c_d).
    constants = jtfdi.design(robot, SAMPLE_PERIOD, noise_bound=noise["max"], alpha=alpha).constants
    c_d = np.asarray(constants.sample_torque_bound, dtype=float)
    noise = {**noise, "tuned": np.maximum(TUNED_MARGIN * ratio["max"] * (noise["max"] + c_d) - c_d, 0.0)}
    fold = dataclasses.replace(fold, noise=noise)
    ratio["tuned"] = _train_ratio(robot, fold, "tuned")
    return dataclasses.replace(fold, ratio=ratio)


def detection_folds(
    folder: str | Path, robot: jtfdi.Robot | None = None, parts: int = PARTS
) -> list[DetectionFold]:
    """The folds: each part of `opti_traj_testing1` scored, identified on the others and RunTrajectory1.

    `RunTrajectory1` has no joint-1 torque sensor: with the lower-triangular `T`, no joint
    of it can be monitored (`jtfdi.diagnose` refuses it), so it is never scored and always
    identification data. The scoring is therefore a time split inside one file.
    """
    robot = jtfdi.load("gen3") if robot is None else robot
    logs = load_recordings(folder)
    pieces = opti_parts(logs, parts)
    out = []
    for k, test in enumerate(pieces):
        train_logs = (logs[SENSOR_FILES[1]], *(p for j, p in enumerate(pieces) if j != k))
        names = (SENSOR_FILES[1], *([SENSOR_FILES[0]] * (parts - 1)))
        train = tuple(_label(lg, name) for lg, name in zip(train_logs, names, strict=True))
        out.append(_fold(robot, train_logs, train, test, _label(test, SENSOR_FILES[0])))
    return out


#: Delays of the tau_J reading tried for the TorqueSm lag [rows] (`tau_J_lags`).
LAG_SHIFTS = (0, 3, 6, 9)


def repaired_tau_J(log: jtfdi.Log, lag: Sequence[int]) -> jtfdi.Log:
    """The log with joint i's `tau_J` of each row replaced by the one read `lag[i]` rows later.

    `TorqueSm` lags `TorqueCur` by 5-9 ms on joints 1-4 and 1-5 ms on 5-7 (notes): this
    pairs them again, at the price of a detector that waits `max(lag)` samples for its
    torque readings. The last `max(lag)` rows are dropped.
    """
    m = int(max(lag, default=0))
    if m == 0:
        return log
    T = len(log)
    tau_J = np.asarray(log.tau_J)
    shifted = np.stack([tau_J[s : T - m + s, i] for i, s in enumerate(lag)], axis=1)
    return dataclasses.replace(log_rows(log, 0, T - m), tau_J=shifted)


def tau_J_lags(
    robot: jtfdi.Robot, fold: DetectionFold, shifts: Sequence[int] = LAG_SHIFTS
) -> tuple[tuple[int, ...], np.ndarray]:
    """The delay of each joint's tau_J reading that gives the smallest `max` bound on the fold's
    identification data (re-identified at each delay), and those bounds.

    Returns:
        `(lag, bounds)`: (n,) chosen delays [rows] and (len(shifts), n) `max` bounds [N m].
    """
    bounds = []
    for s in shifts:
        logs = tuple(repaired_tau_J(lg, [s] * robot.n) for lg in fold.train_logs)
        fit = jtfdi.identify(robot, list(logs), min_speed=MIN_SPEED)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            peaks = np.nanmax(np.vstack([np.abs(unmodelled_torque(robot, fit, lg)) for lg in logs]), axis=0)
        bounds.append(peaks)
    table = np.array(bounds)
    return tuple(int(shifts[i]) for i in np.argmin(table, axis=0)), table


def lag_compensated(robot: jtfdi.Robot, fold: DetectionFold) -> DetectionFold:
    """The fold re-made with each joint's tau_J re-paired by its `tau_J_lags` delay (train and test)."""
    lag, _ = tau_J_lags(robot, fold)
    train_logs = tuple(repaired_tau_J(lg, lag) for lg in fold.train_logs)
    return _fold(robot, train_logs, fold.train, repaired_tau_J(fold.test_log, lag), fold.test, lag)


def _train_ratio(robot: jtfdi.Robot, fold: DetectionFold, bound: str) -> np.ndarray:
    options = detector_options(fold, bound)
    return np.max([max_ratio(diagnose_log(robot, lg, options)) for lg in fold.train_logs], axis=0)


@dataclass(frozen=True)
class Case:
    """One semi-synthetic fault: a step on the logged `tau_m` of `joint` from `t0`.

    Attributes:
        fold: index of the fold.
        joint: 0-based joint.
        amplitude: step added to `tau_m` [N m] (signed).
        t0: onset [s].
        detected: an event within WINDOW after t0.
        isolated: the lowest joint with an event within the window, the episode rule of
            `jtfdi.detection.events` applied to the window (None: no event). A whole episode
            would also take alarms long after the window: the step lasts to the log's end.
        delay: from t0 to the first event on `joint` within the window [s] (NaN: none).
    """

    fold: int
    joint: int
    amplitude: float
    t0: float
    detected: bool
    isolated: int | None
    delay: float

    @property
    def works(self) -> bool:
        """Detected and isolated to the right joint within the window."""
        return self.detected and self.isolated == self.joint


def run_case(
    robot: jtfdi.Robot,
    fold: DetectionFold,
    bound: str,
    joint: int,
    amplitude: float,
    t0: float,
    index: int = 0,
) -> Case:
    """Inject a step into the fold's scoring log, diagnose it, score detection, isolation and delay.

    Args:
        robot: the robot.
        fold: the fold.
        bound: which noise bound of the fold (`BOUNDS`).
        joint: 0-based joint.
        amplitude: the step [N m].
        t0: onset, seconds after the start of the scoring log.
        index: the fold's index (recorded in the case).
    """
    log = fold.test_log
    onset = float(log.t[0]) + t0
    d = diagnose_log(robot, inject_step(log, joint, amplitude, onset), detector_options(fold, bound))
    inside = (onset - 1e-9, onset + WINDOW)
    events = [e for e in d.events if inside[0] <= e.t <= inside[1]]
    own = [e.t for e in events if e.joint == joint]
    return Case(
        fold=index,
        joint=joint,
        amplitude=float(amplitude),
        t0=onset,
        detected=bool(events),
        isolated=min(e.joint for e in events) if events else None,
        delay=(own[0] - onset) if own else math.nan,
    )


def cases(
    robot: jtfdi.Robot, folds: Sequence[DetectionFold], bound: str, joint: int, amplitude: float
) -> Iterator[Case]:
    """Every fold, onset (ONSETS) and sign of a step of `amplitude` on `joint`, one at a time."""
    for k, fold in enumerate(folds):
        for t0 in ONSETS:
            for sign in (1.0, -1.0):
                yield run_case(robot, fold, bound, joint, sign * amplitude, t0, k)


def smallest_amplitude(
    robot: jtfdi.Robot,
    folds: Sequence[DetectionFold],
    bound: str,
    joint: int,
    lo: float,
    hi: float,
    rel: float = 0.02,
) -> float:
    """Smallest A in (lo, hi] (to `rel` of it) at which every case of `cases` works, by bisection.

    `lo` must fail and `hi` work (the grid of `detection_section` gives them). It assumes
    that a working A keeps working above it; the grid checks that.
    """
    while hi - lo > rel * hi:
        mid = 0.5 * (lo + hi)
        if all(c.works for c in cases(robot, folds, bound, joint, mid)):
            hi = mid
        else:
            lo = mid
    return hi


# ----------------------------------------------------------------------------- report
def _fmt(x: float, digits: int = 2) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def _fold_table(r: Rotation) -> list[str]:
    rows = [
        f"**Fit on `{r.train}`, score on `{r.test}`** (RMS / 99.9th percentile of |.|, N m):",
        "",
        "| joint | samples | before | after (robot J) | after (J fitted) | after, directions seen in fit "
        "| after, stale rows kept |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(r.score_fixed.joint_names):
        a, b, s, g = r.score_fixed, r.score_fitted, r.score_seen, r.score_stale
        if not r.fixed.joints_fitted[i]:
            before = f"{_fmt(a.rms_before[i])} / {_fmt(a.p999_before[i])}"
            rows.append(
                f"| {name} | {a.samples[i]} | {before} | not fitted (no tau_J in `{r.train}`) | | | |"
            )
            continue
        if a.samples[i] == 0:
            rows.append(f"| {name} | 0 | no tau_J in `{r.test}` | | | | |")
            continue
        rows.append(
            f"| {name} | {a.samples[i]} | {_fmt(a.rms_before[i])} / {_fmt(a.p999_before[i])} "
            f"| {_fmt(a.rms_after[i])} / {_fmt(a.p999_after[i])} "
            f"| {_fmt(b.rms_after[i])} / {_fmt(b.p999_after[i])} "
            f"| {_fmt(s.rms_after[i])} / {_fmt(s.p999_after[i])} ({s.samples[i]}) "
            f"| {_fmt(g.rms_after[i])} / {_fmt(g.p999_after[i])} |"
        )
    notes = sorted(set(r.fixed.notes))
    if notes:
        rows += ["", "Fit notes: " + "; ".join(notes) + "."]
    return rows


def _parameter_table(fit: Identification) -> list[str]:
    rows = [
        "| joint | L+ [N m] | L- [N m] | Fv [N m s/rad] | J [kg m^2] | N_eff "
        "| fit RMS before / after [N m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(fit.joint_names):
        cells = []
        for k in (0, 1, 2, 4):
            if fit.fitted[i, k]:
                cells.append(f"{fit.estimate[i, k]:.3g} ± {fit.std[i, k]:.2g}")
            else:
                cells.append("not identified")
        rows.append(
            f"| {name} | {' | '.join(cells)} | {fit.effective_samples[i]:.0f} "
            f"| {_fmt(fit.fit.rms_before[i])} / {_fmt(fit.fit.rms_after[i])} |"
        )
    return rows


def section(folder: str | Path) -> str:
    """The markdown section: both folds, then the parameters fitted on both recordings."""
    robot = jtfdi.load("gen3")
    folds = rotations(folder, robot)
    logs = load_recordings(folder)
    both = jtfdi.identify(robot, list(logs.values()), min_speed=MIN_SPEED, inertia=True)
    settings = folds[0].fixed.settings
    # |J d/dt(T qd)| with the robot's J on the samples a fit uses (moving, outside the masks).
    term = []
    for r in folds:
        t = inertia_term(robot, r.fixed, r.test_log)
        t[np.abs(np.asarray(r.test_log.qd)) < MIN_SPEED] = np.nan
        term.append(t)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # joint 1 of RunTrajectory1: all NaN
        j_p999 = np.nanpercentile(np.vstack(term), 99.9, axis=0)
        j_max = np.nanmax(np.vstack(term), axis=0)
    lines = [
        "## Real data: Kinova Gen3, friction on the rotor side",
        "",
        f"Recordings in `{folder}` with a joint torque sensor (`TorqueSm`): `{SENSOR_FILES[0]}` "
        f"(all joints) and `{SENSOR_FILES[1]}` (joints 2-7). The other eight have no measured tau_J "
        "(all-zero `TorqueSm`) and are not used. Two folds: fit on one, score on the other.",
        "",
        "Model: `tau_m - tau_J = J d/dt(T qd) + L+ s+(v) + L- s-(v) + Fv v`, `s± = (1 ± tanh(v/0.01))/2` "
        f"(no Stribeck term: not identified on these data). Derivatives: {settings['derivative']}; "
        f"velocity: the measured `qd`. Samples used: `|qd_i| >= {MIN_SPEED}` rad/s, not in the stale mask "
        "(2 rows before to 15 after a stale or skipped sample), not within 15 rows of an end. "
        "'Robot J' is `jtfdi.load('gen3')`'s J, itself identified from both recordings (below), so that "
        "column is not strictly out of sample for J (|J d/dt(T qd)| on the samples used, 99.9th "
        "percentile / largest: "
        + ", ".join(f"{a:.2f} / {b:.2f}" for a, b in zip(j_p999, j_max, strict=True))
        + " N m per joint); "
        "'J fitted' fits J on the training file only. A direction of motion absent from the training "
        "file gets its level by symmetry (`L- = -L+`); the column 'directions seen' scores only the "
        "samples whose direction was identified (their count in brackets).",
        "",
    ]
    for r in folds:
        lines += [*_fold_table(r), ""]
    lines += [
        "**Parameters fitted on both recordings together** (J fitted; ± are standard errors from "
        "`sigma^2 (X^T X)^-1` times the residual's integrated autocorrelation time, N_eff = N / tau):",
        "",
        *_parameter_table(both),
        "",
    ]
    if both.notes:
        lines += ["Notes: " + "; ".join(both.notes) + ".", ""]
    return "\n".join(lines)


def _events_text(d: jtfdi.Diagnosis) -> str:
    if not d.events:
        return "none"
    return ", ".join(f"{e.joint_name} at {e.t:.3f} s" for e in d.events)


def _ratios_text(r: np.ndarray) -> str:
    return " / ".join(f"{x:.2f}" for x in r)


@dataclass(frozen=True)
class GridRow:
    """The cases of one joint and amplitude (`cases`): counts and delays."""

    joint: int
    amplitude: float
    cases: tuple[Case, ...]

    @property
    def detected(self) -> int:
        """Cases detected within the window."""
        return sum(c.detected for c in self.cases)

    @property
    def works(self) -> int:
        """Cases detected and isolated to the right joint."""
        return sum(c.works for c in self.cases)

    @property
    def wrong(self) -> list[int]:
        """Joints that some case was wrongly isolated to."""
        return sorted({c.isolated for c in self.cases if c.isolated is not None and c.isolated != c.joint})

    @property
    def delays(self) -> np.ndarray:
        """(detected,) delays of the cases with an event on the right joint [s]."""
        return np.array([c.delay for c in self.cases if math.isfinite(c.delay)])


def _grid(
    robot: jtfdi.Robot, folds: Sequence[DetectionFold], bound: str, joint: int, shares: Sequence[float]
) -> list[GridRow]:
    rated = float(robot.limits.effort[joint])
    return [GridRow(joint, s * rated, tuple(cases(robot, folds, bound, joint, s * rated))) for s in shares]


def _smallest_from_grid(
    robot: jtfdi.Robot, folds: Sequence[DetectionFold], bound: str, rows: list[GridRow]
) -> tuple[float, bool]:
    """(smallest working A, monotone on the grid): bisection between the grid's last failure and
    the first grid value from which every larger one works (inf if the largest fails)."""
    ok = [r.works == len(r.cases) for r in rows]
    if not ok[-1]:
        return math.inf, True
    first = len(ok) - 1
    while first > 0 and ok[first - 1]:
        first -= 1
    monotone = not any(ok[:first])
    lo = rows[first - 1].amplitude if first > 0 else 0.0
    a = smallest_amplitude(robot, folds, bound, rows[0].joint, lo, rows[first].amplitude)
    return a, monotone


def _delay_text(d: np.ndarray) -> str:
    return "–" if d.size == 0 else f"{1e3 * np.median(d):.0f} / {1e3 * np.max(d):.0f}"


def detection_section(folder: str | Path) -> str:
    """The markdown section on fault detection with the identified friction (issue 13).

    Every number is computed here from the recordings in `folder` (about 90 s on two
    cores): the folds (`detection_folds`), the false alarms on the untouched scoring parts,
    and the semi-synthetic steps (`cases`) on a grid of amplitudes, with the smallest
    amplitude that works found by bisection (`smallest_amplitude`).
    """
    robot = jtfdi.load("gen3")
    n = robot.n
    names = robot.joint_names
    rated = np.asarray(robot.limits.effort, dtype=float)
    logs = load_recordings(folder)
    folds = detection_folds(folder, robot)
    halves = detection_folds(folder, robot, parts=2)
    first = folds[0]
    design = jtfdi.design(robot, SAMPLE_PERIOD, noise_bound=first.noise["max"], alpha=first.alpha)
    try:
        jtfdi.diagnose(robot, logs[SENSOR_FILES[1]], noise_bound=1.0)
        run_message = "(no error)"
    except jtfdi.LogError as err:
        run_message = str(err)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", jtfdi.ModelWarning)
            jtfdi.calibrate(robot, list(first.train_logs[1:]), noise_bound=first.noise["max"])
        calibration_message = "(no error)"
    except jtfdi.CalibrationError as err:
        calibration_message = str(err)
    try:
        jtfdi.design(
            robot,
            SAMPLE_PERIOD,
            noise_bound=first.noise["max"],
            alpha=first.alpha,
            friction_lipschitz=first.fit.friction.lipschitz,
        )
        gain_message = "(no error)"
    except jtfdi.GainError as err:
        gain_message = str(err)
    blanked = [blank_mask(f.test_log).mean() for f in folds]
    half_runs = [diagnose_log(robot, f.test_log, detector_options(f, "max")) for f in halves]
    half_ratios = [max_ratio(d) for d in half_runs]
    third_ratios = [max_ratio(diagnose_log(robot, f.test_log, detector_options(f, "max"))) for f in folds]
    opti = logs[SENSOR_FILES[0]]
    turns = reversals(opti)
    turning = [i for i in range(n) if turns[i]]
    one_way = [names[i] for i in range(n) if not turns[i]]
    turn_rows = [r for i in turning for r in turns[i]]
    # Which direction of joint 1 each half is scored in, and whether its identification saw it.
    half_dirs = []
    for f in halves:
        qd1 = np.asarray(f.test_log.qd)[:, 0]
        sides = [k for k, on in enumerate((qd1 >= MIN_SPEED, qd1 <= -MIN_SPEED)) if on.any()]
        half_dirs.append(all(not f.fit.fitted[0, k] for k in sides))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        every = [(f, lg) for f in folds for lg in (*f.train_logs, f.test_log)]
        j_term = np.nanmax([np.nanmax(inertia_term(robot, f.fit, lg), axis=0) for f, lg in every], axis=0)
    # J fitted per fold (on its identification data only) instead of the robot's J.
    j_moves, j_ratio_moves = [], []
    for f in folds:
        fit_J = jtfdi.identify(robot, list(f.train_logs), min_speed=MIN_SPEED, inertia=True).J
        robot_J = with_inertia(robot, fit_J)
        g = _fold(robot_J, f.train_logs, f.train, f.test_log, f.test)
        j_moves.append(np.abs(g.noise["max"] - f.noise["max"]))
        own = max_ratio(diagnose_log(robot_J, g.test_log, detector_options(g, "max")))
        plain = max_ratio(diagnose_log(robot, f.test_log, detector_options(f, "max")))
        j_ratio_moves.append(np.abs(own - plain))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        dropped = [
            max_ratio(jtfdi.diagnose(robot, drop_stale_rows(f.test_log), **detector_options(f, "max")))
            for f in folds
        ]
    drop_worst = [int(np.argmax(r)) for r in dropped]
    reader_mask = [float(np.mean(np.asarray(f.test_log.extra["stale"]) != 0)) for f in folds]
    lag, lag_bounds = tau_J_lags(robot, first)
    lag_gain = 1.0 - lag_bounds.min(axis=0) / lag_bounds[0]
    lines = [
        "## Real data: Kinova Gen3, fault detection on the rotor side",
        "",
        "**Rotation.** Only two recordings have a joint torque sensor. `RunTrajectory1` lacks joint "
        "1's, and with the lower-triangular `T` every row of the observer needs it: "
        f'`jtfdi.diagnose` refuses the file ("{run_message}"). So `RunTrajectory1` can only serve '
        f"identification, and **the scoring is a time split inside one file**: `{SENSOR_FILES[0]}` "
        f"is cut into {PARTS} consecutive parts; each is scored with everything identified on "
        f"`{SENSOR_FILES[1]}` and the other {PARTS - 1} parts (friction, noise bounds, velocity bound), "
        "never on the scoring part. Three parts, not two halves: "
        f"{', '.join(names[i] for i in turning)} reverse once, near the middle (rows "
        f"{min(turn_rows)}-{max(turn_rows)} of {len(opti)}), and {', '.join(one_way) or 'none'} move in one "
        "direction only; so a half is scored in a direction of motion that the other "
        "half never has, and its friction level is only extrapolated by symmetry (`L- = -L+`); with "
        "thirds the parts before and after the scoring part cover both directions. Measured with the "
        "`max` bound below: with halves the untouched halves raise "
        + "; ".join(f"{f.test}: {_events_text(d)}" for f, d in zip(halves, half_runs, strict=True))
        + ", but joint 1 reaches "
        + " / ".join(f"{r[0]:.2f}" for r in half_ratios)
        + " of its threshold in the two halves (each scored in "
        + " / ".join(
            "a direction its identification data lack" if u else "an identified direction" for u in half_dirs
        )
        + f"), against at most {max(r[0] for r in third_ratios):.2f} with thirds.",
        "",
        "**Settings.**",
        "",
        "| setting | value | why |",
        "|---|---|---|",
        f"| model | `jtfdi.load('gen3')` (J = {', '.join(f'{x:.3g}' for x in robot.J)} kg m^2, N = 100 "
        "assumed) | J was identified from both sensor recordings, so it has seen the scoring parts; "
        "|J d/dt(T qd)| reaches "
        + ", ".join(f"{x:.2f}" for x in j_term)
        + " N m here (outside the reader's stale mask), and J fitted per fold (identification data "
        f"only) instead moves the `max` bounds by at most {np.max(j_moves):.2f} N m and the largest "
        f"ratios on the scoring parts by at most {np.max(j_ratio_moves):.3f} |",
        f'| friction | `jtfdi.identify` per fold, `min_speed={MIN_SPEED}`; `friction_velocity="measured"` '
        "(the `Velocity` column) | at the estimated velocity the smoothing 0.01 rad/s gives Lip/J up "
        f'to {np.max(first.fit.friction.lipschitz / robot.J):.0f} 1/s; `jtfdi.design`: "{gain_message}" |',
        f"| gains | `jtfdi.design` for dt = {SAMPLE_PERIOD * 1e3:g} ms: k = L = {design.k:g} 1/s "
        f"(limit: {design.limit}) | the rule of `jtfdi.design`; k dt <= 0.1 binds, c_d,i = "
        f"{', '.join(f'{x:.2f}' for x in np.atleast_1d(design.constants.sample_torque_bound))} N m |",
        f"| velocity bound | alpha = {ALPHA_MARGIN} x the largest ‖qd‖ of the identification data "
        f"= {first.alpha:.2f} rad/s | the scoring parts stay below it "
        f"({max(float(np.max(np.linalg.norm(np.asarray(f.test_log.qd), axis=1))) for f in folds):.2f}) |",
        '| thresholds | guaranteed cascade thresholds (`thresholds="cascade"`), per-joint `noise_bound` | '
        f"`jtfdi.calibrate` cannot run on {len(logs[SENSOR_FILES[0]]) / 1e3:.1f} + "
        f'{len(logs[SENSOR_FILES[1]]) / 1e3:.1f} s of data: "{calibration_message}" |',
        f"| stale samples | kept; each joint's residual is not tested on its own stale or skipped sample "
        f"and the {BLANK_ROWS} rows after it (`diagnose(..., exclude=)`; "
        f"{100 * min(blanked):.0f}-{100 * max(blanked):.0f} % of the scoring samples); the observer runs "
        "through | a stale row repeats the joint's packet (position, velocity, motor torque; in `opti` the "
        "torque sensor too): "
        "its data slip by one sample and q_tilde jumps by about |qd| dt, up to a threshold, then "
        "recovers (the rows 'stale samples tested' below). Dropping the rows with a stale or skipped "
        "sample instead leaves the slip (largest ratio per part: "
        + "; ".join(f"{names[j]} {r[j]:.2f}" for r, j in zip(dropped, drop_worst, strict=True))
        + "), and the reader's mask (any joint, 2 before to 15 after) covers "
        f"{100 * min(reader_mask):.0f}-{100 * max(reader_mask):.0f} % of the rows |",
        '| timing | `torque_timing="after"`, no compensation of the TorqueSm lag (5-9 ms) | '
        "pairing each row with the tau_J read s rows later (a detector delayed by s ms) and "
        "re-identifying lowers the first fold's `max` bound by "
        + ", ".join(f"{100 * x:.0f}" for x in lag_gain)
        + " % per joint at its best s, a different s per joint (table below); the re-paired "
        "detector is compared as a variant |",
        f"| faults | `inject_step`: a step of ±A on the logged `tau_m` of one joint at "
        f"{', '.join(f'{x:g}' for x in ONSETS)} s into each scoring part; "
        f"{len(ONSETS) * 2 * len(folds)} cases per joint and A | "
        f"detected: an event within {WINDOW:g} s; isolated: the lowest joint with an event in that "
        "window is the faulty one; delay: onset to the first event on that joint |",
        "",
        "**Noise bounds** [N m], per fold (scoring part 1 / 2 / 3), from the identification data only: "
        "`max` is the largest |tau_m - tau_J - J d/dt(T qd) - f_fric(qd)| on the identification samples "
        "(outside the reader's stale mask and the filter edges; the bound the guarantee asks for), "
        "`p99.9` its 99.9th percentile, `tuned` the bound that puts the detector's largest "
        f"|q_tilde| / threshold on the identification data at 1/{TUNED_MARGIN:g}. 'ratio' is that "
        "largest |q_tilde| / threshold on the identification data with the `max` bound: the observer "
        "filters the residual, so it sits well below 1.",
        "",
        "| joint | rated | max | largest in | p99.9 | tuned | ratio (max) "
        "| guaranteed min. detectable (max) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    min_det = [
        jtfdi.design(robot, SAMPLE_PERIOD, noise_bound=f.noise["max"], alpha=f.alpha).constants.min_detectable
        for f in folds
    ]
    for i in range(n):
        where = sorted({f.noise_where[i].split(" ")[0] for f in folds})
        lines.append(
            f"| {names[i]} | {rated[i]:g} | {_ratios_text(np.array([f.noise['max'][i] for f in folds]))} "
            f"| {', '.join(where)} "
            f"| {_ratios_text(np.array([f.noise['p99.9'][i] for f in folds]))} "
            f"| {_ratios_text(np.array([f.noise['tuned'][i] for f in folds]))} "
            f"| {_ratios_text(np.array([f.ratio['max'][i] for f in folds]))} "
            f"| {_ratios_text(np.array([m[i] for m in min_det]))} |"
        )
    lagged = [lag_compensated(robot, f) for f in folds]
    # (label, folds, bound): the detectors compared; the first is the main one.
    variants = [
        ("max", folds, "max"),
        ("p99.9", folds, "p99.9"),
        ("tuned", folds, "tuned"),
        ("max, tau_J re-paired", lagged, "max"),
    ]
    lines += [
        "",
        "**TorqueSm lag.** The `max` bound [N m] of the first fold's identification data, re-identified "
        "with each row paired with the tau_J read s rows later; each fold takes, per joint, the s with "
        "the smallest bound (first fold: "
        + ", ".join(f"{names[i]} {lag[i]}" for i in range(n))
        + " rows; all folds: "
        + "; ".join(" / ".join(str(x) for x in f.lag) for f in lagged)
        + "). A detector that does this waits for the latest of those readings: its delays grow by "
        f"up to {max(max(f.lag) for f in lagged)} ms (not included below).",
        "",
        "| tau_J read later by | " + " | ".join(names) + " |",
        "|---|" + "---|" * n,
        *(
            f"| {s_} rows | " + " | ".join(f"{x:.2f}" for x in row) + " |"
            for s_, row in zip(LAG_SHIFTS, lag_bounds, strict=True)
        ),
        "",
        "**False alarms on the untouched scoring parts** (goal 0), and the largest |q_tilde| / threshold "
        f"per joint ({' / '.join(names)}; above 1 is an alarm). `max` is the main detector; "
        "'stale samples tested' is it without the blanking:",
        "",
        "| scoring part | detector | events | largest ratio per joint |",
        "|---|---|---|---|",
    ]
    alarms = {label: 0 for label, _, _ in variants}
    for k, f in enumerate(folds):
        runs = [(label, fs[k], bound, True) for label, fs, bound in variants]
        runs.insert(1, ("max, stale samples tested", f, "max", False))
        for label, fold, bound, blank in runs:
            d = diagnose_log(robot, fold.test_log, detector_options(fold, bound), blank=blank)
            if blank:
                alarms[label] += len(d.events)
            lines.append(f"| {f.test} | {label} | {_events_text(d)} | {_ratios_text(max_ratio(d))} |")
    # A detector with false alarms has no valid smallest A: only its goal amplitude is run.
    grids = {
        label: [
            _grid(robot, fs, bound, i, GRID_SHARES if not alarms[label] else (GOAL_SHARE,)) for i in range(n)
        ]
        for label, fs, bound in variants
    }
    smallest = {
        label: [
            _smallest_from_grid(robot, fs, bound, rows) if not alarms[label] else (math.nan, True)
            for rows in grids[label]
        ]
        for label, fs, bound in variants
    }
    total = len(ONSETS) * 2 * len(folds)
    lines += [
        "",
        f"**Semi-synthetic steps, `max` detector**: per joint and amplitude, cases detected / isolated "
        f"to the right joint (of {total}), delay median / max [ms] of the detected ones, and the joints "
        "wrongly isolated to.",
        "",
        "| joint | A [N m] | A / rated | detected | isolated | delay [ms] | wrongly to |",
        "|---|---|---|---|---|---|---|",
    ]
    for i in range(n):
        for row in grids["max"][i]:
            lines.append(
                f"| {names[i]} | {row.amplitude:.2f} | {100 * row.amplitude / rated[i]:.1f} % "
                f"| {row.detected} | {row.works} | {_delay_text(row.delays)} "
                f"| {', '.join(names[j] for j in row.wrong) or '–'} |"
            )
    lines += [
        "",
        "**Smallest step isolated in every case** (bisection to 2 %, between the grid's last failure "
        "and the first grid value from which all larger ones work; 'never': not even at "
        f"{100 * GRID_SHARES[-1]:g} %), against the goal of {100 * GOAL_SHARE:g} % of the rated torque; "
        f"'at goal': cases isolated at the goal amplitude (of {total}). A detector with false alarms "
        "has no valid smallest A: its alarms fall into some windows and take the isolation.",
        "",
        "| joint | goal [N m] | "
        + " | ".join(f"`{label}`: smallest A [N m] | at goal" for label, _, _ in variants)
        + " |",
        "|---|---|" + "---|---|" * len(variants),
    ]
    for i in range(n):
        cells = []
        for label, _, _ in variants:
            a, monotone = smallest[label][i]
            if math.isnan(a):
                text = "not valid (false alarms)"
            elif math.isinf(a):
                text = "never"
            else:
                text = f"{a:.2f} ({100 * a / rated[i]:.1f} %)"
            if not monotone:
                text += ", not monotone on the grid"
            goal = GOAL_SHARE * rated[i]
            row = next(r for r in grids[label][i] if math.isclose(r.amplitude, goal))
            cells += [text, f"{row.works}"]
        lines.append(f"| {names[i]} | {GOAL_SHARE * rated[i]:.2f} | {' | '.join(cells)} |")
    lines.append("")
    for label, _, _ in variants:
        if alarms[label]:
            lines.append(
                f"- `{label}`: {alarms[label]} false alarm(s) on the untouched parts, so it fails goal 0 "
                "and its detections do not count."
            )
            continue
        met = [names[i] for i in range(n) if smallest[label][i][0] <= GOAL_SHARE * rated[i] * (1 + 1e-9)]
        lines.append(
            f"- `{label}`: no false alarm on the untouched parts; goal met on "
            f"{', '.join(met) if met else 'no joint'}."
        )
    scored = sum(float(f.test_log.t[-1] - f.test_log.t[0]) for f in folds)
    lines += [
        "",
        f"No false alarm here means none in {scored:.1f} s of scoring data, not a rate: "
        "`jtfdi.calibrate` finds far too little data for one (settings above), and every part comes from "
        "the same trajectory.",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--data",
        "--folder",
        dest="folder",
        default=os.environ.get("JTFDI_DATA"),
        help="folder of the Kinova Gen3 recordings, or its parent (default: $JTFDI_DATA)",
    )
    parser.add_argument("--only", choices=("friction", "detection"), help="print one section (default: both)")
    parser.add_argument("out", nargs="?", help="write the sections to this file instead of printing them")
    args = parser.parse_args(argv)
    if not args.folder:
        parser.error("no data: pass --data DIR or set JTFDI_DATA (the kinova-gen3 folder or its parent)")
    folder = Path(args.folder)
    if (folder / "kinova-gen3").is_dir():
        folder = folder / "kinova-gen3"
    missing = [name for name in SENSOR_FILES if not (folder / f"{name}.csv.gz").is_file()]
    if missing:
        parser.error(
            f"the Kinova Gen3 recordings {', '.join(missing)} are not in {folder} (`NAME.csv.gz`); "
            "pass --data with the data set of github.com/wissem01chiha/dynamic-identification"
        )
    parts = []
    if args.only in (None, "friction"):
        parts.append(section(folder))
    if args.only in (None, "detection"):
        parts.append(detection_section(folder))
    text = "\n".join(parts)
    if args.out:
        command = "python benchmarks/real_data_kinova.py" + (f" --only {args.only}" if args.only else "")
        header = f"<!-- Written by `{command} {args.out}` from {folder}; do not edit by hand. -->\n\n"
        Path(args.out).write_text(header + text, encoding="utf-8")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What every baseline shares: results, events, thresholds from a fault-free calibration run."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..._checks import positive
from ...exceptions import InputError, LogError
from ...io.log import check_log
from ...model.robot import Robot

#: Default margin of calibrated thresholds over the largest fault-free residual.
DEFAULT_MARGIN = 1.5
#: Threshold floor [N m]: a noise-free calibration must not give a zero threshold.
THRESHOLD_FLOOR = 1e-9


@dataclass(frozen=True)
class BaselineEvent:
    """First sample at which one joint's residual exceeds its threshold.

    Attributes:
        joint: 0-based joint index.
        joint_name: its name.
        t: time of the first crossing [s].
        ratio: |r_i| / threshold_i at that sample [-] (> 1).
    """

    joint: int
    joint_name: str
    t: float
    ratio: float


@dataclass(frozen=True)
class BaselineAlarm:
    """First sample at which any residual exceeds its threshold, and the joint it isolates.

    The isolated joint is the one with the largest |r_i| / threshold_i at that
    sample (each residual estimates its own joint's fault torque, `r_i ~ f_i`).

    Attributes:
        t: time of the alarm [s].
        joint: 0-based index of the isolated joint.
        joint_name: its name.
        ratio: (n,) |r| / threshold at the alarm sample [-].
    """

    t: float
    joint: int
    joint_name: str
    ratio: np.ndarray


@dataclass(frozen=True)
class BaselineResult:
    """Residuals, thresholds and events of one baseline on one log.

    Attributes:
        method: name of the baseline (`"momentum"`, `"direct"`).
        joint_names: (n,) joint names.
        t: (T,) sample times [s].
        residual: (T, n) residual, an estimate of the fault torque f [N m].
        threshold: (n,) constant per-joint thresholds [N m].
        blanking: residuals are not compared with thresholds before t[0] + blanking [s].
        events: first crossing of each joint that crosses, in time order.
        alarm: the first crossing of any joint, with the isolated joint, or None.
    """

    method: str
    joint_names: tuple[str, ...]
    t: np.ndarray
    residual: np.ndarray
    threshold: np.ndarray
    blanking: float
    events: tuple[BaselineEvent, ...]
    alarm: BaselineAlarm | None

    @property
    def ratio(self) -> np.ndarray:
        """(T, n) |residual| / threshold [-]; 0 inside the blanking interval."""
        out = np.abs(self.residual) / self.threshold
        out[self.t < self.t[0] + self.blanking] = 0.0
        return out

    @property
    def h(self) -> np.ndarray:
        """(T, n) bool, residual above its threshold (after the blanking interval)."""
        return self.ratio > 1.0

    @property
    def isolated_joint(self) -> int | None:
        """0-based index of the joint the first alarm isolates, or None without alarm."""
        return None if self.alarm is None else self.alarm.joint

    def alarm_after(self, t0: float) -> BaselineAlarm | None:
        """The first alarm at or after time `t0` [s] (e.g. a fault's onset), or None."""
        return first_alarm(self.t, self.ratio, self.joint_names, t0)


def first_alarm(
    t: np.ndarray, ratio: np.ndarray, joint_names: tuple[str, ...], t0: float = -math.inf
) -> BaselineAlarm | None:
    """First sample at or after `t0` where some ratio exceeds 1; isolates the largest ratio."""
    above = np.any(ratio > 1.0, axis=1) & (t >= t0)
    hits = np.flatnonzero(above)
    if not hits.size:
        return None
    k = int(hits[0])
    j = int(np.argmax(ratio[k]))
    return BaselineAlarm(t=float(t[k]), joint=j, joint_name=joint_names[j], ratio=ratio[k].copy())


def make_result(
    method: str,
    joint_names: tuple[str, ...],
    t: np.ndarray,
    residual: np.ndarray,
    threshold: np.ndarray,
    blanking: float,
) -> BaselineResult:
    """Build the result: events (first crossing per joint) and the first alarm."""
    ratio = np.abs(residual) / threshold
    ratio[t < t[0] + blanking] = 0.0
    events = []
    for i in range(ratio.shape[1]):
        hits = np.flatnonzero(ratio[:, i] > 1.0)
        if hits.size:
            k = int(hits[0])
            events.append(
                BaselineEvent(joint=i, joint_name=joint_names[i], t=float(t[k]), ratio=float(ratio[k, i]))
            )
    events.sort(key=lambda e: (e.t, e.joint))
    return BaselineResult(
        method=method,
        joint_names=joint_names,
        t=t,
        residual=residual,
        threshold=threshold,
        blanking=blanking,
        events=tuple(events),
        alarm=first_alarm(t, ratio, joint_names),
    )


def check_threshold(threshold: object, n: int) -> np.ndarray | None:
    """(n,) positive finite thresholds [N m] from a scalar or a sequence, or None."""
    if threshold is None:
        return None
    try:
        arr = np.asarray(threshold, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"`threshold` must be a number or ({n},) numbers [N m], got {threshold!r}") from err
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f"`threshold` must be a scalar or have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr) & (arr > 0)):
        raise InputError(f"`threshold` must be finite and > 0, got {arr}")
    return arr.copy()


def check_regular_log(robot: Robot, log: Any) -> tuple[np.ndarray, float]:
    """Check the log against the robot and return `(t, h)`; the baselines need a regular sampling.

    Raises:
        LogError: malformed log, joints of another robot, or irregular sampling.
    """
    if not isinstance(robot, Robot):
        raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
    check_log(robot, log)
    t = np.asarray(log.t, dtype=float)
    dts = np.diff(t)
    h = float(dts[0])
    if not np.all(np.abs(dts - h) <= 1e-9 * h):
        k = int(np.flatnonzero(np.abs(dts - h) > 1e-9 * h)[0])
        raise LogError(
            f"the baselines need a regularly sampled log; step {k} is {dts[k]!r} s, the first is {h!r} s"
        )
    return t, h


def calibrated_threshold(
    t: np.ndarray, residual: np.ndarray, blanking: float, margin: float, floor: float = THRESHOLD_FLOOR
) -> np.ndarray:
    """`margin` times the largest |residual_i| after the blanking interval of a fault-free run [N m]."""
    keep = t >= t[0] + blanking
    if not np.any(keep):
        raise LogError(
            f"calibration log of {t[-1] - t[0]:g} s is shorter than the blanking interval {blanking:g} s"
        )
    return np.maximum(margin * np.max(np.abs(residual[keep]), axis=0), floor)


class ThresholdedBaseline:
    """What the baselines share: thresholds from a fault-free log, and the run on a log.

    A subclass sets `method`, `robot`, `threshold` ((n,) or None), `blanking` [s]
    and implements `residual(log) -> (T, n)`.
    """

    method: str
    robot: Robot
    threshold: np.ndarray | None
    blanking: float

    def residual(self, log: Any) -> np.ndarray:  # pragma: no cover - abstract
        """(T, n) residual of a log [N m]."""
        raise NotImplementedError

    def calibrate(self, log: Any, margin: float = DEFAULT_MARGIN) -> np.ndarray:
        """Set the thresholds to `margin` times the largest |r_i| on a fault-free log.

        Returns:
            (n,) the thresholds [N m].
        """
        margin = positive(margin, "margin")
        t, _ = check_regular_log(self.robot, log)
        self.threshold = calibrated_threshold(t, self.residual(log), self.blanking, margin)
        return self.threshold.copy()

    def run(self, log: Any) -> BaselineResult:
        """Residual, thresholds, events and the isolated joint on a log.

        Raises:
            InputError: no thresholds (give `threshold` or call `calibrate` first).
            LogError: as `residual`.
        """
        if self.threshold is None:
            raise InputError(
                f"{type(self).__name__} has no thresholds: pass `threshold=` or call `calibrate(log)`"
            )
        r = self.residual(log)
        t = np.asarray(log.t, dtype=float).copy()
        return make_result(self.method, self.robot.joint_names, t, r, self.threshold.copy(), self.blanking)

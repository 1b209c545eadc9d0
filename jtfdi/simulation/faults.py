"""Additive faults, per joint, with onset time: step, ramp, intermittent, sine and custom.

An actuator fault (`kind="actuator"`) adds to the motor torque `tau_m`
(the `f` of eq. (1) and (5)); a sensor fault (`kind="sensor"`) adds to the
measured joint torque `tau_J` (bias, drift). All amplitudes are joint side
[N m]. A fault is active from `t0` (included) to `t1` (excluded); `t0` is
matched with a relative tolerance of 1e-12 so that a fault at `t0 = k dt`
starts on sample `k` despite rounding of `k * dt`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from .._checks import finite
from ..exceptions import InputError
from ..model.robot import Robot

FaultKind = Literal["actuator", "sensor"]
FAULT_KINDS: tuple[str, ...] = get_args(FaultKind)
JointRef = int | str

_ONSET_RTOL = 1e-12


def resolve_joint(robot: Robot, joint: object) -> int:
    """0-based index of `joint` (an index or a joint name) in `robot`'s chain.

    Raises:
        InputError: unknown name, index out of range or not an int/str.
    """
    names = robot.joint_names
    if isinstance(joint, str):
        if joint not in names:
            raise InputError(f"joint {joint!r} not in chain; joints are {', '.join(names)}")
        return names.index(joint)
    if isinstance(joint, (int, np.integer)) and not isinstance(joint, (bool, np.bool_)):
        if not 0 <= int(joint) < robot.n:
            raise InputError(
                f"joint index {int(joint)} out of range 0..{robot.n - 1}; joints are {', '.join(names)}"
            )
        return int(joint)
    raise InputError(f"`joint` must be a 0-based index or a joint name, got {joint!r}")


def _check_common(fault: Any) -> None:
    if not isinstance(fault.joint, (str, int, np.integer)) or isinstance(fault.joint, (bool, np.bool_)):
        raise InputError(f"`joint` must be a 0-based index or a joint name, got {fault.joint!r}")
    if fault.kind not in FAULT_KINDS:
        raise InputError(f"`kind` must be one of {', '.join(FAULT_KINDS)}; got {fault.kind!r}")
    finite(fault.t0, "t0")
    t1 = float(fault.t1)
    if math.isnan(t1) or t1 <= fault.t0:
        raise InputError(f"`t1` must be greater than `t0` = {fault.t0}, got {fault.t1}")


def _window(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Boolean mask of `t0 <= t < t1` (both ends with the tolerance of the module docstring)."""
    on = t >= t0 - _ONSET_RTOL * max(1.0, abs(t0))
    if math.isfinite(t1):
        on &= t < t1 - _ONSET_RTOL * max(1.0, abs(t1))
    return on


class _JointFault:
    """Shared behaviour of the single-joint faults (the dataclasses below)."""

    joint: JointRef
    t0: float
    t1: float
    kind: FaultKind

    def profile(self, t: np.ndarray) -> np.ndarray:
        """(K,) fault value at times `t` [N m], zero outside `[t0, t1)`."""
        raise NotImplementedError

    def signal(self, robot: Robot, t: np.ndarray) -> np.ndarray:
        """(K, n) fault vector at times `t` (K,) [s]: the profile on the resolved joint [N m]."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, robot.n))
        out[:, resolve_joint(robot, self.joint)] = self.profile(t.reshape(-1))
        return out

    def describe(self, robot: Robot) -> str:
        """One-line label, e.g. `"actuator StepFault on joint 1 (panda_joint2): ..."` (joint k (name))."""
        i = resolve_joint(robot, self.joint)
        params = ", ".join(f"{k}={v!r}" for k, v in self.parameters().items())
        return f"{self.kind} {type(self).__name__} on joint {i} ({robot.joint_names[i]}): {params}"

    def parameters(self) -> dict[str, float]:
        """The fault's numeric parameters (JSON-serialisable)."""
        skip = {"joint", "kind"}
        return {k: float(v) for k, v in vars(self).items() if k not in skip}

    def to_dict(self, robot: Robot) -> dict[str, Any]:
        """JSON-serialisable record: type, kind, joint index and name, parameters."""
        i = resolve_joint(robot, self.joint)
        return {
            "type": type(self).__name__,
            "kind": self.kind,
            "joint": i,
            "joint_name": robot.joint_names[i],
            **{k: (v if math.isfinite(v) else repr(v)) for k, v in self.parameters().items()},
        }


@dataclass(frozen=True)
class StepFault(_JointFault):
    """Constant fault `amplitude` from `t0`: `f_i(t) = amplitude` for `t0 <= t < t1`.

    Attributes:
        joint: 0-based joint index or joint name.
        amplitude: fault value [N m].
        t0: onset [s].
        t1: end [s] (default never).
        kind: `"actuator"` (adds to `tau_m`) or `"sensor"` (adds to measured `tau_J`).
    """

    joint: JointRef
    amplitude: float
    t0: float = 0.0
    t1: float = math.inf
    kind: FaultKind = field(default="actuator", kw_only=True)

    def __post_init__(self) -> None:
        _check_common(self)
        finite(self.amplitude, "amplitude")

    def profile(self, t: np.ndarray) -> np.ndarray:
        """(K,) `amplitude` inside `[t0, t1)`, 0 elsewhere [N m]."""
        return np.where(_window(t, self.t0, self.t1), float(self.amplitude), 0.0)


@dataclass(frozen=True)
class RampFault(_JointFault):
    """Incipient fault growing at `rate` from `t0`, saturating at `|f| = limit`.

    `f_i(t) = clip(rate (t - t0), -limit, limit)` for `t0 <= t < t1`.

    Attributes:
        joint: 0-based joint index or joint name.
        rate: growth rate [N m / s].
        t0: onset [s].
        limit: largest magnitude [N m] (default none).
        t1: end [s] (default never).
        kind: `"actuator"` or `"sensor"` (a sensor drift).
    """

    joint: JointRef
    rate: float
    t0: float = 0.0
    limit: float = math.inf
    t1: float = math.inf
    kind: FaultKind = field(default="actuator", kw_only=True)

    def __post_init__(self) -> None:
        _check_common(self)
        finite(self.rate, "rate")
        if math.isnan(float(self.limit)) or self.limit <= 0:
            raise InputError(f"`limit` must be positive, got {self.limit}")

    def profile(self, t: np.ndarray) -> np.ndarray:
        """(K,) ramp inside `[t0, t1)`, 0 elsewhere [N m]."""
        ramp = np.clip(self.rate * np.maximum(t - self.t0, 0.0), -self.limit, self.limit)
        return np.where(_window(t, self.t0, self.t1), ramp, 0.0)


@dataclass(frozen=True)
class IntermittentFault(_JointFault):
    """On/off fault: `amplitude` during the first `duty` fraction of each `period` after `t0`.

    Attributes:
        joint: 0-based joint index or joint name.
        amplitude: value while on [N m].
        t0: onset of the first on-phase [s].
        period: on/off period [s].
        duty: fraction of each period that is on, in (0, 1].
        t1: end [s] (default never).
        kind: `"actuator"` or `"sensor"`.
    """

    joint: JointRef
    amplitude: float
    t0: float = 0.0
    period: float = 1.0
    duty: float = 0.5
    t1: float = math.inf
    kind: FaultKind = field(default="actuator", kw_only=True)

    def __post_init__(self) -> None:
        _check_common(self)
        finite(self.amplitude, "amplitude")
        if not finite(self.period, "period") > 0:
            raise InputError(f"`period` must be positive, got {self.period}")
        if not 0 < finite(self.duty, "duty") <= 1:
            raise InputError(f"`duty` must be in (0, 1], got {self.duty}")

    def profile(self, t: np.ndarray) -> np.ndarray:
        """(K,) `amplitude` in the on-phases inside `[t0, t1)`, 0 elsewhere [N m]."""
        # Phase measured in periods, with the onset tolerance so that t = t0 + k period is "on".
        phase = (t - self.t0) / self.period + _ONSET_RTOL * max(1.0, abs(self.t0)) / self.period
        on = (phase - np.floor(phase)) < self.duty
        return np.where(_window(t, self.t0, self.t1) & on, float(self.amplitude), 0.0)


@dataclass(frozen=True)
class SineFault(_JointFault):
    """Oscillating fault `amplitude sin(2 pi frequency (t - t0) + phase)` for `t0 <= t < t1`.

    Attributes:
        joint: 0-based joint index or joint name.
        amplitude: peak value [N m].
        frequency: frequency [Hz].
        t0: onset [s].
        phase: phase at onset [rad].
        t1: end [s] (default never).
        kind: `"actuator"` or `"sensor"`.
    """

    joint: JointRef
    amplitude: float
    frequency: float
    t0: float = 0.0
    phase: float = 0.0
    t1: float = math.inf
    kind: FaultKind = field(default="actuator", kw_only=True)

    def __post_init__(self) -> None:
        _check_common(self)
        finite(self.amplitude, "amplitude")
        finite(self.phase, "phase")
        if not finite(self.frequency, "frequency") > 0:
            raise InputError(f"`frequency` must be positive, got {self.frequency}")

    def profile(self, t: np.ndarray) -> np.ndarray:
        """(K,) sine inside `[t0, t1)`, 0 elsewhere [N m]."""
        wave = self.amplitude * np.sin(2.0 * math.pi * self.frequency * (t - self.t0) + self.phase)
        return np.where(_window(t, self.t0, self.t1), wave, 0.0)


@dataclass(frozen=True)
class CustomFault:
    """Any fault vector `function(t) -> (n,)` [N m], evaluated at each sample time.

    Attributes:
        function: callable of time [s] returning the (n,) fault vector [N m].
        kind: `"actuator"` or `"sensor"`.
        label: name used in the log's fault labels.
    """

    function: Callable[[float], Sequence[float] | np.ndarray]
    kind: FaultKind = field(default="actuator", kw_only=True)
    label: str = field(default="custom", kw_only=True)

    def __post_init__(self) -> None:
        if not callable(self.function):
            raise InputError(f"`function` must be callable f(t) -> (n,), got {self.function!r}")
        if self.kind not in FAULT_KINDS:
            raise InputError(f"`kind` must be one of {', '.join(FAULT_KINDS)}; got {self.kind!r}")

    def signal(self, robot: Robot, t: np.ndarray) -> np.ndarray:
        """(K, n) `function` at each time of `t` [N m]; checks shape and finiteness."""
        t = np.asarray(t, dtype=float).reshape(-1)
        out = np.empty((t.size, robot.n))
        for k, tk in enumerate(t):
            value = np.asarray(self.function(float(tk)), dtype=float)
            if value.shape != (robot.n,):
                raise InputError(
                    f"CustomFault {self.label!r} returned shape {value.shape} at t = {tk}, "
                    f"expected ({robot.n},)"
                )
            if not np.all(np.isfinite(value)):
                raise InputError(
                    f"CustomFault {self.label!r} returned a non-finite value at t = {tk}: {value}"
                )
            out[k] = value
        return out

    def describe(self, robot: Robot) -> str:
        """One-line label."""
        return f"{self.kind} CustomFault {self.label!r}"

    def to_dict(self, robot: Robot) -> dict[str, Any]:
        """JSON-serialisable record (the function itself is not serialised)."""
        return {"type": "CustomFault", "kind": self.kind, "label": self.label}


Fault = StepFault | RampFault | IntermittentFault | SineFault | CustomFault
FAULT_TYPES = (StepFault, RampFault, IntermittentFault, SineFault, CustomFault)


def check_faults(robot: Robot, faults: Iterable[object] | object) -> tuple[Fault, ...]:
    """Return `faults` as a tuple after checking each one's type and joint against `robot`.

    Raises:
        InputError: not a fault, or a joint not in the chain.
    """
    if isinstance(faults, FAULT_TYPES):
        faults = (faults,)
    if not isinstance(faults, Iterable) or isinstance(faults, (str, bytes)):
        raise InputError(f"`faults` must be a sequence of faults, got {faults!r}")
    out = []
    for k, fault in enumerate(faults):
        if not isinstance(fault, FAULT_TYPES):
            raise InputError(
                f"`faults[{k}]` is {type(fault).__name__}; expected one of "
                f"{', '.join(c.__name__ for c in FAULT_TYPES)}"
            )
        if not isinstance(fault, CustomFault):
            resolve_joint(robot, fault.joint)
        out.append(fault)
    return tuple(out)


def fault_signals(robot: Robot, faults: Iterable[Fault], t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum of the actuator faults and of the sensor faults at times `t`.

    Args:
        robot: the robot (resolves joint names).
        faults: the faults.
        t: (K,) sample times [s].

    Returns:
        `(f, f_sensor)`, each (K, n) [N m].
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    f = np.zeros((t.size, robot.n))
    f_sensor = np.zeros((t.size, robot.n))
    for fault in check_faults(robot, faults):
        (f if fault.kind == "actuator" else f_sensor)[:] += fault.signal(robot, t)
    return f, f_sensor

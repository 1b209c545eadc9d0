"""Direct residual from differentiated encoders: eq. (5) read as `f = J (T qdd + Td qd) - (tau_m - tau_J)`.

Eq. (5), `J d/dt(T(q) qd) = tau_m - tau_J + f`, gives the actuator fault
directly if `qd` and `qdd` were known. Here they come from the encoder
angles through a causal second-order low-pass differentiator (a state-variable
filter) `F(s) = w^2 / (s + w)^2`, critically damped, bandwidth `w` [rad/s]:

    q_f = F q,   qd_f = s F q,   qdd_f = s^2 F q

and the measured torques go through the same `F`, so that both sides carry
the same lag:

    r = J (T(q) qdd_f + Td(q, qd_f) qd_f) - F (tau_m - tau_J)

With `T` slowly varying, `r ~ F f`: each `r_i` is joint `i`'s fault torque
seen through `F`, whose step response is `1 - e^{-w t} (1 + w t)` (lag at low
frequency `2 / w`: 0.1 s for the default `w = 20` rad/s; 50 % of a step after
`1.68 / w`). The link model is not used; the rotor model `J`, `T` is the
exact one of the robot (`Plant(robot, "exact").rotor_torques`).

Discretisation (regular sampling `h`): `F` is discretised exactly, with a
first-order hold on `q` (the angle is continuous) and a zero-order hold on
`tau_m - tau_J` (the motor torque is held over each sample). The filters
start at rest: the arm is taken at rest at `q(0)` before the log starts
(`tau_m - tau_J = 0`), which is exact for a run that starts at rest and
otherwise gives a transient of a few `1 / w` (see `blanking`).

Thresholds: constant per joint, given or calibrated on a fault-free run, as
for `MomentumObserver`; isolation: the largest `|r_i| / threshold_i` at the
first crossing.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from scipy.signal import cont2discrete, lfilter, lfilter_zi

from ..._checks import positive
from ...exceptions import InputError
from ...model.robot import Robot
from ...simulation.plant import Plant
from ._common import (
    ThresholdedBaseline,
    check_regular_log,
    check_threshold,
)


@lru_cache(maxsize=64)
def _filters(w: float, h: float) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """Discrete transfer functions of F, sF, s^2 F (FOH) and of F (ZOH) for bandwidth w and step h."""
    den = np.array([1.0, 2.0 * w, w * w])
    out = []
    for num in (np.array([w * w]), np.array([w * w, 0.0]), np.array([w * w, 0.0, 0.0])):
        b, a, _ = cont2discrete((num, den), h, method="foh")
        out.append((np.atleast_1d(np.squeeze(b)), np.atleast_1d(a)))
    b, a, _ = cont2discrete((np.array([w * w]), den), h, method="zoh")
    out.append((np.atleast_1d(np.squeeze(b)), np.atleast_1d(a)))
    return tuple(out)


def _pad(b: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = max(b.size, a.size)
    return np.pad(b, (0, m - b.size)), np.pad(a, (0, m - a.size))


def low_pass_derivatives(x: np.ndarray, w: float, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`F x`, `s F x`, `s^2 F x` of sampled signals, `F = w^2 / (s + w)^2`, started at rest at `x[0]`.

    `x` is taken linear between samples (first-order hold).

    Args:
        x: (T, n) samples (one column per signal).
        w: bandwidth [rad/s].
        h: sample period [s].

    Returns:
        Three (T, n) arrays: filtered value, first and second derivative.
    """
    filters = _filters(float(w), float(h))
    out = []
    for b, a in filters[:3]:
        b, a = _pad(b, a)
        # Steady state of a constant input x[0] (zero for the derivative filters).
        zi = lfilter_zi(b, a)[:, None] * x[0][None]
        out.append(lfilter(b, a, x, axis=0, zi=zi)[0])
    return out[0], out[1], out[2]


def low_pass(x: np.ndarray, w: float, h: float, x_before: np.ndarray | None = None) -> np.ndarray:
    """`F x` of a held (zero-order-hold) signal, the filter at rest at `x_before` (default 0)."""
    b, a = _pad(*_filters(float(w), float(h))[3])
    start = np.zeros(x.shape[1]) if x_before is None else x_before
    zi = lfilter_zi(b, a)[:, None] * start[None]
    return lfilter(b, a, x, axis=0, zi=zi)[0]


class DirectResidual(ThresholdedBaseline):
    """Eq. (5) with filtered encoder derivatives: `r = J (T qdd_f + Td qd_f) - F (tau_m - tau_J) ~ F f`.

    Args:
        robot: the robot (rotor data, `T`, `Td`).
        bandwidth: `w` of the filter `F = w^2 / (s + w)^2` [rad/s].
        threshold: (n,) or scalar thresholds [N m]; None until `calibrate`.
        blanking: residuals are not tested before this time after the log's start [s].

    Raises:
        InputError: bad bandwidth or thresholds.
    """

    method = "direct"

    def __init__(
        self,
        robot: Robot,
        bandwidth: float = 20.0,
        *,
        threshold: float | np.ndarray | None = None,
        blanking: float = 0.0,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
        self.robot = robot
        self.bandwidth = positive(bandwidth, "bandwidth")
        self.threshold = check_threshold(threshold, robot.n)
        self.blanking = positive(blanking, "blanking", zero=True)
        self._plant = Plant(robot, "exact")

    def __repr__(self) -> str:
        return f"DirectResidual({self.robot.name!r}, bandwidth={self.bandwidth:g})"

    def residual(self, log: Any) -> np.ndarray:
        """The residual `r` along a log.

        Args:
            log: a regularly sampled `jtfdi.Log` of this robot.

        Returns:
            (T, n) residual, `F f` up to the filter's commutation error [N m].

        Raises:
            LogError: malformed log, another robot's, or irregular sampling.
        """
        _, h = check_regular_log(self.robot, log)
        Q = np.asarray(log.q, dtype=float)
        U = np.asarray(log.tau_m, dtype=float) - np.asarray(log.tau_J, dtype=float)
        w = self.bandwidth
        if w * h > 1.0:
            raise InputError(
                f"`bandwidth` {w:g} rad/s is too high for the sample period {h:g} s (need w h <= 1)"
            )
        _, qd_f, qdd_f = low_pass_derivatives(Q, w, h)
        return self._plant.rotor_torques(Q, qd_f, qdd_f) - low_pass(U, w, h)

"""Generalized-momentum observer of De Luca and Mattone (ICRA 2003): a link-model-based baseline.

Residual, with the full model of links and rotors `M(q) qdd + C(q, qd) qd + g(q) = tau + f`:

    r(t) = K (p(t) - p(0) - integral_0^t (tau_m + C^T(q, qd) qd - g(q) + r) ds),   p = M(q) qd

Since `pd = M qdd + Md qd = tau + f - C qd - g + (C + C^T) qd`, the residual
obeys `rd = K (f - r)`: each `r_i` is the fault torque of joint `i` seen
through a first-order low-pass filter of time constant `1/K`. The input
torque is the commanded motor torque `tau_m` (joint side); the joint torque
sensor `tau_J` is not used. What it needs instead is the link model (masses,
inertias), the velocity `qd`, and the rotor model.

Model given to the observer: the link model (the robot's Pinocchio model, or
a copy with errors, e.g. `scaled_model(robot.model, 0.1)`) plus the rotors.
With `rotor_model="exact"` (default) the rotors are added as the exact
`Plant(robot, "exact")` adds them (split polar inertias and armature, so
`M = M_links + T^T J T` with the rotor Coriolis terms, ERRATA section 2); with
`"armature"` only Pinocchio's diagonal armature `J` is added (the common
approximation, which drops the rotor coupling). `M`, `C` and `g` come from
Pinocchio's `crba`, `computeCoriolisMatrix` (which satisfies `Md = C + C^T`)
and `computeGeneralizedGravity` on that model.

Discretisation (regular sampling `h`): let `y(t) = p(t) - p(0) - integral
(tau_m + C^T qd - g)`. The commanded torque is held over each sample (as
`jtfdi.simulate` applies it), so its integral is exact; `C^T qd - g` is
integrated by the trapezoidal rule. Then `rd = K (yd - r)` is integrated
exactly with `yd` constant over the sample:
`r_{k+1} = e^{-K h} r_k + (1 - e^{-K h}) (y_{k+1} - y_k) / h`. A step fault
starting at a sample thus gives `r_i(t) = f_i (1 - e^{-K (t - t0)})` to
rounding (with the exact model and velocity).

Velocity: `velocity="true"` uses the log's `v_true` (an ideal tachometer,
the baseline's best case); `"difference"` uses the backward difference of
the encoder angles `(q_k - q_{k-1}) / h` (lag h/2, no filter).

Thresholds: constant per joint, either given (`threshold=`) or calibrated on
a fault-free run (`calibrate(log)`: `margin` times the largest |r_i| seen).
Isolation: at the first sample where some `|r_i| > threshold_i`, the joint
with the largest `|r_i| / threshold_i`.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import pinocchio as pin
from scipy.signal import lfilter

from ..._checks import positive
from ...exceptions import InputError, LogError
from ...model.robot import Robot
from ...simulation.plant import Plant, check_rotor_model
from ._common import (
    ThresholdedBaseline,
    check_regular_log,
    check_threshold,
)

VelocitySource = Literal["true", "difference"]
VELOCITY_SOURCES = ("true", "difference")


def scaled_model(model: pin.Model, scale: float) -> pin.Model:
    """Copy of a Pinocchio model with every body's mass and rotational inertia scaled by (1 + scale).

    Centres of mass, joints and placements are kept; rotor data (armature)
    are copied unchanged. Use it to give a model-based detector a link model
    with errors: `scaled_model(robot.model, -0.3)` is 30 % too light.

    Args:
        model: the Pinocchio model (e.g. `robot.model`, the links only).
        scale: relative error, > -1 (0: an exact copy).

    Returns:
        A new model.

    Raises:
        InputError: `model` not a Pinocchio model, or `scale` not finite or <= -1.
    """
    if not isinstance(model, pin.Model):
        raise InputError(f"`model` must be a pinocchio.Model, got {type(model).__name__}")
    if (
        isinstance(scale, bool)
        or not isinstance(scale, (int, float, np.integer, np.floating))
        or not math.isfinite(scale)
        or scale <= -1
    ):
        raise InputError(f"`scale` must be a finite number > -1, got {scale!r}")
    s = 1.0 + float(scale)
    out = pin.Model(model)
    for i in range(len(out.inertias)):
        old = model.inertias[i]
        out.inertias[i] = pin.Inertia(old.mass * s, old.lever.copy(), old.inertia * s)
    return out


def _check_link_model(robot: Robot, model: pin.Model) -> None:
    src = robot.model
    if not isinstance(model, pin.Model):
        raise InputError(f"`model` must be a pinocchio.Model, got {type(model).__name__}")
    if model.njoints != src.njoints or model.nq != src.nq or model.nv != src.nv:
        raise InputError(
            f"`model` must have the structure of robot '{robot.name}'s model ({src.njoints - 1} joints, "
            f"nq = {src.nq}, nv = {src.nv}); got {model.njoints - 1} joints, nq = {model.nq}, nv = {model.nv}"
        )
    for i in range(1, src.njoints):
        if model.names[i] != src.names[i]:
            raise InputError(f"`model` joint {i} is {model.names[i]!r}, robot has {src.names[i]!r}")


def observer_model(
    robot: Robot, link_model: pin.Model | None = None, rotor_model: str = "exact"
) -> pin.Model:
    """Links (`link_model`, default `robot.model`) plus the rotors, as the observer's Pinocchio model.

    With `"exact"` the rotor terms are those `Plant(robot, "exact")` adds to
    the true links (massless, so they add to any link model unchanged); with
    `"armature"` the diagonal armature `J`.

    Raises:
        InputError: `link_model` of another structure, or an unknown `rotor_model`.
    """
    rotor_model = check_rotor_model(rotor_model)
    link = robot.model if link_model is None else link_model
    _check_link_model(robot, link)
    plant = Plant(robot, rotor_model)
    out = pin.Model(link)
    if rotor_model == "exact":
        for i in range(1, out.njoints):
            extra = plant.model.inertias[i].inertia - robot.model.inertias[i].inertia
            new = pin.Inertia(link.inertias[i])
            # Direct assignment: the split rotor inertias may be indefinite (see jtfdi.plant).
            new.inertia = link.inertias[i].inertia + extra
            out.inertias[i] = new
    out.armature = plant.model.armature.copy()
    return out


class MomentumObserver(ThresholdedBaseline):
    """Generalized-momentum residual `r ~ f` (De Luca and Mattone 2003) with constant thresholds.

    Args:
        robot: the robot (joints, rotor data).
        K: observer gain [1/s]; the residual follows f through `K / (s + K)`.
        model: the observer's link model (default `robot.model`, the true one);
            e.g. `scaled_model(robot.model, 0.1)` for 10 % heavier links.
        rotor_model: `"exact"` (rotors as in the exact plant) or `"armature"`.
        velocity: `"true"` (the log's `v_true`) or `"difference"` (backward difference of `q`).
        threshold: (n,) or scalar thresholds [N m]; None until `calibrate`.
        blanking: residuals are not tested before this time after the log's start [s].

    Raises:
        InputError: bad gains, model, velocity source or thresholds.
    """

    method = "momentum"

    def __init__(
        self,
        robot: Robot,
        K: float = 20.0,
        *,
        model: pin.Model | None = None,
        rotor_model: str = "exact",
        velocity: VelocitySource = "true",
        threshold: float | np.ndarray | None = None,
        blanking: float = 0.0,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
        self.robot = robot
        self.K = positive(K, "K")
        if velocity not in VELOCITY_SOURCES:
            raise InputError(f"`velocity` must be one of {', '.join(VELOCITY_SOURCES)}; got {velocity!r}")
        self.velocity: VelocitySource = velocity
        self.rotor_model = check_rotor_model(rotor_model)
        self.model = observer_model(robot, model, self.rotor_model)
        self.data = self.model.createData()
        self.threshold = check_threshold(threshold, robot.n)
        self.blanking = positive(blanking, "blanking", zero=True)

    def __repr__(self) -> str:
        return (
            f"MomentumObserver({self.robot.name!r}, K={self.K:g}, rotor_model={self.rotor_model!r}, "
            f"velocity={self.velocity!r})"
        )

    def _velocity(self, log: Any, t: np.ndarray, h: float) -> np.ndarray:
        if self.velocity == "true":
            v = getattr(log, "v_true", None)
            if v is None:
                raise LogError("velocity='true' needs the log's `v_true` (a simulated log); use 'difference'")
            v = np.asarray(v, dtype=float)
            if v.shape != (t.size, self.robot.n) or not np.all(np.isfinite(v)):
                raise LogError(f"log `v_true` must be finite with shape ({t.size}, {self.robot.n})")
            return v
        q = np.asarray(log.q, dtype=float)
        v = np.empty_like(q)
        v[1:] = np.diff(q, axis=0) / h
        v[0] = v[1] if q.shape[0] > 1 else 0.0
        return v

    def residual(self, log: Any) -> np.ndarray:
        """The residual `r` along a log.

        Args:
            log: a regularly sampled `jtfdi.Log` of this robot.

        Returns:
            (T, n) residual, an estimate of the actuator fault f [N m].

        Raises:
            LogError: malformed log, another robot's, irregular sampling, or no `v_true`.
        """
        t, h = check_regular_log(self.robot, log)
        Q = np.asarray(log.q, dtype=float)
        TAU = np.asarray(log.tau_m, dtype=float)
        V = self._velocity(log, t, h)
        K_, n = Q.shape
        model, data, config = self.model, self.data, self.robot.configuration
        P = np.empty((K_, n))
        B = np.empty((K_, n))
        for k in range(K_):
            cfg = config(Q[k])
            v = V[k]
            M = pin.crba(model, data, cfg)
            M = np.triu(M) + np.triu(M, 1).T
            C = pin.computeCoriolisMatrix(model, data, cfg, v)
            g = pin.computeGeneralizedGravity(model, data, cfg)
            P[k] = M @ v
            B[k] = C.T @ v - g
        # Increments of y = p - p(0) - integral(tau + C^T qd - g): held torque, trapezoidal beta.
        dy = np.diff(P, axis=0) - h * TAU[:-1] - 0.5 * h * (B[:-1] + B[1:])
        a = math.exp(-self.K * h)
        r = np.zeros((K_, n))
        r[1:] = lfilter([1.0 - a], [1.0, -a], dy / h, axis=0)
        return r

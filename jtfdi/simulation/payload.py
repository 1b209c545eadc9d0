"""A payload the model lacks, on a simulated or recorded log (`Payload`, `with_payload`).

A rigid body fixed to a link adds its own rigid-body torque to every joint that
carries it (its gravity, Coriolis and inertia terms, Pinocchio's `rnea`):

    tau_payload(q, qd, qdd) = rnea_loaded(q, qd, qdd) - rnea(q, qd, qdd)

with `rnea_loaded` the robot's model with the payload's inertia added to the body of
its link. On the same motion the torque sensors then read `tau_J + tau_payload` and
the motors deliver `tau_m + tau_payload` (the rotors' own equation, eq. (1), is
unchanged), so a monitor whose model lacks the payload sees a persistent link-side
"contact" and no rotor-side fault. `with_payload` puts that on a log, to test whether
a monitor flags a tool or a load nobody declared (a real case: the KUKA iiwa data set's
runs with an extra distal load).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.signal import savgol_filter

from ..exceptions import InputError
from ..io.log import Log, joints_mismatch, stretches
from ..model.robot import Robot

#: Default window of the Savitzky-Golay derivatives of `q` in `with_payload` [s].
DERIVATIVE_WINDOW = 0.051


def _vector3(value: object, name: str) -> np.ndarray:
    x = np.asarray(value, dtype=float)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise InputError(f"`{name}` must be 3 finite numbers [m], got {value!r}")
    return x


@dataclass(frozen=True)
class Payload:
    """A rigid body fixed to one link of the robot.

    Attributes:
        mass: its mass [kg], > 0.
        com: (3,) its centre of mass in the link's frame [m].
        inertia: (3, 3) its rotational inertia about the centre of mass, in the link's
            axes [kg m^2] (default zero: a point mass); symmetric, positive semi-definite.
        link: the link it is fixed to (a frame of the robot's model, e.g. `"iiwa_link_7"`);
            None: the chain's tip (`Robot.tip`).
    """

    mass: float
    com: Any = (0.0, 0.0, 0.0)
    inertia: Any = field(default=None)
    link: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.mass, bool) or not isinstance(self.mass, (int, float)):
            raise InputError(f"`mass` must be a number [kg], got {self.mass!r}")
        if not math.isfinite(float(self.mass)) or float(self.mass) <= 0.0:
            raise InputError(f"`mass` must be finite and > 0 [kg], got {self.mass!r}")
        object.__setattr__(self, "mass", float(self.mass))
        object.__setattr__(self, "com", _vector3(self.com, "com"))
        inertia = np.zeros((3, 3)) if self.inertia is None else np.asarray(self.inertia, dtype=float)
        if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)):
            raise InputError(f"`inertia` must be a finite (3, 3) matrix [kg m^2], got shape {inertia.shape}")
        if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(inertia).max()))):
            raise InputError("`inertia` must be symmetric")
        if float(np.linalg.eigvalsh(inertia).min()) < -1e-12 * max(1.0, float(np.abs(inertia).max())):
            raise InputError("`inertia` must be positive semi-definite (no rigid body has a negative moment)")
        object.__setattr__(self, "inertia", inertia)
        if self.link is not None and (not isinstance(self.link, str) or not self.link):
            raise InputError(f"`link` must be a link name or None, got {self.link!r}")

    def link_name(self, robot: Robot) -> str:
        """The link it is fixed to on `robot`: `link`, else the chain's tip, else the last joint's body."""
        if self.link is not None:
            return self.link
        if robot.tip is not None:
            return robot.tip
        last = robot.model.njoints - 1
        frames = robot.model.frames
        bodies = [f.name for f in frames if f.type == pin.FrameType.BODY and f.parentJoint == last]
        return bodies[-1] if bodies else robot.model.names[last]

    def _frame(self, robot: Robot) -> Any:
        name = self.link_name(robot)
        model = robot.model
        if not model.existFrame(name):
            links = sorted({f.name for f in model.frames if f.type == pin.FrameType.BODY})
            raise InputError(
                f"robot '{robot.name}' has no link {name!r} to fix the payload to (links: {', '.join(links)})"
            )
        return model.frames[model.getFrameId(name)]

    def model(self, robot: Robot) -> pin.Model:
        """A copy of `robot.model` with the payload's inertia added to the body of its link."""
        frame = self._frame(robot)
        loaded = robot.model.copy()
        body = pin.Inertia(self.mass, self.com, self.inertia)
        loaded.inertias[frame.parentJoint] = loaded.inertias[frame.parentJoint] + frame.placement.act(body)
        return loaded

    def torque(self, robot: Robot, q: Any, qd: Any, qdd: Any) -> np.ndarray:
        """(n,) or (T, n) the payload's joint torque at `(q, qd, qdd)` [N m] (module docstring).

        Args:
            robot: the robot it is fixed to.
            q: (n,) or (T, n) joint angles [rad].
            qd: the same shape, velocities [rad/s].
            qdd: the same shape, accelerations [rad/s^2].

        Raises:
            InputError: shapes that differ or do not have the robot's n joints, or a value not finite.
        """
        Q, V, A = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
        if Q.shape != V.shape or Q.shape != A.shape or Q.ndim not in (1, 2) or Q.shape[-1] != robot.n:
            shapes = f"{Q.shape}, {V.shape}, {A.shape}"
            raise InputError(f"q, qd and qdd must all be ({robot.n},) or (T, {robot.n}), got {shapes}")
        if not (np.all(np.isfinite(Q)) and np.all(np.isfinite(V)) and np.all(np.isfinite(A))):
            raise InputError("q, qd and qdd must be finite")
        loaded = self.model(robot)
        bare = robot.model
        d_loaded, d_bare = loaded.createData(), bare.createData()
        rows = Q.reshape(-1, robot.n)
        out = np.empty_like(rows)
        moves = zip(rows, V.reshape(-1, robot.n), A.reshape(-1, robot.n), strict=True)
        for k, (qk, vk, ak) in enumerate(moves):
            cfg = robot.configuration(qk)
            out[k] = pin.rnea(loaded, d_loaded, cfg, vk, ak) - pin.rnea(bare, d_bare, cfg, vk, ak)
        return out.reshape(Q.shape)


def _derivatives(t: np.ndarray, q: np.ndarray, window: float) -> tuple[np.ndarray, np.ndarray]:
    """(qd, qdd) of one stretch: Savitzky-Golay (cubic, `window` long), else finite differences."""
    if q.shape[0] < 3:
        return np.zeros_like(q), np.zeros_like(q)
    h = float(np.median(np.diff(t)))
    w = max(5, round(window / h) | 1)
    if q.shape[0] >= 2 * w:
        qd = savgol_filter(q, w, 3, deriv=1, delta=h, axis=0)
        return qd, savgol_filter(q, w, 3, deriv=2, delta=h, axis=0)
    qd = np.gradient(q, t, axis=0)
    return qd, np.gradient(qd, t, axis=0)


def with_payload(robot: Robot, log: Log, payload: Payload, *, window: float = DERIVATIVE_WINDOW) -> Log:
    """`log` as the robot would have logged it carrying `payload` on the same motion.

    `tau_J` and `tau_m` (when the log has it) gain `payload.torque(q, qd, qdd)`, with
    `qd` and `qdd` the Savitzky-Golay derivatives (cubic, `window` long, non-causal) of
    the logged `q` in each stretch between gaps and plan resets (finite differences in
    stretches shorter than two windows): the load's gravity exactly, its inertial part as
    well as the derivatives of `q` allow. `metadata["payload"]` records it.

    Args:
        robot: the robot (its joints must match the log's).
        log: the log.
        payload: the payload.
        window: the derivative filter's window [s].

    Returns:
        A new log.

    Raises:
        InputError: not a `Log`, joints that differ from the robot's, or a bad window.
    """
    if not isinstance(log, Log):
        raise InputError(f"`log` must be a jtfdi.Log, got {type(log).__name__}")
    if not isinstance(payload, Payload):
        raise InputError(f"`payload` must be a jtfdi.simulation.Payload, got {type(payload).__name__}")
    if tuple(log.joint_names) != tuple(robot.joint_names):
        if sorted(log.joint_names) == sorted(robot.joint_names):
            raise InputError(joints_mismatch(robot, tuple(log.joint_names)))  # the same joints, reordered
        raise InputError(
            f"log joints {list(log.joint_names)} differ from robot '{robot.name}' joints "
            f"{list(robot.joint_names)}"
        )
    if isinstance(window, bool) or not isinstance(window, (int, float)) or not float(window) > 0.0:
        raise InputError(f"`window` must be > 0 [s], got {window!r}")
    t, q = log.t, log.q
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    for a, b in stretches(log):
        qd[a:b], qdd[a:b] = _derivatives(t[a:b], q[a:b], float(window))
    extra_torque = payload.torque(robot, q, qd, qdd)
    meta = dict(log.metadata or {})
    meta["payload"] = {
        "mass": payload.mass,
        "com": payload.com.tolist(),
        "inertia": payload.inertia.tolist(),
        "link": payload.link_name(robot),
    }
    return dataclasses.replace(
        log,
        tau_J=log.tau_J + extra_torque,
        tau_m=None if log.tau_m is None else log.tau_m + extra_torque,
        metadata=meta,
    )

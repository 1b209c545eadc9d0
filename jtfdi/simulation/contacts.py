"""External forces on the links (a push, a collision): `ExternalForce` and its torques on the plant.

A contact is a wrench `F = (f, m)` given in the world frame: the force `f`
[N] acts at a point fixed in a link (the link's origin by default) and `m`
[N m] is a pure moment, both in world axes. Its joint torque is

    tau_ext = J_c(q)^T F,     J_c = [J_v(point); J_w]  (world axes),

the virtual work of `F` on the point's linear velocity and the link's angular
velocity. Written about the world origin, `F_O = (f, m + p x f)` with `p` the
point's world position, and `tau_ext = J_O^T F_O` with `J_O` Pinocchio's
`WORLD` Jacobian of the link's joint. The plant's forward dynamics take the
same wrench as Pinocchio's `fext` (one spatial force per joint, in the
joint's local frame: `oMi^-1 F_O`), so

    M(q) qdd + C(q, qd) qd + g(q) = tau_m + f + tau_ext.

Sampling: like the motor torque and the actuator faults, the world wrench is
evaluated at each sample time `t_k` and held over `[t_k, t_k+1)`; the point
it acts on moves with the link inside the sample (it is a force fixed in the
world, applied to a point of the link). A contact acts from `t0` (included)
to `t1` (excluded), with the onset tolerance of the faults.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from .._checks import finite
from ..exceptions import InputError
from ..model.robot import Robot
from .faults import _window

WrenchLike = Sequence[float] | np.ndarray | Callable[[float], Sequence[float] | np.ndarray]


def _vector(value: object, size: int, name: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"`{name}` must be {size} numbers: {err}") from err
    if arr.shape != (size,):
        raise InputError(f"`{name}` must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"`{name}` must be finite, got {arr}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class ExternalForce:
    """A wrench on one link, fixed in the world frame, from `t0` to `t1`.

    Attributes:
        link: name of the link it acts on (a body frame of the robot's model,
            e.g. `"panda_link5"`, `"panda_hand"`).
        wrench: (6,) `(fx, fy, fz, mx, my, mz)` in world axes, force [N] at `point`
            and moment [N m]; or a callable `t -> (6,)` evaluated at each sample time [s].
        t0: onset [s].
        t1: end [s] (default never).
        point: (3,) point of application in the link's frame [m] (default its origin).
        label: name used in the log's metadata (default: the link's name).
    """

    link: str
    wrench: WrenchLike
    t0: float = 0.0
    t1: float = math.inf
    point: Sequence[float] = (0.0, 0.0, 0.0)
    label: str = field(default="", kw_only=True)

    def __post_init__(self) -> None:
        if not isinstance(self.link, str) or not self.link:
            raise InputError(f"`link` must be a link name, got {self.link!r}")
        if not callable(self.wrench):
            object.__setattr__(self, "wrench", _vector(self.wrench, 6, "wrench"))
        finite(self.t0, "t0")
        t1 = float(self.t1)
        if math.isnan(t1) or t1 <= self.t0:
            raise InputError(f"`t1` must be greater than `t0` = {self.t0}, got {self.t1}")
        object.__setattr__(self, "point", _vector(self.point, 3, "point"))
        if not isinstance(self.label, str):
            raise InputError(f"`label` must be a string, got {self.label!r}")

    def signal(self, t: np.ndarray) -> np.ndarray:
        """(K, 6) world wrench at times `t` (K,) [s], zero outside `[t0, t1)` [N, N m]."""
        t = np.asarray(t, dtype=float).reshape(-1)
        on = _window(t, float(self.t0), float(self.t1))
        out = np.zeros((t.size, 6))
        if not callable(self.wrench):
            out[on] = self.wrench
            return out
        for k in np.flatnonzero(on):
            value = np.asarray(self.wrench(float(t[k])), dtype=float)
            if value.shape != (6,) or not np.all(np.isfinite(value)):
                raise InputError(
                    f"ExternalForce on {self.link!r}: `wrench(t)` must return 6 finite numbers, "
                    f"got {value!r} at t = {t[k]}"
                )
            out[k] = value
        return out

    def describe(self) -> str:
        """One-line label, e.g. `"ExternalForce on panda_link5 at (0, 0, 0): t0=0.2, t1=0.5"`."""
        name = self.label or self.link
        what = "callable wrench" if callable(self.wrench) else f"wrench={list(self.wrench)}"
        return (
            f"ExternalForce {name!r} on {self.link} at {list(self.point)}: {what}, t0={self.t0}, t1={self.t1}"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (a callable wrench is named, not serialised)."""
        return {
            "type": "ExternalForce",
            "label": self.label or self.link,
            "link": self.link,
            "point": list(self.point),
            "wrench": "callable" if callable(self.wrench) else list(self.wrench),
            "t0": float(self.t0),
            "t1": float(self.t1) if math.isfinite(self.t1) else repr(float(self.t1)),
        }


def link_joint(robot: Robot, link: str) -> int:
    """0-based index of the chain joint that moves `link` (the joint whose child body holds it).

    Raises:
        InputError: `link` is not a body of the model, or it is fixed to the base.
    """
    model = robot.model
    bodies = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    if link not in bodies:
        raise InputError(f"link {link!r} not in the model of '{robot.name}'; links are {', '.join(bodies)}")
    frame = model.frames[model.getFrameId(link, pin.FrameType.BODY)]
    if frame.parentJoint == 0:
        raise InputError(
            f"link {link!r} is fixed to the base of '{robot.name}': no joint feels a force on it"
        )
    return int(frame.parentJoint) - 1


def check_contacts(robot: Robot, contacts: Iterable[object] | object) -> tuple[ExternalForce, ...]:
    """Return `contacts` as a tuple after checking each one's type and link against `robot`.

    Raises:
        InputError: not an `ExternalForce`, or a link not in the model.
    """
    if isinstance(contacts, ExternalForce):
        contacts = (contacts,)
    if not isinstance(contacts, Iterable) or isinstance(contacts, (str, bytes)):
        raise InputError(f"`contacts` must be a sequence of ExternalForce, got {contacts!r}")
    out = []
    for k, contact in enumerate(contacts):
        if not isinstance(contact, ExternalForce):
            raise InputError(f"`contacts[{k}]` is {type(contact).__name__}; expected ExternalForce")
        link_joint(robot, contact.link)
        out.append(contact)
    return tuple(out)


class ContactForces:
    """The contacts of a run on a Pinocchio model of the robot's chain: `fext` and `J_c^T F`.

    Args:
        robot: the robot.
        model: a Pinocchio model with the robot's joints and frames (e.g. `Plant(robot).model`).
        contacts: the contacts (checked).
        t: (K,) sample times [s].

    Attributes:
        wrenches: (K, m, 6) world wrench of each contact at each sample, held over the sample.
    """

    def __init__(
        self, robot: Robot, model: pin.Model, contacts: Sequence[ExternalForce], t: np.ndarray
    ) -> None:
        self.robot = robot
        self.model = model
        self.data = model.createData()
        self.contacts = tuple(contacts)
        self.joints = [link_joint(robot, c.link) + 1 for c in self.contacts]
        # The point in its joint's frame: the link's placement on the joint, then the point.
        self.points = [
            model.frames[model.getFrameId(c.link, pin.FrameType.BODY)].placement.act(np.array(c.point))
            for c in self.contacts
        ]
        self.wrenches = np.stack([c.signal(t) for c in self.contacts], axis=1)
        self._fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            self._fext.append(pin.Force.Zero())
        self._current = self.wrenches[0] if len(t) else np.zeros((len(self.contacts), 6))

    def hold(self, k: int) -> None:
        """Hold the wrenches of sample `k` (what `aba` applies until the next call)."""
        self._current = self.wrenches[k]

    def _origin_wrenches(self, cfg: np.ndarray, W: np.ndarray) -> list[pin.Force]:
        """World wrenches about the world origin, `F_O = (f, m + p x f)`; runs forward kinematics."""
        pin.forwardKinematics(self.model, self.data, cfg)
        out = []
        for jid, point, w in zip(self.joints, self.points, W, strict=True):
            p = self.data.oMi[jid].act(point)
            out.append(pin.Force(w[:3], w[3:] + np.cross(p, w[:3])))
        return out

    def fext(self, cfg: np.ndarray, W: np.ndarray) -> pin.StdVec_Force:
        """Pinocchio's `fext` (one local spatial force per joint) of wrenches `W` (m, 6) at `cfg`."""
        fext = self._fext
        for i in range(self.model.njoints):
            fext[i] = pin.Force.Zero()
        for jid, F in zip(self.joints, self._origin_wrenches(cfg, W), strict=True):
            fext[jid] = fext[jid] + self.data.oMi[jid].actInv(F)
        return fext

    def aba(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Forward dynamics with the held wrenches, `M^-1 (tau + tau_ext - C qd - g)`; unchecked [rad/s^2]."""
        cfg = self.robot.kinematics.configuration(q)
        return pin.aba(self.model, self.data, cfg, v, tau, self.fext(cfg, self._current)).copy()

    def joint_torques(self, Q: np.ndarray) -> np.ndarray:
        """(K, n) `tau_ext = J_c^T F` at the sampled states `Q` (K, n) with the sampled wrenches [N m]."""
        out = np.zeros(Q.shape)
        for k in range(Q.shape[0]):
            cfg = self.robot.kinematics.configuration(Q[k])
            forces = self._origin_wrenches(cfg, self.wrenches[k])
            pin.computeJointJacobians(self.model, self.data, cfg)
            for jid, F in zip(self.joints, forces, strict=True):
                out[k] += (
                    pin.getJointJacobian(self.model, self.data, jid, pin.ReferenceFrame.WORLD).T @ F.vector
                )
        return out

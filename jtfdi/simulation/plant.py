"""The ground-truth plant: link dynamics plus the exact rotor dynamics of ERRATA section 2.

Two exact formulations live here, and one approximation:

- `AugmentedModel`, the reference: each rotor is its own body (a revolute
  joint on link `i-1` about `z_i`, added depth first just before joint `i`,
  with only its polar inertia `Jr_i` and no mass), coupled to the chain by
  `theta_i = N_i q_i`. The constraint is linear with a constant Jacobian `G`
  (`G[rotor_i, i] = N_i`, `G[joint_i, i] = 1`), so the reduced dynamics are
  `G^T M_aug G qdd + G^T b_aug(q, G qd) = tau` exactly. Slow (a 2n-body
  model, a dense solve), used to check the fast one.
- `Plant(robot, "exact")`, the fast exact plant: the rotors folded into the
  links as massless split inertias plus an armature (`jtfdi.model.dynamics`,
  where the derivation is), so Pinocchio's ABA, RNEA and CRBA are exact.
  `tests/test_plant.py` checks it against `AugmentedModel` on every arm.
- `Plant(robot, "armature")`: Pinocchio's diagonal armature `J`, i.e. `T = I`;
  it drops the rotor coupling (ERRATA section 2) and is here so users can
  see the difference.

Friction (`Plant(robot, friction=model)`, any `FrictionLaw` such as
`jtfdi.FrictionModel`) acts on the rotor side, between the motor and the gear:
the torque that drives the joints is `tau - f_fric(qd)`, so
`J d/dt(T qd) = tau - f_fric(qd) - tau_J` (eq. (5) with friction) and the
sensed `tau_J` follows corrected eq. (6) with that torque. Without friction
every method computes exactly what it did before friction existed.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
import pinocchio as pin

from .._checks import check_vector
from ..exceptions import InputError
from ..model.dynamics import RotorModel, check_rotor_model
from ..model.dynamics import rotor_model as folded_model
from ..model.kinematics import T_from_axes, Tdot_from_axes, local_axes, lower_mask
from ..model.robot import Robot


def _symmetric(M: np.ndarray) -> np.ndarray:
    """Full matrix from Pinocchio's CRBA, which fills the upper triangle only."""
    return np.triu(M) + np.triu(M, 1).T


@runtime_checkable
class FrictionLaw(Protocol):
    """What the plant needs of a friction model (`jtfdi.FrictionModel` is one)."""

    def torque(self, qd: np.ndarray) -> np.ndarray:
        """Rotor-side friction torque [N m] of joint velocities `qd` [rad/s], (n,) or (T, n) like `qd`."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable description (recorded in the log's metadata)."""
        ...


def check_friction(friction: object, n: int) -> FrictionLaw | None:
    """Return `friction` if it is None or a `FrictionLaw` for `n` joints, else raise `InputError`."""
    if friction is None:
        return None
    if not isinstance(friction, FrictionLaw):
        raise InputError(
            f"`friction` must have `torque(qd)` and `to_dict()` (e.g. a jtfdi.FrictionModel), "
            f"got {type(friction).__name__}"
        )
    try:
        probe = np.asarray(friction.torque(np.zeros(n)), dtype=float)
    except (ValueError, TypeError) as err:
        raise InputError(f"`friction.torque` must map ({n},) velocities to ({n},) torques: {err}") from err
    if probe.shape != (n,) or not np.all(np.isfinite(probe)):
        raise InputError(
            f"`friction.torque` must map (n,) = ({n},) velocities to ({n},) finite torques, got {probe}"
        )
    return friction


class Plant:
    """Rigid-body dynamics of the arm with its rotors, eq. (1) with the exact `M` of ERRATA 2.

    `M(q) qdd + C(q, qd) qd + g(q) = tau`, `M = M_links + T^T J T` for
    `rotor_model="exact"`, `M = M_links + diag(J)` for `"armature"`.
    `tau` is the motor torque that reaches the joints (commanded plus
    actuator fault), joint side: `N` times the torque of the motor.

    With `friction`, the motor torque `tau` is reduced by the rotor-side friction
    `f_fric(qd)` before it drives the joints: `M qdd + C qd + g = tau - f_fric(qd)`.
    `aba`, `rnea`, `forward_dynamics`, `inverse_dynamics` and `joint_torque`
    include it; `bias` and `mass_matrix` are those of the rigid bodies.

    Attributes:
        robot: the robot.
        rotor_model: `"exact"` or `"armature"`.
        gravity: whether gravity acts.
        friction: the rotor-side friction model, or None.
        model: the Pinocchio model whose ABA/RNEA/CRBA give these dynamics.
    """

    def __init__(
        self,
        robot: Robot,
        rotor_model: RotorModel = "exact",
        *,
        gravity: bool = True,
        friction: FrictionLaw | None = None,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
        self.robot = robot
        self.friction = check_friction(friction, robot.n)
        self.rotor_model: RotorModel = check_rotor_model(rotor_model)
        self.gravity = bool(gravity)
        n = robot.n
        model = folded_model(robot, self.rotor_model, gravity=self.gravity)
        self.model = model
        self.data = model.createData()
        self._J = robot.J.copy()
        self._n = n
        self._plain = not bool(robot.continuous.any())

    def __repr__(self) -> str:
        extra = "" if self.friction is None else ", friction=..."
        return f"Plant({self.robot.name!r}, rotor_model={self.rotor_model!r}, gravity={self.gravity}{extra})"

    # ------------------------------------------------- unchecked fast paths (hot loops)
    def _cfg(self, q: np.ndarray) -> np.ndarray:
        return q if self._plain else self.robot.kinematics.configuration(q)

    def aba(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Forward dynamics without input checks (Pinocchio ABA); a fresh (n,) array [rad/s^2].

        The fast path of `forward_dynamics` for loops that have checked their inputs
        (`tau - f_fric(v)` drives the joints when the plant has friction).
        """
        if self.friction is not None:
            tau = tau - self.friction.torque(v)
        return pin.aba(self.model, self.data, self._cfg(q), v, tau).copy()

    def rnea(self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Inverse dynamics without input checks (Pinocchio RNEA); a fresh (n,) array [N m].

        The fast path of `inverse_dynamics` for loops that have checked their inputs
        (plus `f_fric(v)` when the plant has friction: the motor torque that gives `qdd`).
        """
        tau = pin.rnea(self.model, self.data, self._cfg(q), v, qdd).copy()
        if self.friction is not None:
            tau += self.friction.torque(v)
        return tau

    def friction_torque(self, v: np.ndarray) -> np.ndarray:
        """Rotor-side friction `f_fric(v)` [N m], (n,) or (K, n) like `v` [rad/s]; zeros without friction."""
        v = np.asarray(v, dtype=float)
        if v.ndim not in (1, 2) or v.shape[-1] != self._n:
            raise InputError(f"`v` must have shape ({self._n},) or (K, {self._n}), got {v.shape}")
        if self.friction is None:
            return np.zeros(v.shape)
        return np.asarray(self.friction.torque(v), dtype=float)

    def _rotor_torque(self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """`J (T qdd + Td qd)` = `J d/dt(T qd)`, eq. (5) (T = I for the armature model)."""
        if self.rotor_model == "armature":
            return self._J * qdd
        T, Td = self.robot.T_and_Tdot(q, v)
        return self._J * (T @ qdd + Td @ v)

    def rotor_torques(
        self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray, *, block: int = 4096
    ) -> np.ndarray:
        """`J (T qdd + Td qd)` along a trajectory, eq. (5): one kinematics pass per sample, batched algebra.

        `T = I + tril(Z^T Z, -1) / N_i`, `Td = tril(Zd^T Z + Z^T Zd, -1) / N_i`
        (ERRATA 1) with `Z`, `Zd` the angular rows of Pinocchio's Jacobian and
        its time variation; `T = I`, `Td = 0` for the armature model.

        Args:
            q: (K, n) joint angles [rad].
            v: (K, n) joint velocities [rad/s].
            qdd: (K, n) joint accelerations [rad/s^2].
            block: samples per batch (bounds the (block, n, n) temporaries).

        Returns:
            (K, n) rotor torques seen at the joints [N m]; `tau - tau_J` of eq. (6).
        """
        if self.rotor_model == "armature":
            return self._J * qdd
        K, n = qdd.shape
        mask = lower_mask(self.robot.gear_ratio)
        out = np.empty((K, n))
        Z = np.empty((min(block, K), 3, n))
        Zd = np.empty_like(Z)
        model, data = self.model, self.data
        for start in range(0, K, block):
            stop = min(start + block, K)
            for k in range(start, stop):
                pin.computeJointJacobiansTimeVariation(model, data, self._cfg(q[k]), v[k])
                Z[k - start] = data.J[3:6]
                Zd[k - start] = data.dJ[3:6]
            z, zd = Z[: stop - start], Zd[: stop - start]
            T = T_from_axes(z, mask)
            Tdot = Tdot_from_axes(z, zd, mask)
            a, w = qdd[start:stop], v[start:stop]
            out[start:stop] = self._J * (np.einsum("kij,kj->ki", T, a) + np.einsum("kij,kj->ki", Tdot, w))
        return out

    # --------------------------------------------------------------- public
    def _check(self, q: object, v: object, x: object, xname: str) -> tuple[np.ndarray, ...]:
        n = self._n
        return check_vector(q, n, "q"), check_vector(v, n, "v"), check_vector(x, n, xname)

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations `qdd = M^-1 (tau - f_fric(qd) - C qd - g)` (Pinocchio ABA).

        Args:
            q: (n,) joint angles [rad].
            v: (n,) joint velocities [rad/s].
            tau: (n,) motor torque reaching the joints, joint side (commanded plus fault) [N m].

        Returns:
            (n,) joint accelerations [rad/s^2].
        """
        q, v, tau = self._check(q, v, tau, "tau")
        return self.aba(q, v, tau)

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Motor torque `tau = M qdd + C qd + g + f_fric(qd)` that produces `qdd` (Pinocchio RNEA).

        Args:
            q: (n,) joint angles [rad].
            v: (n,) joint velocities [rad/s].
            qdd: (n,) joint accelerations [rad/s^2].

        Returns:
            (n,) joint-side motor torque [N m].
        """
        q, v, qdd = self._check(q, v, qdd, "qdd")
        return self.rnea(q, v, qdd)

    def joint_torque(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Link-side torque a joint torque sensor measures, corrected eq. (6) (ERRATA 2).

        `tau_J = tau - f_fric(qd) - J (T qdd + Td qd)` with `qdd` from
        `forward_dynamics`, so that `J d/dt(T qd) = tau - f_fric(qd) - tau_J`,
        eq. (5) with friction (`f_fric = 0` without). For the armature model `T = I`.

        Args:
            q: (n,) joint angles [rad].
            v: (n,) joint velocities [rad/s].
            tau: (n,) motor torque reaching the joints (commanded plus fault) [N m].

        Returns:
            (n,) sensed joint torque, without sensor faults or noise [N m].
        """
        q, v, tau = self._check(q, v, tau, "tau")
        qdd = self.aba(q, v, tau)
        if self.friction is not None:
            tau = tau - self.friction.torque(v)
        return tau - self._rotor_torque(q, v, qdd)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia `M(q)` [kg m^2], (n, n) symmetric (Pinocchio CRBA)."""
        q = check_vector(q, self._n, "q")
        return _symmetric(pin.crba(self.model, self.data, self._cfg(q)))

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Bias torque `C(q, qd) qd + g(q)` [N m], (n,)."""
        q = check_vector(q, self._n, "q")
        v = check_vector(v, self._n, "v")
        return pin.nonLinearEffects(self.model, self.data, self._cfg(q), v).copy()

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Kinetic energy of links and rotors `1/2 qd^T M qd` [J]."""
        v = check_vector(v, self._n, "v")
        return 0.5 * float(v @ self.mass_matrix(q) @ v)

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravitational potential energy of the links [J] (rotors are massless here; 0 without gravity)."""
        q = check_vector(q, self._n, "q")
        return float(pin.computePotentialEnergy(self.model, self.data, self._cfg(q)))


class AugmentedModel:
    """Reference plant: every rotor its own body, coupled by `theta_i = N_i q_i` (ERRATA 2).

    Joints are added depth first (rotor `i`, then joint `i`, both children of
    link `i-1`), which keeps each subtree contiguous as Pinocchio requires.
    Rotor `i` has the placement of joint `i`, turns about the same axis and
    has only its polar inertia `Jr_i` (its mass and transverse inertia belong
    to link `i-1`). Everything is computed by Pinocchio's CRBA, RNEA and a
    dense solve: slow, independent of `Plant`, and the basis of its tests.

    Attributes:
        robot: the robot.
        model: the (2n)-joint Pinocchio model.
        G: (2n, n) coupling Jacobian, `v_aug = G qd`.
        rotor_v: (n,) velocity indices of the rotors in `model`.
        joint_v: (n,) velocity indices of the joints in `model`.
    """

    def __init__(self, robot: Robot, *, gravity: bool = True) -> None:
        src = robot.model
        axes = local_axes(src)
        model = pin.Model()
        model.gravity = src.gravity if gravity else pin.Motion.Zero()
        parent = 0
        rotor_v, joint_v, rotor_q, joint_q = [], [], [], []
        for i in range(1, src.njoints):
            k = i - 1
            rid = model.addJoint(
                parent,
                pin.JointModelRevoluteUnaligned(axes[k]),
                src.jointPlacements[i],
                f"rotor_{src.names[i]}",
            )
            rotor = pin.Inertia(0.0, np.zeros(3), robot.rotor_inertia[k] * np.outer(axes[k], axes[k]))
            model.appendBodyToJoint(rid, rotor, pin.SE3.Identity())
            jid = model.addJoint(parent, src.joints[i], src.jointPlacements[i], src.names[i])
            model.appendBodyToJoint(jid, src.inertias[i], pin.SE3.Identity())
            rotor_v.append(model.joints[rid].idx_v)
            rotor_q.append(model.joints[rid].idx_q)
            joint_v.append(model.joints[jid].idx_v)
            joint_q.append(model.joints[jid].idx_q)
            parent = jid
        self.robot = robot
        self.model = model
        self.data = model.createData()
        self.rotor_v = np.array(rotor_v)
        self.joint_v = np.array(joint_v)
        self._rotor_q = np.array(rotor_q)
        self._joint_q = np.array(joint_q)
        self._src_q = np.array([src.joints[i].idx_q for i in range(1, src.njoints)])
        self._src_nq = np.array([src.joints[i].nq for i in range(1, src.njoints)])
        n = robot.n
        self.G = np.zeros((model.nv, n))
        self.G[self.rotor_v, np.arange(n)] = robot.gear_ratio
        self.G[self.joint_v, np.arange(n)] = 1.0

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Configuration of the augmented model: rotor angles `N_i q_i`, joints as in `robot`."""
        q = check_vector(q, self.robot.n, "q")
        cfg = self.robot.configuration(q)
        out = np.empty(self.model.nq)
        out[self._rotor_q] = self.robot.gear_ratio * q
        for k in range(self.robot.n):
            a, m = self._src_q[k], self._src_nq[k]
            out[self._joint_q[k] : self._joint_q[k] + m] = cfg[a : a + m]
        return out

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """`G^T M_aug G` [kg m^2], (n, n)."""
        M = _symmetric(pin.crba(self.model, self.data, self.configuration(q)))
        return self.G.T @ M @ self.G

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """`G^T b_aug(q, G qd)` [N m], (n,): Coriolis, centrifugal and gravity torques."""
        v = check_vector(v, self.robot.n, "v")
        return self.G.T @ pin.nonLinearEffects(self.model, self.data, self.configuration(q), self.G @ v)

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """`qdd` [rad/s^2] by a dense solve of the projected dynamics (the naive way)."""
        tau = check_vector(tau, self.robot.n, "tau")
        return np.linalg.solve(self.mass_matrix(q), tau - self.bias(q, v))

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Generalised forces of every augmented joint, (2n,) [N m] (RNEA of the augmented model).

        `result[joint_v]` are the link-side joint torques (what a joint torque
        sensor measures), `result[rotor_v]` the motor torques on the rotors
        (rotor side); `G^T result` is the joint-side motor torque.
        """
        v = check_vector(v, self.robot.n, "v")
        qdd = check_vector(qdd, self.robot.n, "qdd")
        return pin.rnea(self.model, self.data, self.configuration(q), self.G @ v, self.G @ qdd).copy()

    def joint_torque(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Link-side joint torques under motor torque `tau`, (n,) [N m]."""
        return self.inverse_dynamics(q, v, self.forward_dynamics(q, v, tau))[self.joint_v]

"""Simulated runs: the exact plant under motion control, with faults and noise, sampled into a `Log`.

Sampling (what a digital controller with joint torque sensors sees):

- `K = duration / dt` samples at `t_k = k dt`, `k = 0 .. K-1`; `duration` must
  be a whole number of samples (to 1e-9 relative), else `InputError`.
- At `t_k` the controller reads the true state and commands `tau_m_k`; the
  torque reaching the joints, `tau_m_k + f(t_k) + motor noise_k`, is held
  over `[t_k, t_k+1)` (zero-order hold; actuator faults are sampled with the
  command), and the state is advanced by fixed-step RK4 (`substeps` steps).
- The sensed joint torque at `t_k` is the corrected eq. (6) at the state of
  `t_k` with the held torque, plus the sensor fault at `t_k` and noise;
  `q_k` is the encoder reading of the true angle.

So `J d/dt(T(q) qd) = tau_m + f + motor noise - tau_J_true` holds exactly at
every sample (eq. (5)). External forces on the links (`contacts`, see
`simulation/contacts.py`) are held over the sample too; they enter the link
dynamics (`M qdd + C qd + g = tau_m + f + tau_ext`) and so the sensed
`tau_J`, not eq. (5). The plant does not enforce joint limits (the
controller keeps the motion inside them).

Friction (`friction=`, e.g. a `jtfdi.FrictionModel`) acts on the rotor side at
the true velocity: the torque reaching the joints is
`tau_m + f + motor noise - f_fric(qd)`, evaluated at every RK4 stage (friction
is a force of the state, not part of the held command), and `tau_J` follows
corrected eq. (6) with that torque, so
`J d/dt(T qd) = tau_m + f + motor noise - f_fric(qd) - tau_J_true` at every
sample. The log keeps `f_fric` at the samples as `extra["friction_true"]` and
the model in `metadata["friction"]`. The default controller is computed torque
on the plant's own model, friction included. Without friction the run is
bit for bit what it was before friction existed.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._checks import check_vector, integer
from ..exceptions import InputError, SimulationError
from ..io.log import Log
from ..model.robot import Robot
from .contacts import ContactForces, ExternalForce, check_contacts
from .control import ComputedTorque, Controller, SineReference
from .faults import Fault, check_faults, fault_signals
from .noise import Noise
from .plant import FrictionLaw, Plant, RotorModel, check_rotor_model

#: Relative tolerance on `duration / dt` being a whole number.
DURATION_RTOL = 1e-9


def sample_count(duration: float, dt: float) -> int:
    """Number of samples `K = duration / dt` of a run.

    Args:
        duration: length of the run [s], > 0.
        dt: sample period [s], > 0.

    Returns:
        `K >= 1`, with samples at `k dt`, `k = 0 .. K-1`.

    Raises:
        InputError: non-finite or non-positive values, or `duration` not a
            whole number of `dt` to 1e-9 relative.
    """
    for name, x in (("duration", duration), ("dt", dt)):
        if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)):
            raise InputError(f"`{name}` must be a number, got {x!r}")
        if not (math.isfinite(x) and x > 0):
            raise InputError(f"`{name}` must be finite and > 0, got {x!r}")
    ratio = float(duration) / float(dt)
    K = round(ratio)
    if K < 1 or abs(ratio - K) > DURATION_RTOL * ratio:
        raise InputError(
            f"`duration` = {duration!r} s is not a whole number of samples of `dt` = {dt!r} s "
            f"(duration / dt = {ratio!r}); choose e.g. duration = {max(K, 1) * dt!r}"
        )
    return K


#: The arrays a run holds per sample and joint (t aside): q, qd, tau_m, tau_J, the true torques and
#: working copies; a generous count, so that the check refuses only what cannot fit.
_ARRAYS_PER_SAMPLE = 8


def _check_memory(K: int, n: int, duration: float, dt: float) -> int:
    """`K`, once a run of `K` samples is known to fit in this machine's memory (checked before allocating).

    Raises:
        InputError: `K` samples of `n` joints need more than the physical memory.
    """
    need = 8.0 * K * (n * _ARRAYS_PER_SAMPLE + 1)
    try:
        have = float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):  # not a POSIX system: no bound known
        return K
    if need > have:
        raise InputError(
            f"a run of {duration!r} s at dt = {dt!r} s is {K:.3g} samples of {n} joints, about "
            f"{need / 1e9:.3g} GB, beyond this machine's {have / 1e9:.3g} GB: shorten `duration` "
            "or raise `dt`"
        )
    return K


def simulate(
    robot: Robot,
    duration: float,
    dt: float = 1e-3,
    *,
    controller: Controller | None = None,
    faults: Iterable[Fault] = (),
    noise: Noise | None = None,
    q0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    seed: int = 0,
    rotor_model: RotorModel = "exact",
    alpha: float = 0.1,
    substeps: int = 1,
    gravity: bool = True,
    max_speed: float = 1e3,
    progress: Callable[[float], None] | None = None,
    contacts: Iterable[ExternalForce] = (),
    friction: FrictionLaw | None = None,
) -> Log:
    """Simulate the arm with exact rotor dynamics under motion control, faults and noise.

    Args:
        robot: the robot.
        duration: length of the run [s], a whole number of `dt` (see `sample_count`).
        dt: sample period [s].
        controller: `(t, q, v) -> tau_m` (n,) [N m], joint side, called once per
            sample with the true state; default: `ComputedTorque` on this plant
            tracking `SineReference.random(robot, q0=q0, alpha=alpha)` (seeded by `seed`).
        faults: actuator and sensor faults (`StepFault`, `RampFault`, ...).
        noise: sensor and motor noise (default: none).
        q0: (n,) initial joint angles [rad] (default `robot.neutral()`).
        v0: (n,) initial joint velocities [rad/s] (default zero).
        seed: seeds the noise and the default reference.
        rotor_model: `"exact"` (ERRATA 2) or `"armature"` (Pinocchio's diagonal approximation).
        alpha: velocity bound of the default reference [rad/s].
        substeps: RK4 steps per sample.
        gravity: whether gravity acts.
        max_speed: `||v||` above which the run is declared diverged [rad/s].
        progress: called with the fraction done (0..1) about a hundred times per run.
        contacts: external wrenches on the links (`ExternalForce`), held over each
            sample like the torque; the forward dynamics take them as Pinocchio's `fext`,
            so `M qdd + C qd + g = tau_m + f + tau_ext`, and the sensed joint torque is
            corrected eq. (6) with that `qdd`. The log then records `tau_ext_true = J_c^T F`
            and `metadata["contacts"]`; without contacts the run is the same as before,
            bit for bit.
        friction: rotor-side friction `f_fric(qd)` of the drives (a `jtfdi.FrictionModel`
            or any object with `torque(qd)` and `to_dict()`); None: none.

    Returns:
        The log: measured `q`, `tau_m`, `tau_J` and the truth.

    Raises:
        InputError: bad arguments, or a controller output of the wrong shape or not finite.
        SimulationError: the state blew up (`||v|| > max_speed` or not finite).
    """
    if not isinstance(robot, Robot):
        raise InputError(f"`robot` must be a jtfdi.Robot, got {type(robot).__name__}")
    K, dt = _check_memory(sample_count(duration, dt), robot.n, duration, float(dt)), float(dt)
    substeps, seed = integer(substeps, "substeps", 1), integer(seed, "seed", 0)
    rotor_model = check_rotor_model(rotor_model)
    noise = _check_options(max_speed, noise, controller)
    n = robot.n
    q = robot.neutral() if q0 is None else check_vector(q0, n, "q0").copy()
    v = np.zeros(n) if v0 is None else check_vector(v0, n, "v0").copy()
    faults = check_faults(robot, faults)
    contacts = check_contacts(robot, contacts)
    resolution = noise.resolution(n)

    plant = Plant(robot, rotor_model, gravity=gravity, friction=friction)
    t = np.arange(K) * dt
    forces = ContactForces(robot, plant.model, contacts, t) if contacts else None
    f, f_sensor = fault_signals(robot, faults, t)
    noise_seed, reference_seed = np.random.SeedSequence(seed).spawn(2)
    n_tau_J, n_tau_m = noise.sample(n, K, noise_seed)
    default = controller is None
    if controller is None:
        rng = np.random.default_rng(reference_seed)
        controller = ComputedTorque(plant, SineReference.random(robot, q0=q, alpha=alpha, rng=rng))

    table = _reference_table(controller, t) if default else None
    fd = _forward_dynamics(plant, forces)
    run = _Run(plant, controller, table, fd, forces, dt, substeps, float(max_speed))
    Q, V, TAU_M, TAU, A = run.integrate(t, q, v, f + n_tau_m, progress)

    F, tau_J_true = _joint_torque(plant, t, Q, V, TAU, A)
    metadata = _metadata(
        robot,
        duration=duration,
        rotor_model=rotor_model,
        gravity=gravity,
        seed=seed,
        substeps=substeps,
        controller=_describe(controller, default),
        alpha=float(alpha) if default else None,
        noise=noise,
        resolution=resolution,
        faults=faults,
        contacts=contacts,
        friction=friction,
    )
    return Log(
        t=t,
        q=Q.copy() if resolution is None else np.round(Q / resolution) * resolution,
        tau_m=TAU_M,
        tau_J=tau_J_true + f_sensor + n_tau_J,
        robot=robot.name,
        joint_names=robot.joint_names,
        dt=dt,
        q_true=Q,
        v_true=V,
        tau_J_true=tau_J_true,
        f=f,
        f_sensor=f_sensor,
        tau_m_noise=n_tau_m,
        tau_ext_true=None if forces is None else forces.joint_torques(Q),
        fault_labels=tuple(fault.describe(robot) for fault in faults),
        metadata=metadata,
        extra={} if F is None else {"friction_true": F},
    )


def _metadata(
    robot: Robot,
    *,
    duration: float,
    rotor_model: str,
    gravity: bool,
    seed: int,
    substeps: int,
    controller: str,
    alpha: float | None,
    noise: Noise,
    resolution: np.ndarray | None,
    faults: Iterable[Fault],
    contacts: Iterable[ExternalForce],
    friction: FrictionLaw | None,
) -> dict[str, Any]:
    """The log's metadata: how the run was made, and what a detector may assume of it."""
    metadata: dict[str, Any] = {
        "source": "jtfdi.simulate",
        "jtfdi_version": _version(),
        "duration": float(duration),
        "rotor_model": rotor_model,
        "gravity": bool(gravity),
        "seed": seed,
        "substeps": substeps,
        "integrator": "RK4, zero-order hold of the torque over each sample",
        "torque_timing": "after",
        "controller": controller,
        "alpha": alpha,
        "noise": noise.to_dict(),
        # What a detector may assume (jtfdi.diagnose reads them): the bounds of the bounded noise
        # (sensor and motor, both rotor-side torques), and the encoder resolution.
        "noise_bound": float(noise.torque_bound + noise.motor_bound),
        "q_resolution": None if resolution is None else resolution.tolist(),
        "faults": [fault.to_dict(robot) for fault in faults],
        "gear_ratio": robot.gear_ratio.tolist(),
        "rotor_inertia": robot.rotor_inertia.tolist(),
    }
    if contacts:
        metadata["contacts"] = [contact.to_dict() for contact in contacts]
    if friction is not None:
        metadata["friction"] = friction.to_dict()
    return metadata


def _joint_torque(
    plant: Plant, t: np.ndarray, Q: np.ndarray, V: np.ndarray, TAU: np.ndarray, A: np.ndarray
) -> tuple[np.ndarray | None, np.ndarray]:
    """The drives' friction (None without a model) and the joint torque of corrected eq. (6) [N m].

    Raises:
        SimulationError: the joint torque is not finite (singular dynamics).
    """
    F = None if plant.friction is None else plant.friction_torque(V)
    tau_J_true = TAU - plant.rotor_torques(Q, V, A) if F is None else TAU - F - plant.rotor_torques(Q, V, A)
    if not np.all(np.isfinite(tau_J_true)):
        k = int(np.flatnonzero(~np.all(np.isfinite(tau_J_true), axis=1))[0])
        raise SimulationError(
            f"joint torque not finite at t = {t[k]:.6g} s (sample {k}): the dynamics are singular"
        )
    return F, tau_J_true


ForwardDynamics = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _forward_dynamics(plant: Plant, forces: ContactForces | None) -> ForwardDynamics:
    """`(q, v, tau) -> qdd` of the plant, with the held contact wrenches if any."""
    if forces is None:
        return plant.aba
    if plant.friction is None:
        return forces.aba
    fric = plant.friction  # contacts and friction: the wrenches' ABA driven by tau - f_fric(v), as Plant.aba

    def fd(q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return forces.aba(q, v, tau - fric.torque(v))

    return fd


@dataclass
class _Run:
    """One run's integration: the controller, RK4 with the torque held over each sample.

    Attributes:
        plant: the plant (its `rnea` serves the tabulated default controller).
        controller: `(t, q, v) -> tau_m`.
        table: the default reference `(q_ref, v_ref, a_ref)` tabulated at the sample
            times, or None for any other controller.
        fd: forward dynamics `(q, v, tau) -> qdd`.
        forces: the contact wrenches, held at each sample, or None.
        dt: sample period [s].
        substeps: RK4 steps per sample.
        max_speed: `||v||` above which the run has diverged [rad/s].
    """

    plant: Plant
    controller: Controller
    table: tuple[np.ndarray, ...] | None
    fd: ForwardDynamics
    forces: ContactForces | None
    dt: float
    substeps: int
    max_speed: float

    def integrate(
        self,
        t: np.ndarray,
        q: np.ndarray,
        v: np.ndarray,
        disturbance: np.ndarray,
        progress: Callable[[float], None] | None,
    ) -> tuple[np.ndarray, ...]:
        """States, commands, applied torques and accelerations at each sample time.

        Args:
            t: (K,) sample times [s].
            q: (n,) initial joint angles [rad].
            v: (n,) initial joint velocities [rad/s].
            disturbance: (K, n) torque added to the command: actuator faults and motor
                noise [N m].
            progress: called with the fraction done, or None.

        Returns:
            `(Q, V, TAU_M, TAU, A)`, each (K, n).

        Raises:
            InputError: a controller output of the wrong shape or not finite.
            SimulationError: `||v||` beyond `max_speed` or not finite.
        """
        K, n = disturbance.shape
        Q, V, TAU_M, TAU, A = (np.empty((K, n)) for _ in range(5))
        speed2 = self.max_speed**2
        every = max(1, K // 100)
        for k in range(K):
            if progress is not None and k % every == 0:
                progress(k / K)
            Q[k] = q
            V[k] = v
            tau_m = self._command(k, float(t[k]), q, v)
            TAU_M[k] = tau_m
            tau = tau_m + disturbance[k]
            TAU[k] = tau
            if self.forces is not None:
                self.forces.hold(k)
            a1 = self.fd(q, v, tau)
            A[k] = a1
            if k == K - 1:
                break
            q, v = self._step(q, v, tau, a1)
            vv = v @ v
            if not vv <= speed2:
                raise SimulationError(
                    f"simulation diverged at t = {t[k + 1]:.6g} s (sample {k + 1} of {K}): "
                    f"||v|| = {math.sqrt(vv) if math.isfinite(vv) else vv} rad/s exceeds max_speed = "
                    f"{self.max_speed} rad/s; the integration is unstable or the controller drives the arm "
                    f"away: reduce `dt`, raise `substeps`, or lower the controller gains"
                )
        if progress is not None:
            progress(1.0)
        return Q, V, TAU_M, TAU, A

    def _command(self, k: int, tk: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The motor torque of sample `k` (the default controller from its table)."""
        if self.table is not None:
            controller = self.controller
            assert isinstance(controller, ComputedTorque)
            table = self.table
            a_cmd = table[2][k] + controller.kd * (table[1][k] - v) + controller.kp * (table[0][k] - q)
            return self.plant.rnea(q, v, a_cmd)
        return _checked_output(self.controller(tk, q.copy(), v.copy()), q.size, tk)

    def _step(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, a1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """`substeps` RK4 steps over one sample with `tau` held; `a1` is `fd(q, v, tau)`."""
        fd = self.fd
        h = self.dt / self.substeps
        h2 = 0.5 * h
        h6 = h / 6.0
        for s in range(self.substeps):
            if s:
                a1 = fd(q, v, tau)
            q2 = q + h2 * v
            v2 = v + h2 * a1
            a2 = fd(q2, v2, tau)
            q3 = q + h2 * v2
            v3 = v + h2 * a2
            a3 = fd(q3, v3, tau)
            q4 = q + h * v3
            v4 = v + h * a3
            a4 = fd(q4, v4, tau)
            q = q + h6 * (v + 2.0 * (v2 + v3) + v4)
            v = v + h6 * (a1 + 2.0 * (a2 + a3) + a4)
        return q, v


def _check_options(max_speed: object, noise: Noise | None, controller: object) -> Noise:
    """Check `max_speed`, `noise` and `controller`; the noise model (default: none)."""
    if isinstance(max_speed, bool) or not (isinstance(max_speed, (int, float)) and max_speed > 0):
        raise InputError(f"`max_speed` must be a number > 0, got {max_speed!r}")
    if noise is None:
        noise = Noise()
    elif not isinstance(noise, Noise):
        raise InputError(f"`noise` must be a jtfdi.Noise, got {type(noise).__name__}")
    if controller is not None and not callable(controller):
        raise InputError(f"`controller` must be callable (t, q, v) -> tau_m, got {controller!r}")
    return noise


def _reference_table(controller: Controller, t: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """Tabulate the default controller's reference at all sample times (same values, faster)."""
    if not (isinstance(controller, ComputedTorque) and isinstance(controller.reference, SineReference)):
        return None
    return controller.reference.sample(t)


def _describe(controller: Controller, default: bool) -> str:
    """A stable description (no memory addresses, so equal runs have equal metadata)."""
    if default:
        return "default: ComputedTorque(kp=100, kd=20) tracking SineReference.random"
    if isinstance(controller, ComputedTorque):
        return repr(controller)
    name = getattr(controller, "__qualname__", type(controller).__qualname__)
    return f"{getattr(controller, '__module__', type(controller).__module__)}.{name}"


def _checked_output(tau_m: object, n: int, t: float) -> np.ndarray:
    try:
        return check_vector(tau_m, n, "controller(t, q, v)").copy()
    except InputError as err:
        raise InputError(f"{err} (at t = {t} s)") from err


def _version() -> str:
    try:
        return importlib.metadata.version("jtfdi")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"

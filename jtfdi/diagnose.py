"""Batch diagnosis of a log: the same observer, thresholds and signatures as `Detector`, vectorised.

For a regularly sampled log the observer's recursion is linear per joint
except for the small `Td(q, v) v` term: the batch form precomputes the joint
axes of every sample by vectorised forward kinematics, then solves the
recursion as a fixed point: filter (scipy.signal.lfilter, exact FOH
coefficients), recompute the `Td` term from the new velocity estimate,
repeat until the estimate stops changing (to 1e-13 of its scale). The
result is the streaming detector's, sample for sample, to rounding. An
irregularly sampled log runs through `Detector.update` sample by sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.signal import lfilter

from .exceptions import InputError, LogError
from .observer import Detector, FaultEvent, foh_matrices, settling_time, signature
from .robot import Robot
from .thresholds import ThresholdConstants


@dataclass(frozen=True)
class Diagnosis:
    """Residuals, thresholds, signatures and events of one log.

    Attributes:
        robot: robot name.
        joint_names: (n,) joint names.
        t: (T,) sample times [s].
        q_tilde: (T, n) residuals q - q_hat [rad].
        threshold: (T, n) thresholds l_i(t) (eq. 40; eq. 39 with measured velocity).
        h: (T, n) bool, residual above threshold.
        r: (T, n) bool, signatures (eq. 27).
        v: (T, n) observer velocity estimates [rad/s].
        s: (T, n) composite error qd - v with measured velocity, else None [rad/s].
        events: first sample of each joint's signature, with amplitude estimates.
        constants: the threshold constants.
        iterations: fixed-point iterations of the batch solve (0: sample by sample).
    """

    robot: str
    joint_names: tuple[str, ...]
    t: np.ndarray
    q_tilde: np.ndarray
    threshold: np.ndarray
    h: np.ndarray
    r: np.ndarray
    v: np.ndarray
    s: np.ndarray | None
    events: tuple[FaultEvent, ...]
    constants: ThresholdConstants
    iterations: int

    @property
    def residual(self) -> np.ndarray:
        """(T, n) the residual the thresholds apply to: q_tilde, or s with measured velocity."""
        return self.q_tilde if self.s is None else self.s

    @property
    def isolated_joint(self) -> int | None:
        """0-based index of the first isolated joint, or None if no event."""
        return self.events[0].joint if self.events else None

    @property
    def ratio(self) -> np.ndarray:
        """(T, n) |residual| / threshold (inf where the threshold is 0 and the residual is not)."""
        res = np.abs(self.residual)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(
                self.threshold > 0,
                res / np.where(self.threshold > 0, self.threshold, 1.0),
                np.where(res > 0, np.inf, 0.0),
            )
        return out

    def plot(
        self, path: str | Path | None = None, *, title: str | None = None, fault_time: float | None = None
    ) -> Any:
        """Residuals with their +-l_i(t) band and the signatures, as the paper's Figs. 2-4.

        Args:
            path: where to save the figure (PNG, PDF, ...); not saved if None.
            title: figure title.
            fault_time: draw a vertical line at the fault's onset [s].

        Returns:
            The matplotlib Figure.
        """
        from .plots import plot_diagnosis

        return plot_diagnosis(self, path=path, title=title, fault_time=fault_time)


def _axis_data(robot: Robot) -> tuple[list[np.ndarray], np.ndarray]:
    """Joint placement rotations and local joint axes of the chain (for batch kinematics)."""
    model = robot.model
    data = model.createData()
    q0 = np.zeros(robot.n)
    pin.computeJointJacobians(model, data, robot.configuration(q0))
    Z0 = data.J[3:6].copy()
    placements = [model.jointPlacements[i].rotation.copy() for i in range(1, model.njoints)]
    local = np.stack([data.oMi[i].rotation.T @ Z0[:, i - 1] for i in range(1, model.njoints)], axis=1)
    return placements, local


def axes_batch(robot: Robot, Q: np.ndarray) -> np.ndarray:
    """Joint axes z_k in the world frame for many configurations, by vectorised kinematics.

    Args:
        robot: the robot.
        Q: (K, n) joint angles [rad].

    Returns:
        (K, 3, n) axes; `[k, :, i]` equals `robot.axes(Q[k])[:, i]`.
    """
    placements, local = _axis_data(robot)
    K = Q.shape[0]
    R = np.broadcast_to(np.eye(3), (K, 3, 3))
    Z = np.empty((K, 3, robot.n))
    for i in range(robot.n):
        B = R @ placements[i]
        a = local[:, i]
        Z[:, :, i] = B @ a
        # Rodrigues rotation about the local axis a by q_i.
        c, s = np.cos(Q[:, i]), np.sin(Q[:, i])
        ax = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        rot = np.eye(3)[None] + s[:, None, None] * ax[None] + (1.0 - c)[:, None, None] * (ax @ ax)[None]
        R = B @ rot
    return Z


def _Tdot_times(Z: np.ndarray, V: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Td(q_k, v_k) v_k for every sample, closed form (ERRATA section 1).

    `zd_m = omega_{m-1} x z_m` with `omega_{m-1} = sum_{l<m} v_l z_l` (the
    inclusive sum gives the same cross product), then
    `Td = tril(Zd^T Z + Z^T Zd, -1) / N_i`.
    """
    W = np.cumsum(Z * V[:, None, :], axis=2)
    Zd = np.cross(W, Z, axis=1)
    G = np.einsum("kai,kaj->kij", Zd, Z)
    Td = (G + G.transpose(0, 2, 1)) * mask
    return np.einsum("kij,kj->ki", Td, V)


def _unit_lower_solve(T: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solve T x = b for unit lower-triangular T, vectorised over the first axis."""
    n = T.shape[-1]
    X = np.empty_like(B)
    for i in range(n):
        X[:, i] = B[:, i] - np.einsum("kj,kj->k", T[:, i, :i], X[:, :i])
    return X


def check_log(robot: Robot, log: Any) -> None:
    """Check that a log belongs to a robot and is well formed.

    Raises:
        LogError: joint count or names differ, shapes disagree, time not increasing, non-finite data.
    """
    names = tuple(getattr(log, "joint_names", ()))
    if len(names) != robot.n:
        raise LogError(
            f"log has {len(names)} joints ({', '.join(names)}), robot '{robot.name}' has {robot.n} "
            f"({', '.join(robot.joint_names)})"
        )
    if names != robot.joint_names:
        raise LogError(
            f"log joints {', '.join(names)} differ from robot '{robot.name}' joints "
            f"{', '.join(robot.joint_names)}"
        )
    t = np.asarray(log.t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise LogError(f"log `t` must be (T,) with T >= 2, got shape {t.shape}")
    for name in ("q", "tau_m", "tau_J"):
        arr = np.asarray(getattr(log, name), dtype=float)
        if arr.shape != (t.size, robot.n):
            raise LogError(f"log `{name}` must have shape ({t.size}, {robot.n}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise LogError(
                f"log `{name}` has non-finite values at samples "
                f"{np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[:5].tolist()}"
            )
    if not np.all(np.isfinite(t)):
        raise LogError("log `t` has non-finite values")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise LogError(
            f"log `t` must increase strictly: t[{bad[0] + 1}] = {t[bad[0] + 1]!r} after "
            f"t[{bad[0]}] = {t[bad[0]]!r}"
        )


def diagnose(
    robot: Robot,
    log: Any,
    *,
    qd: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    batch: bool = True,
    max_iterations: int = 60,
    **detector_options: Any,
) -> Diagnosis:
    """Run the detector over a whole log.

    Args:
        robot: the robot model (its joints must match the log's).
        log: a `jtfdi.Log` (or any object with `t`, `q`, `tau_m`, `tau_J`, `joint_names`).
        qd: (T, n) measured joint velocities [rad/s], for `velocity="measured"`.
        v0: (n,) initial velocity estimate [rad/s] (default 0).
        batch: use the vectorised solve for regularly sampled logs (False: sample by sample).
        max_iterations: limit of the batch fixed point before falling back to the streaming loop.
        **detector_options: `k`, `L`, `alpha`, `noise_bound`, `velocity`, ... of `Detector`.

    Returns:
        The diagnosis.

    Raises:
        LogError: the log does not belong to the robot or is malformed.
        InputError: bad detector options or `qd` of the wrong shape.
    """
    check_log(robot, log)
    det = Detector(robot, **detector_options)
    t = np.asarray(log.t, dtype=float)
    Q = np.asarray(log.q, dtype=float)
    U = (np.asarray(log.tau_m, dtype=float) - np.asarray(log.tau_J, dtype=float)) / robot.J
    K, n = Q.shape
    if det.velocity == "measured":
        if qd is None:
            raise InputError("`qd` (T, n) is required with velocity='measured'")
        qd = np.asarray(qd, dtype=float)
        if qd.shape != (K, n) or not np.all(np.isfinite(qd)):
            raise InputError(f"`qd` must be finite with shape ({K}, {n}), got {qd.shape}")
    elif qd is not None:
        raise InputError("`qd` given but velocity is not 'measured'")
    det.reset(t[0], Q[0], v0)
    dts = np.diff(t)
    regular = bool(np.all(np.abs(dts - dts[0]) <= 1e-12 * dts[0]))
    if batch and regular:
        result = _batch(det, t, Q, U, qd, max_iterations)
        if result is not None:
            return result
    return _streaming(det, log, qd)


def _streaming(det: Detector, log: Any, qd: np.ndarray | None) -> Diagnosis:
    K = len(log.t)
    steps = [
        det.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j], None if qd is None else qd[j])
        for j in range(K)
    ]
    return Diagnosis(
        robot=det.robot.name,
        joint_names=det.robot.joint_names,
        t=np.asarray(log.t, dtype=float).copy(),
        q_tilde=np.array([s.q_tilde for s in steps]),
        threshold=np.array([s.threshold for s in steps]),
        h=np.array([s.h for s in steps]),
        r=np.array([s.r for s in steps]),
        v=np.array([s.v for s in steps]),
        s=None if qd is None else np.array([s.s for s in steps]),
        events=tuple(det.events),
        constants=det.constants,
        iterations=0,
    )


def _batch(
    det: Detector, t: np.ndarray, Q: np.ndarray, U: np.ndarray, qd: np.ndarray | None, max_iterations: int
) -> Diagnosis | None:
    robot = det.robot
    K, n = Q.shape
    k = det.k
    h = float(t[1] - t[0])
    mask = robot._mask
    Z = axes_batch(robot, Q)
    T = np.eye(n)[None] + np.einsum("kai,kaj->kij", Z, Z) * mask
    F = foh_matrices(k, det.L, h)
    phi_w, g0_w, g1_w = F[:, 0, 0], F[:, 0, 2], F[:, 0, 4]
    state = det.state
    w0, qh0, v_prev0 = state["w"], state["q_hat"], state["v"]
    V = np.zeros((K, n))
    V[0] = v_prev0
    W = np.empty((K, n))
    QH = np.empty((K, n))
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007
        Vp = np.vstack([v_prev0[None], V[:-1]])
        E = _unit_lower_solve(T, U - _Tdot_times(Z, Vp, mask)) - k * k * Q
        W[0] = w0
        QH[0] = qh0
        for i in range(n):
            x = g0_w[i] * E[:-1, i] + g1_w[i] * E[1:, i]
            W[1:, i] = lfilter([1.0], [1.0, -phi_w[i]], x, zi=[phi_w[i] * w0[i]])[0]
            xq = (
                F[i, 1, 0] * W[:-1, i]
                + F[i, 1, 2] * E[:-1, i]
                + F[i, 1, 3] * Q[:-1, i]
                + F[i, 1, 4] * E[1:, i]
                + F[i, 1, 5] * Q[1:, i]
            )
            QH[1:, i] = lfilter([1.0], [1.0, -F[i, 1, 1]], xq, zi=[F[i, 1, 1] * qh0[i]])[0]
        V_new = W + k * Q
        change = float(np.max(np.abs(V_new - V)))
        V = V_new
        if change <= 1e-13 * max(1.0, float(np.max(np.abs(V)))):
            break
    else:
        return None
    det._constants = det._make_constants(det._cd_for(h), det._s0)
    c = det.constants
    q_tilde = Q - QH
    tau = t - t[0]
    if qd is None:
        threshold = c.residual_threshold(tau)
        level = np.abs(q_tilde)
        s = None
    else:
        s = qd - V
        threshold = np.repeat(np.asarray(c.velocity_threshold(tau))[:, None], n, axis=1)
        level = np.abs(s)
    hmat = level > threshold
    r = signature(hmat)
    events = _events(robot, c, t, r, q_tilde)
    return Diagnosis(
        robot=robot.name,
        joint_names=robot.joint_names,
        t=t.copy(),
        q_tilde=q_tilde,
        threshold=threshold,
        h=hmat,
        r=r,
        v=V,
        s=s,
        events=events,
        constants=c,
        iterations=iterations,
    )


def _events(
    robot: Robot, c: ThresholdConstants, t: np.ndarray, r: np.ndarray, q_tilde: np.ndarray
) -> tuple[FaultEvent, ...]:
    """Events from the signature array, amplitudes as `Detector.events` computes them."""
    out = []
    for i in range(robot.n):
        hits = np.flatnonzero(r[:, i])
        if not hits.size:
            continue
        j = int(hits[0])
        est = robot.J[i] * c.k * c.L[i] * q_tilde[:, i]
        window = est[j:][t[j:] - t[j] >= settling_time(c.k, float(c.L[i]))]
        settled = window.size > 0
        out.append(
            FaultEvent(
                joint=i,
                joint_name=robot.joint_names[i],
                t=float(t[j]),
                amplitude=float(np.mean(window)) if settled else float(est[-1]),
                amplitude_std=float(np.std(window, ddof=1)) if window.size > 1 else math.nan,
                amplitude_bound=float(c.min_detectable[i]),
                settled=settled,
                samples=int(window.size) if settled else 1,
            )
        )
    return tuple(sorted(out, key=lambda e: (e.t, e.joint)))

"""Batch diagnosis of a log: the same observer, thresholds and signatures as `Detector`, vectorised.

For a regularly sampled log the observer's recursion is linear per joint
except for the small `Td(q, v) v` term. The batch form takes the log in
blocks of `BLOCK` samples: the joint axes of every sample by vectorised
forward kinematics, then the recursion as a fixed point: filter
(scipy.signal.lfilter, exact FOH coefficients), recompute the `Td` term from
the new velocity estimates, repeat until they stop changing (to 1e-13 of
their scale); the block's last state starts the next. `Td v` and the solve
with `T` are O(n) per sample (ERRATA section 1's closed form), and memory
beyond the (T, n) results is per block. The result is the streaming
detector's, sample for sample, to rounding. An irregularly sampled log runs
through `Detector.update` sample by sample.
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
        iterations: fixed-point iterations of the batch solve, the most any block took
            (0: sample by sample).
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


def _chain(robot: Robot) -> list[np.ndarray]:
    """Per joint i, `C_i^T` with `C_i = [P_i, P_i [a]x, P_i [a]x^2, P_i a]` (3, 10), a its local axis.

    With `B = R_{i-1} P_i` (R_{i-1} the rotation of joint i-1's frame, P_i joint i's
    placement), `R_{i-1} C_i = [B, B [a]x, B [a]x^2, z_i]`, and Rodrigues' formula gives
    `R_i = B Rot(a, q_i) = B + sin(q_i) B [a]x + (1 - cos(q_i)) B [a]x^2` (a = 0, a
    prismatic joint, gives R_i = B and z_i = 0).
    """
    placements, local = _axis_data(robot)
    out = []
    for P, a in zip(placements, local.T, strict=True):
        ax = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        C = np.concatenate((P, P @ ax, P @ ax @ ax, (P @ a)[:, None]), axis=1)
        out.append(np.ascontiguousarray(C.T))
    return out


def _axes(chain: list[np.ndarray], Q: np.ndarray) -> np.ndarray:
    """Joint axes for many configurations, (3, n, m) from Q (n, m) [rad]: `[:, i, j]` is z_i at q_j.

    Rotations are kept as (3, 3, m) arrays, samples last: a product with a constant
    matrix is one BLAS product per row, and the products with sin q, cos q run along
    contiguous samples.
    """
    n, m = Q.shape
    Z = np.empty((3, n, m))
    R = np.zeros((3, 3, m))
    for a in range(3):
        R[a, a] = 1.0
    for i, CT in enumerate(chain):
        Y = np.matmul(CT, R)  # (3, 10, m): row a of [B, B [a]x, B [a]x^2, z_i] per sample
        Z[:, i] = Y[:, 9]
        if i == n - 1:
            break
        R = Y[:, 3:6] * np.sin(Q[i])
        R += Y[:, 0:3]
        R += Y[:, 6:9] * (1.0 - np.cos(Q[i]))
    return Z


def axes_batch(robot: Robot, Q: np.ndarray) -> np.ndarray:
    """Joint axes z_k in the world frame for many configurations, by vectorised kinematics.

    Args:
        robot: the robot.
        Q: (K, n) joint angles [rad].

    Returns:
        (K, 3, n) axes; `[k, :, i]` equals `robot.axes(Q[k])[:, i]`.
    """
    Q = np.asarray(Q, dtype=float)
    return _axes(_chain(robot), np.ascontiguousarray(Q.T)).transpose(2, 0, 1).copy()


def _Tdot_times(Z: np.ndarray, V: np.ndarray, inv_N: np.ndarray) -> np.ndarray:
    """Td(q_j, v_j) v_j for many samples, (n, m), from Z (3, n, m) and V (n, m) (ERRATA section 1).

    `Td = tril(Zd^T Z + Z^T Zd, -1) / N_i` with `zd_i = omega_{i-1} x z_i`,
    `omega_{i-1} = sum_{l<i} v_l z_l`. Applied to v, the `Zd^T Z` part gives
    `zd_i . omega_{i-1} = 0`, so `(Td v)_i = z_i . (sum_{j<i} v_j zd_j) / N_i`:
    O(n) per sample instead of the (n, n) matrix. The sums may include j = i
    (`z_i x z_i = 0`, `z_i . zd_i = 0`).
    """
    n = V.shape[0]
    # Running sums over joints as in-place adds: numpy's cumsum along a middle axis is 10x slower.
    W = Z * V
    for i in range(1, n):
        W[:, i] += W[:, i - 1]
    Zd = np.empty_like(Z)
    np.multiply(W[1], Z[2], out=Zd[0])
    Zd[0] -= W[2] * Z[1]
    np.multiply(W[2], Z[0], out=Zd[1])
    Zd[1] -= W[0] * Z[2]
    np.multiply(W[0], Z[1], out=Zd[2])
    Zd[2] -= W[1] * Z[0]
    Zd *= V
    for i in range(1, n):
        Zd[:, i] += Zd[:, i - 1]
    Zd *= Z
    P = Zd[0] + Zd[1]
    P += Zd[2]
    P *= inv_N[:, None]
    return P


def _unit_lower_solve(Z: np.ndarray, B: np.ndarray, inv_N: np.ndarray) -> np.ndarray:
    """Solve T(q_j) x_j = b_j for many samples, T = I + tril(Z^T Z, -1) / N_i, eq. (3).

    Z: (3, n, m) axes, B: (n, m). Forward substitution with the running vector
    `S_i = sum_{j<i} x_j z_j`, since `sum_{j<i} T_ij x_j = z_i . S_i / N_i`: O(n) per row.
    """
    n = B.shape[0]
    X = np.empty_like(B)
    X[0] = B[0]
    S = Z[:, 0] * X[0]
    for i in range(1, n):
        z = Z[:, i]
        X[i] = B[i] - inv_N[i] * np.einsum("am,am->m", z, S)
        if i < n - 1:
            S += z * X[i]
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
        **detector_options: `k`, `L`, `alpha`, `noise_bound`, `velocity`, `q_resolution`,
            `torque_timing`, ... of `Detector`; `torque_timing` defaults to the log's
            `metadata["torque_timing"]` when it has one ("after" for `jtfdi.simulate`).

    Returns:
        The diagnosis.

    Raises:
        LogError: the log does not belong to the robot or is malformed.
        InputError: bad detector options or `qd` of the wrong shape.
    """
    check_log(robot, log)
    timing = getattr(log, "metadata", {}).get("torque_timing") if hasattr(log, "metadata") else None
    if timing is not None and "torque_timing" not in detector_options:
        detector_options = {**detector_options, "torque_timing": timing}
    det = Detector(robot, **detector_options)
    t = np.asarray(log.t, dtype=float)
    Q = np.asarray(log.q, dtype=float)
    # As `Detector.update` computes it (times 1/J), so that batch and streaming see the same input.
    tau_m = np.asarray(log.tau_m, dtype=float)
    if det.torque_timing == "before":  # each reading pairs with the previous command
        tau_m = np.vstack([tau_m[:1], tau_m[:-1]])
    U = (tau_m - np.asarray(log.tau_J, dtype=float)) * (1.0 / robot.J)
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
    # Regular: every step is the mean step to 1e-12 of it, plus the rounding of the times
    # themselves (t = t0 + j dt rounded to doubles: steps jitter by an ulp of |t|).
    dts = np.diff(t)
    h = float((t[-1] - t[0]) / (K - 1))
    tol = 1e-12 * h + 4.0 * float(np.spacing(max(abs(t[0]), abs(t[-1]))))
    regular = bool(np.all(np.abs(dts - h) <= tol))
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


#: Samples per block of the batch solve: its (3, n, block) temporaries stay in cache, and
#: memory does not grow with the log.
BLOCK = 4096


def _groups(coefficients: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Joints sharing the same row of coefficients, as `(joints, row)` (one filter call each)."""
    rows, joint = np.unique(coefficients, axis=0, return_inverse=True)
    return [(np.flatnonzero(joint.reshape(-1) == g), rows[g]) for g in range(rows.shape[0])]


def _batch(
    det: Detector, t: np.ndarray, Q: np.ndarray, U: np.ndarray, qd: np.ndarray | None, max_iterations: int
) -> Diagnosis | None:
    """The observer over a regularly sampled log, block by block, each block a fixed point.

    In a block of samples the recursion of `Detector.update` is linear once the
    `Td(q_j, v_{j-1}) v_{j-1}` term is known: the velocity estimates are
    iterated (term from the latest estimates, solve, FOH filter of w) until they
    change by at most 1e-13 of their scale; q_hat is filtered once at the end.
    The block's last state starts the next block, as the next sample would.

    Returns:
        The diagnosis, or None if a block does not converge in `max_iterations`.
    """
    robot = det.robot
    K, n = Q.shape
    k = det.k
    k2 = k * k
    h = float((t[-1] - t[0]) / (K - 1))
    inv_N = 1.0 / robot.gear_ratio
    chain = _chain(robot)
    F = foh_matrices(k, det.L, h)  # (n, 2, 6): rows w, q_hat; columns w, q_hat, e0, q0, e1, q1
    w_filters = _groups(F[:, 0, [0, 2, 4]])
    q_filters = _groups(F[:, 1, [1]])
    cw, ce0, cq0, ce1, cq1 = (F[:, 1, c][:, None] for c in (0, 2, 3, 4, 5))
    state = det.state
    w_prev, qh_prev, v_prev = state["w"], state["q_hat"], state["v"]
    V_out = np.empty((K, n))
    QT_out = np.empty((K, n))
    # Sample 0, the reset: it only sets the input e.
    q_prev = Q[0].copy()
    Z = _axes(chain, q_prev[:, None])
    e_prev = _unit_lower_solve(Z, U[:1].T - _Tdot_times(Z, v_prev[:, None], inv_N), inv_N)[:, 0] - k2 * q_prev
    V_out[0] = v_prev
    QT_out[0] = q_prev - qh_prev
    iterations = 0
    for start in range(1, K, BLOCK):
        stop = min(start + BLOCK, K)
        m = stop - start
        Qb = np.ascontiguousarray(Q[start:stop].T)
        Ub = np.ascontiguousarray(U[start:stop].T)
        Z = _axes(chain, Qb)
        V = np.zeros((n, m))  # the estimate of the first pass
        Vp = np.empty((n, m))
        Vp[:, 0] = v_prev
        W = np.empty((n, m))
        for it in range(1, max_iterations + 1):
            # The first pass leaves out the small Td term (V = 0 but for v_prev): the same
            # start as V = 0, without its cost.
            if it == 1:
                E = _unit_lower_solve(Z, Ub, inv_N)
            else:
                Vp[:, 1:] = V[:, :-1]
                E = _unit_lower_solve(Z, Ub - _Tdot_times(Z, Vp, inv_N), inv_N)
            E -= k2 * Qb
            # w_j = phi w_{j-1} + g0 e_{j-1} + g1 e_j, one call per distinct (phi, g0, g1).
            for rows, (phi, g0, g1) in w_filters:
                zi = (g0 * e_prev[rows] + phi * w_prev[rows])[:, None]
                W[rows] = lfilter([g1, g0], [1.0, -phi], E[rows], axis=1, zi=zi)[0]
            V_new = W + k * Qb
            change = float(np.max(np.abs(V_new - V)))
            V = V_new
            if change <= 1e-13 * max(1.0, float(np.max(np.abs(V)))):
                break
        else:
            return None
        iterations = max(iterations, it)
        # q_hat_j = phi_q q_hat_{j-1} + (cw w + ce0 e + cq0 q)_{j-1} + (ce1 e + cq1 q)_j
        x = ce1 * E + cq1 * Qb
        x[:, 0] += cw[:, 0] * w_prev + ce0[:, 0] * e_prev + cq0[:, 0] * q_prev
        x[:, 1:] += cw * W[:, :-1] + ce0 * E[:, :-1] + cq0 * Qb[:, :-1]
        QH = np.empty((n, m))
        for rows, (phi_q,) in q_filters:
            QH[rows] = lfilter([1.0], [1.0, -phi_q], x[rows], axis=1, zi=(phi_q * qh_prev[rows])[:, None])[0]
        V_out[start:stop] = V.T
        QT_out[start:stop] = (Qb - QH).T
        w_prev, e_prev, v_prev, qh_prev, q_prev = W[:, -1], E[:, -1], V[:, -1], QH[:, -1], Qb[:, -1]
    threshold = _thresholds(det, t)
    c = det.constants
    q_tilde = QT_out
    if qd is None:
        s = None
        level = np.abs(q_tilde)
    else:
        s = qd - V_out
        level = np.abs(s)
    hmat = level > threshold
    r = signature(hmat)
    events = _events(robot, c, t, r, hmat, q_tilde)
    return Diagnosis(
        robot=robot.name,
        joint_names=robot.joint_names,
        t=t.copy(),
        q_tilde=q_tilde,
        threshold=threshold,
        h=hmat,
        r=r,
        v=V_out,
        s=s,
        events=events,
        constants=c,
        iterations=iterations,
    )


def _thresholds(det: Detector, t: np.ndarray) -> np.ndarray:
    """(T, n) thresholds with the constants `Detector.update` would use at each sample.

    Without a given period or c_d, `update` takes c_d from the largest step seen
    so far (and 0 at the reset sample): the constants change where that running
    maximum grows, a few times in a regular log (the rounding of t).
    """
    tau = t - t[0]
    if det._fixed_cd is not None or det._period is not None:
        return det._thresholds(tau)
    threshold = np.empty((t.size, det.robot.n))
    threshold[:1] = det._thresholds(tau[:1])
    h_max = np.maximum.accumulate(np.diff(t))  # h_max[j - 1]: the largest step up to sample j
    starts = np.r_[0, np.flatnonzero(h_max[1:] > h_max[:-1]) + 1]
    stops = np.r_[starts[1:], h_max.size]
    for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
        det._constants = det._make_constants(det._cd_for(float(h_max[a])), det._s0)
        threshold[a + 1 : b + 1] = det._thresholds(tau[a + 1 : b + 1])
    return threshold


def _events(
    robot: Robot, c: ThresholdConstants, t: np.ndarray, r: np.ndarray, h: np.ndarray, q_tilde: np.ndarray
) -> tuple[FaultEvent, ...]:
    """Events from the signature array, amplitudes as `Detector.events` computes them."""
    out = []
    for i in range(robot.n):
        hits = np.flatnonzero(r[:, i])
        if not hits.size:
            continue
        j = int(hits[0])
        est = robot.J[i] * c.k * c.L[i] * q_tilde[:, i]
        after = t[j:] - t[j] >= settling_time(c.k, float(c.L[i]))
        # As `Detector._track_events`: the window closes at the first settled sample whose
        # estimate leaves the first settled one by 2 amplitude_error or where a lower joint's
        # h fires; `latest` is the last estimate before that.
        first = est[j + int(np.argmax(after))] if after.any() else 0.0
        moved = np.abs(est[j:] - first) > 2.0 * c.amplitude_error[i]
        stop_at = after & (moved | h[j:, :i].any(axis=1))
        end = j + int(np.argmax(stop_at)) if stop_at.any() else t.size
        window = est[j:end][after[: end - j]]
        latest = float(est[end - 1])
        settled = window.size > 0
        out.append(
            FaultEvent(
                joint=i,
                joint_name=robot.joint_names[i],
                t=float(t[j]),
                amplitude=float(np.mean(window)) if settled else latest,
                amplitude_std=float(np.std(window, ddof=1)) if window.size > 1 else math.nan,
                amplitude_bound=float(c.amplitude_error[i]),
                settled=settled,
                samples=int(window.size) if settled else 1,
            )
        )
    return tuple(sorted(out, key=lambda e: (e.t, e.joint)))

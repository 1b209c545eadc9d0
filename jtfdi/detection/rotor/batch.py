"""The rotor-side observer over a whole log at once: the batch solve `diagnose` uses.

For a regularly sampled log the observer's recursion is explicit and the same
at every step h. With numba installed (and the detector's `kernel` not
"python") one compiled loop runs it sample by sample (`_sweep.sweep`: the joint
axes by forward kinematics, `Td v` and the solve with `T` in O(n), ERRATA
section 1's closed form, the exact FOH step), some 1 us per sample of a 7-joint
arm. The reference, and the path without numba, is the numpy form (`_blocks`):
the log in blocks of `BLOCK` samples, the joint axes of every sample by
vectorised forward kinematics, then the recursion as a fixed point: filter
(scipy.signal.lfilter, exact FOH coefficients), recompute the `Td` term from
the new velocity estimates, repeat until they stop changing (to 1e-13 of
their scale); the block's last state starts the next. The two agree to
rounding (tests/detection/test_batch_sweep.py), and either is the streaming
detector's result, sample for sample, to rounding (`_streaming` is that loop,
for an irregularly sampled stretch or one the batch cannot finish).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from ...model.kinematics import AxisChain, Tdot_times, solve_T
from . import _sweep
from .detector import Detector, foh_matrices


def _regular(t: np.ndarray) -> bool:
    """Every step is the mean step to 1e-12 of it, plus the rounding of the times themselves.

    (t = t0 + j dt rounded to doubles: steps jitter by an ulp of |t|.)
    """
    K = t.size
    h = float((t[-1] - t[0]) / (K - 1))
    tol = 1e-12 * h + 4.0 * float(np.spacing(max(abs(t[0]), abs(t[-1]))))
    return bool(np.all(np.abs(np.diff(t) - h) <= tol))


def _streaming(
    det: Detector, t: np.ndarray, Q: np.ndarray, tau_m: np.ndarray, tau_J: np.ndarray, qd: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(q_tilde, v, threshold, guaranteed), each (K, n), of `Detector.update` (reset done)."""
    steps = [
        det.update(float(t[j]), Q[j], tau_m[j], tau_J[j], None if qd is None else qd[j])
        for j in range(t.size)
    ]
    return (
        np.array([s.q_tilde for s in steps]),
        np.array([s.v for s in steps]),
        np.array([s.threshold for s in steps]),
        np.array([s.guaranteed for s in steps]),
    )


#: Samples per block of the batch solve: its (3, n, block) temporaries stay in cache, and
#: memory does not grow with the log.
BLOCK = 4096


def _groups(coefficients: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Joints sharing the same row of coefficients, as `(joints, row)` (one filter call each)."""
    rows, joint = np.unique(coefficients, axis=0, return_inverse=True)
    return [(np.flatnonzero(joint.reshape(-1) == g), rows[g]) for g in range(rows.shape[0])]


def _batch(
    det: Detector,
    t: np.ndarray,
    Q: np.ndarray,
    U: np.ndarray,
    max_iterations: int,
    TJ: np.ndarray,
    compiled: bool | None = None,
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The observer over a regularly sampled log: `(q_tilde, v, iterations)`, or None (stream it).

    `compiled` (None: when numba is installed and the detector's `kernel` is not
    "python"): the compiled sweep (`_sweep.sweep`, one loop over the samples, reported
    as 1 iteration), else the numpy fixed point block by block (`_blocks`, the reference).
    Both are the same recursion; they agree to rounding.
    """
    if compiled is None:
        compiled = _sweep.AVAILABLE and det.settings.kernel != "python"
    if not compiled:
        return _blocks(det, t, Q, U, max_iterations, TJ)
    robot = det.robot
    K, n = Q.shape
    h = float((t[-1] - t[0]) / (K - 1))
    fric = det.friction if det.friction is not None and det.friction_velocity == "estimated" else None
    state = np.array([det.state["w"], det.state["q_hat"], det.state["v"]])
    QT = np.empty((K, n))
    V = np.empty((K, n))
    finite = _sweep.compiled()(
        AxisChain(robot.model).matrices(),
        1.0 / robot.gear_ratio,
        np.asarray(det.velocity_clip, dtype=float),
        foh_matrices(det.k, det.L, h),
        float(det.k),
        np.ascontiguousarray(Q, dtype=float),
        np.ascontiguousarray(U, dtype=float),
        np.ascontiguousarray(TJ, dtype=float),
        _sweep.friction_rows(fric, n),
        1.0 / robot.J,
        fric is not None,
        state,
        QT,
        V,
    )
    return (QT, V, 1) if finite else None


def _blocks(
    det: Detector, t: np.ndarray, Q: np.ndarray, U: np.ndarray, max_iterations: int, TJ: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """The observer over a regularly sampled log, block by block, each block a fixed point.

    In a block of samples the recursion of `Detector.update` is linear once the
    `Td(q_j, v_{j-1}) v_{j-1}` term is known: the velocity estimates are
    iterated (term from the latest estimates, solve, FOH filter of w) until they
    change by at most 1e-13 of their scale; q_hat is filtered once at the end.
    The block's last state starts the next block, as the next sample would. `TJ` (K, n) is
    the measured `tau_J` a friction model's load term needs [N m].

    Returns:
        (q_tilde, v, iterations), or None if a block does not converge in `max_iterations`
        or the state becomes non-finite (the streaming loop then restarts where it must).
    """
    robot = det.robot
    K, n = Q.shape
    k = det.k
    k2 = k * k
    h = float((t[-1] - t[0]) / (K - 1))
    inv_N = 1.0 / robot.gear_ratio
    chain = AxisChain(robot.model)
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
    Z = chain.axes(q_prev[:, None])
    vmax = det.velocity_clip[:, None]
    v_td = np.clip(v_prev[:, None], -vmax, vmax)
    # Friction at the estimated velocity is part of the fixed point (at the measured one, U has it).
    fric = det.friction if det.friction is not None and det.friction_velocity == "estimated" else None
    Jinv = (1.0 / robot.J)[:, None]
    u0 = U[:1].T if fric is None else U[:1].T - fric.torque(v_td.T, TJ[:1]).T * Jinv
    e_prev = solve_T(Z, u0 - Tdot_times(Z, v_td, inv_N), inv_N)[:, 0] - k2 * q_prev
    V_out[0] = v_prev
    QT_out[0] = q_prev - qh_prev
    iterations = 0
    for start in range(1, K, BLOCK):
        stop = min(start + BLOCK, K)
        m = stop - start
        Qb = np.ascontiguousarray(Q[start:stop].T)
        Ub = np.ascontiguousarray(U[start:stop].T)
        Z = chain.axes(Qb)
        V = np.zeros((n, m))  # the estimate of the first pass
        Vp = np.empty((n, m))
        Vp[:, 0] = v_prev
        W = np.empty((n, m))
        for it in range(1, max_iterations + 1):
            # The first pass leaves out the small Td term (V = 0 but for v_prev): the same
            # start as V = 0, without its cost.
            if it == 1 and fric is None:
                E = solve_T(Z, Ub, inv_N)
            else:
                Vp[:, 1:] = V[:, :-1]
                # The clip of `Detector.update` (it never acts while the thresholds hold).
                np.clip(Vp, -vmax, vmax, out=Vp)
                Ue = Ub if fric is None else Ub - fric.torque(Vp.T, TJ[start:stop]).T * Jinv
                E = solve_T(Z, Ue - Tdot_times(Z, Vp, inv_N), inv_N)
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
    if not (np.all(np.isfinite(QT_out)) and np.all(np.isfinite(V_out))):
        return None
    return QT_out, V_out, iterations

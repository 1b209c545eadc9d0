"""The rotor-side observer over a regularly sampled stretch in one compiled loop (numba): the batch sweep.

The observer's recursion is explicit: sample j needs the state of sample j-1
and its own input, `e_j = T(q_j)^-1 (u_j - Td(q_j, v_{j-1}) v_{j-1}) - k^2 q_j`
(v clipped as in `Detector.update`), then the exact first-order-hold step of
each joint (`foh_matrices`, one step h for the whole stretch). One loop over
the samples does per sample what the numpy blocks of `rotor.batch` do per
block and per fixed-point iteration: the joint axes by the forward kinematics
of `model.kinematics.AxisChain` (its (n, 3, 10) matrices), `Td v` and the solve
with `T` in O(n) (`Tdot_times`, `solve_T`, ERRATA section 1), the friction
at the estimated velocity when the detector has one, the FOH step. It is the
arithmetic of the streaming kernel (`rotor._kernel.step`) without its
thresholds and events, so there is nothing to iterate, and no temporaries
beyond a few (n,) vectors. The numpy fixed point (`rotor.batch._blocks`) is
kept as the reference: the two agree to rounding (tests/detection/test_batch_sweep.py).
"""

from __future__ import annotations

import importlib.util
import math
from typing import Any

import numpy as np

#: Whether numba can be imported (checked without importing it).
AVAILABLE = importlib.util.find_spec("numba") is not None
#: Rows of the friction constants (`friction_rows`).
FRICTION_ROWS = 8
_COMPILED: list[Any] = []


def friction_rows(friction: Any, n: int) -> np.ndarray:
    """(8, n) constants of `FrictionModel.torque` for `sweep` (zeros but the velocities for None).

    Rows: the base `offset + (C+ - C-) / 2`, the Coulomb slope `(C+ + C-) / 2`, viscous,
    Stribeck, Stribeck velocity, smoothing velocity, the load and scale terms (as
    `rotor._kernel.constants` packs them for the streaming step).
    """
    out = np.zeros((FRICTION_ROWS, n))
    out[4] = 1.0
    out[5] = 1.0
    if friction is None:
        return out
    out[0] = friction.offset + 0.5 * (friction.coulomb_pos - friction.coulomb_neg)
    out[1] = 0.5 * (friction.coulomb_pos + friction.coulomb_neg)
    out[2] = friction.viscous
    out[3] = friction.stribeck
    out[4] = friction.stribeck_velocity
    out[5] = friction.smoothing_velocity
    out[6] = friction.load
    out[7] = friction.scale
    return out


def _input(
    chain: np.ndarray,
    inv_N: np.ndarray,
    vmax: np.ndarray,
    k2: float,
    q: np.ndarray,
    u: np.ndarray,
    tj: np.ndarray,
    v: np.ndarray,
    fr: np.ndarray,
    Jinv: np.ndarray,
    use_friction: bool,
    Z: np.ndarray,
    R: np.ndarray,
    Y: np.ndarray,
    rhs: np.ndarray,
    e: np.ndarray,
) -> None:
    """`e = T(q)^-1 (u [- f(v_c) / J] - Td(q, v_c) v_c) - k^2 q`, v_c = v clipped to `vmax` (into `e`)."""
    n = q.shape[0]
    # Joint axes z_i, by the recursion of AxisChain: R_{i-1} C_i = [B, B[a]x, B[a]x^2, z_i].
    for a in range(3):
        for b in range(3):
            R[a, b] = 1.0 if a == b else 0.0
    for i in range(n):
        for a in range(3):
            for c in range(10):
                acc = 0.0
                for b in range(3):
                    acc += R[a, b] * chain[i, b, c]
                Y[a, c] = acc
        for a in range(3):
            Z[a, i] = Y[a, 9]
        if i < n - 1:
            s_ = math.sin(q[i])
            c_ = 1.0 - math.cos(q[i])
            for a in range(3):
                for b in range(3):
                    R[a, b] = Y[a, b] + Y[a, 3 + b] * s_ + Y[a, 6 + b] * c_
    # Td(q, v_c) v_c in O(n): omega and sum_j v_j zd_j as running sums (`Tdot_times`).
    W0 = W1 = W2 = 0.0
    P0 = P1 = P2 = 0.0
    for i in range(n):
        vt = v[i]
        if vt > vmax[i]:
            vt = vmax[i]
        elif vt < -vmax[i]:
            vt = -vmax[i]
        z0, z1, z2 = Z[0, i], Z[1, i], Z[2, i]
        W0 += z0 * vt
        W1 += z1 * vt
        W2 += z2 * vt
        d0 = W1 * z2 - W2 * z1
        d1 = W2 * z0 - W0 * z2
        d2 = W0 * z1 - W1 * z0
        P0 += d0 * vt
        P1 += d1 * vt
        P2 += d2 * vt
        uo = u[i]
        if use_friction:
            # FrictionModel.torque at the clipped estimate.
            th = math.tanh(vt / fr[5, i])
            ff = fr[0, i] + (fr[1, i] + fr[6, i] * abs(tj[i])) * th + fr[2, i] * vt + fr[7, i] * tj[i]
            if fr[3, i] != 0.0:
                x = vt / fr[4, i]
                ff += fr[3, i] * th * math.exp(-(x * x))
            uo -= ff * Jinv[i]
        rhs[i] = uo - (z0 * P0 + z1 * P1 + z2 * P2) * inv_N[i]
    # Forward substitution with T (`solve_T`).
    S0 = S1 = S2 = 0.0
    for i in range(n):
        z0, z1, z2 = Z[0, i], Z[1, i], Z[2, i]
        ai = rhs[i] - inv_N[i] * (z0 * S0 + z1 * S1 + z2 * S2) if i else rhs[i]
        S0 += z0 * ai
        S1 += z1 * ai
        S2 += z2 * ai
        e[i] = ai - k2 * q[i]


def sweep(
    chain: np.ndarray,
    inv_N: np.ndarray,
    vmax: np.ndarray,
    fm: np.ndarray,
    k: float,
    Q: np.ndarray,
    U: np.ndarray,
    TJ: np.ndarray,
    fr: np.ndarray,
    Jinv: np.ndarray,
    use_friction: bool,
    state: np.ndarray,
    QT: np.ndarray,
    V: np.ndarray,
) -> bool:
    """The observer over K regularly sampled rows; False if its state became non-finite.

    Args:
        chain: (n, 3, 10) `AxisChain.matrices()`.
        inv_N: (n,) `1/N`.
        vmax: (n,) the velocity clip of the `Td` term [rad/s].
        fm: (n, 2, 6) `foh_matrices(k, L, h)` of the stretch's step h.
        k: observer gain [1/s].
        Q: (K, n) joint angles [rad]; row 0 is the reset sample (it only sets the input).
        U: (K, n) `(tau_m - tau_J) / J` (friction at a measured velocity already out) [rad/s^2].
        TJ: (K, n) measured `tau_J` (the friction's load term) [N m].
        fr: (8, n) `friction_rows` of the friction at the estimated velocity.
        Jinv: (n,) `1/J`.
        use_friction: whether to subtract that friction.
        state: (3, n) `w`, `q_hat`, `v` at the reset (read only).
        QT: (K, n) output q_tilde [rad].
        V: (K, n) output velocity estimates [rad/s].
    """
    K, n = Q.shape
    k2 = k * k
    Z = np.empty((3, n))
    R = np.empty((3, 3))
    Y = np.empty((3, 10))
    rhs = np.empty(n)
    e0 = np.empty(n)
    e1 = np.empty(n)
    w = state[0].copy()
    qh = state[1].copy()
    v = state[2].copy()
    _input(chain, inv_N, vmax, k2, Q[0], U[0], TJ[0], v, fr, Jinv, use_friction, Z, R, Y, rhs, e0)
    for i in range(n):
        QT[0, i] = Q[0, i] - qh[i]
        V[0, i] = v[i]
    for j in range(1, K):
        _input(chain, inv_N, vmax, k2, Q[j], U[j], TJ[j], v, fr, Jinv, use_friction, Z, R, Y, rhs, e1)
        finite = True
        for i in range(n):
            qp = Q[j - 1, i]
            qi = Q[j, i]
            w1 = (
                fm[i, 0, 0] * w[i]
                + fm[i, 0, 1] * qh[i]
                + fm[i, 0, 2] * e0[i]
                + fm[i, 0, 3] * qp
                + fm[i, 0, 4] * e1[i]
                + fm[i, 0, 5] * qi
            )
            qh1 = (
                fm[i, 1, 0] * w[i]
                + fm[i, 1, 1] * qh[i]
                + fm[i, 1, 2] * e0[i]
                + fm[i, 1, 3] * qp
                + fm[i, 1, 4] * e1[i]
                + fm[i, 1, 5] * qi
            )
            if not (math.isfinite(w1) and math.isfinite(qh1)):
                finite = False
            w[i] = w1
            qh[i] = qh1
            v[i] = w1 + k * qi
            QT[j, i] = qi - qh1
            V[j, i] = v[i]
            e0[i] = e1[i]
        if not finite:
            return False
    return True


def compiled() -> Any:
    """`sweep` compiled by numba (on first use; numba caches the machine code on disk)."""
    if not _COMPILED:
        from numba import njit

        globals()["_input"] = njit(cache=True, nogil=True)(_input)
        _COMPILED.append(njit(cache=True, nogil=True)(sweep))
    return _COMPILED[0]
